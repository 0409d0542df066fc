//! `phil-demo --practice-space` end to end: a room whose tags phil is not told about, mapped
//! from a recording of a 60 s lap (real service, synthetic cameras rendering the room, the
//! recorder, `phil-map`'s solver), then a match localized on the built map beside the same match
//! on the true map, and that match's recording replayed on both maps. Issue 18's synthetic
//! practice-space criteria, checked on the real path.

#[test]
fn a_practice_space_is_mapped_from_one_lap_and_localized_on() {
    let demo = phil_tools::coproc_process::find_coproc_binary()
        .unwrap()
        .with_file_name("phil-demo");
    let out = std::process::Command::new(&demo)
        .args(["--practice-space", "--duration", "30", "--json"])
        .output()
        .expect("run phil-demo");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "phil-demo failed: {stderr}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().expect("json line");
    let v: serde_json::Value = serde_json::from_str(last).expect("last line is JSON");
    let p = &v["practice_space"];
    let f = |k: &str| {
        p[k].as_f64()
            .unwrap_or_else(|| panic!("{k} missing in {last}"))
    };
    eprintln!("{last}");
    // The lap sees nearly every tag, and places every tag it saw twice or more.
    assert!(f("placed") >= 0.85 * f("tags"), "{last}");
    assert!(p["unplaced"].as_array().unwrap().is_empty(), "{last}");
    // The map, against the room's truth in the robot's start gauge: ≤ 2 cm and ≤ 1° median.
    assert!(f("map_median_m") <= 0.02, "{last}");
    assert!(f("map_median_deg") <= 1.0, "{last}");
    // Localizing on it, against the true map, in the same run: issue 18 asks for ≤ 1.5×. Two
    // live drives differ in every frame's timing as well as in the map (on the true map alone
    // 2.5–4.1 mm from run to run, so their ratio scattered 0.78–1.75 on the development VM),
    // so the bound is held on the paired replay: the true-map match's recording replayed with
    // its frames solved against each map, every other input shared (paired 1.09–1.19 where the
    // live ratio read 0.74–1.36, and 1.01–1.03 on a loaded machine where it read 0.15 and
    // 5.18). The live ratio is printed, not bounded: it measures the scheduler as much as the map.
    assert!(f("paired_rmse_ratio") <= 1.5, "{last}");
    // The paired replay is the live path: on the true map it re-solves the live fixes (all
    // but the gyro-aided single-tag ones bit for bit) and drops hardly any (a frame the
    // recorder missed, a single-tag solve the replayed heading tips over a check).
    let fixes = p["paired_fixes"][1].as_f64().unwrap();
    assert!(fixes > 100.0, "{last}");
    assert!(f("paired_identical_fixes") >= 0.5 * fixes, "{last}");
    assert!(
        p["paired_dropped"][1].as_f64().unwrap() <= 0.01 * fixes,
        "{last}"
    );
    // And the cameras did work on the built map (far better than wheels and gyro alone).
    assert!(f("built_map_rmse_m") <= 0.01, "{last}");
    assert!(
        f("built_map_rmse_m") < 0.5 * f("dead_reckoning_rmse_m"),
        "{last}"
    );
    // The recording the map came from is a real file the recorder wrote.
    let rec = std::path::Path::new(p["recording"].as_str().unwrap());
    assert!(
        rec.metadata().is_ok_and(|m| m.len() > 100_000),
        "{}",
        rec.display()
    );
}
