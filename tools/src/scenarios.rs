//! The scenario suite: robot inputs generated from analytic trajectories (exact truth), each
//! scenario with a stated bound, and the scoring every estimator is judged by.
//!
//! The in-process suite (`tools/tests/scenarios.rs`) feeds [`Scenario::events`] through
//! [`phil_fusion::Feeder`] to `ekf` and `dead_reckoning` and runs WPILib's estimators on the same
//! inputs ([`run_wpilib`], `peers/wpilib_scenarios.py`); an end-to-end test can replay the very
//! same events through the client, UDP and the service and score the poses that come back with
//! [`Scorer`] against [`Scenario::truth_by_stamp`].
//!
//! # Trajectories
//! A trajectory is a chain of pieces, each with a closed form for the pose, the body velocity
//! and yaw rate, the body-frame specific force the IMU feels (at the turning centre), the
//! body-frame travel `∫vx, ∫vy, ∫ω` and the path length:
//!
//! * a straight line at constant body acceleration (no rotation; acceleration along the
//!   velocity), including braking to rest;
//! * constant body velocity and yaw rate (arcs, spins from rest, cruising);
//! * constant body velocity while the yaw rate ramps linearly (into and out of arcs and
//!   S-curves; the position has no closed form there and is integrated by 5-point
//!   Gauss–Legendre on 5 ms panels, accurate to ~1e-13 m);
//! * a spin in place whose yaw rate ramps (spin-up / spin-down);
//! * a *glide*: constant field velocity while the yaw rate is constant (a swerve strafing while
//!   it rotates).
//!
//! FRC-class dynamics: up to 5 m/s, 12 m/s², 720°/s.
//!
//! # Drive readings from the truth
//! * Differential: wheel distances `∫vx ∓ (track/2)·∫ω` (what the wheels roll; a sideways shove
//!   is not in them), wheel speeds `vx ∓ (track/2)·ω`.
//! * Swerve ([`DriveKind::Swerve`]): each module's velocity in the robot frame is `v + ω × r`;
//!   its angle is that velocity's direction and its distance the integrated signed speed along
//!   that angle. Within a piece a module's velocity either stays on one line (straight lines,
//!   arcs, spins: angle constant, distance in closed form, through zero speed too) or turns
//!   continuously without passing through zero (glides: distance by 5-point Gauss–Legendre on
//!   5 ms panels, accurate to ~1e-13 m). The 180° flip convention is the one swerve code uses
//!   (WPILib's `SwerveModuleState.optimize`): when a piece starts, a module whose new direction is
//!   more than 90° from its current angle steers to the opposite direction and drives
//!   backwards (its distance decreases); a module standing still keeps its angle.
//! * Mecanum ([`DriveKind::Mecanum`]): phil has no mecanum-wheel model (a mecanum wheel's encoder
//!   measures one component of its contact point's motion, and `Modules` readings are full 2-D
//!   displacements: reported with fixed roller angles, the rigid fit sees the translation right
//!   but the rotation ×0 or ×2, depending on the roller handedness). So the robot reports each
//!   wheel as a module: its contact point's motion, from the four wheel distances through
//!   WPILib's `MecanumDriveKinematics` and `v + ω × r`, generated here exactly like swerve modules
//!   at the mecanum wheel positions. WPILib gets what a mecanum robot has: the four wheel
//!   distances (`MecanumDrivePoseEstimator`), from the same truth.
//! * Chassis speeds only ([`DriveKind::ChassisSpeeds`]): the body velocity and yaw rate at the
//!   read instant.
//! * IMU: continuous yaw (its zero at the start heading, unless re-zeroed), yaw rate, and the
//!   specific force with gravity when the scenario sends it.
//!
//! # Events
//! The robot reads its sensors at (possibly jittered) loop instants and stamps them; each read
//! is one IMU sample (if the scenario has an IMU) then one drive sample, and a receiver hands each
//! read to the estimator as one batch. Delivery faults (drops, duplicates, swapped pairs) act
//! on the list in delivery order. Stamps are on the co-processor clock, [`BASE_US`] being the
//! trajectory's t = 0, when the start pose is set ([`Scenario::set_pose`]); a replay through the
//! robot client keeps the offsets between stamps and maps `BASE_US` to its own start.
//!
//! # Scoring
//! [`Scorer`] turns (pose, truth) pairs into final / RMSE / max position error and final / max
//! heading error ([`Score`]); [`run`] feeds a scenario to one of phil's estimators in process.
//! Every scenario states its bound as [`Check`]s on phil's estimators. None has absolute fixes,
//! so two rules apply to all of them: [`ekf_vs_dead_reckoning`] (the EKF's final error at most
//! dead reckoning's + 1 mm + 0.5 % of the distance travelled) and [`ekf_vs_wpilib`] (at most
//! WPILib's + 1 mm). [`markdown_table`] is the table in `MEASUREMENTS.md` ("The scenario suite").

use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::fmt::Write as _;
use std::path::Path;
use std::process::Command;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde_json::{Value, json};

use phil_coproc::config::Config;
use phil_fusion::angle::wrap;
use phil_fusion::{DeadReckoning, EkfEstimator, Estimator, EstimatorCounters, Feeder, Input};
use phil_wire::{
    DriveReading, DriveSample, ImuSample, MAX_MODULES, ModuleState, Pose2d, SetPose, Stamp,
    imu_valid,
};

/// Co-processor clock at the trajectory's t = 0 (stamps must not go below 0 under jitter).
pub const BASE_US: u64 = 1_000_000;

/// The rule for scenarios without absolute fixes: `ekf`'s final error may exceed dead
/// reckoning's by at most this...
pub const EKF_VS_DEAD_RECKONING_M: f64 = 0.001;
/// ...plus this fraction of the distance travelled.
pub const EKF_VS_DEAD_RECKONING_FRACTION: f64 = 0.005;
/// `ekf`'s final error may exceed WPILib's estimator's by at most this.
pub const EKF_VS_WPILIB_M: f64 = 0.001;

/// The estimators run in process, by their `[fusion] estimator` names.
pub const ESTIMATORS: [&str; 2] = ["ekf", "dead_reckoning"];

/// What the robot's drivetrain reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DriveKind {
    Differential,
    Swerve,
    /// Reported as modules (see the module docs).
    Mecanum,
    ChassisSpeeds,
}

impl DriveKind {
    pub fn name(self) -> &'static str {
        match self {
            DriveKind::Differential => "differential",
            DriveKind::Swerve => "swerve",
            DriveKind::Mecanum => "mecanum",
            DriveKind::ChassisSpeeds => "chassis_speeds",
        }
    }
}

/// Drivetrain geometry, robot frame (x forward, y left), as in the service's `[drive]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Geometry {
    pub track_width_m: f64,
    /// Module (or mecanum wheel) positions; mecanum order: front left, front right, rear left,
    /// rear right (WPILib's).
    pub module_positions_m: Vec<[f64; 2]>,
}

impl Default for Geometry {
    /// A 0.6 m square robot: the service's default geometry.
    fn default() -> Self {
        let d = Config::default().drive;
        Self {
            track_width_m: d.track_width_m,
            module_positions_m: d.module_positions_m,
        }
    }
}

impl Geometry {
    /// A 0.56 × 0.50 m mecanum chassis.
    pub fn mecanum() -> Self {
        Self {
            module_positions_m: vec![[0.25, 0.28], [0.25, -0.28], [-0.25, 0.28], [-0.25, -0.28]],
            ..Self::default()
        }
    }

    /// The service config with this geometry (everything else at its defaults).
    pub fn config(&self) -> Config {
        let mut c = Config::default();
        c.drive.track_width_m = self.track_width_m;
        c.drive.module_positions_m = self.module_positions_m.clone();
        c
    }
}

// ---------------------------------------------------------------------------- trajectories

/// The robot at one instant.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Truth {
    /// Since the trajectory's start.
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    /// Continuous (unwrapped).
    pub yaw_rad: f64,
    /// Body-frame velocity: forward, left.
    pub v_mps: [f64; 2],
    pub w_rad_s: f64,
    /// Body-frame specific force without gravity (what a level accelerometer at the turning
    /// centre reads, minus g): forward, left.
    pub force_m_s2: [f64; 2],
    /// Body-frame travel `∫vx dt` (m), `∫vy dt` (m), `∫ω dt` (rad): what wheels that do not
    /// slip measure, through the drivetrain's (linear) kinematics.
    pub body_travel: [f64; 3],
    /// Path length of the turning centre.
    pub path_m: f64,
    /// Module (or mecanum contact-point) states at the geometry's positions; distance signed
    /// along the angle, speed at this instant.
    pub modules: [ModuleState; MAX_MODULES],
}

impl Truth {
    pub fn pose(&self) -> Pose2d {
        Pose2d::new(self.x_m, self.y_m, self.yaw_rad)
    }
}

#[derive(Clone, Copy, Debug)]
enum Seg {
    /// Instant change of the body velocity (a hard stop, a step start); yaw rate 0.
    Step { v_mps: [f64; 2] },
    /// Straight line at constant body acceleration (along the velocity), yaw rate 0.
    Accel { dur_s: f64, a_m_s2: [f64; 2] },
    /// Straight line, decelerating to rest over `dur_s`.
    Brake { dur_s: f64 },
    /// Constant body velocity (the current one), yaw rate `w_rad_s` (a step to it).
    Turn { dur_s: f64, w_rad_s: f64 },
    /// Constant body velocity (the current one), the yaw rate ramping linearly to `w_rad_s`.
    TurnRamp { dur_s: f64, w_rad_s: f64 },
    /// Standing still, the yaw rate changing at a constant rate.
    Spin { dur_s: f64, alpha_rad_s2: f64 },
    /// Constant field velocity (the current one), yaw rate `w_rad_s`.
    Glide { dur_s: f64, w_rad_s: f64 },
}

