//! Dead reckoning: integrate drivetrain motion, heading from the gyro when there is one.
//!
//! This is the baseline the EKF must beat, and the fallback that needs no cameras: it is exact
//! for exact inputs, so its tests pin down frames, signs and timing once and for all.

use phil_wire::{DriveReading, DriveSample, ImuSample, Pose2d, PoseEstimate, SetPose, pose_flags};

use crate::angle::wrap;
use crate::ekf::EkfConfig;
use crate::ekf::limits::{Limits, WheelBaseline};
use crate::gyro::{GyroHistory, PushRejected};
use crate::kinematics::{self, Twist};
use crate::{Estimator, EstimatorCounters};

/// Everything [`DeadReckoning`] needs from the config, in its own units.
#[derive(Clone, Debug, PartialEq)]
pub struct DeadReckoningParams {
    pub track_width_m: f64,
    pub module_positions_m: Vec<[f64; 2]>,
    pub imu_history_len: usize,
    pub gyro_extrapolate_max_us: u64,
    pub gyro_timeout_us: u64,
    pub chassis_max_dt_us: u64,
    pub pos_noise_per_m: f64,
    pub yaw_noise_rad_per_s: f64,
    pub wheel_yaw_noise_per_rad: f64,
    pub set_pose_sigma_m: f64,
    pub set_pose_sigma_rad: f64,
    /// What readings may physically be (the `[ekf]` section's limits, shared with the EKF).
    pub limits: Limits,
}

/// The service's defaults (`[fusion]` and `[ekf]` of an empty config are built from these).
impl Default for DeadReckoningParams {
    fn default() -> Self {
        let ekf = EkfConfig::default();
        Self {
            track_width_m: ekf.track_width_m,
            module_positions_m: ekf.module_positions_m.clone(),
            imu_history_len: 64,
            gyro_extrapolate_max_us: 50_000,
            gyro_timeout_us: 500_000,
            chassis_max_dt_us: 250_000,
            pos_noise_per_m: 0.05,
            yaw_noise_rad_per_s: 0.01,
            wheel_yaw_noise_per_rad: 0.1,
            set_pose_sigma_m: 0.01,
            set_pose_sigma_rad: 0.01,
            limits: ekf.limits(),
        }
    }
}

/// The drive sample the next one is differenced against.
#[derive(Clone, Copy, Debug)]
struct LastDrive {
    t_us: u64,
    reading: DriveReading,
}

/// Dead-reckoning [`Estimator`]. Starts at the field origin facing +x until a SetPose.
#[derive(Clone, Debug)]
pub struct DeadReckoning {
    p: DeadReckoningParams,
    gyro: GyroHistory,
    /// Yaw is kept unwrapped internally so gyro differences stay continuous.
    pose: Pose2d,
    /// Variances of x, y, yaw.
    var: [f64; 3],
    /// Field-frame velocity at the last drive sample.
    vel: [f64; 3],
    last: Option<LastDrive>,
    /// field yaw = gyro yaw + this; `None` until a gyro reading has been tied to a known heading.
    yaw_offset_rad: Option<f64>,
    /// Stamp of a SetPose not yet passed by a drive sample: motion before it is discarded.
    reset_at_us: Option<u64>,
    /// Tells wheel glitches from encoder resets ([`crate::ekf::limits`]).
    baseline: WheelBaseline,
    /// The last gyro reading `(t_us, yaw, rate)`, to see a re-zero.
    last_yaw: Option<(u64, f64, Option<f64>)>,
    flags: u8,
    counters: EstimatorCounters,
}

impl DeadReckoning {
    pub fn new(p: DeadReckoningParams) -> Self {
        let gyro = GyroHistory::new(
            p.imu_history_len,
            p.gyro_extrapolate_max_us,
            p.gyro_timeout_us,
        );
        Self {
            p,
            gyro,
            pose: Pose2d::default(),
            var: [0.0; 3],
            vel: [0.0; 3],
            last: None,
            yaw_offset_rad: None,
            reset_at_us: None,
            baseline: WheelBaseline::default(),
            last_yaw: None,
            flags: 0,
            counters: EstimatorCounters::default(),
        }
    }

