//! The service's own behaviour, end to end: the real supervisor binary, its three children, real
//! UDP and real iceoryx2, driven by a robot that speaks raw datagrams ([`phil_tests::raw`]), so
//! every seq, stamp and counter is exact. What the robot's client sees of the same pipeline
//! (restarts, two instances, set_pose) is in `pipeline.rs`.

use std::f64::consts::PI;
use std::time::Duration;

use phil_coproc::clock::monotonic_us;
use phil_tests::process::*;
use phil_tests::raw::*;
use phil_tests::service::*;
use phil_tests::wait::wait_for_some;
use phil_wire::{Clock, Kind, Message, Pose2d, Reject, SetPose, Stamp, pose_flags};

const START: Duration = Duration::from_secs(10);

fn started(tag: &str) -> (Service, Robot) {
    let mut svc = Service::start(&unique_instance(tag), free_udp_port().unwrap());
    svc.wait_children();
    let mut robot = Robot::new(svc.addr, 254);
    robot
        .time_sync(START)
        .unwrap_or_else(|| panic!("no time-sync reply; stderr:\n{}", svc.stderr()));
    ready(&svc, &mut robot);
    (svc, robot)
}

/// Waits until a pose makes the full round trip (wheel distance 0, no motion).
fn ready(svc: &Service, robot: &mut Robot) {
    robot
        .wait_pipeline(0.0, START)
        .unwrap_or_else(|| panic!("pipeline not ready; stderr:\n{}", svc.stderr()));
}

#[test]
fn time_sync_reply_is_sane() {
    let (svc, mut robot) = started("sync");
    let (header, reply, t1, t4) = robot.time_sync(START).unwrap();
    assert_eq!(header.kind, Kind::TimeSyncReply);
    assert_eq!(header.team, 254);
    assert_eq!(reply.t1_robot_us, t1);
    // Same machine, same CLOCK_MONOTONIC: t1 ≤ t2 ≤ t3 ≤ t4.
    assert!(t1 <= reply.t2_coproc_us, "{t1} {reply:?}");
    assert!(reply.t2_coproc_us <= reply.t3_coproc_us, "{reply:?}");
    assert!(reply.t3_coproc_us <= t4, "{reply:?} {t4}");
    assert!(
        reply.t3_coproc_us - reply.t2_coproc_us < 10_000,
        "{reply:?}"
    );
    assert_ne!(reply.server_session, 0);
    // The session stays the same within one gateway run.
    let (h2, r2, ..) = robot.time_sync(START).unwrap();
    assert_eq!(r2.server_session, reply.server_session);
    assert_eq!(h2.session_id, header.session_id);
    assert!(h2.seq > header.seq);
    let complaints = iceoryx2_complaints(&svc.stderr()).len();
    assert_eq!(complaints, 0, "stderr:\n{}", svc.stderr());
}

/// The wire view of the pipeline: one pose per drive sample, seq and stamps exact, a SetPose at
/// its stamp. (`pipeline.rs` checks the same flow as the client sees it.)
#[test]
fn dead_reckoned_poses_come_back() {
    let (svc, mut robot) = started("pose");
    let t0 = monotonic_us();
    let t_last = drive_straight(&mut robot, t0, 1.0, 50, 0.4);
    let (last, seen) = robot.wait_pose(Duration::from_secs(5), |p| p.stamp.t_us == t_last);
    let last = last.unwrap_or_else(|| panic!("no final pose; got {seen:?}\n{}", svc.stderr()));
    assert_eq!(last.stamp.clock, Clock::Coproc);
    assert!((last.pose.x_m - 1.0).abs() < 1e-9, "{last:?}");
    assert!(
        last.pose.y_m.abs() < 1e-9 && last.pose.yaw_rad.abs() < 1e-9,
        "{last:?}"
    );
    // Stamps run ahead of real time here (sent faster than 50 Hz); publication is after sending.
    assert!(last.published_coproc_us >= t0);
    // One pose per drive sample, seq +1 each, stamps in order.
    assert_eq!(seen.len(), 51, "{seen:?}");
    for w in seen.windows(2) {
        assert_eq!(w[1].seq, w[0].seq + 1);
        assert_eq!(w[1].stamp.t_us, w[0].stamp.t_us + 20_000);
    }

    // Reset to (1, 2) facing +y; the gyro still reads 0.4 there, so heading stays +y while the
    // wheels go another half metre.
    let t1 = t_last + 20_000;
    robot.send(
        Kind::Samples,
        &[
            clock_synced(),
            imu_yaw(t1, 0.4),
            Message::SetPose(SetPose {
                stamp: Stamp::robot(t1),
                pose: Pose2d::new(1.0, 2.0, PI / 2.0),
            }),
            // Standing still at the reset's stamp.
            tank(t1, 1.0, 1.0),
        ],
    );
    let mut t = t1;
    for i in 1..=10u64 {
        t = t1 + i * 20_000;
        let d = 1.0 + 0.05 * i as f64;
        robot.send(
            Kind::Samples,
            &[clock_synced(), imu_yaw(t, 0.4), tank(t, d, d)],
        );
    }
    let (p, seen) = robot.wait_pose(Duration::from_secs(5), |p| p.stamp.t_us == t);
    let p = p.unwrap_or_else(|| panic!("no pose after reset; got {seen:?}"));
    assert!((p.pose.x_m - 1.0).abs() < 1e-9, "{p:?}");
    assert!((p.pose.y_m - 2.5).abs() < 1e-9, "{p:?}");
    assert!((p.pose.yaw_rad - PI / 2.0).abs() < 1e-9, "{p:?}");
    assert_eq!(p.flags & pose_flags::RESET, 0);
}

