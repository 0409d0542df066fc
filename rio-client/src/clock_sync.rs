//! Estimates the offset between a local and a remote monotonic clock from two-way exchanges
//! (NTP / Cristian): the local side sends at `t1`, the remote receives at `t2` and replies at
//! `t3`, the local side receives at `t4`.
//!
//! - offset_i = ((t2 − t1) + (t3 − t4)) / 2 is exact when both network legs take equally long,
//!   and off by at most rtt_i / 2 otherwise, where rtt_i = (t4 − t1) − (t3 − t2). So exchanges
//!   with a low round trip are trusted more: the estimate uses only those near the minimum RTT.
//! - With at least [`DRIFT_MIN_SPAN_US`] of history the offset is fitted against local time by
//!   weighted least squares (crystals drift tens of ppm); with less, it is a weighted mean.
//! - A new remote session (the peer restarted) or a confirmed clock step resets the estimate, so
//!   a stale offset is never used.
//!
//! Pure and allocation-free: it never reads a clock itself, so it works for any pair of clocks
//! and is deterministic under test.

/// Exchanges kept: with the client's two requests per 100 ms round, 6.4 s of history.
pub const RING_LEN: usize = 128;
/// Accepted exchanges (since the last reset) before [`ClockSync::is_synced`].
pub const MIN_SYNC_EXCHANGES: usize = 4;
/// History needed before drift is fitted: over shorter spans timing noise dominates the slope.
pub const DRIFT_MIN_SPAN_US: u64 = 2_000_000;
/// Round trips longer than this carry no useful information.
pub const MAX_RTT_US: u64 = 1_000_000;
/// Drift beyond this is not a crystal; the fit is clamped.
pub const MAX_DRIFT_PPM: f64 = 500.0;
/// How fast the uncertainty grows away from the newest exchange (unmodelled drift wander).
pub const HOLDOVER_PPM: f64 = 20.0;
/// Consecutive inconsistent exchanges that confirm a clock step.
pub const STEP_CONFIRM: usize = 3;
/// Extra slack before an exchange counts as inconsistent, so ordinary scheduling noise never
/// triggers a reset.
pub const STEP_MARGIN_US: f64 = 100.0;
/// Exchanges with rtt ≤ min_rtt + max(this, half the spread to the 25th percentile) are used.
const SELECT_SLACK_US: f64 = 50.0;
/// Weight of an exchange is 1 / (1 + (rtt − min_rtt) / this)².
const WEIGHT_SCALE_US: f64 = 10.0;

/// What [`ClockSync::add_exchange`] did with an exchange.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SyncEvent {
    Accepted,
    /// The old estimate was discarded; the estimate now starts from this exchange (and, for a
    /// clock step, the ones that confirmed it).
    Reset {
        reason: ResetReason,
    },
    Rejected(SyncReject),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResetReason {
    /// The remote reported a different session id: it restarted, its clock is another clock.
    NewSession,
    /// Several consecutive exchanges disagreed with the estimate far beyond its uncertainty.
    ClockStep,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SyncReject {
    /// t4 < t1, t3 < t2, or the remote held the request longer than the whole round trip.
    TimeReversed,
    /// The round trip exceeded [`MAX_RTT_US`].
    RttTooLarge,
    /// Disagrees with the estimate beyond its bounds; held back as evidence of a clock step.
    Inconsistent,
}

/// A fitted offset model: `remote = local + offset_us + drift_ppm·1e-6·(local − t_local_us)`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OffsetEstimate {
    /// remote − local at `t_local_us`, µs.
    pub offset_us: f64,
    /// The local time `offset_us` refers to: the newest exchange (the estimator's "now").
    pub t_local_us: u64,
    /// Remote rate relative to local, parts per million (0 until drift can be fitted).
    pub drift_ppm: f64,
    /// About one standard deviation of `offset_us` at `t_local_us`, µs.
    pub uncertainty_us: f64,
    /// Lowest round trip in the history, µs.
    pub best_rtt_us: f64,
    /// Exchanges the estimate was computed from.
    pub samples: usize,
    pub server_session: u32,
}

