//! The calibration on synthetic logs of a known miscalibration: every parameter recovered.

use phil_calibrate_imu::synthetic::{Spec, generate};
use phil_calibrate_imu::{Options, calibrate};

fn max_error(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Calibrates a synthetic log; the largest error of (misalignment, scale, bias) per triad.
fn recovery(spec: &Spec) -> ([f64; 3], [f64; 3]) {
    let (samples, _) = generate(spec);
    let cal = calibrate(&samples, &Options::default()).unwrap();
    assert!(cal.accel_fit.converged && cal.gyro_fit.converged);
    let (a, g) = (&cal.imu.accel, &cal.imu.gyro);
    let acc = [
        max_error(&a.misalignment, &spec.accel.misalignment),
        max_error(&a.scale, &spec.accel.scale),
        max_error(&a.bias_g, &spec.accel.bias_g),
    ];
    let gyr = [
        max_error(&g.misalignment, &spec.gyro.misalignment),
        max_error(&g.scale, &spec.gyro.scale),
        max_error(&g.bias_rad_s, &spec.gyro.bias_rad_s),
    ];
    println!(
        "intervals {} (multiplier {}); accel max error misalignment {:.2e} rad, scale {:.2e}, bias \
         {:.2e} g; gyro max error misalignment {:.2e} rad, scale {:.2e}, bias {:.2e} rad/s; |a| σ \
         {:.5} → {:.6} g; gravity direction {:.3}° → {:.4}°",
        cal.intervals.len(),
        cal.multiplier,
        acc[0],
        acc[1],
        acc[2],
        gyr[0],
        gyr[1],
        gyr[2],
        cal.magnitude_std_g.before,
        cal.magnitude_std_g.after,
        cal.gravity_direction_rms_deg.before,
        cal.gravity_direction_rms_deg.after
    );
    assert_eq!(cal.intervals.len(), spec.orientations + 1);
    assert!(cal.magnitude_std_g.after < cal.magnitude_std_g.before / 10.0);
    (acc, gyr)
}

/// 45 orientations held 4 s, accelerometer noise 0.001 g (half the navX's), gyro 0.086 deg/s:
/// the accelerometer to 1e-4, the gyro to 1e-3.
#[test]
fn recovers_a_known_miscalibration() {
    let (acc, gyr) = recovery(&Spec {
        accel_noise_g: 0.001,
        ..Spec::default()
    });
    assert!(acc.iter().all(|e| *e < 1e-4), "accel errors {acc:?}");
    assert!(gyr.iter().all(|e| *e < 1e-3), "gyro errors {gyr:?}");
}

/// At the navX's own noise (0.002 g) the accelerometer's misalignment is noise-limited at
/// ≈ 1.6e-4 rad with this much data; scale and bias stay within 1e-4.
#[test]
fn recovers_a_navx_like_miscalibration() {
    let (acc, gyr) = recovery(&Spec {
        seed: 11,
        ..Spec::default()
    });
    assert!(
        acc[0] < 3e-4 && acc[1] < 1e-4 && acc[2] < 1e-4,
        "accel errors {acc:?}"
    );
    assert!(gyr.iter().all(|e| *e < 1e-3), "gyro errors {gyr:?}");
}

#[test]
fn still_log_is_a_clear_error() {
    let spec = Spec {
        orientations: 0,
        init_s: 60.0,
        ..Spec::default()
    };
    let (samples, _) = generate(&spec);
    let e = format!(
        "{:#}",
        calibrate(&samples, &Options::default()).unwrap_err()
    );
    assert!(e.contains("no rotations found"), "{e}");
    assert!(e.contains("still period"), "{e}");
}

#[test]
fn bad_samples_are_errors() {
    let (mut samples, _) = generate(&Spec {
        orientations: 2,
        ..Spec::default()
    });
    samples[100].accel_g[1] = f64::NAN;
    let e = format!(
        "{:#}",
        calibrate(&samples, &Options::default()).unwrap_err()
    );
    assert!(e.contains("sample 100 is not finite"), "{e}");
    samples[100].accel_g[1] = 0.0;
    samples[200].t_s = samples[199].t_s;
    let e = format!(
        "{:#}",
        calibrate(&samples, &Options::default()).unwrap_err()
    );
    assert!(e.contains("time does not increase"), "{e}");
    assert!(calibrate(&samples[..3], &Options::default()).is_err());
}
