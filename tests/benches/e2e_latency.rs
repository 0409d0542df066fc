//! End-to-end latency on loopback: a sensor read fed on the "robot" → the fused pose back at the
//! "robot", through the real client, gateway, fusion and publish processes. Measured side by side
//! with the same round trip done by a bare UDP echo (std sockets, blocking, one thread), so our
//! stack's overhead is a ratio. Prints figures; asserts nothing about time.
//!
//! `cargo bench -p phil-tests` (needs `cargo build --release` first for phil-coproc).

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use phil_coproc::affinity::{self, PipelineCore};
use phil_coproc::wake_latency::{self, WakeLatencyCap};
use phil_tests::*;
use phil_tools_common::stats::percentile;
use phil_wire::{DriveReading, Pose2d};

const ROUND_TRIPS: usize = 2000;
const PERIOD: Duration = Duration::from_millis(5);
/// How often the caller looks for the answer. Latency is taken from the receiving thread's own
/// arrival stamp, so this only keeps the caller from spinning: a spinning caller would take a
/// whole CPU from the processes it measures (this machine has two).
const POLL: Duration = Duration::from_micros(100);

fn main() {
    // `cargo bench` passes `--bench`; ignore arguments.
    println!(
        "end-to-end round trip on loopback, {ROUND_TRIPS} trips at {} Hz",
        1000 / PERIOD.as_millis()
    );
    // The gateway holds the CPUs out of deep idle while a robot streams; hold it for the whole
    // run so the references wake as fast as phil's processes do.
    let mut cap = WakeLatencyCap::new();
    match cap.hold() {
        Ok(()) => println!("CPUs held out of deep idle for the whole run (as the gateway does)"),
        Err(e) => println!("CPUs free to idle deeply ({}: {e})", wake_latency::DEVICE),
    }
    // First as the kernel places things (the robot's threads on any core), then with this
    // process (the "robot") on the service's pose-path core, as phil-demo runs by default. A
    // real robot is another computer; on one machine, a robot on another core turns every
    // datagram into a cross-core wake-up, which this VM makes expensive. The references get the
    // same treatment, so the ratios compare like with like.
    host_memory_probe();
    section("robot threads on any core", false);
    section("robot threads on the pose-path core", true);
    recording_section();
    host_memory_probe();
}

