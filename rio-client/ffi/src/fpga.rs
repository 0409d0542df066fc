//! The roboRIO FPGA clock (`HAL_GetFPGATime`, WPILib `Timer.getFPGATimestamp()`) next to the
//! robot clock phil uses ([`phil_rio::monotonic_us`], `CLOCK_MONOTONIC`).
//!
//! They are different clocks (the FPGA counts from its own start, on its own oscillator), and
//! WPILib's pose estimators want FPGA seconds. So the bindings take FPGA timestamps in and give
//! FPGA timestamps out, and track `d = monotonic − fpga` from every FPGA-stamped call: the caller
//! read the FPGA clock *before* the call, so each observation is the true `d` plus a delay that is
//! never negative, and the smallest observation is the best estimate. The minimum is taken over a
//! sliding window of one to two seconds ([`WINDOW_US`]), so drift between the two oscillators
//! (tens of ppm: tens of µs per second) cannot pile up, and a clock that restarted is followed
//! within two seconds.

use std::sync::Mutex;

/// Length of one minimum bucket; the estimate is the minimum of the current and previous one.
pub const WINDOW_US: u64 = 1_000_000;

/// Largest FPGA time accepted: 2^53 µs keeps every µs exact in an `f64` (285 years).
const MAX_FPGA_US: f64 = 9_007_199_254_740_992.0;

#[derive(Clone, Copy, Debug)]
struct State {
    cur_min: i64,
    cur_start_mono_us: u64,
    prev_min: i64,
}

/// The FPGA ↔ robot clock offset, min-filtered. Cheap: one uncontended lock per observation.
#[derive(Debug, Default)]
pub struct FpgaClock {
    state: Mutex<Option<State>>,
}

/// FPGA seconds → whole µs, or `None` for NaN, infinities, negative or absurd values.
pub fn fpga_s_to_us(fpga_s: f64) -> Option<i64> {
    let us = (fpga_s * 1e6).round();
    (us.is_finite() && (0.0..MAX_FPGA_US).contains(&us)).then_some(us as i64)
}

impl FpgaClock {
    pub fn new() -> Self {
        Self::default()
    }

    /// Records that the FPGA clock read `fpga_us` at or before robot time `mono_now_us`, and
    /// returns the current estimate of `monotonic − fpga` in µs.
    pub fn observe(&self, fpga_us: i64, mono_now_us: u64) -> i64 {
        let d = mono_now_us as i64 - fpga_us;
        let mut guard = self.state.lock().unwrap_or_else(|e| e.into_inner());
        let s = guard.get_or_insert(State {
            cur_min: d,
            cur_start_mono_us: mono_now_us,
            prev_min: d,
        });
        let since = mono_now_us.saturating_sub(s.cur_start_mono_us);
        if since >= 2 * WINDOW_US {
            // Nothing observed for a whole window: both buckets are stale.
            *s = State {
                cur_min: d,
                cur_start_mono_us: mono_now_us,
                prev_min: d,
            };
        } else if since >= WINDOW_US {
            s.prev_min = s.cur_min;
            s.cur_min = d;
            s.cur_start_mono_us = mono_now_us;
        } else {
            s.cur_min = s.cur_min.min(d);
        }
        s.cur_min.min(s.prev_min)
    }

    /// `monotonic − fpga` in µs, once any FPGA time was observed.
    pub fn estimate_us(&self) -> Option<i64> {
        let guard = self.state.lock().unwrap_or_else(|e| e.into_inner());
        guard.map(|s| s.cur_min.min(s.prev_min))
    }

    /// Robot-clock µs → FPGA seconds (NaN before any FPGA time was observed).
    pub fn robot_us_to_fpga_s(&self, t_robot_us: u64) -> f64 {
        match self.estimate_us() {
            Some(d) => (t_robot_us as i64 - d) as f64 / 1e6,
            None => f64::NAN,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimum_delay_wins_and_converts_both_ways() {
        let c = FpgaClock::new();
        assert!(c.robot_us_to_fpga_s(5).is_nan());
        // True offset 1000 s; observations delayed by 30, 5 and 12 µs.
        let offset = 1_000_000_000i64;
        let mut mono = 2_000_000_000u64;
        for delay in [30, 5, 12] {
            let fpga = mono as i64 - offset - delay;
            assert!(c.observe(fpga, mono) <= offset + 30);
            mono += 10_000;
        }
        assert_eq!(c.estimate_us(), Some(offset + 5));
        let t = 2_000_500_000u64;
        assert!((c.robot_us_to_fpga_s(t) - (t as i64 - offset - 5) as f64 / 1e6).abs() < 1e-9);
    }

    #[test]
    fn window_forgets_an_old_minimum() {
        let c = FpgaClock::new();
        c.observe(0, 1_000); // d = 1000
        c.observe(0, 1_000 + WINDOW_US); // new bucket, d larger
        assert_eq!(c.estimate_us(), Some(1_000));
        // After two windows the old minimum is gone: the clock restarted or drifted.
        let now = 1_000 + 2 * WINDOW_US + 10;
        c.observe(now as i64 - 7_000, now);
        c.observe((now + WINDOW_US) as i64 - 7_000, now + WINDOW_US);
        assert_eq!(c.estimate_us(), Some(7_000));
    }

    #[test]
    fn bad_fpga_times_are_refused() {
        assert_eq!(fpga_s_to_us(1.5), Some(1_500_000));
        for bad in [f64::NAN, f64::INFINITY, -1.0, 1e300] {
            assert_eq!(fpga_s_to_us(bad), None, "{bad}");
        }
    }
}