impl OffsetEstimate {
    /// remote − local at local time `t_local_us`, drift applied.
    pub fn offset_at(&self, t_local_us: u64) -> f64 {
        self.offset_us + self.drift_ppm * 1e-6 * signed_diff(t_local_us, self.t_local_us)
    }

    /// The uncertainty grows with distance from the newest exchange.
    pub fn uncertainty_at(&self, t_local_us: u64) -> f64 {
        self.uncertainty_us + HOLDOVER_PPM * 1e-6 * signed_diff(t_local_us, self.t_local_us).abs()
    }

    /// Local time → remote time, `None` if it would fall outside `u64`.
    pub fn local_to_remote(&self, t_local_us: u64) -> Option<u64> {
        let remote = t_local_us as f64 + self.offset_at(t_local_us);
        to_u64(remote)
    }

    /// Remote time → local time (inverts [`Self::local_to_remote`], drift included).
    pub fn remote_to_local(&self, t_remote_us: u64) -> Option<u64> {
        let ref_remote = self.t_local_us as f64 + self.offset_us;
        let rate = 1.0 + self.drift_ppm * 1e-6;
        let local = self.t_local_us as f64 + (t_remote_us as f64 - ref_remote) / rate;
        to_u64(local)
    }
}

fn signed_diff(a: u64, b: u64) -> f64 {
    (a as i128 - b as i128) as f64
}

fn to_u64(v: f64) -> Option<u64> {
    let r = v.round();
    // u64::MAX as f64 rounds up to 2^64, so `<` keeps the cast exact-or-saturating-free.
    (r.is_finite() && r >= 0.0 && r < u64::MAX as f64).then_some(r as u64)
}

#[derive(Clone, Copy, Debug, Default)]
struct Exchange {
    /// Local time halfway through the exchange: where offset_i is measured.
    t_mid_us: u64,
    offset_us: f64,
    rtt_us: f64,
}

/// Offset estimator over a fixed ring of recent exchanges. See the module docs.
#[derive(Clone, Debug)]
pub struct ClockSync {
    ring: [Exchange; RING_LEN],
    /// Next slot to write.
    head: usize,
    len: usize,
    session: Option<u32>,
    resets: u32,
    suspects: [Exchange; STEP_CONFIRM],
    n_suspects: usize,
    estimate: Option<OffsetEstimate>,
}

impl Default for ClockSync {
    fn default() -> Self {
        Self::new()
    }
}

impl ClockSync {
    pub fn new() -> Self {
        Self {
            ring: [Exchange::default(); RING_LEN],
            head: 0,
            len: 0,
            session: None,
            resets: 0,
            suspects: [Exchange::default(); STEP_CONFIRM],
            n_suspects: 0,
            estimate: None,
        }
    }

    /// Adds one exchange. `t1`, `t4` on the local clock, `t2`, `t3` on the remote clock, all µs.
    pub fn add_exchange(
        &mut self,
        t1: u64,
        t2: u64,
        t3: u64,
        t4: u64,
        server_session: u32,
    ) -> SyncEvent {
        if t4 < t1 || t3 < t2 {
            return SyncEvent::Rejected(SyncReject::TimeReversed);
        }
        let local_span = t4 - t1;
        let remote_hold = t3 - t2;
        if remote_hold > local_span {
            return SyncEvent::Rejected(SyncReject::TimeReversed);
        }
        let rtt = local_span - remote_hold;
        if rtt > MAX_RTT_US {
            return SyncEvent::Rejected(SyncReject::RttTooLarge);
        }
        let x = Exchange {
            t_mid_us: t1 + local_span / 2,
            offset_us: ((t2 as i128 - t1 as i128) + (t3 as i128 - t4 as i128)) as f64 / 2.0,
            rtt_us: rtt as f64,
        };

        match self.session {
            Some(s) if s != server_session => {
                self.reset();
                self.session = Some(server_session);
                self.push(x);
                self.refit();
                return SyncEvent::Reset {
                    reason: ResetReason::NewSession,
                };
            }
            Some(_) => {}
            None => self.session = Some(server_session),
        }

        if self.is_synced()
            && let Some(est) = self.estimate
        {
            let err = (x.offset_us - est.offset_at(x.t_mid_us)).abs();
            // The true offset lies within ±rtt/2 of this exchange's offset; if the estimate is
            // far outside that, either this exchange or the estimate is wrong.
            let allowed = 3.0 * est.uncertainty_at(x.t_mid_us) + x.rtt_us / 2.0 + STEP_MARGIN_US;
            if err > allowed {
                return self.suspect(x);
            }
        }
        self.n_suspects = 0;
        self.push(x);
        self.refit();
        SyncEvent::Accepted
    }

