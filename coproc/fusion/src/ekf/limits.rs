//! What a reading may physically be, and where a wheel or gyro baseline ends.
//!
//! Shared by every estimator (the EKF and dead reckoning), so they agree on what is rejected
//! and on what starts a new baseline:
//!
//! * **Implausible readings are rejected and counted**: a wheel speed beyond
//!   [`Limits::max_wheel_speed_mps`], a wheel distance beyond [`MAX_ABS_DISTANCE_M`], a gyro rate
//!   beyond [`Limits::max_yaw_rate_rad_s`], an acceleration beyond [`Limits::max_accel_m_s2`], a
//!   yaw beyond [`MAX_ABS_YAW_RAD`]. Such a sample is dropped whole; the next one is differenced
//!   against the last good one, so nothing of the motion is lost.
//! * **A wheel jump is a glitch or a new baseline, never motion.** Consecutive readings whose
//!   distances differ by more than `max_wheel_speed_mps · dt + wheel_jump_margin_m` are not
//!   differenced. The jumping reading is held back ([`WheelBaseline`]) until the next one says
//!   what it was: back where the wheels were → a glitch, dropped and counted; continuing from
//!   the jump → an encoder reset or wrap (a new baseline). Distances that return to exactly 0
//!   on every wheel are an encoder reset at once (a restarted robot program: its encoders start
//!   from 0, whether or not the fusion process has heard of the new session from the gateway
//!   yet: [`WheelBaseline::start_new`]). Across a
//!   new baseline the estimators carry on with the motion they had (the EKF extrapolates its
//!   velocity over that one interval, dead reckoning its last velocity): the pose continues
//!   where the robot is.
//! * **A gyro whose yaw jumps was re-zeroed** (navX `zeroYaw`, Pigeon `setYaw`): a yaw change
//!   between consecutive readings that the gyro's own rate does not explain by
//!   [`Limits::gyro_jump_rad`] (without a rate: beyond `max_yaw_rate_rad_s · dt` plus that) starts
//!   a new gyro baseline: the IMU's zero is learned again from the current heading.

use phil_wire::{DriveReading, DriveSample, ImuSample, Pose2d, imu_valid};

/// A wheel distance beyond this (1000 km) is not an encoder reading.
pub const MAX_ABS_DISTANCE_M: f64 = 1e6;
/// A continuous gyro yaw beyond this (160 000 turns) is not a reading.
pub const MAX_ABS_YAW_RAD: f64 = 1e6;

/// A pose farther than this from the field origin (1 km) is on no FRC field or practice space.
pub const MAX_ABS_POSITION_M: f64 = 1000.0;

/// Whether a pose (SetPose, camera fix, resume) can be one of a robot on a field.
pub fn pose_ok(p: &Pose2d) -> bool {
    p.is_finite()
        && p.x_m.abs() <= MAX_ABS_POSITION_M
        && p.y_m.abs() <= MAX_ABS_POSITION_M
        && p.yaw_rad.abs() <= MAX_ABS_YAW_RAD
}

/// Physical limits of the readings (see [`super::EkfConfig`] for the defaults' reasons).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    pub max_wheel_speed_mps: f64,
    pub wheel_jump_margin_m: f64,
    pub max_yaw_rate_rad_s: f64,
    pub max_accel_m_s2: f64,
    pub gyro_jump_rad: f64,
}

impl Default for Limits {
    fn default() -> Self {
        super::EkfConfig::default().limits()
    }
}

impl Limits {
    /// Speeds and distances a drivetrain can report.
    pub fn drive_ok(&self, r: &DriveReading) -> bool {
        let speed_ok = |v: f64| v.abs() <= self.max_wheel_speed_mps;
        let dist_ok = |d: f64| d.abs() <= MAX_ABS_DISTANCE_M;
        match r {
            DriveReading::Differential {
                left_m,
                right_m,
                left_mps,
                right_mps,
            } => {
                dist_ok(*left_m) && dist_ok(*right_m) && speed_ok(*left_mps) && speed_ok(*right_mps)
            }
            DriveReading::Modules { count, modules } => modules
                .iter()
                .take(*count as usize)
                .all(|m| dist_ok(m.distance_m) && speed_ok(m.speed_mps) && m.angle_rad.abs() < 1e6),
            DriveReading::ChassisSpeeds {
                vx_mps,
                vy_mps,
                omega_rad_s,
            } => speed_ok(vx_mps.hypot(*vy_mps)) && omega_rad_s.abs() <= self.max_yaw_rate_rad_s,
        }
    }

