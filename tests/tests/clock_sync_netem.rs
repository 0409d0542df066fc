//! `phil-netem`, the impairment relay the clock-sync tests stand on: its impairments must be
//! what was asked for, the same for the same seed, and `phil-latency` must count them right.

use std::collections::BTreeMap;
use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use phil_tests::process::{ToolProcess, find_binary};
use serde_json::Value;

fn netem(upstream: SocketAddr, impairments: &[&str]) -> (ToolProcess, SocketAddr) {
    let bin = find_binary("phil-netem", "PHIL_NETEM_BIN").expect("phil-netem binary");
    let mut args: Vec<String> = [
        "--listen",
        "127.0.0.1:0",
        "--upstream",
        &upstream.to_string(),
        "--stats-every-s",
        "0",
    ]
    .map(String::from)
    .to_vec();
    args.extend(impairments.iter().map(|s| s.to_string()));
    let mut p = ToolProcess::spawn(&bin, &args, None, false).unwrap();
    let addr = p
        .wait_for_addr("relaying", Duration::from_secs(10))
        .unwrap();
    (p, addr)
}

/// A UDP echo on loopback until dropped.
struct Echo {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
}

impl Echo {
    fn start() -> Echo {
        let s = UdpSocket::bind("127.0.0.1:0").unwrap();
        s.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
        let addr = s.local_addr().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let st = Arc::clone(&stop);
        std::thread::spawn(move || {
            let mut b = [0u8; 2048];
            while !st.load(Ordering::Relaxed) {
                if let Ok((n, from)) = s.recv_from(&mut b) {
                    let _ = s.send_to(&b[..n], from);
                }
            }
        });
        Echo { addr, stop }
    }
}

impl Drop for Echo {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Sends datagrams 0..n (4-byte ids) 3 ms apart through `via`; how often each id came back,
/// and in what order.
fn numbered_round_trips(via: SocketAddr, n: u32) -> (BTreeMap<u32, u32>, Vec<u32>) {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_millis(1))).unwrap();
    let mut seen = BTreeMap::new();
    let mut order = Vec::new();
    let mut b = [0u8; 64];
    let mut recv_all = |until: Instant| {
        while Instant::now() < until {
            if let Ok(k) = s.recv(&mut b)
                && k == 4
            {
                let id = u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                *seen.entry(id).or_insert(0) += 1;
                order.push(id);
            }
        }
    };
    for id in 0..n {
        s.send_to(&id.to_le_bytes(), via).unwrap();
        recv_all(Instant::now() + Duration::from_millis(3));
    }
    // Generous: a loaded CI machine can stall the proxy for a while.
    recv_all(Instant::now() + Duration::from_millis(1000));
    (seen, order)
}

fn counts_of(line: &str, dir: &str) -> BTreeMap<String, u64> {
    // "... up: 10 in, 1 dropped, ...; down: ..."
    let part = line
        .split(&format!("{dir}: "))
        .nth(1)
        .unwrap_or_default()
        .split(';')
        .next()
        .unwrap_or_default();
    part.split(", ")
        .filter_map(|kv| {
            let (n, what) = kv.split_once(' ')?;
            Some((what.to_string(), n.parse().ok()?))
        })
        .collect()
}

