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
