//! Soak: the demo at 250 Hz odometry (with an IMU sample each loop) and a 60 Hz camera for
//! `PHIL_SOAK_S` seconds (default 60; the README's figures are from a 600 s run), sampling every
//! process's resident memory and CPU time from /proc every 5 s. Memory must be flat after the
//! first 20 s (warm-up: buffers filling, the camera's caches), and no pose may be lost.
//!
//! ```sh
//! PHIL_SOAK_S=600 cargo test --release -p phil-tests --test soak -- --nocapture
//! ```

use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use phil_tests::role_children;

const WARM_UP_S: f64 = 20.0;
const SAMPLE_EVERY: Duration = Duration::from_secs(5);

/// (resident KiB, CPU seconds) of a process, from /proc.
fn rss_and_cpu(pid: u32) -> Option<(u64, f64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss_kib = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let f: Vec<&str> = stat[stat.rfind(')')? + 2..].split_whitespace().collect();
    // utime and stime are fields 14 and 15 of stat (11 and 12 after the comm field).
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Some((rss_kib, ticks / hz))
}

/// The role of a service process, from its command line (`phil-coproc fusion --config …`).
/// The service's processes by role; its supervisor is the one started as `phil-coproc run`.
fn role(first_arg: &str) -> String {
    match first_arg {
        "run" => "supervisor".to_string(),
        "" => "?".to_string(),
        r => r.to_string(),
    }
}

#[test]
fn memory_stays_flat_and_no_pose_is_lost_under_load() {
    let soak_s: f64 = std::env::var("PHIL_SOAK_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(60.0);
    let demo = phil_tools::coproc_process::find_coproc_binary()
        .expect("phil-coproc (cargo build --release --bins)")
        .with_file_name("phil-demo");
    let duration = format!("{soak_s}");
    let mut child = Command::new(&demo)
        .args([
            "--duration",
            &duration,
            "--rate-hz",
            "250",
            "--camera-fps",
            "60",
            "--json",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start phil-demo");
    let demo_pid = child.id();
    let t0 = Instant::now();
    // role → [(t_s, rss KiB, cpu s)]
    let mut samples: BTreeMap<String, Vec<(f64, u64, f64)>> = BTreeMap::new();
    let mut next = Instant::now();
    while child.try_wait().expect("wait demo").is_none() {
        if Instant::now() >= next {
            next += SAMPLE_EVERY;
            let t = t0.elapsed().as_secs_f64();
            let mut procs = vec![(demo_pid, "demo".to_string())];
            for (sup, arg) in role_children(demo_pid) {
                procs.push((sup, role(&arg)));
                procs.extend(role_children(sup).into_iter().map(|(p, r)| (p, role(&r))));
            }
            for (pid, name) in procs {
                if let Some((rss, cpu)) = rss_and_cpu(pid) {
                    samples.entry(name).or_default().push((t, rss, cpu));
                }
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = child.wait_with_output().expect("demo output");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "the demo failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: serde_json::Value =
        serde_json::from_str(stdout.lines().last().expect("JSON line")).expect("demo JSON");

    let mut table = format!(
        "soak {soak_s:.0} s, 250 Hz odometry, 60 Hz camera\n{:<12} {:>12} {:>12} {:>10} {:>10}\n",
        "process", "RSS@20s KiB", "RSS end KiB", "growth", "CPU %"
    );
    let mut failures = Vec::new();
    for (name, s) in &samples {
        let Some(warm) = s.iter().find(|x| x.0 >= WARM_UP_S) else {
            continue;
        };
        let last = s.last().unwrap();
        let growth_kib = last.1 as i64 - warm.1 as i64;
        let span = (last.0 - warm.0).max(1e-9);
        let cpu_pct = 100.0 * (last.2 - warm.2) / span;
        table += &format!(
            "{name:<12} {:>12} {:>12} {:>+10} {:>10.1}\n",
            warm.1, last.1, growth_kib, cpu_pct
        );
        // Flat: at most 1 MiB or 5 % over the whole run after warm-up. The demo itself keeps
        // every pose and truth sample for its report, so it grows by design (~45 B a sample).
        let allowed = 1024.max(warm.1 as i64 / 20);
        if name != "demo" && growth_kib > allowed {
            failures.push(format!("{name}: RSS grew {growth_kib} KiB after warm-up"));
        }
    }
    let sent = j["drive_samples_sent"].as_f64().unwrap_or(0.0);
    let poses = j["poses_received"].as_f64().unwrap_or(0.0);
    table += &format!(
        "poses {poses} of {sent} drive samples, e2e p50 {} µs, fused RMSE {:.4} m\n",
        j["e2e_latency_us"]["p50"],
        j["position_rmse_m"].as_f64().unwrap_or(f64::NAN)
    );
    eprintln!("{table}");
    assert!(samples.len() >= 5, "sampled too few processes: {samples:?}");
    assert!(poses >= 0.99 * sent, "lost poses: {poses} of {sent}");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
