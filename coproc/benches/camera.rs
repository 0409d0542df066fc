//! Camera benchmark: prints figures, asserts nothing.
//!
//! 1. Detection + pose, ms per 640×480 frame, phil vs WPILib's `robotpy-apriltag` on the same
//!    rendered frames (decimate 1 and 2), side by side with the ratio. phil's figure is the whole
//!    per-frame pipeline (detect, corner refinement, undistortion, multi-tag PnP with
//!    covariance, robot pose); WPILib's is its detector plus its single-tag pose estimator
//!    (orthogonal iteration) on every tag, the nearest equivalent it has.
//! 2. The real camera process (`phil-coproc camera`): a synthetic 60 fps camera (render time
//!    included, as readout would be), and recorded files played as fast as detection goes —
//!    achieved frames per second and exposure → published latency.
//!
//! ```sh
//! cargo bench -p phil-coproc --bench camera
//! ```

#[path = "../tests/camera_common/mod.rs"]
mod camera_common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use camera_common::*;
use phil_coproc::camera::detect::DetectorConfig;
use phil_coproc::camera::frame::Frame;
use phil_coproc::camera::geometry::Mount;
use phil_coproc::camera::pipeline::{Pipeline, PoseConfig};
use phil_coproc::camera::render::scenario::ViewRanges;
use phil_coproc::clock::monotonic_us;
use phil_coproc::ipc;
use phil_wire::Stamp;

const FRAMES: usize = 100;
const REPEAT: usize = 3;

fn ours_ms(
    frames: &[(
        phil_coproc::camera::render::scenario::View,
        phil_coproc::camera::render::Rendered,
    )],
    decimate: f32,
) -> (f64, f64) {
    let cfg = DetectorConfig {
        decimate,
        ..DetectorConfig::default()
    };
    let mount = Mount::new([0.0, 0.0, 0.5], [0.0, 0.0, 0.0]);
    let mut p = Pipeline::new(
        0,
        &cfg,
        lens(),
        field(),
        mount,
        TAG_SIZE_M,
        PoseConfig::default(),
    )
    .unwrap();
    let mut per_frame = Vec::with_capacity(frames.len());
    let mut detect_share = 0.0;
    for (i, (_, r)) in frames.iter().enumerate() {
        let f = Frame::new(
            r.width,
            r.height,
            r.luma.clone(),
            Stamp::coproc(1),
            i as u64,
        )
        .unwrap();
        let mut best = f64::INFINITY;
        let mut best_detect = 0.0;
        for _ in 0..REPEAT {
            let t0 = Instant::now();
            let out = p.process(&f, None).unwrap();
            let dt = t0.elapsed().as_secs_f64() * 1e3;
            if dt < best {
                best = dt;
                best_detect = out.detect_us as f64 / 1e3;
            }
        }
        per_frame.push(best);
        detect_share += best_detect;
    }
    let mean = per_frame.iter().sum::<f64>() / per_frame.len() as f64;
    (mean, detect_share / per_frame.len() as f64)
}