#[test]
fn unsynced_and_malformed_input_is_counted_not_fatal() {
    let (_svc, mut robot) = started("junk");
    // Garbage of every kind.
    robot.send_raw(b"");
    robot.send_raw(b"hello");
    robot.send_raw(&[0u8; 1500]);
    robot.send_raw(&[b'P'; 64]);
    for seed in 0..200u32 {
        let n = (seed as usize * 7) % 300 + 1;
        let bytes: Vec<u8> = (0..n).map(|i| (i as u32 * 31 + seed * 17) as u8).collect();
        robot.send_raw(&bytes);
    }
    let mut corrupt = [0u8; phil_wire::MAX_DATAGRAM_BYTES];
    let good = phil_wire::encode_one(&mut corrupt, 254, 1, 1, &clock_synced())
        .unwrap()
        .to_vec();
    let mut bad_crc = good.clone();
    bad_crc[15] ^= 0x55;
    robot.send_raw(&bad_crc);
    let mut bad_version = good.clone();
    bad_version[2] = 99;
    robot.send_raw(&bad_version);
    // A valid datagram of a kind the gateway never receives.
    robot.send(
        Kind::Pose,
        &[Message::Pose(phil_wire::PoseEstimate::default())],
    );
    // Samples while the client says its clock is not synced are dropped.
    let t = monotonic_us();
    let unsynced = Message::Clock(phil_wire::ClockReport {
        synced: false,
        ..Default::default()
    });
    robot.send(Kind::Samples, &[unsynced, tank(t, 0.0, 0.0)]);
    // NaN samples are dropped, the valid rest of the datagram still counts.
    robot.send(
        Kind::Samples,
        &[
            clock_synced(),
            tank(t + 1, f64::NAN, 0.0),
            tank(t + 2, 0.0, 0.0),
        ],
    );

    // Still alive: time sync answers and poses flow.
    assert!(robot.time_sync(START).is_some());
    let t0 = monotonic_us();
    let t_last = drive_straight(&mut robot, t0, 0.5, 10, 0.0);
    let (p, _) = robot.wait_pose(Duration::from_secs(5), |p| p.stamp.t_us == t_last);
    assert!((p.unwrap().pose.x_m - 0.5).abs() < 1e-9);

    // And health (1 Hz) tells what happened.
    let h = robot
        .wait_health(Duration::from_secs(3), |h| h.samples_rejected >= 1)
        .expect("health with counts");
    assert!(h.rejected[Reject::Truncated as usize] >= 2, "{h:?}");
    assert!(h.rejected[Reject::Oversized as usize] >= 1, "{h:?}");
    assert!(h.rejected[Reject::BadCrc as usize] >= 1, "{h:?}");
    assert!(h.rejected[Reject::BadVersion as usize] >= 1, "{h:?}");
    assert!(h.rejected[Reject::UnknownKind as usize] >= 1, "{h:?}");
    assert!(
        h.rejected.iter().map(|&r| r as u64).sum::<u64>() >= 206,
        "{h:?}"
    );
    assert_eq!(h.samples_unsynced, 1, "{h:?}");
    assert_eq!(h.samples_rejected, 1, "{h:?}");
    assert!(h.samples_in >= 14, "{h:?}");
    assert_eq!(h.flags & phil_wire::health_flags::CLIENT_CLOCK_SYNCED, 1);
    assert_eq!(h.stamp.clock, Clock::Coproc);
}

