//! The detectors' signed size bias on rendered tags: how much bigger (outward) the detected
//! quad is than the true one, as a share of the tag's size, by the tag's size in pixels —
//! phil's detector (by default, and `phil+cm` with the small-tag cell model,
//! `cell_model_below_px = 24`) and WPILib's (robotpy-apriltag tuned like phil) on the same
//! frames. A size bias is a range bias, and in a map built from corners, a scale error.
//!
//! ```sh
//! N=150 SEED=77 cargo run --release -p phil-coproc --example size_bias
//! ```

#[path = "../tests/camera_common/mod.rs"]
mod camera_common;
use camera_common::*;
use phil_coproc::camera::detect::{Detection, Detector, DetectorConfig};
use phil_coproc::camera::render::Rendered;
use phil_coproc::camera::render::scenario::ViewRanges;

/// Tag size bins, shortest side in px.
const BINS: [f64; 5] = [0.0, 20.0, 40.0, 80.0, 1e9];

/// Per bin: (sum of the relative outward offset, count) over unoccluded tags found.
fn size_bias(frames: &[Rendered], dets: &[Vec<Detection>]) -> Vec<(f64, usize)> {
    let mut acc = vec![(0.0, 0); BINS.len() - 1];
    for (r, dd) in frames.iter().zip(dets) {
        for d in dd {
            let Some(t) = r
                .truth
                .iter()
                .find(|t| t.id == d.id && t.in_view && t.occluded_fraction == 0.0)
            else {
                continue;
            };
            let centre = t
                .corners_px
                .iter()
                .fold([0.0; 2], |a, q| [a[0] + q[0] / 4.0, a[1] + q[1] / 4.0]);
            let radius = |p: [f64; 2]| (p[0] - centre[0]).hypot(p[1] - centre[1]);
            let rel = (0..4)
                .map(|k| radius(d.corners_px[k]) / radius(t.corners_px[k]) - 1.0)
                .sum::<f64>()
                / 4.0;
            // A misread corner order is not a size.
            if rel.abs() > 0.05 {
                continue;
            }
            if let Some(b) = BINS
                .windows(2)
                .position(|w| t.min_side_px >= w[0] && t.min_side_px < w[1])
            {
                acc[b].0 += rel;
                acc[b].1 += 1;
            }
        }
    }
    acc
}

fn print(name: &str, acc: &[(f64, usize)]) {
    let cells: Vec<String> = BINS
        .windows(2)
        .zip(acc)
        .map(|(w, (s, k))| {
            format!(
                "{:.0}–{} px {:+.3} % (n {k})",
                w[0],
                if w[1] > 1e8 {
                    "".into()
                } else {
                    format!("{:.0}", w[1])
                },
                100.0 * s / (*k).max(1) as f64
            )
        })
        .collect();
    println!("{name:<8} {}", cells.join(", "));
}

fn main() {
    let env = |k: &str, d: u64| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(d)
    };
    let (n, seed) = (env("N", 150) as usize, env("SEED", 77));
    let frames = render_set(n, seed, &ViewRanges::default());
    let cfg = DetectorConfig::default();
    let field = field();
    let rendered: Vec<Rendered> = frames.iter().map(|(_, r)| r.clone()).collect();
    println!("size bias (detected quad vs true, outward +), {n} frames, seed {seed}:");
    for (name, cell_px) in [("phil", 0.0), ("phil+cm", 24.0)] {
        let c = DetectorConfig {
            cell_model_below_px: cell_px,
            ..cfg.clone()
        };
        let mut det = Detector::new(&c).unwrap();
        det.set_lens(Some(lens()));
        let started = std::time::Instant::now();
        let ours: Vec<_> = frames
            .iter()
            .map(|(_, r)| accept(&c, &field, &det.detect(r.width, r.height, &r.luma).unwrap()))
            .collect();
        let ms = started.elapsed().as_secs_f64() * 1e3 / n as f64;
        print(name, &size_bias(&rendered, &ours));
        println!("  {name}: {ms:.2} ms per frame");
    }
    if let Some(py) = peer_python() {
        let dir = scratch("size-bias");
        write_frames(&dir, &frames);
        // Tuned like phil (same thresholds, no decimation), as the detection test runs it.
        let wb = cfg.min_white_black_diff.to_string();
        let run = run_peer(
            &py,
            &dir,
            &["--settings", "tuned", "--white-black", &wb],
            0.0,
        );
        let theirs: Vec<_> = run.frames.iter().map(|d| accept(&cfg, &field, d)).collect();
        print("WPILib", &size_bias(&rendered, &theirs));
        std::fs::remove_dir_all(&dir).ok();
    }
}
