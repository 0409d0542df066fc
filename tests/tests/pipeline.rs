//! The live pipeline end to end, over real processes, UDP and iceoryx2 shared memory:
//! rio-client → gateway → fusion → publish → rio-client.

use std::time::{Duration, Instant};

use phil_tests::*;
use phil_wire::Pose2d;

/// The client's view of the pipeline (`service.rs` checks the same flow datagram by datagram).
#[test]
fn samples_flow_through_every_process_and_the_pose_comes_back() {
    let service = start_dead_reckoning_service("e2e-flow");
    let client = start_client(&service);
    // Standing at wheel distance 0, which the first sample after the reset repeats.
    wait_until_serving(&client, 0.0);
    let before = settled_poses(&client);
    client.set_pose(Pose2d::new(1.0, 2.0, 0.0), None);
    // The reset takes effect at the next drive sample (as WPILib's resetPosition takes the
    // wheel positions it applies to): that sample is the zero of the distances below.
    let reached = drive_straight(&client, -0.01, 1.0, 101);
    // Wait for the pose of the last sample (a pose comes back for every drive sample).
    wait_for(Duration::from_secs(2), || {
        client.status().poses_received >= before + 101
    });

    let s = client.status();
    assert!(s.connected);
    assert_eq!(
        s.poses_received - before,
        101,
        "poses back for 101 drive samples"
    );
    let p = client.latest_pose().expect("a pose");
    // Straight along +x from (1, 2): dead reckoning must be exact for perfect readings.
    assert!(
        (p.pose.x_m - (1.0 + reached)).abs() < 1e-6,
        "x = {} after {reached} m",
        p.pose.x_m
    );
    assert!((p.pose.y_m - 2.0).abs() < 1e-6, "y = {}", p.pose.y_m);
    assert!(p.pose.yaw_rad.abs() < 1e-9);
    // The pose's time is the last drive sample's, back on the robot clock: recent.
    assert!(p.age_us < 1_000_000, "pose age {} µs", p.age_us);
    assert!(
        s.offset_us.abs() < 1_000,
        "same-host clock offset {} µs",
        s.offset_us
    );
}

#[test]
fn fusion_killed_mid_stream_is_restarted_and_poses_resume() {
    // The EKF (the default estimator), the log in a file to check what the supervisor says.
    let mut service = Service::start_config("e2e-kill", "");
    service.wait_children();
    let client = start_client(&service);
    wait_until_serving(&client, 0.0);
    client.set_pose(Pose2d::new(0.0, 0.0, 0.0), None);
    // Long enough that the old fusion's pose count is far ahead of the new one's: the client
    // must take the restarted fusion's poses by its new epoch, not once its count catches up.
    let d = drive_straight(&client, 0.0, 1.0, 300);

    let fusion = role_pid(&service, "fusion").expect("fusion process");
    // SAFETY: SIGKILL to a process we started.
    unsafe { libc::kill(fusion as i32, libc::SIGKILL) };
    assert!(wait_for(Duration::from_secs(2), || !alive(fusion)));

    let before = client.status().poses_received;
    let t0 = Instant::now();
    let mut d = d;
    let mut resumed = false;
    while t0.elapsed() < Duration::from_secs(10) {
        d = drive_straight(&client, d, 1.0, 10);
        if client.status().poses_received > before + 5 {
            resumed = true;
            break;
        }
    }
    assert!(
        resumed,
        "poses did not resume after the fusion process was killed"
    );
    let resumed_s = t0.elapsed().as_secs_f64();
    let new_fusion = role_pid(&service, "fusion").expect("restarted fusion process");
    assert_ne!(new_fusion, fusion);
    service.track(new_fusion);
    eprintln!("poses resumed {resumed_s:.2} s after SIGKILL");
    // The restart itself takes ~0.1–0.2 s; 300 poses to catch up would take 3 s.
    assert!(
        resumed_s < 1.5,
        "poses resumed only {resumed_s:.2} s after SIGKILL"
    );
    // The supervisor says what happened, and health counts it once.
    let log = service.stderr();
    assert!(
        log.contains(&format!("fusion (pid {fusion}) exited")),
        "{log}"
    );
    assert!(log.contains("restarting fusion (restart #1)"), "{log}");
    assert!(
        wait_for(Duration::from_secs(3), || client
            .status()
            .health
            .is_some_and(|h| h.process_restarts == 1)),
        "health never counted the restart: {:?}",
        client.status().health
    );
    // The restarted fusion integrates on from where it resumed: another metre is a metre.
    let x0 = client.latest_pose().expect("a pose").pose.x_m;
    let d_end = drive_straight(&client, d, 1.0, 100);
    assert!(wait_for(Duration::from_secs(3), || client
        .latest_pose()
        .is_some_and(|p| (p.pose.x_m - x0 - (d_end - d)).abs() < 0.05)));
}