#[test]
fn sigterm_stops_all_children_and_the_instance_starts_again() {
    let instance = unique_instance("term");
    let port = free_udp_port().unwrap();
    let mut svc = Service::start(&instance, port);
    let kids = svc.wait_children();
    let mut robot = Robot::new(svc.addr, 0);
    assert!(robot.time_sync(START).is_some());
    ready(&svc, &mut robot);
    let status = svc
        .terminate(Duration::from_secs(10))
        .expect("supervisor exits");
    assert!(status.success(), "{status:?}\n{}", svc.stderr());
    for (pid, role) in &kids {
        assert!(!alive(*pid), "{role} ({pid}) still alive");
    }
    let stderr = svc.stderr();
    for role in ["gateway", "fusion", "publish"] {
        assert!(stderr.contains(&format!("{role}[")), "{stderr}");
    }
    assert!(stderr.contains("stopped"), "{stderr}");
    drop(svc);

    // Same instance, same port, right away.
    let (svc2, mut robot2) = {
        let mut s = Service::start(&instance, port);
        s.wait_children();
        let r = Robot::new(s.addr, 0);
        (s, r)
    };
    assert!(robot2.time_sync(START).is_some(), "{}", svc2.stderr());
    ready(&svc2, &mut robot2);
    let t_last = drive_straight(&mut robot2, monotonic_us(), 0.3, 5, 0.0);
    let (p, _) = robot2.wait_pose(Duration::from_secs(5), |p| p.stamp.t_us == t_last);
    assert!((p.expect("pose").pose.x_m - 0.3).abs() < 1e-9);
    assert!(
        iceoryx2_complaints(&svc2.stderr()).is_empty(),
        "{}",
        svc2.stderr()
    );
}

#[test]
fn sigkilled_instance_leaves_nothing_that_breaks_the_next_start() {
    let instance = unique_instance("kill");
    let port = free_udp_port().unwrap();
    let (mut svc, mut robot) = {
        let mut s = Service::start(&instance, port);
        s.wait_children();
        let r = Robot::new(s.addr, 0);
        (s, r)
    };
    assert!(robot.time_sync(START).is_some());
    ready(&svc, &mut robot);
    // Leave samples and poses in flight, then kill everything at once.
    drive_straight(&mut robot, monotonic_us(), 0.2, 5, 0.0);
    svc.kill_everything_hard();
    drop(svc);

    let mut svc2 = Service::start(&instance, port);
    svc2.wait_children();
    let mut robot2 = Robot::new(svc2.addr, 0);
    assert!(robot2.time_sync(START).is_some(), "{}", svc2.stderr());
    ready(&svc2, &mut robot2);
    let t_last = drive_straight(&mut robot2, monotonic_us(), 0.4, 5, 0.0);
    let (p, _) = robot2.wait_pose(Duration::from_secs(5), |p| p.stamp.t_us == t_last);
    let p = p.unwrap_or_else(|| panic!("no pose after stale start:\n{}", svc2.stderr()));
    assert!((p.pose.x_m - 0.4).abs() < 1e-9);
}

#[test]
fn idle_service_uses_almost_no_cpu() {
    let (mut svc, _robot) = started("idle");
    let mut pids: Vec<u32> = svc.wait_children().into_iter().map(|(p, _)| p).collect();
    pids.push(svc.pid);
    // Let start-up work settle first.
    std::thread::sleep(Duration::from_millis(500));
    let before: u64 = pids.iter().map(|&p| cpu_ticks(p)).sum();
    let t0 = std::time::Instant::now();
    std::thread::sleep(Duration::from_secs(2));
    let after: u64 = pids.iter().map(|&p| cpu_ticks(p)).sum();
    let secs = t0.elapsed().as_secs_f64();
    let percent = (after - before) as f64 / clock_ticks_per_s() as f64 / secs * 100.0;
    eprintln!("idle CPU of supervisor + 3 children: {percent:.2}% of one core over {secs:.1} s");
    assert!(percent < 5.0, "idle CPU {percent:.2}%");
}

