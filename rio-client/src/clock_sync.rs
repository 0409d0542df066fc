//! Estimates the offset between a local and a remote monotonic clock from two-way exchanges
//! (NTP / Cristian): the local side sends at `t1`, the remote receives at `t2` and replies at
//! `t3`, the local side receives at `t4`.
//!
//! Each exchange measures two one-way legs, both on mixed clocks: `up = t2 − t1` is the request
//! delay plus the offset, `down = t4 − t3` the reply delay minus the offset. Every disturbance a
//! leg suffers (queueing, a sleeping CPU, a preempted thread, a proxy's jitter) only makes it
//! *longer*, so the estimator works from the fastest leg seen in each direction, separately:
//!
//! - offset = (min up − min down) / 2, with drift removed first (over the newer half of the
//!   history once drift is fitted, so a slope error is extrapolated over half the window). This is
//!   filtering toward minimum delay per leg, which converges much faster than picking the single
//!   exchange with the lowest round trip: that needs *both* legs fast at once, this needs each
//!   leg fast once. It is exact when the two directions' *fastest* trips take equally long;
//!   otherwise it is off by half that asymmetry, which no two-way method can observe.
//! - With at least [`DRIFT_MIN_SPAN_US`] of history the drift (crystals differ by tens of ppm)
//!   is the slope that maximises the detrended floor `min up + min down`: a wrong slope tilts the
//!   two legs' clouds in opposite directions and lowers their floors. With less, drift is 0.
//! - The stated uncertainty is the physical bound, half the floor round trip, combined with how
//!   well the floors are pinned down (the gap to the next-fastest leg).
//! - A new remote session (the peer restarted) or a confirmed clock step resets the estimate, so
//!   a stale offset is never used; late replies from the previous session are refused.
//!
//! Pure and allocation-free: it never reads a clock itself, so it works for any pair of clocks
//! and is deterministic under test. [`fit`] is the same estimate over any slice of exchanges
//! (`phil-latency` fits a whole run with it).

/// Exchanges kept: with the client's two requests per 100 ms round, 51.2 s of history. The
/// window is what pins the drift slope down, and the slope's error times the window is what
/// limits the offset under jitter. Simulated with 2 ms ± 1 ms uniform jitter plus ~40 µs of
/// scheduling noise per leg, the p99 offset error is about 50 µs with 25 s of history and
/// about 30 µs with 50 s. Refitting 1024 exchanges takes ~35 µs on a desktop core.
pub const RING_LEN: usize = 1024;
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

/// What [`ClockSync::add_exchange`] did with an exchange.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SyncEvent {
    /// Added to the history; the estimate was refitted.
    Accepted,
    /// The old estimate was discarded; the estimate now starts from this exchange (and, for a
    /// clock step, the ones that confirmed it).
    Reset {
        /// Why the old estimate was discarded.
        reason: ResetReason,
    },
    /// Not added to the history and the estimate is unchanged (an
    /// [`SyncReject::Inconsistent`] one is held as evidence of a clock step).
    Rejected(SyncReject),
}

/// Why [`ClockSync`] discarded its estimate ([`SyncEvent::Reset`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResetReason {
    /// The remote reported a different session id: it restarted, its clock is another clock.
    NewSession,
    /// Several consecutive exchanges disagreed with the estimate far beyond its uncertainty.
    ClockStep,
}

/// Why an exchange was not used ([`SyncEvent::Rejected`], [`Exchange::new`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SyncReject {
    /// t4 < t1, t3 < t2, or the remote held the request longer than the whole round trip.
    TimeReversed,
    /// The round trip exceeded [`MAX_RTT_US`].
    RttTooLarge,
    /// Disagrees with the estimate beyond its bounds; held back as evidence of a clock step.
    Inconsistent,
    /// A late reply from the remote session before the current one (it restarted since): its
    /// clock is not the current one.
    StaleSession,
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
    /// The remote session the exchanges came from ([`phil_wire::TimeSyncReply::server_session`]).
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

