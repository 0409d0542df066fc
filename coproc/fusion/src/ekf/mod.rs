//! The fusion filter: wheel odometry, gyro yaw and rate, accelerometer and absolute pose fixes
//! (cameras) → the robot's field pose with its covariance.
//!
//! # Why an EKF
//! The motion is planar: one rotation angle, so there is no attitude manifold for an
//! error-state formulation to protect, and wrapping the yaw residual is all the "manifold" care
//! needed. The models are mildly non-linear (rotation by the heading) and the state is small
//! (11), so analytic Jacobians are exact enough and cheap — cheap matters, because a late camera
//! fix makes the filter rewind and re-run everything after it. A UKF would cost 19 sigma points
//! per step for no accuracy gain at these nonlinearities.
//!
//! # State
//! `x, y, yaw` (field pose), `vx, vy` (body velocity as the wheels measure it), `w` (yaw rate),
//! `bg` (gyro z bias), `psi` (IMU yaw offset: the IMU's zero is not the field's), `kt`
//! (effective-track scale of a differential drive: skid-steer robots turn as if their track were
//! wider), `ks` (wheel distance scale: the robot travels `ks` × what the wheels say), `yd` (the
//! IMU yaw's drift rate: `psi` changes at this rate). See [`state`].
//!
//! # Models
//! * Process: constant body velocity and yaw rate between inputs; yaw-rate, bias, offset and
//!   drift-rate random walks; acceleration noise on the velocity (and yaw-rate noise on the yaw
//!   rate) only while it is extrapolated (no input yet for the current interval).
//! * Wheels: each odometry interval `(t_k, t_k+1]` gives the robot's *mean* body twist from the
//!   integrated distances. It is the process *input* for the body velocity over that interval
//!   (`v := v_wheels`, variance = wheel noise, correlations dropped), so the position advances
//!   by exactly `ks` × the wheel distance along the filter's heading, and a new interval's speed
//!   never moves the past. The wheel scale `ks` is a state because the wheels' dominant error
//!   is a bias (radius, tread wear: 1–2 %), which white per-interval noise would hide from the
//!   covariance; the camera learns it. That twist is only known when the next reading arrives,
//!   so every drive sample rewinds to the previous one (usually one or two IMU samples of
//!   replay). Chassis speeds give the mean of the interval's two samples. A speed over an
//!   interval is a difference of two readings over its length, so
//!   the readings' quantisation and stamp noise grow as 1/dt ([`drive::reading_speed_var`]):
//!   negligible at a loop period, metres per second for reads microseconds apart (a late loop
//!   catching up). That noise enters every comparison of the twist (gates, slip tests, the yaw
//!   rate measurement) but not the velocity input, whose position it does not move.
//! * Rotation, the same way: when gyro yaw readings bracket an odometry interval (`GyroCover`:
//!   at or interpolated to both ends, none farther than 50 ms, no re-zero between), their change
//!   less `yd · dt` is the interval's rotation, the yaw-rate *input* — exact however the rate
//!   varied within the interval, which a rate sampled at its ends is not, and as exact as dead
//!   reckoning on exact inputs. Its readings' noise cancels between intervals as the wheels'
//!   does. A late gyro reading (or the one after a lost one) rewinds to the interval it
//!   completes. Then the wheel yaw rate only teaches `kt` (differential), against the gyro
//!   rate's mean over the same interval (the yaw change's reading noise in a regressor would
//!   pull the fit toward 0), and the gyro rate teaches `bg` only standing still. Standing still
//!   (the static detector) the ZUPT holds the rate instead. Without such readings the gyro rate
//!   is a measurement of `w + bg` and the wheel yaw rate one of `kt · w`; without any gyro
//!   reading near the interval the wheels are the yaw-rate input.
//! * Gyro yaw: `= yaw + psi`, with the stamp uncertainty as extra noise.
//! * Vision: `(x, y, yaw)` with the fix's own full 3×3 covariance (a single-tag fix whose
//!   heading is off also moves its position the way a rotated solve does) plus stamp
//!   uncertainty. Each camera's consistency is learned by covariance matching (robust running
//!   median of its NIS against `H P Hᵀ + s·R`, so the filter's own uncertainty is not blamed on
//!   the camera; gated-out fixes count against the camera unless they agreed with each other,
//!   i.e. the filter was off); gating uses the scaled covariance; the update covariance also
//!   counts the fixes within one viewpoint-correlation interval and, for the excess a camera
//!   showed beyond its claim (and beyond what the estimate wanders for an exact camera), within
//!   `vision_systematic_s` ([`vision::CameraStats::update_covariance`]) — so hundreds of
//!   correlated fixes, or a mis-calibrated camera, cannot drag a good odometry estimate.
//! * ZUPT: `vx = vy = w = 0` while the static detector ([`imu`]) says the robot is still (`w`
//!   not while the gyro's yaw change is its input).
//!
//! # Robustness
//! * Every measurement is χ²-gated against the prediction; rejections are counted per source.
//! * Relocalisation ([`vision::RelocBuffer::decide`]): consecutive gated-out fixes from trusted
//!   cameras that agree with each other under one correction, over robot motion, move the
//!   filter to them (a robot picked up and put down elsewhere); a heading change also needs
//!   multi-tag fixes or two cameras, because a single tag's flipped pose stays self-consistent.
//! * The wheels are the authority on translation unless another sensor contradicts them: a
//!   step in the wheel speed (a hard stop, a collision the wheels feel) is motion, not slip, and
//!   with no IMU acceleration no motion is invented. Slip/collision is flagged only on
//!   evidence: wheel yaw rate vs gyro, wheel velocity vs an accelerometer-propagated velocity
//!   (each on two consecutive IMU samples: one is what a step in the rate looks like, an
//!   instant's rate against an interval's mean; the accelerometer's velocity is not pulled
//!   toward the wheels while the slip it flagged lasts, and it ends once they agree again), or
//!   swerve modules disagreeing with one rigid motion; while flagged (plus a hold time) the wheels become a weak measurement (σ of the
//!   order of the speed, one reading's worth of information per hold time, and not of the
//!   track scale) instead of the input. The IMU-based tests compare an IMU sample with the
//!   wheels of the interval that ends at it.
//! * Physically implausible readings (wheel speeds, distances, gyro rates, accelerations beyond
//!   the configured limits) are dropped and counted; a wheel reading that jumps and comes back
//!   is a glitch (dropped, counted); one that jumps and stays, or distances back to exactly 0,
//!   is an encoder reset or a new robot program ([`limits`]): a new wheel baseline, counted,
//!   across which the velocity is extrapolated for that one interval — the pose carries on
//!   where the robot is. The samples do not carry the client's session; the fusion process
//!   learns it from the gateway's client-endpoint topic and calls [`Ekf::on_new_session`] when
//!   it changes, which makes the next drive sample a new baseline.
//! * A gyro yaw step its rate does not explain is a re-zero (navX `zeroYaw`, Pigeon `setYaw`):
//!   the IMU's yaw offset is learned again at once from the current heading.
//! * Should the state become non-finite or its covariance non-positive-definite, the last good
//!   state is restored with an inflated covariance, and `recoveries` counts it.
//! * IMU yaw rejected many times in a row (re-zeroed gyro) re-learns the yaw offset.
//!
//! # Time
//! All inputs must carry stamps on one clock (the first input's clock; others are counted and
//! dropped). Inputs may arrive late and out of order: the filter keeps `history_s` of inputs,
//! with the state saved before every [`CHECKPOINT_EVERY`]th one and before the newest drive
//! sample, inserts a late one at its stamp and replays from the saved state before it. Inputs
//! older than the history are counted (`too_old`) and dropped.

pub mod config;
pub mod drive;
pub mod imu;
pub mod limits;
pub mod state;
pub mod vision;

#[cfg(test)]
mod tests;

use std::collections::VecDeque;
use std::sync::Arc;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use phil_wire::{
    Clock, DriveReading, DriveSample, ImuSample, Pose2d, PoseEstimate, SetPose, Stamp, VisionFix,
    imu_valid, pose_flags,
};
use serde::Serialize;

use crate::angle::wrap;
use crate::feed::Kind;
pub use config::EkfConfig;
use drive::{DriveKind, WheelVelocity};
use imu::ImuPre;
use limits::{Limits, WheelBaseline};
use state::{BG, Filter, KS, KT, N, PSI, TH, UpdateError, VX, VY, W, X, Y, YD};
use vision::{CHI2_1DOF_999, CHI2_3DOF_999, CameraStats, MAX_CAMERAS, Reloc, RelocBuffer};

/// Measurements rejected by the χ² gate (or unusable), per source.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct RejectedCounts {
    pub wheels: u64,
    pub gyro_rate: u64,
    pub gyro_yaw: u64,
    pub zupt: u64,
    /// Per `VisionFix::camera_id`.
    pub vision: [u64; MAX_CAMERAS],
}

