//! phil-map on the synthetic practice space: exact truth, realistic sensor faults.

use phil_map::output::{Comparison, compare};
use phil_map::practice::{BadCamera, PracticeConfig, PracticeSpace};
use phil_map::{Gauge, MapOptions, build_map};

fn summary(space: &PracticeSpace, r: &phil_map::MapResult) -> (f64, f64) {
    let c = compare(&r.tags, &space.tags);
    let s = Comparison::summary(&c.per_tag);
    (
        s["median_m"].as_f64().unwrap(),
        s["median_deg"].as_f64().unwrap(),
    )
}

#[test]
fn a_mapping_lap_recovers_the_room() {
    let space = PracticeSpace::generate(&PracticeConfig::default());
    assert!(space.misreads > 0, "the lap must contain misreads");
    let (t_s, pose) = space.start();
    let mut opts = MapOptions::new(Gauge::Start { t_s, pose });
    opts.progress = true;
    let r = build_map(&space.problem, &opts).unwrap();
    let (pos, deg) = summary(&space, &r);
    println!(
        "practice space: {} tags, {} observations ({} misreads), median error {:.1} mm, {:.2}°, \
         median σ {:.1} mm, wheel scale {:.4} (truth {:.4}), gyro bias {:.3} mrad/s (truth \
         {:.3}), {:.1} s",
        r.tags.len(),
        space.problem.observations.len(),
        space.misreads,
        pos * 1000.0,
        deg,
        r.median_sigma_m().unwrap() * 1000.0,
        r.wheel_scale,
        1.0 / (1.0 + space.config.wheel_scale_error),
        r.gyro_bias_rad_s * 1e3,
        space.config.gyro_bias_rad_s * 1e3,
        r.seconds
    );
    assert!(r.tags.len() >= 28, "placed {}", r.tags.len());
    // The gyro's drift is solved: its bias, plus what its scale error adds on a lap that
    // always turns the same way (the two are one drift there), within a quarter of that.
    let turned: f64 = space
        .truth
        .windows(2)
        .map(|w| phil_map::odometry::wrap(w[1].1[2] - w[0].1[2]))
        .sum();
    let drift = space.config.gyro_bias_rad_s
        + space.config.gyro_scale_error * turned / space.config.duration_s;
    assert!(
        (r.gyro_bias_rad_s - drift).abs() < 0.25 * drift.abs(),
        "gyro bias {} rad/s, the gyro's drift {drift}",
        r.gyro_bias_rad_s
    );
    assert!(pos <= 0.02, "median position error {pos} m");
    assert!(deg <= 1.0, "median orientation error {deg}°");
}

#[test]
fn nominal_mode_finds_the_tag_that_moved_5_cm_and_only_it() {
    let moved_id = 5;
    let cfg = PracticeConfig {
        seed: 3,
        moved: vec![(moved_id, [0.04, -0.03, 0.0])],
        ..Default::default()
    };
    let space = PracticeSpace::generate(&cfg);
    let opts = MapOptions::new(Gauge::Nominal {
        layout: space.nominal.clone(),
        sigma_m: 0.01,
        sigma_rad: 1f64.to_radians(),
        threshold_m: 0.03,
        threshold_rad: 3f64.to_radians(),
    });
    let r = build_map(&space.problem, &opts).unwrap();
    let flagged: Vec<u32> = r
        .tags
        .iter()
        .filter(|t| matches!(t.deviation, Some((_, _, true))))
        .map(|t| t.id)
        .collect();
    let moved = r.tags.iter().find(|t| t.id == moved_id).expect("placed");
    let (d, a, _) = moved.deviation.unwrap();
    let worst_other = r
        .tags
        .iter()
        .filter(|t| t.id != moved_id)
        .map(|t| t.deviation.unwrap().0)
        .fold(0.0, f64::max);
    println!(
        "nominal mode: tag {moved_id} moved 50 mm, found {:.1} mm / {:.2}°; largest deviation of \
         an unmoved tag {:.1} mm; flagged {flagged:?}",
        d * 1000.0,
        a.to_degrees(),
        worst_other * 1000.0
    );
    assert_eq!(flagged, vec![moved_id]);
    assert!((d - 0.05).abs() < 0.01, "moved tag deviation {d}");
    // Its estimate is where it went, not where the layout says.
    let truth = space.tags[&moved_id].translation.vector;
    assert!((moved.field_from_tag.translation.vector - truth).norm() < 0.01);
}

