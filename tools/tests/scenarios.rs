//! The scenario suite: inputs generated from analytic trajectories (exact truth), fed in-process
//! to every estimator (`ekf`, `dead_reckoning`), each scenario with a stated bound.
//!
//! Every trajectory is piecewise analytic (constant acceleration in a straight line, or constant
//! speed and yaw rate), so the truth at any instant — pose, wheel distances, speeds, gyro — is
//! exact; the robot reads its sensors at (possibly jittered) instants and stamps them. The suite
//! prints a table (scenario × estimator → final error, RMSE and max error against the truth) and
//! checks each scenario's bound, plus the issue-15 rule: without absolute fixes, `ekf` stays
//! within 1 mm + 0.5 % of the distance travelled of dead reckoning, or better.

use std::f64::consts::PI;
use std::fmt::Write as _;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use phil_coproc::config::Config;
use phil_fusion::angle::wrap;
use phil_fusion::{DeadReckoning, EkfEstimator, Estimator, EstimatorCounters, Feeder, Input};
use phil_wire::{DriveReading, DriveSample, ImuSample, Pose2d, SetPose, Stamp, imu_valid};

const TRACK_M: f64 = 0.6;
const BASE_US: u64 = 1_000_000;

// ---------------------------------------------------------------------------- trajectories

#[derive(Clone, Copy, Debug)]
enum Seg {
    /// Instant speed change (a hard stop or a step start).
    Step { v: f64 },
    /// Straight line, constant acceleration.
    Accel { dur: f64, a: f64 },
    /// Constant speed (the current one) and yaw rate.
    Hold { dur: f64, w: f64 },
}

/// The robot at one instant.
#[derive(Clone, Copy, Debug, Default)]
struct Truth {
    x: f64,
    y: f64,
    yaw: f64,
    v: f64,
    w: f64,
    left: f64,
    right: f64,
    /// Body-frame specific force (without gravity): forward, left.
    ax: f64,
    ay: f64,
    /// Distance travelled so far (path length).
    path: f64,
}

struct Traj {
    /// (start time, state at start, segment).
    segs: Vec<(f64, Truth, Seg)>,
    end: f64,
}

impl Traj {
    fn new(start_yaw: f64, segs: &[Seg]) -> Self {
        let mut t = 0.0;
        let mut s = Truth {
            yaw: start_yaw,
            ..Truth::default()
        };
        let mut out = Vec::new();
        for seg in segs {
            out.push((t, s, *seg));
            let dur = match *seg {
                Seg::Step { .. } => 0.0,
                Seg::Accel { dur, .. } | Seg::Hold { dur, .. } => dur,
            };
            s = eval_seg(&s, seg, dur);
            t += dur;
        }
        out.push((t, s, Seg::Hold { dur: 1e9, w: 0.0 }));
        Self { segs: out, end: t }
    }

    fn at(&self, t: f64) -> Truth {
        let i = self.segs.partition_point(|(t0, _, _)| *t0 <= t).max(1) - 1;
        let (t0, s, seg) = &self.segs[i];
        eval_seg(s, seg, (t - t0).max(0.0))
    }
}

fn eval_seg(s: &Truth, seg: &Seg, tau: f64) -> Truth {
    let mut o = *s;
    match *seg {
        Seg::Step { v } => {
            o.v = v;
            o.w = 0.0;
            o.ax = 0.0;
            o.ay = 0.0;
        }
        Seg::Accel { a, .. } => {
            let d = s.v * tau + 0.5 * a * tau * tau;
            o.x += d * s.yaw.cos();
            o.y += d * s.yaw.sin();
            o.v = s.v + a * tau;
            o.w = 0.0;
            o.left += d;
            o.right += d;
            o.ax = a;
            o.ay = 0.0;
            o.path += d.abs();
        }
        Seg::Hold { w, .. } => {
            let v = s.v;
            if w.abs() > 1e-12 {
                let y1 = s.yaw + w * tau;
                o.x += v / w * (y1.sin() - s.yaw.sin());
                o.y += v / w * (s.yaw.cos() - y1.cos());
                o.yaw = y1;
            } else {
                o.x += v * tau * s.yaw.cos();
                o.y += v * tau * s.yaw.sin();
            }
            o.w = w;
            o.left += (v - w * TRACK_M / 2.0) * tau;
            o.right += (v + w * TRACK_M / 2.0) * tau;
            o.ax = 0.0;
            o.ay = v * w;
            o.path += (v * tau).abs();
        }
    }
    o
}

// ---------------------------------------------------------------------------- inputs

