//! The swerve robot of the simulator: a holonomic route follower, and modules that steer and
//! drive as a real swerve's do.
//!
//! The truth is the robot's rigid motion; each module's velocity follows from it (v + ω × r).
//! Steering is ideal (a module points along its velocity, or against it: like WPILib's
//! `SwerveModuleState.optimize`, a module never turns more than 90° and drives backwards
//! instead), so the modules agree with one rigid motion up to the encoder errors: scale,
//! quantisation, and slip in proportion to the acceleration each wheel transmits.

use core::f64::consts::{FRAC_PI_2, PI};

use rand::Rng;
use rand::rngs::StdRng;

use phil_fusion::angle;
use phil_wire::{DriveReading, MAX_MODULES, ModuleState, Pose2d};

use super::SimConfig;

/// Below this speed a module keeps its angle: at rest its direction is undefined, and robot code
/// does not steer a module it barely drives (a deadband on the commanded speed). So a robot that
/// stops and sets off the other way drives off with its modules backwards, as a real one does.
/// The motion a held module does not see is its speed across the wheel, under this for a few ms.
const HOLD_BELOW_MPS: f64 = 0.02;

/// The heading controller's feedback gain (1/s), as the differential robot's.
const HEADING_GAIN_1_S: f64 = 3.0;

/// Heading errors below this are not corrected (a heading controller's tolerance): a robot that
/// has arrived stops turning instead of creeping toward its aim for seconds.
const HEADING_TOLERANCE_RAD: f64 = 0.01;

/// An aim point is given up for another only when that one is this much nearer, so the robot
/// does not swing back and forth between two about equally far.
const AIM_HYSTERESIS_M: f64 = 1.0;

/// One module's true state and what its drive encoder has accumulated.
#[derive(Clone, Copy, Debug, Default)]
struct Module {
    /// Steering angle (robot frame, CCW), wrapped.
    angle_rad: f64,
    /// True speed along `angle_rad` (negative: driving backwards).
    speed_mps: f64,
    /// Drive-encoder distance with scale error and slip, not yet quantised.
    meas_m: f64,
}

/// What one sub-step did to the robot, for the simulator's truth and gyro.
pub(super) struct Motion {
    /// The pose after the sub-step (before any shove).
    pub pose: Pose2d,
    /// Robot-frame velocity at the end of the sub-step.
    pub body_vel_mps: [f64; 2],
    pub omega_rad_s: f64,
    /// The yaw rate that turned the robot over the sub-step.
    pub mean_omega_rad_s: f64,
}

#[derive(Clone, Debug)]
pub(super) struct Swerve {
    positions_m: Vec<[f64; 2]>,
    modules: Vec<Module>,
    /// The robot centre's field-frame velocity and yaw rate.
    vel_field_mps: [f64; 2],
    omega_rad_s: f64,
    /// The last sub-step's field-frame acceleration and the heading at its end: the
    /// accelerometer's input.
    accel_field_mps2: [f64; 2],
    yaw_rad: f64,
    /// Which of `SimConfig::aim_points_m` the robot faces.
    aim: Option<usize>,
    /// The heading kept when there is nothing to aim at.
    hold_yaw_rad: f64,
}

/// `v` (field frame) in the robot frame of a robot at `yaw_rad`.
fn to_body(v: [f64; 2], yaw_rad: f64) -> [f64; 2] {
    let (s, c) = yaw_rad.sin_cos();
    [c * v[0] + s * v[1], -s * v[0] + c * v[1]]
}

/// The steering angle and signed wheel speed that make a module at `current_rad` move at `v`
/// (robot frame): the short way round, driving backwards if that turns it less.
fn steer(current_rad: f64, v: [f64; 2]) -> (f64, f64) {
    let speed = v[0].hypot(v[1]);
    if speed < HOLD_BELOW_MPS {
        let (s, c) = current_rad.sin_cos();
        return (current_rad, v[0] * c + v[1] * s);
    }
    let want = v[1].atan2(v[0]);
    if angle::diff(want, current_rad).abs() > FRAC_PI_2 {
        (angle::wrap(want + PI), -speed)
    } else {
        (want, speed)
    }
}