/// One two-way exchange, reduced to what the estimate needs.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Exchange {
    /// Local time halfway through the exchange: where its offset is measured.
    pub t_mid_us: u64,
    /// ((t2 − t1) + (t3 − t4)) / 2: remote − local if both legs took equally long.
    pub offset_us: f64,
    /// Network round trip, (t4 − t1) − (t3 − t2): the remote's hold time excluded.
    pub rtt_us: f64,
}

impl Exchange {
    /// Checks and reduces one exchange: `t1`, `t4` on the local clock, `t2`, `t3` on the remote
    /// clock, all µs.
    pub fn new(t1: u64, t2: u64, t3: u64, t4: u64) -> Result<Exchange, SyncReject> {
        if t4 < t1 || t3 < t2 {
            return Err(SyncReject::TimeReversed);
        }
        let local_span = t4 - t1;
        let remote_hold = t3 - t2;
        if remote_hold > local_span {
            return Err(SyncReject::TimeReversed);
        }
        let rtt = local_span - remote_hold;
        if rtt > MAX_RTT_US {
            return Err(SyncReject::RttTooLarge);
        }
        Ok(Exchange {
            t_mid_us: t1 + local_span / 2,
            offset_us: ((t2 as i128 - t1 as i128) + (t3 as i128 - t4 as i128)) as f64 / 2.0,
            rtt_us: rtt as f64,
        })
    }

    /// Request leg, `t2 − t1` (delay + offset), relative to `o0`.
    fn up(&self, o0: f64) -> f64 {
        self.offset_us - o0 + self.rtt_us / 2.0
    }

    /// Reply leg, `t4 − t3` (delay − offset), relative to `o0`.
    fn down(&self, o0: f64) -> f64 {
        self.rtt_us / 2.0 - (self.offset_us - o0)
    }
}

