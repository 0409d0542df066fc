//! The tuning harness behind the detector's hard-frame defaults: renders `N` (150) frames of
//! `ViewRanges::hard` with seed `SEED` (1901, the tuning seed; the test and the benchmark report
//! other seeds) and prints phil's recall by category with the detector settings taken from
//! environment variables (SHARP, WB, SIGMA, MSE, MARGIN, REFINE_EDGES, SP, HAM, CLUSTER, CRIT,
//! CELL);
//! `PEER=1` adds WPILib (`PARGS` = extra peer arguments), `DUMP=1` lists the missed tags.
//!
//! ```sh
//! SP=2 HAM=2 SHARP=1 PEER=1 cargo run --release -p phil-coproc --example hard_tune
//! ```

#[path = "../tests/camera_common/mod.rs"]
mod camera_common;
use camera_common::*;
use phil_coproc::camera::detect::{Detector, DetectorConfig};
use phil_coproc::camera::render::scenario::ViewRanges;
use std::time::Instant;

fn env<T: std::str::FromStr>(k: &str, d: T) -> T {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}

fn main() {
    let seed: u64 = env("SEED", 1901);
    let n: usize = env("N", 150);
    let frames = render_set(n, seed, &ViewRanges::hard());
    let field = field();
    let d = DetectorConfig::default();
    let cfg = DetectorConfig {
        decode_sharpening: env("SHARP", d.decode_sharpening),
        min_white_black_diff: env("WB", d.min_white_black_diff),
        blur_sigma_px: env("SIGMA", d.blur_sigma_px),
        max_line_fit_mse: env("MSE", d.max_line_fit_mse),
        min_decision_margin: env("MARGIN", d.min_decision_margin),
        refine_edges: env("REFINE_EDGES", d.refine_edges),
        sharpened_pass: env("SP", d.sharpened_pass),
        max_hamming: env("HAM", d.max_hamming),
        min_cluster_pixels: env("CLUSTER", d.min_cluster_pixels),
        critical_angle_rad: env("CRIT", d.critical_angle_rad),
        cell_model_below_px: env("CELL", d.cell_model_below_px),
        ..d
    };
    println!("{cfg:?}");
    let mut det = Detector::new(&cfg).unwrap();
    det.set_lens(Some(lens()));
    let t0 = Instant::now();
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
    let ms = t0.elapsed().as_secs_f64() * 1e3 / n as f64;
    println!(
        "phil   {:.2} ms/frame: {}",
        ms,
        hard_score(&frames, &ours).line()
    );
    if std::env::var_os("DUMP").is_some() {
        dump(&frames, &ours);
    }
    if std::env::var_os("PEER").is_some() {
        let py = peer_python().unwrap();
        let dir = scratch("hard-tune");
        write_frames(&dir, &frames);
        let wb = std::env::var("PWB").unwrap_or("30".into());
        let sh: f64 = env("PSHIFT", -0.5);
        let extra = std::env::var("PARGS").unwrap_or_default();
        let mut a: Vec<&str> = vec!["--settings", "tuned", "--white-black", &wb];
        a.extend(extra.split_whitespace());
        let run = run_peer(&py, &dir, &a, sh);
        let theirs: Vec<_> = run.frames.iter().map(|d| accept(&cfg, &field, d)).collect();
        println!(
            "wpilib {:.2} ms/frame: {}",
            run.summary["mean_ms"],
            hard_score(&frames, &theirs).line()
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}

#[allow(dead_code)]
fn dump(
    frames: &[(
        phil_coproc::camera::render::scenario::View,
        phil_coproc::camera::render::Rendered,
    )],
    dets: &[Vec<phil_coproc::camera::detect::Detection>],
) {
    for (i, ((v, r), dd)) in frames.iter().zip(dets).enumerate() {
        for t in r.truth.iter().filter(|t| hard_eligible(t)) {
            let found = dd.iter().any(|d| d.id == t.id);
            if !found || std::env::var_os("ALL").is_some() {
                println!(
                    "frame {i} id {} side {:.1} dist {:.2} angle {:.0} blur {:.1} sigma {:.2} noise {:.1} gain {:.2} found {found} target {}",
                    t.id,
                    t.min_side_px,
                    t.distance_m,
                    t.view_angle_rad.to_degrees(),
                    v.imaging.motion_blur_px[0].hypot(v.imaging.motion_blur_px[1]),
                    v.imaging.blur_sigma_px,
                    v.imaging.read_noise_dn,
                    v.imaging.exposure_gain,
                    v.target_id
                );
            }
        }
    }
}