#[test]
fn team_filter_rejects_other_teams() {
    let mut svc = Service::start_with(
        &unique_instance("team"),
        free_udp_port().unwrap(),
        &["--team", "254"],
    );
    svc.wait_children();
    let mut ours = Robot::new(svc.addr, 254);
    assert!(ours.time_sync(START).is_some());
    let mut other = Robot::new(svc.addr, 1678);
    assert!(other.time_sync(Duration::from_millis(800)).is_none());
    let h = ours
        .wait_health(Duration::from_secs(3), |h| {
            h.rejected[Reject::WrongTeam as usize] > 0
        })
        .expect("health");
    assert!(h.rejected[Reject::WrongTeam as usize] >= 3);
}

#[test]
fn children_do_not_outlive_a_killed_supervisor() {
    let mut svc = Service::start(&unique_instance("orphan"), free_udp_port().unwrap());
    let kids = svc.wait_children();
    // Each child says so once it has its signal handling in place; killed before that, it would
    // die of the parent-death signal without a word, which is not what this test is about.
    assert!(
        wait_for_some(Duration::from_secs(10), || {
            let log = svc.stderr();
            ["gateway[", "fusion[", "publish["]
                .iter()
                .all(|r| log.contains(r))
                .then_some(())
        })
        .is_some(),
        "children never logged; stderr:\n{}",
        svc.stderr()
    );
    kill(svc.pid, libc::SIGKILL);
    for (pid, role) in &kids {
        assert!(
            wait_for_some(Duration::from_secs(5), || (!alive(*pid)).then_some(())).is_some(),
            "{role} ({pid}) outlived its supervisor"
        );
    }
    let stderr = svc.stderr();
    for role in ["gateway", "fusion", "publish"] {
        assert!(
            stderr.contains(&format!("{role}[")) && stderr.contains("stopping"),
            "{stderr}"
        );
    }
}

#[test]
fn cpus_are_held_awake_only_while_the_robot_streams() {
    use phil_coproc::wake_latency::{self, WakeLatencyCap};
    use phil_wire::health_flags::CPUS_HELD_AWAKE;
    let svc = Service::start_with_config(
        "awake",
        "[gateway]\nhealth_period_ms = 200\n[fusion]\nestimator = \"dead_reckoning\"\n",
    );
    let mut robot = Robot::new(svc.addr, 254);
    robot.time_sync(START).expect("time sync");
    // Whether this test may hold the cap itself (root) tells whether the gateway may.
    let may_hold = WakeLatencyCap::new().hold().is_ok();

    // Streaming: a sample every 20 ms, and a look at each health report.
    let t0 = monotonic_us();
    let mut held = None;
    for i in 0..100u64 {
        let t = t0 + i * 20_000;
        robot.send(Kind::Samples, &[clock_synced(), tank(t, 0.0, 0.0)]);
        for (_, m) in robot.receive(Duration::from_millis(20)) {
            if let Message::Health(h) = m
                && h.samples_in > 0
            {
                held = Some(h.flags & CPUS_HELD_AWAKE != 0);
                if held == Some(true) {
                    // Ours is 0, so nothing on the machine can make the cap higher.
                    assert_eq!(wake_latency::current_cap_us().unwrap(), 0);
                }
            }
        }
        if held.is_some() && i >= 30 {
            break;
        }
    }
    assert_eq!(held, Some(may_hold), "stderr:\n{}", svc.stderr());
    if !may_hold {
        assert!(svc.stderr().contains("cannot keep CPUs out of deep idle"));
        return;
    }

    // The robot goes quiet: within a couple of periods the gateway lets go.
    let quiet = robot.wait_health(Duration::from_secs(3), |h| h.flags & CPUS_HELD_AWAKE == 0);
    assert!(quiet.is_some(), "stderr:\n{}", svc.stderr());
    assert!(svc.stderr().contains("robot quiet"), "{}", svc.stderr());
    // And holds again when it streams again.
    let t1 = monotonic_us();
    drive_straight(&mut robot, t1, 0.1, 20, 0.0);
    let again = robot.wait_health(Duration::from_secs(3), |h| h.flags & CPUS_HELD_AWAKE != 0);
    assert!(again.is_some(), "stderr:\n{}", svc.stderr());
}

/// Every thread of a process: (tid, cores it may run on, nice).
fn threads_of(pid: u32) -> Vec<(u32, String, i32)> {
    let Ok(rd) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return Vec::new();
    };
    rd.filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
        .filter_map(|tid| {
            let status = std::fs::read_to_string(format!("/proc/{pid}/task/{tid}/status")).ok()?;
            let cores = status
                .lines()
                .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))?
                .trim()
                .to_string();
            let stat = std::fs::read_to_string(format!("/proc/{pid}/task/{tid}/stat")).ok()?;
            // Fields after the command's closing parenthesis; nice is the 19th field overall.
            let after = &stat[stat.rfind(')')? + 2..];
            let nice = after.split_whitespace().nth(16)?.parse().ok()?;
            Some((tid, cores, nice))
        })
        .collect()
}

