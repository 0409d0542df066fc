//! Does the service, run on the controller itself, take CPU from the robot loop?
//!
//! A CPU-bound "robot loop" thread pinned to the robot's core (the first core) runs a 20 ms
//! periodic loop, doing `WORK` of computation each period and sleeping until the next absolute
//! deadline, as WPILib's `TimedRobot` does. Its period jitter (|period − 20 ms|) is measured:
//! - **alone**: the service stopped;
//! - **confined**: `phil-demo` running the whole service (gateway, fusion, publish, the
//!   synthetic camera rendering and detecting at 30 fps, the simulated robot feeding it) with
//!   `[supervisor] cores` = every other core and `nice = 5`, as `coproc/config/systemcore.toml`
//!   configures it;
//! - **unconfined**: the same demo with the default placement (cameras on every core but the
//!   pose path's), to show what the measurement sees when the service does share the core.
//!
//! Phases are interleaved (A B C A B C) so a busy spell of the host hits all of them alike.
//! Prints p50 / p99 / max jitter per phase and the ratios to "alone". Run with
//! `cargo bench -p phil-tests --bench robot_loop_jitter` after `cargo build --release --bins`.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const PERIOD: Duration = Duration::from_millis(20);
/// Computation per period: a busy robot program (a third of its core).
const WORK: Duration = Duration::from_micros(7000);
/// Length of each measured phase.
const PHASE: Duration = Duration::from_secs(12);
/// Repetitions of the A B C cycle.
const ROUNDS: usize = 2;

fn now_ns() -> i128 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid timespec out-pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as i128 * 1_000_000_000 + ts.tv_nsec as i128
}

fn sleep_until_ns(t: i128) {
    let ts = libc::timespec {
        tv_sec: (t / 1_000_000_000) as libc::time_t,
        tv_nsec: (t % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: valid timespec; absolute sleep on CLOCK_MONOTONIC, retried on EINTR.
    while unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    } == libc::EINTR
    {}
}

fn pin_to(core: usize) {
    // SAFETY: a zeroed cpu_set_t is empty; the core came from this process's own mask.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(core, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

/// The robot loop on `core` for `PHASE`; each period's jitter, µs.
fn robot_loop(core: usize) -> Vec<f64> {
    std::thread::spawn(move || {
        pin_to(core);
        let period_ns = PERIOD.as_nanos() as i128;
        let mut next = now_ns() + period_ns;
        let mut last_start: Option<i128> = None;
        let mut jitter = Vec::new();
        let end = Instant::now() + PHASE;
        let mut sink = 0u64;
        while Instant::now() < end {
            sleep_until_ns(next);
            let start = now_ns();
            if let Some(prev) = last_start {
                jitter.push(((start - prev - period_ns).abs() as f64) / 1000.0);
            }
            last_start = Some(start);
            // The robot program's work: plain computation.
            let work_end = Instant::now() + WORK;
            while Instant::now() < work_end {
                for i in 0..1000u64 {
                    sink = sink.wrapping_mul(6364136223846793005).wrapping_add(i);
                }
            }
            next += period_ns;
            // A period overrun: carry on from now, as TimedRobot does.
            if next < now_ns() {
                next = now_ns() + period_ns;
            }
        }
        std::hint::black_box(sink);
        jitter
    })
    .join()
    .expect("robot loop thread")
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// `phil-demo` running long enough to cover a phase, with these extra arguments.
fn start_demo(extra: &[String]) -> Child {
    let demo = phil_tools::coproc_process::find_coproc_binary()
        .expect("phil-coproc (run `cargo build --release --bins` first)")
        .with_file_name("phil-demo");
    let seconds = (PHASE + Duration::from_secs(6)).as_secs().to_string();
    Command::new(demo)
        .args(["--duration", &seconds])
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start phil-demo")
}

/// Waits for the demo to finish its run (it stops its service on the way out).
fn wait_for_exit(mut child: Child) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while Instant::now() < deadline {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    eprintln!("  phil-demo did not finish in time; killed");
    let _ = child.kill();
    let _ = child.wait();
}

fn main() {
    let allowed = phil_coproc::affinity::allowed_cores();
    if allowed.len() < 2 {
        println!("robot_loop_jitter: needs two cores (this process may use {allowed:?})");
        return;
    }
    let robot_core = allowed[0];
    let others: Vec<String> = allowed[1..].iter().map(|c| c.to_string()).collect();
    // The demo's simulated robot stands in for the robot's sensors and the link, not for the
    // robot program: it runs on the service's cores, so the robot core holds only the loop.
    let confined: Vec<String> = [
        "--service-cores",
        &others.join(","),
        "--service-nice",
        "5",
        "--robot-core",
        &others[0],
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let unconfined: Vec<String> = ["--robot-core", &others[0]]
        .iter()
        .map(|s| s.to_string())
        .collect();
    println!(
        "robot_loop_jitter: {} ms loop with {} ms of work on core {robot_core}; service on {} \
         (confined) or anywhere (unconfined); {} s phases, {ROUNDS} rounds",
        PERIOD.as_millis(),
        WORK.as_millis(),
        others.join(","),
        PHASE.as_secs()
    );
    let names = [
        "alone (service stopped)",
        "service confined",
        "service unconfined",
    ];
    let mut phases: [Vec<f64>; 3] = Default::default();
    for round in 0..ROUNDS {
        for (i, name) in names.iter().enumerate() {
            let demo = match i {
                1 => Some(start_demo(&confined)),
                2 => Some(start_demo(&unconfined)),
                _ => None,
            };
            if demo.is_some() {
                // Past the service's start-up.
                std::thread::sleep(Duration::from_secs(3));
            }
            let j = robot_loop(robot_core);
            eprintln!("  round {} {name}: {} periods", round + 1, j.len());
            phases[i].extend(j);
            if let Some(d) = demo {
                wait_for_exit(d);
            }
        }
    }
    let mut rows = Vec::new();
    for (name, j) in names.iter().zip(phases.iter_mut()) {
        j.sort_by(f64::total_cmp);
        rows.push((
            *name,
            j.len(),
            percentile(j, 0.5),
            percentile(j, 0.99),
            *j.last().unwrap_or(&f64::NAN),
        ));
    }
    println!(
        "\n| robot loop, 20 ms period | periods | jitter p50 | jitter p99 | jitter max | p99 / alone | max / alone |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- |");
    let (_, _, _, a99, amax) = rows[0];
    for (name, n, p50, p99, max) in rows {
        println!(
            "| {name} | {n} | {p50:.0} µs | {p99:.0} µs | {max:.0} µs | {:.2} | {:.2} |",
            p99 / a99,
            max / amax
        );
    }
}
