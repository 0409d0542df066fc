//! phil-stats on the shipped motion-capture trials.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

const DATASETS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/datasets/phil");

fn trial(name: &str) -> PathBuf {
    Path::new(DATASETS).join(name)
}

fn stats(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_phil-stats"))
        .args(args)
        .output()
        .expect("run phil-stats");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn json(dir: &Path, extra: &[&str]) -> Value {
    let mut args = vec![dir.to_str().unwrap(), "--json"];
    args.extend_from_slice(extra);
    let (ok, stdout, stderr) = stats(&args);
    assert!(ok, "{stdout}\n{stderr}");
    println!("{stdout}");
    serde_json::from_str(stdout.lines().last().unwrap()).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

#[test]
fn trial0_two_cameras() {
    let dir = trial("turtlebot_3_17_trial0");
    let tmp = std::env::temp_dir().join(format!("phil-stats-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    let (hist, plot) = (tmp.join("hist.png"), tmp.join("gaps.svg"));
    let j = json(
        &dir,
        &[
            "--histogram",
            hist.to_str().unwrap(),
            "--plot",
            plot.to_str().unwrap(),
        ],
    );
    let cams = j["cameras"].as_array().unwrap();
    assert_eq!(cams.len(), 2);
    // The PS3 Eye ran at 60 fps, the C920 at 30.
    assert!(
        (f(&cams[1]["median_fps"]) - 60.0).abs() < 1.0,
        "{}",
        cams[1]
    );
    assert!(
        (f(&cams[0]["median_fps"]) - 30.0).abs() < 2.0,
        "{}",
        cams[0]
    );
    let g = &j["fix_gaps"];
    assert!(f(&g["worst_s"]) >= f(&g["p95_s"]) && f(&g["p95_s"]) >= f(&g["median_s"]));
    let within = f(&j["within_criterion"]);
    assert!((0.8..1.0).contains(&within), "{within}");
    // The gate keeps the good detections and drops the bad ones.
    let gate = &j["gate"];
    assert!(f(&gate["accepted_median_error_m"]) < 0.1);
    assert!(f(&gate["rejected_median_error_m"]) > 0.3);
    assert!(std::fs::metadata(&hist).unwrap().len() > 5_000);
    assert!(std::fs::metadata(&plot).unwrap().len() > 5_000);
    let _ = std::fs::remove_dir_all(&tmp);

    // Fewer tags (a sparser placement): less of the match is covered.
    let sparse = json(&dir, &["--tags", "10,11,12,13"]);
    assert!(f(&sparse["within_criterion"]) < within);
    assert!(f(&sparse["fix_gaps"]["worst_s"]) >= f(&g["worst_s"]));
    // One camera only.
    let c2 = json(&dir, &["--camera", "2"]);
    assert_eq!(c2["cameras"].as_array().unwrap().len(), 1);
}

#[test]
fn trial2_goes_blind_at_the_end() {
    let j = json(&trial("turtlebot_3_17_trial2"), &[]);
    // The C920 detections stop at ≈ 42.7 s of a 47.8 s match.
    assert!(f(&j["fix_gaps"]["worst_s"]) > 5.0);
    assert!(f(&j["within_criterion"]) < 0.9);
}

#[test]
fn missing_directory_is_an_error() {
    let (ok, _, stderr) = stats(&["/nonexistent/trial"]);
    assert!(!ok && stderr.contains("not a directory"), "{stderr}");
}