/// One input in arrival order; drive samples carry the truth at their read instant.
#[derive(Clone, Copy, Debug)]
enum Ev {
    Imu(ImuSample),
    Drive(DriveSample, Truth),
}

/// How the robot reads and reports its sensors.
#[derive(Clone, Debug)]
struct Gen {
    rate_hz: f64,
    /// Extra time after the trajectory ends (standing still).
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
    /// The robot code's encoders restart from 0 at these instants (an encoder reset, or a new
    /// session).
    encoder_resets: Vec<f64>,
    /// No samples at all within these spans (robot code restarting).
    gaps: Vec<(f64, f64)>,
    /// The gyro is re-zeroed (reads 0) at these instants.
    gyro_rezero: Vec<f64>,
}

impl Default for Gen {
    fn default() -> Self {
        Self {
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
        }
    }
}

fn us(t_s: f64) -> u64 {
    BASE_US + (t_s * 1e6).round() as u64
}

impl Gen {
    fn events(&self, traj: &Traj) -> Vec<Ev> {
        let mut rng = StdRng::seed_from_u64(self.seed);
        let period_us = (1e6 / self.rate_hz).round() as i64;
        let end_us = ((traj.end + self.tail_s) * 1e6).round() as i64;
        let mut out = Vec::new();
        let mut k: i64 = 0;
        let mut last_read = i64::MIN;
        let mut gyro_bias = 0.0;
        if self.imu_noise {
            gyro_bias = 0.002;
        }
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
            if self.imu_valid != 0 {
                let zero = self
                    .gyro_rezero
                    .iter()
                    .rev()
                    .find(|&&z| z <= t)
                    .map(|&z| traj.at(z).yaw)
                    .unwrap_or(0.0);
                let mut s = ImuSample {
                    stamp,
                    valid: self.imu_valid,
                    yaw_rad: tr.yaw - zero,
                    rate_rad_s: [0.0, 0.0, tr.w],
                    accel_m_s2: [tr.ax, tr.ay, 9.80665],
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
                out.push(Ev::Imu(s));
            }
            let base = self
                .encoder_resets
                .iter()
                .rev()
                .find(|&&z| z <= t)
                .map(|&z| traj.at(z))
                .unwrap_or_default();
            let reading = DriveReading::Differential {
                left_m: tr.left - base.left,
                right_m: tr.right - base.right,
                left_mps: tr.v - tr.w * TRACK_M / 2.0,
                right_mps: tr.v + tr.w * TRACK_M / 2.0,
            };
            out.push(Ev::Drive(DriveSample { stamp, reading }, tr));
        }
        out
    }
}

// ---------------------------------------------------------------------------- running

#[derive(Clone, Debug, Default)]
struct Score {
    final_m: f64,
    rmse_m: f64,
    max_m: f64,
    final_yaw_deg: f64,
    max_yaw_deg: f64,
    final_pose: Pose2d,
    counters: EstimatorCounters,
}

fn estimator(name: &str) -> Box<dyn Estimator> {
    let config = Config::default();
    match name {
        "ekf" => Box::new(EkfEstimator::new(config.effective_ekf()).unwrap()),
        "dead_reckoning" => Box::new(DeadReckoning::new(config.dead_reckoning_params())),
        _ => unreachable!(),
    }
}

const ESTIMATORS: [&str; 2] = ["ekf", "dead_reckoning"];

fn run(name: &str, traj: &Traj, events: &[Ev]) -> Score {
    let mut est = estimator(name);
    let start = traj.at(0.0);
    est.on_set_pose(&SetPose {
        stamp: Stamp::coproc(us(0.0)),
        pose: Pose2d::new(start.x, start.y, start.yaw),
    });
    let (mut sq, mut n, mut max, mut max_yaw) = (0.0, 0usize, 0.0f64, 0.0f64);
    let mut last = None;
    // Each read (IMU, then drive) is one batch, through the live process's feeder.
    let mut feeder = Feeder::new();
    for ev in events {
        match ev {
            Ev::Imu(s) => feeder.push(Input::Imu(*s)),
            Ev::Drive(d, tr) => {
                feeder.push(Input::Drive(*d));
                feeder.feed(est.as_mut(), |_, p| {
                    let e = (p.pose.x_m - tr.x).hypot(p.pose.y_m - tr.y);
                    let ey = wrap(p.pose.yaw_rad - tr.yaw).abs().to_degrees();
                    assert!(e.is_finite(), "{name}: non-finite pose {p:?}");
                    sq += e * e;
                    n += 1;
                    max = max.max(e);
                    max_yaw = max_yaw.max(ey);
                    last = Some((p.pose, e, ey));
                });
            }
        }
    }
    let (final_pose, final_m, final_yaw_deg) = last.expect("no pose at all");
    Score {
        final_m,
        rmse_m: (sq / n as f64).sqrt(),
        max_m: max,
        final_yaw_deg,
        max_yaw_deg: max_yaw,
        final_pose,
        counters: est.counters(),
    }
}

