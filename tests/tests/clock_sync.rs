//! Clock sync, measured: the co-processor service (or `phil-latency --serve`) runs in a Linux
//! time namespace whose `CLOCK_MONOTONIC` is shifted by a known amount, so "the offset between
//! the two hosts" is known exactly on one machine. `phil-latency` and the rio-client must both
//! find it, directly, through `phil-netem` with jitter and loss, and through an asymmetric path
//! (where the error must be exactly half the asymmetry); and both must re-converge quickly after
//! the service restarts or a new client session starts.
//!
//! Needs `cargo build --release --workspace --bins` first. Skips (saying so) only where the
//! kernel or `unshare` cannot make time namespaces.

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use phil_net::latency::probe::{ProbeHeader, encode_probe, parse_reply};
use phil_rio::{Client, Config};
use phil_tests::process::{ToolProcess, find_binary, time_namespaces_available};
use phil_tests::service::{CoprocService, free_udp_port, unique_instance};
use phil_tests::{role_pid, start_shifted_service};
use phil_wire::{MAX_DATAGRAM_BYTES, TeamFilter};
use serde_json::Value;

const TEAM: u32 = 9999;
/// The service's clock runs this far ahead of ours (`unshare --monotonic`).
const SHIFT_S: i64 = 1000;
const SHIFT_US: f64 = SHIFT_S as f64 * 1e6;
/// What "estimates the offset" means here (the bar).
const TOLERANCE_US: f64 = 50.0;

fn latency_bin() -> std::path::PathBuf {
    find_binary("phil-latency", "PHIL_LATENCY_BIN").expect("phil-latency binary")
}
fn netem_bin() -> std::path::PathBuf {
    find_binary("phil-netem", "PHIL_NETEM_BIN").expect("phil-netem binary")
}
/// False (with the reason on stderr) where time namespaces are unavailable.
fn time_namespaces() -> bool {
    match time_namespaces_available() {
        Ok(()) => true,
        Err(why) => {
            eprintln!("SKIPPED: {why}; this test needs a shifted CLOCK_MONOTONIC");
            false
        }
    }
}

fn free_port() -> u16 {
    free_udp_port().expect("free port")
}

/// The co-processor service with its clock shifted, team filter `team = 0` (the default).
fn shifted_service(prefix: &str, port: u16, shift_s: i64) -> CoprocService {
    start_shifted_service(&unique_instance(prefix), 0, port, Some(shift_s))
        .expect("start phil-coproc under unshare")
}

