//! phil-eval on the shipped motion-capture trials: the filter must beat the dead-reckoning
//! baseline (and WPILib's estimator, when the peer venv is there), keep the heading within 1°,
//! and run on trials that lack files or streams.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

const DATASETS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/datasets/phil");
const WORKSPACE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");

fn trial(name: &str) -> PathBuf {
    Path::new(DATASETS).join(name)
}

fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("phil-eval-test-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// Runs phil-eval; returns (success, stdout, stderr).
fn phil_eval(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_phil-eval"))
        .args(args)
        .output()
        .expect("run phil-eval");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn last_json(stdout: &str) -> Value {
    let line = stdout.lines().last().expect("output");
    serde_json::from_str(line).unwrap_or_else(|e| panic!("last line is not JSON ({e}): {line}"))
}

fn num(v: &Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("{path:?} missing in {v}"))
}

/// WPILib's estimator on the same inputs, if the peer venv exists (test.sh creates it).
fn wpilib(inputs: &Path) -> Option<Value> {
    let python = Path::new(WORKSPACE).join(".venv/bin/python");
    if !python.exists() {
        if std::env::var_os("PHIL_REQUIRE_WPILIB").is_some() {
            panic!("{} missing (see peers/README.md)", python.display());
        }
        eprintln!(
            "note: {} missing, WPILib comparison skipped (see peers/README.md)",
            python.display()
        );
        return None;
    }
    let out = Command::new(python)
        .arg(Path::new(WORKSPACE).join("peers/wpilib_estimator.py"))
        .arg(inputs)
        .arg("--json")
        .output()
        .expect("run wpilib_estimator.py");
    assert!(
        out.status.success(),
        "wpilib_estimator.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(last_json(&String::from_utf8_lossy(&out.stdout)))
}

fn check_trial(name: &str, reference_baseline_rmse_m: f64) {
    let dir = scratch(name);
    let plot = dir.join("plot.png");
    let inputs = dir.join("inputs.json");
    let t = trial(name);
    let (ok, stdout, stderr) = phil_eval(&[
        "--json",
        t.to_str().unwrap(),
        "--plot",
        plot.to_str().unwrap(),
        "--export-inputs",
        inputs.to_str().unwrap(),
    ]);
    assert!(ok, "phil-eval failed: {stderr}");
    assert!(stderr.contains("filtering 100%"), "progress line: {stderr}");
    let j = last_json(&stdout);
    let rmse = num(&j, &["position_rmse_m"]);
    let base = num(&j, &["baseline", "position_rmse_m"]);
    let heading = num(&j, &["heading_rmse_deg"]);
    eprintln!("{name}: phil {rmse:.4} m, baseline {base:.4} m, heading {heading:.3}°");
    // The baseline reproduces the README's reference number.
    assert!(
        (base - reference_baseline_rmse_m).abs() < 0.0006,
        "baseline {base} vs README {reference_baseline_rmse_m}"
    );
    assert!(
        rmse <= base,
        "phil {rmse} m worse than dead reckoning {base} m"
    );
    assert!(heading <= 1.0, "heading RMSE {heading}°");
    assert!(num(&j, &["position_max_m"]) < 0.1);
    assert!(j["rejected"].is_object());
    assert_eq!(
        j["counters"]["relocalizations"].as_u64(),
        Some(0),
        "no relocalisation on a calm trial"
    );
    let png = std::fs::read(&plot).expect("plot written");
    assert!(
        png.starts_with(b"\x89PNG") && png.len() > 20_000,
        "plot is not a real PNG"
    );
    if let Some(w) = wpilib(&inputs) {
        let wr = num(&w, &["position_rmse_m"]);
        eprintln!("{name}: WPILib {wr:.4} m");
        assert!(rmse <= wr, "phil {rmse} m worse than WPILib {wr} m");
        assert!(
            (num(&w, &["baseline", "position_rmse_m"]) - base).abs() < 1e-4,
            "same inputs"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn trial0_beats_baseline() {
    check_trial("turtlebot_3_17_trial0", 0.014);
}

#[test]
fn trial2_beats_baseline_despite_bad_camera() {
    check_trial("turtlebot_3_17_trial2", 0.019);
}

/// Copies a trial, optionally without some files and with some CSV columns emptied.
fn degraded_copy(name: &str, tag: &str, drop: &[&str], empty_imu_cols: &[&str]) -> PathBuf {
    let src = trial(name);
    let dst = scratch(tag);
    for entry in std::fs::read_dir(&src).expect("trial dir") {
        let entry = entry.expect("entry");
        let file = entry.file_name().to_string_lossy().into_owned();
        if drop.contains(&file.as_str()) {
            continue;
        }
        let text = std::fs::read_to_string(entry.path()).expect("read");
        let text = if file == "imu.csv" && !empty_imu_cols.is_empty() {
            let mut lines = text.lines();
            let header = lines.next().expect("header").to_string();
            let blank: Vec<bool> = header
                .split(',')
                .map(|h| empty_imu_cols.contains(&h))
                .collect();
            let mut out = header.clone() + "\n";
            for l in lines {
                let f: Vec<&str> = l
                    .split(',')
                    .zip(&blank)
                    .map(|(v, b)| if *b { "" } else { v })
                    .collect();
                out += &(f.join(",") + "\n");
            }
            out
        } else {
            text
        };
        std::fs::write(dst.join(&file), text).expect("write");
    }
    dst
}

#[test]
fn runs_without_tags_and_without_gyro() {
    let gyro = ["gyro_x", "gyro_y", "gyro_z"];
    let cases: Vec<(&str, Vec<&str>, Vec<&str>, f64)> = vec![
        ("no-tags", vec!["tags.csv"], vec![], 0.03),
        ("no-field", vec!["field.json"], vec![], 0.03),
        ("no-gyro-rate", vec![], gyro.to_vec(), 0.03),
        (
            "no-gyro-at-all",
            vec!["tags.csv"],
            vec!["yaw", "gyro_x", "gyro_y", "gyro_z"],
            0.2,
        ),
        (
            "no-imu-with-tags",
            vec![],
            vec![
                "yaw", "gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z",
            ],
            0.2,
        ),
    ];
    for (tag, drop, cols, max_rmse) in cases {
        let dir = degraded_copy("turtlebot_3_17_trial0", tag, &drop, &cols);
        let (ok, stdout, stderr) = phil_eval(&["--json", "--quiet", dir.to_str().unwrap()]);
        assert!(ok, "{tag}: phil-eval failed: {stderr}");
        let j = last_json(&stdout);
        let rmse = num(&j, &["position_rmse_m"]);
        eprintln!(
            "{tag}: phil {rmse:.4} m, baseline {:.4} m ({})",
            num(&j, &["baseline", "position_rmse_m"]),
            j["baseline_source"]
        );
        assert!(rmse.is_finite() && rmse < max_rmse, "{tag}: RMSE {rmse}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn bad_files_name_file_and_line() {
    let dir = degraded_copy("turtlebot_3_17_trial0", "bad-line", &[], &[]);
    let wheels = dir.join("wheels.csv");
    let good = std::fs::read_to_string(&wheels).unwrap();
    std::fs::write(&wheels, good.replacen("\n0.209383,", "\n0.209383x,", 1)).unwrap();
    let (ok, _, stderr) = phil_eval(&["--quiet", dir.to_str().unwrap()]);
    assert!(!ok);
    assert!(
        stderr.contains("wheels.csv") && stderr.contains("line 4"),
        "{stderr}"
    );
    std::fs::write(&wheels, good).unwrap();

    std::fs::remove_file(dir.join("truth.csv")).unwrap();
    let (ok, _, stderr) = phil_eval(&["--quiet", dir.to_str().unwrap()]);
    assert!(!ok);
    assert!(stderr.contains("truth.csv"), "{stderr}");

    std::fs::write(
        dir.join("meta.json"),
        "{\"format\": \"phil-eval-v1\",\n \"robot\": {}}",
    )
    .unwrap();
    let (ok, _, stderr) = phil_eval(&["--quiet", dir.to_str().unwrap()]);
    assert!(!ok);
    assert!(
        stderr.contains("meta.json") && stderr.contains("line"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn parse_of_the_files_is_load() {
    use phil_eval::dataset::{Trial, TrialFiles};
    // Trial::parse (what the `dataset` fuzz target drives) is Trial::load without the reading.
    for (name, drop) in [
        ("turtlebot_3_17_trial0", &[][..]),
        ("turtlebot_3_17_trial2", &[][..]),
        ("turtlebot_3_17_trial0", &["tags.csv", "field.json"][..]),
    ] {
        let dir = if drop.is_empty() {
            trial(name)
        } else {
            degraded_copy(name, "parse-vs-load", drop, &[])
        };
        let read = |f: &str| std::fs::read_to_string(dir.join(f)).ok();
        let texts: Vec<Option<String>> = [
            "meta.json",
            "imu.csv",
            "wheels.csv",
            "truth.csv",
            "tags.csv",
            "field.json",
        ]
        .map(read)
        .into();
        let files = TrialFiles {
            meta: texts[0].as_deref().unwrap(),
            imu: texts[1].as_deref().unwrap(),
            wheels: texts[2].as_deref().unwrap(),
            truth: texts[3].as_deref().unwrap(),
            tags: texts[4].as_deref(),
            field: texts[5].as_deref(),
        };
        let loaded = Trial::load(&dir).unwrap();
        let parsed = Trial::parse(&dir, &files).unwrap();
        assert_eq!(
            format!("{loaded:?}"),
            format!("{parsed:?}"),
            "{name} {drop:?}"
        );
        assert_eq!(loaded.warnings.is_empty(), drop.is_empty());
        // Errors name the same file and line either way.
        let bad = files.wheels.replacen('\n', "\nx", 2);
        let e_parse = Trial::parse(
            &dir,
            &TrialFiles {
                wheels: &bad,
                ..files
            },
        )
        .unwrap_err();
        assert!(
            format!("{e_parse:#}").contains(&format!("{}", dir.join("wheels.csv").display())),
            "{e_parse:#}"
        );
        if !drop.is_empty() {
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
}

/// `--config` takes the service's own `phil.toml` and applies it as the service does: the
/// shipped file (the defaults) changes nothing, a changed `[ekf]` key changes the run exactly as
/// the same key in a bare `[ekf]` file does, the other sections are the service's business, and
/// a bad key is named.
#[test]
fn the_services_config_file_is_applied_as_the_service_applies_it() {
    let t = trial("turtlebot_3_17_trial0");
    let t = t.to_str().unwrap();
    let rmse = |extra: &[&str]| {
        let mut args = vec!["--json", "--quiet", t];
        args.extend_from_slice(extra);
        let (ok, stdout, stderr) = phil_eval(&args);
        assert!(ok, "phil-eval {extra:?} failed: {stderr}");
        num(&last_json(&stdout), &["position_rmse_m"])
    };
    let shipped = Path::new(WORKSPACE).join("coproc/config/phil.toml");
    let default = rmse(&[]);
    assert_eq!(rmse(&["--config", shipped.to_str().unwrap()]), default);

    let dir = scratch("config");
    let service = dir.join("service.toml");
    std::fs::write(
        &service,
        "team = 254\n[gateway]\nbind = \"127.0.0.1:5800\"\n[nt]\nenabled = false\n\
         [ekf]\nwheel_speed_sigma_mps = 0.5\n",
    )
    .unwrap();
    let bare = dir.join("bare.toml");
    std::fs::write(&bare, "wheel_speed_sigma_mps = 0.5\n").unwrap();
    let from_service = rmse(&["--config", service.to_str().unwrap()]);
    assert_ne!(from_service, default, "the [ekf] key was not applied");
    assert_eq!(from_service, rmse(&["--config", bare.to_str().unwrap()]));

    let bad = dir.join("bad.toml");
    for (text, named) in [
        ("[ekf]\nwheel_speed_sigma = 0.5\n", "wheel_speed_sigma"),
        ("[drive]\ntrack_width_m = -1.0\n", "drive.track_width_m"),
        ("[fusion]\nimu_history_len = 1\n", "fusion.imu_history_len"),
    ] {
        std::fs::write(&bad, text).unwrap();
        let (ok, _, stderr) = phil_eval(&["--quiet", t, "--config", bad.to_str().unwrap()]);
        assert!(!ok, "{text:?} was accepted");
        assert!(stderr.contains(named), "{text:?}: {stderr}");
    }
}

/// `[imu] calibration` in the service's config is applied to every IMU sample of the replay, as
/// the fusion process applies it: an identity calibration changes nothing, a gyro scale error
/// changes the run, a missing file is named.
#[test]
fn the_imu_calibration_of_the_config_is_applied() {
    use phil_fusion::imu_calibration::ImuCalibration;
    let t = trial("turtlebot_3_17_trial0");
    let t = t.to_str().unwrap();
    let rmse = |extra: &[&str]| {
        let mut args = vec!["--json", "--quiet", t];
        args.extend_from_slice(extra);
        let (ok, stdout, stderr) = phil_eval(&args);
        assert!(ok, "phil-eval {extra:?} failed: {stderr}");
        num(&last_json(&stdout), &["position_rmse_m"])
    };
    let dir = scratch("imu-calibration");
    let config = |cal: &ImuCalibration, name: &str| {
        let file = dir.join(format!("{name}.cal.toml"));
        std::fs::write(&file, cal.to_toml_string()).unwrap();
        let service = dir.join(format!("{name}.toml"));
        std::fs::write(
            &service,
            format!("[imu]\ncalibration = {:?}\n", file.display().to_string()),
        )
        .unwrap();
        service
    };
    let default = rmse(&[]);
    let identity = config(&ImuCalibration::identity(), "identity");
    assert_eq!(rmse(&["--config", identity.to_str().unwrap()]), default);
    let mut off = ImuCalibration::identity();
    off.gyro.scale = [1.0, 1.0, 1.2];
    let off = config(&off, "off");
    assert_ne!(rmse(&["--config", off.to_str().unwrap()]), default);
    let missing = dir.join("missing.toml");
    std::fs::write(&missing, "[imu]\ncalibration = \"/nonexistent/cal.toml\"\n").unwrap();
    let (ok, _, stderr) = phil_eval(&["--quiet", t, "--config", missing.to_str().unwrap()]);
    assert!(!ok && stderr.contains("imu.calibration"), "{stderr}");
}
