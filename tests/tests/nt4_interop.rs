//! NT4 against WPILib's own ntcore (PyPI `pyntcore`, `peers/nt4_peer.py`): the real
//! `phil-coproc` service publishes, a real ntcore server on loopback relays, a separate ntcore
//! client reads the pose as `wpimath.geometry.Pose2d`. Plus: the server restarted mid-stream,
//! and a dead NT server that must not slow the UDP pose path.

use std::io::{BufRead, BufReader};
use std::net::{TcpListener, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use phil_coproc::clock::monotonic_us;
use phil_tests::raw::*;
use phil_tests::service::*;
use phil_wire::{Kind, Message, PoseEstimate, TeamFilter, decode};
use serde_json::Value;

const WORKSPACE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
const START: Duration = Duration::from_secs(10);

/// `.venv/bin/python` with pyntcore and robotpy-wpimath, or `None` (skipped with a note) unless
/// `PHIL_REQUIRE_WPILIB` is set (test.sh sets it), in which case a missing peer fails the test.
fn peer_python() -> Option<PathBuf> {
    let python = Path::new(WORKSPACE).join(".venv/bin/python");
    let ok = python.exists()
        && Command::new(&python)
            .args(["-c", "import ntcore, wpimath.geometry"])
            .output()
            .is_ok_and(|o| o.status.success());
    if ok {
        return Some(python);
    }
    let msg = format!(
        "{} with pyntcore and robotpy-wpimath is missing (pip install -r peers/requirements.txt)",
        python.display()
    );
    if std::env::var_os("PHIL_REQUIRE_WPILIB").is_some() {
        panic!("{msg}");
    }
    eprintln!("note: {msg}; NT4 interop test skipped");
    None
}

fn free_tcp_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// `peers/nt4_peer.py` as a child: its JSON lines arrive on `lines`; closing stdin ends it.
struct Peer {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: mpsc::Receiver<Value>,
}

impl Peer {
    fn start(python: &Path, args: &[&str]) -> Peer {
        let mut child = Command::new(python)
            .arg(Path::new(WORKSPACE).join("peers/nt4_peer.py"))
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start nt4_peer.py");
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str::<Value>(&line)
                    && tx.send(v).is_err()
                {
                    break;
                }
            }
        });
        Peer {
            stdin: child.stdin.take(),
            child,
            lines,
        }
    }

    /// The next line whose `event` is `event`, skipping (and returning) the others.
    fn wait_event(&self, event: &str, timeout: Duration) -> (Option<Value>, Vec<Value>) {
        let end = Instant::now() + timeout;
        let mut skipped = Vec::new();
        while let Some(left) = end.checked_duration_since(Instant::now()) {
            match self.lines.recv_timeout(left) {
                Ok(v) if v["event"] == event => return (Some(v), skipped),
                Ok(v) => skipped.push(v),
                Err(_) => break,
            }
        }
        (None, skipped)
    }

    /// Closes stdin and collects everything up to the summary line.
    fn finish(&mut self) -> (Vec<Value>, Value) {
        self.stdin.take();
        let (summary, lines) = self.wait_event("summary", Duration::from_secs(15));
        let _ = self.child.wait();
        (lines, summary.expect("peer printed no summary"))
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        self.kill();
    }
}

/// The service with the deterministic estimator and `[nt]` as given.
fn service(tag: &str, nt_toml: &str) -> Service {
    Service::start_with_config(
        tag,
        &format!("[fusion]\nestimator = \"dead_reckoning\"\n\n[nt]\n{nt_toml}\n"),
    )
}

fn robot_for(svc: &Service) -> Robot {
    let mut robot = Robot::new(svc.addr, 254);
    robot
        .time_sync(START)
        .unwrap_or_else(|| panic!("no time-sync reply; stderr:\n{}", svc.stderr()));
    robot
        .wait_pipeline(0.0, START)
        .unwrap_or_else(|| panic!("pipeline not ready; stderr:\n{}", svc.stderr()));
    robot
}

/// x, y, rotation (exact: the peer sends each double's bits) and the server timestamp.
fn pose_of(v: &Value) -> (f64, f64, f64, i64) {
    let b = |i: usize| f64::from_bits(v["bits"][i].as_u64().unwrap());
    (b(0), b(1), b(2), v["server_us"].as_i64().unwrap())
}