/// Offset estimator over a fixed ring of recent exchanges. See the module docs.
#[derive(Clone, Debug)]
pub struct ClockSync {
    ring: [Exchange; RING_LEN],
    /// Next slot to write.
    head: usize,
    len: usize,
    session: Option<u32>,
    /// The session before `session`: its late replies are refused.
    previous_session: Option<u32>,
    new_sessions: u32,
    clock_steps: u32,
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
    /// An estimator with no history: no estimate, not synced.
    pub fn new() -> Self {
        Self {
            ring: [Exchange::default(); RING_LEN],
            head: 0,
            len: 0,
            session: None,
            previous_session: None,
            new_sessions: 0,
            clock_steps: 0,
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
        let x = match Exchange::new(t1, t2, t3, t4) {
            Ok(x) => x,
            Err(reason) => return SyncEvent::Rejected(reason),
        };

        match self.session {
            Some(s) if s != server_session => {
                if self.previous_session == Some(server_session) {
                    return SyncEvent::Rejected(SyncReject::StaleSession);
                }
                self.reset();
                self.new_sessions = self.new_sessions.saturating_add(1);
                self.previous_session = Some(s);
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
        self.clock_steps = self.clock_steps.saturating_add(1);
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
        let session = self.session.unwrap_or(0);
        let mut legs = [Legs::default(); RING_LEN];
        let mut hull_up = [Vertex::default(); RING_LEN];
        let mut hull_down = [Vertex::default(); RING_LEN];
        let scratch = Scratch {
            legs: &mut legs,
            hull_up: &mut hull_up,
            hull_down: &mut hull_down,
        };
        self.estimate = fit_in(self.entries(), session, scratch);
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

    /// [`OffsetEstimate::local_to_remote`] with the current estimate; `None` without one.
    pub fn local_to_remote(&self, t_local_us: u64) -> Option<u64> {
        self.estimate.and_then(|e| e.local_to_remote(t_local_us))
    }

    /// [`OffsetEstimate::remote_to_local`] with the current estimate; `None` without one.
    pub fn remote_to_local(&self, t_remote_us: u64) -> Option<u64> {
        self.estimate.and_then(|e| e.remote_to_local(t_remote_us))
    }

    /// Resets so far (new sessions and clock steps).
    pub fn resets(&self) -> u32 {
        self.new_sessions.saturating_add(self.clock_steps)
    }

    /// Resets because the remote restarted (a new session id).
    pub fn new_sessions(&self) -> u32 {
        self.new_sessions
    }

    /// Resets because a clock stepped (on either side: the estimator cannot tell which).
    pub fn clock_steps(&self) -> u32 {
        self.clock_steps
    }

    /// Enough exchanges since the last reset for the estimate to be used.
    pub fn is_synced(&self) -> bool {
        self.len >= MIN_SYNC_EXCHANGES
    }

    /// Exchanges currently held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// No exchange held yet (a reset keeps the exchange that caused it).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The remote session the estimate belongs to.
    pub fn server_session(&self) -> Option<u32> {
        self.session
    }
}

/// The estimate from any set of exchanges (see the module docs), evaluated at the newest one;
/// `None` for an empty slice. Order does not matter. Allocates working space proportional to
/// the slice (the [`ClockSync`] ring's own fit does not).
pub fn fit(exchanges: &[Exchange], server_session: u32) -> Option<OffsetEstimate> {
    let n = exchanges.len();
    let mut legs = vec![Legs::default(); n];
    let mut hull_up = vec![Vertex::default(); n];
    let mut hull_down = vec![Vertex::default(); n];
    fit_in(
        exchanges,
        server_session,
        Scratch {
            legs: &mut legs,
            hull_up: &mut hull_up,
            hull_down: &mut hull_down,
        },
    )
}

fn fit_in(
    exchanges: &[Exchange],
    server_session: u32,
    scratch: Scratch<'_>,
) -> Option<OffsetEstimate> {
    let first = exchanges.first()?;
    let newest = exchanges.iter().map(|e| e.t_mid_us).max().unwrap_or(0);
    let oldest = exchanges.iter().map(|e| e.t_mid_us).min().unwrap_or(0);
    // Work relative to the newest time and one exchange's offset so the sums stay small
    // (absolute offsets between boot clocks can be ~1e11 µs).
    let o0 = first.offset_us;
    let span_us = newest - oldest;

    let drift_fitted = exchanges.len() >= 3 && span_us >= DRIFT_MIN_SPAN_US;
    let slope = if drift_fitted {
        fit_slope(exchanges, newest, o0, scratch)
    } else {
        0.0
    };
    // With drift removed, the floors come from the newer half of the history: a slope error
    // is then extrapolated over at most half the window, which halves its share of the offset
    // error at the price of fewer candidate legs (a good trade whenever the slope is noisy).
    let floors_from = if drift_fitted {
        newest - span_us / 2
    } else {
        oldest
    };
    let recent = exchanges.iter().filter(|e| e.t_mid_us >= floors_from);
    let f = floors(recent, newest, o0, slope);
    let floor_rtt = (f.up + f.down).max(0.0);
    // How far above the true floors the observed ones may sit: the gap to the runner-up leg
    // (0 with a single exchange, which the `floor_rtt / 2` bound then covers alone).
    let gap = |lo: f64, next: f64| if next.is_finite() { next - lo } else { 0.0 };
    let pinning = gap(f.up, f.up_next).hypot(gap(f.down, f.down_next)) / 2.0;
    // Unfitted drift: the offset is an average over the span, so it may be stale by half of it.
    let unmodelled = if drift_fitted {
        0.0
    } else {
        HOLDOVER_PPM * 1e-6 * span_us as f64 / 2.0
    };
    let best_rtt = exchanges
        .iter()
        .map(|e| e.rtt_us)
        .fold(f64::INFINITY, f64::min);
    Some(OffsetEstimate {
        offset_us: o0 + (f.up - f.down) / 2.0,
        t_local_us: newest,
        drift_ppm: slope * 1e6,
        uncertainty_us: (floor_rtt / 2.0).hypot(pinning) + unmodelled,
        best_rtt_us: best_rtt,
        samples: exchanges.len(),
        server_session,
    })
}

/// The fastest and second-fastest detrended legs.
struct Floors {
    up: f64,
    up_next: f64,
    down: f64,
    down_next: f64,
}

/// Leg floors after removing `slope` (µs per µs of local time) around `newest`.
fn floors<'a>(
    exchanges: impl IntoIterator<Item = &'a Exchange>,
    newest: u64,
    o0: f64,
    slope: f64,
) -> Floors {
    let mut f = Floors {
        up: f64::INFINITY,
        up_next: f64::INFINITY,
        down: f64::INFINITY,
        down_next: f64::INFINITY,
    };
    let keep = |lo: &mut f64, next: &mut f64, v: f64| {
        if v < *lo {
            *next = *lo;
            *lo = v;
        } else if v < *next {
            *next = v;
        }
    };
    for e in exchanges {
        let trend = slope * signed_diff(e.t_mid_us, newest);
        keep(&mut f.up, &mut f.up_next, e.up(o0) - trend);
        keep(&mut f.down, &mut f.down_next, e.down(o0) + trend);
    }
    f
}

/// One exchange as two points, (local time relative to the newest exchange, leg), for the
/// drift fit.
#[derive(Clone, Copy, Debug, Default)]
struct Legs {
    x: f64,
    up: f64,
    down: f64,
}

/// A vertex of a lower convex hull.
#[derive(Clone, Copy, Debug, Default)]
struct Vertex {
    x: f64,
    y: f64,
}

/// Working space for [`fit_slope`]: three arrays as long as the exchanges.
struct Scratch<'a> {
    legs: &'a mut [Legs],
    hull_up: &'a mut [Vertex],
    hull_down: &'a mut [Vertex],
}

/// The drift slope that maximises the detrended floor round trip
/// `F(s) = min(up − s·x) + min(down + s·x)`.
///
/// `F` is concave and piecewise linear: `min(up − s·x)` is the lower convex hull of the
/// (x, up) points seen along direction `s`, and its derivative is −x of the hull vertex a line
/// of slope `s` touches (same for the down leg, mirrored). So the maximum is found exactly by
/// walking both hulls' edges in order of slope until `F′` turns negative: O(n log n), no search
/// tolerance. Where the maximum is a plateau (one exchange fastest on both legs), its middle is
/// taken. Clamped to ±[`MAX_DRIFT_PPM`].
fn fit_slope(exchanges: &[Exchange], newest: u64, o0: f64, scratch: Scratch<'_>) -> f64 {
    let n = exchanges.len();
    let legs = &mut scratch.legs[..n];
    for (l, e) in legs.iter_mut().zip(exchanges) {
        *l = Legs {
            x: signed_diff(e.t_mid_us, newest),
            up: e.up(o0),
            down: e.down(o0),
        };
    }
    legs.sort_unstable_by(|a, b| a.x.total_cmp(&b.x));
    let p = lower_hull(legs.iter().map(|l| (l.x, l.up)), scratch.hull_up);
    let q = lower_hull(legs.iter().map(|l| (l.x, l.down)), scratch.hull_down);
    let max = MAX_DRIFT_PPM * 1e-6;
    if p.is_empty() || q.is_empty() {
        return 0.0;
    }
    let edge = |h: &[Vertex], i: usize| (h[i + 1].y - h[i].y) / (h[i + 1].x - h[i].x);
    // At s → −∞ the up floor is set by the oldest hull vertex, the down floor by the newest.
    let (mut v, mut w) = (0usize, q.len() - 1);
    let mut left = f64::NEG_INFINITY;
    let best = loop {
        // Next slopes where the touching vertex changes, on either hull.
        let next_p = if v + 1 < p.len() {
            edge(p, v)
        } else {
            f64::INFINITY
        };
        let next_q = if w > 0 {
            -edge(q, w - 1)
        } else {
            f64::INFINITY
        };
        let right = next_p.min(next_q);
        let derivative = q[w].x - p[v].x;
        if derivative < 0.0 {
            break left; // F rose up to `left` and falls after it
        }
        if derivative == 0.0 {
            break (left.max(-max) + right.min(max)) / 2.0; // a plateau
        }
        if right == f64::INFINITY {
            break f64::INFINITY;
        }
        if next_p == right {
            v += 1;
        }
        if next_q == right {
            w -= 1;
        }
        left = right;
    };
    best.clamp(-max, max)
}

/// Lower convex hull of points sorted by x (for equal x only the lowest counts), into `out`.
fn lower_hull(points: impl Iterator<Item = (f64, f64)>, out: &mut [Vertex]) -> &[Vertex] {
    let mut len = 0usize;
    for (x, y) in points {
        if len > 0 && out[len - 1].x == x {
            if y >= out[len - 1].y {
                continue;
            }
            len -= 1;
        }
        while len >= 2 {
            let (o, a) = (out[len - 2], out[len - 1]);
            let cross = (a.x - o.x) * (y - o.y) - (a.y - o.y) * (x - o.x);
            if cross > 0.0 {
                break;
            }
            len -= 1;
        }
        out[len] = Vertex { x, y };
        len += 1;
    }
    &out[..len]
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

    /// Uniform in [lo, hi).
    fn uniform(rng: &mut Lcg, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * rng.next()
    }

    /// The client's pattern (two requests 300 µs apart every 100 ms) through a path with
    /// 2 ms ± 1 ms uniform jitter on each leg and 5 % loss each way; returns |offset error| of
    /// the estimate and of the best single exchange (the lowest round trip), µs.
    fn jittered_run(seed: u64, remote: Remote, duration_us: u64) -> (f64, f64) {
        let mut cs = ClockSync::new();
        let mut rng = Lcg(seed);
        let mut t = START_US;
        let mut best = (f64::INFINITY, 0.0);
        let mut k = 0u64;
        while t < START_US + duration_us {
            let up = uniform(&mut rng, 1000.0, 3000.0);
            let down = uniform(&mut rng, 1000.0, 3000.0);
            let lost = rng.next() < 0.05 || rng.next() < 0.05;
            if !lost {
                exchange(&mut cs, remote, t, up, 5.0, down, 1);
                let x = Exchange::new(
                    t,
                    remote.at(t as f64 + up),
                    remote.at(t as f64 + up + 5.0),
                    (t as f64 + up + 5.0 + down).round() as u64,
                )
                .unwrap();
                if x.rtt_us < best.0 {
                    best = (x.rtt_us, x.offset_us - remote.true_offset(x.t_mid_us));
                }
            }
            k += 1;
            t += if k % 2 == 1 { 300 } else { 99_700 };
        }
        let est = cs.estimate().unwrap();
        let err = est.offset_us - remote.true_offset(est.t_local_us);
        assert!(est.uncertainty_us >= err.abs(), "{est:?} error {err}");
        (err.abs(), best.1.abs())
    }

    #[test]
    fn symmetric_jitter_converges_from_each_legs_floor() {
        // Two crystals 50 ppm apart; 40 s of history.
        let remote = Remote {
            offset_us: 1e9,
            drift_ppm: 50.0,
        };
        let (mut ours, mut single) = (Vec::new(), Vec::new());
        for seed in 1..=20 {
            let (e, b) = jittered_run(seed, remote, 40_000_000);
            ours.push(e);
            single.push(b);
        }
        ours.sort_by(f64::total_cmp);
        single.sort_by(f64::total_cmp);
        // A single both-legs-fast exchange is rare; each leg being fast once is not.
        assert!(ours[10] < 15.0, "median error {} µs: {ours:?}", ours[10]);
        assert!(ours[19] < 60.0, "worst error {} µs: {ours:?}", ours[19]);
        assert!(
            single[10] > 2.0 * ours[10],
            "lowest-RTT exchange median {} µs vs {} µs",
            single[10],
            ours[10]
        );
        let est = {
            let mut cs = ClockSync::new();
            let mut rng = Lcg(99);
            for i in 0..400u64 {
                let j = uniform(&mut rng, 0.0, 2000.0);
                exchange(
                    &mut cs,
                    remote,
                    START_US + i * 50_000,
                    1000.0 + j,
                    5.0,
                    1000.0,
                    1,
                );
            }
            cs.estimate().unwrap()
        };
        assert!((est.drift_ppm - 50.0).abs() < 0.5, "{est:?}");
    }

    #[test]
    fn late_reply_from_the_previous_session_is_refused() {
        let a = Remote {
            offset_us: 5_000.0,
            drift_ppm: 0.0,
        };
        let b = Remote {
            offset_us: 7_000_000.0,
            drift_ppm: 0.0,
        };
        let mut cs = ClockSync::new();
        let mut t = START_US;
        for _ in 0..5 {
            exchange(&mut cs, a, t, 40.0, 5.0, 40.0, 1);
            t += 10_000;
        }
        assert!(matches!(
            exchange(&mut cs, b, t, 40.0, 5.0, 40.0, 2),
            SyncEvent::Reset { .. }
        ));
        // A reply of the old session that the network held back: no flip back to its clock.
        t += 10_000;
        assert_eq!(
            exchange(&mut cs, a, t, 40.0, 5.0, 40.0, 1),
            SyncEvent::Rejected(SyncReject::StaleSession)
        );
        assert!((cs.estimate().unwrap().offset_us - 7_000_000.0).abs() < 1.0);
        assert_eq!(
            (cs.new_sessions(), cs.clock_steps(), cs.resets()),
            (1, 0, 1)
        );
        // A third session is new again, and counted.
        assert!(matches!(
            exchange(&mut cs, a, t + 10_000, 40.0, 5.0, 40.0, 3),
            SyncEvent::Reset {
                reason: ResetReason::NewSession
            }
        ));
        assert_eq!(cs.new_sessions(), 2);
    }

    #[test]
    fn fit_over_a_slice_matches_the_ring() {
        let remote = Remote {
            offset_us: -3e9,
            drift_ppm: -20.0,
        };
        let mut cs = ClockSync::new();
        let mut all = Vec::new();
        let mut rng = Lcg(5);
        for i in 0..300u64 {
            let t1 = START_US + i * 20_000;
            let (up, down) = (30.0 + 40.0 * rng.next(), 30.0 + 40.0 * rng.next());
            let t2 = remote.at(t1 as f64 + up);
            let t3 = remote.at(t1 as f64 + up + 4.0);
            let t4 = (t1 as f64 + up + 4.0 + down).round() as u64;
            cs.add_exchange(t1, t2, t3, t4, 9);
            all.push(Exchange::new(t1, t2, t3, t4).unwrap());
        }
        // Reversed order: order must not matter.
        all.reverse();
        let ring = cs.estimate().unwrap();
        let slice = fit(&all, 9).unwrap();
        assert!(
            (ring.offset_us - slice.offset_us).abs() < 1e-6,
            "{ring:?} {slice:?}"
        );
        assert!((ring.drift_ppm - slice.drift_ppm).abs() < 1e-9);
        assert!((ring.drift_ppm + 20.0).abs() < 1.0, "{ring:?}");
        assert_eq!(fit(&[], 1), None);
        assert_eq!(
            Exchange::new(10, 5, 4, 20),
            Err(SyncReject::TimeReversed),
            "t3 before t2"
        );
    }
}
