//! The demo talks to nothing but loopback: every `connect`, `sendto` and `sendmsg` of the demo
//! and of every process it starts (the service's supervisor, gateway, fusion, publish and
//! camera) is traced with `strace -f`, and any IPv4 or IPv6 address outside 127.0.0.0/8 and ::1
//! fails the test. A team number in a config must not make anything dial `10.TE.AM.x`.

use std::net::IpAddr;
use std::path::PathBuf;
use std::process::Command;

/// Every IP address a line of `strace` output names as a destination, as text.
fn addresses_in(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    // IPv4: `sin_addr=inet_addr("10.99.99.2")`; IPv6: `inet_pton(AF_INET6, "::1", &sin6_addr)`.
    for marker in ["inet_addr(\"", "inet_pton(AF_INET6, \""] {
        let mut rest = line;
        while let Some(i) = rest.find(marker) {
            rest = &rest[i + marker.len()..];
            if let Some(end) = rest.find('"') {
                out.push(rest[..end].to_string());
                rest = &rest[end..];
            }
        }
    }
    out
}

/// Loopback: 127.0.0.0/8, ::1, and 127.x mapped into IPv6. Unparseable text is not loopback.
fn is_loopback(addr: &str) -> bool {
    match addr.parse::<IpAddr>() {
        Ok(IpAddr::V4(v4)) => v4.is_loopback(),
        Ok(IpAddr::V6(v6)) => {
            v6.is_loopback() || v6.to_ipv4_mapped().is_some_and(|v4| v4.is_loopback())
        }
        Err(_) => false,
    }
}

/// The addresses outside loopback that a whole strace log names.
fn outside_loopback(log: &str) -> Vec<String> {
    log.lines()
        .flat_map(|l| {
            addresses_in(l)
                .into_iter()
                .filter(|a| !is_loopback(a))
                .map(move |a| format!("{a}   in: {}", l.trim()))
        })
        .collect()
}

#[test]
fn the_parser_finds_addresses_outside_loopback() {
    // Lines as strace 6 prints them (pid prefix from -f).
    let log = r#"
1234  connect(12, {sa_family=AF_INET, sin_port=htons(5810), sin_addr=inet_addr("10.99.99.2")}, 16) = -1 EINPROGRESS
1235  sendto(7, "\1\2", 2, 0, {sa_family=AF_INET, sin_port=htons(5808), sin_addr=inet_addr("127.0.0.1")}, 16) = 2
1236  sendmsg(9, {msg_name={sa_family=AF_INET6, sin6_port=htons(5808), sin6_flowinfo=htonl(0), inet_pton(AF_INET6, "fe80::1", &sin6_addr), sin6_scope_id=0}, msg_namelen=28}, 0) = 40
1237  sendto(8, "x", 1, 0, {sa_family=AF_INET6, sin6_port=htons(1), sin6_flowinfo=htonl(0), inet_pton(AF_INET6, "::1", &sin6_addr), sin6_scope_id=0}, 28) = 1
1238  connect(5, {sa_family=AF_UNIX, sun_path="/tmp/iceoryx2/x"}, 110) = 0
1239  sendto(3, "y", 1, MSG_NOSIGNAL, NULL, 0) = 1
"#;
    let bad = outside_loopback(log);
    assert_eq!(bad.len(), 2, "{bad:#?}");
    assert!(bad[0].starts_with("10.99.99.2"), "{bad:#?}");
    assert!(bad[1].starts_with("fe80::1"), "{bad:#?}");
    assert!(is_loopback("127.3.4.5") && is_loopback("::ffff:127.0.0.1"));
    assert!(!is_loopback("0.0.0.0") && !is_loopback("not an address"));
}

fn demo_binary() -> PathBuf {
    phil_tools::coproc_process::find_coproc_binary()
        .expect("phil-coproc binary (run `cargo build --release` first)")
        .with_file_name("phil-demo")
}

/// Runs the demo (with its camera, so every process of the service runs) under strace.
fn traced_demo(args: &[&str]) -> (String, serde_json::Value) {
    let trace = std::env::temp_dir().join(format!("phil-demo-strace-{}.log", std::process::id()));
    let out = Command::new("strace")
        .args([
            "-f",
            "-qq",
            "-s",
            "0",
            "-e",
            "trace=connect,sendto,sendmsg",
            "-o",
        ])
        .arg(&trace)
        .arg(demo_binary())
        .args(args)
        .output()
        .expect("run strace (apt-get install strace; ./test.sh installs it)");
    assert!(
        out.status.success(),
        "phil-demo under strace failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let log = std::fs::read_to_string(&trace).expect("strace log");
    std::fs::remove_file(&trace).ok();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let json = serde_json::from_str(stdout.lines().last().expect("json line")).expect("JSON");
    (log, json)
}

#[test]
fn the_demo_and_its_service_talk_only_to_loopback() {
    let (log, v) = traced_demo(&["--duration", "4", "--json"]);
    // The trace saw the real traffic: the client's datagrams to the gateway on loopback.
    let loopback_sends = log
        .lines()
        .filter(|l| l.contains("sendto(") || l.contains("sendmsg("))
        .filter(|l| addresses_in(l).iter().any(|a| is_loopback(a)))
        .count();
    assert!(
        loopback_sends > 100,
        "only {loopback_sends} loopback sends traced:\n{log}"
    );
    assert!(v["poses_received"].as_f64().unwrap_or(0.0) > 0.0, "{v}");
    let bad = outside_loopback(&log);
    assert!(
        bad.is_empty(),
        "the demo reached beyond loopback ({} calls):\n{}",
        bad.len(),
        bad.join("\n")
    );
    eprintln!(
        "loopback only: {} traced calls, {loopback_sends} sends to loopback, none elsewhere",
        log.lines().count()
    );
}