    /// "The robot is here" at `t_us`, with variances `var` of x, y and yaw: motion before it is
    /// discarded, and the gyro's zero is tied to the new heading.
    fn reset_to(&mut self, t_us: u64, pose: Pose2d, var: [f64; 3]) {
        self.pose = pose;
        self.var = var;
        self.yaw_offset_rad = self.gyro.yaw_at(t_us).map(|g| pose.yaw_rad - g);
        self.reset_at_us = Some(t_us);
        self.flags |= pose_flags::RESET;
    }

    /// Robot-frame motion from `last` to `now`, or `None` when the two cannot be differenced
    /// (different drive kinds or module counts, a too-long chassis-speeds gap, degenerate modules).
    fn motion(&self, last: &LastDrive, now: &DriveSample) -> Option<Twist> {
        let dt_us = now.stamp.t_us - last.t_us;
        match (last.reading, now.reading) {
            (
                DriveReading::Differential {
                    left_m: l0,
                    right_m: r0,
                    ..
                },
                DriveReading::Differential {
                    left_m: l1,
                    right_m: r1,
                    ..
                },
            ) => Some(kinematics::differential(
                l1 - l0,
                r1 - r0,
                self.p.track_width_m,
            )),
            (
                DriveReading::Modules {
                    count: c0,
                    modules: m0,
                },
                DriveReading::Modules {
                    count: c1,
                    modules: m1,
                },
            ) if c0 == c1 => {
                let n = c1 as usize;
                let mut disp = [[0.0; 2]; phil_wire::MAX_MODULES];
                for i in 0..n {
                    disp[i] = kinematics::module_displacement(&m0[i], &m1[i]);
                }
                kinematics::modules(&self.p.module_positions_m[..n], &disp[..n])
            }
            (
                DriveReading::ChassisSpeeds {
                    vx_mps: vx0,
                    vy_mps: vy0,
                    omega_rad_s: w0,
                },
                DriveReading::ChassisSpeeds {
                    vx_mps: vx1,
                    vy_mps: vy1,
                    omega_rad_s: w1,
                },
            ) if dt_us <= self.p.chassis_max_dt_us => {
                // Trapezoid: the mean of the speeds at both ends, over the interval.
                let dt_s = dt_us as f64 * 1e-6;
                Some(Twist {
                    dx_m: (vx0 + vx1) / 2.0 * dt_s,
                    dy_m: (vy0 + vy1) / 2.0 * dt_s,
                    dtheta_rad: (w0 + w1) / 2.0 * dt_s,
                })
            }
            _ => None,
        }
    }

    /// Robot-frame velocity the drivetrain reports right now.
    fn measured_velocity(&self, reading: &DriveReading) -> Twist {
        match *reading {
            DriveReading::Differential {
                left_mps,
                right_mps,
                ..
            } => kinematics::differential(left_mps, right_mps, self.p.track_width_m),
            DriveReading::Modules { count, modules } => {
                let n = count as usize;
                let mut v = [[0.0; 2]; phil_wire::MAX_MODULES];
                for i in 0..n {
                    let (s, c) = modules[i].angle_rad.sin_cos();
                    v[i] = [modules[i].speed_mps * c, modules[i].speed_mps * s];
                }
                kinematics::modules(&self.p.module_positions_m[..n], &v[..n]).unwrap_or_default()
            }
            DriveReading::ChassisSpeeds {
                vx_mps,
                vy_mps,
                omega_rad_s,
            } => Twist {
                dx_m: vx_mps,
                dy_m: vy_mps,
                dtheta_rad: omega_rad_s,
            },
        }
    }

