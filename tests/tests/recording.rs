//! Recording (`[record]`, the record process, `phil-recording`) end to end: a recording replays
//! bit for bit through `phil-eval`'s replay (across a new client session and a fusion restart),
//! survives SIGKILL up to its last flush, reads back with WPILib's own reader, rotates, is
//! started and stopped by robot code, and a full disk is a counted error that never stalls the
//! poses.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use phil_coproc::ipc;
use phil_recording::{Data, Recording, entries};
use phil_rio::{Client, ImuReading};
use phil_tests::process::kill;
use phil_tests::service::*;
use phil_tests::*;
use phil_wire::{DriveReading, FeedEvent, Pose2d, RecordStatus, Stamp, VisionFix};
use serde_json::Value;

const WORKSPACE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("phil-rec-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn record_toml(dir: &Path, extra: &str) -> String {
    format!(
        "[record]\nenabled = true\ndirectory = \"{}\"\nflush_interval_ms = 100\n{extra}",
        dir.display()
    )
}

/// The recordings in `dir`, oldest first.
fn recordings(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| d.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    v.retain(|p| p.extension().is_some_and(|e| e == "wpilog"));
    v.sort();
    v
}

/// A service with the record process (four children), and an iceoryx2 node of the test's.
fn start_recording_service(tag: &str, toml: &str) -> Service {
    let mut svc = Service::start_config(tag, toml);
    svc.wait_n_children(4);
    svc
}

/// The pid of the child running `role` (four children: the record process too).
fn child(svc: &mut Service, role: &str) -> u32 {
    svc.wait_n_children(4)
        .into_iter()
        .find(|(_, r)| r == role)
        .map(|(p, _)| p)
        .unwrap_or_else(|| panic!("no {role} child"))
}

/// Waits until the recorder takes fusion's feed (so it sees each fusion run from its start).
fn wait_recorder(svc: &Service) {
    let inst = svc.instance().to_string();
    let node = ipc::create_node(&inst, "rec-test-wait").unwrap();
    assert!(
        wait_for(Duration::from_secs(15), || {
            ipc::subscriber_count(&node, &inst, &ipc::FUSION_FEED).unwrap_or(0) >= 1
        }),
        "the record process never subscribed; stderr:\n{}",
        svc.stderr()
    );
}

/// A robot on an S-curve at 100 Hz for `ticks`, with a camera fix of its own every 10 ticks.
struct Robot {
    t: u64,
    x: f64,
    y: f64,
    yaw: f64,
    left: f64,
    right: f64,
}

impl Robot {
    fn new() -> Self {
        Robot {
            t: 0,
            x: 2.0,
            y: 3.0,
            yaw: 0.5,
            left: 0.0,
            right: 0.0,
        }
    }

