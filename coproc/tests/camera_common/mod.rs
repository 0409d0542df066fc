//! Shared by the camera tests and benchmark: the test camera, frame sets rendered from known
//! poses, the WPILib peer (`peers/apriltag_compare.py` in `.venv`), and scoring against truth.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use phil_coproc::camera::detect::{Detection, DetectorConfig};
use phil_coproc::camera::field::FieldLayout;
use phil_coproc::camera::model::{CameraModel, Distortion};
use phil_coproc::camera::render::rng::Rng;
use phil_coproc::camera::render::scenario::{View, ViewRanges, random_view};
use phil_coproc::camera::render::{Rendered, Renderer, TagTruth};
use serde_json::Value;

pub const WORKSPACE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
pub const TAG_SIZE_M: f64 = 0.1651;

/// A typical 640×480 FRC camera: 70° horizontal field of view, mild barrel distortion, principal
/// point a little off centre.
pub fn lens() -> CameraModel {
    let mut m = CameraModel::ideal(640, 480, 70f64.to_radians());
    m.cx_px += 3.2;
    m.cy_px -= 2.1;
    m.distortion = Distortion::from_opencv(&[-0.12, 0.05, 0.0005, -0.0003, -0.01]).unwrap();
    m
}

pub fn field() -> FieldLayout {
    FieldLayout::preset("2026-welded").unwrap()
}