/// `phil-latency --serve` with its clock shifted, on `port` (0: any).
fn shifted_serve(port: u16, shift_s: i64, extra: &[&str]) -> (ToolProcess, SocketAddr) {
    let mut args = vec![
        "--serve".to_string(),
        "--bind".to_string(),
        format!("127.0.0.1:{port}"),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    let mut p = ToolProcess::spawn(&latency_bin(), &args, Some(shift_s), false).unwrap();
    let addr = p
        .wait_for_addr("serving on", Duration::from_secs(10))
        .unwrap();
    (p, addr)
}

/// `phil-netem` in front of `upstream`.
fn netem(upstream: SocketAddr, impairments: &[&str]) -> (ToolProcess, SocketAddr) {
    let mut args = vec![
        "--listen".to_string(),
        "127.0.0.1:0".to_string(),
        "--upstream".to_string(),
        upstream.to_string(),
        "--stats-every-s".to_string(),
        "0".to_string(),
    ];
    args.extend(impairments.iter().map(|s| s.to_string()));
    let mut p = ToolProcess::spawn(&netem_bin(), &args, None, false).unwrap();
    let addr = p
        .wait_for_addr("relaying", Duration::from_secs(10))
        .unwrap();
    (p, addr)
}

/// Runs `phil-latency --json ARGS TARGET` to completion; (the JSON object, all stdout lines).
fn latency(target: SocketAddr, args: &[&str]) -> (Value, Vec<String>) {
    let mut all: Vec<String> = vec!["--json".into(), "--quiet".into()];
    all.extend(args.iter().map(|s| s.to_string()));
    all.push(target.to_string());
    let mut p = ToolProcess::spawn(&latency_bin(), &all, None, false).unwrap();
    let (status, lines) = p.wait(Duration::from_secs(120)).unwrap();
    assert!(status.success(), "phil-latency failed: {status}: {lines:?}");
    let json = serde_json::from_str(lines.last().expect("output")).expect("JSON last line");
    (json, lines)
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

/// Waits until the gateway at `addr` answers a time-sync probe.
fn wait_until_answering(addr: SocketAddr, timeout: Duration) -> Instant {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
    let deadline = Instant::now() + timeout;
    let mut buf = [0u8; MAX_DATAGRAM_BYTES];
    let mut rx = [0u8; 2048];
    let h = ProbeHeader {
        team: 0,
        session_id: 77,
        seq: 0,
    };
    while Instant::now() < deadline {
        let _ = s.send_to(
            encode_probe(&mut buf, None, h, 1, phil_rio::monotonic_us(), 0),
            addr,
        );
        if let Ok((n, _)) = s.recv_from(&mut rx)
            && parse_reply(&rx[..n], TeamFilter::Any, None).is_ok()
        {
            return Instant::now();
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    panic!("nothing answered at {addr} within {timeout:?}");
}

fn client(to: SocketAddr) -> Client {
    Client::start(Config::for_team(TEAM).unwrap().with_coproc(to)).expect("client")
}

/// The client's offset error against `truth_us`, now (µs), if it is synced.
fn client_error(c: &Client, truth_us: f64) -> Option<f64> {
    let now = c.now_us();
    let e = c.clock_estimate()?;
    c.status().clock_synced.then(|| e.offset_at(now) - truth_us)
}

/// Time until the client is synced with an offset within `TOLERANCE_US` of `truth_us`.
fn time_to_converge(c: &Client, truth_us: f64, timeout: Duration) -> Option<Duration> {
    let t0 = Instant::now();
    while t0.elapsed() < timeout {
        if client_error(c, truth_us).is_some_and(|e| e.abs() < TOLERANCE_US) {
            return Some(t0.elapsed());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    None
}

#[test]
fn tool_and_client_find_the_shifted_gateway_clock_within_50us() {
    if !time_namespaces() {
        return;
    }
    let service = shifted_service("cs-direct", free_port(), SHIFT_S);
    wait_until_answering(service.addr, Duration::from_secs(20));
    let c = client(service.addr);
    assert!(
        time_to_converge(&c, SHIFT_US, Duration::from_secs(5)).is_some(),
        "client never within {TOLERANCE_US} µs: {:?}",
        c.clock_estimate()
    );
    let (j, lines) = latency(
        service.addr,
        &[
            "--count",
            "1000",
            "--rate",
            "200",
            "--expect-offset-us",
            "1e9",
        ],
    );
    let err = f(&j, "offset_error_us");
    eprintln!(
        "direct: phil-latency error {err:+.1} µs (± {:.1}), drift {:+.2} ppm; client error {:+.1} µs",
        f(&j, "offset_uncertainty_us"),
        f(&j, "drift_ppm"),
        client_error(&c, SHIFT_US).unwrap_or(f64::NAN)
    );
    assert!(err.abs() < TOLERANCE_US, "{j}");
    assert!(f(&j, "offset_uncertainty_us") >= err.abs());
    // One oscillator on both sides of the namespace: no drift.
    assert!(f(&j, "drift_ppm").abs() < 5.0, "{j}");
    assert_eq!(f(&j, "loss_ratio"), 0.0);
    assert_eq!(j["samples"], 1000);
    // The gateway answers every padding request too: five or six per 96-byte probe.
    assert!(f(&j, "pad_replies") >= 4000.0, "{j}");
    // The table says the same as the JSON.
    let table_offset: f64 = lines
        .iter()
        .find_map(|l| l.trim().strip_prefix("clock offset "))
        .and_then(|r| r.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .expect("clock offset line");
    assert!((table_offset - SHIFT_US).abs() < TOLERANCE_US, "{lines:?}");
    let e = client_error(&c, SHIFT_US).expect("client synced");
    assert!(e.abs() < TOLERANCE_US, "client error {e} µs");
}

#[test]
fn through_2ms_jitter_and_5pct_loss_both_stay_within_50us() {
    if !time_namespaces() {
        return;
    }
    let service = shifted_service("cs-jitter", free_port(), SHIFT_S);
    wait_until_answering(service.addr, Duration::from_secs(20));
    let (_proxy, via) = netem(
        service.addr,
        &[
            "--delay-ms",
            "2",
            "--jitter-ms",
            "1",
            "--loss",
            "0.05",
            "--seed",
            "11",
        ],
    );
    // The client with its default config, next to the tool (30 s), then on its own until it has
    // run 60 s: its history (two exchanges per 100 ms) holds 51 s, and under this jitter the
    // drift slope, hence the offset, needs most of it.
    let c = client(via);
    let started = Instant::now();
    let (j, _) = latency(
        via,
        &[
            "--count",
            "6000",
            "--rate",
            "200",
            "--size",
            "21",
            "--expect-offset-us",
            "1e9",
        ],
    );
    let tool_err = f(&j, "offset_error_us");
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    while started.elapsed() < Duration::from_secs(60) {
        if started.elapsed() > Duration::from_secs(50)
            && let Some(e) = client_error(&c, SHIFT_US)
        {
            (lo, hi) = (lo.min(e), hi.max(e));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let client_err = client_error(&c, SHIFT_US).expect("client synced");
    let s = c.status();
    eprintln!(
        "2 ms ± 1 ms, 5 % loss: phil-latency error {tool_err:+.1} µs (± {:.0}, loss {:.3}, rtt \
         p50 {:.0} µs); client error at 60 s {client_err:+.1} µs (over 50-60 s {lo:+.1} to \
         {hi:+.1}; ± {} µs, {} resets)",
        f(&j, "offset_uncertainty_us"),
        f(&j, "loss_ratio"),
        f(&j["rtt_us"], "p50"),
        s.offset_uncertainty_us,
        s.clock_resets
    );
    assert!(tool_err.abs() < TOLERANCE_US, "{j}");
    assert!(client_err.abs() < TOLERANCE_US, "{:?}", c.clock_estimate());
    // 5 % each way: 9.75 % of round trips lost.
    let loss = f(&j, "loss_ratio");
    assert!((0.07..0.13).contains(&loss), "loss {loss}");
    // The floor of the path is 2 × 1 ms; the bound says so.
    let bound = f(&j, "offset_uncertainty_us");
    assert!((950.0..1300.0).contains(&bound), "uncertainty {bound}");
    assert_eq!(s.clock_resets, 0, "jitter must not look like a clock step");
}

#[test]
fn asymmetric_path_reads_exactly_half_the_asymmetry() {
    if !time_namespaces() {
        return;
    }
    let service = shifted_service("cs-asym", free_port(), SHIFT_S);
    wait_until_answering(service.addr, Duration::from_secs(20));
    let (_proxy, via) = netem(
        service.addr,
        &["--delay-up-ms", "3", "--delay-down-ms", "1"],
    );
    let c = client(via);
    let (j, lines) = latency(
        via,
        &[
            "--count",
            "1500",
            "--rate",
            "150",
            "--expect-offset-us",
            "1e9",
        ],
    );
    // Request leg 2 ms slower than the reply leg: the offset reads +1 ms.
    let err = f(&j, "offset_error_us");
    let asym = f(&j, "implied_asymmetry_us");
    let client_err = client_error(&c, SHIFT_US).expect("client synced");
    eprintln!(
        "3 ms up / 1 ms down: phil-latency error {err:+.1} µs (implied asymmetry {asym:.1} µs), \
         client error {client_err:+.1} µs"
    );
    assert!((err - 1000.0).abs() < TOLERANCE_US, "{j}");
    assert!((asym - 2000.0).abs() < 2.0 * TOLERANCE_US, "{j}");
    assert!(
        (client_err - 1000.0).abs() < TOLERANCE_US,
        "client error {client_err}"
    );
    // Inside the stated bound (half the 4 ms floor round trip), and said plainly.
    assert!(f(&j, "offset_uncertainty_us") >= err);
    let text = lines.join("\n");
    assert!(
        text.contains("half the asymmetry") && text.contains("path to the responder slower"),
        "{text}"
    );
    assert!(
        text.contains("cannot see which direction is slower"),
        "{text}"
    );
}

#[test]
fn service_restart_on_another_clock_reconverges_within_2s_without_a_stale_offset() {
    if !time_namespaces() {
        return;
    }
    let port = free_port();
    let mut first = shifted_service("cs-restart-a", port, SHIFT_S);
    wait_until_answering(first.addr, Duration::from_secs(20));
    let c = client(first.addr);
    assert!(time_to_converge(&c, SHIFT_US, Duration::from_secs(5)).is_some());
    let resets_before = c.status().clock_resets;
    first.stop(Duration::from_secs(5));
    drop(first);
    // The "other host" comes back with another clock (as after a reboot).
    let second = shifted_service("cs-restart-b", port, 2 * SHIFT_S);
    let answering = wait_until_answering(second.addr, Duration::from_secs(20));
    let new_truth = 2.0 * SHIFT_US;
    let mut stale = 0;
    let took = loop {
        let s = c.status();
        if s.clock_resets > resets_before
            && s.clock_synced
            && (s.offset_us as f64 - SHIFT_US).abs() < 10_000.0
        {
            stale += 1;
        }
        if client_error(&c, new_truth).is_some_and(|e| e.abs() < TOLERANCE_US) {
            break answering.elapsed();
        }
        assert!(
            answering.elapsed() < Duration::from_secs(5),
            "no re-convergence: {:?}",
            c.clock_estimate()
        );
        std::thread::sleep(Duration::from_millis(1));
    };
    eprintln!(
        "service restart (+1000 s → +2000 s): client re-converged {took:?} after the new gateway answered"
    );
    assert!(took < Duration::from_secs(2), "{took:?}");
    assert_eq!(
        stale, 0,
        "the old offset was reported as synced after the reset"
    );
    assert!(c.status().clock_resets > resets_before);
}

#[test]
fn gateway_crash_and_new_client_sessions_reconverge_within_2s() {
    if !time_namespaces() {
        return;
    }
    let service = shifted_service("cs-crash", free_port(), SHIFT_S);
    wait_until_answering(service.addr, Duration::from_secs(20));
    // A new client session converges quickly, and so does a second one next to it.
    for n in 0..2 {
        let t0 = Instant::now();
        let c = client(service.addr);
        let took = time_to_converge(&c, SHIFT_US, Duration::from_secs(5));
        eprintln!(
            "new client session {n}: converged in {took:?} (started {:?} ago)",
            t0.elapsed()
        );
        assert!(took.is_some_and(|t| t < Duration::from_secs(2)), "{took:?}");
    }
    let c = client(service.addr);
    assert!(time_to_converge(&c, SHIFT_US, Duration::from_secs(5)).is_some());
    let resets = c.status().clock_resets;
    // The gateway process dies; the supervisor restarts it with a new session id.
    let gw = role_pid(&service, "gateway").expect("gateway pid");
    // SAFETY: SIGKILL to a process this test started (the service's child).
    unsafe { libc::kill(gw as i32, libc::SIGKILL) };
    let t0 = Instant::now();
    let took = loop {
        let s = c.status();
        if s.clock_resets > resets
            && client_error(&c, SHIFT_US).is_some_and(|e| e.abs() < TOLERANCE_US)
        {
            break t0.elapsed();
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "no re-sync after the crash: {s:?}"
        );
        std::thread::sleep(Duration::from_millis(1));
    };
    eprintln!("gateway SIGKILL → restarted by the supervisor → client re-synced after {took:?}");
    // Includes the supervisor's restart backoff (100 ms) and the new gateway's start-up.
    assert!(took < Duration::from_secs(2), "{took:?}");
}

#[test]
fn tool_reports_a_restarted_responder_and_its_new_offset() {
    if !time_namespaces() {
        return;
    }
    let port = free_port();
    let (mut first, addr) = shifted_serve(port, SHIFT_S, &[]);
    let tool = std::thread::spawn(move || {
        latency(
            addr,
            &[
                "--count",
                "800",
                "--rate",
                "100",
                "--expect-offset-us",
                "2e9",
            ],
        )
    });
    std::thread::sleep(Duration::from_secs(3));
    first.stop(Duration::from_secs(2));
    let (_second, _) = shifted_serve(port, 2 * SHIFT_S, &[]);
    let (j, lines) = tool.join().unwrap();
    eprintln!("responder restart seen by phil-latency: {}", j["resets"]);
    assert_eq!(j["new_sessions"], 1, "{j}");
    assert_eq!(j["clock_steps"], 0, "{j}");
    let err = f(&j, "offset_error_us");
    assert!(err.abs() < TOLERANCE_US, "{j}");
    let synced_after_ms = f(&j["resets"][0], "synced_after_ms");
    assert!(synced_after_ms < 2000.0, "{j}");
    // The run's fit uses only the new session: ~5 s of it, not the first 3 s.
    assert!(f(&j, "fit_span_s") < 6.0, "{j}");
    assert!(lines.iter().any(|l| l.contains("1 responder restarts")));
}

#[test]
fn simulated_drift_is_fitted_and_a_clock_step_is_detected_and_counted() {
    // No namespace needed: the responder simulates its clock.
    let (_drifting, addr) = {
        let args = [
            "--serve",
            "--bind",
            "127.0.0.1:0",
            "--simulate-drift-ppm",
            "40",
        ]
        .map(String::from);
        let mut p = ToolProcess::spawn(&latency_bin(), &args, None, false).unwrap();
        let a = p
            .wait_for_addr("serving on", Duration::from_secs(10))
            .unwrap();
        (p, a)
    };
    // 10 s of probes: the fit rests on the fastest exchanges near each end of the run, and on
    // a loaded CI runner those floors wander by a few µs (a 6.5 µs wander over 5 s once read
    // 38.7 ppm). Over 10 s the drift builds up 400 µs, so ±2 ppm (±20 µs) still fails a
    // missing, halved or sign-flipped fit.
    let (j, _) = latency(addr, &["--count", "2000", "--rate", "200"]);
    let drift = f(&j, "drift_ppm");
    eprintln!("simulated +40 ppm: fitted {drift:+.3} ppm");
    assert!(f(&j, "fit_span_s") > 9.0, "{j}");
    assert!((drift - 40.0).abs() < 2.0, "{j}");

    let (_stepping, addr) = {
        let args = [
            "--serve",
            "--bind",
            "127.0.0.1:0",
            "--simulate-step-us",
            "20000",
            "--simulate-step-after-s",
            "2",
        ]
        .map(String::from);
        let mut p = ToolProcess::spawn(&latency_bin(), &args, None, false).unwrap();
        let a = p
            .wait_for_addr("serving on", Duration::from_secs(10))
            .unwrap();
        (p, a)
    };
    let (j, lines) = latency(
        addr,
        &[
            "--count",
            "500",
            "--rate",
            "100",
            "--expect-offset-us",
            "20000",
        ],
    );
    eprintln!("simulated 20 ms step: {}", j["resets"]);
    assert_eq!(j["clock_steps"], 1, "{j}");
    assert_eq!(j["new_sessions"], 0, "{j}");
    assert!(f(&j, "offset_error_us").abs() < TOLERANCE_US, "{j}");
    assert!(f(&j["resets"][0], "synced_after_ms") < 2000.0);
    assert!(lines.iter().any(|l| l.contains("[bad] clock steps")));
}
