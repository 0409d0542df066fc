//! How late this machine wakes a sleeping thread: the floor under any latency measured on it.
//!
//! A thread sleeps 10 ms at a time and records how much later than asked it woke. On a quiet
//! computer that is tens of µs; on a busy VM host (like the development machine) some wake-ups
//! come milliseconds late. Run beside a latency measurement, on the same cores, it says how busy
//! the machine was meanwhile. It is context, not a floor: a pipeline woken by its input on a
//! running core can do better than a timer waking an idle one.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::stats::percentile;

/// The sleep the canary asks for each time.
pub const PERIOD: Duration = Duration::from_millis(10);

/// A running canary thread; [`HostCanary::finish`] stops it and summarizes.
pub struct HostCanary {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Vec<f64>>>,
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

impl HostCanary {
    /// Starts the thread. It inherits the caller's CPU placement, so start it after pinning.
    pub fn start() -> std::io::Result<HostCanary> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("host-canary".into())
            .spawn(move || {
                let mut late_us = Vec::with_capacity(64 * 1024);
                while !flag.load(Ordering::Relaxed) {
                    let t = Instant::now();
                    std::thread::sleep(PERIOD);
                    late_us.push(t.elapsed().saturating_sub(PERIOD).as_secs_f64() * 1e6);
                }
                late_us
            })?;
        Ok(HostCanary {
            stop,
            thread: Some(thread),
        })
    }

    /// Stops the thread (within one period) and summarizes; `None` if it recorded nothing.
    pub fn finish(mut self) -> Option<WakeupLateness> {
        self.stop.store(true, Ordering::Relaxed);
        let mut late = self.thread.take()?.join().ok()?;
        let over_1ms = late.iter().filter(|&&v| v > 1000.0).count();
        Some(WakeupLateness {
            wakeups: late.len(),
            p50_us: percentile(&mut late, 50.0)?,
            p99_us: percentile(&mut late, 99.0)?,
            max_us: percentile(&mut late, 100.0)?,
            over_1ms,
        })
    }
}

impl Drop for HostCanary {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_one_wakeup_per_period() {
        let canary = HostCanary::start().unwrap();
        std::thread::sleep(Duration::from_millis(105));
        let w = canary.finish().unwrap();
        // 10 ms each, so at most 11 in 105 ms plus the one in flight; a loaded machine fewer.
        assert!((1..=12).contains(&w.wakeups), "{w:?}");
        assert!(w.p50_us >= 0.0 && w.p50_us <= w.p99_us && w.p99_us <= w.max_us);
        assert!(w.over_1ms <= w.wakeups);
    }
}
