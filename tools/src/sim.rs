//! A simulated FRC robot, differential or swerve: a scripted route on the field, true motion,
//! and the sensor readings a real robot would produce (encoders with scale error, quantisation
//! and slip; a gyro with bias drift and noise; an accelerometer; swerve: steering encoders).
//!
//! The simulator is deterministic for a seed. It knows nothing about phil's transport: the demo
//! feeds its readings through the real `phil_rio` client.

mod swerve;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

use phil_fusion::angle;
use phil_fusion::ekf::EkfConfig;
use phil_wire::{DriveReading, Pose2d};

use swerve::Swerve;

/// The 2026 field (REBUILT), metres.
pub const FIELD_LENGTH_M: f64 = 16.54;
pub const FIELD_WIDTH_M: f64 = 8.07;

/// Which drivetrain the simulated robot has.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Drivetrain {
    /// Left and right wheels; turns by driving them at different speeds.
    #[default]
    Differential,
    /// Independently steered modules at `SimConfig::module_positions_m`: drives in any direction
    /// while it turns.
    Swerve,
}

impl Drivetrain {
    pub fn name(self) -> &'static str {
        match self {
            Drivetrain::Differential => "differential",
            Drivetrain::Swerve => "swerve",
        }
    }
}

/// The 2026 hubs' centres (the middle of each hub's tags on the welded field), m.
pub const HUBS_M: [[f64; 2]; 2] = [[4.625, 4.035], [11.915, 4.035]];

/// Noise and error model. Defaults are those of a typical FRC robot: NEO/Falcon integrated
/// encoders on 4" (swerve) to 6" wheels, a Pigeon 2 / navX class IMU, CANcoder steering encoders.
#[derive(Clone, Debug)]
pub struct SimConfig {
    pub seed: u64,
    pub drive: Drivetrain,
    /// Differential: distance between the left and right wheel contact lines.
    pub track_width_m: f64,
    /// Swerve: each module's position `[x, y]` (robot frame, x forward, y left), in the order
    /// they are reported (2 to `phil_wire::MAX_MODULES`).
    pub module_positions_m: Vec<[f64; 2]>,
    /// Swerve: the robot keeps its front (its camera) on the nearest of these field points while
    /// it drives the route, so its heading turns independently of its direction of travel
    /// (REBUILT robots aim at their hub). Empty: it keeps its start heading and only strafes.
    pub aim_points_m: Vec<[f64; 2]>,
    pub max_speed_mps: f64,
    pub max_accel_mps2: f64,
    pub max_turn_rate_rad_s: f64,
    /// Encoders read this much more than the true distance (tread wear, wheel diameter error).
    pub wheel_scale_error: f64,
    /// Encoder resolution.
    pub encoder_resolution_m: f64,
    /// Swerve: steering (absolute) encoder resolution.
    pub steer_resolution_rad: f64,
    /// Extra distance read per metre driven per m/s² of acceleration (wheel slip under load;
    /// swerve: each module's, along its wheel).
    pub slip_per_accel: f64,
    /// Gyro rate bias at start and its random walk.
    pub gyro_bias_rad_s: f64,
    pub gyro_bias_walk_rad_s_per_sqrt_s: f64,
    /// White noise on each yaw reading and rate reading.
    pub gyro_yaw_noise_rad: f64,
    pub gyro_rate_noise_rad_s: f64,
    pub accel_noise_m_s2: f64,
    /// Physics sub-steps per sensor tick.
    pub substeps: u32,
    /// Collisions: at `t_s` the robot is shoved sideways (robot-frame y) by `lateral_m` over
    /// 0.3 s. The wheels don't see it; the accelerometer does.
    pub collisions: Vec<Collision>,
}

#[derive(Clone, Copy, Debug)]
pub struct Collision {
    pub t_s: f64,
    pub lateral_m: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        let ekf = EkfConfig::default();
        Self {
            seed: 2026,
            drive: Drivetrain::Differential,
            // The service's default geometry: the demo's robot needs no `[drive]` section.
            track_width_m: ekf.track_width_m,
            module_positions_m: ekf.module_positions_m,
            aim_points_m: HUBS_M.to_vec(),
            max_speed_mps: 3.5,
            max_accel_mps2: 4.0,
            max_turn_rate_rad_s: 4.0,
            wheel_scale_error: 0.01,
            encoder_resolution_m: 0.478 / 2048.0,
            steer_resolution_rad: core::f64::consts::TAU / 4096.0,
            slip_per_accel: 0.004,
            gyro_bias_rad_s: 0.0015,
            gyro_bias_walk_rad_s_per_sqrt_s: 0.0002,
            gyro_yaw_noise_rad: 0.0005,
            gyro_rate_noise_rad_s: 0.005,
            accel_noise_m_s2: 0.05,
            substeps: 10,
            collisions: vec![
                Collision {
                    t_s: 47.0,
                    lateral_m: 0.35,
                },
                Collision {
                    t_s: 112.0,
                    lateral_m: -0.25,
                },
            ],
        }
    }
}

/// A stop on the route: drive to (x, y), then wait there (scoring, intaking).
#[derive(Clone, Copy, Debug)]
pub struct Waypoint {
    pub x_m: f64,
    pub y_m: f64,
    pub dwell_s: f64,
}