    fn drive(&mut self, client: &Client, ticks: u32) {
        const TRACK_M: f64 = 0.6;
        for _ in 0..ticks {
            self.t += 1;
            let (v, w) = (1.5, 1.0 * (self.t as f64 * 0.01).sin());
            let dt = 0.01;
            self.x += v * dt * (self.yaw + 0.5 * w * dt).cos();
            self.y += v * dt * (self.yaw + 0.5 * w * dt).sin();
            self.yaw += w * dt;
            self.left += (v - 0.5 * w * TRACK_M) * dt;
            self.right += (v + 0.5 * w * TRACK_M) * dt;
            let imu = ImuReading {
                yaw_rad: Some(self.yaw - 0.5),
                rate_rad_s: Some([0.0, 0.0, w]),
                accel_m_s2: Some([0.0, v * w, 9.81]),
                temperature_c: None,
            };
            let drive = DriveReading::Differential {
                left_m: self.left,
                right_m: self.right,
                left_mps: v - 0.5 * w * TRACK_M,
                right_mps: v + 0.5 * w * TRACK_M,
            };
            client.feed(None, Some(&imu), Some(&drive));
            if self.t.is_multiple_of(10) {
                let e = 0.02 * (self.t as f64).sin();
                client.feed_vision(&VisionFix {
                    stamp: Stamp::robot(client.now_us().saturating_sub(30_000)),
                    camera_id: 0,
                    tags_used: 2,
                    pose: Pose2d::new(self.x + e, self.y - e, self.yaw + e),
                    covariance: [4e-4, 0.0, 0.0, 0.0, 4e-4, 0.0, 0.0, 0.0, 1e-3],
                    ambiguity: 0.0,
                });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

fn feed_events(rec: &Recording) -> Vec<FeedEvent> {
    rec.records
        .iter()
        .filter_map(|r| match &r.data {
            Data::Feed(f) => Some(f.event),
            _ => None,
        })
        .collect()
}

/// The done criterion: record → replay is bit-exact, with the recorded config, across a new
/// client session (a restarted robot program: a new wheel baseline) and a SIGKILLed fusion (the
/// supervisor restarts it; it resumes from the last pose).
#[test]
fn a_recording_replays_bit_for_bit_across_sessions_and_a_fusion_restart() {
    let dir = temp_dir("replay");
    let mut svc = start_recording_service("rec-replay", &record_toml(&dir, ""));
    wait_recorder(&svc);
    let mut robot = Robot::new();
    let a = start_client(&svc);
    wait_until_serving(&a, 0.0);
    robot.drive(&a, 150);
    a.close();

    // A restarted robot program: new session, wheels from 0 again.
    robot.left = 0.0;
    robot.right = 0.0;
    let b = start_client(&svc);
    wait_until_serving(&b, 0.0);
    robot.drive(&b, 100);

    let fusion = child(&mut svc, "fusion");
    kill(fusion, libc::SIGKILL);
    assert!(
        wait_for(Duration::from_secs(10), || {
            role_pid(&svc, "fusion").is_some_and(|p| p != fusion)
        }),
        "fusion was not restarted"
    );
    robot.drive(&b, 150);
    std::thread::sleep(Duration::from_millis(300));
    assert!(svc.terminate(Duration::from_secs(10)).is_some());

    let files = recordings(&dir);
    assert_eq!(files.len(), 1, "{files:?}");
    let rec = Recording::open(&files[0]).unwrap();
    assert_eq!(rec.truncated_bytes, 0, "a clean stop leaves a whole file");
    let events = feed_events(&rec);
    let starts = events.iter().filter(|e| **e == FeedEvent::Start).count();
    let resumes = events
        .iter()
        .filter(|e| matches!(e, FeedEvent::Resume(_)))
        .count();
    let sessions = events
        .iter()
        .filter(|e| matches!(e, FeedEvent::NewSession { .. }))
        .count();
    assert_eq!(
        (starts, resumes),
        (2, 1),
        "two fusion runs, the second resumed"
    );
    assert!(sessions >= 1, "the second client's session is in the feed");

    let filter = phil_eval::recording::recorded_filter(&rec).unwrap();
    let replay = phil_eval::recording::replay(&rec, &filter).unwrap();
    eprint!("{}", replay.text());
    assert_eq!(replay.runs, 2);
    assert_eq!((replay.approximate_runs, replay.broken_runs), (0, 0));
    assert!(replay.poses.len() > 300, "{} poses", replay.poses.len());
    assert_eq!(replay.differing, 0, "{:?}", replay.first_difference);
    // Every live pose the recorder kept is one the replay made.
    assert!(
        replay.compared >= replay.live_poses * 99 / 100,
        "{replay:?}"
    );
    assert!(replay.compared > 300);

    // The replay is not trivially equal: another filter setting gives other poses.
    let mut other = filter.clone();
    other.ekf.accel_psd_m2_s3 *= 4.0;
    let changed = phil_eval::recording::replay(&rec, &other).unwrap();
    assert!(
        changed.differing > 0,
        "a different [ekf] must change the poses"
    );

    // phil-eval's command line says the same.
    let eval = phil_tools::coproc_process::find_binary("phil-eval", "PHIL_EVAL_BIN").unwrap();
    let out = Command::new(&eval).arg(&files[0]).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    eprint!("{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success());
    assert!(text.contains("replayed 2 fusion run(s)") && text.contains("all bit-identical"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A recording of the record process killed with SIGKILL mid-run reads up to its last flush:
/// the newest pose in it is at most one flush interval (plus the recorder's poll and a
/// scheduling margin) older than the kill.
#[test]
fn a_sigkilled_recording_reads_up_to_its_last_flush() {
    let dir = temp_dir("kill");
    let mut svc = start_recording_service("rec-kill", &record_toml(&dir, ""));
    wait_recorder(&svc);
    let client = start_client(&svc);
    wait_until_serving(&client, 0.0);
    let mut robot = Robot::new();
    robot.drive(&client, 150);
    let record = child(&mut svc, "record");
    let files = recordings(&dir);
    assert_eq!(files.len(), 1);
    // Keep driving while the recorder dies: it must die mid-run, not at a quiet moment.
    let killed_at_us = phil_wire::clock::monotonic_us();
    kill(record, libc::SIGKILL);
    robot.drive(&client, 20);
    let bytes = std::fs::read(&files[0]).unwrap();
    let rec = Recording::from_bytes(&bytes).unwrap();
    let poses: Vec<_> = rec
        .records
        .iter()
        .filter_map(|r| match &r.data {
            Data::Pose(p) => Some(*p),
            _ => None,
        })
        .collect();
    assert!(poses.len() > 100, "{} poses", poses.len());
    assert!(rec.config().is_some());
    let newest = poses.iter().map(|p| p.published_coproc_us).max().unwrap();
    let lag_ms = killed_at_us.saturating_sub(newest) as f64 * 1e-3;
    eprintln!(
        "killed recording: {} bytes, {} records, {} poses, newest pose {lag_ms:.0} ms before the \
         kill, {} bytes of a partial record at the end",
        bytes.len(),
        rec.records.len(),
        poses.len(),
        rec.truncated_bytes
    );
    assert!(
        lag_ms <= 100.0 + 5.0 + 150.0,
        "lost {lag_ms} ms (flush interval 100 ms)"
    );
    // Poses are contiguous up to the end: nothing in the middle was lost.
    assert!(poses.windows(2).all(|w| w[1].seq == w[0].seq + 1));
    // The supervisor restarts the recorder, into a new file.
    assert!(
        wait_for(Duration::from_secs(10), || recordings(&dir).len() == 2),
        "no new recording after the restart"
    );
    drop(svc);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `.venv/bin/python` with robotpy-wpiutil, or `None` (skipped with a note) unless
/// `PHIL_REQUIRE_WPILIB` is set (test.sh sets it).
fn peer_python() -> Option<PathBuf> {
    let python = Path::new(WORKSPACE).join(".venv/bin/python");
    let ok = python.exists()
        && Command::new(&python)
            .args(["-c", "from wpiutil.log import DataLogReader"])
            .output()
            .is_ok_and(|o| o.status.success());
    if ok {
        return Some(python);
    }
    let msg = format!("{} with robotpy-wpiutil is missing", python.display());
    if std::env::var_os("PHIL_REQUIRE_WPILIB").is_some() {
        panic!("{msg}");
    }
    eprintln!("note: {msg}; wpilog interop test skipped");
    None
}

/// AdvantageScope's format is respected: WPILib's own DataLogReader (robotpy-wpiutil) reads the
/// file, sees every entry with its type and as many records as phil's reader, and the views
/// AdvantageScope plots (struct:Pose2d with its schemas, doubles, int64s) decode to exactly the
/// values phil recorded. Robot code starts and stops the recording (`start_on_launch = false`).
#[test]
fn robot_code_starts_and_stops_a_recording_that_wpilib_reads() {
    let dir = temp_dir("wpilib");
    let svc = start_recording_service(
        "rec-wpilib",
        &record_toml(
            &dir,
            "start_on_launch = false
",
        ),
    );
    wait_recorder(&svc);
    let client = start_client(&svc);
    wait_until_serving(&client, 0.0);
    let mut robot = Robot::new();
    robot.drive(&client, 50);
    assert!(recordings(&dir).is_empty(), "nothing before the robot asks");
    client.start_recording("auto q12!");
    assert!(
        wait_for(Duration::from_secs(5), || recordings(&dir).len() == 1),
        "no recording after start_recording; stderr:\n{}",
        svc.stderr()
    );
    robot.drive(&client, 100);
    client.stop_recording();
    let inst = svc.instance().to_string();
    let node = ipc::create_node(&inst, "rec-test-status").unwrap();
    let status = ipc::subscriber(&node, &inst, &ipc::RECORD_STATUS).unwrap();
    let stopped = wait_for_some(Duration::from_secs(5), || {
        let mut last: Option<RecordStatus> = None;
        while let Ok(Some(s)) = status.receive() {
            last = Some(*s);
        }
        last.filter(|s| !s.recording && s.files_started == 1)
    });
    assert!(stopped.is_some(), "the recorder did not report the stop");
    let size = std::fs::metadata(&recordings(&dir)[0]).unwrap().len();
    robot.drive(&client, 30);
    std::thread::sleep(Duration::from_millis(300));
    let file = recordings(&dir).remove(0);
    assert_eq!(
        std::fs::metadata(&file).unwrap().len(),
        size,
        "stopped means stopped"
    );
    assert!(file.to_str().unwrap().contains("auto_q12_"), "{file:?}");

    let rec = Recording::open(&file).unwrap();
    let controls: Vec<_> = rec
        .records
        .iter()
        .filter_map(|r| match &r.data {
            Data::Control(c) => Some((c.start, c.label().to_string())),
            _ => None,
        })
        .collect();
    assert_eq!(
        controls,
        vec![(true, "auto q12!".to_string()), (false, String::new())]
    );

    // Started mid-run, the recording replays approximately: from its first recorded pose.
    let filter = phil_eval::recording::recorded_filter(&rec).unwrap();
    let replay = phil_eval::recording::replay(&rec, &filter).unwrap();
    eprint!("{}", replay.text());
    assert_eq!((replay.runs, replay.approximate_runs), (0, 1));
    assert!(replay.approximate_compared > 50, "{replay:?}");
    assert!(replay.approximate_max_diff_m < 0.02, "{replay:?}");

    let Some(python) = peer_python() else { return };
    let out = Command::new(python)
        .arg(Path::new(WORKSPACE).join("peers/wpilog_read.py"))
        .arg(&file)
        .stderr(Stdio::inherit())
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["valid"], true);
    assert_eq!(v["version"], 0x0100);
    assert_eq!(v["extra_header"], rec.extra_header.as_str());
    let ents = v["entries"].as_object().unwrap();
    // Every entry, with its record count, as phil reads it.
    let mut names: Vec<&str> = rec.records.iter().map(|r| &*r.entry).collect();
    names.sort();
    names.dedup();
    for name in &names {
        let count = rec.entry(name).count();
        assert_eq!(ents[*name]["count"], count, "{name}");
    }
    assert_eq!(ents[entries::POSE.name]["type"], "phil.wire.PoseEstimate");
    assert_eq!(ents[entries::POSE_FIELD.name]["type"], "struct:Pose2d");
    assert_eq!(
        ents["/.schema/struct:Pose2d"]["values"][0][1],
        "Translation2d translation;Rotation2d rotation"
    );
    assert_eq!(ents["/.schema/struct:Pose2d"]["type"], "structschema");
    // The Pose2d view is the fused pose, bit for bit, at the pose's timestamp.
    let poses: Vec<_> = rec.entry(entries::POSE.name).collect();
    let views = ents[entries::POSE_FIELD.name]["values"].as_array().unwrap();
    assert_eq!(views.len(), poses.len());
    assert!(poses.len() > 50);
    for (p, v) in poses.iter().zip(views) {
        let Data::Pose(p) = &p.data else { panic!() };
        assert_eq!(v[0].as_u64().unwrap(), p.stamp.t_us);
        let xyz: Vec<f64> = v[1]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_str().unwrap().parse().unwrap())
            .collect();
        assert_eq!(
            [xyz[0].to_bits(), xyz[1].to_bits(), xyz[2].to_bits()],
            [
                p.pose.x_m.to_bits(),
                p.pose.y_m.to_bits(),
                p.pose.yaw_rad.to_bits()
            ]
        );
    }
    let config = ents[entries::CONFIG.name]["values"][0][1].as_str().unwrap();
    assert_eq!(Some(config), rec.config());
    assert!(config.contains("[record]"));
    let health = ents[entries::DATAGRAMS_IN.name]["values"]
        .as_array()
        .unwrap();
    assert!(health.last().unwrap()[1].as_i64().unwrap() > 100);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A full disk is a counted error, never a stalled pose path: the recordings directory is a
/// 256 KiB tmpfs in a mount namespace of the service's own (`unshare -m`, gone with it). Poses
/// keep coming at the robot's rate after the disk filled, the recorder counts its failed writes
/// (RecordStatus on iceoryx2, in the health robot code gets, and in the log), and the file on the
/// full disk stays whole.
#[test]
fn a_full_disk_is_counted_and_the_poses_go_on() {
    let dir = temp_dir("full");
    let port = free_udp_port().unwrap();
    let instance = unique_instance("rec-full");
    let config_path = dir.with_extension("toml");
    std::fs::write(
        &config_path,
        loopback_config(&instance, 0, port, &record_toml(&dir, "")),
    )
    .unwrap();
    let stderr_path = dir.with_extension("stderr");
    let mut unshare = Command::new("unshare")
        .args(["--mount", "--propagation", "private", "--fork", "sh", "-c"])
        .arg("mount -t tmpfs -o size=256k phil-full \"$1\" && exec \"$0\" run --config \"$2\"")
        .arg(coproc_bin())
        .arg(&dir)
        .arg(&config_path)
        .stdin(Stdio::null())
        .stderr(std::fs::File::create(&stderr_path).unwrap())
        .spawn()
        .unwrap();
    let Ok(supervisor) = phil_tools::coproc_process::unshared_child(&mut unshare) else {
        let _ = unshare.wait();
        let log = std::fs::read_to_string(&stderr_path).unwrap_or_default();
        if std::env::var_os("CI").is_some() {
            panic!("cannot make a mount namespace: {log}");
        }
        eprintln!("note: no mount namespace here ({log}); full-disk test skipped");
        return;
    };
    let node = ipc::create_node(&instance, "rec-test-full").unwrap();
    assert!(
        wait_for(Duration::from_secs(15), || {
            ipc::subscriber_count(&node, &instance, &ipc::FUSION_FEED).unwrap_or(0) >= 1
        }),
        "no recorder: {}",
        std::fs::read_to_string(&stderr_path).unwrap_or_default()
    );
    let status = ipc::subscriber(&node, &instance, &ipc::RECORD_STATUS).unwrap();
    let client = Client::start(
        phil_rio::Config::for_team(TEAM as u32)
            .unwrap()
            .with_coproc(std::net::SocketAddr::from(([127, 0, 0, 1], port))),
    )
    .unwrap();
    wait_until_serving(&client, 0.0);
    let mut robot = Robot::new();
    let mut newest = RecordStatus::default();
    let read_status = |newest: &mut RecordStatus| {
        while let Ok(Some(s)) = status.receive() {
            *newest = *s;
        }
    };
    // ~60 KB/s of records: the 256 KiB disk is full within seconds.
    let deadline = Instant::now() + Duration::from_secs(30);
    while newest.write_errors < 3 {
        assert!(
            Instant::now() < deadline,
            "the disk never filled: {newest:?}"
        );
        robot.drive(&client, 50);
        read_status(&mut newest);
    }
    // After the disk is full, poses keep coming at the robot's rate.
    let before = client.status();
    let t0 = Instant::now();
    robot.drive(&client, 200);
    let elapsed = t0.elapsed().as_secs_f64();
    let after = client.status();
    let poses = after.poses_received - before.poses_received;
    read_status(&mut newest);
    eprintln!(
        "disk full: {} poses in {elapsed:.2} s while the recorder failed {} writes and dropped {} \
         records ({} bytes stored)",
        poses, newest.write_errors, newest.records_dropped, newest.bytes_written
    );
    assert!(poses >= 190, "the pose path stalled: {poses} of 200 poses");
    assert!(newest.records_dropped > 0);
    assert!(newest.recording, "it keeps trying (space may come back)");
    // Robot code sees it too, in the service's health.
    assert!(
        wait_for(Duration::from_secs(5), || {
            client
                .status()
                .health
                .is_some_and(|h| h.record.write_errors > 0 && h.record.records_dropped > 0)
        }),
        "the write errors never reached the robot's health: {:?}",
        client.status().health.map(|h| h.record)
    );

    // The file on the full disk (seen through the service's own mount namespace) is whole:
    // every failed write was cut back to the last whole record.
    let inside =
        PathBuf::from(format!("/proc/{supervisor}/root")).join(dir.strip_prefix("/").unwrap());
    let files = recordings(&inside);
    assert_eq!(files.len(), 1, "{inside:?}: {files:?}");
    let rec = Recording::open(&files[0]).unwrap();
    assert_eq!(rec.truncated_bytes, 0);
    assert!(rec.entry(entries::POSE.name).count() > 100);
    assert!(rec.config().is_some());

    kill(supervisor, libc::SIGTERM);
    let _ = unshare.wait();
    let log = std::fs::read_to_string(&stderr_path).unwrap_or_default();
    assert!(
        log.contains("No space left on device") && log.contains("write errors"),
        "the log names the error:\n{log}"
    );
    let _ = std::fs::remove_file(&config_path);
    let _ = std::fs::remove_file(&stderr_path);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The demo records its run (`phil-demo --record DIR`, with the simulator's truth and the
/// synthetic camera's detections); `phil-eval` replays it bit for bit and exports it as a
/// phil-eval-v1 trial (truth.csv, tags.csv, field.json), which phil-eval then scores like any
/// dataset.
#[test]
fn the_demo_recording_replays_and_exports_as_a_phil_eval_trial() {
    let dir = temp_dir("demo");
    let demo = phil_tools::coproc_process::find_binary("phil-demo", "PHIL_DEMO_BIN").unwrap();
    let eval = phil_tools::coproc_process::find_binary("phil-eval", "PHIL_EVAL_BIN").unwrap();
    let out = Command::new(&demo)
        .args([
            "--duration",
            "6",
            "--drive",
            "differential",
            "--json",
            "--record",
        ])
        .arg(&dir)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let files = recordings(&dir);
    assert_eq!(files.len(), 1, "{files:?}");
    let rec = Recording::open(&files[0]).unwrap();
    let count = |f: fn(&Data) -> bool| rec.records.iter().filter(|r| f(&r.data)).count();
    let detections = count(|d| matches!(d, Data::Detections(_)));
    let truth = count(|d| matches!(d, Data::Truth(_)));
    eprintln!(
        "demo recording: {} records, {detections} camera frames, {truth} truth poses",
        rec.records.len()
    );
    assert!(detections > 50 && truth > 300);
    // The corners are there: every detection's listed tags have corners inside the image.
    let with_tags = rec.records.iter().find_map(|r| match &r.data {
        Data::Detections(d) if d.count > 0 => Some(d.clone()),
        _ => None,
    });
    let d = with_tags.expect("some frame saw tags");
    for c in &d.corners_px[..d.count as usize] {
        assert!(
            c.iter()
                .all(|p| (0.0..640.0).contains(&p[0]) && (0.0..480.0).contains(&p[1]))
        );
    }

    // phil-stats on the recording counts the fixes the demo counted live (both from the
    // camera's records, the demo's over iceoryx2, including the warm-up).
    let demo_json: serde_json::Value = serde_json::from_str(
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .last()
            .expect("the demo's JSON line"),
    )
    .unwrap();
    let stats = phil_tools::coproc_process::find_binary("phil-stats", "PHIL_STATS_BIN").unwrap();
    let s = Command::new(&stats)
        .arg(&files[0])
        .arg("--json")
        .output()
        .unwrap();
    let stats_text = String::from_utf8_lossy(&s.stdout).to_string();
    eprint!("{stats_text}");
    assert!(s.status.success(), "{}", String::from_utf8_lossy(&s.stderr));
    let stats_json: serde_json::Value =
        serde_json::from_str(stats_text.lines().last().unwrap()).unwrap();
    let demo_fixes = demo_json["camera_fixes_published"].as_i64().unwrap();
    let recorded_fixes = stats_json["recording"]["fixes"].as_i64().unwrap();
    assert!(demo_fixes > 20, "{demo_json}");
    assert!(
        (recorded_fixes - demo_fixes).abs() <= 2,
        "phil-stats {recorded_fixes} fixes, the demo {demo_fixes}"
    );
    assert!(stats_json["fix_gaps"]["count"].as_i64().unwrap() > 20);
    assert!(stats_json["within_criterion"].as_f64().unwrap() > 0.0);

    let export = dir.join("trial");
    let out = Command::new(&eval)
        .arg(&files[0])
        .arg("--export")
        .arg(&export)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    eprint!("{text}");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("replayed 1 fusion run(s)") && text.contains("all bit-identical"));
    let trial = phil_eval::dataset::Trial::load(&export).unwrap();
    assert!(trial.truth.len() > 300 && trial.wheels.len() > 300 && trial.imu.len() > 300);
    // The exported truth is the simulator's: it matches the recorded truth exactly (to the
    // CSV's precision) at its first row.
    let Some(Data::Truth(t0)) = rec
        .entry(entries::TRUTH.name)
        .next()
        .map(|r| r.data.clone())
    else {
        panic!()
    };
    assert!((trial.truth[0].x_m - t0.pose.x_m).abs() < 1e-9);
    assert!(
        trial.tags.len() > 50 && !trial.field.is_empty(),
        "tags.csv, field.json"
    );
    // Scored like any dataset: the exported camera detections reach the filter, in the right
    // frames (wrong conventions would be gated out or pull the pose away from the truth).
    let out = Command::new(&eval)
        .arg(&export)
        .args(["-q", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    eprint!("{text}");
    let v: Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    let filter_m = v["position_rmse_m"].as_f64().unwrap();
    let baseline_m = v["baseline"]["position_rmse_m"].as_f64().unwrap();
    assert!(v["counters"]["vision_accepted"].as_u64().unwrap() as usize > trial.tags.len() / 2);
    assert!(
        filter_m < 0.1 && filter_m < baseline_m,
        "{filter_m} vs {baseline_m}"
    );

    paired_replays_solve_the_recorded_frames_against_the_map_given(&rec, &dir);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The paired replay (`phil_tools::paired`): the recorded frames solved again against the
/// recorded map reproduce the live poses; against a map with every tag moved by (+5, −3) cm,
/// they move the fused pose by exactly that (the map is all that places it on the field).
/// Replays are compared with the live poses and with each other, not with the truth, so a
/// stall of the loaded machine during the drive (in both of them alike) cannot move the figures.
fn paired_replays_solve_the_recorded_frames_against_the_map_given(rec: &Recording, dir: &Path) {
    use phil_coproc::camera::field::{FieldLayout, FieldTag};
    use phil_eval::recording::{recorded_cameras, recorded_filter, replay_refixed};
    use phil_tools::paired::MapRefix;
    let field = recorded_cameras(rec).unwrap()[0].field.clone();
    let filter = recorded_filter(rec).unwrap();
    let live: std::collections::HashMap<(u32, u32), Pose2d> = rec
        .records
        .iter()
        .filter_map(|r| match &r.data {
            Data::Pose(p) => Some(((p.fusion_epoch, p.seq), p.pose)),
            _ => None,
        })
        .collect();

    let mut same = MapRefix::new(rec, &field).unwrap();
    let replay = replay_refixed(rec, &filter, &mut same).unwrap();
    let to_live: Vec<f64> = replay
        .poses
        .iter()
        .filter_map(|p| {
            let l = live.get(&(p.fusion_epoch, p.seq))?;
            Some((p.pose.x_m - l.x_m).hypot(p.pose.y_m - l.y_m))
        })
        .collect();
    let worst_m = to_live.iter().copied().fold(0.0, f64::max);
    eprintln!(
        "paired replay on the recorded map {field}: {} fixes, {} identical to live (the others \
         moved {:.2} mm at most), {} dropped; {} poses, at most {:.2} mm from the live ones",
        replay.refixed,
        same.identical,
        1e3 * same.max_change_m,
        replay.refix_dropped,
        to_live.len(),
        1e3 * worst_m
    );
    assert!(replay.refixed > 20, "{replay:?}");
    // Only gyro-aided single-tag fixes can differ (the heading's history is the replay's), and
    // by a fraction of a millimetre; so do the poses.
    assert!(same.identical * 2 >= replay.refixed, "{}", same.identical);
    assert!(same.max_change_m < 0.001, "{}", same.max_change_m);
    assert!(replay.refix_dropped * 50 <= replay.refixed, "{replay:?}");
    assert!(to_live.len() * 100 >= replay.poses.len() * 99 && to_live.len() > 300);
    assert!(worst_m < 0.002, "{worst_m}");

    let mut moved = FieldLayout::resolve(&field).unwrap();
    let shift = nalgebra::Translation3::new(0.05, -0.03, 0.0);
    moved.tags = moved
        .tags
        .iter()
        .map(|t| FieldTag {
            id: t.id,
            field_from_tag: shift * t.field_from_tag,
        })
        .collect();
    let moved_path = dir.join("moved.json");
    std::fs::write(&moved_path, moved.to_json().to_string()).unwrap();
    let mut refix = MapRefix::new(rec, &moved_path.display().to_string()).unwrap();
    let shifted = replay_refixed(rec, &filter, &mut refix).unwrap();
    assert_eq!(shifted.poses.len(), replay.poses.len());
    // Mean (x, y) of moved − recorded map over the second half of the drive: once the fixes
    // have pulled the pose over from the start pose robot code set.
    let half = replay.poses.len() / 2;
    let n = (replay.poses.len() - half) as f64;
    let (mut dx, mut dy) = (0.0, 0.0);
    for (a, b) in shifted.poses[half..].iter().zip(&replay.poses[half..]) {
        assert_eq!(a.stamp, b.stamp);
        dx += (a.pose.x_m - b.pose.x_m) / n;
        dy += (a.pose.y_m - b.pose.y_m) / n;
    }
    eprintln!(
        "paired replay on the map moved by (+5, −3) cm: {} fixes, {} dropped; the poses moved \
         ({:+.2}, {:+.2}) cm",
        shifted.refixed,
        shifted.refix_dropped,
        1e2 * dx,
        1e2 * dy
    );
    assert!(
        (dx - 0.05).abs() < 0.005 && (dy + 0.03).abs() < 0.005,
        "{dx} {dy}"
    );
}