/// What the filter did with its inputs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct EkfCounters {
    pub imu_accepted: u64,
    pub drive_accepted: u64,
    pub vision_accepted: u64,
    pub set_pose_accepted: u64,
    /// SetPoses with a pose that is not finite or off any field ([`limits`]): ignored.
    pub set_pose_rejected: u64,
    /// Times the filter carried on from a previous run's last pose ([`Ekf::on_resume`]).
    pub resumes: u64,
    /// Camera fixes that cannot be used at all: non-finite, an unknown camera, a covariance
    /// that is not positive definite, a pose off any field.
    pub vision_invalid: u64,
    pub rejected: RejectedCounts,
    /// Inputs older than the history (cannot be applied at their stamp): dropped.
    pub too_old: u64,
    /// Of those, vision fixes.
    pub too_old_vision: u64,
    /// Non-finite values, non-positive-definite covariances, unknown camera ids, module counts
    /// the config does not describe, drive kinds changing between samples.
    pub invalid: u64,
    /// Inputs on a different clock than the first one.
    pub wrong_clock: u64,
    /// Exact duplicates (same stamp, same content) ignored.
    pub duplicates: u64,
    pub relocalizations: u64,
    /// Rising edges of the slip/collision flag.
    pub slip_events: u64,
    /// Zero-velocity updates applied.
    pub zupts: u64,
    pub static_intervals: u64,
    /// IMU yaw offset re-learned after consecutive rejections.
    pub yaw_reinits: u64,
    /// Drive samples whose predecessor was already out of the history (gap > `history_s`).
    pub drive_gaps: u64,
    /// Late inputs that made the filter rewind, and entries re-run for them.
    pub rewinds: u64,
    /// Inputs other than camera fixes stamped before the newest one fused (late, reordered,
    /// backwards), fused at their stamp.
    pub inputs_late: u64,
    pub replayed: u64,
    /// Drive samples beyond the physical limits (speed, distance): dropped ([`limits`]).
    pub implausible_drive: u64,
    /// IMU samples beyond the physical limits (rate, acceleration, yaw): dropped.
    pub implausible_imu: u64,
    /// Wheel readings that jumped and came back (a glitch): dropped.
    pub wheel_glitches: u64,
    /// New wheel baselines: an encoder reset or wrap, a new client session. Not motion.
    pub wheel_rebaselines: u64,
    /// Gyro re-zeros seen (a yaw step the rate does not explain): the IMU's zero re-learned.
    pub gyro_rezeros: u64,
    /// Times the state became non-finite or its covariance non-positive-definite: the last
    /// good state was restored with an inflated covariance.
    pub recoveries: u64,
}

/// A resumed pose's variances are the last published ones times this (σ doubled): the previous
/// run's last moments are not in the new one's history.
pub const RESUME_VARIANCE_FACTOR: f64 = 4.0;

/// Counters that depend on the order of processing live in the replayed state.
#[derive(Clone, Copy, Debug, Default)]
struct ReplayCounters {
    imu_accepted: u64,
    drive_accepted: u64,
    vision_accepted: u64,
    set_pose_accepted: u64,
    resumes: u64,
    rejected: RejectedCounts,
    invalid: u64,
    relocalizations: u64,
    slip_events: u64,
    zupts: u64,
    static_intervals: u64,
    yaw_reinits: u64,
    drive_gaps: u64,
    gyro_rezeros: u64,
    recoveries: u64,
}

/// Everything that evolves with the inputs; one copy is kept after each input in the history.
#[derive(Clone, Debug)]
struct Core {
    t_us: Option<u64>,
    f: Filter,
    psi_known: bool,
    imu: ImuPre,
    /// WheelVelocity of the current odometry interval (known when the next drive sample is in).
    twist: Option<WheelVelocity>,
    /// The twist before `twist`, and where `twist`'s interval starts.
    prev_twist: Option<WheelVelocity>,
    twist_from_us: u64,
    /// Reading-noise variances beyond the floors of the twist last applied
    /// ([`reading_excess_var`]).
    reading_excess: [f64; 3],
    /// The body velocity up to this instant is a known odometry input (not extrapolated).
    input_until_us: u64,
    /// The yaw rate up to this instant is a known input: the gyro's yaw change over the
    /// odometry interval (`GyroCover`).
    rate_input_until_us: u64,
    last_drive: Option<(u64, DriveReading)>,
    last_accel_us: Option<u64>,
    /// The last gyro yaw reading `(t_us, yaw, rate)`, to see a re-zero.
    last_yaw: Option<(u64, f64, Option<f64>)>,
    /// The last state that was finite with a positive-definite covariance.
    last_good: Filter,
    /// Accelerometer-propagated body velocity pulled toward the wheels (slip detector).
    v_cf: [f64; 2],
    slip_until_us: u64,
    /// When the accelerometer flagged the current slip (it is not pulled toward the wheels
    /// while the slip lasts).
    accel_slip_since_us: Option<u64>,
    slipping: bool,
    /// Consecutive IMU samples whose yaw rate / acceleration disagreed with the wheels.
    yaw_mismatch_run: u8,
    accel_mismatch_run: u8,
    yaw_reject_run: u32,
    is_static: bool,
    cams: [CameraStats; MAX_CAMERAS],
    /// Shared between saved states until one changes it (rarely: a gated-out fix), so a saved
    /// state stays small: copying states is most of the filter's memory traffic.
    reloc: Arc<RelocBuffer>,
    odo_dist_m: f64,
    odo_turn_rad: f64,
    flags: u8,
    counters: ReplayCounters,
}

#[derive(Clone, Debug)]
enum Input {
    SetPose(Pose2d),
    /// Carry on from a pose with these variances of x, y, yaw (a restarted fusion process).
    Resume(Pose2d, [f64; 3]),
    Drive(DriveReading),
    Imu(ImuSample),
    Vision(VisionFix),
}

impl Input {
    /// Order of inputs with equal stamps: the one the feeder uses ([`Kind`]).
    fn rank(&self) -> Kind {
        match self {
            Input::SetPose(_) | Input::Resume(..) => Kind::SetPose,
            Input::Drive(_) => Kind::Drive,
            Input::Imu(_) => Kind::Imu,
            Input::Vision(_) => Kind::Vision,
        }
    }
    fn same(&self, other: &Input) -> bool {
        match (self, other) {
            (Input::SetPose(a), Input::SetPose(b)) => a == b,
            (Input::Resume(a, va), Input::Resume(b, vb)) => a == b && va == vb,
            (Input::Drive(a), Input::Drive(b)) => a == b,
            (Input::Imu(a), Input::Imu(b)) => a == b,
            (Input::Vision(a), Input::Vision(b)) => a == b,
            _ => false,
        }
    }
}

/// What the gyro says of one odometry interval, from the IMU samples in the history.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct GyroCover {
    /// The gyro yaw's change over the interval (readings at or interpolated to both ends, none
    /// farther than [`GYRO_COVER_US`] from them, no re-zero between).
    turn_rad: Option<f64>,
    /// The mean of the gyro rate at the interval's two ends (interpolated as the yaw is).
    mean_rate_rad_s: Option<f64>,
    /// A gyro rate reading within the interval or [`GYRO_COVER_US`] before it.
    rate: bool,
}

impl GyroCover {
    /// The gyro tells the yaw rate over the interval (else the wheels are its input).
    fn covers(&self) -> bool {
        self.turn_rad.is_some() || self.rate
    }
}

/// Longest gap between accelerometer samples that one sample's acceleration is integrated
/// over (1.5 periods of a 50 Hz loop): after an 80 ms late read, the newest sample's
/// acceleration held over the gap put the slip detector's velocity 0.5 m/s off.
const ACCEL_MAX_GAP_S: f64 = 0.03;

/// How far from an interval's ends a gyro reading may be and still cover it: a few loop
/// periods (a gyro silent for longer has stopped; its last rate would be a guess).
const GYRO_COVER_US: u64 = 50_000;

/// At most this many entries between two saved states of the history: a late input replays at
/// most this many entries more than it must. Saving a state per entry made every input copy
/// 4.4 KB twice or more, and the 1.5 s history was 1.5 MB of mostly cold memory per pose.
const CHECKPOINT_EVERY: usize = 16;

/// One input in the history.
#[derive(Debug)]
struct Entry {
    t_us: u64,
    rank: Kind,
    input: Input,
    /// A drive sample with no earlier one within `history_s`: its odometry starts afresh (the
    /// interval before it is unknown), and the sample before it never gets an interval.
    starts_chain: bool,
    /// The state before this entry: kept every [`CHECKPOINT_EVERY`] entries and before the
    /// newest drive sample (the next one re-runs from there), `None` elsewhere.
    before: Option<Box<Core>>,
}