#[derive(Clone, Copy, Debug)]
enum Motion {
    Line { a_m_s2: [f64; 2] },
    Turn { w_rad_s: f64 },
    TurnRamp { alpha_rad_s2: f64 },
    Spin { alpha_rad_s2: f64 },
    Glide { w_rad_s: f64, v_field_mps: [f64; 2] },
}

/// How one module moves within a piece.
#[derive(Clone, Copy, Debug, Default)]
enum ModPlan {
    #[default]
    Still,
    /// Velocity on one line: constant angle (the direction `dir`), signed distance along it.
    Line { dir: [f64; 2] },
    /// Velocity turning continuously, never zero: angle follows it (`sign` −1: flipped).
    Turning { sign: f64 },
}

#[derive(Clone, Debug)]
struct Piece {
    t0_s: f64,
    dur_s: f64,
    start: Truth,
    motion: Motion,
    plans: [ModPlan; MAX_MODULES],
}

fn rot(yaw: f64, v: [f64; 2]) -> [f64; 2] {
    let (s, c) = yaw.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

fn norm(v: [f64; 2]) -> f64 {
    v[0].hypot(v[1])
}

fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-4 {
        1.0 - x * x / 6.0
    } else {
        x.sin() / x
    }
}

/// `∫₀^τ |s0 + s1·t| dt`.
fn abs_linear_integral(s0: f64, s1: f64, tau: f64) -> f64 {
    let f = |t: f64| s0 * t + 0.5 * s1 * t * t;
    if s1 != 0.0 {
        let root = -s0 / s1;
        if root > 0.0 && root < tau {
            return f(root).abs() + (f(tau) - f(root)).abs();
        }
    }
    f(tau).abs()
}

/// 5-point Gauss–Legendre nodes and weights on [-1, 1].
const GL5: [(f64, f64); 5] = [
    (0.0, 0.568_888_888_888_888_9),
    (-0.538_469_310_105_683_1, 0.478_628_670_499_366_5),
    (0.538_469_310_105_683_1, 0.478_628_670_499_366_5),
    (-0.906_179_845_938_664, 0.236_926_885_056_189_1),
    (0.906_179_845_938_664, 0.236_926_885_056_189_1),
];

/// `∫₀^τ f`, 5-point Gauss–Legendre on 5 ms panels (for integrands as smooth as these: ~1e-13).
fn quadrature(tau: f64, f: impl Fn(f64) -> [f64; 2]) -> [f64; 2] {
    const PANEL_S: f64 = 0.005;
    let panels = (tau / PANEL_S).ceil().max(1.0) as usize;
    let h = tau / panels as f64;
    let mut sum = [0.0; 2];
    for k in 0..panels {
        let mid = (k as f64 + 0.5) * h;
        for (x, w) in GL5 {
            let v = f(mid + 0.5 * h * x);
            sum[0] += w * 0.5 * h * v[0];
            sum[1] += w * 0.5 * h * v[1];
        }
    }
    sum
}

impl Piece {
    /// Body velocity and yaw rate at `tau` into the piece.
    fn velocity(&self, tau: f64) -> ([f64; 2], f64) {
        let s = &self.start;
        match self.motion {
            Motion::Line { a_m_s2: a } => ([s.v_mps[0] + a[0] * tau, s.v_mps[1] + a[1] * tau], 0.0),
            Motion::Turn { w_rad_s } => (s.v_mps, w_rad_s),
            Motion::TurnRamp { alpha_rad_s2 } => (s.v_mps, s.w_rad_s + alpha_rad_s2 * tau),
            Motion::Spin { alpha_rad_s2 } => ([0.0; 2], s.w_rad_s + alpha_rad_s2 * tau),
            Motion::Glide {
                w_rad_s,
                v_field_mps,
            } => (rot(-(s.yaw_rad + w_rad_s * tau), v_field_mps), w_rad_s),
        }
    }

    /// Velocity of a point at `r` (robot frame) at `tau`: `v + ω × r`.
    fn point_velocity(&self, r: [f64; 2], tau: f64) -> [f64; 2] {
        let (v, w) = self.velocity(tau);
        [v[0] - w * r[1], v[1] + w * r[0]]
    }

    fn speed_integral(&self, r: [f64; 2], tau: f64) -> f64 {
        quadrature(tau, |t| [norm(self.point_velocity(r, t)), 0.0])[0]
    }

    fn eval(&self, positions: &[[f64; 2]], tau: f64) -> Truth {
        let s = &self.start;
        let mut o = *s;
        o.t_s = s.t_s + tau;
        let (v, w) = self.velocity(tau);
        o.v_mps = v;
        o.w_rad_s = w;
        let d_body: [f64; 3];
        match self.motion {
            Motion::Line { a_m_s2: a } => {
                let d = [
                    s.v_mps[0] * tau + 0.5 * a[0] * tau * tau,
                    s.v_mps[1] * tau + 0.5 * a[1] * tau * tau,
                ];
                let f = rot(s.yaw_rad, d);
                o.x_m += f[0];
                o.y_m += f[1];
                o.force_m_s2 = a;
                d_body = [d[0], d[1], 0.0];
                let dir = if norm(s.v_mps) > 0.0 { s.v_mps } else { a };
                let n = norm(dir).max(1e-300);
                let e = [dir[0] / n, dir[1] / n];
                o.path_m += abs_linear_integral(dot(s.v_mps, e), dot(a, e), tau);
            }
            Motion::Turn { w_rad_s } => {
                let h = 0.5 * w_rad_s * tau;
                let f = rot(s.yaw_rad + h, s.v_mps);
                let k = tau * sinc(h);
                o.x_m += k * f[0];
                o.y_m += k * f[1];
                o.yaw_rad = s.yaw_rad + w_rad_s * tau;
                o.force_m_s2 = [-w_rad_s * v[1], w_rad_s * v[0]];
                d_body = [s.v_mps[0] * tau, s.v_mps[1] * tau, w_rad_s * tau];
                o.path_m += norm(s.v_mps) * tau;
            }
            Motion::TurnRamp { alpha_rad_s2 } => {
                let yaw = |t: f64| s.yaw_rad + s.w_rad_s * t + 0.5 * alpha_rad_s2 * t * t;
                // No closed form (Fresnel integrals): quadrature of the field velocity.
                let f = quadrature(tau, |t| rot(yaw(t), s.v_mps));
                o.x_m += f[0];
                o.y_m += f[1];
                o.yaw_rad = yaw(tau);
                o.force_m_s2 = [-w * v[1], w * v[0]];
                d_body = [s.v_mps[0] * tau, s.v_mps[1] * tau, o.yaw_rad - s.yaw_rad];
                o.path_m += norm(s.v_mps) * tau;
            }
            Motion::Spin { alpha_rad_s2 } => {
                let dyaw = s.w_rad_s * tau + 0.5 * alpha_rad_s2 * tau * tau;
                o.yaw_rad = s.yaw_rad + dyaw;
                o.force_m_s2 = [0.0; 2];
                d_body = [0.0, 0.0, dyaw];
            }
            Motion::Glide {
                w_rad_s,
                v_field_mps,
            } => {
                o.x_m += v_field_mps[0] * tau;
                o.y_m += v_field_mps[1] * tau;
                o.yaw_rad = s.yaw_rad + w_rad_s * tau;
                // dv/dt + ω × v = 0: no acceleration in the field.
                o.force_m_s2 = [0.0; 2];
                let h = 0.5 * w_rad_s * tau;
                let b = rot(-(s.yaw_rad + h), v_field_mps);
                let k = tau * sinc(h);
                d_body = [k * b[0], k * b[1], w_rad_s * tau];
                o.path_m += norm(v_field_mps) * tau;
            }
        }
        for (b, d) in o.body_travel.iter_mut().zip(d_body) {
            *b += d;
        }
        for (i, r) in positions.iter().enumerate().take(MAX_MODULES) {
            let m0 = s.modules[i];
            let u = self.point_velocity(*r, tau);
            o.modules[i] = match self.plans[i] {
                ModPlan::Still => ModuleState {
                    speed_mps: 0.0,
                    ..m0
                },
                ModPlan::Line { dir } => {
                    // ∫u = Δ(∫v) + Δ(∫ω)·(−r_y, r_x).
                    let du = [d_body[0] - d_body[2] * r[1], d_body[1] + d_body[2] * r[0]];
                    ModuleState {
                        distance_m: m0.distance_m + dot(du, dir),
                        angle_rad: dir[1].atan2(dir[0]),
                        speed_mps: dot(u, dir),
                    }
                }
                ModPlan::Turning { sign } => ModuleState {
                    distance_m: m0.distance_m + sign * self.speed_integral(*r, tau),
                    angle_rad: (sign * u[1]).atan2(sign * u[0]),
                    speed_mps: sign * norm(u),
                },
            };
        }
        o
    }

    /// How each module moves in this piece, given where it points at its start.
    fn plan(&mut self, positions: &[[f64; 2]]) {
        for (i, r) in positions.iter().enumerate().take(MAX_MODULES) {
            let prev = self.start.modules[i].angle_rad;
            let prev_dir = [prev.cos(), prev.sin()];
            let u0 = self.point_velocity(*r, 0.0);
            let u1 = self.point_velocity(*r, self.dur_s);
            let turning = match self.motion {
                Motion::Glide { w_rad_s, .. } => w_rad_s != 0.0,
                Motion::TurnRamp { alpha_rad_s2 } => {
                    alpha_rad_s2 != 0.0 && norm(self.start.v_mps) > 0.0
                }
                _ => false,
            };
            self.plans[i] = if turning {
                let slowest = (0..=1000)
                    .map(|k| norm(self.point_velocity(*r, self.dur_s * k as f64 / 1000.0)))
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    slowest > 0.05,
                    "a gliding module must not pass through zero speed ({slowest} m/s)"
                );
                ModPlan::Turning {
                    sign: if dot(u0, prev_dir) < 0.0 { -1.0 } else { 1.0 },
                }
            } else {
                let u = if norm(u0) > 1e-9 { u0 } else { u1 };
                if norm(u) <= 1e-9 {
                    ModPlan::Still
                } else {
                    let n = norm(u);
                    let mut dir = [u[0] / n, u[1] / n];
                    if dot(dir, prev_dir) < 0.0 {
                        dir = [-dir[0], -dir[1]];
                    }
                    ModPlan::Line { dir }
                }
            };
        }
    }
}