    /// Holds an inconsistent exchange; enough of them in a row that agree with each other are a
    /// clock step.
    fn suspect(&mut self, x: Exchange) -> SyncEvent {
        self.suspects[self.n_suspects] = x;
        self.n_suspects += 1;
        if self.n_suspects < STEP_CONFIRM {
            return SyncEvent::Rejected(SyncReject::Inconsistent);
        }
        let held = &self.suspects[..STEP_CONFIRM];
        let (lo, hi, max_rtt) = held.iter().fold(
            (f64::INFINITY, f64::NEG_INFINITY, 0.0f64),
            |(lo, hi, r), s| (lo.min(s.offset_us), hi.max(s.offset_us), r.max(s.rtt_us)),
        );
        if hi - lo > max_rtt + STEP_MARGIN_US {
            // Scattered garbage rather than a step: forget the oldest and keep watching.
            self.suspects.copy_within(1.., 0);
            self.n_suspects = STEP_CONFIRM - 1;
            return SyncEvent::Rejected(SyncReject::Inconsistent);
        }
        let held = self.suspects;
        self.reset();
        for s in held {
            self.push(s);
        }
        self.refit();
        SyncEvent::Reset {
            reason: ResetReason::ClockStep,
        }
    }

    fn reset(&mut self) {
        self.head = 0;
        self.len = 0;
        self.n_suspects = 0;
        self.estimate = None;
        self.resets = self.resets.saturating_add(1);
    }

    fn push(&mut self, x: Exchange) {
        self.ring[self.head] = x;
        self.head = (self.head + 1) % RING_LEN;
        self.len = (self.len + 1).min(RING_LEN);
    }

    fn entries(&self) -> &[Exchange] {
        // Until the ring wraps, entries are 0..len; afterwards all slots are live.
        &self.ring[..self.len]
    }

    fn refit(&mut self) {
        let entries = self.entries();
        let n = entries.len();
        if n == 0 {
            self.estimate = None;
            return;
        }
        let mut rtts = [0.0f64; RING_LEN];
        for (r, e) in rtts.iter_mut().zip(entries) {
            *r = e.rtt_us;
        }
        let rtts = &mut rtts[..n];
        rtts.sort_unstable_by(f64::total_cmp);
        let min_rtt = rtts[0];
        let p25 = rtts[n / 4];
        let threshold = min_rtt + SELECT_SLACK_US.max(0.5 * (p25 - min_rtt));

        let newest = entries.iter().map(|e| e.t_mid_us).max().unwrap_or(0);
        // Work relative to the newest time and the best exchange's offset so the sums stay small
        // (absolute offsets between boot clocks can be ~1e11 µs).
        let o0 = entries
            .iter()
            .find(|e| e.rtt_us == min_rtt)
            .map_or(0.0, |e| e.offset_us);
        let weight = |e: &Exchange| {
            let k = 1.0 + (e.rtt_us - min_rtt) / WEIGHT_SCALE_US;
            1.0 / (k * k)
        };
        let selected = || entries.iter().filter(|e| e.rtt_us <= threshold);

        let (mut sw, mut swt, mut swo, mut count) = (0.0, 0.0, 0.0, 0usize);
        let (mut t_lo, mut t_hi) = (u64::MAX, 0u64);
        for e in selected() {
            let w = weight(e);
            sw += w;
            swt += w * signed_diff(e.t_mid_us, newest);
            swo += w * (e.offset_us - o0);
            t_lo = t_lo.min(e.t_mid_us);
            t_hi = t_hi.max(e.t_mid_us);
            count += 1;
        }
        let tm = swt / sw;
        let om = swo / sw;

        let mut slope = 0.0;
        if count >= 3 && t_hi - t_lo >= DRIFT_MIN_SPAN_US {
            let (mut stt, mut sto) = (0.0, 0.0);
            for e in selected() {
                let w = weight(e);
                let dt = signed_diff(e.t_mid_us, newest) - tm;
                stt += w * dt * dt;
                sto += w * dt * (e.offset_us - o0 - om);
            }
            if stt > 0.0 {
                let max = MAX_DRIFT_PPM * 1e-6;
                slope = (sto / stt).clamp(-max, max);
            }
        }

        let mut swr = 0.0;
        for e in selected() {
            let dt = signed_diff(e.t_mid_us, newest) - tm;
            let r = e.offset_us - o0 - om - slope * dt;
            swr += weight(e) * r * r;
        }
        let scatter = (swr / sw).sqrt();

        self.estimate = Some(OffsetEstimate {
            // Evaluate the line at the newest exchange (dt = 0 − tm from the centroid).
            offset_us: o0 + om - slope * tm,
            t_local_us: newest,
            drift_ppm: slope * 1e6,
            uncertainty_us: (min_rtt / 2.0).hypot(scatter),
            best_rtt_us: min_rtt,
            samples: count,
            server_session: self.session.unwrap_or(0),
        });
    }

