//! phil-calibrate-imu on the 2018 study's navX logs (`shared/datasets/phil-imu/`): the two
//! calibration logs converge near identity and tighten the static magnitudes around 1 g; the
//! still logs are a clear "no rotations found".

use std::path::{Path, PathBuf};
use std::process::Command;

use phil_fusion::imu_calibration::ImuCalibration;
use serde_json::Value;

const DATASETS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../../shared/datasets/phil-imu"
);

fn log(name: &str) -> PathBuf {
    Path::new(DATASETS).join(name)
}

fn run(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_phil-calibrate-imu"))
        .args(args)
        .output()
        .expect("run phil-calibrate-imu");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn nums(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn calibrate(name: &str, format: &str) {
    let dir = std::env::temp_dir().join(format!(
        "phil-calibrate-imu-{}-{format}",
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let (out, plot, res) = (
        dir.join("cal.toml"),
        dir.join("detector.png"),
        dir.join("residuals.csv"),
    );
    let path = log(name);
    let (ok, stdout, stderr) = run(&[
        path.to_str().unwrap(),
        "--format",
        format,
        "--out",
        out.to_str().unwrap(),
        "--plot",
        plot.to_str().unwrap(),
        "--residuals",
        res.to_str().unwrap(),
        "--json",
    ]);
    assert!(ok, "{stdout}\n{stderr}");
    println!("{stdout}");
    let j: Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    let (a, g) = (&j["accel"], &j["gyro"]);
    assert!(
        nums(&a["misalignment"]).iter().all(|m| m.abs() < 0.005),
        "{a}"
    );
    assert!(
        nums(&a["scale"]).iter().all(|s| (s - 1.0).abs() < 0.02),
        "{a}"
    );
    assert!(nums(&a["bias"]).iter().all(|b| b.abs() < 0.03), "{a}");
    // On the sensor's clock the full model's gyro misalignments are ≤ 0.0123 rad (A) and
    // ≤ 0.0074 rad (B), each within 3.1σ of zero: what hand rotations at 66.7 Hz determine (at
    // row times A's γ_zy was 0.024). Held out, they predict worse than none, so the applied
    // calibration (`gyro`) is the model cross-validation picks, here the bias alone.
    let full = &j["gyro_full"];
    assert!(
        nums(&full["misalignment"]).iter().all(|m| m.abs() < 0.015),
        "{full}"
    );
    assert!(
        nums(&full["scale"]).iter().all(|s| (s - 1.0).abs() < 0.02),
        "{full}"
    );
    let held = &j["gyro_held_out_deg"];
    let model = j["gyro_model"].as_str().unwrap();
    let error = |m: &str| held[m].as_f64().unwrap_or_else(|| panic!("{m} in {held}"));
    for m in ["bias", "scale+bias", "full"] {
        assert!(
            error(model) <= error(m) && error(m) < 2.0,
            "{model}: {held}"
        );
    }
    assert_eq!(model, "bias", "{held}");
    assert!(
        nums(&g["misalignment"]).iter().all(|m| m.abs() < 0.005),
        "{g}"
    );
    assert!(
        nums(&g["scale"]).iter().all(|s| (s - 1.0).abs() < 0.02),
        "{g}"
    );
    assert!(nums(&g["bias"]).iter().all(|b| b.abs() < 0.005), "{g}");
    // Every parameter's 1σ is reported (the full model's): the gyro's misalignments are
    // determined to ≈ 1.4–6 mrad by these logs, its scales to < 1 %.
    let s = &j["gyro_sigma"];
    assert!(
        nums(&s["misalignment"])
            .iter()
            .all(|v| *v > 0.0 && *v < 0.01),
        "{s}"
    );
    for (m, sigma) in nums(&full["misalignment"])
        .iter()
        .zip(nums(&s["misalignment"]))
    {
        assert!(m.abs() < 3.5 * sigma, "{full} {s}");
    }
    assert!(
        nums(&s["scale"]).iter().all(|v| *v > 0.0 && *v < 0.01),
        "{s}"
    );
    assert_eq!(j["gyro_correlation"].as_array().map(Vec::len), Some(12));
    assert!(j["static_intervals"].as_u64().unwrap() >= 30);
    let m = &j["magnitude_std_g"];
    let (before, after) = (m["before"].as_f64().unwrap(), m["after"].as_f64().unwrap());
    assert!(after < before / 10.0 && after < 1e-3, "{m}");
    let d = &j["gravity_direction_rms_deg"];
    assert!(
        d["after"].as_f64().unwrap() <= d["before"].as_f64().unwrap(),
        "{d}"
    );
    // The file is one the service loads.
    let cal = ImuCalibration::from_toml_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    for (file, printed) in cal.accel.scale.iter().zip(nums(&a["scale"])) {
        assert!((file - printed).abs() < 1e-12);
    }
    assert!(std::fs::metadata(&plot).unwrap().len() > 10_000);
    let rows = std::fs::read_to_string(&res).unwrap();
    assert_eq!(
        rows.lines().count() as u64,
        1 + j["static_intervals"].as_u64().unwrap()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn format_a_calibration_log() {
    calibrate("imu_calibration_data_12_07_22-28-00.csv", "a");
}

#[test]
fn format_b_calibration_log() {
    calibrate("imu_12_07_nicolette1.csv", "b");
}

#[test]
fn still_logs_have_no_rotations() {
    for name in [
        "imu_drift_test/being_static_for_6_mins.csv",
        "stationary_logs/imu_data_12_15_13-34-09.csv",
        "stationary_logs/bad_data_test_mxp.csv",
    ] {
        let (ok, _, stderr) = run(&[log(name).to_str().unwrap()]);
        assert!(!ok);
        assert!(
            stderr.contains("no rotations found") && stderr.contains("still period"),
            "{name}: {stderr}"
        );
    }
}

#[test]
fn bad_input_is_a_clear_error() {
    let (ok, _, stderr) = run(&["/nonexistent/imu.csv"]);
    assert!(!ok && stderr.contains("cannot read"), "{stderr}");
    let dir = std::env::temp_dir().join(format!("phil-calibrate-imu-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.csv");
    std::fs::write(
        &bad,
        "accelx,accely,accelz,gyrox,gyroy,gyroz,time\n1,2,oops,0,0,0,0\n",
    )
    .unwrap();
    let (ok, _, stderr) = run(&[bad.to_str().unwrap()]);
    assert!(!ok && stderr.contains("line 2"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn guide_prints_the_sequence_and_the_progress_over_a_log() {
    let (ok, stdout, _) = run(&["--guide"]);
    assert!(ok && stdout.contains("36 to 50 times"), "{stdout}");
    let path = log("imu_12_07_nicolette1.csv");
    let (ok, stdout, stderr) = run(&["--guide", path.to_str().unwrap()]);
    assert!(ok, "{stderr}");
    let line = stdout
        .lines()
        .find(|l| l.starts_with("progress at the end of the log"))
        .expect("a progress line");
    // The log holds about 31 orientations after its still period.
    let held: usize = line
        .split("orientations held:")
        .nth(1)
        .and_then(|s| s.split('/').next())
        .and_then(|s| s.trim().parse().ok())
        .expect("a count");
    assert!((25..=36).contains(&held), "{line}");
}