/// A piecewise-analytic trajectory.
#[derive(Clone, Debug)]
struct Traj {
    pieces: Vec<Piece>,
    geometry: Geometry,
    end_s: f64,
}

impl Traj {
    /// From rest at the origin facing `start_yaw`; after the last segment the robot keeps its
    /// velocity, yaw rate 0.
    fn new(start_yaw: f64, geometry: &Geometry, segs: &[Seg]) -> Self {
        let positions = &geometry.module_positions_m[..];
        let mut s = Truth {
            yaw_rad: start_yaw,
            ..Truth::default()
        };
        let mut t = 0.0;
        let mut pieces = Vec::new();
        let mut push = |s: &mut Truth, t: &mut f64, dur_s: f64, motion: Motion| {
            let mut p = Piece {
                t0_s: *t,
                dur_s,
                start: *s,
                motion,
                plans: [ModPlan::Still; MAX_MODULES],
            };
            p.plan(positions);
            *s = p.eval(positions, dur_s);
            *t += dur_s;
            pieces.push(p);
        };
        for seg in segs {
            match *seg {
                Seg::Step { v_mps } => {
                    s.v_mps = v_mps;
                    s.w_rad_s = 0.0;
                }
                Seg::Accel { dur_s, a_m_s2 } => {
                    let cross = s.v_mps[0] * a_m_s2[1] - s.v_mps[1] * a_m_s2[0];
                    assert!(
                        cross.abs() < 1e-9,
                        "acceleration must be along the velocity"
                    );
                    push(&mut s, &mut t, dur_s, Motion::Line { a_m_s2 });
                }
                Seg::Brake { dur_s } => {
                    let a_m_s2 = [-s.v_mps[0] / dur_s, -s.v_mps[1] / dur_s];
                    push(&mut s, &mut t, dur_s, Motion::Line { a_m_s2 });
                    s.v_mps = [0.0; 2]; // exactly, not to rounding
                }
                Seg::Turn { dur_s, w_rad_s } => {
                    push(&mut s, &mut t, dur_s, Motion::Turn { w_rad_s });
                }
                Seg::TurnRamp { dur_s, w_rad_s } => {
                    let alpha_rad_s2 = (w_rad_s - s.w_rad_s) / dur_s;
                    push(&mut s, &mut t, dur_s, Motion::TurnRamp { alpha_rad_s2 });
                    s.w_rad_s = w_rad_s; // exactly, not to rounding
                }
                Seg::Spin {
                    dur_s,
                    alpha_rad_s2,
                } => {
                    assert!(norm(s.v_mps) == 0.0, "spins start from rest");
                    push(&mut s, &mut t, dur_s, Motion::Spin { alpha_rad_s2 });
                }
                Seg::Glide { dur_s, w_rad_s } => {
                    let v_field_mps = rot(s.yaw_rad, s.v_mps);
                    push(
                        &mut s,
                        &mut t,
                        dur_s,
                        Motion::Glide {
                            w_rad_s,
                            v_field_mps,
                        },
                    );
                }
            }
        }
        push(&mut s, &mut t, 1e9, Motion::Turn { w_rad_s: 0.0 });
        let end_s = t - 1e9;
        Self {
            pieces,
            geometry: geometry.clone(),
            end_s,
        }
    }

    fn at(&self, t: f64) -> Truth {
        let i = self.pieces.partition_point(|p| p.t0_s <= t).max(1) - 1;
        let p = &self.pieces[i];
        p.eval(&self.geometry.module_positions_m, (t - p.t0_s).max(0.0))
    }
}

/// 0 → `v` → 0 in a straight line at `a` m/s², with `cruise_s` at `v`.
fn sprint(v: f64, a: f64, cruise_s: f64) -> Vec<Seg> {
    vec![
        Seg::Accel {
            dur_s: v / a,
            a_m_s2: [a, 0.0],
        },
        Seg::Turn {
            dur_s: cruise_s,
            w_rad_s: 0.0,
        },
        Seg::Brake { dur_s: v / a },
    ]
}

fn wait(dur_s: f64) -> Seg {
    Seg::Turn {
        dur_s,
        w_rad_s: 0.0,
    }
}

// ---------------------------------------------------------------------------- inputs

/// One input in delivery order.
#[derive(Clone, Debug)]
pub enum Event {
    Imu(ImuSample),
    /// A drive sample with the truth at the instant it was read; ends a read (a batch).
    Drive(DriveSample, Box<Truth>),
}

/// Delivery faults between the robot and the estimator.
#[derive(Clone, Copy, Debug, Default)]
struct Delivery {
    /// Each sample (IMU or drive) lost with this probability.
    drop: f64,
    /// Each read delivered twice in a row with this probability.
    duplicate: f64,
    /// Each pair of consecutive reads delivered in swapped order with this probability.
    swap: f64,
}

/// How the robot reads and reports its sensors.
#[derive(Clone, Debug)]
struct Gen {
    drive: DriveKind,
    rate_hz: f64,
    /// Extra time after the trajectory ends.
    tail_s: f64,
    /// Read instants are nominal ± this (uniform), stamped as read.
    read_jitter_us: i64,
    /// Stamps are the read instants ± this (uniform).
    stamp_jitter_us: i64,
    /// IMU fields sent (0: no IMU).
    imu_valid: u8,
    /// Sensor noise (gyro, accelerometer), seeded.
    imu_noise: bool,
    seed: u64,
    /// The robot code's encoders restart from 0 at these instants.
    encoder_resets: Vec<f64>,
    /// No samples at all within these spans (robot code restarting).
    gaps: Vec<(f64, f64)>,
    /// The gyro is re-zeroed (reads 0) at these instants.
    gyro_rezero: Vec<f64>,
    /// The IMU sends nothing from this instant on.
    imu_until_s: Option<f64>,
    /// Differential: both wheels' surface speed beyond the ground's (spinning wheels), as
    /// piecewise-linear knots `(t_s, m/s)`, 0 outside; equal times make a step.
    wheel_spin: Vec<(f64, f64)>,
    delivery: Delivery,
}

impl Gen {
    fn new(drive: DriveKind) -> Self {
        Self {
            drive,
            rate_hz: 100.0,
            tail_s: 1.0,
            read_jitter_us: 0,
            stamp_jitter_us: 0,
            imu_valid: imu_valid::YAW | imu_valid::RATE,
            imu_noise: false,
            seed: 1,
            encoder_resets: Vec::new(),
            gaps: Vec::new(),
            gyro_rezero: Vec::new(),
            imu_until_s: None,
            wheel_spin: Vec::new(),
            delivery: Delivery::default(),
        }
    }
}

impl Default for Gen {
    fn default() -> Self {
        Self::new(DriveKind::Differential)
    }
}

fn us(t_s: f64) -> u64 {
    BASE_US + (t_s * 1e6).round() as u64
}

/// `(speed, ∫₀^t speed)` of piecewise-linear knots.
fn piecewise_linear(knots: &[(f64, f64)], t: f64) -> (f64, f64) {
    let (mut speed, mut dist) = (0.0, 0.0);
    for w in knots.windows(2) {
        let ((t0, v0), (t1, v1)) = (w[0], w[1]);
        if t <= t0 || t1 <= t0 {
            continue;
        }
        let te = t.min(t1);
        let ve = v0 + (v1 - v0) * (te - t0) / (t1 - t0);
        dist += 0.5 * (v0 + ve) * (te - t0);
        if t < t1 {
            speed = ve;
        }
    }
    (speed, dist)
}

/// One loop iteration's reads.
struct Read {
    imu: Option<ImuSample>,
    drive: DriveSample,
    truth: Truth,
}

impl Gen {
    fn reading(&self, traj: &Traj, tr: &Truth, t: f64) -> DriveReading {
        let base = self
            .encoder_resets
            .iter()
            .rev()
            .find(|&&z| z <= t)
            .map(|&z| traj.at(z))
            .unwrap_or_default();
        match self.drive {
            DriveKind::Differential => {
                let half = traj.geometry.track_width_m / 2.0;
                let (spin_mps, spin_m) = piecewise_linear(&self.wheel_spin, t);
                let (_, spin_base) = piecewise_linear(&self.wheel_spin, base.t_s);
                let spin_m = if base.t_s > 0.0 {
                    spin_m - spin_base
                } else {
                    spin_m
                };
                let wheel =
                    |b: &Truth, side: f64| b.body_travel[0] + side * half * b.body_travel[2];
                DriveReading::Differential {
                    left_m: wheel(tr, -1.0) - wheel(&base, -1.0) + spin_m,
                    right_m: wheel(tr, 1.0) - wheel(&base, 1.0) + spin_m,
                    left_mps: tr.v_mps[0] - half * tr.w_rad_s + spin_mps,
                    right_mps: tr.v_mps[0] + half * tr.w_rad_s + spin_mps,
                }
            }
            DriveKind::Swerve | DriveKind::Mecanum => {
                assert!(self.wheel_spin.is_empty(), "wheel spin: differential only");
                let n = traj.geometry.module_positions_m.len();
                let mut modules = [ModuleState::default(); MAX_MODULES];
                for ((m, t), b) in modules
                    .iter_mut()
                    .zip(&tr.modules)
                    .zip(&base.modules)
                    .take(n)
                {
                    *m = ModuleState {
                        distance_m: t.distance_m - b.distance_m,
                        ..*t
                    };
                }
                DriveReading::Modules {
                    count: n as u8,
                    modules,
                }
            }
            DriveKind::ChassisSpeeds => DriveReading::ChassisSpeeds {
                vx_mps: tr.v_mps[0],
                vy_mps: tr.v_mps[1],
                omega_rad_s: tr.w_rad_s,
            },
        }
    }

