//! phil-map on the recorded motion-capture trials (../shared/datasets, see datasets/README.md),
//! through the command line, scored against the trials' field.json.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

const DATASETS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/datasets/phil");

fn trial(name: &str) -> PathBuf {
    Path::new(DATASETS).join(name)
}

fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("phil-map-test-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// Runs phil-map; returns (success, stdout, stderr).
fn phil_map(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_phil-map"))
        .args(args)
        .output()
        .expect("run phil-map");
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

fn f(v: &Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("{path:?} missing in {v}"))
}

/// Builds a map of `name` with the given extra arguments; returns the JSON summary and the
/// layout path.
fn build(name: &str, tag: &str, extra: &[&str]) -> (Value, PathBuf, PathBuf) {
    let dir = trial(name);
    let out = scratch(tag);
    let layout = out.join("built.json");
    let fmap = out.join("built.fmap");
    let field = dir.join("field.json");
    let mut args: Vec<&str> = vec![
        dir.to_str().unwrap(),
        "--out",
        layout.to_str().unwrap(),
        "--fmap",
        fmap.to_str().unwrap(),
        "--compare",
        field.to_str().unwrap(),
        "--json",
        "-q",
    ];
    args.extend_from_slice(extra);
    let (ok, stdout, stderr) = phil_map(&args);
    assert!(ok, "phil-map failed: {stderr}\n{stdout}");
    (last_json(&stdout), layout, fmap)
}

#[test]
fn trial0_ps3_eye_map_matches_the_surveyed_layout_and_serves_phil_eval() {
    let (j, layout, fmap) = build("turtlebot_3_17_trial0", "t0c2", &["--camera", "2"]);
    let med = f(&j, &["compare", "raw", "median_m"]);
    let p90 = f(&j, &["compare", "raw", "p90_m"]);
    let med_deg = f(&j, &["compare", "raw", "median_deg"]);
    let p90_deg = f(&j, &["compare", "raw", "p90_deg"]);
    println!(
        "trial 0, camera 2: {} tags, position median {:.1} cm p90 {:.1} cm, orientation median \
         {med_deg:.2}° p90 {p90_deg:.2}°, median σ {:.1} mm, {:.1} s",
        j["tags"],
        med * 100.0,
        p90 * 100.0,
        f(&j, &["median_sigma_m"]) * 1000.0,
        f(&j, &["seconds"])
    );
    assert_eq!(j["tags"].as_u64(), Some(48), "{j}");
    assert!(j["unplaced"].as_array().unwrap().is_empty(), "{j}");
    assert!(med <= 0.05, "median position error {med} m");
    assert!(med_deg <= 3.0, "median orientation error {med_deg}°");
    // The layout reads back; the .fmap has every tag as a 4×4 row-major transform.
    let l = phil_camera_model::field::FieldLayout::load(&layout).unwrap();
    assert_eq!(l.tags.len(), 48);
    let fm: Value = serde_json::from_str(&std::fs::read_to_string(&fmap).unwrap()).unwrap();
    let fids = fm["fiducials"].as_array().unwrap();
    assert_eq!(fids.len(), 48);
    assert_eq!(fids[0]["transform"].as_array().unwrap().len(), 16);
    assert!((fids[0]["size"].as_f64().unwrap() - 85.3).abs() < 1e-9);

    // phil-eval with the built layout instead of field.json.
    let dir = trial("turtlebot_3_17_trial0");
    let with = |field: Option<PathBuf>| {
        let mut o = phil_eval::EvalOptions::new(&dir);
        o.field = field;
        phil_eval::run(&o).unwrap().filter.position_rmse_m
    };
    let reference = with(None);
    let built = with(Some(layout));
    println!(
        "phil-eval trial 0: RMSE {:.2} cm with field.json, {:.2} cm with the built map",
        reference * 100.0,
        built * 100.0
    );
    // Within 1 cm of field.json's: the map is in the frame the given mount and calibration
    // define (see `build_map`).
    assert!(built - reference <= 0.01, "{built} vs {reference}");
}

#[test]
fn trial0_c920_is_learned_to_be_the_noisier_camera_and_does_not_hurt() {
    let (both, _, _) = build(
        "turtlebot_3_17_trial0",
        "t0c12",
        &["--camera", "1", "--camera", "2"],
    );
    let cams = both["cameras"].as_array().unwrap();
    let noise = |id: u64| {
        let c = cams.iter().find(|c| c["id"].as_u64() == Some(id)).unwrap();
        let p = c["pose_sigma"].as_array().unwrap();
        (p[0].as_f64().unwrap(), p[1].as_f64().unwrap())
    };
    let (r1, b1) = noise(1);
    let (r2, b2) = noise(2);
    println!(
        "trial 0, cameras 1+2: position median {:.1} cm p90 {:.1} cm; learned noise C920 range \
         {:.1} % bearing {:.2}°, PS3 range {:.1} % bearing {:.2}°",
        f(&both, &["compare", "raw", "median_m"]) * 100.0,
        f(&both, &["compare", "raw", "p90_m"]) * 100.0,
        r1 * 100.0,
        b1.to_degrees(),
        r2 * 100.0,
        b2.to_degrees()
    );
    // The C920's miscalibration shows in its learned noise, so it weighs far less ...
    assert!(r1 > 4.0 * r2 && b1 > 4.0 * b2, "{cams:?}");
    assert_eq!(both["tags"].as_u64(), Some(48));
    // ... and so much noisier than the PS3 Eye that the gate leaves it out ...
    let c920 = cams.iter().find(|c| c["id"].as_u64() == Some(1)).unwrap();
    println!(
        "trial 0: C920 noise ratio {:.1}, used {}: {}",
        c920["noise_ratio"].as_f64().unwrap(),
        c920["used"],
        c920["why"]
    );
    assert_eq!(c920["used"], Value::Bool(false), "{c920}");
    // ... so the map with it is no worse than the map without it.
    let (ps3, _, _) = build("turtlebot_3_17_trial0", "t0c2b", &["--camera", "2"]);
    let m = |j: &Value, k: &str| f(j, &["compare", "raw", k]);
    println!(
        "trial 0: camera 2 only position median {:.2} cm p90 {:.2} cm, orientation median \
         {:.2}° p90 {:.2}°; cameras 1+2 position median {:.2} cm p90 {:.2} cm, orientation \
         median {:.2}° p90 {:.2}°",
        m(&ps3, "median_m") * 100.0,
        m(&ps3, "p90_m") * 100.0,
        m(&ps3, "median_deg"),
        m(&ps3, "p90_deg"),
        m(&both, "median_m") * 100.0,
        m(&both, "p90_m") * 100.0,
        m(&both, "median_deg"),
        m(&both, "p90_deg")
    );
    for k in ["median_m", "p90_m"] {
        assert!(m(&both, k) <= m(&ps3, k) + 0.001, "{k}: {both} vs {ps3}");
    }
    for k in ["median_deg", "p90_deg"] {
        assert!(m(&both, k) <= m(&ps3, k) + 0.01, "{k}: {both} vs {ps3}");
    }
}

#[test]
fn trial2_c920_only() {
    let (j, _, _) = build("turtlebot_3_17_trial2", "t2", &[]);
    println!(
        "trial 2 (C920 only): {} tags, position median {:.1} cm p90 {:.1} cm, orientation \
         median {:.1}°, median σ {:.1} mm",
        j["tags"],
        f(&j, &["compare", "raw", "median_m"]) * 100.0,
        f(&j, &["compare", "raw", "p90_m"]) * 100.0,
        f(&j, &["compare", "raw", "median_deg"]),
        f(&j, &["median_sigma_m"]) * 1000.0
    );
    assert!(j["tags"].as_u64().unwrap() >= 30, "{j}");
    // The only camera is never gated out, however noisy.
    let cams = j["cameras"].as_array().unwrap();
    assert_eq!(cams.len(), 1, "{j}");
    assert_eq!(cams[0]["used"], Value::Bool(true), "{j}");
    // A poor camera gives a poor map, and the map says so: its σ are centimetres.
    assert!(f(&j, &["median_sigma_m"]) > 0.01);
}

#[test]
fn bad_sources_are_clear_errors() {
    let out = scratch("bad");
    let layout = out.join("x.json");
    let (ok, _, err) = phil_map(&[
        out.join("nope").to_str().unwrap(),
        "--out",
        layout.to_str().unwrap(),
    ]);
    assert!(
        !ok && err.contains("neither a phil-eval-v1 directory nor a recording"),
        "{err}"
    );
    // A file that is not a recording.
    let junk = out.join("junk.wpilog");
    std::fs::write(&junk, b"not a log").unwrap();
    let (ok, _, err) = phil_map(&[junk.to_str().unwrap(), "--out", layout.to_str().unwrap()]);
    assert!(!ok && err.contains("junk.wpilog"), "{err}");
    let t0 = trial("turtlebot_3_17_trial0");
    let (ok, _, err) = phil_map(&[
        t0.to_str().unwrap(),
        "--out",
        layout.to_str().unwrap(),
        "--camera",
        "7",
    ]);
    assert!(!ok && err.contains("--camera 7"), "{err}");
    let (ok, _, err) = phil_map(&[
        t0.to_str().unwrap(),
        "--out",
        layout.to_str().unwrap(),
        "--pin-tag",
        "99",
    ]);
    assert!(!ok && err.contains("pinned tag 99"), "{err}");
}