#[test]
fn tags_seen_once_or_cut_off_by_a_wheel_gap_are_reported_not_placed() {
    let mut space = PracticeSpace::generate(&PracticeConfig {
        seed: 11,
        duration_s: 30.0,
        ..Default::default()
    });
    let p = &mut space.problem;
    // Tag 900: one detection only.
    let mut once = p.observations[0];
    once.tag_id = 900;
    p.observations.push(once);
    // Tags 901, 902: seen only during a second stretch of driving that the wheel log does not
    // link to the first (a 5 s hole), where no other tag is seen.
    let t_end = p.wheels.last().unwrap().t_s;
    let last = *p.wheels.last().unwrap();
    let copied: Vec<_> = p
        .wheels
        .iter()
        .filter(|w| w.t_s >= 5.0 && w.t_s <= 10.0)
        .copied()
        .collect();
    let base = copied[0];
    for w in &copied {
        p.wheels.push(phil_map::WheelSample {
            t_s: w.t_s - 5.0 + t_end + 5.0,
            left_m: last.left_m + w.left_m - base.left_m,
            right_m: last.right_m + w.right_m - base.right_m,
        });
    }
    let extra: Vec<_> = p
        .observations
        .iter()
        .filter(|o| o.t_s >= 5.0 && o.t_s <= 10.0 && o.tag_id < 2)
        .map(|o| {
            let mut o = *o;
            o.t_s = o.t_s - 5.0 + t_end + 5.0;
            o.tag_id += 901;
            o
        })
        .collect();
    assert!(!extra.is_empty());
    p.observations.extend(extra);
    let (t_s, pose) = space.start();
    let r = build_map(&space.problem, &MapOptions::new(Gauge::Start { t_s, pose })).unwrap();
    let reason = |id: u32| {
        r.unplaced
            .iter()
            .find(|u| u.id == id)
            .map(|u| u.reason.clone())
            .unwrap_or_else(|| panic!("tag {id} should be unplaced: {:?}", r.unplaced))
    };
    println!("unplaced: {:?}", r.unplaced);
    assert!(reason(900).contains("only one frame"));
    for id in [901, 902] {
        if space.problem.observations.iter().any(|o| o.tag_id == id) {
            assert!(reason(id).contains("not connected"), "{}", reason(id));
        }
    }
    assert!(r.tags.iter().all(|t| t.id < 900));
    assert!(r.tags.len() >= 20);
}

#[test]
fn pinning_a_tag_fixes_the_gauge_as_well_as_the_start_does() {
    let space = PracticeSpace::generate(&PracticeConfig {
        seed: 5,
        ..Default::default()
    });
    // The best-seen tag, pinned at its true pose.
    let mut count = std::collections::BTreeMap::<u32, usize>::new();
    for o in &space.problem.observations {
        *count.entry(o.tag_id).or_default() += 1;
    }
    let id = *count.iter().max_by_key(|e| *e.1).unwrap().0;
    let opts = MapOptions::new(Gauge::PinTag {
        id,
        field_from_tag: space.tags[&id],
    });
    let r = build_map(&space.problem, &opts).unwrap();
    let (pos, deg) = summary(&space, &r);
    println!(
        "pinned tag {id}: median error {:.1} mm, {:.2}°",
        pos * 1000.0,
        deg
    );
    assert!(pos <= 0.02 && deg <= 1.0, "{pos} m {deg}°");
    let pinned = r.tags.iter().find(|t| t.id == id).unwrap();
    assert!(
        (pinned.field_from_tag.translation.vector - space.tags[&id].translation.vector).norm()
            < 1e-9
    );
}