// Long on purpose: one peer session (connect, subscribe, drive, compare every pose bit for bit,
// check the topics' properties) whose steps share the live peer process.
#[test]
fn pyntcore_client_receives_every_pose() {
    let Some(python) = peer_python() else { return };
    let port = free_tcp_port();
    let server = Peer::start(&python, &["server", "--port", &port.to_string()]);
    let (ready, _) = server.wait_event("ready", START);
    let ready = ready.expect("ntcore server did not start");
    // The truth: the server's clock minus CLOCK_MONOTONIC, measured inside the server process.
    let nt_minus_mono = ready["nt_minus_monotonic_us"].as_i64().unwrap();

    let svc = service("nt4-interop", &format!("server = \"127.0.0.1:{port}\""));
    let mut robot = robot_for(&svc);
    let mut sub = Peer::start(&python, &["subscribe", "--port", &port.to_string()]);
    sub.wait_event("connected", START)
        .0
        .expect("ntcore client did not connect");
    // Poses flow end to end (our client announced and synced, the subscription is in place).
    let flowing = (0..100).any(|i| {
        robot.wait_pipeline(0.0, START);
        let _ = i;
        sub.wait_event("pose", Duration::from_millis(100))
            .0
            .is_some()
    });
    assert!(
        flowing,
        "no pose reached the ntcore client; stderr:\n{}",
        svc.stderr()
    );

    // 200 poses driving a curve: every one must arrive, bit for bit, at its capture time.
    let t0 = monotonic_us() + 1_000_000;
    let steps = 200u64;
    let mut t_last = t0;
    for i in 0..=steps {
        t_last = t0 + i * 20_000;
        let d = 0.01 * i as f64;
        robot.send(
            Kind::Samples,
            &[
                clock_synced(),
                imu_yaw(t_last, 0.3 + 0.005 * i as f64),
                tank(t_last, d, d),
            ],
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    let (last, seen) = robot.wait_pose(Duration::from_secs(5), |p| p.stamp.t_us == t_last);
    assert!(
        last.is_some(),
        "no final pose over UDP; stderr:\n{}",
        svc.stderr()
    );
    let udp: Vec<PoseEstimate> = seen.into_iter().filter(|p| p.stamp.t_us >= t0).collect();
    assert_eq!(udp.len() as u64, steps + 1, "UDP poses");
    std::thread::sleep(Duration::from_millis(500));
    let (lines, summary) = sub.finish();

    let nt: Vec<(f64, f64, f64, i64)> = lines
        .iter()
        .filter(|v| v["event"] == "pose")
        .map(pose_of)
        .filter(|p| p.3 - nt_minus_mono >= t0 as i64 - 10_000)
        .collect();
    let raw: Vec<(f64, f64, f64, i64)> = lines
        .iter()
        .filter(|v| v["event"] == "raw_pose")
        .map(pose_of)
        .filter(|p| p.3 - nt_minus_mono >= t0 as i64 - 10_000)
        .collect();
    let rtts: Vec<i64> = lines
        .iter()
        .filter(|v| v["event"] == "rtt")
        .filter_map(|v| v["rtt_us"].as_i64())
        .collect();
    assert_eq!(
        nt.len(),
        udp.len(),
        "ntcore received {} of {} poses",
        nt.len(),
        udp.len()
    );
    assert_eq!(raw.len(), udp.len(), "raw struct values");
    let mut max_diff_us = 0i64;
    let mut max_rot_err = 0f64;
    for ((u, n), r) in udp.iter().zip(&nt).zip(&raw) {
        // The bytes on the wire are exactly the fused pose, and stamped alike.
        let bits = |x: f64, y: f64, z: f64| (x.to_bits(), y.to_bits(), z.to_bits());
        assert_eq!(
            bits(u.pose.x_m, u.pose.y_m, u.pose.yaw_rad),
            bits(r.0, r.1, r.2),
            "struct bytes differ: UDP {u:?} NT {r:?}"
        );
        assert_eq!(r.3, n.3, "raw and Pose2d stamps");
        // wpimath's Pose2d: x and y exact; Rotation2d stores cos/sin, so radians() may be an
        // ulp or two off.
        assert_eq!(
            (u.pose.x_m.to_bits(), u.pose.y_m.to_bits()),
            (n.0.to_bits(), n.1.to_bits()),
            "values differ: UDP {u:?} NT {n:?}"
        );
        max_rot_err = max_rot_err.max((u.pose.yaw_rad - n.2).abs());
        let diff = n.3 - (u.stamp.t_us as i64 + nt_minus_mono);
        max_diff_us = max_diff_us.max(diff.abs());
    }
    // Stamps 20 ms apart stay 20 ms apart on the server's clock (one offset between syncs).
    let spacing_ok = nt
        .windows(2)
        .filter(|w| (w[1].3 - w[0].3 - 20_000).abs() <= 50)
        .count();
    eprintln!(
        "nt4 interop: {} poses published, {} received, max |server_us - truth| = {max_diff_us} us, \
         max Pose2d rotation error {max_rot_err:e} rad, \
         {spacing_ok}/{} spacings exact to 50 us, best rtt reports {rtts:?}",
        udp.len(),
        nt.len(),
        nt.len() - 1
    );
    assert!(max_rot_err < 1e-12, "Rotation2d off by {max_rot_err}");
    // Timestamps are the capture times on the server's clock: the error is the time sync's,
    // bounded by half a round trip on loopback.
    assert!(max_diff_us <= 1_000, "timestamp error {max_diff_us} us");
    assert!(
        spacing_ok >= nt.len() - 5,
        "{spacing_ok} exact spacings of {}",
        nt.len() - 1
    );

    let schemas = &summary["schemas"];
    for (name, text) in [
        (
            "/.schema/struct:Pose2d",
            "Translation2d translation;Rotation2d rotation",
        ),
        ("/.schema/struct:Translation2d", "double x;double y"),
        ("/.schema/struct:Rotation2d", "double value"),
    ] {
        assert_eq!(schemas[name]["type"], "structschema", "{summary}");
        assert_eq!(schemas[name]["value"], text, "{summary}");
    }
    assert_eq!(summary["field_type"], "Field2d", "{summary}");
    assert_eq!(summary["cpus_held_awake_type"], "boolean", "{summary}");
    let robot_field: Vec<f64> = summary["field_robot"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_f64)
        .collect();
    let l = udp.last().unwrap();
    // (JSON floats: serde_json's parser may be an ulp off, hence a tolerance.)
    let want = [l.pose.x_m, l.pose.y_m, l.pose.yaw_rad.to_degrees()];
    assert_eq!(robot_field.len(), 3, "{summary}");
    for (got, want) in robot_field.iter().zip(want) {
        assert!(
            (got - want).abs() < 1e-9,
            "Field2d Robot {robot_field:?} vs {want:?}"
        );
    }
    drop(server);
}

/// Sends a drive sample every 20 ms until stopped (poses keep coming from fusion).
fn keep_driving(mut robot: Robot, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let mut d = 0.0;
        while !stop.load(Ordering::Relaxed) {
            let t = monotonic_us();
            d += 0.01;
            robot.send(Kind::Samples, &[clock_synced(), tank(t, d, d)]);
            std::thread::sleep(Duration::from_millis(20));
        }
    })
}

