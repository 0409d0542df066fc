//! Behaviour pinned by simulation: late fixes, outliers, relocalisation, IMU calibration,
//! covariance health, degraded sensor sets, bad input.

use super::*;
use phil_wire::{Clock, DriveReading, DriveSample, ImuSample, Pose2d, SetPose, Stamp, VisionFix};

const G: f64 = 9.80665;

/// Deterministic noise (xorshift → approx. Gaussian by summing uniforms).
struct Noise(u64);
impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn gauss(&mut self) -> f64 {
        (0..12).map(|_| self.uniform()).sum::<f64>() - 6.0
    }
}

/// A differential robot: speed and yaw rate as functions of time.
struct Sim {
    track: f64,
    x: f64,
    y: f64,
    yaw: f64,
    left: f64,
    right: f64,
    t_us: u64,
}

impl Sim {
    fn new() -> Self {
        Self {
            track: 0.6,
            x: 1.0,
            y: 2.0,
            yaw: 0.3,
            left: 0.0,
            right: 0.0,
            t_us: 1_000_000,
        }
    }
    /// Advances 5 ms with body speed `v` and yaw rate `w`.
    fn step(&mut self, v: f64, w: f64) {
        self.advance(v, w, 5_000);
    }
    /// Advances `dt_us` with body speed `v` and yaw rate `w`.
    fn advance(&mut self, v: f64, w: f64, dt_us: u64) {
        let dt = dt_us as f64 * 1e-6;
        let ym = self.yaw + 0.5 * w * dt;
        self.x += v * dt * ym.cos();
        self.y += v * dt * ym.sin();
        self.yaw = crate::angle::wrap(self.yaw + w * dt);
        self.left += (v - 0.5 * w * self.track) * dt;
        self.right += (v + 0.5 * w * self.track) * dt;
        self.t_us += dt_us;
    }
    fn stamp(&self) -> Stamp {
        Stamp::coproc(self.t_us)
    }
    fn drive(&self) -> DriveSample {
        DriveSample {
            stamp: self.stamp(),
            reading: DriveReading::Differential {
                left_m: self.left,
                right_m: self.right,
                left_mps: 0.0,
                right_mps: 0.0,
            },
        }
    }
    fn imu(&self, w: f64, accel: [f64; 3], valid: u8, yaw_offset: f64) -> ImuSample {
        ImuSample {
            stamp: self.stamp(),
            valid,
            yaw_rad: self.yaw + yaw_offset,
            rate_rad_s: [0.0, 0.0, w],
            accel_m_s2: accel,
            temperature_c: 0.0,
        }
    }
    fn fix(&self, dx: f64, dy: f64, sigma_m: f64) -> VisionFix {
        VisionFix {
            stamp: self.stamp(),
            camera_id: 0,
            tags_used: 2,
            pose: Pose2d::new(self.x + dx, self.y + dy, self.yaw),
            covariance: [
                sigma_m * sigma_m,
                0.0,
                0.0,
                0.0,
                sigma_m * sigma_m,
                0.0,
                0.0,
                0.0,
                0.0004,
            ],
            ambiguity: 0.0,
        }
    }
    fn set_pose(&self) -> SetPose {
        SetPose {
            stamp: self.stamp(),
            pose: Pose2d::new(self.x, self.y, self.yaw),
        }
    }
}

fn cfg() -> EkfConfig {
    EkfConfig {
        track_width_m: 0.6,
        ..EkfConfig::default()
    }
}

fn motion(t_s: f64) -> (f64, f64) {
    (1.0 + 0.5 * (0.3 * t_s).sin(), 0.4 * (0.2 * t_s).cos())
}

/// Message stream of a drive: 200 Hz wheels and IMU, 30 Hz fixes (with noise), `seconds` long.
#[derive(Clone)]
enum Msg {
    Drive(DriveSample),
    Imu(ImuSample),
    Vision(VisionFix),
}

fn stream(seconds: f64, seed: u64) -> (SetPose, Vec<Msg>) {
    let mut sim = Sim::new();
    let mut n = Noise(seed);
    let start = sim.set_pose();
    let mut out = Vec::new();
    let steps = (seconds / 0.005) as usize;
    for k in 0..steps {
        let (v, w) = motion(k as f64 * 0.005);
        sim.step(v, w);
        out.push(Msg::Drive(sim.drive()));
        let acc = [
            0.02 * n.gauss(),
            v * w + 0.02 * n.gauss(),
            G + 0.02 * n.gauss(),
        ];
        out.push(Msg::Imu(sim.imu(
            w + 0.002 * n.gauss(),
            acc,
            imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL,
            0.7,
        )));
        if k % 7 == 0 {
            out.push(Msg::Vision(sim.fix(
                0.03 * n.gauss(),
                0.03 * n.gauss(),
                0.03,
            )));
        }
    }
    (start, out)
}