/// The fusion filter. Feed it inputs as they arrive (any order within `history_s`); it returns a
/// pose for every drive sample.
pub struct Ekf {
    cfg: EkfConfig,
    /// The state before the oldest entry of `entries`.
    base: Core,
    entries: VecDeque<Entry>,
    /// The state after the newest entry (`base` while there is none).
    head: Core,
    /// A saved state no longer needed, reused for the next checkpoint.
    spare: Option<Box<Core>>,
    /// [`CHECKPOINT_EVERY`]; tests vary it.
    checkpoint_every: usize,
    clock: Option<Clock>,
    newest_us: u64,
    external: EkfCounters,
    counters: EkfCounters,
    limits: Limits,
    baseline: WheelBaseline,
}

impl Ekf {
    /// A filter with `cfg`; an invalid config (see [`EkfConfig::validate`]) is an error naming
    /// the offending key.
    pub fn new(cfg: EkfConfig) -> Result<Self, String> {
        cfg.validate()?;
        let base = Core::new(&cfg);
        Ok(Self {
            limits: cfg.limits(),
            baseline: WheelBaseline::default(),
            cfg,
            head: base.clone(),
            base,
            entries: VecDeque::new(),
            spare: None,
            checkpoint_every: CHECKPOINT_EVERY,
            clock: None,
            newest_us: 0,
            external: EkfCounters::default(),
            counters: EkfCounters::default(),
        })
    }

    pub fn config(&self) -> &EkfConfig {
        &self.cfg
    }

    /// An IMU reading (any of yaw, rate, accel, per its `valid` bits).
    pub fn on_imu(&mut self, imu: &ImuSample) {
        if !imu.is_finite()
            || imu.valid & (imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL) == 0
        {
            self.external.invalid += 1;
        } else if !self.limits.imu_ok(imu) {
            self.external.implausible_imu += 1;
        } else if self.clock_ok(imu.stamp) {
            self.insert(imu.stamp.t_us, Input::Imu(*imu), false);
        }
        self.finish();
    }

    /// A new client session starts (the robot program restarted): its first drive sample
    /// starts a new wheel baseline. The pose carries on. (A gyro re-zeroed by the new program
    /// is seen in its yaw readings.)
    pub fn on_new_session(&mut self) {
        self.baseline.start_new();
    }

    /// A drivetrain reading; returns the fused pose at its stamp (`None` if it was unusable).
    /// `seq` and `published_coproc_us` are left 0 for the publisher.
    pub fn on_drive(&mut self, drive: &DriveSample) -> Option<PoseEstimate> {
        let mut out = None;
        if !drive.is_finite() || !drive::reading_ok(&self.cfg, &drive.reading) {
            self.external.invalid += 1;
        } else if !self.limits.drive_ok(&drive.reading) {
            self.external.implausible_drive += 1;
        } else if self.clock_ok(drive.stamp) {
            let prev = self.drive_before(drive.stamp.t_us);
            let admitted = self.baseline.push(&self.limits, prev, *drive);
            self.external.wheel_glitches += admitted.glitch as u64;
            self.external.wheel_rebaselines += admitted.new_baseline as u64;
            for (s, new_baseline) in admitted.feed.into_iter().flatten() {
                out = self.insert(s.stamp.t_us, Input::Drive(s.reading), new_baseline);
            }
        }
        self.finish();
        out
    }

    /// The newest drive reading stamped before `t_us` that the filter has.
    fn drive_before(&self, t_us: u64) -> Option<(u64, DriveReading)> {
        self.entries
            .iter()
            .rev()
            .filter(|e| e.t_us < t_us)
            .find_map(|e| match e.input {
                Input::Drive(r) => Some((e.t_us, r)),
                _ => None,
            })
            .or(self.base.last_drive)
    }

    /// An absolute pose fix (camera). Applied at its exposure stamp, however late it arrives
    /// within the history.
    pub fn on_vision(&mut self, fix: &VisionFix) {
        if !fix.is_finite()
            || fix.camera_id as usize >= MAX_CAMERAS
            || !cov_ok(&fix.covariance)
            || !limits::pose_ok(&fix.pose)
        {
            self.external.invalid += 1;
            self.external.vision_invalid += 1;
        } else if self.clock_ok(fix.stamp) {
            let t = fix.stamp.t_us;
            if self.is_too_old(t) {
                self.external.too_old_vision += 1;
            }
            self.insert(t, Input::Vision(*fix), false);
        }
        self.finish();
    }

    /// "The robot is here" at the stamp: replaces the pose (and forgets its correlations).
    pub fn on_set_pose(&mut self, set_pose: &SetPose) {
        if !limits::pose_ok(&set_pose.pose) {
            self.external.invalid += 1;
            self.external.set_pose_rejected += 1;
        } else if self.clock_ok(set_pose.stamp) {
            self.insert(set_pose.stamp.t_us, Input::SetPose(set_pose.pose), false);
        }
        self.finish();
    }

    /// Carries on from `last`, the last pose a previous run of the filter published (a fusion
    /// process restarted by the supervisor): its pose, with the covariance's diagonal inflated by
    /// [`RESUME_VARIANCE_FACTOR`] and never below the SetPose σ. Like a SetPose, it starts a new
    /// wheel baseline and re-ties the gyro, so the robot carries on from where it was. Inputs
    /// stamped before `last` are the previous run's: the caller drops them.
    pub fn on_resume(&mut self, last: &PoseEstimate) {
        let c = &last.covariance;
        let sm = self.cfg.set_pose_sigma_m.powi(2);
        let sr = self.cfg.set_pose_sigma_rad.powi(2);
        let var = [
            (c[0] * RESUME_VARIANCE_FACTOR).max(sm),
            (c[4] * RESUME_VARIANCE_FACTOR).max(sm),
            (c[8] * RESUME_VARIANCE_FACTOR).max(sr),
        ];
        if !limits::pose_ok(&last.pose) || !var.iter().all(|v| v.is_finite()) {
            self.external.invalid += 1;
        } else if self.clock_ok(last.stamp) {
            self.insert(last.stamp.t_us, Input::Resume(last.pose, var), false);
        }
        self.finish();
    }

    /// The newest estimate (at the newest input's stamp).
    pub fn estimate(&self) -> PoseEstimate {
        self.latest().estimate(self.clock.unwrap_or_default())
    }

    pub fn counters(&self) -> &EkfCounters {
        &self.counters
    }

    /// Full state mean and covariance at the newest input (diagnostics and tests).
    pub fn state(&self) -> (SVector<f64, N>, SMatrix<f64, N, N>) {
        let c = self.latest();
        (c.f.x, c.f.p)
    }

    /// Accelerometer bias (levelled robot frame, m/s²) and mounting tilt (rad) as last
    /// estimated by the IMU pre-processor.
    pub fn accel_calibration(&self) -> ([f64; 3], f64) {
        let c = self.latest();
        (c.imu.accel_bias_m_s2, c.imu.tilt_rad())
    }

    /// Per camera (`VisionFix::camera_id`): the learned covariance scale (1 = the camera's
    /// fixes are as consistent as their covariances claim).
    pub fn camera_scales(&self) -> [f64; MAX_CAMERAS] {
        let c = self.latest();
        std::array::from_fn(|i| c.cams[i].scale(&self.cfg))
    }

    /// Whether the static detector currently says the robot stands still.
    pub fn is_static(&self) -> bool {
        self.latest().is_static
    }

    // ------------------------------------------------------------------ history machinery

    fn latest(&self) -> &Core {
        &self.head
    }

    fn clock_ok(&mut self, stamp: Stamp) -> bool {
        match self.clock {
            None => {
                self.clock = Some(stamp.clock);
                true
            }
            Some(c) if c == stamp.clock => true,
            Some(_) => {
                self.external.wrong_clock += 1;
                false
            }
        }
    }

    /// Older than the history: it cannot be applied at its stamp.
    fn is_too_old(&self, t_us: u64) -> bool {
        matches!(self.base.t_us, Some(b) if t_us < b) || self.beyond_horizon(t_us)
    }

    /// More than `history_s` before the newest input. Such entries may still be in `entries`
    /// (they leave in runs up to the next saved state), but nothing new links to them.
    fn beyond_horizon(&self, t_us: u64) -> bool {
        t_us.saturating_add(self.horizon_us()) < self.newest_us
    }

    fn horizon_us(&self) -> u64 {
        (self.cfg.history_s * 1e6) as u64
    }