/// A table cell: 4 decimals, or an exponent for what a broken filter produces.
fn metres(v: f64) -> String {
    if v.abs() < 1e4 {
        format!("{v:.4}")
    } else {
        format!("{v:.2e}")
    }
}

// ---------------------------------------------------------------------------- scenarios

type Check = Box<dyn Fn(&str, &Score) -> Result<(), String>>;

struct Scenario {
    name: &'static str,
    bound: &'static str,
    traj: Traj,
    events: Vec<Ev>,
    check: Check,
}

/// 1 m/s for 1 s, then an instant stop (the wheel speed drops to 0 at the same distance).
fn hard_stop() -> Traj {
    Traj::new(
        0.0,
        &[
            Seg::Step { v: 1.0 },
            Seg::Hold { dur: 1.0, w: 0.0 },
            Seg::Step { v: 0.0 },
        ],
    )
}

/// 0 → 1 m/s → 0 with trapezoidal ramps at `a` m/s², 1 m in total.
fn trapezoid(a: f64) -> Traj {
    let ramp = 1.0 / a;
    let cruise = 1.0 - ramp; // ramps cover 2 · ½ · 1 · ramp = ramp metres
    Traj::new(
        0.0,
        &[
            Seg::Accel { dur: ramp, a },
            Seg::Hold {
                dur: cruise,
                w: 0.0,
            },
            Seg::Accel { dur: ramp, a: -a },
        ],
    )
}

fn final_x_within(tol_m: f64, x: f64) -> Check {
    Box::new(move |_, s| {
        let e = (s.final_pose.x_m - x).hypot(s.final_pose.y_m);
        if e <= tol_m {
            Ok(())
        } else {
            Err(format!(
                "final pose {:.4}, {:.4}: {:.4} m from ({x}, 0), bound {tol_m}",
                s.final_pose.x_m, s.final_pose.y_m, e
            ))
        }
    })
}

fn final_within(tol_m: f64) -> Check {
    Box::new(move |_, s| {
        if s.final_m <= tol_m {
            Ok(())
        } else {
            Err(format!(
                "final error {} m, bound {tol_m}",
                metres(s.final_m)
            ))
        }
    })
}

fn heading_within(deg: f64) -> Check {
    Box::new(move |_, s| {
        if s.final_yaw_deg <= deg {
            Ok(())
        } else {
            Err(format!(
                "final heading error {:.3}°, bound {deg}",
                s.final_yaw_deg
            ))
        }
    })
}

fn all(checks: Vec<Check>) -> Check {
    Box::new(move |n, s| {
        for c in &checks {
            c(n, s)?;
        }
        Ok(())
    })
}

fn counted(what: &'static str, f: fn(&EstimatorCounters) -> u64) -> Check {
    Box::new(move |_, s| {
        if f(&s.counters) > 0 {
            Ok(())
        } else {
            Err(format!("{what} not counted: {:?}", s.counters))
        }
    })
}

fn scenario(name: &'static str, bound: &'static str, traj: Traj, g: Gen, check: Check) -> Scenario {
    let events = g.events(&traj);
    Scenario {
        name,
        bound,
        traj,
        events,
        check,
    }
}

/// Replaces the drive sample nearest `t_s` with `f(sample)`.
fn edit_drive(events: &mut [Ev], t_s: f64, f: impl Fn(&mut DriveReading)) {
    let target = us(t_s);
    let (i, _) = events
        .iter()
        .enumerate()
        .filter_map(|(i, e)| match e {
            Ev::Drive(d, _) => Some((i, d.stamp.t_us.abs_diff(target))),
            _ => None,
        })
        .min_by_key(|(_, d)| *d)
        .unwrap();
    if let Ev::Drive(d, _) = &mut events[i] {
        f(&mut d.reading);
    }
}