fn feed(ekf: &mut Ekf, m: &Msg) {
    match m {
        Msg::Drive(d) => {
            ekf.on_drive(d);
        }
        Msg::Imu(s) => ekf.on_imu(s),
        Msg::Vision(v) => ekf.on_vision(v),
    }
}

#[test]
fn delayed_fix_equals_in_order() {
    let (start, msgs) = stream(6.0, 7);
    // In order.
    let mut a = Ekf::new(cfg()).unwrap();
    a.on_set_pose(&start);
    for m in &msgs {
        feed(&mut a, m);
    }
    // Every fix delivered 150 ms late (after 30 newer drive and IMU samples each).
    let mut b = Ekf::new(cfg()).unwrap();
    b.on_set_pose(&start);
    let mut pending: VecDeque<(u64, VisionFix)> = VecDeque::new();
    for m in &msgs {
        match m {
            Msg::Vision(v) => pending.push_back((v.stamp.t_us + 150_000, *v)),
            other => {
                let t = match other {
                    Msg::Drive(d) => d.stamp.t_us,
                    Msg::Imu(s) => s.stamp.t_us,
                    Msg::Vision(_) => unreachable!(),
                };
                while pending.front().is_some_and(|p| p.0 <= t) {
                    if let Some((_, v)) = pending.pop_front() {
                        b.on_vision(&v);
                    }
                }
                feed(&mut b, other);
            }
        }
    }
    for (_, v) in pending {
        b.on_vision(&v);
    }
    let (xa, pa) = a.state();
    let (xb, pb) = b.state();
    assert!(
        b.counters().rewinds > 100,
        "late fixes must rewind: {:?}",
        b.counters()
    );
    assert_eq!(a.counters().vision_accepted, b.counters().vision_accepted);
    assert!((xa - xb).abs().max() < 1e-9, "state differs: {xa} vs {xb}");
    assert!((pa - pb).abs().max() < 1e-12, "covariance differs");
    assert_eq!(b.counters().too_old, 0);
}

#[test]
fn fix_older_than_history_is_counted_and_dropped() {
    let (start, msgs) = stream(3.0, 3);
    let mut ekf = Ekf::new(cfg()).unwrap();
    ekf.on_set_pose(&start);
    let mut first_fix = None;
    for m in &msgs {
        if let (Msg::Vision(v), None) = (m, first_fix) {
            first_fix = Some(*v);
            continue;
        }
        feed(&mut ekf, m);
    }
    let before = ekf.state().0;
    ekf.on_vision(&first_fix.unwrap());
    assert_eq!(ekf.counters().too_old, 1);
    assert_eq!(ekf.counters().too_old_vision, 1);
    assert_eq!(ekf.state().0, before);
}