    /// Rates, accelerations and yaw an IMU can report.
    pub fn imu_ok(&self, s: &ImuSample) -> bool {
        let norm = |v: &[f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        (!s.has(imu_valid::RATE) || norm(&s.rate_rad_s) <= self.max_yaw_rate_rad_s)
            && (!s.has(imu_valid::ACCEL) || norm(&s.accel_m_s2) <= self.max_accel_m_s2)
            && (!s.has(imu_valid::YAW) || s.yaw_rad.abs() <= MAX_ABS_YAW_RAD)
    }

    /// How reading `b`, `dt_s` after `a`, continues it.
    pub fn continuity(&self, a: &DriveReading, b: &DriveReading, dt_s: f64) -> Continuity {
        let max_step = self.max_wheel_speed_mps * dt_s.max(0.0) + self.wheel_jump_margin_m;
        let jump = |da: f64, db: f64| (db - da).abs() > max_step;
        match (a, b) {
            (
                DriveReading::Differential {
                    left_m: la,
                    right_m: ra,
                    ..
                },
                DriveReading::Differential {
                    left_m: lb,
                    right_m: rb,
                    ..
                },
            ) => {
                if (*la != 0.0 || *ra != 0.0) && *lb == 0.0 && *rb == 0.0 {
                    Continuity::Reset
                } else if jump(*la, *lb) || jump(*ra, *rb) {
                    Continuity::Jump
                } else {
                    Continuity::Continuous
                }
            }
            (
                DriveReading::Modules {
                    count: ca,
                    modules: ma,
                },
                DriveReading::Modules {
                    count: cb,
                    modules: mb,
                },
            ) => {
                if ca != cb {
                    return Continuity::Reset;
                }
                let n = *ca as usize;
                let (ma, mb) = (&ma[..n.min(ma.len())], &mb[..n.min(mb.len())]);
                if ma.iter().any(|m| m.distance_m != 0.0) && mb.iter().all(|m| m.distance_m == 0.0)
                {
                    Continuity::Reset
                } else if ma
                    .iter()
                    .zip(mb)
                    .any(|(x, y)| jump(x.distance_m, y.distance_m))
                {
                    Continuity::Jump
                } else {
                    Continuity::Continuous
                }
            }
            (DriveReading::ChassisSpeeds { .. }, DriveReading::ChassisSpeeds { .. }) => {
                Continuity::Continuous
            }
            _ => Continuity::Reset,
        }
    }

    /// The gyro's yaw jumped between two readings (`(t_us, yaw, rate)`): it was re-zeroed.
    pub fn gyro_jumped(&self, a: (u64, f64, Option<f64>), b: (u64, f64, Option<f64>)) -> bool {
        let dt = b.0.saturating_sub(a.0) as f64 * 1e-6;
        let dyaw = b.1 - a.1;
        match (a.2, b.2) {
            (Some(ra), Some(rb)) => (dyaw - 0.5 * (ra + rb) * dt).abs() > self.gyro_jump_rad,
            _ => dyaw.abs() > self.max_yaw_rate_rad_s * dt + self.gyro_jump_rad,
        }
    }
}

/// How one wheel reading follows the one before it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Continuity {
    /// Differences are motion.
    Continuous,
    /// Beyond what the wheels can travel in the time: a glitch or a reset, the next reading says.
    Jump,
    /// Every distance exactly 0 after non-zero ones, or another drive kind or module count: a
    /// new baseline.
    Reset,
}

/// What to do with the readings [`WheelBaseline::push`] was given: feed these, in order; `true`
/// marks a reading that starts a new baseline (not differenced against the one before it).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Admitted {
    pub feed: [Option<(DriveSample, bool)>; 2],
    /// A held-back reading turned out to be a glitch and was dropped.
    pub glitch: bool,
    /// A new baseline starts (a reset, a wrap, a new session).
    pub new_baseline: bool,
}

/// Holds back a reading that jumped until the next one tells a glitch from a reset.
#[derive(Clone, Copy, Debug, Default)]
pub struct WheelBaseline {
    held: Option<DriveSample>,
    /// The next reading starts a new baseline whatever it says (a new client session).
    force_new: bool,
}

impl WheelBaseline {
    /// The next reading starts a new baseline (a new client session, known from outside).
    pub fn start_new(&mut self) {
        self.held = None;
        self.force_new = true;
    }

    /// `s` arrived; `prev` is the last reading fed before it (by stamp).
    pub fn push(
        &mut self,
        limits: &Limits,
        prev: Option<(u64, DriveReading)>,
        s: DriveSample,
    ) -> Admitted {
        let mut out = Admitted::default();
        if std::mem::take(&mut self.force_new) {
            self.held = None;
            out.feed[0] = Some((s, true));
            out.new_baseline = true;
            return out;
        }
        let cont = |a: (u64, DriveReading), b: &DriveSample| {
            let dt = b.stamp.t_us.saturating_sub(a.0) as f64 * 1e-6;
            limits.continuity(&a.1, &b.reading, dt)
        };
        let held = match self.held {
            // An older reading arriving late is judged against its own predecessor only.
            Some(h) if h.stamp.t_us < s.stamp.t_us => self.held.take(),
            _ => None,
        };
        if let Some(h) = held {
            let from_prev = prev.map(|p| cont(p, &s));
            let from_held = cont((h.stamp.t_us, h.reading), &s);
            if from_prev == Some(Continuity::Continuous) {
                out.glitch = true;
                out.feed[0] = Some((s, false));
            } else if from_held == Continuity::Continuous {
                out.new_baseline = true;
                out.feed[0] = Some((h, true));
                out.feed[1] = Some((s, false));
            } else if from_held == Continuity::Reset || from_prev == Some(Continuity::Reset) {
                out.glitch = true;
                out.new_baseline = true;
                out.feed[0] = Some((s, true));
            } else {
                out.glitch = true;
                self.held = Some(s);
            }
            return out;
        }
        match prev.map(|p| cont(p, &s)) {
            None | Some(Continuity::Continuous) => out.feed[0] = Some((s, false)),
            Some(Continuity::Reset) => {
                out.new_baseline = true;
                out.feed[0] = Some((s, true));
            }
            Some(Continuity::Jump) => self.held = Some(s),
        }
        out
    }
}
