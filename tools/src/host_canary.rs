//! How this machine treats a thread that sleeps and wakes: the floor under any latency
//! measured on it.
//!
//! A thread sleeps 10 ms at a time and records how much later than asked it woke. On a quiet
//! computer that is tens of µs; on a busy VM host (like the development machine) some wake-ups
//! come milliseconds late. Each time it wakes it then computes for [`WORK`] (no memory, no
//! system calls) and records how long that took on the clock: on a real computer exactly
//! [`WORK`] unless other threads ran, on a VM whose host takes the CPU away, sometimes
//! milliseconds. That second figure is the floor for a pipeline like phil's, woken by its input
//! and done after about that much work: a share of its runs over 1 ms that no software on this
//! machine can avoid. The thread runs at `SCHED_IDLE`, so any other thread on its cores goes
//! first. Run beside a latency measurement, on the same cores, it says how busy the machine was
//! meanwhile.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use phil_tools_common::stats::percentile;

/// The sleep the canary asks for each time.
pub const PERIOD: Duration = Duration::from_millis(10);

/// The computation after each wake-up: about the CPU time of one pose through phil.
pub const WORK: Duration = Duration::from_micros(150);

/// A running canary thread; [`HostCanary::finish`] stops it and summarizes.
pub struct HostCanary {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Samples>>,
}

struct Samples {
    late_us: Vec<f64>,
    work_us: Vec<f64>,
}

/// How late the canary's wake-ups were.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct WakeupLateness {
    pub wakeups: usize,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    /// Wake-ups more than 1 ms late.
    pub over_1ms: usize,
}

/// How long [`WORK`] of computation took on the clock, after each wake-up.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct ComputeStalls {
    pub work_us: f64,
    pub runs: usize,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    /// Runs that took more than 1 ms.
    pub over_1ms: usize,
}

impl HostCanary {
    /// Starts the thread. It inherits the caller's CPU placement, so start it after pinning.
    pub fn start() -> std::io::Result<HostCanary> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("host-canary".into())
            .spawn(move || {
                // Best effort: unchanged if refused.
                let _ = crate::priority::set_calling_thread_sched_idle();
                let iterations = calibrate(WORK);
                let mut s = Samples {
                    late_us: Vec::with_capacity(64 * 1024),
                    work_us: Vec::with_capacity(64 * 1024),
                };
                while !flag.load(Ordering::Relaxed) {
                    let t = Instant::now();
                    std::thread::sleep(PERIOD);
                    s.late_us
                        .push(t.elapsed().saturating_sub(PERIOD).as_secs_f64() * 1e6);
                    let t = Instant::now();
                    spin(iterations);
                    s.work_us.push(t.elapsed().as_secs_f64() * 1e6);
                }
                s
            })?;
        Ok(HostCanary {
            stop,
            thread: Some(thread),
        })
    }

    /// Stops the thread (within one period) and summarizes; `None` if it recorded nothing.
    pub fn finish(mut self) -> Option<(WakeupLateness, ComputeStalls)> {
        self.stop.store(true, Ordering::Relaxed);
        let Samples {
            mut late_us,
            mut work_us,
        } = self.thread.take()?.join().ok()?;
        let over = |v: &[f64]| v.iter().filter(|&&x| x > 1000.0).count();
        let late = WakeupLateness {
            wakeups: late_us.len(),
            over_1ms: over(&late_us),
            p50_us: percentile(&mut late_us, 50.0)?,
            p99_us: percentile(&mut late_us, 99.0)?,
            max_us: percentile(&mut late_us, 100.0)?,
        };
        let stalls = ComputeStalls {
            work_us: WORK.as_secs_f64() * 1e6,
            runs: work_us.len(),
            over_1ms: over(&work_us),
            p50_us: percentile(&mut work_us, 50.0)?,
            p99_us: percentile(&mut work_us, 99.0)?,
            max_us: percentile(&mut work_us, 100.0)?,
        };
        Some((late, stalls))
    }
}

impl Drop for HostCanary {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Pure computation: no memory traffic, no system calls.
fn spin(iterations: u64) -> u64 {
    let mut x = 1u64;
    for i in 0..iterations {
        x = std::hint::black_box(x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(i));
    }
    x
}

/// Iterations of [`spin`] that take `work` on this machine (from the fastest of several tries,
/// so a stall during calibration does not shorten every later run).
fn calibrate(work: Duration) -> u64 {
    const N: u64 = 200_000;
    let fastest = fastest_of(20, N).max(Duration::from_nanos(1));
    (N as f64 * work.as_secs_f64() / fastest.as_secs_f64()) as u64
}

/// The shortest of `tries` runs of `spin(iterations)`.
fn fastest_of(tries: usize, iterations: u64) -> Duration {
    (0..tries)
        .map(|_| {
            let t = Instant::now();
            spin(iterations);
            t.elapsed()
        })
        .min()
        .unwrap_or(Duration::ZERO)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_one_wakeup_per_period() {
        let canary = HostCanary::start().unwrap();
        std::thread::sleep(Duration::from_millis(105));
        let (w, c) = canary.finish().unwrap();
        // 10 ms each, so at most 11 in 105 ms plus the one in flight; a loaded machine fewer.
        assert!((1..=12).contains(&w.wakeups), "{w:?}");
        assert!(w.p50_us >= 0.0 && w.p50_us <= w.p99_us && w.p99_us <= w.max_us);
        assert!(w.over_1ms <= w.wakeups);
        assert_eq!(c.runs, w.wakeups);
        assert!(c.p50_us <= c.p99_us && c.p99_us <= c.max_us && c.over_1ms <= c.runs);
    }

    #[test]
    fn calibrated_work_takes_about_as_long_as_asked() {
        let n = calibrate(Duration::from_micros(500));
        let fastest = fastest_of(20, n);
        // The fastest of 20 runs: within a factor of two of 500 µs even on a busy machine.
        assert!(
            (250..1000).contains(&fastest.as_micros()),
            "{n} iterations took {fastest:?}"
        );
    }
}