    /// Inserts an input at its stamp and replays everything after it. Returns the estimate
    /// right after a drive sample (`None` for other inputs, or if it was dropped).
    /// `new_baseline`: a drive sample not to be differenced against the one before it.
    fn insert(&mut self, t_us: u64, input: Input, new_baseline: bool) -> Option<PoseEstimate> {
        if self.is_too_old(t_us) {
            self.external.too_old += 1;
            return None;
        }
        let rank = input.rank();
        let pos = self
            .entries
            .partition_point(|e| (e.t_us, e.rank) <= (t_us, rank));
        // Exact duplicate (re-sent datagram)?
        if self
            .entries
            .iter()
            .rev()
            .take_while(|e| e.t_us >= t_us)
            .any(|e| e.t_us == t_us && e.rank == rank && e.input.same(&input))
        {
            self.external.duplicates += 1;
            return None;
        }
        let is_drive = matches!(input, Input::Drive(_));
        // Camera fixes are late by nature (their exposure); anything else stamped before what
        // was already fused is a late, reordered or backwards-stamped input, fused at its stamp.
        if t_us < self.newest_us && !matches!(input, Input::Vision(_)) {
            self.external.inputs_late += 1;
        }
        let mut start = pos;
        let mut starts_chain = new_baseline;
        if matches!(&input, Input::Imu(s) if s.has(imu_valid::YAW)) {
            start = self.gyro_rewind(pos, t_us);
        }
        if is_drive && !new_baseline {
            // The previous drive sample's interval now ends here: re-run from it.
            match (0..pos)
                .rev()
                .find(|&i| matches!(self.entries[i].input, Input::Drive(_)))
            {
                Some(prev) if !self.beyond_horizon(self.entries[prev].t_us) => start = prev,
                _ => starts_chain = true,
            }
        }
        self.entries.insert(
            pos,
            Entry {
                t_us,
                rank,
                input,
                starts_chain,
                before: None,
            },
        );
        if start + 1 < self.entries.len() {
            self.external.rewinds += 1;
            self.external.replayed += (self.entries.len() - start - 1) as u64;
        }
        let estimate = self.replay_from(start, is_drive.then_some(pos));
        self.newest_us = self.newest_us.max(t_us);
        estimate
    }

    /// Re-runs the history from entry `start` (whose predecessors are unchanged) to the newest
    /// entry into `head`, from the nearest saved state at or before `start`. Returns the
    /// estimate right after entry `mark`.
    fn replay_from(&mut self, start: usize, mark: Option<usize>) -> Option<PoseEstimate> {
        let len = self.entries.len();
        // Where to resume: `head` already is the state before a newly appended last entry.
        let from = if start + 1 == len {
            start
        } else {
            let saved = (0..=start)
                .rev()
                .find(|&i| self.entries[i].before.is_some());
            match saved.and_then(|i| self.entries[i].before.as_deref()) {
                Some(core) => self.head.clone_from(core),
                None => self.head.clone_from(&self.base),
            }
            saved.unwrap_or(0)
        };
        // Entries applied since the last saved state before `from` (`base` counts as one).
        let mut since = match (0..from).rev().find(|&i| self.entries[i].before.is_some()) {
            Some(j) => from - j,
            None => from,
        };
        let newest_drive = (0..len)
            .rev()
            .find(|&i| matches!(self.entries[i].input, Input::Drive(_)));
        let clock = self.clock.unwrap_or_default();
        let mut estimate = None;
        for i in from..len {
            let keep = since >= self.checkpoint_every || Some(i) == newest_drive;
            if keep {
                since = 0;
                if !(i == from && self.entries[i].before.is_some()) {
                    let saved = match self.entries[i].before.take().or_else(|| self.spare.take()) {
                        Some(mut b) => {
                            b.as_mut().clone_from(&self.head);
                            b
                        }
                        None => Box::new(self.head.clone()),
                    };
                    self.entries[i].before = Some(saved);
                }
            } else if let Some(b) = self.entries[i].before.take() {
                self.spare = Some(b);
            }
            let next_drive = match self.entries[i].input {
                Input::Drive(_) => self
                    .entries
                    .range(i + 1..)
                    .find_map(|e| match &e.input {
                        Input::Drive(r) => Some((!e.starts_chain).then_some((e.t_us, *r))),
                        _ => None,
                    })
                    .flatten(),
                _ => None,
            };
            let gyro = next_drive
                .map(|(t_next, _)| self.gyro_cover(i, t_next))
                .unwrap_or_default();
            let prev_in_history = !self.entries[i].starts_chain;
            let t = self.entries[i].t_us;
            self.head.apply(
                &self.cfg,
                t,
                &self.entries[i].input,
                next_drive,
                gyro,
                prev_in_history,
            );
            since += 1;
            if mark == Some(i) {
                estimate = Some(self.head.estimate(clock));
            }
        }
        estimate
    }

    /// Where to re-run from for a gyro yaw reading at `t_us` inserted at `pos`: it brackets
    /// the intervals ending at drive samples stamped after the yaw reading before it and up to
    /// `t_us` (a late reading, or the one after a lost one), so from the start of the first.
    fn gyro_rewind(&self, pos: usize, t_us: u64) -> usize {
        let is_drive = |i: usize| matches!(self.entries[i].input, Input::Drive(_));
        let prev_yaw_us = (0..pos)
            .rev()
            .find_map(|j| match &self.entries[j].input {
                Input::Imu(s) if s.has(imu_valid::YAW) => Some(self.entries[j].t_us),
                _ => None,
            })
            .or(self.base.last_yaw.map(|r| r.0));
        let first = (0..self.entries.len())
            .skip_while(|&j| prev_yaw_us.is_some_and(|t| self.entries[j].t_us <= t))
            .take_while(|&j| self.entries[j].t_us <= t_us)
            .find(|&j| is_drive(j));
        let Some(first) = first else {
            return pos;
        };
        match (0..first.min(pos)).rev().find(|&j| is_drive(j)) {
            Some(prev) if !self.beyond_horizon(self.entries[prev].t_us) => prev,
            _ => first.min(pos),
        }
    }

    /// What the gyro says of the interval from entry `i` (a drive sample) to `t_next_us`.
    fn gyro_cover(&self, i: usize, t_next_us: u64) -> GyroCover {
        let t0 = self.entries[i].t_us;
        let yaw_of = |e: &Entry| match &e.input {
            Input::Imu(s) if s.has(imu_valid::YAW) => Some((
                e.t_us,
                s.yaw_rad,
                s.has(imu_valid::RATE).then_some(s.rate_rad_s[2]),
            )),
            _ => None,
        };
        let has_rate = |e: &Entry| matches!(&e.input, Input::Imu(s) if s.has(imu_valid::RATE));
        let rate_from = t0.saturating_sub(GYRO_COVER_US);
        let rate = self
            .entries
            .range(..i)
            .rev()
            .take_while(|e| e.t_us >= rate_from)
            .any(has_rate)
            || self
                .entries
                .range(i + 1..)
                .take_while(|e| e.t_us <= t_next_us)
                .any(has_rate);
        // The last yaw reading at or before the interval's start (the state before the oldest
        // entry has one too), then every one up to the first at or after its end.
        let before = (0..i)
            .rev()
            .find_map(|j| yaw_of(&self.entries[j]))
            .or(self.base.last_yaw.filter(|r| r.0 <= t0));
        let mut readings: Vec<(u64, f64, Option<f64>)> = before.into_iter().collect();
        for e in self.entries.range(i + 1..) {
            if let Some(r) = yaw_of(e) {
                readings.push(r);
                if r.0 >= t_next_us {
                    break;
                }
            }
        }
        let ends = (|| {
            let first = *readings.first()?;
            let last = *readings.last()?;
            if first.0 > t0 || last.0 < t_next_us {
                return None;
            }
            let limits = self.cfg.limits();
            if readings.windows(2).any(|w| limits.gyro_jumped(w[0], w[1])) {
                return None;
            }
            // (yaw, rate) at `t`.
            let at = |t: u64| -> Option<(f64, Option<f64>)> {
                let k = readings.partition_point(|r| r.0 < t);
                let b = readings.get(k)?;
                if b.0 == t {
                    return Some((b.1, b.2));
                }
                let a = readings.get(k.checked_sub(1)?)?;
                if t - a.0 > GYRO_COVER_US || b.0 - t > GYRO_COVER_US {
                    return None;
                }
                let f = (t - a.0) as f64 / (b.0 - a.0) as f64;
                let rate = a.2.zip(b.2).map(|(ra, rb)| ra + (rb - ra) * f);
                Some((a.1 + (b.1 - a.1) * f, rate))
            };
            Some((at(t0)?, at(t_next_us)?))
        })();
        GyroCover {
            turn_rad: ends.map(|(a, b)| b.0 - a.0),
            mean_rate_rad_s: ends.and_then(|(a, b)| Some(0.5 * (a.1? + b.1?))),
            rate,
        }
    }

