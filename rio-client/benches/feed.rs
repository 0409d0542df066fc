//! Cost of `Client::feed`, against the floor of what it does.
//!
//! `cargo bench -p phil-rio` runs it. Sections:
//! 1. primitives: the clock read, and a bare non-blocking `sendto` of a feed-sized datagram to
//!    loopback (what the sender thread does per datagram, and what `feed` avoids doing);
//! 2. feed in a tight loop (~200k calls), without and with a co-processor draining the socket;
//! 3. feed from periodic loops (1 kHz, 250 Hz, 50 Hz) against a co-processor echoing poses:
//!    feed cost, the sender thread's CPU use and wake-ups, and feed→pose-back latency over
//!    loopback;
//! 4. the same 250 Hz loop with and without a team key, side by side: `feed` itself does no
//!    cryptography (the sender thread seals each datagram, the receiver verifies each pose), so
//!    the key's cost shows in the sender's CPU and the round trip, not in the call.

#[path = "../tests/common/mod.rs"]
mod common;

use std::hint::black_box;
use std::time::{Duration, Instant};

use common::*;
use phil_rio::{Client, ImuReading, monotonic_us};
use phil_wire::TeamKey;

struct Summary {
    p50: u64,
    p99: u64,
    p999: u64,
    max: u64,
}

fn summarize(v: &mut [u64]) -> Summary {
    v.sort_unstable();
    let at = |q: f64| v[((v.len() - 1) as f64 * q) as usize];
    Summary {
        p50: at(0.5),
        p99: at(0.99),
        p999: at(0.999),
        max: *v.last().unwrap_or(&0),
    }
}

fn print(label: &str, unit: &str, v: &mut [u64]) {
    let n = v.len();
    let s = summarize(v);
    println!(
        "{label:<44} n={n:<7} p50={:>6}{unit} p99={:>6}{unit} p99.9={:>6}{unit} max={:>8}{unit}",
        s.p50, s.p99, s.p999, s.max
    );
}

fn imu() -> ImuReading {
    ImuReading {
        yaw_rad: Some(0.25),
        rate_rad_s: Some([0.0, 0.0, 0.5]),
        accel_m_s2: Some([0.1, 0.0, 9.81]),
        temperature_c: None,
    }
}

/// Times one call in ns.
fn time_ns(f: impl FnOnce()) -> u64 {
    let t = Instant::now();
    f();
    t.elapsed().as_nanos() as u64
}

fn primitives() {
    let mut v: Vec<u64> = (0..100_000).map(|_| time_ns(|| {})).collect();
    print("timer overhead (empty)", "ns", &mut v);
    let mut v: Vec<u64> = (0..100_000)
        .map(|_| {
            time_ns(|| {
                black_box(monotonic_us());
            })
        })
        .collect();
    print("monotonic_us()", "ns", &mut v);

    // What `feed` would cost if it sent itself: one non-blocking sendto of a datagram its size.
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let tx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let to = rx.local_addr().unwrap();
    let drain = {
        let rx = rx.try_clone().unwrap();
        rx.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        std::thread::spawn(move || {
            let mut buf = [0u8; 2048];
            while rx.recv_from(&mut buf).is_ok() {}
        })
    };
    let payload = [0x5Au8; 160];
    let sock = socket2::SockRef::from(&tx);
    let mut v: Vec<u64> = (0..20_000)
        .map(|_| {
            time_ns(|| {
                let _ =
                    black_box(sock.send_to_with_flags(&payload, &to.into(), libc::MSG_DONTWAIT));
            })
        })
        .collect();
    print("bare sendto(MSG_DONTWAIT), 160 B, loopback", "ns", &mut v);
    drop(rx);
    let _ = drain.join();
}

fn tight(label: &str, client: &Client, n: usize) {
    let imu = imu();
    for i in 0..10_000 {
        client.feed(None, Some(&imu), Some(&drive(i as f64)));
    }
    let mut v = Vec::with_capacity(n);
    for i in 0..n {
        let d = drive(i as f64);
        v.push(time_ns(|| {
            black_box(client.feed(None, Some(&imu), Some(&d)));
        }));
    }
    print(label, "ns", &mut v);
    let st = client.status();
    println!(
        "{:<44} queued={} dropped={} datagrams={}",
        "", st.samples_queued, st.samples_dropped, st.datagrams_sent
    );
}

/// (exec ns, voluntary context switches) of the named thread of this process.
fn thread_cpu(name: &str) -> Option<(u64, u64)> {
    for e in std::fs::read_dir("/proc/self/task").ok()? {
        let dir = e.ok()?.path();
        let comm = std::fs::read_to_string(dir.join("comm")).ok()?;
        if comm.trim() != name {
            continue;
        }
        let sched = std::fs::read_to_string(dir.join("schedstat")).ok()?;
        let exec_ns = sched.split_whitespace().next()?.parse().ok()?;
        let status = std::fs::read_to_string(dir.join("status")).ok()?;
        let vol = status
            .lines()
            .find_map(|l| l.strip_prefix("voluntary_ctxt_switches:"))?
            .trim()
            .parse()
            .ok()?;
        return Some((exec_ns, vol));
    }
    None
}