/// Runs `phil-coproc camera` on `toml` and measures its `camera/detections` records for `secs`.
fn process_run(instance: &str, toml: &str, secs: f64) -> Option<(f64, f64, f64, f64, usize)> {
    let path = std::env::temp_dir().join(format!(
        "phil-camera-bench-{}-{instance}.toml",
        std::process::id()
    ));
    std::fs::write(&path, toml).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_phil-coproc"))
        .args(["camera", "--config"])
        .arg(&path)
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .ok()?;
    ipc::init_logging(&phil_coproc::logging::Log::new(instance, "bench"));
    let node = ipc::create_node(instance, "bench").ok()?;
    let sub = ipc::subscriber(&node, instance, &ipc::TAG_DETECTIONS).ok()?;
    let mut lat = Vec::new();
    let mut first: Option<Instant> = None;
    let deadline = Instant::now() + Duration::from_secs_f64(secs + 10.0);
    while Instant::now() < deadline {
        while let Ok(Some(r)) = sub.receive() {
            let t0 = *first.get_or_insert_with(Instant::now);
            if t0.elapsed().as_secs_f64() > 0.5 {
                // Skip the first half second (start-up).
                lat.push((r.published_coproc_us - r.stamp.t_us) as f64 / 1e3);
            }
        }
        if first.is_some_and(|t| t.elapsed().as_secs_f64() > secs + 0.5) {
            break;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let _ = child.wait();
    std::fs::remove_file(&path).ok();
    if lat.is_empty() {
        return None;
    }
    let n = lat.len();
    let fps = n as f64 / secs;
    lat.sort_by(f64::total_cmp);
    let q = |p: f64| lat[((n - 1) as f64 * p).round() as usize];
    Some((fps, q(0.5), q(0.95), q(1.0), n))
}

// Long on purpose: the benchmark's one run, printing each figure beside its reference.
fn main() {
    let _ = monotonic_us();
    println!(
        "camera benchmark: {FRAMES} rendered 640x480 frames (2026 field, 0.5-6 m, up to 60 deg, noise, blur)"
    );
    let frames = render_set(FRAMES, 31, &ViewRanges::default());
    let dir = scratch("bench");
    write_frames(&dir, &frames);
    let model = lens();
    let python = peer_python();
    println!();
    println!(
        "| decimate | phil detect+pose ms/frame (detect alone) | robotpy-apriltag detect+pose ms/frame | ratio (WPILib / phil) |"
    );
    println!("| --- | --- | --- | --- |");
    for decimate in [1.0f32, 2.0] {
        let (ours, detect) = ours_ms(&frames, decimate);
        let theirs = python.as_ref().map(|py| {
            let d = decimate.to_string();
            let run = run_peer(
                py,
                &dir,
                &[
                    "--settings",
                    "tuned",
                    "--decimate",
                    &d,
                    "--repeat",
                    &REPEAT.to_string(),
                    "--pose",
                    "--fx",
                    &model.fx_px.to_string(),
                    "--fy",
                    &model.fy_px.to_string(),
                    "--cx",
                    &model.cx_px.to_string(),
                    "--cy",
                    &model.cy_px.to_string(),
                ],
                0.0,
            );
            run.summary["mean_ms"].as_f64().unwrap_or(f64::NAN)
        });
        match theirs {
            Some(t) => println!(
                "| {decimate} | {ours:.2} ({detect:.2}) | {t:.2} | {:.2} |",
                t / ours
            ),
            None => println!("| {decimate} | {ours:.2} ({detect:.2}) | (peer missing) | - |"),
        }
    }
    println!();
    println!(
        "(fastest of {REPEAT} runs per frame, one thread each; ratio > 1 means phil is faster)"
    );

    println!();
    println!(
        "hard frames (ViewRanges::hard, seed 2027, 200 frames: tags mostly 12-40 px, a third motion-blurred, occluders, decoys), detection alone:"
    );
    println!(
        "| detector | recall | 12-20 px | 20-40 px | blurred | sharp | corner error mean / RMS px | false IDs | ms/frame |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for r in hard_comparison(200, 2027, REPEAT) {
        let s = &r.score;
        let c = |b: (usize, usize)| format!("{:.3} ({}/{})", rate(b), b.1, b.0);
        println!(
            "| {} | {} | {} | {} | {} | {} | {:.3} / {:.3} | {} | {:.2} |",
            r.name,
            c(s.overall),
            c(s.small),
            c(s.medium),
            c(s.blurred),
            c(s.sharp),
            s.corner_mean_px(),
            s.corner_rms_px(),
            s.false_ids,
            r.ms_per_frame
        );
    }

    println!();
    println!("the real camera process (`phil-coproc camera`), 640x480:");
    let synthetic = format!(
        "instance = \"bench-syn-{pid}\"\n[[camera]]\nsource = \"synthetic\"\nfps = 60.0\n\
         mount_translation_m = [0.25, 0.0, 0.45]\nmount_rotation_rad = [0.0, -0.2, 0.0]\n\
         [camera.synthetic]\nfixed_robot_pose = [1.0, 4.2, 0.0]\n",
        pid = std::process::id()
    );
    match process_run(
        &format!("bench-syn-{}", std::process::id()),
        &synthetic,
        5.0,
    ) {
        Some((fps, p50, p95, max, n)) => println!(
            "  synthetic camera at 60 fps (2 tags in view): {fps:.1} fps achieved over {n} frames; exposure→published \
             latency p50 {p50:.1} ms, p95 {p95:.1} ms, max {max:.1} ms (render time included)"
        ),
        None => println!("  synthetic camera: no records (process failed to start?)"),
    }
    let cal = dir.join("cal.yaml");
    std::fs::write(
        &cal,
        format!(
            "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   \
             data: [ {}, 0., {}, 0., {}, {}, 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   \
             data: [ {}, {}, {}, {}, {} ]\n",
            model.fx_px, model.cx_px, model.fy_px, model.cy_px, model.distortion.k1, model.distortion.k2, model.distortion.p1,
            model.distortion.p2, model.distortion.k3
        ),
    )
    .unwrap();
    let files = format!(
        "instance = \"bench-files-{pid}\"\n[[camera]]\nsource = \"files\"\ndevice = \"{}\"\nfps = 0.0\nloop_files = true\n\
         calibration = \"{}\"\n",
        dir.display(),
        cal.display(),
        pid = std::process::id()
    );
    match process_run(&format!("bench-files-{}", std::process::id()), &files, 5.0) {
        Some((fps, p50, p95, max, n)) => println!(
            "  recorded frames as fast as they go (PGM read + detect + pose): {fps:.1} fps over {n} frames; \
             read→published latency p50 {p50:.1} ms, p95 {p95:.1} ms, max {max:.1} ms"
        ),
        None => println!("  files: no records (process failed to start?)"),
    }
    std::fs::remove_dir_all(&dir).ok();
}
