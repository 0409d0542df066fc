//! The camera process end to end: the real `phil-coproc camera` binary with a synthetic camera
//! driven through `sim/truth` (as the demo drives it), fixes on `vision`, records on
//! `camera/detections`; achieved rate and exposure-to-fix latency; the `[[camera]]` config; and
//! the supervisor starting the camera process only when cameras are configured.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use phil_coproc::camera::sim_truth::TruthPublisher;
use phil_coproc::clock::monotonic_us;
use phil_coproc::config::Config;
use phil_coproc::ipc;
use phil_tests::process::role_children;
use phil_tests::service::{coproc_bin, free_udp_port, loopback_only, unique_instance};
use phil_wire::Pose2d;

/// A robot 3 m in front of the blue hub's tags 25 and 26 (facing them), camera forward.
fn truth_at(t_s: f64) -> Pose2d {
    // Tags 25/26 are on x = 4.022 facing −x; stand at x ≈ 1.0 and sway sideways slowly.
    Pose2d::new(
        1.0,
        4.21 + 0.2 * (0.5 * t_s).sin(),
        0.05 * (0.3 * t_s).sin(),
    )
}

fn camera_toml(instance: &str, extra: &str) -> String {
    format!(
        "instance = \"{instance}\"\n\n[[camera]]\nname = \"front\"\nsource = \"synthetic\"\nfps = {FPS:.1}\n\
         mount_translation_m = [0.25, 0.0, 0.45]\nmount_rotation_rad = [0.0, -0.2, 0.0]\n{extra}"
    )
}

fn write_config(text: &str) -> std::path::PathBuf {
    let path = std::env::temp_dir().join(format!(
        "phil-camera-test-{}-{}.toml",
        std::process::id(),
        monotonic_us()
    ));
    std::fs::write(&path, loopback_only(text)).unwrap();
    path
}

/// The synthetic camera's frame rate in these tests. Its renderer (a test stand-in for the
/// sensor, ~25 ms a frame here) costs far more than detecting (~5 ms); at 30 fps the 2-core VM
/// measured its own load more than the process. Detection throughput is `cargo bench`'s job.
const FPS: f64 = 15.0;

/// The tests that start camera processes run one at a time: each renders and detects, and two
/// at once on a 2-core machine would measure the machine, not the process.
static ONE_CAMERA_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

