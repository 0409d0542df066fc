//! Detection on synthetic frames rendered from known poses: corner convention, recall and corner
//! error side by side with WPILib's detector (robotpy-apriltag, tuned like ours), and no false
//! IDs among tag-like clutter.

mod camera_common;

use camera_common::*;
use phil_coproc::camera::detect::{Detector, DetectorConfig, Rejections, TagFilter};
use phil_coproc::camera::render::scenario::{ViewRanges, aim};
use phil_coproc::camera::render::{Imaging, Renderer, Scene};

#[test]
fn corners_are_in_canonical_order_and_opencv_pixel_convention() {
    let field = field();
    let model = lens();
    let renderer = Renderer::new(model, 1);
    let scene = Scene::field(&field, TAG_SIZE_M).unwrap();
    // Tag 26 (blue hub, facing −x) seen square-on from 1.5 m, noise-free, light optics blur.
    let tag = field.tag(26).unwrap().field_from_tag;
    let pos = tag * nalgebra::Point3::new(1.5, 0.0, 0.0);
    let cam = aim(
        &model,
        &pos.coords,
        &tag.translation.vector,
        [330.0, 250.0],
        0.0,
    );
    let imaging = Imaging {
        blur_sigma_px: 0.6,
        read_noise_dn: 0.0,
        shot_noise_dn: 0.0,
        supersample: 6,
        vignetting: 0.0,
        ..Default::default()
    };
    let r = renderer.render(&scene, &cam, &imaging);
    let truth = r.truth.iter().find(|t| t.id == 26 && t.in_view).unwrap();
    let mut det = Detector::new(&DetectorConfig::default()).unwrap();
    det.set_lens(Some(model));
    let found = det.detect(r.width, r.height, &r.luma).unwrap();
    let d = found.iter().find(|d| d.id == 26).expect("tag 26 detected");
    for k in 0..4 {
        let e = ((d.corners_px[k][0] - truth.corners_px[k][0]).powi(2)
            + (d.corners_px[k][1] - truth.corners_px[k][1]).powi(2))
        .sqrt();
        assert!(
            e < 0.15,
            "corner {k}: {:?} vs truth {:?}",
            d.corners_px[k],
            truth.corners_px[k]
        );
    }
    // Bottom-left first, then bottom-right: for an upright tag, x grows and y stays the larger.
    assert!(d.corners_px[1][0] > d.corners_px[0][0] && d.corners_px[0][1] > d.corners_px[3][1]);
}