    fn finish(&mut self) {
        // Forget whole runs of entries up to the next saved state (the state before the new
        // oldest entry must be known), once the run's newest entry is past the horizon.
        while let Some(next) = (1..self.entries.len()).find(|&i| self.entries[i].before.is_some()) {
            if !self.beyond_horizon(self.entries[next - 1].t_us) {
                break;
            }
            if let Some(b) = self.entries[next].before.take() {
                self.base = *b;
            }
            for e in self.entries.drain(..next) {
                if e.before.is_some() {
                    self.spare = e.before;
                }
            }
        }
        let rc = self.latest().counters;
        let ex = &self.external;
        self.counters = EkfCounters {
            imu_accepted: rc.imu_accepted,
            drive_accepted: rc.drive_accepted,
            vision_accepted: rc.vision_accepted,
            set_pose_accepted: rc.set_pose_accepted,
            set_pose_rejected: ex.set_pose_rejected,
            resumes: rc.resumes,
            vision_invalid: ex.vision_invalid,
            rejected: rc.rejected,
            too_old: ex.too_old,
            too_old_vision: ex.too_old_vision,
            invalid: ex.invalid + rc.invalid,
            wrong_clock: ex.wrong_clock,
            duplicates: ex.duplicates,
            relocalizations: rc.relocalizations,
            slip_events: rc.slip_events,
            zupts: rc.zupts,
            static_intervals: rc.static_intervals,
            yaw_reinits: rc.yaw_reinits,
            drive_gaps: rc.drive_gaps,
            rewinds: ex.rewinds,
            inputs_late: ex.inputs_late,
            replayed: ex.replayed,
            implausible_drive: ex.implausible_drive,
            implausible_imu: ex.implausible_imu,
            wheel_glitches: ex.wheel_glitches,
            wheel_rebaselines: ex.wheel_rebaselines,
            gyro_rezeros: rc.gyro_rezeros,
            recoveries: rc.recoveries,
        };
    }
}

/// Symmetric (to rounding) and positive definite.
fn cov_ok(c: &[f64; 9]) -> bool {
    let m = Matrix3::from_row_slice(c);
    let asym = (m - m.transpose()).abs().max();
    asym <= 1e-9 * m.abs().max().max(1e-12) + 1e-15
        && ((m + m.transpose()) * 0.5).cholesky().is_some()
}

/// Variances of one odometry interval's `vx`, `vy`, `w` at the configured noise floors (wheel
/// speed, lateral, yaw rate; they cover the readings' quantisation at a normal loop period).
fn wheel_floor_var(cfg: &EkfConfig, tw: &WheelVelocity) -> [f64; 3] {
    let sv2 = |v: f64| cfg.wheel_speed_sigma_mps.powi(2) + (cfg.wheel_speed_sigma_frac * v).powi(2);
    let sl2 = match tw.kind {
        DriveKind::Differential => cfg.wheel_lateral_sigma_mps.powi(2),
        _ => sv2(tw.vy_mps),
    };
    let sw2 = cfg.wheel_yaw_rate_sigma_rad_s.powi(2)
        + (cfg.wheel_yaw_rate_sigma_frac * tw.w_rad_s).powi(2);
    [sv2(tw.vx_mps), sl2, sw2]
}

/// The part of an interval's reading noise ([`WheelVelocity::reading_var`], ∝ 1/dt²) that the floors
/// do not already cover: zero at a normal loop period, dominant for samples microseconds apart
/// (a late robot loop catching up), where one encoder count is metres per second.
fn reading_excess_var(cfg: &EkfConfig, tw: &WheelVelocity) -> [f64; 3] {
    let floor = wheel_floor_var(cfg, tw);
    std::array::from_fn(|i| (tw.reading_var[i] - floor[i]).max(0.0))
}

impl Core {
    fn new(cfg: &EkfConfig) -> Self {
        Self {
            t_us: None,
            f: Filter::new(cfg),
            psi_known: false,
            imu: ImuPre::default(),
            twist: None,
            prev_twist: None,
            twist_from_us: 0,
            reading_excess: [0.0; 3],
            input_until_us: 0,
            rate_input_until_us: 0,
            last_drive: None,
            last_accel_us: None,
            last_yaw: None,
            last_good: Filter::new(cfg),
            v_cf: [0.0; 2],
            slip_until_us: 0,
            accel_slip_since_us: None,
            slipping: false,
            yaw_mismatch_run: 0,
            accel_mismatch_run: 0,
            yaw_reject_run: 0,
            is_static: false,
            cams: [CameraStats::new(cfg); MAX_CAMERAS],
            reloc: Arc::new(RelocBuffer::default()),
            odo_dist_m: 0.0,
            odo_turn_rad: 0.0,
            flags: 0,
            counters: ReplayCounters::default(),
        }
    }

    fn estimate(&self, clock: Clock) -> PoseEstimate {
        let x = &self.f.x;
        let p = &self.f.p;
        let (s, c) = x[TH].sin_cos();
        let mut cov = [0.0; 9];
        for i in 0..3 {
            for j in 0..3 {
                cov[i * 3 + j] = p[(i, j)];
            }
        }
        PoseEstimate {
            stamp: Stamp {
                t_us: self.t_us.unwrap_or(0),
                clock,
            },
            pose: Pose2d::new(x[X], x[Y], wrap(x[TH])),
            covariance: cov,
            vx_mps: x[KS] * (c * x[VX] - s * x[VY]),
            vy_mps: x[KS] * (s * x[VX] + c * x[VY]),
            omega_rad_s: x[W],
            published_coproc_us: 0,
            seq: 0,
            fusion_epoch: 0,
            flags: self.flags,
        }
    }

    /// Propagates to `t_us` in steps of at most `max_step_s` (at most 200 steps).
    fn predict_to(&mut self, cfg: &EkfConfig, t_us: u64) {
        let Some(t0) = self.t_us else {
            self.t_us = Some(t_us);
            return;
        };
        if t_us <= t0 {
            return;
        }
        let dt = (t_us - t0) as f64 * 1e-6;
        let steps = (dt / cfg.max_step_s).ceil().clamp(1.0, 200.0) as usize;
        let h = dt / steps as f64;
        for k in 0..steps {
            let before = (self.f.x[X], self.f.x[Y]);
            let step_end = t0 as f64 + (k + 1) as f64 * h * 1e6;
            let known = !self.slipping && step_end <= self.input_until_us as f64 + 0.5;
            let rate_known = step_end <= self.rate_input_until_us as f64 + 0.5;
            self.f.predict_step(cfg, h, known, rate_known);
            self.odo_dist_m += (self.f.x[X] - before.0).hypot(self.f.x[Y] - before.1);
            self.odo_turn_rad += (self.f.x[W] * h).abs();
        }
        self.t_us = Some(t_us);
    }

    fn apply(
        &mut self,
        cfg: &EkfConfig,
        t_us: u64,
        input: &Input,
        next_drive: Option<(u64, DriveReading)>,
        gyro: GyroCover,
        prev_in_history: bool,
    ) {
        self.predict_to(cfg, t_us);
        match input {
            Input::SetPose(p) => {
                let sm = cfg.set_pose_sigma_m.powi(2);
                self.apply_set_pose(cfg, p, [sm, sm, cfg.set_pose_sigma_rad.powi(2)]);
                self.counters.set_pose_accepted += 1;
            }
            Input::Resume(p, var) => {
                self.apply_set_pose(cfg, p, *var);
                self.counters.resumes += 1;
            }
            Input::Drive(r) => self.apply_drive(cfg, t_us, r, next_drive, gyro, prev_in_history),
            Input::Imu(s) => self.apply_imu(cfg, t_us, s),
            Input::Vision(v) => self.apply_vision(cfg, t_us, v),
        }
        self.slipping = t_us < self.slip_until_us;
        self.keep_good();
    }

    /// Should the state ever become non-finite or its covariance non-positive-definite, the
    /// last good state comes back with an inflated covariance (and the event is counted).
    fn keep_good(&mut self) {
        let ok = self.f.x.iter().all(|v| v.is_finite()) && self.f.covariance_ok();
        if ok {
            self.last_good.clone_from(&self.f);
            return;
        }
        self.counters.recoveries += 1;
        self.f.clone_from(&self.last_good);
        self.f.p *= 10.0;
        for (i, floor) in [
            (X, 0.1f64),
            (Y, 0.1),
            (TH, 0.05),
            (VX, 0.5),
            (VY, 0.5),
            (W, 0.5),
        ] {
            self.f.p[(i, i)] += floor * floor;
        }
    }