// Long on purpose: one camera process run, from start to its published records and fixes, each
// check reading the same subscriptions.
#[test]
fn synthetic_camera_publishes_fixes_and_records_on_time() {
    let _one = ONE_CAMERA_AT_A_TIME
        .lock()
        .unwrap_or_else(|p| p.into_inner());
    let instance = unique_instance("cam");
    let cfg = write_config(&camera_toml(&instance, ""));
    let mut child = Command::new(coproc_bin())
        .args(["camera", "--config"])
        .arg(&cfg)
        .stdin(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();

    ipc::init_logging(&phil_coproc::logging::Log::new(&instance, "test"));
    let node = ipc::create_node(&instance, "test").unwrap();
    let vision = ipc::subscriber(&node, &instance, &ipc::VISION).unwrap();
    let records = ipc::subscriber(&node, &instance, &ipc::TAG_DETECTIONS).unwrap();
    let truth = TruthPublisher::new(&instance).unwrap();

    let start = Instant::now();
    let mut published = Vec::new();
    let mut fixes = Vec::new();
    let mut recs = Vec::new();
    let mut first_record: Option<Instant> = None;
    while start.elapsed() < Duration::from_secs(8) {
        let t = start.elapsed().as_secs_f64();
        let now = monotonic_us();
        let pose = truth_at(t);
        truth.publish(now, pose).unwrap();
        published.push((now, pose));
        while let Ok(Some(f)) = vision.receive() {
            fixes.push(*f);
        }
        while let Ok(Some(r)) = records.receive() {
            first_record.get_or_insert_with(Instant::now);
            recs.push(*r);
        }
        if first_record.is_some_and(|t0| t0.elapsed() > Duration::from_secs(4)) {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = child.wait().unwrap();
    let mut log = String::new();
    use std::io::Read;
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut log)
        .unwrap();
    std::fs::remove_file(&cfg).ok();
    assert!(
        status.success(),
        "camera process exited with {status}: {log}"
    );

    assert!(first_record.is_some(), "no detection records at all: {log}");
    assert!(
        recs.len() as f64 >= 3.5 * FPS,
        "only {} frames in ~4 s: {log}",
        recs.len()
    );
    let span_s = (recs.last().unwrap().stamp.t_us - recs[0].stamp.t_us) as f64 / 1e6;
    let fps = (recs.len() - 1) as f64 / span_s;
    let mut lat: Vec<f64> = recs
        .iter()
        .map(|r| (r.published_coproc_us - r.stamp.t_us) as f64 / 1e3)
        .collect();
    lat.sort_by(f64::total_cmp);
    let p = |q: f64| lat[((lat.len() - 1) as f64 * q).round() as usize];
    println!(
        "synthetic 640x480 at {FPS} fps through the real process: {} frames, {fps:.1} fps achieved, \
         exposure→published latency p50 {:.1} ms, p95 {:.1} ms, max {:.1} ms (includes rendering)",
        recs.len(),
        p(0.5),
        p(0.95),
        p(1.0)
    );
    // Keeps up with its camera: the frames come at the camera's rate (the median interval, so
    // a VM stall of the renderer does not count as the pipeline's) and the pipeline itself
    // skips at most one frame in ten.
    let mut gaps_us: Vec<u64> = recs
        .windows(2)
        .map(|w| w[1].stamp.t_us - w[0].stamp.t_us)
        .collect();
    gaps_us.sort_unstable();
    let median_fps = 1e6 / gaps_us[gaps_us.len() / 2] as f64;
    let seq_span = (recs.last().unwrap().frame_seq - recs[0].frame_seq + 1) as usize;
    println!(
        "median rate {median_fps:.1} fps; {} of {seq_span} captured frames published",
        recs.len()
    );
    assert!(median_fps > 0.9 * FPS, "median {median_fps} fps of {FPS}");
    assert!(
        recs.len() as f64 >= 0.9 * seq_span as f64,
        "{} of {seq_span} frames published",
        recs.len()
    );
    // On time: the median frame is out well within a frame period; the tail only has to show
    // no backlog (a pipeline that fell behind would queue frames and grow without bound), since
    // this VM's stalls alone reach hundreds of ms.
    assert!(p(0.5) < 50.0, "p50 {} ms", p(0.5));
    assert!(p(0.95) < 250.0, "p95 {} ms", p(0.95));
    // Every record: tags 25 and 26 seen, a fix, camera 0, exposure on the co-processor clock.
    let with_fix = recs.iter().filter(|r| r.has_fix).count();
    assert!(
        with_fix as f64 > 0.9 * recs.len() as f64,
        "{with_fix} of {}",
        recs.len()
    );
    for r in &recs {
        assert_eq!(r.camera_id, 0);
        assert_eq!(r.stamp.clock, phil_wire::Clock::Coproc);
        let ids = &r.ids[..r.count as usize];
        assert!(ids.contains(&25) && ids.contains(&26), "{ids:?}");
    }
    // Fixes on `vision` match the truth at their exposure stamp (the truth sample rendered).
    assert!(fixes.len() as f64 > 0.9 * recs.len() as f64);
    let mut worst = 0.0f64;
    for f in &fixes {
        // 25 and 26, and at times 3 / 4 on the far hub 10 m behind them (~7 px: the renderer
        // draws no hub to hide them, and the detector now reads tags that small).
        assert!(f.tags_used >= 2, "{}", f.tags_used);
        let (_, p) = published
            .iter()
            .find(|(t, _)| *t == f.stamp.t_us)
            .expect("fix stamped with a truth time");
        let e = ((f.pose.x_m - p.x_m).powi(2) + (f.pose.y_m - p.y_m).powi(2)).sqrt();
        worst = worst.max(e);
        assert!(f.covariance[0] > 0.0 && f.covariance[4] > 0.0 && f.covariance[8] > 0.0);
    }
    println!(
        "{} fixes, worst position error {:.1} cm",
        fixes.len(),
        worst * 100.0
    );
    assert!(worst < 0.25, "worst position error {worst} m");
    assert!(log.contains("front: opened synthetic"), "{log}");
}

#[test]
fn camera_config_round_trips_and_bad_entries_name_their_key() {
    let text = camera_toml(
        "cfg",
        "[camera.detector]\ndecimate = 2.0\n[camera.synthetic]\nfixed_robot_pose = [1.0, 2.0, 0.5]\n\n\
         [[camera]]\nsource = \"files\"\ndevice = \"/tmp/frames\"\ncalibration = \"/tmp/cal.yaml\"\nfps = 0.0\nexposure_us = 800\n",
    );
    let c = Config::from_toml_str(&text).unwrap();
    assert_eq!(c.camera.len(), 2);
    assert_eq!(c.camera[0].detector.decimate, 2.0);
    assert_eq!(
        c.camera[0].synthetic.fixed_robot_pose,
        Some([1.0, 2.0, 0.5])
    );
    assert_eq!(c.camera[1].exposure_us, Some(800));
    assert_eq!(Config::from_toml_str(&c.to_toml_string()).unwrap(), c);
    assert!(Config::default().camera.is_empty());

    for (bad, key) in [
        ("[[camera]]\nsource = \"v4l2\"\n", "camera[0]"),
        ("[[camera]]\nsource = \"synthetic\"\nfps = -3.0\n", "fps"),
        (
            "[[camera]]\nsource = \"synthetic\"\ntag_sise_m = 0.2\n",
            "tag_sise_m",
        ),
        (
            "[[camera]]\nsource = \"synthetic\"\n[camera.detector]\nmax_hamming = 4\n",
            "max_hamming",
        ),
        ("[[camera]]\nsource = \"webcam\"\n", "source"),
    ] {
        let e = format!("{:#}", Config::from_toml_str(bad).unwrap_err());
        assert!(e.contains(key), "{bad:?}: {e}");
    }
}

#[test]
fn supervisor_starts_the_camera_process_only_with_cameras() {
    let _one = ONE_CAMERA_AT_A_TIME
        .lock()
        .unwrap_or_else(|p| p.into_inner());
    for (extra, want_camera) in [("", true), ("#", false)] {
        let instance = unique_instance("sup-cam");
        let mut text = format!(
            "instance = \"{instance}\"\n[gateway]\nbind = \"127.0.0.1:{}\"\n",
            free_udp_port().unwrap()
        );
        if extra.is_empty() {
            text.push_str("\n[[camera]]\nsource = \"synthetic\"\nfps = 5.0\n[camera.synthetic]\nfixed_robot_pose = [1.0, 4.2, 0.0]\n");
        }
        let cfg = write_config(&text);
        let mut sup = Command::new(coproc_bin())
            .args(["run", "--config"])
            .arg(&cfg)
            .stdin(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline && role_children(sup.id()).len() < 3 + want_camera as usize
        {
            std::thread::sleep(Duration::from_millis(50));
        }
        // Give a wrongly started camera process time to show up.
        std::thread::sleep(Duration::from_millis(300));
        let roles: Vec<String> = role_children(sup.id())
            .into_iter()
            .map(|(_, r)| r)
            .collect();
        unsafe { libc::kill(sup.id() as i32, libc::SIGTERM) };
        let status = sup.wait().unwrap();
        std::fs::remove_file(&cfg).ok();
        assert!(status.success());
        assert_eq!(
            roles.iter().any(|r| r == "camera"),
            want_camera,
            "{roles:?}"
        );
    }
}
