//! What `phil-latency` adds to the round trip it measures. In one run, on loopback, at the same
//! rate and request size: a bare UDP ping-pong written with std sockets (blocking, one thread,
//! `Instant` timing) as the reference, then `phil-latency`'s prober against its own responder
//! (in-process threads, like the reference), unpadded and padded, then against the real
//! gateway. Prints figures and ratios; asserts nothing about time.
//!
//! `cargo bench -p phil-tests --bench latency_overhead` (the gateway row needs
//! `cargo build --release --workspace --bins` first; it is skipped, saying so, otherwise).

use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use phil_net::latency::{self, ProbeOptions, Responder, SimulatedClock};
use phil_tests::service::CoprocService;
use phil_tests::spawn_udp_echo;
use phil_tools_common::stats::percentile;

const ROUND_TRIPS: u32 = 2000;
const RATE_HZ: f64 = 200.0;
const SIZE: usize = 96;

struct Row {
    name: String,
    rtts_us: Vec<f64>,
}

impl Row {
    fn p(&self, q: f64) -> f64 {
        percentile(&mut self.rtts_us.clone(), q).unwrap_or(f64::NAN)
    }
}

/// Rows are measured in interleaved blocks, so a burst of other load on the machine hits every
/// row alike instead of whichever happened to run then.
const BLOCKS: u32 = 10;

fn main() {
    let serve = serve_in_thread();
    let gateway = match start_gateway() {
        Ok(g) => Some(g),
        Err(e) => {
            eprintln!("gateway row skipped: {e:#}");
            None
        }
    };
    let per_block = ROUND_TRIPS / BLOCKS;
    let mut rows: Vec<Row> = [
        "bare UDP ping-pong, std sockets (reference)",
        "phil-latency → --serve, unpadded, t4 − t1",
        "phil-latency → --serve, unpadded, RTT",
        "phil-latency → --serve, 96 B padded, RTT",
        "phil-latency → phil-coproc gateway, 96 B, RTT",
    ]
    .iter()
    .map(|n| Row {
        name: n.to_string(),
        rtts_us: Vec::new(),
    })
    .collect();
    for block in 0..BLOCKS {
        eprint!("\rblock {}/{BLOCKS}", block + 1);
        rows[0].rtts_us.extend(bare_ping_pong(per_block));
        let run = probe(serve.0, 21, per_block);
        rows[1].rtts_us.extend(
            run.probes
                .iter()
                .filter_map(|p| Some(p.reply?.t4_local_us.checked_sub(p.t1_local_us)? as f64)),
        );
        rows[2]
            .rtts_us
            .extend(run.probes.iter().filter_map(|p| p.rtt_us()));
        let run = probe(serve.0, SIZE, per_block);
        rows[3]
            .rtts_us
            .extend(run.probes.iter().filter_map(|p| p.rtt_us()));
        if let Some(g) = &gateway {
            let run = probe(g.addr, SIZE, per_block);
            rows[4]
                .rtts_us
                .extend(run.probes.iter().filter_map(|p| p.rtt_us()));
        }
    }
    eprintln!();
    serve.1.store(true, Ordering::Relaxed);
    rows.retain(|r| !r.rtts_us.is_empty());

    println!(
        "round trip on loopback, {ROUND_TRIPS} per row at {RATE_HZ} Hz in {BLOCKS} interleaved \
         blocks, {SIZE} B requests unless noted; RTT = t4 − t1 minus the responder's hold"
    );
    println!(
        "{:<48} {:>8} {:>8} {:>8} {:>9}   ratio to bare: p50   p99",
        "", "p50 µs", "p90 µs", "p99 µs", "max µs"
    );
    let (b50, b99) = (rows[0].p(50.0), rows[0].p(99.0));
    for r in &rows {
        let (p50, p99) = (r.p(50.0), r.p(99.0));
        println!(
            "{:<48} {:>8.1} {:>8.1} {:>8.1} {:>9.1}   {:>17.2}× {:>5.2}×  (n = {})",
            r.name,
            p50,
            r.p(90.0),
            p99,
            r.p(100.0),
            p50 / b50,
            p99 / b99,
            r.rtts_us.len()
        );
    }
}

/// The reference: std sockets, blocking, send → recv, `Instant` around it; a new echo thread
/// per block.
fn bare_ping_pong(n: u32) -> Vec<f64> {
    let addr = spawn_udp_echo();
    let client = UdpSocket::bind("127.0.0.1:0").unwrap();
    client
        .set_read_timeout(Some(Duration::from_secs(1)))
        .unwrap();
    let payload = [0x5Au8; SIZE];
    let mut buf = [0u8; 1500];
    let mut out = Vec::with_capacity(n as usize);
    let period = Duration::from_secs_f64(1.0 / RATE_HZ);
    let start = Instant::now();
    for k in 0..n {
        let due = start + period * k;
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let t0 = Instant::now();
        client.send_to(&payload, addr).unwrap();
        if client.recv_from(&mut buf).is_ok() {
            out.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    let _ = client.send_to(&[0xFF], addr);
    out
}

/// `phil-latency --serve`'s responder on a thread of this process.
fn serve_in_thread() -> (std::net::SocketAddr, Arc<AtomicBool>) {
    let mut r =
        Responder::bind("127.0.0.1:0".parse().unwrap(), 0, SimulatedClock::default()).unwrap();
    let addr = r.local_addr().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let st = Arc::clone(&stop);
    std::thread::spawn(move || r.run(&st));
    (addr, stop)
}

fn probe(target: std::net::SocketAddr, size: usize, count: u32) -> latency::Run {
    let o = ProbeOptions {
        target,
        bind: "127.0.0.1:0".parse().unwrap(),
        count,
        rate_hz: RATE_HZ,
        size_bytes: size,
        team: 0,
        key: None,
        timeout_us: 500_000,
        progress: false,
    };
    latency::run(&o, &AtomicBool::new(false)).expect("probe run")
}

fn start_gateway() -> anyhow::Result<CoprocService> {
    let port = UdpSocket::bind("127.0.0.1:0")?.local_addr()?.port();
    let service = phil_tests::start_shifted_service(
        &format!("bench-latency-{}", std::process::id()),
        0,
        port,
        None,
    )?;
    // Service start-up: wait until the gateway answers.
    let deadline = Instant::now() + Duration::from_secs(20);
    while !probe_once(service.addr) {
        if Instant::now() > deadline {
            anyhow::bail!("the gateway did not answer within 20 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(service)
}

fn probe_once(addr: std::net::SocketAddr) -> bool {
    let o = ProbeOptions {
        target: addr,
        bind: "127.0.0.1:0".parse().unwrap(),
        count: 1,
        rate_hz: 100.0,
        size_bytes: 21,
        team: 0,
        key: None,
        timeout_us: 100_000,
        progress: false,
    };
    latency::run(&o, &AtomicBool::new(false)).is_ok_and(|r| r.probes[0].reply.is_some())
}