    /// Replaces the pose with `p`, with variances `var` of x, y and yaw.
    fn apply_set_pose(&mut self, cfg: &EkfConfig, p: &Pose2d, var: [f64; 3]) {
        self.f.reset_state(X, p.x_m, var[0]);
        self.f.reset_state(Y, p.y_m, var[1]);
        self.f.reset_state(TH, wrap(p.yaw_rad), var[2]);
        // The IMU's zero relative to the field must be re-learned from the next yaw reading.
        self.f.reset_state(PSI, 0.0, cfg.initial_sigma_rad.powi(2));
        self.psi_known = false;
        self.clear_reloc();
        self.flags = pose_flags::RESET;
    }

    fn apply_drive(
        &mut self,
        cfg: &EkfConfig,
        t_us: u64,
        r: &DriveReading,
        next: Option<(u64, DriveReading)>,
        gyro: GyroCover,
        prev_in_history: bool,
    ) {
        if let Some((_, last)) = &self.last_drive
            && std::mem::discriminant(last) != std::mem::discriminant(r)
        {
            // Drive kind changed: restart the interval chain from this sample.
            self.counters.invalid += 1;
        }
        if self.last_drive.is_some() && !prev_in_history {
            self.counters.drive_gaps += 1;
        }
        self.last_drive = Some((t_us, *r));
        self.counters.drive_accepted += 1;
        let interval = next.and_then(|(t_next, rn)| {
            let dt = t_next.saturating_sub(t_us) as f64 * 1e-6;
            drive::interval_twist(cfg, r, &rn, dt).ok()
        });
        let twist = match r {
            // Speeds are known at the sample itself: until the next one is in, the newest.
            DriveReading::ChassisSpeeds { .. } => {
                interval.or_else(|| Some(drive::chassis_twist(cfg, r)))
            }
            _ => interval,
        };
        let Some(tw) = twist else {
            // The interval after this sample is not known yet: keep extrapolating.
            return;
        };
        self.prev_twist = self.twist;
        self.twist = Some(tw);
        self.twist_from_us = t_us;
        let gyro_turn = match next {
            Some((t_next, _)) if tw.dt_s > 0.0 => {
                self.input_until_us = t_next;
                gyro.turn_rad.map(|turn| (t_next, turn))
            }
            _ => None,
        };
        // Standing still (wheels still, IMU quiet) the robot does not turn, whatever a drifting
        // or noisy yaw says: the zero-velocity update holds the rate then.
        let rate_input = match gyro_turn.filter(|_| !self.is_static) {
            Some((t_next, turn)) => {
                // The gyro's yaw change is the interval's rotation, however the rate varied
                // within it (as the wheel distances are its translation): the yaw rate's input,
                // less the yaw's drift rate (`YD`). Its readings' noise cancels between
                // consecutive intervals, as the wheels' does, so it is left out (the rate noise
                // floor stands for the gyro's own integration error).
                self.f
                    .reset_state_minus(W, turn / tw.dt_s, YD, cfg.gyro_rate_sigma_rad_s.powi(2));
                self.rate_input_until_us = t_next;
                true
            }
            None => false,
        };
        if tw.moving {
            self.flags &= !pose_flags::RESET;
        }
        let [ex, ey, _] = reading_excess_var(cfg, &tw);
        if tw.module_residual_mps > cfg.slip_speed_mismatch_mps + 3.0 * (ex + ey).sqrt() {
            self.flag_slip(cfg, t_us);
        }
        self.slipping = t_us < self.slip_until_us;
        self.wheel_update(cfg, &tw, gyro, rate_input);
    }

    /// Wheels drive the velocity of the interval that starts now.
    ///
    /// Normally the wheel twist is the process *input* for the body velocity (`v := v_wheels`,
    /// variance = wheel noise, correlations dropped): the mean speed of the coming interval says
    /// nothing about the past, so it must not move the position retroactively, as a velocity
    /// *measurement* of a random-walk state would. A twist that fails the χ² gate against the
    /// prediction is physically implausible (slip, collision): it flags slip, and while slipping
    /// the wheels become an ordinary, heavily inflated measurement of a persistent velocity.
    /// `rate_input`: the yaw rate of this interval is the gyro's (it is not measured again).
    // Long on purpose: one χ²-gated update with its slip branch; the two share the innovation
    // and its covariance.
    fn wheel_update(
        &mut self,
        cfg: &EkfConfig,
        tw: &WheelVelocity,
        gyro: GyroCover,
        rate_input: bool,
    ) {
        let [sv2, sl2, sw2] = wheel_floor_var(cfg, tw);
        let (sv, sl, sw) = (sv2.sqrt(), sl2.sqrt(), sw2.sqrt());
        let x = self.f.x;
        let mut h = SMatrix::<f64, 3, N>::zeros();
        h[(0, VX)] = 1.0;
        h[(1, VY)] = 1.0;
        let mut hw = SMatrix::<f64, 1, N>::zeros();
        let pred_w = if tw.kind == DriveKind::Differential {
            hw[(0, W)] = x[KT];
            hw[(0, KT)] = x[W];
            x[KT] * x[W]
        } else {
            hw[(0, W)] = 1.0;
            x[W]
        };
        h.set_row(2, &hw.row(0));
        let nu = Vector3::new(tw.vx_mps - x[VX], tw.vy_mps - x[VY], tw.w_rad_s - pred_w);
        // The readings' own noise beyond what the floors cover (short intervals, see
        // `reading_excess_var`) is left out of the velocity input, whose position it does not
        // move (consecutive intervals share a reading: their errors cancel), but not out of the
        // slip comparisons, where the previous interval's speed carries it too.
        //
        // A twist far from the last one (a hard stop, a collision) is what the wheels measured:
        // they are the authority on translation. Only the IMU (the slip tests) or a camera may
        // contradict them, never their own signal: a step in the wheel speed is not slip.
        let read = Vector3::from(reading_excess_var(cfg, tw));
        let read_prev = Vector3::from(self.reading_excess);
        self.reading_excess = read.into();
        if self.slipping {
            // A slipping wheel's error persists for the slip (a spinning wheel, a shove the
            // wheels never feel), so the intervals within one `slip_hold_s` share one reading's
            // worth of information; as independent readings, a hundred weak ones would add up
            // to a strong one. And slipping wheels say nothing about the no-slip kinematics:
            // the track scale is not touched.
            let share = (cfg.slip_hold_s / tw.dt_s.max(1e-6)).max(1.0);
            let r = Matrix3::from_diagonal(&Vector3::new(
                cfg.slip_wheel_sigma_mps.powi(2),
                cfg.slip_wheel_sigma_mps.powi(2),
                cfg.slip_wheel_yaw_rate_sigma_rad_s.powi(2),
            )) * share
                + Matrix3::from_diagonal(&read);
            // The velocity carried over from the last input holds that interval's reading noise,
            // harmless while the next input replaces it; a slipping interval does not, so it
            // gets that variance back (or one junk interval's speed would carry on).
            self.f.p[(VX, VX)] += read_prev[0];
            self.f.p[(VY, VY)] += read_prev[1];
            let mut h_slip = h;
            h_slip[(2, KT)] = 0.0;
            if rate_input {
                h_slip[(2, W)] = 0.0;
            }
            let _ = self.f.update(&h_slip, &nu, &r, None);
            return;
        }
        self.f.reset_state(VX, tw.vx_mps, sv * sv);
        self.f.reset_state(VY, tw.vy_mps, sl * sl);
        if !gyro.covers() {
            // No gyro: the wheels are the only source of yaw rate, so they are its input too
            // (as a measurement they would retroactively move the heading).
            let k = if tw.kind == DriveKind::Differential {
                x[KT].max(0.1)
            } else {
                1.0
            };
            self.f.reset_state(W, tw.w_rad_s / k, (sw / k).powi(2));
            return;
        }
        if rate_input {
            // The gyro turns the robot; the wheels say at which track scale (differential). Their
            // interval's mean against the gyro rate's over the same interval: the yaw change
            // would do as well on average, but its readings' noise (0.3 rad/s over 10 ms) in a
            // regressor pulls the fitted scale toward 0.
            if let (DriveKind::Differential, Some(wg)) = (tw.kind, gyro.mean_rate_rad_s) {
                let mut hk = SMatrix::<f64, 1, N>::zeros();
                hk[(0, KT)] = wg;
                let nu_k = SVector::<f64, 1>::new(tw.w_rad_s - x[KT] * wg);
                let r_k = SMatrix::<f64, 1, 1>::new(
                    sw * sw + read[2] + 0.5 * (x[KT] * cfg.gyro_rate_sigma_rad_s).powi(2),
                );
                if self
                    .f
                    .update(&hk, &nu_k, &r_k, Some((CHI2_1DOF_999, &r_k)))
                    .is_err()
                {
                    self.counters.rejected.wheels += 1;
                }
            }
            return;
        }
        let nu_w = SVector::<f64, 1>::new(nu[2]);
        let r_w = SMatrix::<f64, 1, 1>::new(sw * sw + read[2]);
        if self
            .f
            .update(&hw, &nu_w, &r_w, Some((CHI2_1DOF_999, &r_w)))
            .is_err()
        {
            self.counters.rejected.wheels += 1;
        }
    }

