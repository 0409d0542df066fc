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
    recovery_of(spec, &generate(spec).0)
}

/// Calibrates `samples`, a log of `spec`'s sensor; the largest errors as [`recovery`].
fn recovery_of(spec: &Spec, samples: &[phil_calibrate_imu::Sample]) -> ([f64; 3], [f64; 3]) {
    let cal = calibrate(samples, &Options::default()).unwrap();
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
    // The reported 1σ describe the errors: every gyro parameter's error in σ.
    let truth: Vec<f64> = [
        &spec.gyro.misalignment[..],
        &spec.gyro.scale,
        &spec.gyro.bias_rad_s,
    ]
    .concat();
    let z: Vec<f64> = (0..12)
        .map(|i| (cal.gyro_fit.params[i] - truth[i]).abs() / cal.gyro_fit.sigma[i])
        .collect();
    let sigma: Vec<String> = cal
        .gyro_fit
        .sigma
        .iter()
        .map(|s| format!("{s:.1e}"))
        .collect();
    println!("gyro errors in σ: {z:.2?}; σ {sigma:?}");
    // Misalignment and scale within 5σ; the bias's σ is optimistic (its static-interval
    // residuals share one pooled variance with the transitions'), so it is only printed.
    assert!(z[..9].iter().all(|z| z.is_finite() && *z < 5.0), "{z:?}");
    // A log that determines the misalignment has it applied: the full model predicts held-out
    // poses best (the simpler models leave the true misalignment in every rotation).
    println!("gyro held-out errors: {:?}", cal.gyro_held_out_deg);
    assert_eq!(cal.gyro_model, phil_calibrate_imu::gyro::Model::Full);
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

/// The navX logs' own artefact: the sensor updates at 200/3 Hz and a logger polls it at
/// 97.5 Hz, writing a row per poll (a repeat when nothing new arrived), with no timestamps.
/// Read back through the CSV reader, the readings on the sensor's fitted clock calibrate as
/// well as the sensor's own samples; at their row times (late by up to one row) the gyro
/// fit is worse.
#[test]
fn a_polled_navx_log_calibrates_on_the_sensor_clock() {
    use phil_calibrate_imu::csv::{Format, Timing, parse};
    let spec = Spec {
        rate_hz: 200.0 / 3.0,
        accel_noise_g: 0.001,
        seed: 5,
        ..Spec::default()
    };
    let (samples, _) = generate(&spec);
    let (row_hz, phase_s) = (97.5, 0.0037);
    let mut text = String::from("accl_x,accel_y,accel_z,gyro_x,gyro_y,gyro_z,time\n");
    let (mut next, mut row) = (0, 0usize);
    let end_s = samples.last().unwrap().t_s;
    while phase_s + row as f64 / row_hz <= end_s {
        let t = phase_s + row as f64 / row_hz;
        while next < samples.len() && samples[next].t_s <= t {
            next += 1;
        }
        let s = &samples[next - 1];
        let d = s.gyro_rad_s.map(f64::to_degrees);
        text += &format!(
            "{:.7},{:.7},{:.7},{:.6},{:.6},{:.6},0\n",
            s.accel_g[0], s.accel_g[1], s.accel_g[2], d[0], d[1], d[2]
        );
        row += 1;
    }
    let sensor = parse(&text, None, None, Timing::Sensor).unwrap();
    let rows = parse(&text, None, None, Timing::Rows).unwrap();
    assert_eq!(sensor.format, Format::A);
    // Every reading but possibly the last (after the last poll).
    assert!(samples.len() - sensor.samples.len() <= 1);
    let period_s = sensor.sensor_period_s.unwrap();
    println!(
        "{} rows, {} repeats; fitted sensor period {:.4} ms (true {:.4} ms)",
        row,
        sensor.repeated_rows,
        period_s * 1e3,
        1e3 / spec.rate_hz
    );
    assert!((period_s * spec.rate_hz - 1.0).abs() < 1e-4);
    println!("sensor clock:");
    let (acc, on_sensor) = recovery_of(&spec, &sensor.samples);
    println!("row times:");
    let (_, on_rows) = recovery_of(&spec, &rows.samples);
    assert!(acc.iter().all(|e| *e < 1e-4), "accel errors {acc:?}");
    assert!(
        on_sensor.iter().all(|e| *e < 1e-3),
        "gyro errors {on_sensor:?}"
    );
    assert!(on_sensor[0] < on_rows[0], "{on_sensor:?} vs {on_rows:?}");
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

/// The same log, sent by a robot and recorded by the service: read back from the `.wpilog`
/// (m/s² and rad/s in `ImuSample`s on the co-processor clock), it calibrates to the same
/// parameters as the samples themselves.
#[test]
fn a_recorded_log_calibrates_like_its_samples() {
    use phil_fusion::imu_calibration::STANDARD_GRAVITY_M_S2;
    use phil_recording::{Data, RecordingWriter};
    use phil_wire::{ImuSample, Stamp, imu_valid};
    let spec = Spec {
        accel_noise_g: 0.001,
        ..Spec::default()
    };
    let (samples, _) = generate(&spec);
    let mut w = RecordingWriter::new("");
    w.write(0, &Data::Config("team = 9999\n".into()));
    let t0_us = 5_000_000_000u64;
    for s in &samples {
        let t_us = t0_us + (s.t_s * 1e6).round() as u64;
        w.write(
            t_us,
            &Data::Imu(ImuSample {
                stamp: Stamp::coproc(t_us),
                valid: imu_valid::RATE | imu_valid::ACCEL,
                yaw_rad: 0.0,
                rate_rad_s: s.gyro_rad_s,
                accel_m_s2: s.accel_g.map(|a| a * STANDARD_GRAVITY_M_S2),
                temperature_c: 0.0,
            }),
        );
    }
    // A sample without an accelerometer is skipped, not an error.
    w.write(
        t0_us,
        &Data::Imu(ImuSample {
            stamp: Stamp::coproc(t0_us),
            valid: imu_valid::YAW,
            ..ImuSample::default()
        }),
    );
    let path = std::env::temp_dir().join(format!("phil-imu-rec-{}.wpilog", std::process::id()));
    std::fs::write(&path, w.bytes()).unwrap();
    let r = phil_calibrate_imu::recording::read(&path).unwrap();
    assert_eq!((r.samples.len(), r.skipped), (samples.len(), 1));
    assert!((r.rate_hz - spec.rate_hz).abs() < 0.5, "{} Hz", r.rate_hz);
    let direct = calibrate(&samples, &Options::default()).unwrap();
    let recorded = calibrate(&r.samples, &Options::default()).unwrap();
    let d = |a: &[f64], b: &[f64]| max_error(a, b);
    let (x, y) = (&direct.imu, &recorded.imu);
    // µs stamps and the m/s² round trip move the fit by far less than its tolerance.
    assert!(d(&x.accel.misalignment, &y.accel.misalignment) < 1e-5);
    assert!(d(&x.accel.scale, &y.accel.scale) < 1e-5);
    assert!(d(&x.accel.bias_g, &y.accel.bias_g) < 1e-5);
    assert!(d(&x.gyro.misalignment, &y.gyro.misalignment) < 1e-4);
    assert!(d(&x.gyro.scale, &y.gyro.scale) < 1e-4);
    assert!(d(&x.gyro.bias_rad_s, &y.gyro.bias_rad_s) < 1e-4);
    // And to the truth, as the samples do.
    assert!(d(&y.accel.scale, &spec.accel.scale) < 1e-4);
    assert!(d(&y.gyro.scale, &spec.gyro.scale) < 1e-3);
    let _ = std::fs::remove_file(&path);
}