    fn reads(&self, traj: &Traj) -> Vec<Read> {
        let mut rng = StdRng::seed_from_u64(self.seed);
        let period_us = (1e6 / self.rate_hz).round() as i64;
        let end_us = ((traj.end_s + self.tail_s) * 1e6).round() as i64;
        let mut out = Vec::new();
        let mut k: i64 = 0;
        let mut last_read = i64::MIN;
        let gyro_bias = if self.imu_noise { 0.002 } else { 0.0 };
        loop {
            let nominal = k * period_us;
            k += 1;
            if nominal > end_us {
                break;
            }
            let mut read = nominal;
            if self.read_jitter_us > 0 && k > 1 {
                read += rng.random_range(-self.read_jitter_us..=self.read_jitter_us);
            }
            let read = read.max(last_read + 1).max(0);
            last_read = read;
            let t = read as f64 * 1e-6;
            if self.gaps.iter().any(|&(a, b)| t > a && t < b) {
                continue;
            }
            let mut stamp = read;
            if self.stamp_jitter_us > 0 && k > 1 {
                stamp += rng.random_range(-self.stamp_jitter_us..=self.stamp_jitter_us);
            }
            let stamp = Stamp::coproc(BASE_US + stamp.max(0) as u64);
            let tr = traj.at(t);
            let imu_on = self.imu_valid != 0 && self.imu_until_s.is_none_or(|end| t < end);
            let imu = imu_on.then(|| {
                let zero = self
                    .gyro_rezero
                    .iter()
                    .rev()
                    .find(|&&z| z <= t)
                    .map(|&z| traj.at(z).yaw_rad)
                    .unwrap_or(traj.at(0.0).yaw_rad);
                let mut s = ImuSample {
                    stamp,
                    valid: self.imu_valid,
                    yaw_rad: tr.yaw_rad - zero,
                    rate_rad_s: [0.0, 0.0, tr.w_rad_s],
                    accel_m_s2: [tr.force_m_s2[0], tr.force_m_s2[1], 9.80665],
                    temperature_c: 0.0,
                };
                if self.imu_noise {
                    let mut g = || (rng.random::<f64>() - 0.5) * 2.0 * 3f64.sqrt();
                    s.yaw_rad += 0.001 * g();
                    s.rate_rad_s[2] += gyro_bias + 0.005 * g();
                    for a in s.accel_m_s2.iter_mut() {
                        *a += 0.02 * g();
                    }
                }
                s
            });
            let drive = DriveSample {
                stamp,
                reading: self.reading(traj, &tr, t),
            };
            out.push(Read {
                imu,
                drive,
                truth: tr,
            });
        }
        out
    }

    fn events(&self, traj: &Traj) -> Vec<Event> {
        let mut reads = self.reads(traj);
        // Its own stream: faults do not change the jitter draws.
        let mut rng = StdRng::seed_from_u64(self.seed ^ 0x5eed_fa17);
        let d = self.delivery;
        let mut i = 0;
        while d.swap > 0.0 && i + 1 < reads.len() {
            if rng.random::<f64>() < d.swap {
                reads.swap(i, i + 1);
            }
            i += 2;
        }
        let mut out = Vec::new();
        for r in &reads {
            let copies = if rng.random::<f64>() < d.duplicate {
                2
            } else {
                1
            };
            for _ in 0..copies {
                if let Some(s) = r.imu
                    && !(d.drop > 0.0 && rng.random::<f64>() < d.drop)
                {
                    out.push(Event::Imu(s));
                }
                if !(d.drop > 0.0 && rng.random::<f64>() < d.drop) {
                    out.push(Event::Drive(r.drive, Box::new(r.truth)));
                }
            }
        }
        out
    }
}

// ---------------------------------------------------------------------------- scenarios

/// An estimator counter a scenario expects to see counted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Counter {
    DriveRejected,
    ImuRejected,
    DriveOutOfOrder,
}

impl Counter {
    fn name(self) -> &'static str {
        match self {
            Counter::DriveRejected => "rejected drive samples",
            Counter::ImuRejected => "rejected IMU samples",
            Counter::DriveOutOfOrder => "late or duplicate drive samples",
        }
    }

    pub fn of(self, c: &EstimatorCounters) -> u64 {
        match self {
            Counter::DriveRejected => c.drive_rejected,
            Counter::ImuRejected => c.imu_rejected,
            Counter::DriveOutOfOrder => c.drive_out_of_order,
        }
    }
}

/// One part of a scenario's bound, checked on phil's estimators.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Check {
    /// Final position within `tol_m` of the truth.
    FinalWithin { tol_m: f64 },
    /// Final position within `tol_m` of a point (the encoders' distance on a straight line).
    FinalAt { x_m: f64, y_m: f64, tol_m: f64 },
    /// Position error never above `tol_m`.
    MaxWithin { tol_m: f64 },
    /// Final heading error within `deg`.
    FinalHeadingWithin { deg: f64 },
    /// Heading error never above `deg`.
    MaxHeadingWithin { deg: f64 },
    /// The counter is above 0 at the end.
    Counted(Counter),
}

impl Check {
    pub fn describe(&self) -> String {
        match *self {
            Check::FinalWithin { tol_m } => format!("final ≤ {}", length(tol_m)),
            Check::FinalAt { x_m, y_m, tol_m } => {
                format!("final ≤ {} from ({x_m}, {y_m})", length(tol_m))
            }
            Check::MaxWithin { tol_m } => format!("max ≤ {}", length(tol_m)),
            Check::FinalHeadingWithin { deg } => format!("final heading ≤ {deg}°"),
            Check::MaxHeadingWithin { deg } => format!("heading never > {deg}°"),
            Check::Counted(c) => format!("{} counted", c.name()),
        }
    }

    /// `counters`: `None` when the run has none to show (then a `Counted` check fails).
    pub fn verify(&self, s: &Score, counters: Option<&EstimatorCounters>) -> Result<(), String> {
        let fail = |what: String| Err(format!("{what}; bound: {}", self.describe()));
        match *self {
            Check::FinalWithin { tol_m } if !within(s.final_m, tol_m) => {
                fail(format!("final error {} m", metres(s.final_m)))
            }
            Check::FinalAt { x_m, y_m, tol_m } => {
                let e = (s.final_pose.x_m - x_m).hypot(s.final_pose.y_m - y_m);
                if e <= tol_m {
                    Ok(())
                } else {
                    fail(format!(
                        "final pose ({:.4}, {:.4}), {} m off",
                        s.final_pose.x_m,
                        s.final_pose.y_m,
                        metres(e)
                    ))
                }
            }
            Check::MaxWithin { tol_m } if !within(s.max_m, tol_m) => {
                fail(format!("max error {} m", metres(s.max_m)))
            }
            Check::FinalHeadingWithin { deg } if !within(s.final_yaw_deg, deg) => {
                fail(format!("final heading error {:.3}°", s.final_yaw_deg))
            }
            Check::MaxHeadingWithin { deg } if !within(s.max_yaw_deg, deg) => {
                fail(format!("max heading error {:.3}°", s.max_yaw_deg))
            }
            Check::Counted(c) => match counters {
                Some(k) if c.of(k) > 0 => Ok(()),
                Some(k) => fail(format!("not counted: {k:?}")),
                None => fail("no counters".into()),
            },
            _ => Ok(()),
        }
    }
}

/// `v ≤ bound`; NaN is not within anything.
fn within(v: f64, bound: f64) -> bool {
    v <= bound
}

fn length(m: f64) -> String {
    if m < 0.01 {
        format!("{} mm", m * 1e3)
    } else {
        format!("{} cm", m * 1e2)
    }
}

/// One scenario: inputs, exact truth, and the bound phil's estimators must meet.
#[derive(Clone, Debug)]
pub struct Scenario {
    pub name: String,
    pub drive: DriveKind,
    pub geometry: Geometry,
    /// The robot loop's nominal rate.
    pub rate_hz: f64,
    /// Set at [`BASE_US`] (the trajectory's t = 0), before any input.
    pub start: Pose2d,
    /// Path length of the truth over the whole run.
    pub travelled_m: f64,
    /// Every input in delivery order.
    pub events: Vec<Event>,
    /// The stated bound (all must hold, for `ekf` and `dead_reckoning`).
    pub checks: Vec<Check>,
}