    fn flag_slip(&mut self, cfg: &EkfConfig, t_us: u64) {
        if t_us >= self.slip_until_us {
            self.counters.slip_events += 1;
        }
        self.slip_until_us = t_us + (cfg.slip_hold_s * 1e6) as u64;
        self.slipping = true;
    }

    // Long on purpose: the IMU step in the order the filter needs it (static detection, gyro
    // rate, gyro yaw, then the accelerometer's slip check and zero-velocity updates), each using
    // what the one before decided; split, the steps would pass the whole filter state around.
    fn apply_imu(&mut self, cfg: &EkfConfig, t_us: u64, s: &ImuSample) {
        self.counters.imu_accepted += 1;
        let accel = s.has(imu_valid::ACCEL).then_some(s.accel_m_s2);
        let rate = s.has(imu_valid::RATE).then_some(s.rate_rad_s);
        let wheels_still = match (&self.last_drive, &self.twist) {
            (Some((t_d, _)), Some(tw)) if t_us.saturating_sub(*t_d) < 500_000 => Some(!tw.moving),
            (Some((t_d, _)), None) if t_us.saturating_sub(*t_d) < 500_000 => Some(true),
            _ => None,
        };
        let frame = self
            .imu
            .push(cfg, t_us, accel, rate, wheels_still, self.f.x[BG]);
        self.is_static = frame.is_static;
        if frame.static_started {
            self.counters.static_intervals += 1;
        }

        // Gyro rate (levelled robot z). While the yaw change is the rate's input the rate is not
        // measured again (an instant's rate against an interval's mean would only add their
        // difference as error); standing still it still teaches the rate's bias.
        let rate_is_input = t_us <= self.rate_input_until_us;
        if let Some(g) = rate {
            let gz = (self.imu.r_level * Vector3::from(g))[2];
            let mut h = SMatrix::<f64, 1, N>::zeros();
            h[(0, BG)] = 1.0;
            let nu = if rate_is_input {
                SVector::<f64, 1>::new(gz - self.f.x[BG])
            } else {
                h[(0, W)] = 1.0;
                SVector::<f64, 1>::new(gz - self.f.x[W] - self.f.x[BG])
            };
            let r = SMatrix::<f64, 1, 1>::new(cfg.gyro_rate_sigma_rad_s.powi(2));
            if (!rate_is_input || frame.is_static)
                && self
                    .f
                    .update(&h, &nu, &r, Some((CHI2_1DOF_999, &r)))
                    .is_err()
            {
                self.counters.rejected.gyro_rate += 1;
            }
            self.check_slip_yaw(cfg, t_us, gz - self.f.x[BG]);
        }

        // Gyro yaw.
        if s.has(imu_valid::YAW) {
            let reading = (t_us, s.yaw_rad, rate.map(|r| r[2]));
            if self
                .last_yaw
                .replace(reading)
                .is_some_and(|last| cfg.limits().gyro_jumped(last, reading))
                && self.psi_known
            {
                // Re-zeroed: the yaw offset is learned again from this reading.
                self.psi_known = false;
                self.counters.gyro_rezeros += 1;
            }
            let w = self.f.x[W];
            let r_yaw = cfg.gyro_yaw_sigma_rad.powi(2) + (cfg.imu_time_sigma_s * w).powi(2);
            if !self.psi_known {
                // Exact limit of an update with an infinite prior on the offset.
                let psi = wrap(s.yaw_rad - self.f.x[TH]);
                let p = &mut self.f.p;
                let p_th = p[(TH, TH)];
                for j in 0..N {
                    if j != PSI {
                        let v = -p[(TH, j)];
                        p[(PSI, j)] = v;
                        p[(j, PSI)] = v;
                    }
                }
                p[(PSI, PSI)] = p_th + r_yaw;
                self.f.x[PSI] = psi;
                self.psi_known = true;
                self.yaw_reject_run = 0;
            } else {
                let mut h = SMatrix::<f64, 1, N>::zeros();
                h[(0, TH)] = 1.0;
                h[(0, PSI)] = 1.0;
                let nu = SVector::<f64, 1>::new(wrap(s.yaw_rad - self.f.x[TH] - self.f.x[PSI]));
                let r = SMatrix::<f64, 1, 1>::new(r_yaw);
                match self.f.update(&h, &nu, &r, Some((CHI2_1DOF_999, &r))) {
                    Ok(_) => self.yaw_reject_run = 0,
                    Err(_) => {
                        self.counters.rejected.gyro_yaw += 1;
                        self.yaw_reject_run += 1;
                        if self.yaw_reject_run >= cfg.yaw_reinit_after {
                            self.psi_known = false;
                            self.counters.yaw_reinits += 1;
                        }
                    }
                }
            }
        }

        // Accelerometer: slip/collision check and ZUPT.
        if let Some(lin) = frame.accel_level_m_s2 {
            let dt = self
                .last_accel_us
                .map(|t0| (t_us.saturating_sub(t0) as f64 * 1e-6).min(0.1));
            self.last_accel_us = Some(t_us);
            // The accelerometer's frame turns at the rate the gyro measures now (the filter's
            // rate is the interval's mean, and over an interval of microseconds the yaw
            // change's is its readings' noise).
            let w = rate
                .map(|g| (self.imu.r_level * Vector3::from(g))[2] - self.f.x[BG])
                .unwrap_or(self.f.x[W]);
            self.check_slip_accel(cfg, t_us, lin, dt, w);
        }
        if frame.is_static {
            // The yaw rate, when the gyro's yaw change is its input, is the gyro's to say: a
            // robot creeping and turning before the detector notices would otherwise teach the
            // yaw's drift rate a turn.
            let mut h = SMatrix::<f64, 3, N>::zeros();
            h[(0, VX)] = 1.0;
            h[(1, VY)] = 1.0;
            let x = &self.f.x;
            let mut nu = Vector3::new(-x[VX], -x[VY], 0.0);
            if !rate_is_input {
                h[(2, W)] = 1.0;
                nu[2] = -x[W];
            }
            let r = Matrix3::from_diagonal(&Vector3::new(
                cfg.zupt_sigma_mps.powi(2),
                cfg.zupt_sigma_mps.powi(2),
                cfg.zupt_sigma_rad_s.powi(2),
            ));
            match self.f.update(&h, &nu, &r, Some((CHI2_3DOF_999, &r))) {
                Ok(_) => self.counters.zupts += 1,
                Err(_) => self.counters.rejected.zupt += 1,
            }
        }
    }

    /// The wheels' twist over the time just before `t_us`, which an IMU sample at `t_us`
    /// describes: at a drive sample's own stamp that is the interval that ends there, not the one
    /// that starts (after a 100 ms stall they differ by the whole stall's acceleration).
    fn twist_before(&self, t_us: u64) -> Option<WheelVelocity> {
        if t_us <= self.twist_from_us {
            self.prev_twist.or(self.twist)
        } else {
            self.twist
        }
    }

    /// Wheels turning the robot at a different rate than the gyro measures → slip.
    fn check_slip_yaw(&mut self, cfg: &EkfConfig, t_us: u64, gyro_w: f64) {
        let Some(tw) = self.twist_before(t_us) else {
            return;
        };
        let pred = if tw.kind == DriveKind::Differential {
            self.f.x[KT] * gyro_w
        } else {
            gyro_w
        };
        // Beyond three σ of the wheel readings' own noise.
        let reading = 3.0 * reading_excess_var(cfg, &tw)[2].sqrt();
        let mismatch = (tw.w_rad_s - pred).abs()
            > cfg.slip_yaw_rate_abs_rad_s + cfg.slip_yaw_rate_frac * gyro_w.abs() + reading;
        // One sample's mismatch is what a step in the rate looks like (the gyro reads the rate
        // at an instant, the wheels the interval's mean); slip persists.
        self.yaw_mismatch_run = if mismatch {
            self.yaw_mismatch_run.saturating_add(1)
        } else {
            0
        };
        if self.yaw_mismatch_run >= 2 {
            self.flag_slip(cfg, t_us);
        }
    }