#[test]
fn reconnects_after_server_restart() {
    let Some(python) = peer_python() else { return };
    let port = free_tcp_port();
    let args = [
        "server",
        "--port",
        &port.to_string(),
        "--watch",
        "/phil/pose",
    ];
    let mut server = Peer::start(&python, &args);
    server.wait_event("ready", START).0.expect("server start");
    let svc = service("nt4-restart", &format!("server = \"127.0.0.1:{port}\""));
    let stop = Arc::new(AtomicBool::new(false));
    let driver = keep_driving(robot_for(&svc), stop.clone());
    assert!(
        server.wait_event("pose", START).0.is_some(),
        "no pose before the restart; stderr:\n{}",
        svc.stderr()
    );

    let mut results = Vec::new();
    for round in 0..2 {
        server.kill();
        let killed = Instant::now();
        std::thread::sleep(Duration::from_millis(300));
        server = Peer::start(&python, &args);
        server.wait_event("ready", START).0.expect("server restart");
        let up = Instant::now();
        let got = server.wait_event("pose", Duration::from_secs(10)).0;
        let flowing = Instant::now();
        assert!(
            got.is_some(),
            "round {round}: no pose after restart; stderr:\n{}",
            svc.stderr()
        );
        results.push((up.duration_since(killed), flowing.duration_since(up)));
    }
    stop.store(true, Ordering::Relaxed);
    driver.join().unwrap();
    for (i, (down, again)) in results.iter().enumerate() {
        eprintln!(
            "nt4 restart {i}: server down {:.0} ms, poses again {:.0} ms after it listened",
            down.as_secs_f64() * 1e3,
            again.as_secs_f64() * 1e3
        );
        assert!(*again < Duration::from_secs(3), "restart {i}: {again:?}");
    }
    let log = svc.stderr();
    assert!(
        log.contains("connection 3"),
        "three connections expected:\n{log}"
    );
}