/// Kills `role` mid-drive and returns the longest time the client went without a new pose.
fn longest_pose_gap_when_killed(role: &str) -> Duration {
    let service = start_service(&format!("e2e-kill-{role}"));
    let client = start_client(&service);
    wait_until_serving(&client, 0.0);
    client.set_pose(Pose2d::new(0.0, 0.0, 0.0), None);
    let mut d = drive_straight(&client, 0.0, 1.0, 100);
    let victim = role_pid(&service, role).unwrap_or_else(|| panic!("{role} process"));
    let mut last_count = client.status().poses_received;
    let mut last_change = Instant::now();
    let mut longest = Duration::ZERO;
    // SAFETY: SIGKILL to a process we started.
    unsafe { libc::kill(victim as i32, libc::SIGKILL) };
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(3) {
        d = drive_straight(&client, d, 1.0, 1);
        let n = client.status().poses_received;
        if n != last_count {
            longest = longest.max(last_change.elapsed());
            last_count = n;
            last_change = Instant::now();
        }
    }
    longest = longest.max(last_change.elapsed());
    let restarted = role_pid(&service, role).expect("restarted");
    assert_ne!(restarted, victim, "{role} was not restarted");
    longest
}

/// A restarted publish process learns the robot's address at once (the gateway's endpoint topic
/// keeps its last value for late subscribers) instead of at the next 1 s broadcast.
#[test]
fn killed_publish_costs_the_robot_a_restart_not_a_second() {
    let gap = longest_pose_gap_when_killed("publish");
    eprintln!("publish SIGKILLed: longest gap between poses at the robot {gap:?}");
    assert!(
        gap < Duration::from_millis(600),
        "poses stopped for {gap:?}"
    );
}