    /// The current estimate (at the newest exchange), if any exchange has been accepted since
    /// the last reset. Check [`Self::is_synced`] before trusting it.
    pub fn estimate(&self) -> Option<OffsetEstimate> {
        self.estimate
    }

    /// remote − local at `t_local_us`, drift applied.
    pub fn offset_at(&self, t_local_us: u64) -> Option<f64> {
        self.estimate.map(|e| e.offset_at(t_local_us))
    }

    pub fn local_to_remote(&self, t_local_us: u64) -> Option<u64> {
        self.estimate.and_then(|e| e.local_to_remote(t_local_us))
    }

    pub fn remote_to_local(&self, t_remote_us: u64) -> Option<u64> {
        self.estimate.and_then(|e| e.remote_to_local(t_remote_us))
    }

    /// Resets so far (new sessions and clock steps).
    pub fn resets(&self) -> u32 {
        self.resets
    }

    /// Enough exchanges since the last reset for the estimate to be used.
    pub fn is_synced(&self) -> bool {
        self.len >= MIN_SYNC_EXCHANGES
    }

    /// Exchanges currently held.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The remote session the estimate belongs to.
    pub fn server_session(&self) -> Option<u32> {
        self.session
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic pseudo-random numbers in [0, 1), so tests need no dependency.
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// A remote clock: `remote = offset + local · (1 + drift)`.
    #[derive(Clone, Copy)]
    struct Remote {
        offset_us: f64,
        drift_ppm: f64,
    }
    impl Remote {
        fn at(&self, local_us: f64) -> u64 {
            (self.offset_us + local_us * (1.0 + self.drift_ppm * 1e-6)).round() as u64
        }
        fn true_offset(&self, local_us: u64) -> f64 {
            self.offset_us + local_us as f64 * self.drift_ppm * 1e-6
        }
    }

    /// One exchange starting at local time `t1` with the given leg delays and remote hold.
    fn exchange(
        cs: &mut ClockSync,
        remote: Remote,
        t1: u64,
        up_us: f64,
        hold_us: f64,
        down_us: f64,
        session: u32,
    ) -> SyncEvent {
        let t2_local = t1 as f64 + up_us;
        let t3_local = t2_local + hold_us;
        let t4 = (t3_local + down_us).round() as u64;
        cs.add_exchange(t1, remote.at(t2_local), remote.at(t3_local), t4, session)
    }

    const START_US: u64 = 5_000_000_000; // 5000 s after the local boot

    #[test]
    fn constant_offset_symmetric_delay() {
        let remote = Remote {
            offset_us: 123_456_789.0,
            drift_ppm: 0.0,
        };
        let mut cs = ClockSync::new();
        assert!(!cs.is_synced());
        assert_eq!(cs.estimate(), None);
        for i in 0..MIN_SYNC_EXCHANGES as u64 {
            assert!(!cs.is_synced());
            let ev = exchange(&mut cs, remote, START_US + i * 10_000, 40.0, 5.0, 40.0, 7);
            assert_eq!(ev, SyncEvent::Accepted);
        }
        assert!(cs.is_synced());
        let est = cs.estimate().unwrap();
        assert!((est.offset_us - 123_456_789.0).abs() <= 1.0, "{est:?}");
        assert!((est.best_rtt_us - 80.0).abs() <= 1.0);
        assert!(est.uncertainty_us <= 41.0 && est.uncertainty_us >= 39.0);
        assert_eq!(est.server_session, 7);
        let t = START_US + 50_000;
        let r = cs.local_to_remote(t).unwrap();
        assert!(r.abs_diff(t + 123_456_789) <= 1);
        assert_eq!(cs.remote_to_local(r), Some(t));
    }

    #[test]
    fn drift_is_fitted() {
        let remote = Remote {
            offset_us: -2_000_000_000.0,
            drift_ppm: 50.0,
        };
        let mut cs = ClockSync::new();
        let mut rng = Lcg(1);
        let mut t = START_US;
        for _ in 0..RING_LEN * 2 {
            let j = rng.next() * 20.0;
            exchange(&mut cs, remote, t, 30.0 + j, 5.0, 30.0 + j, 1);
            t += 100_000;
        }
        let est = cs.estimate().unwrap();
        assert!((est.drift_ppm - 50.0).abs() < 2.0, "{est:?}");
        let now = t;
        let err = cs.offset_at(now).unwrap() - remote.true_offset(now);
        assert!(err.abs() < 5.0, "offset error {err} µs, {est:?}");
        // Round trip through both conversions, drift included.
        let r = cs.local_to_remote(now).unwrap();
        assert!(cs.remote_to_local(r).unwrap().abs_diff(now) <= 1);
        assert!(
            cs.remote_to_local(remote.at(now as f64))
                .unwrap()
                .abs_diff(now)
                <= 5
        );
    }

    #[test]
    fn one_sided_jitter_is_mostly_ignored() {
        // The request leg is delayed by up to 2 ms, the reply leg never: a plain average of the
        // exchanges would be off by ~500 µs. Low-RTT selection keeps the error near the floor.
        let remote = Remote {
            offset_us: 1_000_000.0,
            drift_ppm: 0.0,
        };
        let mut cs = ClockSync::new();
        let mut rng = Lcg(2);
        let mut t = START_US;
        let mut naive = 0.0;
        for i in 0..RING_LEN {
            let extra = if i % 8 == 0 { 0.0 } else { rng.next() * 2000.0 };
            exchange(&mut cs, remote, t, 50.0 + extra, 5.0, 50.0, 1);
            naive += extra / 2.0;
            t += 100_000;
        }
        naive /= RING_LEN as f64;
        assert!(naive > 300.0);
        let est = cs.estimate().unwrap();
        let err = est.offset_us - remote.true_offset(est.t_local_us);
        assert!(err.abs() < 10.0, "error {err} µs, {est:?}");
    }

    #[test]
    fn large_rtt_outliers_do_not_move_the_estimate() {
        let remote = Remote {
            offset_us: 777.0,
            drift_ppm: 0.0,
        };
        let mut cs = ClockSync::new();
        let mut t = START_US;
        for i in 0..RING_LEN * 2 {
            // Every fifth exchange crawls (50 ms up), or exceeds the RTT limit entirely.
            let up = match i % 10 {
                5 => 50_000.0,
                9 => 2_000_000.0,
                _ => 40.0,
            };
            let ev = exchange(&mut cs, remote, t, up, 5.0, 40.0, 1);
            if i % 10 == 9 {
                assert_eq!(ev, SyncEvent::Rejected(SyncReject::RttTooLarge));
            } else {
                assert_ne!(ev, SyncEvent::Rejected(SyncReject::TimeReversed));
            }
            t += 100_000;
        }
        let est = cs.estimate().unwrap();
        assert!((est.offset_us - 777.0).abs() < 2.0, "{est:?}");
        assert!(est.drift_ppm.abs() < 1.0);
        assert_eq!(cs.resets(), 0);
    }

    #[test]
    fn impossible_exchanges_are_rejected() {
        let mut cs = ClockSync::new();
        let rev = SyncEvent::Rejected(SyncReject::TimeReversed);
        assert_eq!(cs.add_exchange(100, 10, 20, 50, 1), rev); // t4 < t1
        assert_eq!(cs.add_exchange(100, 30, 20, 150, 1), rev); // t3 < t2
        assert_eq!(cs.add_exchange(100, 0, 60, 150, 1), rev); // hold 60 > span 50
        assert!(cs.is_empty());
        assert_eq!(
            cs.add_exchange(100, 1000, 1010, 150, 1),
            SyncEvent::Accepted
        );
        assert_eq!(
            cs.add_exchange(u64::MAX - 10, 0, 0, u64::MAX, 1),
            SyncEvent::Accepted
        );
    }

    #[test]
    fn new_session_resets() {
        let a = Remote {
            offset_us: 5_000.0,
            drift_ppm: 0.0,
        };
        let b = Remote {
            offset_us: -9_000_000.0,
            drift_ppm: 0.0,
        };
        let mut cs = ClockSync::new();
        let mut t = START_US;
        for _ in 0..10 {
            exchange(&mut cs, a, t, 40.0, 5.0, 40.0, 11);
            t += 10_000;
        }
        assert!(cs.is_synced());
        let ev = exchange(&mut cs, b, t, 40.0, 5.0, 40.0, 12);
        assert_eq!(
            ev,
            SyncEvent::Reset {
                reason: ResetReason::NewSession
            }
        );
        assert_eq!(cs.resets(), 1);
        assert!(!cs.is_synced());
        // No trace of the old offset.
        let est = cs.estimate().unwrap();
        assert!((est.offset_us + 9_000_000.0).abs() < 1.0);
        assert_eq!(est.server_session, 12);
        assert_eq!(cs.server_session(), Some(12));
        for _ in 0..3 {
            t += 10_000;
            assert_eq!(
                exchange(&mut cs, b, t, 40.0, 5.0, 40.0, 12),
                SyncEvent::Accepted
            );
        }
        assert!(cs.is_synced());
    }

    #[test]
    fn clock_step_is_detected_after_confirmation() {
        let before = Remote {
            offset_us: 1_000.0,
            drift_ppm: 0.0,
        };
        let after = Remote {
            offset_us: 1_000.0 + 20_000.0,
            drift_ppm: 0.0,
        };
        let mut cs = ClockSync::new();
        let mut t = START_US;
        for _ in 0..20 {
            exchange(&mut cs, before, t, 40.0, 5.0, 40.0, 3);
            t += 100_000;
        }
        // A single wild exchange is rejected and forgotten.
        t += 100_000;
        assert_eq!(
            exchange(&mut cs, after, t, 40.0, 5.0, 40.0, 3),
            SyncEvent::Rejected(SyncReject::Inconsistent)
        );
        t += 100_000;
        assert_eq!(
            exchange(&mut cs, before, t, 40.0, 5.0, 40.0, 3),
            SyncEvent::Accepted
        );
        assert_eq!(cs.resets(), 0);
        // A real step: STEP_CONFIRM in a row.
        for i in 0..STEP_CONFIRM {
            t += 100_000;
            let ev = exchange(&mut cs, after, t, 40.0, 5.0, 40.0, 3);
            if i + 1 < STEP_CONFIRM {
                assert_eq!(ev, SyncEvent::Rejected(SyncReject::Inconsistent));
            } else {
                assert_eq!(
                    ev,
                    SyncEvent::Reset {
                        reason: ResetReason::ClockStep
                    }
                );
            }
        }
        assert_eq!(cs.resets(), 1);
        let est = cs.estimate().unwrap();
        assert!((est.offset_us - 21_000.0).abs() < 1.0, "{est:?}");
        assert_eq!(cs.len(), STEP_CONFIRM);
        t += 100_000;
        assert_eq!(
            exchange(&mut cs, after, t, 40.0, 5.0, 40.0, 3),
            SyncEvent::Accepted
        );
        assert!(cs.is_synced());
    }

    #[test]
    fn ring_wraps_without_growth() {
        let remote = Remote {
            offset_us: 0.0,
            drift_ppm: 0.0,
        };
        let mut cs = ClockSync::new();
        for i in 0..10_000u64 {
            exchange(&mut cs, remote, START_US + i * 10_000, 40.0, 5.0, 40.0, 1);
        }
        assert_eq!(cs.len(), RING_LEN);
        assert!(cs.estimate().unwrap().offset_us.abs() < 1.0);
    }
}
