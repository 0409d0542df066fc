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
//!
//! One wild timestamp (a stale variable, a unit mix-up, a stamp hours ahead) must not spoil the
//! minimum for every good call after it. So once there is an estimate, an observation more than
//! [`MAX_AHEAD_US`] below it (a stamp later than the call that carries it) or more than
//! [`MAX_STALE_US`] above it (a stamp older than a second) is rejected and counted, and the call
//! fails with a clear error instead of feeding a sample at the wrong time. A real change of the
//! offset (the FPGA clock restarted: a simulator restart, a new roboRIO image) shows up as a run
//! of rejections that agree with each other: after [`ADOPT_AFTER`] of them spanning at least
//! [`ADOPT_SPAN_US`], the new offset is taken.

use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

/// Length of one minimum bucket; the estimate is the minimum of the current and previous one.
pub const WINDOW_US: u64 = 1_000_000;

/// Largest FPGA time accepted: 2^53 µs keeps every µs exact in an `f64` (285 years).
const MAX_FPGA_US: f64 = 9_007_199_254_740_992.0;

/// An observation may undercut the estimate by this much (scheduling noise between reading the
/// FPGA clock and reading the robot clock is µs; this allows for the clocks drifting apart
/// between windows, and more).
pub const MAX_AHEAD_US: i64 = 20_000;
/// An observation may exceed the estimate by this much: the caller read the FPGA clock up to a
/// second before the call (a loop's timestamp read once, used later in the loop).
pub const MAX_STALE_US: i64 = 1_000_000;
/// Consistent rejected observations that, together, mean the offset really changed.
pub const ADOPT_AFTER: u32 = 10;
/// ... and the time they must span.
pub const ADOPT_SPAN_US: u64 = 200_000;

#[derive(Clone, Copy, Debug)]
struct State {
    cur_min: i64,
    cur_start_mono_us: u64,
    prev_min: i64,
    /// Rejected observations that agree with each other: (smallest d, count, first robot time).
    candidate: Option<(i64, u32, u64)>,
}

impl State {
    fn fresh(d: i64, mono_now_us: u64) -> State {
        State {
            cur_min: d,
            cur_start_mono_us: mono_now_us,
            prev_min: d,
            candidate: None,
        }
    }
}

/// An FPGA timestamp too far from what the clock offset says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WildTimestamp {
    /// How far the stamp is from the estimate: positive, later than possible; negative, stale.
    pub ahead_us: i64,
}

/// The FPGA ↔ robot clock offset, min-filtered. Cheap: one uncontended lock per observation.
#[derive(Debug, Default)]
pub struct FpgaClock {
    state: Mutex<Option<State>>,
    rejected: AtomicU64,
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
    /// returns the current estimate of `monotonic − fpga` in µs; or rejects (and counts) a
    /// timestamp too far from the estimate.
    pub fn observe(&self, fpga_us: i64, mono_now_us: u64) -> Result<i64, WildTimestamp> {
        let d = mono_now_us as i64 - fpga_us;
        let mut guard = self.state.lock().unwrap_or_else(|e| e.into_inner());
        let s = guard.get_or_insert(State::fresh(d, mono_now_us));
        let estimate = s.cur_min.min(s.prev_min);
        if d < estimate - MAX_AHEAD_US || d > estimate + MAX_STALE_US {
            let candidate = match s.candidate {
                Some((min, n, first)) if (d - min).abs() <= MAX_AHEAD_US => {
                    (min.min(d), n + 1, first)
                }
                _ => (d, 1, mono_now_us),
            };
            if candidate.1 >= ADOPT_AFTER
                && mono_now_us.saturating_sub(candidate.2) >= ADOPT_SPAN_US
            {
                *s = State::fresh(candidate.0, mono_now_us);
                return Ok(candidate.0);
            }
            s.candidate = Some(candidate);
            self.rejected.fetch_add(1, Ordering::Relaxed);
            return Err(WildTimestamp {
                ahead_us: estimate - d,
            });
        }
        s.candidate = None;
        if mono_now_us.saturating_sub(s.cur_start_mono_us) >= WINDOW_US {
            // A new bucket; after a long silence the old minimum still stands for one window
            // (drift over a pause is µs), so one wild stamp after it cannot take over.
            s.prev_min = s.cur_min;
            s.cur_min = d;
            s.cur_start_mono_us = mono_now_us;
        } else {
            s.cur_min = s.cur_min.min(d);
        }
        Ok(s.cur_min.min(s.prev_min))
    }