fn edit_imu(events: &mut [Ev], t_s: f64, f: impl Fn(&mut ImuSample)) {
    let target = us(t_s);
    let (i, _) = events
        .iter()
        .enumerate()
        .filter_map(|(i, e)| match e {
            Ev::Imu(s) => Some((i, s.stamp.t_us.abs_diff(target))),
            _ => None,
        })
        .min_by_key(|(_, d)| *d)
        .unwrap();
    if let Ev::Imu(s) = &mut events[i] {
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

/// 1 m/s straight for 3 s: the carrier of the wild-reading scenarios.
fn cruise_3m() -> Traj {
    Traj::new(
        0.0,
        &[
            Seg::Accel { dur: 0.2, a: 5.0 },
            Seg::Hold { dur: 2.8, w: 0.0 },
            Seg::Accel { dur: 0.2, a: -5.0 },
        ],
    )
}

/// Spin 90° in place, drive 1 m, stop, drive 1 m more (facing +y).
fn rezero_traj() -> Traj {
    Traj::new(
        0.0,
        &[
            Seg::Hold {
                dur: 1.0,
                w: PI / 2.0,
            },
            Seg::Accel { dur: 0.2, a: 5.0 },
            Seg::Hold { dur: 0.8, w: 0.0 },
            Seg::Accel { dur: 0.2, a: -5.0 },
            Seg::Hold { dur: 0.5, w: 0.0 },
            Seg::Accel { dur: 0.2, a: 5.0 },
            Seg::Hold { dur: 0.8, w: 0.0 },
            Seg::Accel { dur: 0.2, a: -5.0 },
        ],
    )
}

fn scenarios() -> Vec<Scenario> {
    let mut v = Vec::new();
    v.push(scenario(
        "hard stop",
        "final x within 1 mm of 1.000 m",
        hard_stop(),
        Gen::default(),
        final_x_within(0.001, 1.0),
    ));
    v.push(scenario(
        "trapezoid stop 5 m/s²",
        "final within 1 mm",
        trapezoid(5.0),
        Gen::default(),
        final_x_within(0.001, 1.0),
    ));
    v.push(scenario(
        "trapezoid stop 20 m/s²",
        "final within 1 mm",
        trapezoid(20.0),
        Gen::default(),
        final_x_within(0.001, 1.0),
    ));
    for seed in 1..=4 {
        v.push(scenario(
            [
                "hard stop, read jitter ±3 ms (1)",
                "hard stop, read jitter ±3 ms (2)",
                "hard stop, read jitter ±3 ms (3)",
                "hard stop, read jitter ±3 ms (4)",
            ][seed as usize - 1],
            "final x within 1 mm of 1.000 m",
            hard_stop(),
            Gen {
                read_jitter_us: 3000,
                seed,
                ..Gen::default()
            },
            final_x_within(0.001, 1.0),
        ));
    }
    v.push(scenario(
        "hard stop, stamp jitter ±3 ms",
        "final x within 1 mm of 1.000 m",
        hard_stop(),
        Gen {
            stamp_jitter_us: 3000,
            seed: 7,
            ..Gen::default()
        },
        final_x_within(0.001, 1.0),
    ));
    v.push(scenario(
        "trapezoid 5 m/s², read jitter ±3 ms",
        "final x within 1 mm of 1.000 m",
        trapezoid(5.0),
        Gen {
            read_jitter_us: 3000,
            seed: 3,
            ..Gen::default()
        },
        final_x_within(0.001, 1.0),
    ));
    v.push(scenario(
        "hard stop at 250 Hz",
        "final x within 1 mm of 1.000 m",
        hard_stop(),
        Gen {
            rate_hz: 250.0,
            ..Gen::default()
        },
        final_x_within(0.001, 1.0),
    ));
    v.push(scenario(
        "trapezoid 5 m/s² at 250 Hz",
        "final x within 1 mm of 1.000 m",
        trapezoid(5.0),
        Gen {
            rate_hz: 250.0,
            ..Gen::default()
        },
        final_x_within(0.001, 1.0),
    ));
    // Robot-code restart: drive 1 m, stop, the program restarts (0.5 s without samples), the
    // encoders start again from 0, the robot stands still.
    v.push(scenario(
        "robot-code restart after 1 m",
        "final x within 1 cm of 1.000 m",
        trapezoid(5.0),
        Gen {
            encoder_resets: vec![1.7],
            gaps: vec![(1.3, 1.7)],
            tail_s: 2.0,
            ..Gen::default()
        },
        final_x_within(0.01, 1.0),
    ));
    v.push(scenario(
        "robot-code restart, no gap",
        "final x within 1 cm of 1.000 m",
        trapezoid(5.0),
        Gen {
            encoder_resets: vec![1.5],
            tail_s: 2.0,
            ..Gen::default()
        },
        final_x_within(0.01, 1.0),
    ));
    v.push(scenario(
        "encoder reset mid-drive",
        "final within 1 cm of truth (3 m)",
        cruise_3m(),
        Gen {
            encoder_resets: vec![1.505],
            ..Gen::default()
        },
        final_within(0.01),
    ));
    // Spin 90° in place, drive 1 m, re-zero the gyro (it now reads 0 facing +y), drive 1 m.
    v.push(scenario(
        "spin 90° in place, drive 2 m",
        "final within 1 cm, heading within 0.5°",
        rezero_traj(),
        Gen::default(),
        all(vec![final_within(0.01), heading_within(0.5)]),
    ));
    v.push(scenario(
        "gyro re-zero",
        "final within 1 cm, heading within 0.5°",
        rezero_traj(),
        Gen {
            gyro_rezero: vec![2.5],
            ..Gen::default()
        },
        all(vec![final_within(0.01), heading_within(0.5)]),
    ));
    // Single wild readings, 1.5 s into a 3 m drive at 1 m/s.
    let wild = |name: &'static str,
                f: fn(&mut Vec<Ev>),
                what: &'static str,
                c: fn(&EstimatorCounters) -> u64| {
        let traj = cruise_3m();
        let mut events = Gen::default().events(&traj);
        f(&mut events);
        Scenario {
            name,
            bound: "final within 1 cm of truth, the reading counted",
            traj,
            events,
            check: all(vec![final_within(0.01), counted(what, c)]),
        }
    };
    v.push(wild(
        "wild: distance 1e300",
        |e| edit_drive(e, 1.5, |r| add_left_right(r, 1e300, 0.0)),
        "rejected drive sample",
        |c| c.drive_rejected,
    ));
    v.push(wild(
        "wild: speed 1e300",
        |e| {
            edit_drive(e, 1.5, |r| {
                if let DriveReading::Differential { left_mps, .. } = r {
                    *left_mps = 1e300;
                }
            })
        },
        "rejected drive sample",
        |c| c.drive_rejected,
    ));
    v.push(wild(
        "wild: 1000 m encoder glitch",
        |e| edit_drive(e, 1.5, |r| add_left_right(r, 1000.0, 1000.0)),
        "rejected drive sample",
        |c| c.drive_rejected,
    ));
    v.push(wild(
        "wild: 1e6 rad/s gyro rate",
        |e| edit_imu(e, 1.5, |s| s.rate_rad_s[2] = 1e6),
        "rejected IMU sample",
        |c| c.imu_rejected,
    ));
    v.push(scenario(
        "5-minute stand-still",
        "drift < 1 cm and < 0.5°",
        Traj::new(0.0, &[Seg::Hold { dur: 1.0, w: 0.0 }]),
        Gen {
            tail_s: 299.0,
            imu_valid: imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL,
            imu_noise: true,
            ..Gen::default()
        },
        all(vec![
            final_within(0.01),
            Box::new(|_, s| {
                if s.max_yaw_deg < 0.5 {
                    Ok(())
                } else {
                    Err(format!("heading drifted {:.3}°", s.max_yaw_deg))
                }
            }),
        ]),
    ));
    v
}

#[test]
fn scenario_suite() {
    let mut table = String::new();
    let _ = writeln!(
        table,
        "{:<38} {:<15} {:>9} {:>9} {:>9}  bound",
        "scenario", "estimator", "final m", "RMSE m", "max m"
    );
    let mut failures = Vec::new();
    for sc in scenarios() {
        let travelled = sc.traj.at(sc.traj.end).path;
        let mut dr_final = None;
        let scores: Vec<(&str, Score)> = ESTIMATORS
            .iter()
            .map(|name| (*name, run(name, &sc.traj, &sc.events)))
            .collect();
        for (name, s) in &scores {
            let _ = writeln!(
                table,
                "{:<38} {:<15} {:>9} {:>9} {:>9}  {}",
                sc.name,
                name,
                metres(s.final_m),
                metres(s.rmse_m),
                metres(s.max_m),
                sc.bound
            );
            if let Err(e) = (sc.check)(name, s) {
                failures.push(format!("{} / {name}: {e}", sc.name));
            }
            if *name == "dead_reckoning" {
                dr_final = Some(s.final_m);
            }
        }
        if let (Some(dr), Some((_, ekf))) = (dr_final, scores.iter().find(|(n, _)| *n == "ekf")) {
            let allowed = dr + 0.001 + 0.005 * travelled;
            if ekf.final_m > allowed {
                failures.push(format!(
                    "{}: ekf final error {} m > dead reckoning's {} m + 1 mm + 0.5 % of {travelled:.2} m",
                    sc.name,
                    metres(ekf.final_m),
                    metres(dr)
                ));
            }
        }
    }
    eprintln!("{table}");
    assert!(failures.is_empty(), "\n{}", failures.join("\n"));
}