impl Scenario {
    /// The stated bound, in words (every scenario also has the two rules against dead
    /// reckoning and WPILib: [`ekf_vs_dead_reckoning`], [`ekf_vs_wpilib`]).
    pub fn bound(&self) -> String {
        if self.checks.is_empty() {
            return "the rules only".into();
        }
        self.checks
            .iter()
            .map(Check::describe)
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The truth of every drive sample by its stamp (the first, where several share one): for
    /// scoring poses that come back stamped, e.g. through the real client and service.
    pub fn truth_by_stamp(&self) -> BTreeMap<u64, &Truth> {
        let mut m = BTreeMap::new();
        for e in &self.events {
            if let Event::Drive(d, tr) = e {
                m.entry(d.stamp.t_us).or_insert(tr.as_ref());
            }
        }
        m
    }

    /// The SetPose that starts the scenario.
    pub fn set_pose(&self) -> SetPose {
        SetPose {
            stamp: Stamp::coproc(BASE_US),
            pose: self.start,
        }
    }
}

fn scenario(
    name: &str,
    start_yaw: f64,
    segs: &[Seg],
    g: Gen,
    geometry: Geometry,
    checks: Vec<Check>,
) -> Scenario {
    // Differential and chassis-speeds robots have no modules to plan.
    let modules = matches!(g.drive, DriveKind::Swerve | DriveKind::Mecanum);
    let planned = Geometry {
        module_positions_m: if modules {
            geometry.module_positions_m.clone()
        } else {
            Vec::new()
        },
        ..geometry.clone()
    };
    let traj = Traj::new(start_yaw, &planned, segs);
    let events = g.events(&traj);
    let travelled_m = events
        .iter()
        .filter_map(|e| match e {
            Event::Drive(_, tr) => Some(tr.path_m),
            _ => None,
        })
        .fold(0.0, f64::max);
    let start = traj.at(0.0);
    Scenario {
        name: name.to_string(),
        drive: g.drive,
        geometry,
        rate_hz: g.rate_hz,
        start: Pose2d::new(start.x_m, start.y_m, start.yaw_rad),
        travelled_m,
        events,
        checks,
    }
}

/// Replaces the drive sample stamped nearest `t_s` with `f(sample)`.
fn edit_drive(events: &mut [Event], t_s: f64, f: impl Fn(&mut DriveReading)) {
    let target = us(t_s);
    let i = events
        .iter()
        .enumerate()
        .filter_map(|(i, e)| match e {
            Event::Drive(d, _) => Some((i, d.stamp.t_us.abs_diff(target))),
            _ => None,
        })
        .min_by_key(|(_, d)| *d)
        .map(|(i, _)| i)
        .expect("a drive sample");
    if let Event::Drive(d, _) = &mut events[i] {
        f(&mut d.reading);
    }
}

fn edit_imu(events: &mut [Event], t_s: f64, f: impl Fn(&mut ImuSample)) {
    let target = us(t_s);
    let i = events
        .iter()
        .enumerate()
        .filter_map(|(i, e)| match e {
            Event::Imu(s) => Some((i, s.stamp.t_us.abs_diff(target))),
            _ => None,
        })
        .min_by_key(|(_, d)| *d)
        .map(|(i, _)| i)
        .expect("an IMU sample");
    if let Event::Imu(s) = &mut events[i] {
        f(s);
    }
}

fn add_left_right(r: &mut DriveReading, dl: f64, dr: f64) {
    if let DriveReading::Differential {
        left_m, right_m, ..
    } = r
    {
        *left_m += dl;
        *right_m += dr;
    }
}

// ---------------------------------------------------------------------------- scoring

/// An estimator's error against the truth over one run.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Score {
    pub final_m: f64,
    pub rmse_m: f64,
    pub max_m: f64,
    pub final_yaw_deg: f64,
    pub max_yaw_deg: f64,
    pub final_pose: Pose2d,
    /// Poses scored.
    pub poses: usize,
}

/// Accumulates `(pose, truth)` pairs into a [`Score`]. A non-finite pose scores an infinite
/// error (a peer's estimator may produce one; phil's must not).
#[derive(Clone, Debug, Default)]
pub struct Scorer {
    sum_sq: f64,
    n: usize,
    max_m: f64,
    max_yaw_deg: f64,
    last: Option<(Pose2d, f64, f64)>,
}

impl Scorer {
    pub fn add(&mut self, pose: &Pose2d, truth: &Truth) {
        let finite = |v: f64| if v.is_finite() { v } else { f64::INFINITY };
        let e = finite((pose.x_m - truth.x_m).hypot(pose.y_m - truth.y_m));
        let ey = finite(wrap(pose.yaw_rad - truth.yaw_rad).abs().to_degrees());
        self.sum_sq += e * e;
        self.n += 1;
        self.max_m = self.max_m.max(e);
        self.max_yaw_deg = self.max_yaw_deg.max(ey);
        self.last = Some((*pose, e, ey));
    }

    /// `None` before any pose.
    pub fn score(&self) -> Option<Score> {
        let (final_pose, final_m, final_yaw_deg) = self.last?;
        Some(Score {
            final_m,
            rmse_m: (self.sum_sq / self.n as f64).sqrt(),
            max_m: self.max_m,
            final_yaw_deg,
            max_yaw_deg: self.max_yaw_deg,
            final_pose,
            poses: self.n,
        })
    }
}

/// phil's estimator `name` (one of [`ESTIMATORS`]) for the scenario's geometry, service
/// defaults otherwise.
pub fn estimator(name: &str, geometry: &Geometry) -> Box<dyn Estimator> {
    let config = geometry.config();
    match name {
        "ekf" => Box::new(EkfEstimator::new(config.effective_ekf()).expect("default config")),
        "dead_reckoning" => Box::new(DeadReckoning::new(config.dead_reckoning_params())),
        _ => panic!("no estimator {name:?}"),
    }
}

/// Runs the scenario through the live process's [`Feeder`], one batch per read; every pose
/// is scored against the truth of the drive sample it answers.
pub fn run(sc: &Scenario, est: &mut dyn Estimator) -> (Score, EstimatorCounters) {
    est.on_set_pose(&sc.set_pose());
    let mut scorer = Scorer::default();
    let mut feeder = Feeder::new();
    for ev in &sc.events {
        match ev {
            Event::Imu(s) => feeder.push(Input::Imu(*s)),
            Event::Drive(d, tr) => {
                feeder.push(Input::Drive(*d));
                feeder.feed(est, |_, p| scorer.add(&p.pose, tr.as_ref()));
            }
        }
    }
    let score = scorer
        .score()
        .unwrap_or_else(|| panic!("{}: no pose", sc.name));
    (score, est.counters())
}

/// The issue-15 rule without absolute fixes: `ekf`'s final error at most dead reckoning's +
/// [`EKF_VS_DEAD_RECKONING_M`] + [`EKF_VS_DEAD_RECKONING_FRACTION`] of the distance travelled.
pub fn ekf_vs_dead_reckoning(sc: &Scenario, ekf: &Score, dr: &Score) -> Result<(), String> {
    let allowed =
        dr.final_m + EKF_VS_DEAD_RECKONING_M + EKF_VS_DEAD_RECKONING_FRACTION * sc.travelled_m;
    if ekf.final_m <= allowed {
        Ok(())
    } else {
        Err(format!(
            "ekf final error {} m > dead reckoning's {} m + 1 mm + 0.5 % of {:.2} m",
            metres(ekf.final_m),
            metres(dr.final_m),
            sc.travelled_m
        ))
    }
}

/// `ekf`'s final error at most WPILib's + [`EKF_VS_WPILIB_M`].
pub fn ekf_vs_wpilib(ekf: &Score, wpilib: &Score) -> Result<(), String> {
    if ekf.final_m <= wpilib.final_m + EKF_VS_WPILIB_M {
        Ok(())
    } else {
        Err(format!(
            "ekf final error {} m > WPILib's {} m + 1 mm",
            metres(ekf.final_m),
            metres(wpilib.final_m)
        ))
    }
}

/// A table cell: 4 decimals, or an exponent for what a broken estimator produces.
pub fn metres(v: f64) -> String {
    if !v.is_finite() {
        "inf".into()
    } else if v.abs() < 1e4 {
        format!("{v:.4}")
    } else {
        format!("{v:.2e}")
    }
}

/// One scenario's scores by estimator name (`"dead_reckoning"` among them for the Δ column).
pub struct TableRow<'a> {
    pub scenario: &'a Scenario,
    pub scores: Vec<(String, Score)>,
}

/// The markdown table: per scenario and estimator final / RMSE / max position error against
/// the truth, the final heading error, and the final error minus dead reckoning's.
pub fn markdown_table(rows: &[TableRow]) -> String {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "| scenario | drive | Hz | estimator | final m | RMSE m | max m | final yaw ° | final − DR m | bound |"
    );
    let _ = writeln!(
        t,
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    for r in rows {
        let dr = r
            .scores
            .iter()
            .find(|(n, _)| n == "dead_reckoning")
            .map(|(_, s)| s.final_m);
        for (i, (name, s)) in r.scores.iter().enumerate() {
            let delta = match dr {
                Some(d) if name != "dead_reckoning" => {
                    let x = s.final_m - d;
                    if x.is_finite() {
                        format!("{x:+.4}")
                    } else {
                        "inf".into()
                    }
                }
                _ => String::new(),
            };
            let first = i == 0;
            let _ = writeln!(
                t,
                "| {} | {} | {} | {name} | {} | {} | {} | {} | {delta} | {} |",
                if first { r.scenario.name.as_str() } else { "" },
                if first { r.scenario.drive.name() } else { "" },
                if first {
                    format!("{}", r.scenario.rate_hz)
                } else {
                    String::new()
                },
                metres(s.final_m),
                metres(s.rmse_m),
                metres(s.max_m),
                if s.final_yaw_deg.is_finite() {
                    format!("{:.3}", s.final_yaw_deg)
                } else {
                    "inf".into()
                },
                if first {
                    r.scenario.bound()
                } else {
                    String::new()
                },
            );
        }
    }
    t
}

// ---------------------------------------------------------------------------- WPILib