    fn usable(&self, d: &DriveSample) -> bool {
        if !d.is_finite() {
            return false;
        }
        match d.reading {
            DriveReading::Modules { count, .. } => {
                (2..=self.p.module_positions_m.len()).contains(&(count as usize))
            }
            _ => true,
        }
    }

    fn estimate(&self, d: &DriveSample) -> PoseEstimate {
        let mut covariance = [0.0; 9];
        covariance[0] = self.var[0];
        covariance[4] = self.var[1];
        covariance[8] = self.var[2];
        PoseEstimate {
            stamp: d.stamp,
            pose: Pose2d::new(self.pose.x_m, self.pose.y_m, wrap(self.pose.yaw_rad)),
            covariance,
            vx_mps: self.vel[0],
            vy_mps: self.vel[1],
            omega_rad_s: self.vel[2],
            published_coproc_us: 0,
            seq: 0,
            fusion_epoch: 0,
            flags: self.flags,
        }
    }

    /// Integrates one admitted drive sample; `new_baseline`: its distances are not differenced
    /// against the last sample's (an encoder reset, a new session): the last velocity carries
    /// the pose over that one interval instead.
    fn integrate(&mut self, d: &DriveSample, new_baseline: bool) -> PoseEstimate {
        let t_us = d.stamp.t_us;
        self.counters.drive_accepted += 1;
        let gyro_now = self.gyro.yaw_at(t_us);
        let gyro_yaw = self.yaw_offset_rad.zip(gyro_now).map(|(o, g)| g + o);
        let motion = self.last.as_ref().and_then(|l| {
            if new_baseline {
                self.extrapolated(l, t_us).map(|m| (l.t_us, m))
            } else {
                self.motion(l, d).map(|m| (l.t_us, m))
            }
        });

        match motion {
            None => {
                // First sample (or a discontinuity): nothing to difference against yet.
                self.counters.drive_reinitialised += 1;
                if let Some(yaw) = gyro_yaw {
                    self.pose.yaw_rad = yaw;
                }
            }
            Some((last_t_us, m)) => {
                // Motion before a SetPose's stamp happened before the robot was "here".
                let keep = match self.reset_at_us {
                    Some(ts) if ts > last_t_us => {
                        t_us.saturating_sub(ts) as f64 / (t_us - last_t_us) as f64
                    }
                    _ => 1.0,
                };
                let m = m.scaled(keep.clamp(0.0, 1.0));
                let dtheta = match gyro_yaw {
                    Some(yaw) => yaw - self.pose.yaw_rad,
                    None => m.dtheta_rad,
                };
                // Midpoint heading: exact to second order for a constant-curvature step.
                let (s, c) = (self.pose.yaw_rad + dtheta / 2.0).sin_cos();
                self.pose.x_m += c * m.dx_m - s * m.dy_m;
                self.pose.y_m += s * m.dx_m + c * m.dy_m;
                self.pose.yaw_rad += dtheta;

                let dd = m.dx_m.hypot(m.dy_m);
                let pos_var = (self.p.pos_noise_per_m * dd).powi(2);
                self.var[0] += pos_var;
                self.var[1] += pos_var;
                self.var[2] += match gyro_yaw {
                    Some(_) => {
                        (self.p.yaw_noise_rad_per_s * (t_us - last_t_us) as f64 * 1e-6).powi(2)
                    }
                    None => (self.p.wheel_yaw_noise_per_rad * dtheta).powi(2),
                };
                if dd > 1e-9 || dtheta.abs() > 1e-9 {
                    self.flags &= !pose_flags::RESET;
                }
            }
        }
        if let (None, Some(g)) = (self.yaw_offset_rad, gyro_now) {
            self.yaw_offset_rad = Some(self.pose.yaw_rad - g);
        }
        if self.reset_at_us.is_some_and(|ts| t_us >= ts) {
            self.reset_at_us = None;
        }

        let v = self.measured_velocity(&d.reading);
        let (s, c) = self.pose.yaw_rad.sin_cos();
        let omega = match gyro_yaw {
            Some(_) => self.gyro.rate_at(t_us).unwrap_or(v.dtheta_rad),
            None => v.dtheta_rad,
        };
        self.vel = [c * v.dx_m - s * v.dy_m, s * v.dx_m + c * v.dy_m, omega];
        self.last = Some(LastDrive {
            t_us,
            reading: d.reading,
        });
        self.estimate(d)
    }