/// A match-like loop: leave the alliance zone, pick up near the centre line, score at the hub,
/// swing out to the far side, come back. Repeated until the run ends.
pub fn default_route() -> Vec<Waypoint> {
    let w = |x_m, y_m, dwell_s| Waypoint { x_m, y_m, dwell_s };
    vec![
        w(3.2, 4.0, 0.0),
        w(6.5, 6.6, 0.8),
        w(8.2, 4.0, 0.0),
        w(4.3, 2.2, 1.2),
        w(7.5, 1.1, 0.0),
        w(11.5, 1.6, 0.6),
        w(13.4, 4.1, 0.0),
        w(11.2, 6.8, 0.9),
        w(6.0, 5.2, 0.0),
        w(2.4, 4.0, 1.5),
    ]
}

/// Where the robot starts and the loop it drives (repeated until the run ends).
#[derive(Clone, Debug)]
pub struct Course {
    pub start: Pose2d,
    pub route: Vec<Waypoint>,
}

impl Course {
    /// The 2026 field's match loop ([`default_route`]) from the blue alliance zone.
    pub fn match_loop() -> Self {
        Self {
            start: Pose2d::new(2.4, 4.0, 0.0),
            route: default_route(),
        }
    }
}

/// Ground truth at one instant.
#[derive(Clone, Copy, Debug, Default)]
pub struct Truth {
    pub pose: Pose2d,
    /// Robot-frame velocity: forward, and left (a differential robot's is 0).
    pub v_mps: f64,
    pub vy_mps: f64,
    pub omega_rad_s: f64,
}

/// One tick's sensor readings, as robot code would read them.
#[derive(Clone, Copy, Debug)]
pub struct Readings {
    pub yaw_rad: f64,
    pub rate_rad_s: [f64; 3],
    pub accel_m_s2: [f64; 3],
    pub drive: DriveReading,
}

pub struct Simulator {
    cfg: SimConfig,
    rng: StdRng,
    route: Vec<Waypoint>,
    target: usize,
    dwell_left_s: f64,
    truth: Truth,
    /// What the encoders have accumulated (with errors).
    left_meas_m: f64,
    right_meas_m: f64,
    /// Swerve: the modules and the robot's field-frame motion (`None` for a differential robot).
    swerve: Option<Swerve>,
    gyro_bias_rad_s: f64,
    /// What the IMU's own yaw integrator holds (true yaw + integrated bias).
    gyro_yaw_rad: f64,
    accel_mps2: f64,
    /// Lateral (robot-frame y) acceleration and velocity from a shove, for the accelerometer.
    shove_accel_mps2: f64,
    shove_vel_mps: f64,
    t_s: f64,
}

impl Simulator {
    pub fn new(cfg: SimConfig) -> Self {
        Self::on_course(cfg, Course::match_loop())
    }

    /// The match loop's start, another route.
    pub fn with_route(cfg: SimConfig, route: Vec<Waypoint>) -> Self {
        Self::on_course(
            cfg,
            Course {
                route,
                ..Course::match_loop()
            },
        )
    }

    pub fn on_course(cfg: SimConfig, course: Course) -> Self {
        let rng = StdRng::seed_from_u64(cfg.seed);
        let Course { start, route } = course;
        let swerve = (cfg.drive == Drivetrain::Swerve).then(|| Swerve::new(&cfg, start.yaw_rad));
        Self {
            gyro_bias_rad_s: cfg.gyro_bias_rad_s,
            swerve,
            cfg,
            rng,
            route,
            target: 0,
            dwell_left_s: 0.0,
            truth: Truth {
                pose: start,
                ..Truth::default()
            },
            left_meas_m: 0.0,
            right_meas_m: 0.0,
            gyro_yaw_rad: 0.0,
            accel_mps2: 0.0,
            shove_accel_mps2: 0.0,
            shove_vel_mps: 0.0,
            t_s: 0.0,
        }
    }

    pub fn truth(&self) -> Truth {
        self.truth
    }

    pub fn time_s(&self) -> f64 {
        self.t_s
    }

    /// The gyro's zero: robot code zeroes the IMU at start, so IMU yaw 0 = the start heading.
    pub fn start_pose(&self) -> Pose2d {
        self.truth.pose
    }

    /// Advance by `dt_s` and return the readings at the end of it (`dt_s` ≤ 0: read again
    /// without moving).
    pub fn step(&mut self, dt_s: f64) -> Readings {
        if dt_s > 0.0 {
            let n = self.cfg.substeps.max(1);
            let h = dt_s / n as f64;
            for _ in 0..n {
                self.substep(h);
            }
        }
        self.read(dt_s)
    }

    /// The waypoint to drive to now with its field-frame offset `(dx, dy, dist)`, or `None`
    /// while the robot must stand (no route, dwelling, or just arrived).
    fn route_target(&mut self, h: f64) -> Option<(Waypoint, f64, f64, f64)> {
        if self.route.is_empty() {
            return None;
        }
        if self.dwell_left_s > 0.0 {
            self.dwell_left_s -= h;
            return None;
        }
        let wp = self.route[self.target];
        let p = self.truth.pose;
        let (dx, dy) = (wp.x_m - p.x_m, wp.y_m - p.y_m);
        let dist = dx.hypot(dy);
        if dist < 0.25 {
            self.dwell_left_s = wp.dwell_s;
            self.target = (self.target + 1) % self.route.len();
            return None;
        }
        Some((wp, dx, dy, dist))
    }