/// Pose latency over UDP (send of the drive sample → its pose back) with samples at 100 Hz:
/// p50 and p99 in µs, how many of `n` came back, and how many of those took over 100 ms.
fn udp_pose_latency(svc: &Service, n: usize) -> (u64, u64, usize, usize) {
    let robot = robot_for(svc);
    let rx: UdpSocket = robot.socket.try_clone().unwrap();
    rx.set_read_timeout(Some(Duration::from_millis(5))).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let sender = {
        let mut robot = robot;
        std::thread::spawn(move || {
            let mut stamps = Vec::with_capacity(n);
            for i in 0..n {
                let t = monotonic_us();
                let d = 0.001 * i as f64;
                robot.send(Kind::Samples, &[clock_synced(), tank(t, d, d)]);
                stamps.push(t);
                std::thread::sleep(Duration::from_millis(10));
            }
            stamps
        })
    };
    let mut arrivals: Vec<(u64, u64)> = Vec::new();
    let mut buf = [0u8; 2048];
    let end = Instant::now() + Duration::from_secs(n as u64 / 100 + 5);
    while Instant::now() < end && !stop.load(Ordering::Relaxed) {
        if let Ok((len, _)) = rx.recv_from(&mut buf) {
            let now = monotonic_us();
            if let Ok(d) = decode(&buf[..len], TeamFilter::Any) {
                for m in d.messages() {
                    if let Message::Pose(p) = m {
                        arrivals.push((p.stamp.t_us, now));
                    }
                }
            }
        }
        if sender.is_finished() && arrivals.len() >= n {
            stop.store(true, Ordering::Relaxed);
        }
    }
    let stamps = sender.join().unwrap();
    let mut lat: Vec<u64> = stamps
        .iter()
        .filter_map(|t| arrivals.iter().find(|a| a.0 == *t).map(|a| a.1 - t))
        .collect();
    lat.sort_unstable();
    let pct = |q: f64| {
        lat.get(((lat.len() as f64 - 1.0) * q) as usize)
            .copied()
            .unwrap_or(u64::MAX)
    };
    // Poses later than a handshake timeout's worth would be: what a blocked client causes.
    let very_late = lat.iter().filter(|&&l| l > 100_000).count();
    (pct(0.5), pct(0.99), lat.len(), very_late)
}

#[test]
fn dead_nt_server_never_slows_udp_poses() {
    // A blackhole: the kernel accepts the TCP connection, nobody ever answers the handshake.
    let blackhole = TcpListener::bind("127.0.0.1:0").unwrap();
    let dead = blackhole.local_addr().unwrap();
    let n = 500;

    let mut off = service("nt4-off", "enabled = false");
    let (off_p50, off_p99, off_n, off_late) = udp_pose_latency(&off, n);
    off.terminate(Duration::from_secs(5));

    // Short timeouts and queue: the client is stuck in handshakes most of the time and the
    // queue overflows, which must cost the pose path nothing.
    let mut dead_svc = service(
        "nt4-dead",
        &format!("server = \"{dead}\"\nqueue_len = 8\nconnect_timeout_ms = 500"),
    );
    let (dead_p50, dead_p99, dead_n, dead_late) = udp_pose_latency(&dead_svc, n);
    dead_svc.terminate(Duration::from_secs(5));
    let log = dead_svc.stderr();
    drop(blackhole);

    eprintln!(
        "nt4 dead server: UDP pose latency NT off p50 {off_p50} us p99 {off_p99} us ({off_n}/{n}, \
         {off_late} over 100 ms); NT blackholed p50 {dead_p50} us p99 {dead_p99} us ({dead_n}/{n}, \
         {dead_late} over 100 ms)"
    );
    assert_eq!(off_n, n, "NT off: poses lost");
    assert_eq!(dead_n, n, "NT dead: poses lost");
    assert!(
        dead_p50 <= off_p50 * 2 + 1_000,
        "p50 {dead_p50} vs {off_p50}"
    );
    // Not a p99 bound: this VM's own stalls move p99 by milliseconds from run to run. A client
    // that blocked the pose path would hold it for its 500 ms handshake timeouts, over and over:
    // dozens of poses 100 ms late, and a higher median.
    assert!(
        dead_late <= off_late + 5,
        "{dead_late} poses over 100 ms late (NT off: {off_late}); p99 {dead_p99} vs {off_p99}"
    );
    // The client really was stuck: handshakes timed out and updates overflowed the queue.
    assert!(
        log.contains(&format!("nt: cannot connect to {dead}")),
        "{log}"
    );
    let dropped: u64 = log
        .lines()
        .find_map(|l| {
            let (_, rest) = l.split_once("nt: ")?;
            let (_, rest) = rest.split_once("connections to ")?;
            let (_, rest) = rest.split_once(", ")?;
            rest.split_whitespace().next()?.parse().ok()
        })
        .unwrap_or_else(|| panic!("no NT summary line:\n{log}"));
    assert!(dropped > 0, "{log}");
}
