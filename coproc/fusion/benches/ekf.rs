//! EKF cost: predict + update per IMU sample, per drive sample, the same pair after 10 ms idle
//! (as the fusion process meets them: caches cold), and the worst-case rewind and replay of a
//! camera fix arriving 150 ms late at 200 Hz odometry. Prints figures (µs); asserts nothing
//! about timing.
//!
//! ```sh
//! cargo bench -p phil-fusion --bench ekf
//! ```

use std::hint::black_box;
use std::time::Instant;

use phil_fusion::ekf::{Ekf, EkfConfig};
use phil_wire::{
    DriveReading, DriveSample, ImuSample, Pose2d, SetPose, Stamp, VisionFix, imu_valid,
};

const DT_US: u64 = 5_000; // 200 Hz

struct Robot {
    t_us: u64,
    x: f64,
    y: f64,
    yaw: f64,
    left: f64,
    right: f64,
}

impl Robot {
    fn step(&mut self) -> (DriveSample, ImuSample) {
        let dt = DT_US as f64 * 1e-6;
        let t = self.t_us as f64 * 1e-6;
        let (v, w) = (1.5 + 0.5 * (0.3 * t).sin(), 0.6 * (0.2 * t).cos());
        self.x += v * dt * (self.yaw + 0.5 * w * dt).cos();
        self.y += v * dt * (self.yaw + 0.5 * w * dt).sin();
        self.yaw += w * dt;
        self.left += (v - 0.3 * w) * dt;
        self.right += (v + 0.3 * w) * dt;
        self.t_us += DT_US;
        let stamp = Stamp::coproc(self.t_us);
        (
            DriveSample {
                stamp,
                reading: DriveReading::Differential {
                    left_m: self.left,
                    right_m: self.right,
                    left_mps: v,
                    right_mps: v,
                },
            },
            ImuSample {
                stamp,
                valid: imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL,
                yaw_rad: self.yaw,
                rate_rad_s: [0.0, 0.0, w],
                accel_m_s2: [0.0, v * w, 9.81],
                temperature_c: 0.0,
            },
        )
    }
    fn fix(&self, t_us: u64) -> VisionFix {
        VisionFix {
            stamp: Stamp::coproc(t_us),
            camera_id: 0,
            tags_used: 2,
            pose: Pose2d::new(self.x, self.y, self.yaw),
            covariance: [0.0025, 0.0, 0.0, 0.0, 0.0025, 0.0, 0.0, 0.0, 0.001],
            ambiguity: 0.0,
        }
    }
}

fn main() {
    let cfg = EkfConfig {
        track_width_m: 0.6,
        ..EkfConfig::default()
    };
    let mut ekf = Ekf::new(cfg).expect("default config");
    let mut robot = Robot {
        t_us: 1_000_000,
        x: 0.0,
        y: 0.0,
        yaw: 0.0,
        left: 0.0,
        right: 0.0,
    };
    ekf.on_set_pose(&SetPose {
        stamp: Stamp::coproc(robot.t_us),
        pose: Pose2d::default(),
    });

    // Warm up: fill the 1.5 s history.
    for _ in 0..600 {
        let (d, i) = robot.step();
        ekf.on_drive(&d);
        ekf.on_imu(&i);
    }

    // 1. One drive + IMU pair after 10 ms asleep, as in the fusion process at 100 Hz: every
    //    saved state it copies is cold. The figure tracks how much memory an input touches.
    let mut cold_ns: Vec<u64> = (0..300)
        .map(|_| {
            std::thread::sleep(std::time::Duration::from_millis(10));
            let (d, i) = robot.step();
            let t0 = Instant::now();
            black_box(ekf.on_drive(&d));
            ekf.on_imu(&i);
            t0.elapsed().as_nanos() as u64
        })
        .collect();
    cold_ns.sort_unstable();
    println!(
        "ekf: drive + IMU pair after 10 ms idle (cold caches): p50 {:8.2} µs, p90 {:8.2} µs",
        cold_ns[cold_ns.len() / 2] as f64 / 1e3,
        cold_ns[cold_ns.len() * 9 / 10] as f64 / 1e3
    );

    // 2. Per IMU sample and per drive sample, in order (drive and IMU at 200 Hz each, as a
    //    robot loop sends them; each drive sample rewinds to the previous one).
    let n = 20_000;
    let (mut t_imu, mut t_drive) = (0.0f64, 0.0f64);
    for _ in 0..n {
        let (d, i) = robot.step();
        let t0 = Instant::now();
        black_box(ekf.on_drive(&d));
        let t1 = Instant::now();
        ekf.on_imu(&i);
        let t2 = Instant::now();
        t_drive += (t1 - t0).as_secs_f64();
        t_imu += (t2 - t1).as_secs_f64();
    }
    println!(
        "ekf: on_imu (predict + yaw, rate, accel updates): {:8.2} µs per sample",
        t_imu / n as f64 * 1e6
    );
    println!(
        "ekf: on_drive (rewind to previous drive sample + replay): {:8.2} µs per sample",
        t_drive / n as f64 * 1e6
    );

    // 3. A fix exposed 150 ms ago: rewind 150 ms (30 drive + 30 IMU entries at 200 Hz) and
    //    replay. One late fix per 10 odometry steps; the worst case is the maximum.
    let mut times = Vec::new();
    for k in 0..5_000 {
        let (d, i) = robot.step();
        ekf.on_drive(&d);
        ekf.on_imu(&i);
        if k % 10 == 0 {
            let fix = robot.fix(robot.t_us - 150_000);
            let t0 = Instant::now();
            ekf.on_vision(&fix);
            times.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    times.sort_by(|a, b| a.total_cmp(b));
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    println!(
        "ekf: 150 ms late fix at 200 Hz odometry (rewind + replay of ~60 entries): mean {:8.1} µs, p99 {:8.1} µs, worst {:8.1} µs",
        mean,
        times[times.len() * 99 / 100],
        times[times.len() - 1]
    );
    let c = ekf.counters();
    println!(
        "ekf: {} rewinds, {} entries replayed, {} fixes applied, {} rejected",
        c.rewinds, c.replayed, c.vision_accepted, c.rejected.vision[0]
    );
}
