//! Cost of `Client::feed`, and what the wake-up strategy costs and buys.
//!
//! `cargo bench -p phil-rio` runs it. Sections:
//! 1. primitives: the clock read, and `Thread::unpark` of a parked thread (the syscall that
//!    `feed` avoids);
//! 2. feed in a tight loop (~200k calls), without and with a co-processor draining the socket;
//! 3. feed from periodic loops (1 kHz, 250 Hz, 50 Hz) against a co-processor echoing poses:
//!    feed cost, how often feed had to wake the sender, the sender's CPU use and wake-ups, and
//!    feed→pose-back latency over loopback.

#[path = "../tests/common/mod.rs"]
mod common;

use std::hint::black_box;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use common::*;
use phil_rio::{Client, ImuReading, monotonic_us};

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

    // unpark of a thread that is really parked: it counts its wake-ups, we wait for each.
    let wakes = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let t = {
        let (wakes, stop) = (wakes.clone(), stop.clone());
        std::thread::spawn(move || {
            while !stop.load(Ordering::Acquire) {
                std::thread::park();
                wakes.fetch_add(1, Ordering::Release);
            }
        })
    };
    let th = t.thread().clone();
    let mut v = Vec::with_capacity(2_000);
    for i in 0..2_000 {
        std::thread::sleep(Duration::from_micros(200)); // surely inside futex_wait by now
        v.push(time_ns(|| th.unpark()));
        while wakes.load(Ordering::Acquire) <= i {
            std::hint::spin_loop();
        }
    }
    stop.store(true, Ordering::Release);
    th.unpark();
    let _ = t.join();
    print("Thread::unpark of a parked thread", "ns", &mut v);
}

/// The machine's floor for the polling design: a bare thread polling an atomic every 200 µs
/// (`park_timeout`), fed from a 250 Hz loop. Pickup delays beyond this are ours.
fn poller_floor(seconds: f64) {
    let slot = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let h = {
        let (slot, stop) = (slot.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut d = Vec::new();
            while !stop.load(Ordering::Acquire) {
                let t = slot.swap(0, Ordering::AcqRel);
                if t != 0 {
                    d.push(monotonic_us() - t);
                }
                std::thread::park_timeout(Duration::from_micros(200));
            }
            d
        })
    };
    let start = Instant::now();
    let mut next = start;
    while start.elapsed().as_secs_f64() < seconds {
        next += Duration::from_millis(4);
        slot.store(monotonic_us(), Ordering::Release);
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
    }
    stop.store(true, Ordering::Release);
    let mut d = h.join().unwrap_or_default();
    print("bare 200 µs poller pickup @ 250 Hz (floor)", "µs", &mut d);
}

fn tight(label: &str, client: &Client, n: usize) {
    let imu = imu();
    for i in 0..10_000 {
        client.feed(None, Some(&imu), Some(&drive(i as f64)));
    }
    let w0 = client.feed_wakeups();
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
        "{:<44} wakeups={} queued={} dropped={} datagrams={}",
        "",
        client.feed_wakeups() - w0,
        st.samples_queued,
        st.samples_dropped,
        st.datagrams_sent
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
    let w0 = client.feed_wakeups();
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
    let wakeups = client.feed_wakeups() - w0;
    print(&format!("feed @ {hz} Hz loop"), "ns", &mut feed_ns);
    let got = latency_us.len();
    print(
        &format!("  feed→pose back @ {hz} Hz (loopback)"),
        "µs",
        &mut latency_us,
    );
    if let (Some((e0, v0)), Some((e1, v1))) = (cpu0, thread_cpu("phil-rio-send")) {
        println!(
            "  feed woke sender {wakeups}/{n} times; sender CPU {:.2}% of a core, {:.0} wake-ups/s; poses back {got}/{n}",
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
    poller_floor(4.0 * scale);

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
}