/// The same round trip with the service recording everything (`[record] enabled`: the record
/// process, and fusion publishing its feed) and without, back to back in this run (robot still
/// on the pose-path core): recording must not move the p50 by more than 10 %.
fn recording_section() {
    let dir = std::env::temp_dir().join(format!("phil-bench-rec-{}", std::process::id()));
    let toml = format!(
        "[record]\nenabled = true\ndirectory = \"{}\"\n",
        dir.display()
    );
    println!("-- recording (robot on the pose-path core)");
    let mut runs = Vec::new();
    for (name, extra) in [
        ("phil, not recording", ""),
        ("phil, recording", toml.as_str()),
        ("phil, not recording (again)", ""),
        ("phil, recording (again)", toml.as_str()),
    ] {
        let mut v = phil_pipeline_with(false, extra);
        let p50 = percentile(&mut v, 50.0).unwrap();
        let p99 = percentile(&mut v, 99.0).unwrap();
        println!(
            "{name:<28} p50 {p50:7.1} µs   p99 {p99:7.1} µs   (n = {})",
            v.len()
        );
        runs.push(p50);
    }
    let off = (runs[0] + runs[2]) / 2.0;
    let on = (runs[1] + runs[3]) / 2.0;
    let size: u64 = std::fs::read_dir(&dir)
        .map(|d| {
            d.flatten()
                .filter_map(|e| e.metadata().ok())
                .map(|m| m.len())
                .sum()
        })
        .unwrap_or(0);
    println!(
        "recording moves the p50 by {:+.1} % ({off:.1} → {on:.1} µs; {} KB recorded)",
        (on / off - 1.0) * 100.0,
        size / 1024
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The host's state during the run, without any phil code or socket: writes one byte per cache
/// line of 64 KB after each 5 ms asleep, walking a 4 MB buffer (each part revisited every
/// 320 ms, as a pipeline process revisits its buffers). On quiet hardware every touch takes a few
/// µs; on a busy VM host some take milliseconds, and so does any hop that touches memory then.
fn host_memory_probe() {
    const SIZE: usize = 4 << 20;
    const TOUCH: usize = 64 << 10;
    let mut buf = vec![1u8; SIZE];
    let mut us: Vec<f64> = (0..400)
        .map(|k| {
            std::thread::sleep(PERIOD);
            let off = (k * TOUCH) % SIZE;
            let t = Instant::now();
            for i in (off..off + TOUCH).step_by(64) {
                buf[i] = buf[i].wrapping_add(1);
            }
            std::hint::black_box(&buf);
            t.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    let p50 = percentile(&mut us, 50.0).unwrap();
    let p99 = percentile(&mut us, 99.0).unwrap();
    let max = percentile(&mut us, 100.0).unwrap();
    let slow = us.iter().filter(|&&t| t > 200.0).count();
    println!(
        "host memory probe (64 KB touched after 5 ms idle): p50 {p50:.1} µs   p99 {p99:.1} µs   \
         max {max:.1} µs   over 200 µs: {slow} of {}",
        us.len()
    );
}

fn section(title: &str, pinned: bool) {
    // phil first: when pinned, it pins this thread after starting its service, and the
    // references' threads then inherit that placement.
    let phil = phil_pipeline(pinned);
    let bare = bare_udp_echo();
    let chain = bare_udp_chain();
    let row = |name: &str, v: &mut Vec<f64>| {
        let p50 = percentile(v, 50.0).unwrap();
        let p99 = percentile(v, 99.0).unwrap();
        let max = percentile(v, 100.0).unwrap();
        println!(
            "{name:<28} p50 {p50:7.1} µs   p99 {p99:7.1} µs   max {max:8.1} µs   (n = {})",
            v.len()
        );
        (p50, p99)
    };
    println!("-- {title}");
    let (b50, b99) = row("bare UDP echo (reference)", &mut bare.clone());
    let (c50, c99) = row("bare UDP, phil's 4 hops", &mut chain.clone());
    let (p50, p99) = row("phil feed → pose back", &mut phil.clone());
    println!(
        "ratio phil / bare echo:      p50 {:.1}×   p99 {:.1}×",
        p50 / b50,
        p99 / b99
    );
    println!(
        "ratio phil / bare chain:     p50 {:.1}×   p99 {:.1}×",
        p50 / c50,
        p99 / c99
    );
}

fn bare_udp_echo() -> Vec<f64> {
    let addr = spawn_udp_echo();
    let client = UdpSocket::bind("127.0.0.1:0").unwrap();
    client
        .set_read_timeout(Some(Duration::from_secs(1)))
        .unwrap();
    let payload = [0x5Au8; 96];
    let mut buf = [0u8; 1500];
    let mut out = Vec::with_capacity(ROUND_TRIPS);
    for _ in 0..ROUND_TRIPS {
        let t0 = Instant::now();
        client.send_to(&payload, addr).unwrap();
        if client.recv_from(&mut buf).is_ok() {
            out.push(t0.elapsed().as_secs_f64() * 1e6);
        }
        std::thread::sleep(PERIOD);
    }
    let _ = client.send_to(&[0xFF], addr);
    out
}

/// The reference with phil's shape but none of its code: the caller sends a datagram through
/// three relay threads (standing in for gateway, fusion and publish) to a receiver thread that
/// the caller watches, as `feed` → pose back does. Four thread wake-ups per trip, like phil's
/// path; each relay blocks in `recv_from`. On a busy VM each wake-up is a chance of a multi-ms
/// stall, so this says how much of phil's tail is the machine's.
fn bare_udp_chain() -> Vec<f64> {
    use std::sync::{Arc, Mutex};

    const HOPS: usize = 3;
    let sockets: Vec<UdpSocket> = (0..=HOPS + 1)
        .map(|_| UdpSocket::bind("127.0.0.1:0").unwrap())
        .collect();
    let addrs: Vec<_> = sockets.iter().map(|s| s.local_addr().unwrap()).collect();
    let mut sockets = sockets.into_iter();
    let out_sock = sockets.next().unwrap();
    // Relays: socket i forwards to socket i + 1; the last one is the receiver's.
    for (i, sock) in sockets.by_ref().take(HOPS).enumerate() {
        let next = addrs[i + 2];
        std::thread::spawn(move || {
            let mut buf = [0u8; 1500];
            while let Ok((n, _)) = sock.recv_from(&mut buf) {
                let _ = sock.send_to(&buf[..n], next);
                if n == 1 {
                    break;
                }
            }
        });
    }
    let rx_sock = sockets.next().unwrap();
    // (seq, arrival in ns since `epoch`), written by the receiver as phil's receiver stamps
    // `received_robot_us`; the caller polls it with short sleeps, as a robot loop would.
    let epoch = Instant::now();
    let arrived = Arc::new(Mutex::new((0u64, 0u64)));
    let rx_arrived = Arc::clone(&arrived);
    let receiver = std::thread::spawn(move || {
        let mut buf = [0u8; 1500];
        while let Ok((n, _)) = rx_sock.recv_from(&mut buf) {
            let t_ns = epoch.elapsed().as_nanos() as u64;
            if n == 1 {
                break;
            }
            let seq = u64::from_le_bytes(buf[..8].try_into().unwrap());
            *rx_arrived.lock().unwrap() = (seq, t_ns);
        }
    });
    let first = addrs[1];
    let mut out = Vec::with_capacity(ROUND_TRIPS);
    for seq in 1..=ROUND_TRIPS as u64 {
        let t0_ns = epoch.elapsed().as_nanos() as u64;
        let mut payload = [0x5Au8; 96];
        payload[..8].copy_from_slice(&seq.to_le_bytes());
        let _ = out_sock.send_to(&payload, first);
        let deadline = Instant::now() + Duration::from_millis(100);
        while Instant::now() < deadline {
            let (got, t_ns) = *arrived.lock().unwrap();
            if got == seq {
                out.push(t_ns.saturating_sub(t0_ns) as f64 / 1e3);
                break;
            }
            std::thread::sleep(POLL);
        }
        std::thread::sleep(PERIOD);
    }
    // A 1-byte datagram tells each relay, then the receiver, to stop.
    let _ = out_sock.send_to(&[0xFF], first);
    let _ = receiver.join();
    out
}

fn phil_pipeline(pinned: bool) -> Vec<f64> {
    phil_pipeline_with(pinned, "")
}

/// `extra_toml`: config sections for the service (e.g. `[record]`).
fn phil_pipeline_with(pinned: bool, extra_toml: &str) -> Vec<f64> {
    let mut options = ServiceOptions::unique("bench-e2e", TEAM).expect("options");
    options.extra_toml = extra_toml.into();
    let service = CoprocService::start(&coproc_bin(), options).expect("start phil-coproc");
    if pinned {
        // After the service started with every core, before the client's threads start.
        let cores = affinity::apply(PipelineCore::Auto, affinity::Placement::PosePath)
            .expect("pin to the pose-path core");
        println!("(robot pinned to core {cores:?})");
    }
    let client = start_client(&service);
    assert!(
        wait_for(Duration::from_secs(10), || client.status().clock_synced),
        "no sync"
    );
    // The whole pipeline serves before the clock starts (fusion may still be starting when the
    // gateway syncs the client).
    wait_until_serving(&client, 0.0);
    client.set_pose(Pose2d::default(), None);
    let mut out = Vec::with_capacity(ROUND_TRIPS);
    let mut last_seq = None;
    for i in 0..ROUND_TRIPS {
        let d = i as f64 * 0.01;
        let t_us = client.now_us();
        client.feed(
            Some(t_us),
            None,
            Some(&DriveReading::Differential {
                left_m: d,
                right_m: d,
                left_mps: 2.0,
                right_mps: 2.0,
            }),
        );
        let deadline = Instant::now() + Duration::from_millis(100);
        while Instant::now() < deadline {
            if let Some(p) = client.latest_pose()
                && Some(p.seq) != last_seq
                && p.t_robot_us.abs_diff(t_us) < 2_000
            {
                last_seq = Some(p.seq);
                out.push(p.received_robot_us.saturating_sub(t_us) as f64);
                break;
            }
            std::thread::sleep(POLL);
        }
        std::thread::sleep(PERIOD);
    }
    out
}