    /// Robot-frame motion from `last` to `t_us` at the last measured velocity (none over a gap
    /// longer than `chassis_max_dt_us`: the robot was not driving).
    fn extrapolated(&self, last: &LastDrive, t_us: u64) -> Option<Twist> {
        let dt_us = t_us.saturating_sub(last.t_us);
        if dt_us > self.p.chassis_max_dt_us {
            return None;
        }
        let dt_s = dt_us as f64 * 1e-6;
        let (s, c) = self.pose.yaw_rad.sin_cos();
        let [vx, vy, w] = self.vel;
        Some(Twist {
            dx_m: (c * vx + s * vy) * dt_s,
            dy_m: (-s * vx + c * vy) * dt_s,
            dtheta_rad: w * dt_s,
        })
    }
}

impl Estimator for DeadReckoning {
    fn on_imu(&mut self, imu: &ImuSample) {
        if !imu.is_finite() || !self.p.limits.imu_ok(imu) {
            self.counters.imu_rejected += 1;
            return;
        }
        if imu.has(phil_wire::imu_valid::YAW) {
            let rate = imu
                .has(phil_wire::imu_valid::RATE)
                .then_some(imu.rate_rad_s[2]);
            let reading = (imu.stamp.t_us, imu.yaw_rad, rate);
            if let Some(last) = self.last_yaw
                && reading.0 > last.0
            {
                if self.p.limits.gyro_jumped(last, reading) {
                    // Re-zeroed: tie the gyro's new zero to the heading at the next drive sample.
                    self.gyro.clear();
                    self.yaw_offset_rad = None;
                    self.counters.gyro_rezeroed += 1;
                }
                self.last_yaw = Some(reading);
            } else if self.last_yaw.is_none() {
                self.last_yaw = Some(reading);
            }
        }
        match self.gyro.push(imu) {
            Ok(()) => self.counters.imu_accepted += 1,
            Err(PushRejected::OutOfOrder) => self.counters.imu_out_of_order += 1,
            Err(PushRejected::NoYaw) => self.counters.imu_without_yaw += 1,
        }
    }

    fn on_new_session(&mut self) {
        self.baseline.start_new();
    }

    fn on_drive(&mut self, d: &DriveSample) -> Option<PoseEstimate> {
        if !self.usable(d) || !self.p.limits.drive_ok(&d.reading) {
            self.counters.drive_rejected += 1;
            return None;
        }
        let t_us = d.stamp.t_us;
        if self.last.is_some_and(|l| t_us <= l.t_us) {
            self.counters.drive_out_of_order += 1;
            return None;
        }
        let prev = self.last.map(|l| (l.t_us, l.reading));
        let admitted = self.baseline.push(&self.p.limits, prev, *d);
        self.counters.drive_rejected += admitted.glitch as u64;
        self.counters.drive_rebaselined += admitted.new_baseline as u64;
        let mut out = None;
        for (s, new_baseline) in admitted.feed.into_iter().flatten() {
            out = Some(self.integrate(&s, new_baseline));
        }
        out
    }

    fn on_set_pose(&mut self, sp: &SetPose) {
        if !crate::ekf::limits::pose_ok(&sp.pose) {
            self.counters.set_pose_rejected += 1;
            return;
        }
        self.counters.set_pose_accepted += 1;
        let sm = self.p.set_pose_sigma_m.powi(2);
        self.reset_to(
            sp.stamp.t_us,
            sp.pose,
            [sm, sm, self.p.set_pose_sigma_rad.powi(2)],
        );
    }