    /// FPGA timestamps rejected so far.
    pub fn rejected(&self) -> u64 {
        self.rejected.load(Ordering::Relaxed)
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
            assert!(c.observe(fpga, mono).unwrap() <= offset + 30);
            mono += 10_000;
        }
        assert_eq!(c.estimate_us(), Some(offset + 5));
        let t = 2_000_500_000u64;
        assert!((c.robot_us_to_fpga_s(t) - (t as i64 - offset - 5) as f64 / 1e6).abs() < 1e-9);
    }

    #[test]
    fn window_forgets_an_old_minimum() {
        let c = FpgaClock::new();
        c.observe(0, 1_000).unwrap(); // d = 1000
        c.observe(0, 1_000 + WINDOW_US).unwrap(); // new bucket, d larger (stale by 1 s)
        assert_eq!(c.estimate_us(), Some(1_000));
        // Two windows later the old minimum is gone: the clocks drifted by 6 ms.
        let now = 1_000 + 2 * WINDOW_US + 10;
        c.observe(now as i64 - 7_000, now).unwrap();
        c.observe((now + WINDOW_US) as i64 - 7_000, now + WINDOW_US)
            .unwrap();
        assert_eq!(c.estimate_us(), Some(7_000));
    }

    /// 50 Hz feeds with a true offset; `wild(i)` may replace the i-th FPGA stamp. Returns each
    /// call's result and the robot time it would have fed at.
    fn run(
        n: u64,
        wild: impl Fn(u64, i64) -> Option<i64>,
    ) -> (FpgaClock, Vec<Result<i64, WildTimestamp>>) {
        let c = FpgaClock::new();
        let offset = 5_000_000_000i64;
        let mut out = Vec::new();
        for i in 0..n {
            let mono = 7_000_000_000u64 + i * 20_000;
            let true_fpga = mono as i64 - offset - 40; // read 40 µs before the call
            let fpga = wild(i, true_fpga).unwrap_or(true_fpga);
            out.push(
                c.observe(fpga, mono)
                    .map(|d| fpga + d - (true_fpga + offset + 40)),
            );
        }
        (c, out)
    }

    #[test]
    fn one_wild_stamp_is_rejected_and_spoils_nothing_after_it() {
        for (what, jump_us) in [
            ("3 h ahead", 3 * 3600 * 1_000_000i64),
            ("3 h stale", -3 * 3600 * 1_000_000),
        ] {
            let (c, out) = run(500, |i, t| (i == 100).then_some(t + jump_us));
            assert!(out[100].is_err(), "{what}");
            assert_eq!(c.rejected(), 1, "{what}");
            // Every other call is accepted and converts to the right robot time (error 0..40 µs).
            for (i, r) in out.iter().enumerate().filter(|(i, _)| *i != 100) {
                let err = r.unwrap_or_else(|e| panic!("{what}: call {i} rejected ({e:?})"));
                assert!((-1..=40).contains(&err), "{what}: call {i} off by {err} µs");
            }
        }
    }

    #[test]
    fn a_real_offset_change_is_adopted_after_a_consistent_run() {
        // The FPGA clock restarts (a simulator restart): every stamp from call 100 on is 100 s less.
        let (c, out) = run(200, |i, t| (i >= 100).then_some(t - 100_000_000));
        let rejected = out[100..].iter().take_while(|r| r.is_err()).count();
        assert!(
            rejected >= ADOPT_AFTER as usize - 1 && rejected <= 12,
            "{rejected}"
        );
        assert!(out[100 + rejected..].iter().all(|r| r.is_ok()));
        assert_eq!(c.rejected(), rejected as u64);
    }

    #[test]
    fn a_wild_first_stamp_gives_way_to_the_good_ones() {
        let (_, out) = run(100, |i, t| (i == 0).then_some(t + 3 * 3600 * 1_000_000));
        let rejected = out[1..].iter().take_while(|r| r.is_err()).count();
        assert!(
            rejected <= 12,
            "{rejected} good stamps rejected after a wild first one"
        );
        assert!(
            out[1 + rejected..]
                .iter()
                .all(|r| matches!(r, Ok(e) if (-1..=40).contains(e)))
        );
    }

    #[test]
    fn bad_fpga_times_are_refused() {
        assert_eq!(fpga_s_to_us(1.5), Some(1_500_000));
        for bad in [f64::NAN, f64::INFINITY, -1.0, 1e300] {
            assert_eq!(fpga_s_to_us(bad), None, "{bad}");
        }
    }
}