impl Swerve {
    pub fn new(cfg: &SimConfig, start_yaw_rad: f64) -> Self {
        let n = cfg.module_positions_m.len();
        assert!(
            (2..=MAX_MODULES).contains(&n),
            "a swerve robot has 2 to {MAX_MODULES} modules, not {n}"
        );
        Self {
            positions_m: cfg.module_positions_m.clone(),
            modules: vec![Module::default(); n],
            vel_field_mps: [0.0; 2],
            omega_rad_s: 0.0,
            accel_field_mps2: [0.0; 2],
            yaw_rad: start_yaw_rad,
            aim: None,
            hold_yaw_rad: start_yaw_rad,
        }
    }

    /// The heading to hold at `pose` and the rate at which it turns as the robot drives:
    /// towards the aim point (switching to a nearer one with hysteresis), or the start heading
    /// when there is none.
    fn heading_target(&mut self, cfg: &SimConfig, pose: Pose2d) -> (f64, f64) {
        let dist = |i: usize| {
            let [x, y] = cfg.aim_points_m[i];
            (x - pose.x_m).hypot(y - pose.y_m)
        };
        let nearest = (0..cfg.aim_points_m.len()).min_by(|&a, &b| dist(a).total_cmp(&dist(b)));
        self.aim = match (self.aim, nearest) {
            (Some(cur), Some(near)) if dist(near) > dist(cur) - AIM_HYSTERESIS_M => Some(cur),
            (_, near) => near,
        };
        match self.aim {
            Some(i) => {
                let [x, y] = cfg.aim_points_m[i];
                let (dx, dy) = (x - pose.x_m, y - pose.y_m);
                // d/dt atan2(dy, dx) with the aim point fixed and the robot moving at v.
                let [vx, vy] = self.vel_field_mps;
                let rate = (dy * vx - dx * vy) / (dx * dx + dy * dy).max(0.25);
                (dy.atan2(dx), rate)
            }
            None => (self.hold_yaw_rad, 0.0),
        }
    }

    /// Advances the robot by `h` from `pose`. `target`: the speed limit and the unit direction
    /// (field frame) to drive in, `None` to stop.
    pub fn substep(
        &mut self,
        cfg: &SimConfig,
        pose: Pose2d,
        target: Option<(f64, f64, f64)>,
        h: f64,
    ) -> Motion {
        // Feedforward of the aim's own rate, feedback of the error beyond the tolerance: the
        // heading keeps up while driving and settles once the robot stands.
        let (yaw_target, yaw_rate) = self.heading_target(cfg, pose);
        let mut yaw_err = angle::diff(yaw_target, pose.yaw_rad);
        if yaw_err.abs() < HEADING_TOLERANCE_RAD {
            yaw_err = 0.0;
        }
        let mut w_cmd = (yaw_rate + HEADING_GAIN_1_S * yaw_err)
            .clamp(-cfg.max_turn_rate_rad_s, cfg.max_turn_rate_rad_s);
        let mut v_cmd = match target {
            Some((limit_mps, ux, uy)) => {
                let v = cfg.max_speed_mps.min(limit_mps);
                [v * ux, v * uy]
            }
            None => [0.0; 2],
        };
        // No module may be asked for more than top speed: slow translation and turn alike
        // (WPILib's `desaturateWheelSpeeds`).
        let vb = to_body(v_cmd, pose.yaw_rad);
        let fastest = self
            .positions_m
            .iter()
            .map(|[x, y]| (vb[0] - w_cmd * y).hypot(vb[1] + w_cmd * x))
            .fold(0.0, f64::max);
        if fastest > cfg.max_speed_mps {
            let k = cfg.max_speed_mps / fastest;
            v_cmd = [v_cmd[0] * k, v_cmd[1] * k];
            w_cmd *= k;
        }

        // Acceleration limits: the translation's by the wheels' traction, the turn's so that no
        // module's share of it exceeds the same.
        let mut dv = [
            v_cmd[0] - self.vel_field_mps[0],
            v_cmd[1] - self.vel_field_mps[1],
        ];
        let dv_norm = dv[0].hypot(dv[1]);
        let dv_max = cfg.max_accel_mps2 * h;
        if dv_norm > dv_max {
            dv = [dv[0] * dv_max / dv_norm, dv[1] * dv_max / dv_norm];
        }
        let r_max = self
            .positions_m
            .iter()
            .map(|[x, y]| x.hypot(*y))
            .fold(0.0, f64::max);
        let dw_max = cfg.max_accel_mps2 / r_max.max(1e-3) * h;
        let dw = (w_cmd - self.omega_rad_s).clamp(-dw_max, dw_max);

        let v0 = self.vel_field_mps;
        let v1 = [v0[0] + dv[0], v0[1] + dv[1]];
        let w0 = self.omega_rad_s;
        let w1 = w0 + dw;
        // Constant acceleration over the sub-step: the mean velocity moves the robot.
        let v_mean = [0.5 * (v0[0] + v1[0]), 0.5 * (v0[1] + v1[1])];
        let w_mean = 0.5 * (w0 + w1);
        let yaw_mid = pose.yaw_rad + 0.5 * w_mean * h;
        let new_pose = Pose2d::new(
            pose.x_m + v_mean[0] * h,
            pose.y_m + v_mean[1] * h,
            pose.yaw_rad + w_mean * h,
        );
        let accel_field = [dv[0] / h, dv[1] / h];

        // Modules, at the middle of the sub-step: velocity v + ω × r, and the acceleration their
        // wheels must transmit a + α × r − ω² r; its component along the wheel makes it slip.
        let vb = to_body(v_mean, yaw_mid);
        let ab = to_body(accel_field, yaw_mid);
        let alpha = dw / h;
        let scale = 1.0 + cfg.wheel_scale_error;
        for (m, [x, y]) in self.modules.iter_mut().zip(&self.positions_m) {
            let v = [vb[0] - w_mean * y, vb[1] + w_mean * x];
            let a = [
                ab[0] - alpha * y - w_mean * w_mean * x,
                ab[1] + alpha * x - w_mean * w_mean * y,
            ];
            (m.angle_rad, m.speed_mps) = steer(m.angle_rad, v);
            let (s, c) = m.angle_rad.sin_cos();
            let a_along = a[0] * c + a[1] * s;
            let slip = 1.0 + cfg.slip_per_accel * a_along.abs();
            m.meas_m += m.speed_mps * h * scale * slip;
        }

        self.vel_field_mps = v1;
        self.omega_rad_s = w1;
        self.accel_field_mps2 = accel_field;
        self.yaw_rad = new_pose.yaw_rad;
        Motion {
            pose: new_pose,
            body_vel_mps: to_body(v1, new_pose.yaw_rad),
            omega_rad_s: w1,
            mean_omega_rad_s: w_mean,
        }
    }

