//! Fusion applies the calibration: a miscalibrated simulated IMU, corrected by the calibration
//! fitted to its own calibration log, gives the filter the result a perfect IMU gives; the same
//! IMU uncorrected does not.

use nalgebra::{Matrix3, Vector3};
use phil_calibrate_imu::synthetic::{Noise, Spec, generate};
use phil_calibrate_imu::{Options, calibrate};
use phil_fusion::ekf::EkfConfig;
use phil_fusion::imu_calibration::ImuCalibration;
use phil_fusion::{EkfEstimator, Estimator};
use phil_wire::{DriveReading, DriveSample, ImuSample, Pose2d, SetPose, Stamp, imu_valid};

const TRACK_M: f64 = 0.6;

/// The navX as the TurtleBot carried it: sensor x = robot left, y = robot backward, z up.
fn robot_from_sensor() -> Matrix3<f64> {
    Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)
}

/// A differential robot's drive: still 5 s, then 60 s of curves. Returns the drive samples and
/// the true IMU samples (robot axes; gyro rate and specific force, no fused yaw, so the gyro's
/// rate is what steers the heading between wheel samples).
fn drive() -> (SetPose, Vec<DriveSample>, Vec<ImuSample>) {
    let dt = 0.005;
    let (mut left, mut right) = (0.0, 0.0);
    let (mut drives, mut imus) = (Vec::new(), Vec::new());
    let mut noise = Noise::new(3);
    let start = SetPose {
        stamp: Stamp::coproc(1_000_000),
        pose: Pose2d::new(1.0, 2.0, 0.3),
    };
    let speed = |t: f64| {
        if t < 5.0 {
            (0.0, 0.0, 0.0)
        } else {
            let s = t - 5.0;
            let v = 1.2 * (1.0 - (-s).exp()) + 0.3 * (0.4 * s).sin();
            let dv = 1.2 * (-s).exp() + 0.12 * (0.4 * s).cos();
            (v, 0.9 * (0.25 * s).sin(), dv)
        }
    };
    for k in 1..=(65.0 / dt) as u64 {
        let t = k as f64 * dt;
        let (v, w, dv) = speed(t);
        left += (v - 0.5 * w * TRACK_M) * dt;
        right += (v + 0.5 * w * TRACK_M) * dt;
        let stamp = Stamp::coproc(1_000_000 + k * 5_000);
        drives.push(DriveSample {
            stamp,
            reading: DriveReading::Differential {
                left_m: left,
                right_m: right,
                left_mps: 0.0,
                right_mps: 0.0,
            },
        });
        // White noise on the truth: the same for every IMU below.
        imus.push(ImuSample {
            stamp,
            valid: imu_valid::RATE | imu_valid::ACCEL,
            yaw_rad: 0.0,
            rate_rad_s: [
                0.001 * noise.gauss(),
                0.001 * noise.gauss(),
                w + 0.001 * noise.gauss(),
            ],
            accel_m_s2: [
                dv + 0.02 * noise.gauss(),
                v * w + 0.02 * noise.gauss(),
                9.80665 + 0.02 * noise.gauss(),
            ],
            temperature_c: 0.0,
        });
    }
    (start, drives, imus)
}

/// What the miscalibrated sensor reports for a true sample, rotated into robot axes.
fn miscalibrated(spec: &Spec, s: &ImuSample) -> ImuSample {
    let r = robot_from_sensor();
    let g = 9.80665;
    let mut out = *s;
    let a_s = r.transpose() * Vector3::from(s.accel_m_s2) / g;
    out.accel_m_s2 = (r * spec.accel.distort(&a_s) * g).into();
    let w_s = r.transpose() * Vector3::from(s.rate_rad_s);
    out.rate_rad_s = (r * spec.gyro.distort(&w_s)).into();
    out
}

/// The filter's pose after every drive sample.
fn run(start: &SetPose, drives: &[DriveSample], imus: &[ImuSample]) -> Vec<[f64; 3]> {
    let mut ekf = EkfEstimator::new(EkfConfig {
        track_width_m: TRACK_M,
        ..EkfConfig::default()
    })
    .unwrap();
    ekf.on_set_pose(start);
    drives
        .iter()
        .zip(imus)
        .filter_map(|(d, s)| {
            ekf.on_imu(s);
            ekf.on_drive(d)
                .map(|p| [p.pose.x_m, p.pose.y_m, p.pose.yaw_rad])
        })
        .collect()
}

/// Largest position (m) and heading (rad) difference between two runs.
fn difference(a: &[[f64; 3]], b: &[[f64; 3]]) -> (f64, f64) {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).fold((0.0, 0.0), |(dp, dy), (p, q)| {
        let yaw = phil_fusion::angle::wrap(p[2] - q[2]).abs();
        (
            f64::max(dp, (p[0] - q[0]).hypot(p[1] - q[1])),
            f64::max(dy, yaw),
        )
    })
}

#[test]
fn corrected_imu_gives_the_perfect_imus_result() {
    // The sensor's calibration log, in its own axes, and the fit.
    let spec = Spec::default();
    let (log, _) = generate(&spec);
    let mut cal: ImuCalibration = calibrate(&log, &Options::default()).unwrap().imu;
    // The robot code sends robot axes: the file says how the sensor sits.
    let r = robot_from_sensor();
    cal.robot_from_sensor = std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)]));
    let cal = ImuCalibration::from_toml_str(&cal.to_toml_string()).unwrap();

    let (start, drives, truth) = drive();
    let raw: Vec<ImuSample> = truth.iter().map(|s| miscalibrated(&spec, s)).collect();
    let corrected: Vec<ImuSample> = raw.iter().map(|s| cal.apply(s)).collect();

    let perfect = run(&start, &drives, &truth);
    let fixed = run(&start, &drives, &corrected);
    let uncorrected = run(&start, &drives, &raw);
    let (fixed_m, fixed_rad) = difference(&fixed, &perfect);
    let (raw_m, raw_rad) = difference(&uncorrected, &perfect);
    println!(
        "largest difference from the perfect IMU's run over {} poses: corrected {:.2} mm, \
         {:.4}°; uncorrected {:.1} mm, {:.3}°",
        perfect.len(),
        fixed_m * 1e3,
        fixed_rad.to_degrees(),
        raw_m * 1e3,
        raw_rad.to_degrees()
    );
    // What remains is the fit's own error (scale ≈ 1e-4) over a 60 s, ≈ 70 m drive.
    assert!(fixed_m < 0.01 && fixed_rad < 0.05f64.to_radians());
    // The miscalibration matters to the filter, so the comparison above means something.
    assert!(raw_m > 10.0 * fixed_m && raw_rad > 10.0 * fixed_rad);
}