/// The inputs `peers/wpilib_scenarios.py` reads (`phil-wpilib-scenarios-v1`): per scenario its
/// name, drive kind, geometry, start pose `[x, y, yaw]` and one entry per drive sample in
/// delivery order:
///
/// * `t_s`: the stamp (s, co-processor clock);
/// * `gyro_yaw_rad`: the yaw of the newest IMU sample delivered so far that is not newer than
///   the drive sample (what the robot loop read with it), `null` before the first;
/// * `truth`: `[x, y, yaw]` at the read instant;
/// * differential: `left_m`, `right_m`; swerve: `modules`, `[distance_m, angle_rad]` per module;
///   mecanum: `body_travel` (`∫vx`, `∫vy`, `∫ω` of the truth, which WPILib's
///   `MecanumDriveKinematics.toWheelSpeeds` turns into the four wheel distances: the kinematics
///   is linear); chassis speeds: `vx_mps`, `vy_mps`, `omega_rad_s`.
pub fn wpilib_input(scenarios: &[Scenario]) -> Value {
    let list: Vec<Value> = scenarios
        .iter()
        .map(|sc| {
            let mut gyro: BTreeMap<u64, f64> = BTreeMap::new();
            let mut samples = Vec::new();
            for ev in &sc.events {
                match ev {
                    Event::Imu(s) if s.has(imu_valid::YAW) => {
                        gyro.insert(s.stamp.t_us, s.yaw_rad);
                    }
                    Event::Imu(_) => {}
                    Event::Drive(d, tr) => {
                        let yaw = gyro.range(..=d.stamp.t_us).next_back().map(|(_, y)| *y);
                        let mut o = json!({
                            "t_s": d.stamp.t_us as f64 * 1e-6,
                            "gyro_yaw_rad": yaw,
                            "truth": [tr.x_m, tr.y_m, tr.yaw_rad],
                        });
                        match (sc.drive, d.reading) {
                            (
                                DriveKind::Differential,
                                DriveReading::Differential {
                                    left_m, right_m, ..
                                },
                            ) => {
                                o["left_m"] = json!(left_m);
                                o["right_m"] = json!(right_m);
                            }
                            (DriveKind::Swerve, DriveReading::Modules { count, modules }) => {
                                let m: Vec<[f64; 2]> = modules[..count as usize]
                                    .iter()
                                    .map(|m| [m.distance_m, m.angle_rad])
                                    .collect();
                                o["modules"] = json!(m);
                            }
                            (DriveKind::Mecanum, _) => o["body_travel"] = json!(tr.body_travel),
                            (
                                DriveKind::ChassisSpeeds,
                                DriveReading::ChassisSpeeds {
                                    vx_mps,
                                    vy_mps,
                                    omega_rad_s,
                                },
                            ) => {
                                o["vx_mps"] = json!(vx_mps);
                                o["vy_mps"] = json!(vy_mps);
                                o["omega_rad_s"] = json!(omega_rad_s);
                            }
                            (k, r) => panic!("{}: {k:?} scenario with a {r:?} reading", sc.name),
                        }
                        samples.push(o);
                    }
                }
            }
            json!({
                "name": sc.name,
                "drive": sc.drive.name(),
                "track_width_m": sc.geometry.track_width_m,
                "module_positions_m": sc.geometry.module_positions_m,
                "start": [sc.start.x_m, sc.start.y_m, sc.start.yaw_rad],
                "samples": samples,
            })
        })
        .collect();
    json!({ "format": "phil-wpilib-scenarios-v1", "scenarios": list })
}

/// Scores WPILib's poses (`peers/wpilib_scenarios.py`'s output: per scenario `poses`, each
/// `[sample index, x, y, yaw]`, `null` for a non-finite number) with the same [`Scorer`], in
/// the order of `scenarios`; checks that the script's own final error agrees.
pub fn wpilib_scores(scenarios: &[Scenario], out: &Value) -> Result<Vec<(String, Score)>, String> {
    if out["format"] != "phil-wpilib-scenarios-out-v1" {
        return Err(format!("not a phil-wpilib-scenarios-out-v1 object: {out}"));
    }
    let num = |v: &Value| v.as_f64().unwrap_or(f64::NAN);
    scenarios
        .iter()
        .map(|sc| {
            let r = &out["scenarios"][&sc.name];
            let poses = r["poses"]
                .as_array()
                .ok_or_else(|| format!("{}: no poses in WPILib's output", sc.name))?;
            let truths: Vec<&Truth> = sc
                .events
                .iter()
                .filter_map(|e| match e {
                    Event::Drive(_, tr) => Some(tr.as_ref()),
                    _ => None,
                })
                .collect();
            let mut scorer = Scorer::default();
            for p in poses {
                let i = p[0].as_u64().ok_or("pose without a sample index")? as usize;
                let tr = truths
                    .get(i)
                    .ok_or_else(|| format!("{}: sample {i} out of range", sc.name))?;
                scorer.add(&Pose2d::new(num(&p[1]), num(&p[2]), num(&p[3])), tr);
            }
            let s = scorer
                .score()
                .ok_or_else(|| format!("{}: WPILib gave no pose", sc.name))?;
            let theirs = num(&r["final_error_m"]);
            let agree = (theirs - s.final_m).abs() <= 1e-9 * (1.0 + s.final_m)
                || (!theirs.is_finite() && !s.final_m.is_finite());
            if !agree {
                return Err(format!(
                    "{}: WPILib's final error {theirs} m, scored here {} m",
                    sc.name, s.final_m
                ));
            }
            let estimator = r["estimator"].as_str().unwrap_or("wpilib").to_string();
            Ok((estimator, s))
        })
        .collect()
}