/// Position (median, p90, m) and orientation (median, p90, deg) errors of `r` on `tags` only.
fn errors_on(space: &PracticeSpace, r: &phil_map::MapResult, tags: &[u32]) -> [f64; 4] {
    let placed: Vec<phil_map::TagEstimate> = r
        .tags
        .iter()
        .filter(|t| tags.contains(&t.id))
        .cloned()
        .collect();
    let c = compare(&placed, &space.tags);
    let s = Comparison::summary(&c.per_tag);
    ["median_m", "p90_m", "median_deg", "p90_deg"].map(|k| s[k].as_f64().unwrap())
}

/// Builds the map of `space` with `cameras` (ids); the result.
fn map_with(space: &PracticeSpace, cameras: &[u32]) -> phil_map::MapResult {
    let (t_s, pose) = space.start();
    let mut opts = MapOptions::new(Gauge::Start { t_s, pose });
    opts.cameras = Some(cameras.to_vec());
    build_map(&space.problem, &opts).unwrap()
}

/// (both cameras, camera 1 alone), scored on the tags camera 1 alone places.
fn both_and_alone(space: &PracticeSpace) -> (phil_map::MapResult, [f64; 4], [f64; 4], usize) {
    let alone = map_with(space, &[1]);
    let both = map_with(space, &[1, 2]);
    let ids: Vec<u32> = alone.tags.iter().map(|t| t.id).collect();
    (
        both.clone(),
        errors_on(space, &both, &ids),
        errors_on(space, &alone, &ids),
        ids.len(),
    )
}

fn text(e: &[f64; 4]) -> String {
    format!(
        "position median {:.1} mm p90 {:.1} mm, orientation median {:.2}° p90 {:.2}°",
        e[0] * 1000.0,
        e[1] * 1000.0,
        e[2],
        e[3]
    )
}

#[test]
fn a_badly_calibrated_second_camera_does_not_make_the_map_worse_and_a_good_one_helps() {
    let cfg = PracticeConfig {
        seed: 4,
        duration_s: 40.0,
        ..Default::default()
    };
    // Two good cameras: both are used, and the map is no worse than camera 1's alone.
    let space = PracticeSpace::generate(&cfg);
    let (both, e2, e1, n) = both_and_alone(&space);
    println!(
        "two good cameras: both {} ({} tags); camera 1 alone {} ({n} tags); noise ratios {:?}",
        text(&e2),
        both.tags.len(),
        text(&e1),
        both.cameras
            .iter()
            .map(|c| (c.id, c.noise_ratio))
            .collect::<Vec<_>>()
    );
    assert!(both.cameras.iter().all(|c| c.used), "{:?}", both.cameras);
    assert!(both.tags.len() >= n);
    for k in 0..4 {
        assert!(e2[k] <= e1[k], "two good cameras: {e2:?} vs one {e1:?}");
    }

    // Camera 2 sees through focal lengths 1.28× its calibration, with twice the pixel noise and
    // five times the misreads.
    let space = PracticeSpace::generate(&PracticeConfig {
        bad_camera: Some(BadCamera {
            index: 1,
            focal_factor: 1.28,
            pixel_sigma_px: 2.0 * cfg.pixel_sigma_px,
            misread_share: 5.0 * cfg.misread_share,
        }),
        ..cfg.clone()
    });
    let (both, e2, e1, n) = both_and_alone(&space);
    let bad = both.cameras.iter().find(|c| c.id == 2).unwrap();
    println!(
        "camera 2 badly calibrated: both {} ({} tags); camera 1 alone {} ({n} tags); camera 2 \
         noise ratio {:?}, used {}: {:?}",
        text(&e2),
        both.tags.len(),
        text(&e1),
        bad.noise_ratio,
        bad.used,
        bad.why
    );
    assert!(!bad.used && bad.why.is_some(), "{bad:?}");
    // The tags only camera 2 saw are reported, not placed from its observations.
    assert!(both.tags.len() >= n);
    assert!(
        both.unplaced.iter().any(|u| u.reason.contains("camera 2")),
        "{:?}",
        both.unplaced
    );
    for k in 0..4 {
        assert!(
            e2[k] <= e1[k],
            "with the bad camera: {e2:?} vs without {e1:?}"
        );
    }
}
