//! A simulated differential-drive FRC robot: a scripted route on the field, true motion, and the
//! sensor readings a real robot would produce (encoders with scale error, quantisation and slip;
//! a gyro with bias drift and noise; an accelerometer).
//!
//! The simulator is deterministic for a seed. It knows nothing about phil's transport: the demo
//! feeds its readings through the real `phil_rio` client.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

use phil_fusion::angle;
use phil_wire::{DriveReading, Pose2d};

/// The 2026 field (REBUILT), metres.
pub const FIELD_LENGTH_M: f64 = 16.54;
pub const FIELD_WIDTH_M: f64 = 8.07;

/// Noise and error model. Defaults are those of a typical FRC robot: NEO/Falcon integrated
/// encoders on 6" wheels, a Pigeon 2 / navX class IMU.
#[derive(Clone, Debug)]
pub struct SimConfig {
    pub seed: u64,
    /// Distance between the left and right wheel contact lines.
    pub track_width_m: f64,
    pub max_speed_mps: f64,
    pub max_accel_mps2: f64,
    pub max_turn_rate_rad_s: f64,
    /// Encoders read this much more than the true distance (tread wear, wheel diameter error).
    pub wheel_scale_error: f64,
    /// Encoder resolution.
    pub encoder_resolution_m: f64,
    /// Extra distance read per metre driven per m/s² of acceleration (wheel slip under load).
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
        Self {
            seed: 2026,
            track_width_m: 0.6,
            max_speed_mps: 3.5,
            max_accel_mps2: 4.0,
            max_turn_rate_rad_s: 4.0,
            wheel_scale_error: 0.01,
            encoder_resolution_m: 0.478 / 2048.0,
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

/// Ground truth at one instant.
#[derive(Clone, Copy, Debug, Default)]
pub struct Truth {
    pub pose: Pose2d,
    pub v_mps: f64,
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
    /// True wheel distances and what the encoders have accumulated (with errors).
    left_meas_m: f64,
    right_meas_m: f64,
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
        Self::with_route(cfg, default_route())
    }

    pub fn with_route(cfg: SimConfig, route: Vec<Waypoint>) -> Self {
        let rng = StdRng::seed_from_u64(cfg.seed);
        let start = Pose2d::new(2.4, 4.0, 0.0);
        Self {
            gyro_bias_rad_s: cfg.gyro_bias_rad_s,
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

    fn command(&mut self, h: f64) -> (f64, f64) {
        if self.route.is_empty() {
            return (0.0, 0.0);
        }
        if self.dwell_left_s > 0.0 {
            self.dwell_left_s -= h;
            return (0.0, 0.0);
        }
        let wp = self.route[self.target];
        let p = self.truth.pose;
        let (dx, dy) = (wp.x_m - p.x_m, wp.y_m - p.y_m);
        let dist = dx.hypot(dy);
        if dist < 0.25 {
            self.dwell_left_s = wp.dwell_s;
            self.target = (self.target + 1) % self.route.len();
            return (0.0, 0.0);
        }
        let err = angle::wrap(dy.atan2(dx) - p.yaw_rad);
        let omega = (3.0 * err).clamp(-self.cfg.max_turn_rate_rad_s, self.cfg.max_turn_rate_rad_s);
        // Slow down for sharp heading errors and near stops that dwell.
        let stop_ahead = wp.dwell_s > 0.0;
        let v_stop = if stop_ahead {
            (2.0 * self.cfg.max_accel_mps2 * 0.6 * (dist - 0.2).max(0.0)).sqrt()
        } else {
            self.cfg.max_speed_mps
        };
        let v = self.cfg.max_speed_mps.min(v_stop) * err.cos().max(0.0).powi(2);
        (v, omega)
    }

    fn substep(&mut self, h: f64) {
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
        // A shove: a smooth sideways displacement the wheels never register.
        let mut pose = pose;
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
        self.truth = Truth {
            pose,
            v_mps: v,
            omega_rad_s: omega,
        };

        // Encoders: true wheel travel, scaled, plus slip that grows with acceleration.
        let half = 0.5 * self.cfg.track_width_m;
        let (dl, dr) = ((v - omega * half) * h, (v + omega * half) * h);
        let slip = 1.0 + self.cfg.slip_per_accel * self.accel_mps2.abs();
        let scale = 1.0 + self.cfg.wheel_scale_error;
        self.left_meas_m += dl * scale * slip;
        self.right_meas_m += dr * scale * slip;

        // Gyro: its yaw integrator accumulates the true rotation plus a drifting bias.
        let walk = Normal::new(0.0, self.cfg.gyro_bias_walk_rad_s_per_sqrt_s * h.sqrt()).unwrap();
        self.gyro_bias_rad_s += walk.sample(&mut self.rng);
        self.gyro_yaw_rad += (omega + self.gyro_bias_rad_s) * h;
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
        Readings {
            yaw_rad: self.gyro_yaw_rad + yaw_n.sample(&mut self.rng),
            rate_rad_s: [
                rate_n.sample(&mut self.rng),
                rate_n.sample(&mut self.rng),
                t.omega_rad_s + self.gyro_bias_rad_s + rate_n.sample(&mut self.rng),
            ],
            // Specific force in the robot frame (x forward, y left, z up): the body-frame
            // velocity's rate plus ω × v (centripetal v·ω on y; −ω·v_y on x while shoved
            // sideways), plus gravity's reaction on z.
            accel_m_s2: [
                self.accel_mps2 - t.omega_rad_s * self.shove_vel_mps + acc_n.sample(&mut self.rng),
                t.v_mps * t.omega_rad_s + self.shove_accel_mps2 + acc_n.sample(&mut self.rng),
                9.81 + acc_n.sample(&mut self.rng),
            ],
            drive: DriveReading::Differential {
                left_m: quant(self.left_meas_m),
                right_m: quant(self.right_meas_m),
                left_mps: (t.v_mps - t.omega_rad_s * half) * scale
                    + self.rng.random_range(-0.01..0.01),
                right_mps: (t.v_mps + t.omega_rad_s * half) * scale
                    + self.rng.random_range(-0.01..0.01),
            },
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
}