    /// The speed that still stops at a waypoint that dwells, `dist` ahead.
    fn stop_speed_mps(&self, wp: &Waypoint, dist: f64) -> f64 {
        if wp.dwell_s > 0.0 {
            (2.0 * self.cfg.max_accel_mps2 * 0.6 * (dist - 0.2).max(0.0)).sqrt()
        } else {
            self.cfg.max_speed_mps
        }
    }

    fn command(&mut self, h: f64) -> (f64, f64) {
        let Some((wp, dx, dy, dist)) = self.route_target(h) else {
            return (0.0, 0.0);
        };
        let p = self.truth.pose;
        let err = angle::wrap(dy.atan2(dx) - p.yaw_rad);
        let omega = (3.0 * err).clamp(-self.cfg.max_turn_rate_rad_s, self.cfg.max_turn_rate_rad_s);
        // Slow down for sharp heading errors and near stops that dwell.
        let v_stop = self.stop_speed_mps(&wp, dist);
        let v = self.cfg.max_speed_mps.min(v_stop) * err.cos().max(0.0).powi(2);
        (v, omega)
    }

    fn substep(&mut self, h: f64) {
        if self.swerve.is_some() {
            self.substep_swerve(h);
            return;
        }
        let (v_cmd, omega_cmd) = self.command(h);
        // Acceleration-limited speed; the turn rate follows quickly.
        let dv = (v_cmd - self.truth.v_mps)
            .clamp(-self.cfg.max_accel_mps2 * h, self.cfg.max_accel_mps2 * h);
        let v = self.truth.v_mps + dv;
        let omega =
            self.truth.omega_rad_s + (omega_cmd - self.truth.omega_rad_s) * (h / 0.08).min(1.0);
        self.accel_mps2 = dv / h;

        let p = self.truth.pose;
        let mid_yaw = p.yaw_rad + 0.5 * omega * h;
        let pose = Pose2d::new(
            (p.x_m + v * h * mid_yaw.cos()).clamp(0.0, FIELD_LENGTH_M),
            (p.y_m + v * h * mid_yaw.sin()).clamp(0.0, FIELD_WIDTH_M),
            p.yaw_rad + omega * h,
        );
        let pose = self.shove(pose, h);
        self.truth = Truth {
            pose,
            v_mps: v,
            vy_mps: 0.0,
            omega_rad_s: omega,
        };

        // Encoders: true wheel travel, scaled, plus slip that grows with acceleration.
        let half = 0.5 * self.cfg.track_width_m;
        let (dl, dr) = ((v - omega * half) * h, (v + omega * half) * h);
        let slip = 1.0 + self.cfg.slip_per_accel * self.accel_mps2.abs();
        let scale = 1.0 + self.cfg.wheel_scale_error;
        self.left_meas_m += dl * scale * slip;
        self.right_meas_m += dr * scale * slip;

        self.gyro_substep(omega, h);
        self.t_s += h;
    }

    /// A shove: a smooth sideways (robot-frame y) displacement of `pose` the wheels never
    /// register; sets the shove's velocity and acceleration for the accelerometer. The result is
    /// kept on the field.
    fn shove(&mut self, mut pose: Pose2d, h: f64) -> Pose2d {
        self.shove_accel_mps2 = 0.0;
        self.shove_vel_mps = 0.0;
        const SHOVE_S: f64 = 0.3;
        for c in &self.cfg.collisions {
            let tau = self.t_s - c.t_s;
            if (0.0..SHOVE_S).contains(&tau) {
                // Displacement profile (1 − cos)/2 over the shove: velocity and accel follow.
                let w = core::f64::consts::PI / SHOVE_S;
                let vel = c.lateral_m * 0.5 * w * (w * tau).sin();
                self.shove_accel_mps2 += c.lateral_m * 0.5 * w * w * (w * tau).cos();
                self.shove_vel_mps += vel;
                pose.x_m -= vel * h * pose.yaw_rad.sin();
                pose.y_m += vel * h * pose.yaw_rad.cos();
            }
        }
        pose.x_m = pose.x_m.clamp(0.0, FIELD_LENGTH_M);
        pose.y_m = pose.y_m.clamp(0.0, FIELD_WIDTH_M);
        pose
    }

    /// Gyro: its yaw integrator accumulates the true rotation plus a drifting bias.
    fn gyro_substep(&mut self, omega_rad_s: f64, h: f64) {
        let walk = Normal::new(0.0, self.cfg.gyro_bias_walk_rad_s_per_sqrt_s * h.sqrt()).unwrap();
        self.gyro_bias_rad_s += walk.sample(&mut self.rng);
        self.gyro_yaw_rad += (omega_rad_s + self.gyro_bias_rad_s) * h;
    }