    fn on_resume(&mut self, last: &PoseEstimate) {
        let c = &last.covariance;
        let k = crate::ekf::RESUME_VARIANCE_FACTOR;
        let var = [c[0] * k, c[4] * k, c[8] * k];
        if !crate::ekf::limits::pose_ok(&last.pose) || !var.iter().all(|v| v.is_finite()) {
            self.counters.set_pose_rejected += 1;
            return;
        }
        self.counters.resumes += 1;
        self.reset_to(last.stamp.t_us, last.pose, var);
    }

    fn counters(&self) -> EstimatorCounters {
        self.counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use phil_wire::{ModuleState, Stamp, imu_valid};
    use std::f64::consts::PI;

    const STEP_US: u64 = 20_000;

    /// Default parameters with the speed limit out of the way: these tests move metres per
    /// step to make the geometry exact and obvious.
    fn loose() -> DeadReckoningParams {
        let mut p = DeadReckoningParams::default();
        p.limits.max_wheel_speed_mps = 1e4;
        p
    }

    fn diff(t_us: u64, left_m: f64, right_m: f64) -> DriveSample {
        DriveSample {
            stamp: Stamp::coproc(t_us),
            reading: DriveReading::Differential {
                left_m,
                right_m,
                left_mps: 0.0,
                right_mps: 0.0,
            },
        }
    }

    fn gyro(t_us: u64, yaw_rad: f64) -> ImuSample {
        ImuSample {
            stamp: Stamp::coproc(t_us),
            valid: imu_valid::YAW,
            yaw_rad,
            ..Default::default()
        }
    }

    fn swerve(t_us: u64, modules: [(f64, f64); 4]) -> DriveSample {
        let mut m = [ModuleState::default(); 4];
        for (i, (d, a)) in modules.iter().enumerate() {
            m[i] = ModuleState {
                distance_m: *d,
                angle_rad: *a,
                speed_mps: 0.0,
            };
        }
        DriveSample {
            stamp: Stamp::coproc(t_us),
            reading: DriveReading::Modules {
                count: 4,
                modules: m,
            },
        }
    }

    fn chassis(t_us: u64, vx: f64, vy: f64, omega: f64) -> DriveSample {
        DriveSample {
            stamp: Stamp::coproc(t_us),
            reading: DriveReading::ChassisSpeeds {
                vx_mps: vx,
                vy_mps: vy,
                omega_rad_s: omega,
            },
        }
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    fn assert_pose(p: &PoseEstimate, x: f64, y: f64, yaw: f64, tol: f64) {
        assert!(
            close(p.pose.x_m, x, tol)
                && close(p.pose.y_m, y, tol)
                && close(wrap(p.pose.yaw_rad - yaw), 0.0, tol),
            "pose {:?} != ({x}, {y}, {yaw})",
            p.pose
        );
    }

    #[test]
    fn first_sample_only_initialises() {
        let mut dr = DeadReckoning::new(loose());
        let p = dr.on_drive(&diff(1_000, 5.0, 7.0)).unwrap();
        assert_pose(&p, 0.0, 0.0, 0.0, 0.0);
        assert_eq!(p.stamp, Stamp::coproc(1_000));
        assert_eq!(dr.counters().drive_reinitialised, 1);
    }

    #[test]
    fn straight_line() {
        let mut dr = DeadReckoning::new(loose());
        let mut last = None;
        for i in 0..=100u64 {
            let d = i as f64 * 0.01;
            last = dr.on_drive(&diff(i * STEP_US, 10.0 + d, -3.0 + d));
        }
        let p = last.unwrap();
        assert_pose(&p, 1.0, 0.0, 0.0, 1e-12);
        // Covariance grew, yaw variance did not (no rotation).
        assert!(p.covariance[0] > 0.0 && p.covariance[4] > 0.0);
        assert!(p.covariance[8] < 1e-20);
    }

    #[test]
    fn turn_in_place_with_gyro() {
        let mut dr = DeadReckoning::new(loose());
        // The gyro reads 0.3 at rest (its own zero), then turns a quarter turn CCW. The wheels
        // claim a clockwise spin: the gyro must win on heading.
        let n = 50u64;
        let mut last = None;
        for i in 0..=n {
            let t = i * STEP_US;
            dr.on_imu(&gyro(t, 0.3 + PI / 2.0 * i as f64 / n as f64));
            let w = i as f64 * 0.01;
            last = dr.on_drive(&diff(t, w, -w));
        }
        let p = last.unwrap();
        assert_pose(&p, 0.0, 0.0, PI / 2.0, 1e-9);
        assert!(p.covariance[8] > 0.0);
    }

    #[test]
    fn turn_in_place_from_wheels() {
        let mut dr = DeadReckoning::new(loose());
        // Track 0.6 m: each wheel travels θ·0.3 m.
        let mut last = None;
        for i in 0..=100u64 {
            let w = PI / 2.0 * 0.3 * i as f64 / 100.0;
            last = dr.on_drive(&diff(i * STEP_US, -w, w));
        }
        assert_pose(&last.unwrap(), 0.0, 0.0, PI / 2.0, 1e-9);
    }

    #[test]
    fn arc_matches_closed_form() {
        // Radius 1 m, counter-clockwise, quarter circle: ends at (R, R) facing +y.
        let (r, tw) = (1.0, 0.6);
        for use_gyro in [false, true] {
            let mut dr = DeadReckoning::new(loose());
            let n = 200u64;
            let mut last = None;
            for i in 0..=n {
                let th = PI / 2.0 * i as f64 / n as f64;
                let t = i * STEP_US;
                if use_gyro {
                    dr.on_imu(&gyro(t, th - 1.0));
                }
                last = dr.on_drive(&diff(t, (r - tw / 2.0) * th, (r + tw / 2.0) * th));
            }
            // Midpoint chords: error per step ~ R·dθ³/24, far below 1e-5 here.
            assert_pose(&last.unwrap(), r, r, PI / 2.0, 1e-5);
        }
    }

    #[test]
    fn set_pose_resets_pose_and_gyro_reference() {
        let mut dr = DeadReckoning::new(loose());
        dr.on_imu(&gyro(0, 0.7));
        dr.on_drive(&diff(0, 0.0, 0.0));
        dr.on_imu(&gyro(STEP_US, 0.7));
        dr.on_drive(&diff(STEP_US, 0.5, 0.5));
        // "Robot is at (2, 3) facing +y" at t = 2 steps; the gyro still reads 0.7 there.
        let t0 = 2 * STEP_US;
        dr.on_imu(&gyro(t0, 0.7));
        dr.on_set_pose(&SetPose {
            stamp: Stamp::coproc(t0),
            pose: Pose2d::new(2.0, 3.0, PI / 2.0),
        });
        // Wheels moved 0.2 m up to the reset's stamp: discarded.
        let p = dr.on_drive(&diff(t0, 0.7, 0.7)).unwrap();
        assert_pose(&p, 2.0, 3.0, PI / 2.0, 1e-12);
        assert_ne!(p.flags & pose_flags::RESET, 0);
        assert!(close(p.covariance[0], 1e-4, 1e-12));
        // Then one metre forward, gyro unchanged: along +y.
        let mut last = None;
        for i in 1..=10u64 {
            let t = t0 + i * STEP_US;
            dr.on_imu(&gyro(t, 0.7));
            last = dr.on_drive(&diff(t, 0.7 + 0.1 * i as f64, 0.7 + 0.1 * i as f64));
        }
        let p = last.unwrap();
        assert_pose(&p, 2.0, 4.0, PI / 2.0, 1e-9);
        assert_eq!(p.flags & pose_flags::RESET, 0);
    }

    #[test]
    fn set_pose_between_drive_samples_keeps_later_motion() {
        let mut dr = DeadReckoning::new(loose());
        dr.on_drive(&diff(0, 0.0, 0.0));
        // Reset at 3/4 of the next interval: only the last quarter of its 0.4 m counts.
        dr.on_set_pose(&SetPose {
            stamp: Stamp::coproc(15_000),
            pose: Pose2d::new(1.0, 1.0, 0.0),
        });
        let p = dr.on_drive(&diff(STEP_US, 0.4, 0.4)).unwrap();
        assert_pose(&p, 1.1, 1.0, 0.0, 1e-12);
    }

    #[test]
    fn swerve_kinematics() {
        let mut dr = DeadReckoning::new(loose());
        // All modules pointed 90° (robot-left), 1 m each: pure strafe.
        dr.on_drive(&swerve(0, [(0.0, PI / 2.0); 4]));
        let p = dr.on_drive(&swerve(STEP_US, [(1.0, PI / 2.0); 4])).unwrap();
        assert_pose(&p, 0.0, 1.0, 0.0, 1e-12);

        // Spin in place by 0.1 rad: each module tangent to its circle, travel r·Δθ.
        let mut dr = DeadReckoning::new(loose());
        let positions = DeadReckoningParams::default().module_positions_m;
        let r = 0.3f64.hypot(0.3);
        let tangent = |p: &[f64; 2]| p[1].atan2(p[0]) + PI / 2.0;
        let at = |dist: f64| {
            let mut m = [(0.0, 0.0); 4];
            for (i, p) in positions.iter().enumerate() {
                m[i] = (dist, tangent(p));
            }
            m
        };
        dr.on_drive(&swerve(0, at(0.0)));
        let p = dr.on_drive(&swerve(STEP_US, at(r * 0.1))).unwrap();
        assert_pose(&p, 0.0, 0.0, 0.1, 1e-12);

        // A module count the config does not describe is rejected, not a panic.
        let mut bad = swerve(2 * STEP_US, at(0.0));
        bad.reading = DriveReading::Modules {
            count: 9,
            modules: [ModuleState::default(); 4],
        };
        assert!(dr.on_drive(&bad).is_none());
        assert_eq!(dr.counters().drive_rejected, 1);
    }

    #[test]
    fn swerve_heading_from_gyro() {
        let mut dr = DeadReckoning::new(loose());
        // Modules drive "forward" 1 m in the robot frame while the gyro says the robot faces +y.
        dr.on_imu(&gyro(0, 0.0));
        dr.on_drive(&swerve(0, [(0.0, 0.0); 4]));
        dr.on_set_pose(&SetPose {
            stamp: Stamp::coproc(0),
            pose: Pose2d::new(0.0, 0.0, PI / 2.0),
        });
        dr.on_imu(&gyro(STEP_US, 0.0));
        let p = dr.on_drive(&swerve(STEP_US, [(1.0, 0.0); 4])).unwrap();
        assert_pose(&p, 0.0, 1.0, PI / 2.0, 1e-9);
    }

    #[test]
    fn chassis_speeds() {
        let mut dr = DeadReckoning::new(loose());
        // 1 m/s forward and 0.5 m/s left for 1 s, no rotation.
        let mut last = None;
        for i in 0..=50u64 {
            last = dr.on_drive(&chassis(i * STEP_US, 1.0, 0.5, 0.0));
        }
        let p = last.unwrap();
        assert_pose(&p, 1.0, 0.5, 0.0, 1e-9);
        assert!(close(p.vx_mps, 1.0, 1e-12) && close(p.vy_mps, 0.5, 1e-12));

        // Facing +y (gyro), forward speed moves along +y in the field; the gyro overrides omega.
        let mut dr = DeadReckoning::new(loose());
        dr.on_imu(&gyro(0, 2.0));
        dr.on_set_pose(&SetPose {
            stamp: Stamp::coproc(0),
            pose: Pose2d::new(0.0, 0.0, PI / 2.0),
        });
        let mut last = None;
        for i in 0..=50u64 {
            let t = i * STEP_US;
            dr.on_imu(&gyro(t, 2.0));
            last = dr.on_drive(&chassis(t, 1.0, 0.0, 3.0));
        }
        let p = last.unwrap();
        assert_pose(&p, 0.0, 1.0, PI / 2.0, 1e-9);
        assert!(close(p.vx_mps, 0.0, 1e-9) && close(p.vy_mps, 1.0, 1e-9));

        // A gap longer than chassis_max_dt is not integrated.
        let before = p.pose;
        let p = dr.on_drive(&chassis(70 * STEP_US, 1.0, 0.0, 0.0)).unwrap();
        assert_pose(&p, before.x_m, before.y_m, before.yaw_rad, 1e-12);
    }

    #[test]
    fn out_of_order_and_duplicates_are_ignored() {
        let mut dr = DeadReckoning::new(loose());
        dr.on_drive(&diff(100_000, 0.0, 0.0)).unwrap();
        dr.on_drive(&diff(200_000, 1.0, 1.0)).unwrap();
        assert!(dr.on_drive(&diff(150_000, 0.5, 0.5)).is_none());
        assert!(dr.on_drive(&diff(200_000, 9.0, 9.0)).is_none());
        let p = dr.on_drive(&diff(300_000, 2.0, 2.0)).unwrap();
        assert_pose(&p, 2.0, 0.0, 0.0, 1e-12);
        assert_eq!(dr.counters().drive_out_of_order, 2);

        dr.on_imu(&gyro(300_000, 0.0));
        dr.on_imu(&gyro(300_000, 1.0));
        dr.on_imu(&gyro(250_000, 1.0));
        assert_eq!(dr.counters().imu_out_of_order, 2);
    }

    #[test]
    fn non_finite_inputs_are_rejected() {
        let mut dr = DeadReckoning::new(loose());
        dr.on_drive(&diff(0, 0.0, 0.0));
        assert!(dr.on_drive(&diff(STEP_US, f64::NAN, 0.0)).is_none());
        dr.on_set_pose(&SetPose {
            stamp: Stamp::coproc(1),
            pose: Pose2d::new(f64::INFINITY, 0.0, 0.0),
        });
        let mut imu = gyro(STEP_US, f64::NAN);
        imu.valid = imu_valid::YAW;
        dr.on_imu(&imu);
        let p = dr.on_drive(&diff(2 * STEP_US, 1.0, 1.0)).unwrap();
        assert!(p.pose.is_finite());
        assert_pose(&p, 1.0, 0.0, 0.0, 1e-12);
        let c = dr.counters();
        assert_eq!((c.drive_rejected, c.set_pose_rejected), (1, 1));
    }

    #[test]
    fn differential_velocity_in_field_frame() {
        let mut dr = DeadReckoning::new(loose());
        dr.on_set_pose(&SetPose {
            stamp: Stamp::coproc(0),
            pose: Pose2d::new(0.0, 0.0, PI / 2.0),
        });
        let mut d = diff(STEP_US, 0.0, 0.0);
        d.reading = DriveReading::Differential {
            left_m: 0.0,
            right_m: 0.0,
            left_mps: 0.9,
            right_mps: 1.5,
        };
        let p = dr.on_drive(&d).unwrap();
        assert!(close(p.vx_mps, 0.0, 1e-12));
        assert!(close(p.vy_mps, 1.2, 1e-12));
        assert!(close(p.omega_rad_s, 1.0, 1e-12));
    }
}
