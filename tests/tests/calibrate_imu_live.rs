//! The guided IMU calibration on a connected robot, end to end: a robot streams a synthetic
//! calibration session (known miscalibration, robot axes) through the gateway; the fusion
//! process and `phil-calibrate-imu-live` both take it from the service's `imu` topic; the tool
//! counts the orientations, stops by itself and writes a calibration file the service loads,
//! with the known parameters recovered.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use phil_calibrate_imu::synthetic::{Spec, generate};
use phil_coproc::clock::monotonic_us;
use phil_coproc::ipc;
use phil_fusion::imu_calibration::{ImuCalibration, STANDARD_GRAVITY_M_S2};
use phil_tests::raw::{Robot, clock_synced};
use phil_tests::*;
use phil_tools::coproc_process::find_binary;
use phil_wire::{ImuSample, Kind, Message, Stamp, imu_valid};

#[test]
fn live_guided_calibration_recovers_the_robots_miscalibration() {
    let service = start_service("e2e-imu-cal");
    let instance = service.options.instance.clone();
    let out = std::env::temp_dir().join(format!("phil-imu-live-{}.toml", std::process::id()));
    let bin = find_binary("phil-calibrate-imu-live", "PHIL_CALIBRATE_IMU_LIVE_BIN")
        .expect("phil-calibrate-imu-live binary");
    let mut tool = Command::new(bin)
        .args(["--instance", &instance, "--out", out.to_str().unwrap()])
        .args(["--init-s", "4", "--orientations", "14", "--max-s", "90"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start phil-calibrate-imu-live");

    // Wait until the tool listens (fusion is the topic's other subscriber).
    let node = ipc::create_node(&instance, "test").unwrap();
    assert!(
        wait_for(Duration::from_secs(10), || {
            ipc::subscriber_count(&node, &instance, &ipc::IMU).unwrap_or(0) >= 2
        }),
        "the tool never subscribed to the imu topic"
    );

    // 16 orientations held 4 s, 100 Hz, sent ~25× faster than real time with their own stamps.
    let spec = Spec {
        init_s: 5.0,
        orientations: 16,
        ..Spec::default()
    };
    let (samples, _) = generate(&spec);
    let mut robot = Robot::new(service.addr, TEAM);
    let t0_us = monotonic_us();
    for chunk in samples.chunks(10) {
        let mut msgs = vec![clock_synced()];
        msgs.extend(chunk.iter().map(|s| {
            Message::Imu(ImuSample {
                stamp: Stamp::robot(t0_us + (s.t_s * 1e6).round() as u64),
                valid: imu_valid::RATE | imu_valid::ACCEL,
                rate_rad_s: s.gyro_rad_s,
                accel_m_s2: s.accel_g.map(|a| a * STANDARD_GRAVITY_M_S2),
                ..Default::default()
            })
        }));
        robot.send(Kind::Samples, &msgs);
        std::thread::sleep(Duration::from_micros(4_000));
    }

    let deadline = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(s) = tool.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < deadline, "the tool did not stop by itself");
        std::thread::sleep(Duration::from_millis(50));
    };
    let output = tool.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    println!("{stdout}");
    assert!(status.success(), "{stdout}\n{stderr}");
    assert!(
        stdout.contains("orientations held: 14 / 14 (enough"),
        "{stdout}"
    );

    let cal = ImuCalibration::from_toml_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let _ = std::fs::remove_file(&out);
    let close = |a: &[f64], b: &[f64], tol: f64| a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol);
    assert!(
        close(&cal.accel.scale, &spec.accel.scale, 1e-3),
        "{:?}",
        cal.accel
    );
    assert!(
        close(&cal.accel.bias_g, &spec.accel.bias_g, 1e-3),
        "{:?}",
        cal.accel
    );
    assert!(
        close(&cal.gyro.scale, &spec.gyro.scale, 3e-3),
        "{:?}",
        cal.gyro
    );
    assert!(
        close(&cal.gyro.bias_rad_s, &spec.gyro.bias_rad_s, 1e-3),
        "{:?}",
        cal.gyro
    );
}