    /// One physics sub-step of a swerve robot: a holonomic route follower (translation toward
    /// the waypoint, heading toward the aim point), limited by what the modules can do.
    fn substep_swerve(&mut self, h: f64) {
        let target = self
            .route_target(h)
            .map(|(wp, dx, dy, dist)| (self.stop_speed_mps(&wp, dist), dx / dist, dy / dist));
        let pose = self.truth.pose;
        let sw = self.swerve.as_mut().expect("a swerve robot");
        let motion = sw.substep(&self.cfg, pose, target, h);
        let pose = self.shove(motion.pose, h);
        self.truth = Truth {
            pose,
            v_mps: motion.body_vel_mps[0],
            vy_mps: motion.body_vel_mps[1],
            omega_rad_s: motion.omega_rad_s,
        };
        self.gyro_substep(motion.mean_omega_rad_s, h);
        self.t_s += h;
    }

    fn read(&mut self, dt_s: f64) -> Readings {
        let q = self.cfg.encoder_resolution_m;
        let quant = |d: f64| (d / q).round() * q;
        let yaw_n = Normal::new(0.0, self.cfg.gyro_yaw_noise_rad).unwrap();
        let rate_n = Normal::new(0.0, self.cfg.gyro_rate_noise_rad_s).unwrap();
        let acc_n = Normal::new(0.0, self.cfg.accel_noise_m_s2).unwrap();
        let half = 0.5 * self.cfg.track_width_m;
        let t = self.truth;
        let scale = 1.0 + self.cfg.wheel_scale_error;
        let _ = dt_s;
        // The drive's own acceleration in the robot frame: the body-frame velocity's rate plus
        // ω × v (a differential robot: its speed's rate, and the centripetal v·ω on y).
        let drive_accel_mps2 = match &self.swerve {
            Some(sw) => sw.body_accel_mps2(),
            None => [self.accel_mps2, t.v_mps * t.omega_rad_s],
        };
        let yaw_rad = self.gyro_yaw_rad + yaw_n.sample(&mut self.rng);
        let rate_rad_s = [
            rate_n.sample(&mut self.rng),
            rate_n.sample(&mut self.rng),
            t.omega_rad_s + self.gyro_bias_rad_s + rate_n.sample(&mut self.rng),
        ];
        // Specific force in the robot frame (x forward, y left, z up): the drive's, plus a
        // shove's (its rate on y, −ω·v_y on x), plus gravity's reaction on z.
        let accel_m_s2 = [
            drive_accel_mps2[0] - t.omega_rad_s * self.shove_vel_mps + acc_n.sample(&mut self.rng),
            drive_accel_mps2[1] + self.shove_accel_mps2 + acc_n.sample(&mut self.rng),
            9.81 + acc_n.sample(&mut self.rng),
        ];
        let drive = match &self.swerve {
            Some(sw) => sw.reading(&self.cfg, &mut self.rng),
            None => DriveReading::Differential {
                left_m: quant(self.left_meas_m),
                right_m: quant(self.right_meas_m),
                left_mps: (t.v_mps - t.omega_rad_s * half) * scale
                    + self.rng.random_range(-0.01..0.01),
                right_mps: (t.v_mps + t.omega_rad_s * half) * scale
                    + self.rng.random_range(-0.01..0.01),
            },
        };
        Readings {
            yaw_rad,
            rate_rad_s,
            accel_m_s2,
            drive,
        }
    }
}

/// Camera pose fixes as an AprilTag camera on the robot would deliver them: taken from ground
/// truth at the exposure instant, noisy (more so far from the tags), delivered 30–120 ms late,
/// sometimes wrong (a misread or flipped single-tag solve), and absent for seconds at a time
/// (no tag in view).
#[derive(Clone, Debug)]
pub struct VisionConfig {
    pub seed: u64,
    pub fps: f64,
    pub latency_min_s: f64,
    pub latency_max_s: f64,
    /// Position noise: σ = base + per_m × distance to the nearest field wall's tags (approximated
    /// by the distance to the nearer alliance wall).
    pub sigma_base_m: f64,
    pub sigma_per_m: f64,
    pub sigma_yaw_rad: f64,
    /// Share of fixes that are wrong by 0.5–2 m.
    pub outlier_ratio: f64,
    /// Gaps: on average every `gap_every_s` seconds, no fixes for `gap_min_s`–`gap_max_s`.
    pub gap_every_s: f64,
    pub gap_min_s: f64,
    pub gap_max_s: f64,
}

impl Default for VisionConfig {
    fn default() -> Self {
        Self {
            seed: 7,
            fps: 30.0,
            latency_min_s: 0.030,
            latency_max_s: 0.120,
            sigma_base_m: 0.02,
            sigma_per_m: 0.01,
            sigma_yaw_rad: 0.02,
            outlier_ratio: 0.03,
            gap_every_s: 15.0,
            gap_min_s: 1.0,
            gap_max_s: 4.0,
        }
    }
}

/// A fix waiting to be delivered.
#[derive(Clone, Copy, Debug)]
pub struct SimFix {
    pub exposure_s: f64,
    pub deliver_at_s: f64,
    pub pose: Pose2d,
    /// The σ the "camera pipeline" reports (honest for good fixes; outliers don't know they are).
    pub sigma_xy_m: f64,
    pub sigma_yaw_rad: f64,
    pub is_outlier: bool,
}

pub struct VisionSim {
    cfg: VisionConfig,
    rng: StdRng,
    next_frame_s: f64,
    gap_until_s: f64,
}