/// On a controller that also runs robot code: `[supervisor] cores` leaves the robot's core to it.
/// No thread of any process (the camera's detection threads included) may run there, and all run
/// at the configured nice or below it.
#[test]
fn the_service_stays_off_the_robot_core_at_its_nice() {
    let allowed = phil_coproc::affinity::allowed_cores();
    if allowed.len() < 2 {
        println!(
            "skipped: this machine lets the test use {allowed:?}, one core; nothing to leave free"
        );
        return;
    }
    let robot_core = allowed[0];
    let service_cores: Vec<usize> = allowed[1..].to_vec();
    let toml = format!(
        "[fusion]\nestimator = \"dead_reckoning\"\n\n[supervisor]\ncores = {service_cores:?}\nnice = 5\n\n\
         [[camera]]\nsource = \"synthetic\"\nfps = 10.0\n[camera.synthetic]\nfixed_robot_pose = [1.0, 4.2, 0.0]\n"
    );
    let mut svc = Service::start_config("cores", &toml);
    let kids = svc.wait_n_children(4);
    // Let the camera start its detection threads.
    std::thread::sleep(Duration::from_millis(1500));
    let expected_cores: Vec<String> = service_cores.iter().map(|c| c.to_string()).collect();
    let mut checked = 0;
    for (pid, role) in std::iter::once((svc.pid, "supervisor".to_string())).chain(kids) {
        let threads = threads_of(pid);
        assert!(!threads.is_empty(), "{role}: no threads found");
        for (tid, cores, nice) in threads {
            let list = expand(&cores);
            assert!(
                !list.contains(&robot_core),
                "{role} thread {tid} may run on the robot's core {robot_core} (cores {cores})"
            );
            assert!(
                list.iter().all(|c| expected_cores.contains(&c.to_string())),
                "{role} thread {tid} on {cores}, outside {service_cores:?}"
            );
            let least = if role == "camera" { 15 } else { 5 };
            assert!(
                nice >= least,
                "{role} thread {tid} at nice {nice}, expected ≥ {least}"
            );
            checked += 1;
        }
    }
    eprintln!("{checked} threads checked: none on core {robot_core}, all at nice ≥ 5");
    assert!(
        svc.stderr().contains("service confined to cores"),
        "{}",
        svc.stderr()
    );
}

/// "0-2,5" → [0, 1, 2, 5].
fn expand(list: &str) -> Vec<usize> {
    list.split(',')
        .filter(|p| !p.is_empty())
        .flat_map(|part| match part.split_once('-') {
            Some((a, b)) => (a.parse().unwrap()..=b.parse().unwrap()).collect::<Vec<usize>>(),
            None => vec![part.parse().unwrap()],
        })
        .collect()
}

/// The supervisor and its children share one stderr; each line must come out whole, from one
/// process (they used to interleave mid-line at every start). iceoryx2's own messages too: its
/// default logger wrote a multi-line warning in pieces; the last round turns its debug messages
/// on, so they are sure to be there.
#[test]
fn log_lines_from_every_process_come_out_whole() {
    let mut lines = 0;
    let mut iceoryx2_lines = 0;
    for round in 0..3 {
        let env: &[(&str, &str)] = if round == 2 {
            &[("IOX2_LOG_LEVEL", "Debug")]
        } else {
            &[]
        };
        let mut svc = Service::start_with_env(
            &unique_instance(&format!("log{round}")),
            free_udp_port().unwrap(),
            &[],
            env,
        );
        svc.wait_children();
        svc.terminate(Duration::from_secs(5));
        for line in svc.stderr().lines() {
            lines += 1;
            assert!(
                line.starts_with("phil-coproc[") && line.matches("phil-coproc[").count() == 1,
                "mixed or unprefixed line: {line:?}\nwhole log:\n{}",
                svc.stderr()
            );
            iceoryx2_lines += usize::from(line.contains(": iceoryx2 "));
        }
    }
    assert!(lines > 10, "only {lines} log lines");
    assert!(
        iceoryx2_lines > 0,
        "no iceoryx2 message came out at debug level"
    );
}