#[test]
fn stopping_the_service_leaves_the_client_fast_and_disconnected() {
    let mut service = start_service("e2e-stop");
    let client = start_client(&service);
    assert!(wait_for(Duration::from_secs(10), || client
        .status()
        .clock_synced));
    drive_straight(&client, 0.0, 1.0, 20);
    assert!(client.status().connected);

    let status = service.stop(Duration::from_secs(5));
    assert!(
        status.is_some_and(|s| s.success()),
        "service did not exit cleanly: {status:?}"
    );

    // Once the pose timeout passes the client says so, and feed stays fast throughout.
    let mut calls: Vec<Duration> = Vec::with_capacity(4096);
    let drive = phil_wire::DriveReading::Differential {
        left_m: 1.0,
        right_m: 1.0,
        left_mps: 0.0,
        right_mps: 0.0,
    };
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(2) {
        let t = Instant::now();
        client.feed(None, None, Some(&drive));
        calls.push(t.elapsed());
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(
        !client.status().connected,
        "client still says connected 2 s after the service stopped"
    );
    // A feed that blocked on the dead peer would take milliseconds on most calls; the 99th
    // percentile catches that without tripping on a lone scheduler stall of this VM.
    calls.sort();
    let p99 = calls[calls.len() * 99 / 100];
    assert!(
        p99 < Duration::from_millis(1),
        "feed p99 {p99:?} over {} calls with no service",
        calls.len()
    );
}

/// The client's pose count once no more poses arrive (up to 2 s): the poses of the samples fed
/// while waiting for the service may still be on their way, the more so on a slow or emulated
/// machine (`tests/aarch64.sh`).
fn settled_poses(client: &phil_rio::Client) -> u64 {
    let deadline = Instant::now() + Duration::from_secs(2);
    let mut last = client.status().poses_received;
    loop {
        std::thread::sleep(Duration::from_millis(100));
        let now = client.status().poses_received;
        if now == last || Instant::now() > deadline {
            return now;
        }
        last = now;
    }
}

#[test]
fn two_instances_on_one_machine_do_not_interfere() {
    let a = start_dead_reckoning_service("e2e-a");
    let b = start_dead_reckoning_service("e2e-b");
    let ca = start_client(&a);
    let cb = start_client(&b);
    wait_until_serving(&ca, 0.0);
    wait_until_serving(&cb, 0.0);
    let (before_a, before_b) = (settled_poses(&ca), settled_poses(&cb));
    ca.set_pose(Pose2d::new(1.0, 1.0, 0.0), None);
    cb.set_pose(Pose2d::new(10.0, 5.0, 0.0), None);
    // Interleave: A drives forward, B stands still.
    for i in 0..=50 {
        let imu = phil_rio::ImuReading {
            yaw_rad: Some(0.0),
            ..Default::default()
        };
        let da = i as f64 * 0.02;
        ca.feed(
            None,
            Some(&imu),
            Some(&phil_wire::DriveReading::Differential {
                left_m: da,
                right_m: da,
                left_mps: 2.0,
                right_mps: 2.0,
            }),
        );
        cb.feed(
            None,
            Some(&imu),
            Some(&phil_wire::DriveReading::Differential {
                left_m: 0.0,
                right_m: 0.0,
                left_mps: 0.0,
                right_mps: 0.0,
            }),
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    // Wait for the last pose of each (not just "most of them").
    wait_for(Duration::from_secs(2), || {
        ca.latest_pose()
            .is_some_and(|p| (p.pose.x_m - 2.0).abs() < 1e-6)
            && cb.status().poses_received >= before_b + 50
    });
    let pa = ca.latest_pose().unwrap().pose;
    let pb = cb.latest_pose().unwrap().pose;
    assert!(
        (pa.x_m - 2.0).abs() < 1e-6 && (pa.y_m - 1.0).abs() < 1e-6,
        "A at {pa:?}"
    );
    assert!(
        (pb.x_m - 10.0).abs() < 1e-6 && (pb.y_m - 5.0).abs() < 1e-6,
        "B at {pb:?}"
    );
    // Each service saw only its own client's poses.
    let (sa, sb) = (ca.status(), cb.status());
    assert!(
        sa.poses_received - before_a <= 51 && sb.poses_received - before_b <= 51,
        "{} {}",
        sa.poses_received - before_a,
        sb.poses_received - before_b
    );
}

#[test]
fn demo_runs_and_reports_json() {
    let demo = phil_tools::coproc_process::find_coproc_binary()
        .unwrap()
        .with_file_name("phil-demo");
    let out = std::process::Command::new(&demo)
        .args(["--duration", "5", "--json"])
        .output()
        .expect("run phil-demo");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "phil-demo failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let last = stdout.lines().last().expect("json line");
    let v: serde_json::Value = serde_json::from_str(last).expect("last line is JSON");
    for key in [
        "samples_sent",
        "poses_received",
        "position_rmse_m",
        "heading_rmse_deg",
        "duration_s",
    ] {
        assert!(v.get(key).is_some(), "missing {key} in {last}");
    }
    let drive = v["drive_samples_sent"].as_f64().unwrap();
    let poses = v["poses_received"].as_f64().unwrap();
    assert!(
        poses >= 0.95 * drive,
        "{poses} poses for {drive} drive samples"
    );
    assert!(v["e2e_latency_us"]["p50"].as_f64().unwrap() > 0.0);
    assert!(v["position_rmse_m"].as_f64().unwrap() < 0.5);
    for key in ["baseline", "e2e_latency_us"] {
        assert!(v.get(key).is_some(), "missing {key} in {last}");
    }
    // By default the robot is a swerve, fed as module states, and the fixes come from the
    // service's synthetic camera, through the camera process and iceoryx2, and fusion applies
    // them.
    assert_eq!(v["drive"], "swerve", "{last}");
    assert_eq!(v["vision_source"], "camera", "{last}");
    let frames = v["camera_frames"].as_f64().unwrap();
    let published = v["camera_fixes_published"].as_f64().unwrap();
    let accepted = v["fusion_vision_accepted"].as_f64().unwrap();
    assert!(
        v["camera_fps"].as_f64().unwrap() > 10.0,
        "camera at {} fps",
        v["camera_fps"]
    );
    assert!(
        published > 0.3 * frames,
        "{published} fixes from {frames} frames"
    );
    assert!(
        accepted > 0.8 * published && accepted <= published,
        "fusion accepted {accepted} of {published} camera fixes"
    );
    assert_eq!(v["vision_fixes_sent"].as_f64(), Some(0.0));
    let rmse = v["position_rmse_m"].as_f64().unwrap();
    let baseline = v["baseline"]["position_rmse_m"].as_f64().unwrap();
    assert!(
        rmse < baseline,
        "camera-fused rmse {rmse} m not below dead reckoning's {baseline} m: {last}"
    );
}

#[test]
fn demo_without_vision_uses_no_camera_and_drives_differential_on_request() {
    let demo = phil_tools::coproc_process::find_coproc_binary()
        .unwrap()
        .with_file_name("phil-demo");
    let out = std::process::Command::new(&demo)
        .args([
            "--duration",
            "3",
            "--json",
            "--no-vision",
            "--drive",
            "differential",
        ])
        .output()
        .expect("run phil-demo");
    assert!(
        out.status.success(),
        "phil-demo failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().expect("json line");
    let v: serde_json::Value = serde_json::from_str(last).expect("last line is JSON");
    assert_eq!(v["vision_source"], "off", "{last}");
    assert_eq!(v["drive"], "differential", "{last}");
    let drive = v["drive_samples_sent"].as_f64().unwrap();
    let poses = v["poses_received"].as_f64().unwrap();
    assert!(
        poses >= 0.95 * drive,
        "{poses} poses for {drive} drive samples"
    );
    assert!(v["position_rmse_m"].as_f64().unwrap() < 0.5, "{last}");
    assert_eq!(v["camera_frames"].as_f64(), Some(0.0), "{last}");
    assert_eq!(v["fusion_vision_accepted"].as_f64(), Some(0.0), "{last}");
}

/// A set_pose (and the samples) fed before the clock is synced wait for the sync instead of
/// reaching the gateway unplaceable and being dropped there (they were: a robot that set its
/// pose right at start, or right after the co-processor restarted, kept the old one).
#[test]
fn a_set_pose_fed_before_the_clock_syncs_is_applied() {
    let service = start_dead_reckoning_service("e2e-early-set-pose");
    let client = start_client(&service);
    assert!(
        !client.status().clock_synced,
        "synced before the first reply"
    );
    client.set_pose(Pose2d::new(3.0, 4.0, 0.5), None);
    let still = phil_wire::DriveReading::Differential {
        left_m: 0.0,
        right_m: 0.0,
        left_mps: 0.0,
        right_mps: 0.0,
    };
    client.feed(None, None, Some(&still));
    assert!(
        wait_for(Duration::from_secs(15), || {
            client.feed(None, None, Some(&still));
            std::thread::sleep(Duration::from_millis(10));
            client.latest_pose().is_some()
        }),
        "no pose"
    );
    let p = client.latest_pose().unwrap().pose;
    assert!(
        (p.x_m - 3.0).abs() < 1e-6 && (p.y_m - 4.0).abs() < 1e-6 && (p.yaw_rad - 0.5).abs() < 1e-6,
        "the early set_pose was lost: pose {p:?}"
    );
    let h = service_health(&client);
    assert_eq!(
        h.samples_unsynced, 0,
        "samples reached the gateway unsynced"
    );
}

fn service_health(client: &phil_rio::Client) -> phil_wire::ServiceHealth {
    let mut h = None;
    wait_for(Duration::from_secs(3), || {
        h = client.status().health;
        h.is_some()
    });
    h.expect("a health report")
}