#[test]
fn gross_outlier_is_rejected() {
    let (start, msgs) = stream(2.0, 11);
    let mut ekf = Ekf::new(cfg()).unwrap();
    ekf.on_set_pose(&start);
    for m in &msgs {
        feed(&mut ekf, m);
    }
    let est = ekf.estimate();
    let mut bad = VisionFix {
        stamp: est.stamp,
        camera_id: 1,
        tags_used: 1,
        pose: Pose2d::new(
            est.pose.x_m + 2.0,
            est.pose.y_m - 1.5,
            est.pose.yaw_rad + 0.8,
        ),
        covariance: [0.0025, 0.0, 0.0, 0.0, 0.0025, 0.0, 0.0, 0.0, 0.001],
        ambiguity: 0.0,
    };
    ekf.on_vision(&bad);
    let after = ekf.estimate();
    assert_eq!(ekf.counters().rejected.vision[1], 1);
    assert!((after.pose.x_m - est.pose.x_m).abs() < 1e-9);
    // A non-positive-definite covariance is invalid, not applied.
    bad.covariance = [1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    ekf.on_vision(&bad);
    assert_eq!(ekf.counters().invalid, 1);
}

#[test]
fn teleported_robot_relocalizes() {
    let mut sim = Sim::new();
    let mut n = Noise(5);
    let mut ekf = Ekf::new(cfg()).unwrap();
    ekf.on_set_pose(&sim.set_pose());
    let mut fixes_after = 0;
    let mut relocated_after: Option<usize> = None;
    for k in 0..2400 {
        let t = k as f64 * 0.005;
        let (v, w) = motion(t);
        sim.step(v, w);
        if k == 1000 {
            // Picked up and put down 3 m away; the gyro keeps the heading.
            sim.x += 2.4;
            sim.y -= 1.8;
        }
        ekf.on_drive(&sim.drive());
        ekf.on_imu(&sim.imu(
            w,
            [0.0, v * w, G],
            imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL,
            0.0,
        ));
        if k % 7 == 0 {
            ekf.on_vision(&sim.fix(0.03 * n.gauss(), 0.03 * n.gauss(), 0.03));
            if k > 1000 {
                fixes_after += 1;
                if relocated_after.is_none() && ekf.counters().relocalizations > 0 {
                    relocated_after = Some(fixes_after);
                }
            }
        }
    }
    let used = relocated_after.expect("must relocalise");
    assert!(used <= 40, "took {used} fixes");
    assert_eq!(ekf.counters().relocalizations, 1);
    let e = ekf.estimate();
    let err = (e.pose.x_m - sim.x).hypot(e.pose.y_m - sim.y);
    assert!(err < 0.05, "error after relocalisation {err}");
}

#[test]
fn still_robot_learns_accel_bias_and_tilt() {
    let mut sim = Sim::new();
    let mut n = Noise(9);
    let mut ekf = Ekf::new(cfg()).unwrap();
    ekf.on_set_pose(&sim.set_pose());
    // Mounting tilted 2° about x, sensor z-bias +0.15 m/s².
    let tilt = 2.0f64.to_radians();
    let reading = |n: &mut Noise, bias: [f64; 3]| {
        let g = [0.0, -G * tilt.sin(), G * tilt.cos()];
        [
            g[0] + bias[0] + 0.01 * n.gauss(),
            g[1] + bias[1] + 0.01 * n.gauss(),
            g[2] + bias[2] + 0.01 * n.gauss(),
        ]
    };
    let all = imu_valid::RATE | imu_valid::ACCEL;
    // 2 s still.
    for _ in 0..400 {
        sim.step(0.0, 0.0);
        ekf.on_drive(&sim.drive());
        ekf.on_imu(&sim.imu(
            0.001 * n.gauss(),
            reading(&mut n, [0.0, 0.0, 0.15]),
            all,
            0.0,
        ));
    }
    let (bias, tilt_est) = ekf.accel_calibration();
    assert!((bias[2] - 0.15).abs() < 0.01, "z bias {bias:?}");
    assert!((tilt_est - tilt).abs() < 0.002, "tilt {tilt_est}");
    assert!(ekf.is_static());
    // Drive 1 s, then stand still again with the bias drifted by +0.05 m/s² along x.
    for k in 0..200 {
        let v = 0.5 * (k as f64 / 200.0 * std::f64::consts::PI).sin();
        sim.step(v, 0.0);
        ekf.on_drive(&sim.drive());
        ekf.on_imu(&sim.imu(
            0.02 * n.gauss(),
            [0.5 * n.gauss(), 0.5 * n.gauss(), G + 0.5 * n.gauss()],
            all,
            0.0,
        ));
    }
    assert!(!ekf.is_static());
    for _ in 0..600 {
        sim.step(0.0, 0.0);
        ekf.on_drive(&sim.drive());
        ekf.on_imu(&sim.imu(
            0.001 * n.gauss() + 0.003,
            reading(&mut n, [0.05, 0.0, 0.15]),
            all,
            0.0,
        ));
    }
    let (bias, _) = ekf.accel_calibration();
    assert!((bias[0] - 0.05).abs() < 0.01, "x bias {bias:?}");
    assert!((bias[2] - 0.15).abs() < 0.01, "z bias {bias:?}");
    let c = ekf.counters();
    assert!(c.static_intervals >= 2 && c.zupts > 500, "{c:?}");
    // The ZUPTs taught the gyro bias (0.003 rad/s in the second still phase).
    let (x, _) = ekf.state();
    assert!(
        (x[state::BG] - 0.003).abs() < 0.001,
        "gyro bias {}",
        x[state::BG]
    );
}

#[test]
fn covariance_stays_symmetric_positive_definite() {
    let mut sim = Sim::new();
    let mut n = Noise(1);
    let mut ekf = Ekf::new(cfg()).unwrap();
    ekf.on_set_pose(&sim.set_pose());
    // 4 minutes: driving, stops, slip bursts, bad and good fixes.
    for k in 0..48_000usize {
        let t = k as f64 * 0.005;
        let (mut v, w) = motion(t);
        if (t as u64) % 20 < 3 {
            v = 0.0;
        }
        sim.step(v, if v == 0.0 { 0.0 } else { w });
        let mut d = sim.drive();
        if (t as u64) % 37 == 3
            && let DriveReading::Differential { left_m, .. } = &mut d.reading
        {
            *left_m += 0.01; // wheel spin
        }
        ekf.on_drive(&d);
        let wm = if v == 0.0 { 0.0 } else { w };
        ekf.on_imu(&sim.imu(
            wm + 0.002 * n.gauss(),
            [0.1 * n.gauss(), v * wm, G + 0.1 * n.gauss()],
            imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL,
            0.0,
        ));
        if k % 20 == 0 {
            let off = if k % 300 == 0 { 1.0 } else { 0.0 };
            ekf.on_vision(&sim.fix(off + 0.05 * n.gauss(), 0.05 * n.gauss(), 0.05));
        }
        if k % 5000 == 0 {
            let (_, p) = ekf.state();
            assert!(ekf.latest().f.covariance_ok(), "P not SPD at step {k}: {p}");
        }
    }
    assert!(ekf.latest().f.covariance_ok());
    let e = ekf.estimate();
    assert!((e.pose.x_m - sim.x).hypot(e.pose.y_m - sim.y) < 0.2);
    assert!(ekf.counters().slip_events > 0, "{:?}", ekf.counters());
}

/// Runs with a reduced sensor set; returns the final position error.
fn degraded(valid: u8, with_imu: bool, with_camera: bool) -> f64 {
    let mut sim = Sim::new();
    let mut n = Noise(21);
    let mut ekf = Ekf::new(cfg()).unwrap();
    ekf.on_set_pose(&sim.set_pose());
    for k in 0..2000 {
        let (v, w) = motion(k as f64 * 0.005);
        sim.step(v, w);
        ekf.on_drive(&sim.drive());
        if with_imu {
            ekf.on_imu(&sim.imu(w, [0.0, v * w, G], valid, 1.0));
        }
        if with_camera && k % 7 == 0 {
            ekf.on_vision(&sim.fix(0.03 * n.gauss(), 0.03 * n.gauss(), 0.03));
        }
    }
    let e = ekf.estimate();
    assert!(e.pose.is_finite());
    (e.pose.x_m - sim.x).hypot(e.pose.y_m - sim.y)
}

#[test]
fn works_with_degraded_sensor_sets() {
    assert!(degraded(imu_valid::YAW, true, false) < 0.05, "yaw only");
    assert!(degraded(imu_valid::RATE, true, false) < 0.05, "rate only");
    assert!(degraded(0, false, false) < 0.1, "wheels only");
    assert!(degraded(0, false, true) < 0.1, "wheels and camera");
}

#[test]
fn bad_input_is_counted_not_applied() {
    let mut ekf = Ekf::new(cfg()).unwrap();
    let sim = Sim::new();
    let mut d = sim.drive();
    d.reading = DriveReading::Differential {
        left_m: f64::NAN,
        right_m: 0.0,
        left_mps: 0.0,
        right_mps: 0.0,
    };
    assert!(ekf.on_drive(&d).is_none());
    let mut m = sim.drive();
    m.reading = DriveReading::Modules {
        count: 3,
        modules: Default::default(),
    };
    assert!(ekf.on_drive(&m).is_none(), "3 modules, config has 4");
    let mut fix = sim.fix(0.0, 0.0, 0.1);
    fix.camera_id = 200;
    ekf.on_vision(&fix);
    assert_eq!(ekf.counters().invalid, 3);
    // Another clock than the first input's.
    assert!(ekf.on_drive(&sim.drive()).is_some());
    let mut other = sim.drive();
    other.stamp.clock = Clock::Robot;
    assert!(ekf.on_drive(&other).is_none());
    assert_eq!(ekf.counters().wrong_clock, 1);
    // Duplicates are ignored.
    assert!(ekf.on_drive(&sim.drive()).is_none());
    assert_eq!(ekf.counters().duplicates, 1);
    assert!(
        Ekf::new(EkfConfig {
            history_s: -1.0,
            ..cfg()
        })
        .is_err()
    );
}

#[test]
fn swerve_and_chassis_speeds_integrate() {
    let mut c = cfg();
    c.module_positions_m = vec![[0.3, 0.3], [0.3, -0.3], [-0.3, 0.3], [-0.3, -0.3]];
    let mut ekf = Ekf::new(c.clone()).unwrap();
    let set = SetPose {
        stamp: Stamp::coproc(0),
        pose: Pose2d::new(0.0, 0.0, 0.0),
    };
    ekf.on_set_pose(&set);
    // Strafing left at 1 m/s for 1 s: all modules at 90°.
    for k in 0..=100u64 {
        let d = k as f64 * 0.01;
        let m = phil_wire::ModuleState {
            distance_m: d,
            angle_rad: std::f64::consts::FRAC_PI_2,
            speed_mps: 1.0,
        };
        let s = DriveSample {
            stamp: Stamp::coproc(k * 10_000),
            reading: DriveReading::Modules {
                count: 4,
                modules: [m; 4],
            },
        };
        ekf.on_drive(&s);
    }
    let e = ekf.estimate();
    assert!(
        (e.pose.y_m - 1.0).abs() < 0.02 && e.pose.x_m.abs() < 0.02,
        "{:?}",
        e.pose
    );
    let mut ekf = Ekf::new(c).unwrap();
    ekf.on_set_pose(&set);
    for k in 0..=100u64 {
        let s = DriveSample {
            stamp: Stamp::coproc(k * 10_000),
            reading: DriveReading::ChassisSpeeds {
                vx_mps: 1.0,
                vy_mps: 0.0,
                omega_rad_s: 0.0,
            },
        };
        ekf.on_drive(&s);
    }
    let e = ekf.estimate();
    assert!((e.pose.x_m - 1.0).abs() < 0.05, "{:?}", e.pose);
}

/// A 30 s drive read by a real-time loop that stalls for 70 ms every 0.5 s and then catches up
/// with six reads 20 µs apart, on the co-processor clock (an hour of uptime), with 0.2 mm
/// encoder counts. `consistent`: each read holds the motion up to its stamp (a real robot);
/// otherwise every read holds one 10 ms tick of motion whatever its stamp says (values older
/// than their stamps, as from a simulator stepped by fixed ticks). Returns the final position
/// and heading errors, the track scale and the counters.
fn catch_up_run(consistent: bool) -> (f64, f64, f64, EkfCounters) {
    const COUNT_M: f64 = 0.0002;
    let quantize = |d: f64| (d / COUNT_M).round() * COUNT_M;
    let mut sim = Sim::new();
    sim.t_us = 3_600_000_000;
    let mut n = Noise(5);
    let mut ekf = Ekf::new(cfg()).unwrap();
    ekf.on_set_pose(&sim.set_pose());
    let mut stamp_us = sim.t_us;
    let mut t = 0.0f64;
    let mut k = 0u64;
    while t < 30.0 {
        // 2 s standing still (the IMU learns its noise and tilt), then speeding up and slowing
        // down at up to 1.2 m/s² while turning.
        let moving = t >= 2.0;
        let (v, w) = if moving {
            (
                1.5 - 1.5 * (0.8 * (t - 2.0)).cos(),
                0.4 * (0.5 * (t - 2.0)).sin(),
            )
        } else {
            (0.0, 0.0)
        };
        let accel = if moving {
            1.2 * (0.8 * (t - 2.0)).sin()
        } else {
            0.0
        };
        let dt_us = match k % 57 {
            50 => 70_000,
            51..=56 => 20,
            _ => 10_000,
        };
        k += 1;
        stamp_us += dt_us;
        let motion_us = if consistent { dt_us } else { 10_000 };
        sim.advance(v, w, motion_us);
        t += motion_us as f64 * 1e-6;
        let mut d = sim.drive();
        d.stamp.t_us = stamp_us;
        if let DriveReading::Differential {
            left_m, right_m, ..
        } = &mut d.reading
        {
            *left_m = quantize(*left_m);
            *right_m = quantize(*right_m);
        }
        ekf.on_drive(&d);
        let mut imu = sim.imu(
            w + 0.002 * n.gauss(),
            [
                accel + 0.02 * n.gauss(),
                v * w + 0.02 * n.gauss(),
                G + 0.02 * n.gauss(),
            ],
            imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL,
            0.4,
        );
        imu.stamp.t_us = stamp_us;
        ekf.on_imu(&imu);
    }
    let e = ekf.estimate();
    assert!(e.pose.is_finite() && ekf.latest().f.covariance_ok());
    (
        (e.pose.x_m - sim.x).hypot(e.pose.y_m - sim.y),
        crate::angle::wrap(e.pose.yaw_rad - sim.yaw).abs(),
        ekf.state().0[KT],
        *ekf.counters(),
    )
}

/// A real-time robot loop that runs late reads its sensors once after the stall and then several
/// times microseconds apart while it catches up. Every reading is right for its stamp, but over
/// 20 µs one encoder count (0.2 mm) is a wheel speed of 10 m/s and a yaw rate of 17 rad/s: the
/// wheels' speeds over such intervals are noise the plausibility tests must allow for, not slip
/// (flagged as slip, they became ungated measurements that pulled the track scale and the
/// velocity away), and the accelerometer's velocity over a stall must be compared with the
/// wheels of the interval it spans.
#[test]
fn late_loop_catching_up_is_not_slip() {
    let (pos_err, yaw_err, kt, c) = catch_up_run(true);
    assert!(c.static_intervals > 0, "{c:?}");
    assert_eq!(c.slip_events, 0, "catching up flagged as slip: {c:?}");
    assert!((kt - 1.0).abs() < 0.02, "track scale {kt}");
    assert!(pos_err < 0.05, "position error {pos_err} m ({c:?})");
    assert!(yaw_err < 0.01, "heading error {yaw_err} rad");
}

/// The live demo's divergence: readings whose stamps do not match their values (10 ms of motion
/// between stamps 20 µs apart: 1000 m/s) must not break the filter. They used to be flagged as
/// slip on the wheels' signal alone; now the wheels' distances are taken as they are (they are
/// right: only the stamps are off), and the IMU-based slip tests allow for the readings' noise. Slipping wheels used to be a hundred independent weak measurements per second, which
/// added up to a strong one of an absurd speed, and they taught the track scale: it went
/// negative, the heading followed the wheels' yaw rate, and the pose ran off by kilometres.
#[test]
fn readings_older_than_their_stamps_do_not_diverge() {
    let (pos_err, yaw_err, kt, c) = catch_up_run(false);
    eprintln!("position error {pos_err} m, heading error {yaw_err} rad, {c:?}");
    assert!((kt - 1.0).abs() < 0.05, "track scale {kt}");
    // What the slipping bursts claim is not used: about 10 cm of the 45 m driven per burst at
    // speed, so some of it is lost, but nothing more.
    assert!(pos_err < 2.0, "position error {pos_err} m ({c:?})");
    assert!(yaw_err < 0.05, "heading error {yaw_err} rad");
}

/// Saved states are only a cache of the history: however far apart they are, the same inputs in
/// the same (shuffled, late, duplicated, gapped) arrival order give bit-identical poses.
#[test]
fn saved_state_spacing_does_not_change_results() {
    let (start, msgs) = stream(5.0, 17);
    let mut n = Noise(99);
    // Arrival order: fixes 0-300 ms late, some IMU samples 20 ms late, some drive samples
    // swapped with the next one, a few re-sent, and nothing at all for 2 s (a gap longer than
    // the history).
    // At equal arrival times the IMU first, as the fusion process orders a batch.
    let mut arrivals: Vec<(u64, u8, usize)> = Vec::new();
    for (i, m) in msgs.iter().enumerate() {
        let t = match m {
            Msg::Drive(d) => d.stamp.t_us,
            Msg::Imu(s) => s.stamp.t_us,
            Msg::Vision(v) => v.stamp.t_us,
        };
        if (2_500_000..4_500_000).contains(&t) {
            continue;
        }
        let late = match m {
            Msg::Vision(_) => (n.uniform() * 300_000.0) as u64,
            Msg::Imu(_) if i % 50 == 0 => 20_000,
            Msg::Drive(_) if i % 97 == 0 => 6_000,
            _ => 0,
        };
        let order = matches!(m, Msg::Drive(_)) as u8;
        arrivals.push((t + late, order, i));
        if i % 61 == 0 {
            arrivals.push((t + 1_000, order, i));
        }
    }
    arrivals.sort();
    let run = |every: usize| {
        let mut ekf = Ekf::new(cfg()).unwrap();
        ekf.checkpoint_every = every;
        ekf.on_set_pose(&start);
        let mut poses = Vec::new();
        for &(_, _, i) in &arrivals {
            match &msgs[i] {
                Msg::Drive(d) => poses.push(format!("{:?}", ekf.on_drive(d))),
                m => feed(&mut ekf, m),
            }
        }
        let (x, p) = ekf.state();
        (poses, x, p, *ekf.counters(), ekf.entries.len())
    };
    let (poses1, x1, p1, c1, len1) = run(1);
    assert!(
        c1.rewinds > 100 && c1.duplicates > 10 && c1.drive_gaps == 1,
        "{c1:?}"
    );
    for every in [2, 5, CHECKPOINT_EVERY, 1000] {
        let (poses, x, p, c, len) = run(every);
        assert_eq!(poses.len(), poses1.len());
        for (k, (a, b)) in poses1.iter().zip(&poses).enumerate() {
            assert_eq!(
                a, b,
                "pose {k} differs with a saved state every {every} entries"
            );
        }
        assert_eq!((x, p, c), (x1, p1, c1), "every {every}");
        // The history stays bounded: it leaves in runs up to the next saved state.
        assert!(len <= len1 + every.min(len1) + 4, "{len} entries vs {len1}");
    }
}

/// Should the state ever become non-finite (or its covariance non-positive-definite), the filter
/// restores its last good state with an inflated covariance, counts it, and carries on.
#[test]
fn non_finite_state_is_restored_and_counted() {
    let mut ekf = Ekf::new(cfg()).unwrap();
    let mut sim = Sim::new();
    ekf.on_set_pose(&sim.set_pose());
    for _ in 0..200 {
        sim.step(1.0, 0.0);
        ekf.on_imu(&sim.imu(
            0.0,
            [0.0, 0.0, 9.80665],
            imu_valid::YAW | imu_valid::RATE,
            0.0,
        ));
        ekf.on_drive(&sim.drive());
    }
    let good = ekf.estimate();
    // Something (a bug, a cosmic ray) poisons the newest state and every saved one.
    let poison = |c: &mut Core| {
        c.f.x[X] = f64::NAN;
        c.f.p[(Y, Y)] = -1.0;
    };
    poison(&mut ekf.head);
    for e in ekf.entries.iter_mut() {
        if let Some(b) = e.before.as_mut() {
            poison(b);
        }
    }
    assert_eq!(ekf.counters().recoveries, 0);
    for _ in 0..10 {
        sim.step(1.0, 0.0);
        ekf.on_imu(&sim.imu(
            0.0,
            [0.0, 0.0, 9.80665],
            imu_valid::YAW | imu_valid::RATE,
            0.0,
        ));
        ekf.on_drive(&sim.drive());
    }
    let c = ekf.counters();
    assert!(c.recoveries >= 1, "{c:?}");
    let (x, p) = ekf.state();
    assert!(x.iter().all(|v| v.is_finite()), "{x:?}");
    assert!(p.cholesky().is_some(), "covariance not positive definite");
    let e = ekf.estimate();
    // Carried on from the last good pose (10 steps of 5 ms at 1 m/s later), σ inflated.
    assert!(
        (e.pose.x_m - sim.x).abs() < 0.05,
        "{:?} vs {}",
        e.pose,
        sim.x
    );
    assert!(e.covariance[0] > good.covariance[0], "{:?}", e.covariance);
}

/// Physically impossible readings are dropped and counted; a wheel glitch that comes back is
/// dropped, an encoder reset starts a new baseline; neither moves the pose.
#[test]
fn implausible_readings_and_encoder_resets_are_not_motion() {
    let mut ekf = Ekf::new(cfg()).unwrap();
    let mut sim = Sim::new();
    ekf.on_set_pose(&sim.set_pose());
    ekf.on_drive(&sim.drive());
    let mut offset = 0.0;
    for k in 0..400 {
        sim.step(1.0, 0.0);
        let mut imu = sim.imu(
            0.0,
            [0.0, 0.0, 9.80665],
            imu_valid::YAW | imu_valid::RATE,
            0.0,
        );
        if k == 100 {
            imu.rate_rad_s[2] = 1e6;
        }
        ekf.on_imu(&imu);
        let mut d = sim.drive();
        if k == 250 {
            offset = -sim.left; // encoders reset to 0
        }
        if let DriveReading::Differential {
            left_m,
            right_m,
            left_mps,
            ..
        } = &mut d.reading
        {
            *left_m += offset;
            *right_m += offset;
            if k == 150 {
                *left_m += 1000.0;
            }
            if k == 200 {
                *left_mps = 1e300;
            }
        }
        ekf.on_drive(&d);
    }
    let c = ekf.counters();
    assert_eq!(c.implausible_imu, 1, "{c:?}");
    assert_eq!(c.implausible_drive, 1, "{c:?}");
    assert_eq!(c.wheel_glitches, 1, "{c:?}");
    assert_eq!(c.wheel_rebaselines, 1, "{c:?}");
    let e = ekf.estimate();
    let err = (e.pose.x_m - sim.x).hypot(e.pose.y_m - sim.y);
    assert!(
        err < 0.001,
        "{err} m off: {:?} vs ({}, {})",
        e.pose,
        sim.x,
        sim.y
    );
}

/// A restarted filter resumed from the last pose the old one published, fed the samples from
/// that stamp on (the wheels' distances carry on), ends where the robot is.
#[test]
fn resume_carries_on_from_the_last_published_pose() {
    let valid = phil_wire::imu_valid::YAW | phil_wire::imu_valid::RATE;
    let mut sim = Sim::new();
    let mut old = Ekf::new(cfg()).unwrap();
    old.on_set_pose(&sim.set_pose());
    let mut last = None;
    for i in 0..400 {
        let w = if i < 200 { 0.0 } else { 0.8 };
        sim.step(1.5, w);
        old.on_imu(&sim.imu(w, [0.0, 0.0, G], valid, 0.7));
        last = old.on_drive(&sim.drive());
    }
    let last = last.unwrap();
    // The old run dies; 15 samples (75 ms) pass while the new one starts, and reach it (the
    // topics' history), together with the last one the old run used.
    let mut missed = vec![(sim.imu(0.8, [0.0, 0.0, G], valid, 0.7), sim.drive())];
    for _ in 0..15 {
        sim.step(1.5, 0.8);
        missed.push((sim.imu(0.8, [0.0, 0.0, G], valid, 0.7), sim.drive()));
    }
    let mut new = Ekf::new(cfg()).unwrap();
    new.on_resume(&last);
    assert_eq!(new.counters().resumes, 1);
    let p = new.estimate();
    assert!((p.pose.x_m - last.pose.x_m).abs() < 1e-9 && (p.pose.y_m - last.pose.y_m).abs() < 1e-9);
    assert!(p.covariance[0] >= 4.0 * last.covariance[0] * 0.999);
    let mut out = None;
    for (imu, drive) in missed {
        new.on_imu(&imu);
        out = new.on_drive(&drive);
    }
    for _ in 0..100 {
        sim.step(1.5, 0.0);
        new.on_imu(&sim.imu(0.0, [0.0, 0.0, G], valid, 0.7));
        out = new.on_drive(&sim.drive());
    }
    let out = out.unwrap();
    let err = (out.pose.x_m - sim.x).hypot(out.pose.y_m - sim.y);
    assert!(err < 0.01, "resumed pose {err} m off");
    assert!(crate::angle::wrap(out.pose.yaw_rad - sim.yaw).abs() < 0.01);
}

/// A SetPose or a camera fix kilometres off the field is counted and ignored.
#[test]
fn poses_off_any_field_are_counted_not_taken() {
    let sim = Sim::new();
    let mut ekf = Ekf::new(cfg()).unwrap();
    ekf.on_set_pose(&sim.set_pose());
    let before = ekf.estimate().pose;
    let mut sp = sim.set_pose();
    sp.pose.x_m = 1e300;
    ekf.on_set_pose(&sp);
    assert_eq!(ekf.counters().set_pose_rejected, 1);
    let mut fix = sim.fix(0.0, 0.0, 0.05);
    fix.pose.x_m = 1e300;
    ekf.on_vision(&fix);
    let mut fix = sim.fix(0.0, 0.0, 0.05);
    fix.covariance[0] = -1.0;
    ekf.on_vision(&fix);
    assert_eq!(ekf.counters().vision_invalid, 2);
    assert_eq!(ekf.estimate().pose, before);
}