    /// The robot centre's acceleration in the robot frame (centripetal terms included: it is
    /// the field-frame acceleration, rotated).
    pub fn body_accel_mps2(&self) -> [f64; 2] {
        to_body(self.accel_field_mps2, self.yaw_rad)
    }

    /// What the modules report now: quantised drive distances and steering angles, speeds with
    /// the scale error and some noise.
    pub fn reading(&self, cfg: &SimConfig, rng: &mut StdRng) -> DriveReading {
        let q = cfg.encoder_resolution_m;
        let qa = cfg.steer_resolution_rad;
        let scale = 1.0 + cfg.wheel_scale_error;
        let mut modules = [ModuleState::default(); MAX_MODULES];
        for (out, m) in modules.iter_mut().zip(&self.modules) {
            *out = ModuleState {
                distance_m: (m.meas_m / q).round() * q,
                angle_rad: angle::wrap((m.angle_rad / qa).round() * qa),
                speed_mps: m.speed_mps * scale + rng.random_range(-0.01..0.01),
            };
        }
        DriveReading::Modules {
            count: self.modules.len() as u8,
            modules,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_module_takes_the_short_way_round() {
        // Pointing forward, asked to drive backwards: it stays and reverses.
        let (a, s) = steer(0.0, [-1.0, 0.0]);
        assert!(a.abs() < 1e-12 && (s + 1.0).abs() < 1e-12, "{a} {s}");
        // Asked for 100°: it turns −80° and reverses.
        let want = 100f64.to_radians();
        let (a, s) = steer(0.0, [want.cos(), want.sin()]);
        assert!(
            (a - (-80f64).to_radians()).abs() < 1e-12 && s < 0.0,
            "{a} {s}"
        );
        // Near π the angle stays wrapped.
        let (a, s) = steer(3.1, [-1.0, -0.05]);
        assert!(a > -PI && a <= PI && s > 0.0, "{a} {s}");
        // At rest it keeps its angle.
        assert_eq!(steer(0.7, [0.0, 0.0]), (0.7, 0.0));
    }
}