// Long on purpose: one benchmark-style comparison (render, detect with phil and WPILib, score by
// category, print the table, assert), whose figures all come from the same frames.
#[test]
fn recall_and_corner_error_match_or_beat_wpilib_on_250_frames() {
    let frames = render_set(250, 2026, &ViewRanges::default());
    let field = field();
    let cfg = DetectorConfig::default();
    let mut det = Detector::new(&cfg).unwrap();
    // As the pipeline runs it: corners refined knowing the lens.
    det.set_lens(Some(lens()));
    let ours: Vec<_> = frames
        .iter()
        .map(|(_, r)| {
            accept(
                &cfg,
                &field,
                &det.detect(r.width, r.height, &r.luma).unwrap(),
            )
        })
        .collect();
    let truth: Vec<_> = frames.iter().map(|(_, r)| r.truth.clone()).collect();
    let s = score(&truth, &ours);
    println!(
        "phil:   recall {} ({} of {} tags), corner RMS {:.3} px, mean offset ({:+.3}, {:+.3}) px, false IDs {}",
        pct(s.recall()),
        s.found,
        s.eligible,
        s.corner_rms_px(),
        s.mean_offset_px[0],
        s.mean_offset_px[1],
        s.false_ids
    );
    println!(
        "        by distance 0-2/2-4/4-6 m: {} {} {}; by view angle <30/30-45/45-60 deg: {} {} {}",
        band(s.by_distance[0]),
        band(s.by_distance[1]),
        band(s.by_distance[2]),
        band(s.by_angle[0]),
        band(s.by_angle[1]),
        band(s.by_angle[2])
    );
    // Absolute floor, whatever the peer does: the sizeable tags are found, corners are sharp.
    assert!(s.recall() > 0.75, "recall {}", s.recall());
    assert!(s.corner_rms_px() < 0.35, "corner RMS {}", s.corner_rms_px());
    assert!(s.mean_offset_px[0].abs() < 0.05 && s.mean_offset_px[1].abs() < 0.05);
    assert_eq!(s.false_ids, 0);

    let Some(python) = peer_python() else {
        return;
    };
    let dir = scratch("vs-wpilib");
    write_frames(&dir, &frames);
    // WPILib tuned like phil (same thresholds), and with its own defaults for reference.
    let wb = cfg.min_white_black_diff.to_string();
    let tuned = run_peer(
        &python,
        &dir,
        &["--settings", "tuned", "--white-black", &wb],
        0.0,
    );
    let defaults = run_peer(&python, &dir, &["--settings", "wpilib"], 0.0);
    let raw = score(
        &truth,
        &tuned
            .frames
            .iter()
            .map(|d| accept(&cfg, &field, d))
            .collect::<Vec<_>>(),
    );
    // WPILib reports the C library's corners as they are (+0.5 px from the pixel-centre
    // convention); compare both as reported and convention-corrected, and hold phil to the
    // better of the two.
    let shifted_frames: Vec<_> = tuned
        .frames
        .iter()
        .map(|d| {
            let mut d = accept(&cfg, &field, d);
            for x in &mut d {
                for c in &mut x.corners_px {
                    c[0] -= 0.5;
                    c[1] -= 0.5;
                }
            }
            d
        })
        .collect();
    let fixed = score(&truth, &shifted_frames);
    let def = score(
        &truth,
        &defaults
            .frames
            .iter()
            .map(|d| accept(&cfg, &field, d))
            .collect::<Vec<_>>(),
    );
    for (name, x) in [
        ("WPILib tuned, corners as reported", &raw),
        ("WPILib tuned, corners −0.5 px", &fixed),
        ("WPILib defaults", &def),
    ] {
        println!(
            "{name}: recall {} ({} of {}), corner RMS {:.3} px, mean offset ({:+.3}, {:+.3}) px, false IDs {}",
            pct(x.recall()),
            x.found,
            x.eligible,
            x.corner_rms_px(),
            x.mean_offset_px[0],
            x.mean_offset_px[1],
            x.false_ids
        );
    }
    // phil finds more tags, the harder ones among them: corners are compared on the tags both
    // found.
    let paired_rms = |x: &Score| {
        let (mut a, mut b, mut n) = (0.0, 0.0, 0usize);
        for (k, e) in &s.per_tag_rms {
            if let Some((_, f)) = x.per_tag_rms.iter().find(|(kk, _)| kk == k) {
                a += e * e;
                b += f * f;
                n += 1;
            }
        }
        (
            (a / n.max(1) as f64).sqrt(),
            (b / n.max(1) as f64).sqrt(),
            n,
        )
    };
    let (ours_raw, best_raw, n_raw) = paired_rms(&raw);
    let (ours_fixed, best_fixed, _) = paired_rms(&fixed);
    println!(
        "on the {n_raw} tags both found: corner RMS phil {ours_raw:.3} px, WPILib {best_raw:.3} px as reported, {best_fixed:.3} px −0.5 px"
    );
    let best_peer_rms = best_raw.min(best_fixed);
    let ours_rms = ours_raw.max(ours_fixed);
    let best_peer_recall = raw.recall().max(fixed.recall());
    assert!(
        s.found >= raw.found.max(fixed.found),
        "phil found {} tags, WPILib {}",
        s.found,
        raw.found.max(fixed.found)
    );
    assert!(
        ours_rms <= best_peer_rms + 1e-3,
        "phil corner RMS {ours_rms:.4} px vs WPILib {best_peer_rms:.4} px on the same tags"
    );
    assert!(s.recall() >= best_peer_recall);
    assert!(
        s.found > def.found,
        "WPILib's defaults should drop small / tilted tags"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn no_false_ids_among_tag_like_clutter() {
    // Random-bit tags, real 36h11 tags the field does not have, checkerboards, occluders.
    let ranges = ViewRanges {
        decoys: 6,
        occlusion_chance: 0.3,
        ..ViewRanges::default()
    };
    let frames = render_set(120, 77, &ranges);
    let field = field();
    let cfg = DetectorConfig::default();
    let mut det = Detector::new(&cfg).unwrap();
    let filter = TagFilter::new(&cfg, field.tags.iter().map(|t| t.id));
    let mut rejected = Rejections::default();
    let mut accepted = Vec::new();
    let mut raw_total = 0;
    for (_, r) in &frames {
        let raw = det.detect(r.width, r.height, &r.luma).unwrap();
        raw_total += raw.len();
        accepted.push(filter.apply(&raw, &mut rejected));
    }
    let truth: Vec<_> = frames.iter().map(|(_, r)| r.truth.clone()).collect();
    let s = score(&truth, &accepted);
    println!(
        "clutter: {raw_total} raw decodes, {} accepted, rejected {rejected:?}, recall {} , false IDs {}",
        accepted.iter().map(Vec::len).sum::<usize>(),
        pct(s.recall()),
        s.false_ids
    );
    assert_eq!(
        s.false_ids, 0,
        "a field ID was reported where that tag is not"
    );
    assert!(
        rejected.unknown_id > 0,
        "the non-field 36h11 decoys were decoded and rejected"
    );
    assert!(s.recall() > 0.6);
}

/// The hard-frame set (small tags, motion blur, occluders, clutter, decoys; `ViewRanges::hard`)
/// on a seed the detector settings were not tuned on (tuning used seed 1901): phil's recall at
/// least WPILib's tuned for small tags, overall and for 12–20 px and blurred tags, with no false
/// IDs and corners at least as sharp.
#[test]
fn hard_frames_recall_by_category_beats_wpilib_tuned_for_small_tags() {
    let runs = hard_comparison(160, 4242, 1);
    for r in &runs {
        println!("{}: {}", r.name, r.score.line());
    }
    let phil = &runs[0].score;
    assert_eq!(phil.false_ids, 0);
    assert!(
        phil.overall.0 > 150,
        "too few eligible tags: {:?}",
        phil.overall
    );
    assert!(rate(phil.overall) > 0.75, "{}", phil.line());
    for peer in &runs[1..] {
        let p = &peer.score;
        assert!(rate(phil.overall) >= rate(p.overall), "{}", peer.name);
        assert!(rate(phil.small) >= rate(p.small), "{}: 12-20 px", peer.name);
        assert!(
            rate(phil.blurred) >= rate(p.blurred),
            "{}: blurred",
            peer.name
        );
        // phil finds more of the hard tags, whose corners are worse: compare on the same tags.
        let (ours, theirs, n) = paired_corner_mean(&phil.per_tag_px, &p.per_tag_px);
        println!(
            "  on the {n} tags both found: corner error mean phil {ours:.3} px, {} {theirs:.3} px",
            peer.name
        );
        assert!(
            n > 100 && ours <= theirs,
            "{}: corner error {ours:.3} vs {theirs:.3} px",
            peer.name
        );
    }
}