/// A fresh scratch directory under the system temp dir.
pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("phil-camera-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `n` random views and their renders (deterministic for a seed).
pub fn render_set(n: usize, seed: u64, ranges: &ViewRanges) -> Vec<(View, Rendered)> {
    let field = field();
    let model = lens();
    let renderer = Renderer::new(model, seed ^ 0x55);
    let mut rng = Rng::new(seed);
    (0..n)
        .map(|_| {
            let v = random_view(&field, &model, TAG_SIZE_M, ranges, &mut rng).unwrap();
            let r = renderer.render(&v.scene, &v.field_from_optical, &v.imaging);
            (v, r)
        })
        .collect()
}

/// Writes the frames as `frame_0000.pgm`, … (the peer reads them in name order).
pub fn write_frames(dir: &Path, frames: &[(View, Rendered)]) {
    for (i, (_, r)) in frames.iter().enumerate() {
        phil_coproc::camera::source::files::write_pgm(
            &dir.join(format!("frame_{i:04}.pgm")),
            r.width,
            r.height,
            &r.luma,
        )
        .unwrap();
    }
}

/// `.venv/bin/python` with `robotpy_apriltag`, or `None` (skipped with a note) unless
/// `PHIL_REQUIRE_WPILIB` is set (test.sh sets it), in which case a missing peer fails the test.
pub fn peer_python() -> Option<PathBuf> {
    let python = Path::new(WORKSPACE).join(".venv/bin/python");
    let ok = python.exists()
        && Command::new(&python)
            .args(["-c", "import robotpy_apriltag"])
            .output()
            .is_ok_and(|o| o.status.success());
    if ok {
        return Some(python);
    }
    let msg = format!(
        "{} with robotpy-apriltag is missing (see peers/README.md for the install lines)",
        python.display()
    );
    if std::env::var_os("PHIL_REQUIRE_WPILIB").is_some() {
        panic!("{msg}");
    }
    eprintln!("note: {msg}; WPILib comparison skipped");
    None
}

/// One frame's detections from the peer, in phil's pixel convention if `shift_px` = −0.5.
pub struct PeerRun {
    pub frames: Vec<Vec<Detection>>,
    pub summary: Value,
}

/// Runs `peers/apriltag_compare.py` on a frame directory.
pub fn run_peer(python: &Path, dir: &Path, args: &[&str], shift_px: f64) -> PeerRun {
    let out = Command::new(python)
        .arg(Path::new(WORKSPACE).join("peers/apriltag_compare.py"))
        .arg(dir)
        .args(args)
        .output()
        .expect("run apriltag_compare.py");
    assert!(
        out.status.success(),
        "apriltag_compare.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let mut frames = Vec::new();
    let mut summary = Value::Null;
    for line in text.lines() {
        let v: Value =
            serde_json::from_str(line).unwrap_or_else(|e| panic!("bad peer JSON ({e}): {line}"));
        if let Some(s) = v.get("summary") {
            summary = s.clone();
            continue;
        }
        let dets = v["detections"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| {
                let c = d["corners"].as_array().unwrap();
                let mut corners = [[0.0; 2]; 4];
                for (k, p) in c.iter().enumerate() {
                    corners[k] = [
                        p[0].as_f64().unwrap() + shift_px,
                        p[1].as_f64().unwrap() + shift_px,
                    ];
                }
                Detection {
                    id: d["id"].as_u64().unwrap() as u16,
                    hamming: d["hamming"].as_u64().unwrap() as u8,
                    decision_margin: d["margin"].as_f64().unwrap() as f32,
                    corners_px: corners,
                }
            })
            .collect();
        frames.push(dets);
    }
    PeerRun { frames, summary }
}

/// The acceptance filter both detectors' output goes through before scoring: phil's rules
/// (hamming, decision margin, the field's IDs), so only the detectors differ.
pub fn accept(config: &DetectorConfig, field: &FieldLayout, dets: &[Detection]) -> Vec<Detection> {
    let f = phil_coproc::camera::detect::TagFilter::new(config, field.tags.iter().map(|t| t.id));
    let mut r = Default::default();
    f.apply(dets, &mut r)
}

/// A truth tag the detectors are expected to find: in view, not occluded, within the tested
/// envelope (0.5–6 m, at most 60° off the tag's normal). Farther or steeper tags that happen to
/// be in a frame are neither counted nor held against a detector.
pub fn eligible(t: &TagTruth) -> bool {
    t.in_view
        && t.occluded_fraction == 0.0
        && t.distance_m <= 6.0
        && t.view_angle_rad <= 60f64.to_radians()
}

/// Recall, false IDs and corner error of one detector over a frame set.
#[derive(Clone, Debug, Default)]
pub struct Score {
    pub eligible: usize,
    pub found: usize,
    /// Detections of a field ID that is not in view in that frame, or far from where it is.
    pub false_ids: usize,
    pub corner_sq_px2: f64,
    pub corners: usize,
    /// Mean (detected − true) corner offset, px: a convention error shows up here.
    pub mean_offset_px: [f64; 2],
    /// Matched tags by (distance band, eligible, found): 0–2, 2–4, 4–6 m.
    pub by_distance: [(usize, usize); 3],
    /// Matched tags by view angle band: 0–30°, 30–45°, 45–60°+.
    pub by_angle: [(usize, usize); 3],
    /// Matched corner pairs, for paired comparisons: (frame, id) → RMS px.
    pub per_tag_rms: Vec<((usize, u16), f64)>,
}

impl Score {
    pub fn recall(&self) -> f64 {
        self.found as f64 / self.eligible.max(1) as f64
    }
    pub fn corner_rms_px(&self) -> f64 {
        (self.corner_sq_px2 / self.corners.max(1) as f64).sqrt()
    }
}

/// A detection within this mean corner distance of a truth tag with its ID is that tag.
const MATCH_PX: f64 = 3.0;

pub fn score(truth: &[Vec<TagTruth>], dets: &[Vec<Detection>]) -> Score {
    assert_eq!(truth.len(), dets.len(), "frame counts differ");
    let mut s = Score::default();
    let mut off = [0.0; 2];
    for (fi, (tt, dd)) in truth.iter().zip(dets).enumerate() {
        for d in dd {
            let hit = tt.iter().find(|t| t.id == d.id && t.in_view);
            match hit {
                Some(t) if mean_dist(&t.corners_px, &d.corners_px) < MATCH_PX => {}
                // Occluded or out-of-view truth seen anyway is not a false ID if it is where the
                // tag really is.
                _ if tt.iter().any(|t| {
                    t.id == d.id && mean_dist(&t.corners_px, &d.corners_px) < MATCH_PX
                }) => {}
                _ => s.false_ids += 1,
            }
        }
        for t in tt.iter().filter(|t| eligible(t)) {
            s.eligible += 1;
            let band_d = ((t.distance_m / 2.0) as usize).min(2);
            let deg = t.view_angle_rad.to_degrees();
            let band_a = if deg < 30.0 {
                0
            } else if deg < 45.0 {
                1
            } else {
                2
            };
            s.by_distance[band_d].0 += 1;
            s.by_angle[band_a].0 += 1;
            let Some(d) = dd
                .iter()
                .find(|d| d.id == t.id && mean_dist(&t.corners_px, &d.corners_px) < MATCH_PX)
            else {
                continue;
            };
            s.found += 1;
            s.by_distance[band_d].1 += 1;
            s.by_angle[band_a].1 += 1;
            let mut sq = 0.0;
            for k in 0..4 {
                let dx = d.corners_px[k][0] - t.corners_px[k][0];
                let dy = d.corners_px[k][1] - t.corners_px[k][1];
                sq += dx * dx + dy * dy;
                off[0] += dx;
                off[1] += dy;
            }
            s.corner_sq_px2 += sq;
            s.corners += 4;
            s.per_tag_rms.push(((fi, t.id), (sq / 4.0).sqrt()));
        }
    }
    let n = s.corners.max(1) as f64;
    s.mean_offset_px = [off[0] / n, off[1] / n];
    s
}

fn mean_dist(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> f64 {
    (0..4)
        .map(|k| ((a[k][0] - b[k][0]).powi(2) + (a[k][1] - b[k][1]).powi(2)).sqrt())
        .sum::<f64>()
        / 4.0
}

pub fn pct(x: f64) -> String {
    format!("{:.1} %", 100.0 * x)
}

pub fn band(b: (usize, usize)) -> String {
    format!("{}/{}", b.1, b.0)
}

/// A truth tag of the hard set the detectors are expected to find: in view, not occluded, at
/// least 12 px on its shortest side, within 8 m and 60° of the tag's normal (beyond that the
/// lens model's projection of far-off-axis tags is not trustworthy truth).
pub fn hard_eligible(t: &TagTruth) -> bool {
    t.in_view
        && t.occluded_fraction == 0.0
        && t.min_side_px >= 12.0
        && t.distance_m <= 8.0
        && t.view_angle_rad <= 60f64.to_radians()
}

/// Recall by category on the hard set: tag size (shortest side 12–20, 20–40, ≥ 40 px) and
/// motion-blurred or not; false IDs and corner error over all matched tags.
#[derive(Clone, Debug, Default)]
pub struct HardScore {
    /// (eligible, found) per category.
    pub overall: (usize, usize),
    pub small: (usize, usize),
    pub medium: (usize, usize),
    pub large: (usize, usize),
    pub blurred: (usize, usize),
    pub sharp: (usize, usize),
    pub false_ids: usize,
    /// Per matched corner, px.
    pub corner_errors_px: Vec<f64>,
    /// Per matched tag: (frame, id) → mean corner error, px, for comparisons on the same tags.
    pub per_tag_px: Vec<((usize, u16), f64)>,
}

/// Mean corner error of `a` and of `b` over the tags both found, and how many those are.
pub fn paired_corner_mean(
    a: &[((usize, u16), f64)],
    b: &[((usize, u16), f64)],
) -> (f64, f64, usize) {
    let (mut sa, mut sb, mut n) = (0.0, 0.0, 0);
    for (k, ea) in a {
        if let Some((_, eb)) = b.iter().find(|(kb, _)| kb == k) {
            sa += ea;
            sb += eb;
            n += 1;
        }
    }
    (sa / n.max(1) as f64, sb / n.max(1) as f64, n)
}

impl HardScore {
    pub fn corner_mean_px(&self) -> f64 {
        self.corner_errors_px.iter().sum::<f64>() / self.corner_errors_px.len().max(1) as f64
    }
    pub fn corner_rms_px(&self) -> f64 {
        (self.corner_errors_px.iter().map(|e| e * e).sum::<f64>()
            / self.corner_errors_px.len().max(1) as f64)
            .sqrt()
    }
    pub fn line(&self) -> String {
        let r =
            |b: (usize, usize)| format!("{:.3} ({}/{})", b.1 as f64 / b.0.max(1) as f64, b.1, b.0);
        format!(
            "recall {} | 12-20 px {} | 20-40 px {} | >=40 px {} | blurred {} | sharp {} | corner error mean {:.3} px, RMS {:.3} px | false IDs {}",
            r(self.overall),
            r(self.small),
            r(self.medium),
            r(self.large),
            r(self.blurred),
            r(self.sharp),
            self.corner_mean_px(),
            self.corner_rms_px(),
            self.false_ids
        )
    }
}

/// Recall of a category.
pub fn rate(b: (usize, usize)) -> f64 {
    b.1 as f64 / b.0.max(1) as f64
}

pub fn hard_score(frames: &[(View, Rendered)], dets: &[Vec<Detection>]) -> HardScore {
    let truth: Vec<_> = frames.iter().map(|(_, r)| r.truth.clone()).collect();
    // False IDs as the main scoring defines them.
    let mut s = HardScore {
        false_ids: score(&truth, dets).false_ids,
        ..Default::default()
    };
    for (fi, ((v, r), dd)) in frames.iter().zip(dets).enumerate() {
        let blurred = v.imaging.motion_blur_px[0].hypot(v.imaging.motion_blur_px[1]) > 0.5;
        for t in r.truth.iter().filter(|t| hard_eligible(t)) {
            let found = dd
                .iter()
                .find(|d| d.id == t.id && mean_dist(&t.corners_px, &d.corners_px) < MATCH_PX);
            let f = found.is_some() as usize;
            let size = if t.min_side_px < 20.0 {
                &mut s.small
            } else if t.min_side_px < 40.0 {
                &mut s.medium
            } else {
                &mut s.large
            };
            size.0 += 1;
            size.1 += f;
            let b = if blurred {
                &mut s.blurred
            } else {
                &mut s.sharp
            };
            b.0 += 1;
            b.1 += f;
            s.overall.0 += 1;
            s.overall.1 += f;
            if let Some(d) = found {
                let mut sum = 0.0;
                for k in 0..4 {
                    let e = ((d.corners_px[k][0] - t.corners_px[k][0]).powi(2)
                        + (d.corners_px[k][1] - t.corners_px[k][1]).powi(2))
                    .sqrt();
                    s.corner_errors_px.push(e);
                    sum += e;
                }
                s.per_tag_px.push(((fi, t.id), sum / 4.0));
            }
        }
    }
    s
}

/// WPILib's detector tuned for small tags, the two ways worth comparing: phil's thresholds with
/// 2 corrected bits and decode sharpening 1 (what helps small tags most), with its edge
/// refinement (sharper corners) and without (more decodes).
pub const WPILIB_SMALL_TAG_SETTINGS: [(&str, &[&str]); 2] = [
    (
        "WPILib tuned for small tags (refine edges)",
        &[
            "--settings",
            "tuned",
            "--max-hamming",
            "2",
            "--sharpening",
            "1",
        ],
    ),
    (
        "WPILib tuned for small tags (no edge refinement)",
        &[
            "--settings",
            "tuned",
            "--max-hamming",
            "2",
            "--sharpening",
            "1",
            "--no-refine-edges",
        ],
    ),
];

/// One detector's result on the hard set.
pub struct HardRun {
    pub name: String,
    pub score: HardScore,
    /// Detection alone, ms per frame (fastest of `repeat`).
    pub ms_per_frame: f64,
}

/// phil (`DetectorConfig::default()`, lens known, as phil-detect runs) and, when the peer is
/// installed, WPILib in each small-tag tuning, on the same `n` hard frames of `seed`.
pub fn hard_comparison(n: usize, seed: u64, repeat: usize) -> Vec<HardRun> {
    use phil_coproc::camera::detect::Detector;
    use phil_coproc::camera::render::scenario::ViewRanges;
    use std::time::Instant;
    let frames = render_set(n, seed, &ViewRanges::hard());
    let field = field();
    let cfg = DetectorConfig::default();
    let mut det = Detector::new(&cfg).unwrap();
    det.set_lens(Some(lens()));
    let mut total_ms = 0.0;
    let ours: Vec<_> = frames
        .iter()
        .map(|(_, r)| {
            let mut best = f64::INFINITY;
            let mut out = Vec::new();
            for _ in 0..repeat.max(1) {
                let t0 = Instant::now();
                out = det.detect(r.width, r.height, &r.luma).unwrap();
                best = best.min(t0.elapsed().as_secs_f64() * 1e3);
            }
            total_ms += best;
            accept(&cfg, &field, &out)
        })
        .collect();
    let mut runs = vec![HardRun {
        name: "phil-detect (defaults)".into(),
        score: hard_score(&frames, &ours),
        ms_per_frame: total_ms / n as f64,
    }];
    let Some(python) = peer_python() else {
        return runs;
    };
    let dir = scratch(&format!("hard-{seed}"));
    write_frames(&dir, &frames);
    let rep = repeat.max(1).to_string();
    for (name, args) in WPILIB_SMALL_TAG_SETTINGS {
        let mut a = args.to_vec();
        a.extend(["--repeat", &rep]);
        // WPILib reports the C library's corners (+0.5 px from the pixel-centre convention).
        let run = run_peer(&python, &dir, &a, -0.5);
        let theirs: Vec<_> = run.frames.iter().map(|d| accept(&cfg, &field, d)).collect();
        runs.push(HardRun {
            name: name.into(),
            score: hard_score(&frames, &theirs),
            ms_per_frame: run.summary["mean_ms"].as_f64().unwrap_or(f64::NAN),
        });
    }
    std::fs::remove_dir_all(&dir).ok();
    runs
}