#[test]
fn impairments_are_as_configured_and_the_same_for_the_same_seed() {
    let echo = Echo::start();
    // A held-back datagram goes out after the next one, or after the hold time: make that long,
    // so a stall of this machine (hundreds of ms are seen) cannot release one early and change
    // the order in which the way back draws its fates.
    let imp = [
        "--loss",
        "0.1",
        "--dup",
        "0.05",
        "--reorder",
        "0.05",
        "--reorder-hold-ms",
        "5000",
    ];
    let run = |seed: &str| {
        let mut args = imp.to_vec();
        args.extend(["--seed", seed]);
        let (mut p, via) = netem(echo.addr, &args);
        let r = numbered_round_trips(via, 1000);
        let (_, lines) = p.terminate(Duration::from_secs(5)).unwrap();
        (r, lines)
    };
    let ((a, order_a), lines) = run("7");
    let ((b, _), _) = run("7");
    let ((c, _), _) = run("8");
    assert_eq!(a, b, "same seed, same traffic: same impairments");
    assert_ne!(a, c, "another seed: other impairments");

    let back = a.len() as f64 / 1000.0;
    // 10 % loss each way.
    assert!(
        (0.76..0.86).contains(&back),
        "{back} of round trips came back"
    );
    let extra: u32 = a.values().map(|&k| k - 1).sum();
    // A 5 % duplicate chance each way: about 2 × 5 % extra copies of what survives.
    assert!((50..150).contains(&extra), "{extra} duplicates");
    let late = order_a
        .windows(2)
        .filter(|w| w[1] < w[0] && a[&w[0]] == 1 && a[&w[1]] == 1)
        .count();
    assert!(late >= 30, "{late} reorderings");
    let stopped = lines
        .iter()
        .find(|l| l.contains("stopped"))
        .expect("closing counts");
    let up = counts_of(stopped, "up");
    assert_eq!(up["in"], 1000, "{stopped}");
    assert!((70..130).contains(&up["dropped"]), "{stopped}");
}

#[test]
fn fixed_and_asymmetric_delays_are_what_was_asked_for() {
    let echo = Echo::start();
    let (_p, via) = netem(echo.addr, &["--delay-up-ms", "3", "--delay-down-ms", "1"]);
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_secs(1))).unwrap();
    let mut rtts = Vec::new();
    let mut b = [0u8; 16];
    for i in 0..50u8 {
        let t0 = Instant::now();
        s.send_to(&[i], via).unwrap();
        assert_eq!(s.recv(&mut b).unwrap(), 1);
        rtts.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    rtts.sort_by(f64::total_cmp);
    eprintln!(
        "3 ms + 1 ms through phil-netem: rtt min {:.0} µs, median {:.0} µs",
        rtts[0], rtts[25]
    );
    assert!(rtts[0] >= 4000.0, "{rtts:?}");
    // Scheduling adds a little; a loaded 2-core machine can add more, but not to the median.
    assert!(rtts[25] < 5500.0, "{rtts:?}");
}