impl VisionSim {
    pub fn new(cfg: VisionConfig) -> Self {
        Self {
            rng: StdRng::seed_from_u64(cfg.seed),
            cfg,
            next_frame_s: 0.0,
            gap_until_s: 0.0,
        }
    }

    /// Called every tick with the current truth; returns a fix if a frame was exposed now.
    pub fn capture(&mut self, t_s: f64, truth: Pose2d) -> Option<SimFix> {
        if t_s < self.next_frame_s {
            return None;
        }
        self.next_frame_s = t_s + 1.0 / self.cfg.fps;
        if t_s < self.gap_until_s {
            return None;
        }
        if self.rng.random::<f64>() < 1.0 / (self.cfg.gap_every_s * self.cfg.fps) {
            self.gap_until_s = t_s
                + self
                    .rng
                    .random_range(self.cfg.gap_min_s..self.cfg.gap_max_s);
            return None;
        }
        let wall_dist = truth.x_m.min(FIELD_LENGTH_M - truth.x_m).max(0.5);
        let sigma = self.cfg.sigma_base_m + self.cfg.sigma_per_m * wall_dist;
        let n = Normal::new(0.0, 1.0).unwrap();
        let mut pose = Pose2d::new(
            truth.x_m + sigma * n.sample(&mut self.rng),
            truth.y_m + sigma * n.sample(&mut self.rng),
            truth.yaw_rad + self.cfg.sigma_yaw_rad * n.sample(&mut self.rng),
        );
        let is_outlier = self.rng.random::<f64>() < self.cfg.outlier_ratio;
        if is_outlier {
            let r = self.rng.random_range(0.5..2.0);
            let a = self.rng.random_range(0.0..core::f64::consts::TAU);
            pose.x_m += r * a.cos();
            pose.y_m += r * a.sin();
            pose.yaw_rad += self.rng.random_range(-0.5..0.5);
        }
        let latency = self
            .rng
            .random_range(self.cfg.latency_min_s..self.cfg.latency_max_s);
        Some(SimFix {
            exposure_s: t_s,
            deliver_at_s: t_s + latency,
            pose,
            sigma_xy_m: sigma,
            sigma_yaw_rad: self.cfg.sigma_yaw_rad,
            is_outlier,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use phil_fusion::kinematics::{fit_modules, module_displacement};
    use phil_wire::ModuleState;

    #[test]
    fn robot_stays_on_the_field_and_visits_the_route() {
        let mut sim = Simulator::new(SimConfig::default());
        let mut max_speed: f64 = 0.0;
        let mut min_x = f64::MAX;
        let mut max_x: f64 = 0.0;
        for _ in 0..(150 * 100) {
            sim.step(0.01);
            let t = sim.truth();
            assert!((0.0..=FIELD_LENGTH_M).contains(&t.pose.x_m));
            assert!((0.0..=FIELD_WIDTH_M).contains(&t.pose.y_m));
            max_speed = max_speed.max(t.v_mps);
            min_x = min_x.min(t.pose.x_m);
            max_x = max_x.max(t.pose.x_m);
        }
        assert!(max_speed > 3.0, "robot never got up to speed: {max_speed}");
        assert!(max_x - min_x > 9.0, "route covers only x {min_x}..{max_x}");
    }

    #[test]
    fn encoders_and_gyro_follow_truth_with_the_configured_errors() {
        let cfg = SimConfig::default();
        let mut sim = Simulator::new(cfg.clone());
        let mut last = None;
        let mut true_dist = 0.0;
        let mut prev = sim.truth().pose;
        for _ in 0..2000 {
            last = Some(sim.step(0.01));
            let p = sim.truth().pose;
            true_dist += (p.x_m - prev.x_m).hypot(p.y_m - prev.y_m);
            prev = p;
        }
        let r = last.unwrap();
        let DriveReading::Differential {
            left_m, right_m, ..
        } = r.drive
        else {
            panic!("differential expected")
        };
        let meas = 0.5 * (left_m + right_m);
        let ratio = meas / true_dist;
        assert!(
            ratio > 1.0 && ratio < 1.05,
            "encoder/true distance ratio {ratio}"
        );
        let yaw_err = angle::wrap(r.yaw_rad - sim.truth().pose.yaw_rad);
        assert!(yaw_err.abs() < 0.2, "gyro drifted {yaw_err} rad in 20 s");
    }

    #[test]
    fn collisions_move_the_robot_without_the_wheels_seeing_it() {
        let cfg = SimConfig {
            collisions: vec![Collision {
                t_s: 1.0,
                lateral_m: 0.4,
            }],
            ..SimConfig::default()
        };
        // Parked: a route that is a single long dwell where the robot already is.
        let start = Simulator::new(cfg.clone()).start_pose();
        let route = vec![Waypoint {
            x_m: start.x_m,
            y_m: start.y_m,
            dwell_s: 100.0,
        }];
        let mut sim = Simulator::with_route(cfg, route);
        let mut peak_lateral_accel: f64 = 0.0;
        let mut last = None;
        for _ in 0..200 {
            let r = sim.step(0.01);
            peak_lateral_accel = peak_lateral_accel.max(r.accel_m_s2[1].abs());
            last = Some(r);
        }
        let p = sim.truth().pose;
        // Start heading is 0, so robot-frame +y is field +y.
        assert!((p.y_m - start.y_m - 0.4).abs() < 0.01, "moved to {p:?}");
        let DriveReading::Differential {
            left_m, right_m, ..
        } = last.unwrap().drive
        else {
            panic!()
        };
        assert!(
            left_m.abs() < 1e-3 && right_m.abs() < 1e-3,
            "wheels saw {left_m} {right_m}"
        );
        assert!(
            peak_lateral_accel > 5.0,
            "accelerometer saw only {peak_lateral_accel} m/s²"
        );
    }

    #[test]
    fn vision_fixes_are_late_noisy_sometimes_wrong_and_gappy() {
        let mut v = VisionSim::new(VisionConfig::default());
        let truth = Pose2d::new(4.0, 4.0, 0.3);
        let mut fixes = Vec::new();
        let mut t = 0.0;
        while t < 150.0 {
            if let Some(f) = v.capture(t, truth) {
                fixes.push(f);
            }
            t += 0.01;
        }
        let expected = 150.0 * 30.0;
        assert!(fixes.len() > (0.5 * expected) as usize && fixes.len() < expected as usize);
        let outliers = fixes.iter().filter(|f| f.is_outlier).count();
        assert!(outliers > 0 && outliers < fixes.len() / 10);
        for f in &fixes {
            let lat = f.deliver_at_s - f.exposure_s;
            assert!((0.03..=0.12).contains(&lat));
        }
        // Gaps of ≥ 1 s exist.
        let longest = fixes
            .windows(2)
            .map(|w| w[1].exposure_s - w[0].exposure_s)
            .fold(0.0, f64::max);
        assert!(longest >= 1.0, "longest gap {longest} s");
    }

    #[test]
    fn same_seed_same_run() {
        let mut a = Simulator::new(SimConfig::default());
        let mut b = Simulator::new(SimConfig::default());
        for _ in 0..500 {
            let (ra, rb) = (a.step(0.01), b.step(0.01));
            assert_eq!(ra.yaw_rad, rb.yaw_rad);
        }
    }

    fn swerve() -> SimConfig {
        SimConfig {
            drive: Drivetrain::Swerve,
            ..SimConfig::default()
        }
    }

    /// Errors off: exact encoders, no slip, no collisions.
    fn exact_swerve() -> SimConfig {
        SimConfig {
            wheel_scale_error: 0.0,
            slip_per_accel: 0.0,
            encoder_resolution_m: 1e-9,
            steer_resolution_rad: 1e-9,
            collisions: vec![],
            ..swerve()
        }
    }

    fn modules_of(r: &Readings) -> Vec<ModuleState> {
        let DriveReading::Modules { count, modules } = r.drive else {
            panic!("module states expected, got {:?}", r.drive)
        };
        modules[..count as usize].to_vec()
    }

    /// Dead reckons the module readings (displacements → least-squares rigid motion →
    /// mid-heading composition) for `duration_s`; returns the odometry pose, the sim, the
    /// distance the odometry and the truth travelled, and the largest fit residual (m/s).
    fn module_odometry(cfg: SimConfig, duration_s: f64) -> (Pose2d, Simulator, f64, f64, f64) {
        let positions = cfg.module_positions_m.clone();
        let mut sim = Simulator::new(cfg);
        let mut prev = modules_of(&sim.step(0.0));
        let mut odo = sim.start_pose();
        let (mut odo_path, mut true_path, mut worst_residual) = (0.0, 0.0, 0.0f64);
        let mut last_truth = sim.truth().pose;
        for _ in 0..(duration_s / 0.01).round() as usize {
            let now = modules_of(&sim.step(0.01));
            let disp: Vec<[f64; 2]> = prev
                .iter()
                .zip(&now)
                .map(|(a, b)| module_displacement(a, b))
                .collect();
            let fit = fit_modules(&positions, &disp).expect("four modules fit");
            worst_residual = worst_residual.max(fit.residual_rms_m / 0.01);
            let t = fit.twist;
            let mid = odo.yaw_rad + 0.5 * t.dtheta_rad;
            let (s, c) = mid.sin_cos();
            odo = Pose2d::new(
                odo.x_m + t.dx_m * c - t.dy_m * s,
                odo.y_m + t.dx_m * s + t.dy_m * c,
                odo.yaw_rad + t.dtheta_rad,
            );
            odo_path += t.dx_m.hypot(t.dy_m);
            let p = sim.truth().pose;
            true_path += (p.x_m - last_truth.x_m).hypot(p.y_m - last_truth.y_m);
            last_truth = p;
            prev = now;
        }
        (odo, sim, odo_path, true_path, worst_residual)
    }

    #[test]
    fn swerve_drives_the_route_holonomically() {
        let cfg = swerve();
        let mut sim = Simulator::new(cfg.clone());
        let (mut moving_s, mut strafing_s, mut crabbing_s, mut turning_s) = (0.0, 0.0, 0.0, 0.0);
        let (mut max_speed, mut min_x, mut max_x) = (0.0f64, f64::MAX, 0.0f64);
        let mut backwards_s = 0.0;
        // Standing with no module turning: the estimator learns its IMU's noise floor then.
        let (mut still_s, mut longest_still_s) = (0.0, 0.0f64);
        let mut prev = modules_of(&sim.step(0.0));
        for _ in 0..(150 * 100) {
            let r = sim.step(0.01);
            let t = sim.truth();
            let now = modules_of(&r);
            if prev
                .iter()
                .zip(&now)
                .all(|(a, b)| a.distance_m == b.distance_m)
            {
                still_s += 0.01;
                longest_still_s = longest_still_s.max(still_s);
            } else {
                still_s = 0.0;
            }
            prev = now;
            assert!((0.0..=FIELD_LENGTH_M).contains(&t.pose.x_m));
            assert!((0.0..=FIELD_WIDTH_M).contains(&t.pose.y_m));
            let speed = t.v_mps.hypot(t.vy_mps);
            max_speed = max_speed.max(speed);
            min_x = min_x.min(t.pose.x_m);
            max_x = max_x.max(t.pose.x_m);
            if speed > 0.5 {
                moving_s += 0.01;
                // Sideways speed, travel off the heading, and turning while driving: what a
                // differential robot cannot do.
                strafing_s += 0.01 * (t.vy_mps.abs() > 0.5) as u8 as f64;
                crabbing_s += 0.01 * (t.vy_mps.atan2(t.v_mps).abs() > 0.8) as u8 as f64;
                turning_s += 0.01 * (t.omega_rad_s.abs() > 1.0) as u8 as f64;
            }
            let modules = modules_of(&r);
            assert_eq!(modules.len(), 4);
            for m in &modules {
                assert!(
                    m.angle_rad > -core::f64::consts::PI && m.angle_rad <= core::f64::consts::PI,
                    "module angle {} not wrapped",
                    m.angle_rad
                );
                backwards_s += 0.01 * (m.speed_mps < -1.0) as u8 as f64;
            }
        }
        assert!(max_speed > 3.0, "robot never got up to speed: {max_speed}");
        assert!(max_x - min_x > 9.0, "route covers only x {min_x}..{max_x}");
        assert!(
            strafing_s > 0.3 * moving_s && crabbing_s > 0.3 * moving_s,
            "of {moving_s:.0} s moving, {strafing_s:.0} s strafing, {crabbing_s:.0} s off heading"
        );
        assert!(
            turning_s > 10.0,
            "turned while driving for {turning_s:.1} s"
        );
        assert!(
            backwards_s > 5.0,
            "modules drove backwards (flipped) for {backwards_s:.1} module-seconds"
        );
        assert!(
            longest_still_s > 1.2,
            "the robot never stood still longer than {longest_still_s:.2} s"
        );
    }

    #[test]
    fn swerve_modules_follow_truth_with_the_configured_errors() {
        // Errors off: the module odometry is the true motion (up to the 10 ms discretisation).
        let (odo, sim, odo_path, true_path, residual) = module_odometry(exact_swerve(), 60.0);
        let p = sim.truth().pose;
        let err = (odo.x_m - p.x_m).hypot(odo.y_m - p.y_m);
        let yaw_err = angle::wrap(odo.yaw_rad - p.yaw_rad);
        assert!(true_path > 80.0, "drove only {true_path} m");
        assert!(
            err < 0.01,
            "exact modules off by {err} m after {true_path:.0} m"
        );
        assert!(yaw_err.abs() < 0.002, "exact modules off by {yaw_err} rad");
        assert!((odo_path / true_path - 1.0).abs() < 1e-4);
        assert!(residual < 0.03, "exact modules disagree by {residual} m/s");

        // The default errors (no collisions): the modules read the scale error plus slip, never
        // less, and slip makes them disagree a little with one rigid motion.
        let cfg = SimConfig {
            collisions: vec![],
            ..swerve()
        };
        let scale = cfg.wheel_scale_error;
        let (odo, mut sim, odo_path, true_path, residual) = module_odometry(cfg, 60.0);
        let ratio = odo_path / true_path;
        assert!(
            ratio > 1.0 + 0.9 * scale && ratio < 1.0 + scale + 0.02,
            "module/true distance ratio {ratio}"
        );
        assert!(
            residual > 0.02 && residual < 0.1,
            "worst module disagreement {residual} m/s"
        );
        let p = sim.truth().pose;
        let err = (odo.x_m - p.x_m).hypot(odo.y_m - p.y_m);
        assert!(
            err > 0.1 && err < 0.05 * true_path,
            "module odometry off by {err} m after {true_path:.0} m"
        );
        let yaw_err = angle::wrap(sim.step(0.0).yaw_rad - p.yaw_rad);
        assert!(yaw_err.abs() < 0.2, "gyro drifted {yaw_err} rad in 60 s");
    }

    #[test]
    fn swerve_slip_appears_only_under_acceleration() {
        // Strafe-free straight run along +x at a held heading: every module reads the robot's
        // own travel, so each tick's reading over the true travel is the slip factor.
        let run = |slip_per_accel: f64| {
            let cfg = SimConfig {
                slip_per_accel,
                aim_points_m: vec![],
                ..exact_swerve()
            };
            let start = Simulator::new(cfg.clone()).start_pose();
            let route = vec![Waypoint {
                x_m: start.x_m + 6.0,
                y_m: start.y_m,
                dwell_s: 100.0,
            }];
            let mut sim = Simulator::with_route(cfg, route);
            let mut prev = modules_of(&sim.step(0.0));
            let (mut prev_x, mut prev_v) = (start.x_m, 0.0);
            // (true acceleration, each module's read / true travel) per moving tick.
            let mut ticks = Vec::new();
            for _ in 0..400 {
                let now = modules_of(&sim.step(0.01));
                let t = sim.truth();
                assert_eq!(t.omega_rad_s, 0.0);
                assert_eq!(t.pose.yaw_rad, start.yaw_rad);
                let travel = t.pose.x_m - prev_x;
                if travel > 1e-3 {
                    let reads: Vec<f64> = prev
                        .iter()
                        .zip(&now)
                        .map(|(a, b)| (b.distance_m - a.distance_m) / travel)
                        .collect();
                    ticks.push(((t.v_mps - prev_v) / 0.01, reads));
                }
                (prev_x, prev_v, prev) = (t.pose.x_m, t.v_mps, now);
            }
            ticks
        };
        let cfg = SimConfig::default();
        let (hard, extra) = (
            0.9 * cfg.max_accel_mps2,
            cfg.slip_per_accel * cfg.max_accel_mps2,
        );
        let slipping = run(cfg.slip_per_accel);
        let (mut cruising, mut accelerating) = (0, 0);
        for (accel, reads) in &slipping {
            for read in reads {
                if *accel == 0.0 {
                    cruising += 1;
                    assert!(
                        (read - 1.0).abs() < 1e-6,
                        "read {read} of the travel cruising"
                    );
                } else if accel.abs() > hard {
                    accelerating += 1;
                    assert!(
                        read - 1.0 > 0.5 * extra && read - 1.0 < 1.5 * extra,
                        "read {read} of the travel at {accel} m/s²"
                    );
                }
            }
        }
        assert!(
            cruising > 100 && accelerating > 100,
            "{cruising} {accelerating}"
        );
        // Without slip, hard acceleration reads the true travel too.
        for (_, reads) in run(0.0) {
            assert!(reads.iter().all(|r| (r - 1.0).abs() < 1e-6), "{reads:?}");
        }
    }

    #[test]
    fn swerve_collisions_move_the_robot_without_the_modules_seeing_it() {
        let cfg = SimConfig {
            collisions: vec![Collision {
                t_s: 1.0,
                lateral_m: 0.4,
            }],
            aim_points_m: vec![],
            ..swerve()
        };
        let start = Simulator::new(cfg.clone()).start_pose();
        let route = vec![Waypoint {
            x_m: start.x_m,
            y_m: start.y_m,
            dwell_s: 100.0,
        }];
        let mut sim = Simulator::with_route(cfg, route);
        let mut peak_lateral_accel: f64 = 0.0;
        let mut last = None;
        for _ in 0..200 {
            let r = sim.step(0.01);
            peak_lateral_accel = peak_lateral_accel.max(r.accel_m_s2[1].abs());
            last = Some(r);
        }
        let p = sim.truth().pose;
        assert!((p.y_m - start.y_m - 0.4).abs() < 0.01, "moved to {p:?}");
        for m in modules_of(&last.unwrap()) {
            assert!(m.distance_m.abs() < 1e-3, "a module saw {m:?}");
        }
        assert!(
            peak_lateral_accel > 5.0,
            "accelerometer saw only {peak_lateral_accel} m/s²"
        );
    }

    #[test]
    fn swerve_accelerometer_reads_the_robot_frame_acceleration() {
        // Accelerometer noise off: its readings, rotated to the field and integrated, give the
        // true velocity (up to the 10 ms sampling of a changing acceleration).
        let mut sim = Simulator::new(SimConfig {
            accel_noise_m_s2: 0.0,
            collisions: vec![],
            ..swerve()
        });
        let mut vel = [0.0f64; 2];
        let mut worst: f64 = 0.0;
        for _ in 0..2000 {
            let r = sim.step(0.01);
            let t = sim.truth();
            let (s, c) = t.pose.yaw_rad.sin_cos();
            let [ax, ay, _] = r.accel_m_s2;
            vel[0] += (c * ax - s * ay) * 0.01;
            vel[1] += (s * ax + c * ay) * 0.01;
            let truth = [c * t.v_mps - s * t.vy_mps, s * t.v_mps + c * t.vy_mps];
            worst = worst.max((vel[0] - truth[0]).hypot(vel[1] - truth[1]));
        }
        assert!(worst < 0.1, "integrated accelerometer off by {worst} m/s");
    }

    #[test]
    fn swerve_same_seed_same_run() {
        let mut a = Simulator::new(swerve());
        let mut b = Simulator::new(swerve());
        let mut c = Simulator::new(SimConfig {
            seed: 1,
            ..swerve()
        });
        let mut differs = false;
        for _ in 0..3000 {
            let (ra, rb, rc) = (a.step(0.01), b.step(0.01), c.step(0.01));
            assert_eq!(ra.drive, rb.drive);
            assert_eq!(
                (ra.yaw_rad, ra.rate_rad_s, ra.accel_m_s2),
                (rb.yaw_rad, rb.rate_rad_s, rb.accel_m_s2)
            );
            assert_eq!(a.truth().pose, b.truth().pose);
            differs |= ra.drive != rc.drive;
        }
        assert!(differs, "another seed read the same");
    }
}