fn periodic(client: &Client, hz: u64, seconds: f64) {
    let period = Duration::from_nanos(1_000_000_000 / hz);
    let n = (hz as f64 * seconds) as usize;
    let imu = imu();
    let mut feed_ns = Vec::with_capacity(n);
    let mut latency_us = Vec::with_capacity(n);
    let mut pending: Option<(f64, u64)> = None; // (id, feed time)
    let cpu0 = thread_cpu("phil-rio-send");
    let start = Instant::now();
    let mut next = start;
    for i in 0..n {
        next += period;
        // Like a robot loop: read the pose the previous iteration's sample produced (waiting
        // for it if this iteration runs early, e.g. catching up after a preemption)...
        if let Some((id, t)) = pending.take() {
            let deadline = Instant::now() + Duration::from_millis(20);
            loop {
                match client.latest_pose() {
                    Some(p) if p.pose.x_m == id => {
                        latency_us.push(p.received_robot_us.saturating_sub(t));
                        break;
                    }
                    _ if Instant::now() > deadline => break,
                    _ => std::thread::sleep(Duration::from_micros(50)),
                }
            }
        }
        // ...then feed this iteration's reads.
        let id = (1_000_000 * hz + i as u64) as f64;
        let t = monotonic_us();
        let d = drive(id);
        feed_ns.push(time_ns(|| {
            black_box(client.feed(Some(t), Some(&imu), Some(&d)));
        }));
        pending = Some((id, t));
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
    }
    let elapsed = start.elapsed().as_secs_f64();
    print(&format!("feed @ {hz} Hz loop"), "ns", &mut feed_ns);
    let got = latency_us.len();
    print(
        &format!("  feed→pose back @ {hz} Hz (loopback)"),
        "µs",
        &mut latency_us,
    );
    if let (Some((e0, v0)), Some((e1, v1))) = (cpu0, thread_cpu("phil-rio-send")) {
        println!(
            "  sender thread CPU {:.2}% of a core, {:.0} wake-ups/s; poses back {got}/{n}",
            (e1 - e0) as f64 / (elapsed * 1e9) * 100.0,
            (v1 - v0) as f64 / elapsed,
        );
    }
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --benches` runs us too: keep that quick.
    let quick = !std::env::args().any(|a| a == "--bench");
    let n = if quick { 2_000 } else { 200_000 };
    let scale = if quick { 0.05 } else { 1.0 };

    println!("== primitives");
    primitives();

    println!("== feed (imu + drive), tight loop");
    {
        let client = Client::start(config(dead_port())).unwrap();
        tight("no co-processor (dead port)", &client, n);
    }
    {
        let resp = Responder::start(Options {
            echo_poses: false,
            ..Options::default()
        });
        let client = Client::start(config(resp.addr)).unwrap();
        wait_until(Duration::from_secs(2), || client.status().clock_synced);
        tight("co-processor listening (draining)", &client, n);
        let st = client.status();
        println!(
            "{:<44} synced={} offset={} µs rtt={:?} µs",
            "", st.clock_synced, st.offset_us, st.rtt_us
        );
    }

    println!("== feed from a periodic loop, co-processor echoing poses");
    let resp = Responder::start(Options::default());
    let client = Client::start(config(resp.addr)).unwrap();
    wait_until(Duration::from_secs(2), || client.status().clock_synced);
    periodic(&client, 1_000, 3.0 * scale);
    periodic(&client, 250, 4.0 * scale);
    periodic(&client, 50, 6.0 * scale);
    let st = client.status();
    println!(
        "status: synced={} offset={} µs ±{} rtt={:?} µs sent={} poses={} lost={} dropped={}",
        st.clock_synced,
        st.offset_us,
        st.offset_uncertainty_us,
        st.rtt_us,
        st.datagrams_sent,
        st.poses_received,
        st.poses_lost,
        st.samples_dropped
    );
    if let Some((ns, _)) = thread_cpu("phil-rio-send") {
        println!("sender thread total CPU {:.1} ms", ns as f64 / 1e6);
    }
    // One client at a time from here: the sender thread is found by name.
    drop(client);
    println!("== team key: the same 250 Hz loop, plain then keyed");
    for key in [None, Some(TeamKey::from_passphrase("bench passphrase"))] {
        let keyed = key.is_some();
        let resp = Responder::start(Options {
            key: key.clone(),
            ..Options::default()
        });
        let mut cfg = config(resp.addr);
        if keyed {
            cfg = cfg.with_team_key("bench passphrase");
        }
        let c = Client::start(cfg).unwrap();
        wait_until(Duration::from_secs(2), || c.status().clock_synced);
        println!("  {}", if keyed { "keyed" } else { "plain" });
        periodic(&c, 250, 4.0 * scale);
    }
}