#[test]
fn phil_latency_counts_what_the_relay_did() {
    let bin = find_binary("phil-latency", "PHIL_LATENCY_BIN").expect("phil-latency binary");
    let mut serve = ToolProcess::spawn(
        &bin,
        &["--serve", "--bind", "127.0.0.1:0"].map(String::from),
        None,
        false,
    )
    .unwrap();
    let upstream = serve
        .wait_for_addr("serving on", Duration::from_secs(10))
        .unwrap();
    let (mut relay, via) = netem(
        upstream,
        &["--dup", "0.05", "--reorder", "0.05", "--seed", "3"],
    );
    // Unpadded probes (--size 21), so every datagram through the relay is a probe or its reply.
    let args = [
        "--json", "--quiet", "--count", "1000", "--rate", "100", "--size", "21",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([via.to_string()])
    .collect::<Vec<_>>();
    let mut tool = ToolProcess::spawn(&bin, &args, None, false).unwrap();
    let (status, lines) = tool.wait(Duration::from_secs(60)).unwrap();
    assert!(status.success());
    let j: Value = serde_json::from_str(lines.last().unwrap()).unwrap();
    let (_, relay_lines) = relay.terminate(Duration::from_secs(5)).unwrap();
    let stopped = relay_lines.iter().find(|l| l.contains("stopped")).unwrap();
    let (up, down) = (counts_of(stopped, "up"), counts_of(stopped, "down"));
    eprintln!(
        "relay: {stopped}\nphil-latency: duplicates {} reordered {}",
        j["duplicates"], j["reordered"]
    );
    assert_eq!(j["samples"], 1000, "no loss configured: {j}");
    // Every copy the relay delivered back reached the tool: 1000 first replies + duplicates.
    let copies = 1000 + j["duplicates"].as_u64().unwrap();
    assert_eq!(copies, down["out"], "{stopped} / {j}");
    assert_eq!(down["in"], 1000 + up["duplicated"], "{stopped}");
    // Each held-back datagram (either way) makes its reply arrive after the next one's.
    let held = up["reordered"] + down["reordered"];
    let seen = j["reordered"].as_u64().unwrap();
    assert!(
        seen <= held && seen * 10 >= held * 7,
        "tool {seen}, relay {held}"
    );
    assert!(held > 40, "{stopped}");
}

#[test]
fn bad_arguments_are_refused_with_a_clear_reason() {
    let latency = find_binary("phil-latency", "PHIL_LATENCY_BIN").expect("phil-latency binary");
    let netem = find_binary("phil-netem", "PHIL_NETEM_BIN").expect("phil-netem binary");
    let cases: &[(&std::path::Path, &[&str], &str)] = &[
        (&latency, &[], "--team N"),
        (&latency, &["--count", "0", "127.0.0.1:9"], "--count"),
        (&latency, &["--rate", "0", "127.0.0.1:9"], "--rate"),
        (&latency, &["--size", "5000", "127.0.0.1:9"], "--size"),
        (&latency, &["--team", "30000", "127.0.0.1:9"], "1..=25599"),
        (&latency, &["no.such.host.invalid"], "cannot resolve"),
        (
            &latency,
            &["--simulate-drift-ppm", "5", "127.0.0.1:9"],
            "--serve",
        ),
        (
            &netem,
            &[
                "--listen",
                "127.0.0.1:0",
                "--upstream",
                "127.0.0.1:9",
                "--loss",
                "5",
            ],
            "0..=1",
        ),
        (
            &netem,
            &["--listen", "127.0.0.1:0", "--upstream", "nowhere"],
            "HOST:PORT",
        ),
    ];
    for (bin, args, expect) in cases {
        let out = std::process::Command::new(bin)
            .args(*args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} should fail");
        assert!(err.contains(expect), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    // Nothing listening: a report with 100 % loss, the reason, and a failing exit status.
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let out = std::process::Command::new(&latency)
        .args([
            "--count",
            "20",
            "--rate",
            "100",
            "--timeout-ms",
            "100",
            "--json",
        ])
        .arg(format!("127.0.0.1:{port}"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("port unreachable"), "{err}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let j: Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(j["loss_ratio"], 1.0);
}

#[test]
fn the_whole_pipeline_runs_through_the_relay_poses_included() {
    // Poses come from the publish process, not the gateway's port; the relay sends whatever
    // reaches a client's upstream socket back to that client.
    let service = phil_tests::start_service("netem-pipeline");
    let (_relay, via) = netem(service.addr, &["--delay-ms", "1"]);
    let client = phil_rio::Client::start(
        phil_rio::Config::for_team(u32::from(phil_tests::TEAM))
            .unwrap()
            .with_coproc(via),
    )
    .unwrap();
    // Synced is not enough on a loaded machine: fusion may still be starting.
    phil_tests::wait_until_serving(&client, 0.0);
    let before = client.status().poses_received;
    client.set_pose(phil_wire::Pose2d::new(1.0, 2.0, 0.0), None);
    phil_tests::drive_straight(&client, 0.0, 1.0, 50);
    assert!(
        phil_tests::wait_for(Duration::from_secs(3), || client.status().poses_received
            - before
            >= 40),
        "{:?}",
        client.status()
    );
    // The offset through a symmetric 1 ms + 1 ms path is still the same-host offset.
    let s = client.status();
    assert!(s.offset_us.abs() < 100, "{s:?}");
}