    /// Wheel velocity vs the accelerometer: a velocity propagated with the measured
    /// acceleration and pulled toward the wheels with time constant τ stays within noise of
    /// the wheels unless they spin, lock, or the robot is hit; two disagreeing samples flag
    /// slip. While the slip it flagged lasts, that velocity is not pulled toward the wheels
    /// (they are what is in doubt: pulled, it took on spinning wheels' speed, and a wheel that
    /// stopped spinning then looked like a new slip), for at most `slip_max_s` (an
    /// accelerometer's own drift must not keep a slip going); once it agrees with the wheels
    /// again they are right again, and the slip ends at once.
    fn check_slip_accel(
        &mut self,
        cfg: &EkfConfig,
        t_us: u64,
        lin: [f64; 3],
        dt: Option<f64>,
        w: f64,
    ) {
        let (Some(tw), Some(dt)) = (self.twist_before(t_us), dt) else {
            self.v_cf = [self.f.x[VX], self.f.x[VY]];
            return;
        };
        if dt <= 0.0 {
            // Same instant as the last sample: nothing elapsed to integrate or compare.
            return;
        }
        if dt > ACCEL_MAX_GAP_S {
            // One sample cannot stand for a gap this long (a robot's acceleration changes
            // within it): start again from the filter's velocity.
            self.v_cf = [self.f.x[VX], self.f.x[VY]];
            self.accel_mismatch_run = 0;
            return;
        }
        let slip_max_us = (cfg.slip_max_s * 1e6) as u64;
        let doubting = t_us < self.slip_until_us
            && self
                .accel_slip_since_us
                .is_some_and(|t0| t_us.saturating_sub(t0) < slip_max_us);
        if t_us >= self.slip_until_us {
            // Over (past `slip_max_s` it is pulled again until it is).
            self.accel_slip_since_us = None;
        }
        // Body-frame dv/dt = a − ω × v.
        let ax = lin[0] + w * self.v_cf[1];
        let ay = lin[1] - w * self.v_cf[0];
        // Compare like with like: the wheels give the interval's mean, so the accelerometer's
        // velocity at the middle of the elapsed time (not at its end: a robot accelerating at
        // 4 m/s² would "mismatch" by 0.2 m/s over a 100 ms loop).
        let ex = tw.vx_mps - (self.v_cf[0] + 0.5 * ax * dt);
        let ey = tw.vy_mps - (self.v_cf[1] + 0.5 * ay * dt);
        let k = if doubting {
            0.0
        } else {
            (dt / cfg.slip_cf_tau_s).min(1.0)
        };
        self.v_cf[0] += ax * dt + ex * k;
        self.v_cf[1] += ay * dt + ey * k;
        let raw_mismatch = ex.hypot(ey) * (1.0 - k);
        let [vx_read, vy_read, _] = reading_excess_var(cfg, &tw);
        let threshold = cfg.slip_speed_mismatch_mps + 3.0 * (vx_read + vy_read).sqrt();
        let mismatch = self.imu.learned && raw_mismatch > threshold;
        self.accel_mismatch_run = if mismatch {
            self.accel_mismatch_run.saturating_add(1)
        } else {
            0
        };
        if self.accel_mismatch_run >= 2 {
            self.flag_slip(cfg, t_us);
            self.accel_slip_since_us.get_or_insert(t_us);
        } else if doubting && raw_mismatch <= 0.5 * threshold {
            self.slip_until_us = t_us;
            self.slipping = false;
            self.accel_slip_since_us = None;
        }
    }

    fn apply_vision(&mut self, cfg: &EkfConfig, t_us: u64, v: &VisionFix) {
        let cam = v.camera_id as usize;
        let x = self.f.x;
        let tau = vision::correlation_interval_s(cfg, x[KS] * x[VX].hypot(x[VY]), x[W]);
        self.cams[cam].observe_time(t_us, tau, cfg.vision_systematic_s);
        let (s, c) = x[TH].sin_cos();
        // Stamp uncertainty: the pose moves by v·δt.
        let (vx, vy) = (x[KS] * x[VX], x[KS] * x[VY]);
        let vel = Vector3::new(c * vx - s * vy, s * vx + c * vy, x[W]);
        let r_fix = Matrix3::from_row_slice(&v.covariance);
        let r_fix = (r_fix + r_fix.transpose()) * 0.5;
        let r_base = r_fix + vel * vel.transpose() * cfg.vision_time_sigma_s.powi(2);
        let mut h = SMatrix::<f64, 3, N>::zeros();
        h[(0, X)] = 1.0;
        h[(1, Y)] = 1.0;
        h[(2, TH)] = 1.0;
        let nu = Vector3::new(
            v.pose.x_m - x[X],
            v.pose.y_m - x[Y],
            wrap(v.pose.yaw_rad - x[TH]),
        );
        let Some(r_chol) = r_base.cholesky() else {
            self.counters.invalid += 1;
            return;
        };
        let p_pose = self.f.p.fixed_view::<3, 3>(0, 0).into_owned();
        // The camera is judged only while the filter knows the pose better than the fix claims
        // to (then the innovation is mostly the camera's own error; see `observe_nis`).
        let filter_knows_better = r_chol.solve(&p_pose).trace() < 3.0;
        let d2_learn = (p_pose + r_base * self.cams[cam].raw_scale())
            .cholesky()
            .map(|ch| nu.dot(&ch.solve(&nu)));
        let stats = self.cams[cam];
        let r_gate = r_base * stats.scale(cfg);
        let r_upd = stats.update_covariance(cfg, &r_base);
        let res = self
            .f
            .update(&h, &nu, &r_upd, Some((cfg.vision_gate_chi2, &r_gate)));
        match res {
            Ok(_) => {
                if filter_knows_better && let Some(d2) = d2_learn {
                    self.cams[cam].observe_nis(cfg, d2);
                }
                let filter_was_wrong = self.reloc.blames_filter(cfg);
                for c in self.cams.iter_mut() {
                    if filter_was_wrong {
                        c.discard_rejects();
                    } else {
                        c.settle_rejects(cfg);
                    }
                }
                self.counters.vision_accepted += 1;
                self.flags |= pose_flags::ABSOLUTE;
                self.clear_reloc();
            }
            Err(UpdateError::Gated(_)) => {
                self.counters.rejected.vision[cam] += 1;
                if filter_knows_better {
                    self.cams[cam].observe_reject();
                }
                if !stats.trusted(cfg) {
                    return;
                }
                let mut cov = [0.0; 9];
                cov.copy_from_slice(r_gate.transpose().as_slice());
                Arc::make_mut(&mut self.reloc).push(
                    vision::RelocSample {
                        t_us,
                        fix: [v.pose.x_m, v.pose.y_m, v.pose.yaw_rad],
                        est: [x[X], x[Y], x[TH]],
                        cov,
                        multi_tag: v.tags_used >= 2,
                        camera: v.camera_id,
                        odo_dist_m: self.odo_dist_m,
                        odo_turn_rad: self.odo_turn_rad,
                    },
                    (cfg.reloc_min_span_s * 1e6 / cfg.reloc_min_fixes as f64) as u64,
                );
                if let Some(rl) = self.reloc.decide(cfg) {
                    self.relocalize(&rl);
                }
            }
            Err(UpdateError::Singular) => self.counters.invalid += 1,
        }
    }

    fn clear_reloc(&mut self) {
        if !self.reloc.is_empty() {
            Arc::make_mut(&mut self.reloc).clear();
        }
    }

    fn relocalize(&mut self, rl: &Reloc) {
        let x = self.f.x;
        match *rl {
            Reloc::Position { dx_m, dy_m, cov } => {
                self.f.reset_state(X, x[X] + dx_m, cov[0]);
                self.f.reset_state(Y, x[Y] + dy_m, cov[4]);
                self.f.p[(X, Y)] = cov[1];
                self.f.p[(Y, X)] = cov[1];
            }
            Reloc::Full {
                dyaw_rad,
                tx_m,
                ty_m,
                cov,
            } => {
                let (s, c) = dyaw_rad.sin_cos();
                let nx = c * x[X] - s * x[Y] + tx_m;
                let ny = s * x[X] + c * x[Y] + ty_m;
                self.f.reset_state(X, nx, cov[0]);
                self.f.reset_state(Y, ny, cov[4]);
                self.f.reset_state(TH, wrap(x[TH] + dyaw_rad), cov[8]);
                for (i, j) in [(X, Y), (X, TH), (Y, TH)] {
                    let v = cov[i * 3 + j];
                    self.f.p[(i, j)] = v;
                    self.f.p[(j, i)] = v;
                }
                // Keep the IMU yaw consistent with the corrected heading.
                let p_psi = self.f.p[(PSI, PSI)] + cov[8];
                self.f.reset_state(PSI, wrap(x[PSI] - dyaw_rad), p_psi);
                // Body velocities were expressed against the old heading only through the
                // pose, so they stay.
            }
        }
        self.clear_reloc();
        for c in self.cams.iter_mut() {
            c.discard_rejects();
        }
        self.flags |= pose_flags::ABSOLUTE;
        self.counters.relocalizations += 1;
    }
}