/// Runs `peers/wpilib_scenarios.py` under `<workspace>/.venv/bin/python` on the scenarios and
/// scores its poses. An error says what is missing or what failed (no venv: run `./test.sh`).
pub fn run_wpilib(
    workspace: &Path,
    scenarios: &[Scenario],
) -> Result<Vec<(String, Score)>, String> {
    let python = workspace.join(".venv/bin/python");
    if !python.exists() {
        return Err(format!(
            "{} missing: WPILib's estimators run from the peer venv; run ./test.sh (it creates \
             .venv and installs peers/requirements.txt)",
            python.display()
        ));
    }
    let dir = std::env::temp_dir().join(format!("phil-scenarios-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let inputs = dir.join("inputs.json");
    let text = serde_json::to_string(&wpilib_input(scenarios)).map_err(|e| e.to_string())?;
    std::fs::write(&inputs, text).map_err(|e| format!("{}: {e}", inputs.display()))?;
    let out = Command::new(&python)
        .arg(workspace.join("peers/wpilib_scenarios.py"))
        .arg(&inputs)
        .output()
        .map_err(|e| format!("{}: {e}", python.display()))?;
    let _ = std::fs::remove_dir_all(&dir);
    if !out.status.success() {
        return Err(format!(
            "wpilib_scenarios.py failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout
        .lines()
        .last()
        .ok_or("wpilib_scenarios.py printed nothing")?;
    let v: Value = serde_json::from_str(last).map_err(|e| format!("{e}: {last:.200}"))?;
    wpilib_scores(scenarios, &v)
}

// ---------------------------------------------------------------------------- the list

/// 1 m/s for 1 s, then an instant stop (the wheel speed drops to 0 at the same distance).
fn hard_stop() -> Vec<Seg> {
    vec![
        Seg::Step { v_mps: [1.0, 0.0] },
        wait(1.0),
        Seg::Step { v_mps: [0.0, 0.0] },
    ]
}

/// 0 → 1 m/s → 0 with trapezoidal ramps at `a` m/s², 1 m in total.
fn trapezoid(a: f64) -> Vec<Seg> {
    // The ramps cover 2 · ½ · 1 m/s · (1/a) s = 1/a metres.
    sprint(1.0, a, 1.0 - 1.0 / a)
}

/// 1 m/s straight for 3 s: the carrier of the wild-reading scenarios.
fn cruise_3m() -> Vec<Seg> {
    sprint(1.0, 5.0, 2.8)
}

/// Spin 90° in place, drive 1 m, stop, drive 1 m more (facing +y).
fn spin_then_drive() -> Vec<Seg> {
    let mut v = vec![Seg::Turn {
        dur_s: 1.0,
        w_rad_s: PI / 2.0,
    }];
    v.extend(sprint(1.0, 5.0, 0.8));
    v.push(wait(0.5));
    v.extend(sprint(1.0, 5.0, 0.8));
    v
}

/// 720°/s: spin-up and spin-down at 25 rad/s² (0.5 s each), 1 s at full rate (3 turns).
fn spin_720() -> Vec<Seg> {
    let w = 4.0 * PI;
    vec![
        Seg::Spin {
            dur_s: 0.5,
            alpha_rad_s2: w / 0.5,
        },
        Seg::Turn {
            dur_s: 1.0,
            w_rad_s: w,
        },
        Seg::Spin {
            dur_s: 0.5,
            alpha_rad_s2: -w / 0.5,
        },
    ]
}

/// 4 m/s on a 2 m radius (8 m/s² sideways) through 172°.
fn arc() -> Vec<Seg> {
    let mut v = vec![Seg::Accel {
        dur_s: 0.5,
        a_m_s2: [8.0, 0.0],
    }];
    v.push(Seg::TurnRamp {
        dur_s: 0.2,
        w_rad_s: 2.0,
    });
    v.push(Seg::Turn {
        dur_s: 1.3,
        w_rad_s: 2.0,
    });
    v.push(Seg::TurnRamp {
        dur_s: 0.2,
        w_rad_s: 0.0,
    });
    v.push(Seg::Brake { dur_s: 0.5 });
    v
}

/// 3 m/s, left then right at ±2 rad/s (6 m/s² sideways), yaw rate ramps at 10 rad/s².
fn s_curve() -> Vec<Seg> {
    let mut v = vec![Seg::Accel {
        dur_s: 0.5,
        a_m_s2: [6.0, 0.0],
    }];
    v.push(Seg::TurnRamp {
        dur_s: 0.2,
        w_rad_s: 2.0,
    });
    v.push(Seg::Turn {
        dur_s: 0.8,
        w_rad_s: 2.0,
    });
    v.push(Seg::TurnRamp {
        dur_s: 0.4,
        w_rad_s: -2.0,
    });
    v.push(Seg::Turn {
        dur_s: 0.8,
        w_rad_s: -2.0,
    });
    v.push(Seg::TurnRamp {
        dur_s: 0.2,
        w_rad_s: 0.0,
    });
    v.push(Seg::Brake { dur_s: 0.5 });
    v
}

/// Strafe left at 2 m/s (8 m/s² ramps) while rotating at 180°/s for one turn: the field path is
/// a straight line, every module steers continuously.
fn strafe_rotating() -> Vec<Seg> {
    vec![
        Seg::Accel {
            dur_s: 0.25,
            a_m_s2: [0.0, 8.0],
        },
        Seg::Glide {
            dur_s: 2.0,
            w_rad_s: PI,
        },
        Seg::Brake { dur_s: 0.25 },
    ]
}

/// A holonomic arc: body velocity (3, 1) m/s at 1.5 rad/s.
fn holonomic_arc() -> Vec<Seg> {
    vec![
        Seg::Accel {
            dur_s: 0.3,
            a_m_s2: [10.0, 10.0 / 3.0],
        },
        Seg::Turn {
            dur_s: 1.5,
            w_rad_s: 1.5,
        },
        Seg::Brake { dur_s: 0.3 },
    ]
}

/// Mecanum: diagonal at 2.5 m/s while rotating at 90°/s for 2 s.
fn mecanum_diagonal() -> Vec<Seg> {
    let a = 2.5 / 0.4 / 2f64.sqrt();
    vec![
        Seg::Accel {
            dur_s: 0.4,
            a_m_s2: [a, a],
        },
        Seg::Glide {
            dur_s: 2.0,
            w_rad_s: PI / 2.0,
        },
        Seg::Brake { dur_s: 0.4 },
    ]
}

/// Still for 1.5 s (the IMU learns its noise floor and tilt), then `rest`.
fn after_still(rest: Vec<Seg>) -> Vec<Seg> {
    let mut v = vec![wait(1.5)];
    v.extend(rest);
    v
}

/// Every scenario, in table order.
///
/// Long on purpose: it is the scenario table itself, one `v.push` per row, in the order of the
/// table in `MEASUREMENTS.md`, so a scenario is found, read and added in one place.
pub fn all() -> Vec<Scenario> {
    use Check::*;
    use DriveKind::*;
    let diff = Geometry::default;
    let mut v = Vec::new();
    let at_1m = |tol_m| FinalAt {
        x_m: 1.0,
        y_m: 0.0,
        tol_m,
    };
    let mm = 0.001;
    let cm = 0.01;
    let half_deg = FinalHeadingWithin { deg: 0.5 };

    v.push(scenario(
        "hard stop",
        0.0,
        &hard_stop(),
        Gen::default(),
        diff(),
        vec![at_1m(mm)],
    ));
    v.push(scenario(
        "trapezoid stop 5 m/s²",
        0.0,
        &trapezoid(5.0),
        Gen::default(),
        diff(),
        vec![at_1m(mm)],
    ));
    v.push(scenario(
        "trapezoid stop 20 m/s²",
        0.0,
        &trapezoid(20.0),
        Gen::default(),
        diff(),
        vec![at_1m(mm)],
    ));
    v.push(scenario(
        "sprint 5 m/s at 12 m/s²",
        0.0,
        &sprint(5.0, 12.0, 1.0),
        Gen::default(),
        diff(),
        vec![FinalWithin { tol_m: mm }],
    ));
    for seed in 1..=4 {
        v.push(scenario(
            &format!("hard stop, read jitter ±3 ms ({seed})"),
            0.0,
            &hard_stop(),
            Gen {
                read_jitter_us: 3000,
                seed,
                ..Gen::default()
            },
            diff(),
            vec![at_1m(mm)],
        ));
    }
    v.push(scenario(
        "hard stop, stamp jitter ±3 ms",
        0.0,
        &hard_stop(),
        Gen {
            stamp_jitter_us: 3000,
            seed: 7,
            ..Gen::default()
        },
        diff(),
        vec![at_1m(mm)],
    ));
    v.push(scenario(
        "trapezoid 5 m/s², read jitter ±3 ms",
        0.0,
        &trapezoid(5.0),
        Gen {
            read_jitter_us: 3000,
            seed: 3,
            ..Gen::default()
        },
        diff(),
        vec![at_1m(mm)],
    ));
    for hz in [50.0, 250.0] {
        v.push(scenario(
            &format!("hard stop at {hz} Hz"),
            0.0,
            &hard_stop(),
            Gen {
                rate_hz: hz,
                ..Gen::default()
            },
            diff(),
            vec![at_1m(mm)],
        ));
        v.push(scenario(
            &format!("trapezoid 5 m/s² at {hz} Hz"),
            0.0,
            &trapezoid(5.0),
            Gen {
                rate_hz: hz,
                ..Gen::default()
            },
            diff(),
            vec![at_1m(mm)],
        ));
    }
    // Robot-code restart: drive 1 m, stop, the program restarts (0.4 s without samples), the
    // encoders start again from 0, the robot stands still.
    v.push(scenario(
        "robot-code restart after 1 m",
        0.0,
        &trapezoid(5.0),
        Gen {
            encoder_resets: vec![1.7],
            gaps: vec![(1.3, 1.7)],
            tail_s: 2.0,
            ..Gen::default()
        },
        diff(),
        vec![at_1m(cm)],
    ));
    v.push(scenario(
        "robot-code restart, no gap",
        0.0,
        &trapezoid(5.0),
        Gen {
            encoder_resets: vec![1.5],
            tail_s: 2.0,
            ..Gen::default()
        },
        diff(),
        vec![at_1m(cm)],
    ));
    v.push(scenario(
        "encoder reset mid-drive",
        0.0,
        &cruise_3m(),
        Gen {
            encoder_resets: vec![1.505],
            ..Gen::default()
        },
        diff(),
        vec![FinalWithin { tol_m: cm }],
    ));
    v.push(scenario(
        "spin 90° in place, drive 2 m",
        0.0,
        &spin_then_drive(),
        Gen::default(),
        diff(),
        vec![FinalWithin { tol_m: cm }, half_deg],
    ));
    // The gyro reads 0 again facing +y, 1.5 s after the spin.
    v.push(scenario(
        "gyro re-zero",
        0.0,
        &spin_then_drive(),
        Gen {
            gyro_rezero: vec![2.5],
            ..Gen::default()
        },
        diff(),
        vec![FinalWithin { tol_m: cm }, half_deg],
    ));
    // Single wild readings, 1.5 s into a 3 m drive at 1 m/s.
    type Edit = fn(&mut Vec<Event>);
    let wild: [(&str, Edit, Counter); 4] = [
        (
            "wild: distance 1e300",
            |e| edit_drive(e, 1.5, |r| add_left_right(r, 1e300, 0.0)),
            Counter::DriveRejected,
        ),
        (
            "wild: speed 1e300",
            |e| {
                edit_drive(e, 1.5, |r| {
                    if let DriveReading::Differential { left_mps, .. } = r {
                        *left_mps = 1e300;
                    }
                })
            },
            Counter::DriveRejected,
        ),
        (
            "wild: 1000 m encoder glitch",
            |e| edit_drive(e, 1.5, |r| add_left_right(r, 1000.0, 1000.0)),
            Counter::DriveRejected,
        ),
        (
            "wild: 1e6 rad/s gyro rate",
            |e| edit_imu(e, 1.5, |s| s.rate_rad_s[2] = 1e6),
            Counter::ImuRejected,
        ),
    ];
    for (name, edit, counter) in wild {
        let mut sc = scenario(
            name,
            0.0,
            &cruise_3m(),
            Gen::default(),
            diff(),
            vec![FinalWithin { tol_m: cm }, Counted(counter)],
        );
        edit(&mut sc.events);
        v.push(sc);
    }
    v.push(scenario(
        "5-minute stand-still",
        0.0,
        &[wait(1.0)],
        Gen {
            tail_s: 299.0,
            imu_valid: imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL,
            imu_noise: true,
            ..Gen::default()
        },
        diff(),
        vec![MaxWithin { tol_m: cm }, MaxHeadingWithin { deg: 0.5 }],
    ));

    // Turning at FRC rates.
    let turning = vec![FinalWithin { tol_m: cm }, half_deg];
    v.push(scenario(
        "spin in place 720°/s",
        0.0,
        &spin_720(),
        Gen::default(),
        diff(),
        vec![FinalWithin { tol_m: mm }, half_deg],
    ));
    v.push(scenario(
        "arc 4 m/s, r = 2 m",
        0.0,
        &arc(),
        Gen::default(),
        diff(),
        turning.clone(),
    ));
    for hz in [100.0, 50.0] {
        v.push(scenario(
            &format!("S-curve 3 m/s at {hz} Hz"),
            0.0,
            &s_curve(),
            Gen {
                rate_hz: hz,
                ..Gen::default()
            },
            diff(),
            turning.clone(),
        ));
    }
    // Delivery faults on the S-curve.
    let faulty = |name: &str, delivery: Delivery, mut checks: Vec<Check>| {
        checks.extend(turning.iter().copied());
        scenario(
            name,
            0.0,
            &s_curve(),
            Gen {
                delivery,
                seed: 11,
                ..Gen::default()
            },
            diff(),
            checks,
        )
    };
    v.push(faulty(
        "S-curve, 10 % of samples dropped",
        Delivery {
            drop: 0.1,
            ..Delivery::default()
        },
        vec![],
    ));
    v.push(faulty(
        "S-curve, 10 % of reads duplicated",
        Delivery {
            duplicate: 0.1,
            ..Delivery::default()
        },
        vec![Counted(Counter::DriveOutOfOrder)],
    ));
    v.push(faulty(
        "S-curve, 10 % of read pairs swapped",
        Delivery {
            swap: 0.1,
            ..Delivery::default()
        },
        vec![],
    ));
    v.push(scenario(
        "gyro stops mid-arc",
        0.0,
        &arc(),
        Gen {
            imu_until_s: Some(1.0),
            ..Gen::default()
        },
        diff(),
        turning.clone(),
    ));
    // Wheel slip the IMU sees (accelerometer on): the robot drives into a wall at 1.5 m/s and
    // stops at 12 m/s² while its wheels keep turning at 1.5 m/s for 1 s, then backs off 0.5 m.
    let mut wall = sprint(1.5, 6.0, 0.75);
    wall.pop();
    wall.extend([
        Seg::Brake { dur_s: 0.125 },
        wait(1.0),
        Seg::Accel {
            dur_s: 0.25,
            a_m_s2: [-4.0, 0.0],
        },
        wait(0.25),
        Seg::Brake { dur_s: 0.25 },
    ]);
    let hit = 1.5 + 0.25 + 0.75;
    let imu_all = imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL;
    v.push(scenario(
        "wheels spin against a wall",
        0.0,
        &after_still(wall),
        Gen {
            imu_valid: imu_all,
            wheel_spin: vec![
                (hit, 0.0),
                (hit + 0.125, 1.5),
                (hit + 1.125, 1.5),
                (hit + 1.125, 0.0),
            ],
            ..Gen::default()
        },
        diff(),
        vec![],
    ));
    // A defender shoves the standing robot 0.49 m sideways: the wheels do not turn.
    v.push(scenario(
        "pushed sideways 0.5 m",
        0.0,
        &after_still(vec![
            Seg::Accel {
                dur_s: 0.35,
                a_m_s2: [0.0, 4.0],
            },
            Seg::Brake { dur_s: 0.35 },
        ]),
        Gen {
            imu_valid: imu_all,
            ..Gen::default()
        },
        diff(),
        vec![],
    ));

    // Swerve, mecanum, chassis speeds.
    v.push(scenario(
        "swerve: strafe 2 m/s rotating 180°/s",
        0.0,
        &strafe_rotating(),
        Gen::new(Swerve),
        diff(),
        turning.clone(),
    ));
    v.push(scenario(
        "swerve: spin in place 720°/s",
        0.0,
        &spin_720(),
        Gen::new(Swerve),
        diff(),
        vec![FinalWithin { tol_m: mm }, half_deg],
    ));
    v.push(scenario(
        "swerve: holonomic arc",
        0.0,
        &holonomic_arc(),
        Gen::new(Swerve),
        diff(),
        turning.clone(),
    ));
    v.push(scenario(
        "swerve: strafe rotating, 10 % dropped",
        0.0,
        &strafe_rotating(),
        Gen {
            delivery: Delivery {
                drop: 0.1,
                ..Delivery::default()
            },
            seed: 5,
            ..Gen::new(Swerve)
        },
        diff(),
        turning.clone(),
    ));
    v.push(scenario(
        "mecanum: diagonal 2.5 m/s rotating 90°/s",
        0.0,
        &mecanum_diagonal(),
        Gen::new(Mecanum),
        Geometry::mecanum(),
        turning.clone(),
    ));
    v.push(scenario(
        "chassis speeds: strafe rotating",
        0.0,
        &strafe_rotating(),
        Gen::new(ChassisSpeeds),
        diff(),
        turning.clone(),
    ));
    v.push(scenario(
        "chassis speeds: S-curve",
        0.0,
        &s_curve(),
        Gen::new(ChassisSpeeds),
        diff(),
        turning,
    ));
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn arcs_close_and_travel_adds_up() {
        // A full circle at constant speed comes back to the start; path = circumference.
        let g = Geometry::default();
        let t = Traj::new(
            0.3,
            &g,
            &[
                Seg::Step { v_mps: [2.0, 0.0] },
                Seg::Turn {
                    dur_s: PI,
                    w_rad_s: 2.0,
                },
            ],
        );
        let end = t.at(PI);
        assert!(
            close(end.x_m, 0.0, 1e-12) && close(end.y_m, 0.0, 1e-12),
            "{end:?}"
        );
        assert!(close(end.path_m, 2.0 * PI, 1e-12));
        assert!(close(end.yaw_rad, 0.3 + 2.0 * PI, 1e-12));
        // Halfway round a 1 m radius: 2 m to the left of the start.
        let half = t.at(PI / 2.0);
        let left = rot(0.3, [0.0, 2.0]);
        assert!(close(half.x_m, left[0], 1e-12) && close(half.y_m, left[1], 1e-12));
    }

    #[test]
    fn positions_integrate_the_field_velocity() {
        // Numerical derivative of the position = the body velocity turned by the heading, on
        // every kind of piece (ramps in the S-curve, the glide, the holonomic arc).
        let g = Geometry::default();
        for segs in [s_curve(), strafe_rotating(), holonomic_arc(), arc()] {
            let t = Traj::new(0.4, &g, &segs);
            let piece = |ts: f64| t.pieces.partition_point(|p| p.t0_s <= ts);
            for k in 1..200 {
                let ts = t.end_s * k as f64 / 200.0;
                if piece(ts - 1e-6) != piece(ts + 1e-6) {
                    continue;
                }
                let (a, b, tr) = (t.at(ts - 1e-6), t.at(ts + 1e-6), t.at(ts));
                let v = rot(tr.yaw_rad, tr.v_mps);
                assert!(close((b.x_m - a.x_m) / 2e-6, v[0], 1e-5), "{ts}");
                assert!(close((b.y_m - a.y_m) / 2e-6, v[1], 1e-5), "{ts}");
                assert!(
                    close((b.yaw_rad - a.yaw_rad) / 2e-6, tr.w_rad_s, 1e-5),
                    "{ts}"
                );
                let travel = (b.body_travel[2] - a.body_travel[2]) / 2e-6;
                assert!(close(travel, tr.w_rad_s, 1e-5), "{ts}");
            }
        }
    }

    #[test]
    fn modules_follow_the_rigid_body() {
        // Numerical derivative of each module's distance along its angle = v + ω × r.
        let g = Geometry::default();
        for segs in [strafe_rotating(), holonomic_arc(), spin_720()] {
            let t = Traj::new(0.0, &g, &segs);
            let piece = |ts: f64| t.pieces.partition_point(|p| p.t0_s <= ts);
            for k in 1..40 {
                let ts = t.end_s * k as f64 / 40.0;
                if piece(ts - 1e-6) != piece(ts + 1e-6) {
                    continue; // a velocity step: no derivative
                }
                let (a, b) = (t.at(ts - 1e-6), t.at(ts + 1e-6));
                for (i, r) in g.module_positions_m.iter().enumerate() {
                    let tr = t.at(ts);
                    let u = [
                        tr.v_mps[0] - tr.w_rad_s * r[1],
                        tr.v_mps[1] + tr.w_rad_s * r[0],
                    ];
                    let m = tr.modules[i];
                    let along = (b.modules[i].distance_m - a.modules[i].distance_m) / 2e-6;
                    let dir = [m.angle_rad.cos(), m.angle_rad.sin()];
                    assert!(close(along, dot(u, dir), 1e-5), "{ts}: {along} vs {u:?}");
                    assert!(close(m.speed_mps, dot(u, dir), 1e-9));
                    // The velocity is along the module (sideways component 0).
                    assert!(close(u[0] * dir[1] - u[1] * dir[0], 0.0, 1e-9));
                }
            }
        }
    }

    #[test]
    fn a_reversing_module_flips_instead_of_turning_round() {
        // Forward, then backward: the modules keep angle 0 and their distance goes back.
        let g = Geometry::default();
        let t = Traj::new(
            0.0,
            &g,
            &[
                Seg::Step { v_mps: [1.0, 0.0] },
                wait(1.0),
                Seg::Step { v_mps: [-1.0, 0.0] },
                wait(0.5),
            ],
        );
        let m = t.at(1.5).modules[0];
        assert!(
            close(m.angle_rad, 0.0, 1e-12) && close(m.distance_m, 0.5, 1e-12),
            "{m:?}"
        );
    }

    #[test]
    fn glides_keep_the_field_velocity_and_feel_no_force() {
        let g = Geometry::default();
        let t = Traj::new(0.0, &g, &strafe_rotating());
        let a = t.at(0.25);
        let b = t.at(1.25);
        assert!(close(b.x_m - a.x_m, 0.0, 1e-12) && close(b.y_m - a.y_m, 2.0, 1e-12));
        assert_eq!(b.force_m_s2, [0.0, 0.0]);
        // One turn: the body velocity is back to a strafe.
        let c = t.at(2.25);
        assert!(close(c.v_mps[0], 0.0, 1e-9) && close(c.v_mps[1], 2.0, 1e-9));
        // 0.25 m speeding up, 4 m gliding, 0.25 m braking.
        assert!(close(t.at(10.0).path_m, 4.5, 1e-9));
    }

    #[test]
    fn spinning_wheels_add_distance_not_motion() {
        assert_eq!(
            piecewise_linear(&[(1.0, 0.0), (2.0, 2.0), (2.0, 0.0)], 3.0),
            (0.0, 1.0)
        );
        assert_eq!(
            piecewise_linear(&[(1.0, 0.0), (2.0, 2.0)], 1.5),
            (1.0, 0.25)
        );
    }

    #[test]
    fn scorer_counts_non_finite_as_infinite() {
        let mut s = Scorer::default();
        s.add(&Pose2d::new(0.0, 0.0, 0.0), &Truth::default());
        s.add(&Pose2d::new(f64::NAN, 0.0, 0.0), &Truth::default());
        let sc = s.score().unwrap();
        assert!(sc.final_m.is_infinite() && sc.max_m.is_infinite() && sc.poses == 2);
    }
}
