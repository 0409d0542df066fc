//! The measuring side of `phil-latency`: one thread sends probes on a fixed schedule and, between
//! sends, waits for replies (stamping t4 the moment `recv` returns), like a bare ping-pong does:
//! no hand-over between threads adds to what is measured. Every first reply goes to the same
//! [`ClockSync`] estimator the rio-client runs.
//!
//! Local times (t1, t4) are this host's `CLOCK_MONOTONIC` (`phil_rio::monotonic_us`, the robot
//! clock when run on the roboRIO); remote times (t2, t3) are the responder's clock.

use std::io::{IsTerminal, Write};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use phil_rio::clock_sync::{
    ClockSync, Exchange, OffsetEstimate, ResetReason, STEP_CONFIRM, SyncEvent, SyncReject,
};
use phil_rio::monotonic_us;
use phil_wire::{MAX_DATAGRAM_BYTES, RejectCounters, TeamKey};

use super::probe::{
    MIN_PROBE_BYTES, NotAReply, PAD_EXCHANGE, ProbeHeader, encode_probe, parse_reply, team_filter,
};

/// Most probes one run may send: 2.8 h at 100 Hz, about 200 MB of records and fit.
pub const MAX_COUNT: u32 = 1_000_000;
/// Highest probe rate: beyond this the sender's own timing dominates.
pub const MAX_RATE_HZ: f64 = 20_000.0;
/// With no reply at all for this long, say what usually causes it.
const NO_REPLY_HINT_US: u64 = 1_500_000;

/// What to measure.
#[derive(Clone, Debug, PartialEq)]
pub struct ProbeOptions {
    pub target: SocketAddr,
    /// Local address to send from (default any interface, any port).
    pub bind: SocketAddr,
    pub count: u32,
    pub rate_hz: f64,
    /// Request datagram size, bytes.
    pub size_bytes: usize,
    /// Team number in the probes' header; 0 passes a gateway with the default `team = 0`.
    pub team: u16,
    /// The team key of a gateway that has one (`team_key` in its config): probes carry its MAC
    /// and only replies whose MAC verifies count. A keyed gateway drops unkeyed probes.
    pub key: Option<TeamKey>,
    /// How long to wait for late replies after the last probe.
    pub timeout_us: u64,
    /// Print a progress line on stderr.
    pub progress: bool,
}

impl ProbeOptions {
    pub fn validate(&self) -> Result<()> {
        if self.count == 0 || self.count > MAX_COUNT {
            bail!("--count must be between 1 and {MAX_COUNT}");
        }
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= MAX_RATE_HZ) {
            bail!("--rate must be more than 0 and at most {MAX_RATE_HZ} Hz");
        }
        if !(MIN_PROBE_BYTES..=MAX_DATAGRAM_BYTES).contains(&self.size_bytes) {
            bail!(
                "--size must be between {MIN_PROBE_BYTES} and {MAX_DATAGRAM_BYTES} bytes \
                 (phil's datagrams stay under the path MTU)"
            );
        }
        if u32::from(self.team) > u32::from(phil_wire::frc::MAX_TEAM) {
            bail!(
                "--team must be 0 (any) or a team number up to {}",
                phil_wire::frc::MAX_TEAM
            );
        }
        if self.target.port() == 0 || self.target.ip().is_unspecified() {
            bail!("the target {} is not a concrete address", self.target);
        }
        if self.target.is_ipv4() != self.bind.is_ipv4() {
            bail!("--bind and the target must both be IPv4 or both IPv6");
        }
        Ok(())
    }
}

/// The first reply to one probe.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplyRecord {
    /// Responder receive time, responder clock.
    pub t2_remote_us: u64,
    /// Responder send time, responder clock.
    pub t3_remote_us: u64,
    /// Reply arrival, local clock.
    pub t4_local_us: u64,
    pub server_session: u32,
}

/// One probe and what became of it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ProbeRecord {
    /// 1-based probe number (the request's `exchange`).
    pub exchange: u32,
    /// Send time, local clock; 0 if it was never sent.
    pub t1_local_us: u64,
    /// Request datagram size.
    pub request_bytes: u32,
    pub reply: Option<ReplyRecord>,
    /// Replies received for this probe (more than 1: duplicated on the way).
    pub copies: u32,
    /// The reply came after a reply to a later probe.
    pub reordered: bool,
    /// What the estimator made of it.
    pub sync: Option<SyncEvent>,
    /// The estimator's offset right after this reply (remote − local at `t4`), and its
    /// uncertainty, µs.
    pub online_offset_us: Option<(f64, f64)>,
}

impl ProbeRecord {
    /// Network round trip, the responder's hold time excluded, µs.
    pub fn rtt_us(&self) -> Option<f64> {
        let r = self.reply?;
        let span = r.t4_local_us.checked_sub(self.t1_local_us)?;
        let hold = r.t3_remote_us.checked_sub(r.t2_remote_us)?;
        span.checked_sub(hold).map(|v| v as f64)
    }

    /// This exchange's own offset estimate, remote − local, µs.
    pub fn offset_us(&self) -> Option<f64> {
        let r = self.reply?;
        Some(
            ((r.t2_remote_us as i128 - self.t1_local_us as i128)
                + (r.t3_remote_us as i128 - r.t4_local_us as i128)) as f64
                / 2.0,
        )
    }
}

/// A reset of the estimator during the run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClockReset {
    pub exchange: u32,
    /// Local time of the reply that caused it.
    pub t_local_us: u64,
    pub reason: ResetReason,
    /// Local time the estimator was synced again, if it was.
    pub synced_local_us: Option<u64>,
}

/// Everything one run measured.
#[derive(Clone, Debug)]
pub struct Run {
    pub options: ProbeOptions,
    /// This run's datagram session id.
    pub session_id: u32,
    pub started_local_us: u64,
    pub finished_local_us: u64,
    /// One per probe, in send order (`probes[i].exchange == i + 1`).
    pub probes: Vec<ProbeRecord>,
    pub sent: u32,
    pub send_errors: u64,
    /// Times this host stalled past a probe's send time (the schedule then restarts from the
    /// late probe instead of sending the missed ones in a burst).
    pub schedule_slips: u64,
    /// ICMP "port unreachable" reports: nothing listens at the target.
    pub refused: u64,
    /// Replies to padding messages (expected: the responder answers each request message).
    pub pad_replies: u64,
    /// Replies that match no probe of this run (wrong exchange or t1).
    pub foreign_replies: u64,
    /// Received datagrams that were not valid replies, by reason.
    pub rejected: RejectCounters,
    /// Valid phil datagrams of other kinds (poses, health) that arrived on our port.
    pub other_kinds: u64,
    pub resets: Vec<ClockReset>,
    /// Exchanges the estimator accepted since its last reset: what the run's fit uses.
    pub segment: Vec<Exchange>,
    /// The estimator's own (windowed) estimate at the end.
    pub online: Option<OffsetEstimate>,
    pub server_session: Option<u32>,
    /// Stopped early (Ctrl-C).
    pub interrupted: bool,
}

/// Runs the measurement on the calling thread. `stop` (e.g. set by Ctrl-C) ends sending early;
/// the run is still reported.
pub fn run(options: &ProbeOptions, stop: &AtomicBool) -> Result<Run> {
    options.validate()?;
    let socket = UdpSocket::bind(options.bind)
        .with_context(|| format!("cannot bind UDP {}", options.bind))?;
    // Connected: only the target's datagrams reach us, and ICMP errors are reported.
    socket
        .connect(options.target)
        .with_context(|| format!("cannot reach {}", options.target))?;
    socket.set_nonblocking(true)?;
    let session_id = super::responder::random_nonzero();
    let started = monotonic_us();
    let _slack = TimerSlack::tight();
    let mut rx = Receiver::new(options, started);
    let mut tx = Sender {
        next: 0,
        slips: 0,
        start_us: started + 1000,
        period_us: 1e6 / options.rate_hz,
        session_id,
        send_errors: 0,
        last_send_us: started,
        buf: [0u8; MAX_DATAGRAM_BYTES],
    };
    let mut buf = [0u8; 2 * MAX_DATAGRAM_BYTES];
    loop {
        let now = monotonic_us();
        let sending = tx.next < options.count && !stop.load(Ordering::Acquire);
        if sending && now >= tx.due(tx.next) {
            // Replies that came in meanwhile get their t4 before the send, not after it.
            drain(&socket, &mut buf, &mut rx);
            if now > tx.due(tx.next) + (tx.period_us / 2.0) as u64 {
                // This host stalled (descheduled, suspended VM): keep the spacing from now on
                // rather than catching up with a burst that would queue behind itself.
                tx.rebase(monotonic_us());
            }
            tx.send(options, &socket, &mut rx.probes);
            continue;
        }
        if !sending {
            let waited = now.saturating_sub(tx.last_send_us);
            // After Ctrl-C, wait only a little for replies in flight.
            let limit = if stop.load(Ordering::Acquire) {
                options.timeout_us.min(200_000)
            } else {
                options.timeout_us
            };
            if rx.answered >= tx.next || waited >= limit {
                break;
            }
        }
        rx.progress(now, tx.next);
        let until = if sending {
            tx.due(tx.next)
        } else {
            tx.last_send_us + options.timeout_us
        };
        if wait_readable(&socket, until.saturating_sub(now).min(MAX_WAIT_US)) {
            drain(&socket, &mut buf, &mut rx);
        }
    }
    if rx.progress_drawn {
        eprintln!();
    }
    Ok(Run {
        options: options.clone(),
        session_id,
        started_local_us: started,
        finished_local_us: monotonic_us(),
        sent: tx.next,
        send_errors: tx.send_errors,
        schedule_slips: tx.slips,
        refused: rx.refused,
        pad_replies: rx.pad_replies,
        foreign_replies: rx.foreign,
        rejected: rx.rejected,
        other_kinds: rx.other_kinds,
        resets: rx.resets,
        segment: rx.segment,
        online: rx.clock.estimate(),
        server_session: rx.clock.server_session(),
        interrupted: stop.load(Ordering::Acquire),
        probes: rx.probes,
    })
}

/// Handles every datagram already waiting, stamping each one's t4 as it is read.
fn drain(socket: &UdpSocket, buf: &mut [u8], rx: &mut Receiver<'_>) {
    loop {
        match socket.recv(buf) {
            Ok(n) => {
                let t4 = monotonic_us();
                rx.handle(&buf[..n], t4);
            }
            Err(e) => {
                match e.kind() {
                    std::io::ErrorKind::ConnectionRefused => rx.refused += 1,
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::Interrupted => {}
                    _ => std::thread::sleep(Duration::from_millis(1)),
                }
                return;
            }
        }
    }
}

/// Longest single wait, so Ctrl-C and the progress line are never held up long.
const MAX_WAIT_US: u64 = 100_000;

/// Waits until `socket` is readable or `timeout_us` passed (ppoll: sub-millisecond timeouts,
/// unlike `SO_RCVTIMEO`, which the kernel rounds to scheduler ticks). True if readable (or the
/// wait failed, so the caller just tries to read).
fn wait_readable(socket: &UdpSocket, timeout_us: u64) -> bool {
    use std::os::fd::AsRawFd;
    let mut fd = libc::pollfd {
        fd: socket.as_raw_fd(),
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: (timeout_us / 1_000_000) as libc::time_t,
        tv_nsec: ((timeout_us % 1_000_000) * 1000) as libc::c_long,
    };
    // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
    let rc = unsafe { libc::ppoll(&mut fd, 1, &ts, std::ptr::null()) };
    rc != 0
}

/// Sets this thread's timer slack to 1 ns (default 50 µs) so sends go out on schedule, and
/// restores it on drop (the prober may run on a caller's thread).
struct TimerSlack(Option<libc::c_ulong>);

impl TimerSlack {
    fn tight() -> TimerSlack {
        // SAFETY: prctl(PR_GET/SET_TIMERSLACK) only reads or changes this thread's timer slack.
        unsafe {
            let old = libc::prctl(libc::PR_GET_TIMERSLACK);
            let ok = old >= 0 && libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) == 0;
            TimerSlack(ok.then_some(old as libc::c_ulong))
        }
    }
}

impl Drop for TimerSlack {
    fn drop(&mut self) {
        if let Some(old) = self.0 {
            // SAFETY: as above.
            unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, old) };
        }
    }
}

struct Sender {
    /// Probes sent so far (the next one's index).
    next: u32,
    /// Times the schedule was re-based after this host stalled.
    slips: u64,
    start_us: u64,
    period_us: f64,
    session_id: u32,
    send_errors: u64,
    last_send_us: u64,
    buf: [u8; MAX_DATAGRAM_BYTES],
}

impl Sender {
    /// When probe `k` is due, local clock.
    fn due(&self, k: u32) -> u64 {
        self.start_us + (f64::from(k) * self.period_us).round() as u64
    }

    /// Shifts the schedule so the next probe is due at `now_us`.
    fn rebase(&mut self, now_us: u64) {
        let elapsed = (f64::from(self.next) * self.period_us).round() as u64;
        self.start_us = now_us.saturating_sub(elapsed);
        self.slips += 1;
    }

    fn send(&mut self, o: &ProbeOptions, socket: &UdpSocket, probes: &mut [ProbeRecord]) {
        let k = self.next;
        let header = ProbeHeader {
            team: o.team,
            session_id: self.session_id,
            seq: k,
        };
        let t1 = monotonic_us();
        let bytes = encode_probe(
            &mut self.buf,
            o.key.as_ref(),
            header,
            k + 1,
            t1,
            o.size_bytes,
        );
        let rec = &mut probes[k as usize];
        rec.exchange = k + 1;
        rec.request_bytes = bytes.len() as u32;
        if socket.send(bytes).is_ok() {
            rec.t1_local_us = t1;
        } else {
            // ECONNREFUSED from an earlier ICMP error also lands here; the probe is lost.
            self.send_errors += 1;
        }
        self.next += 1;
        self.last_send_us = monotonic_us();
    }
}

struct Receiver<'a> {
    o: &'a ProbeOptions,
    started: u64,
    probes: Vec<ProbeRecord>,
    clock: ClockSync,
    segment: Vec<Exchange>,
    /// Inconsistent exchanges the estimator holds as evidence of a step (mirrored, so a step's
    /// confirming exchanges join the new segment as they join the estimator's ring).
    pending: Vec<Exchange>,
    resets: Vec<ClockReset>,
    max_exchange: u32,
    answered: u32,
    rtts_seen: Vec<f64>,
    refused: u64,
    pad_replies: u64,
    foreign: u64,
    other_kinds: u64,
    rejected: RejectCounters,
    next_progress_us: u64,
    progress_drawn: bool,
    hinted: bool,
    tty: bool,
}

impl<'a> Receiver<'a> {
    fn new(o: &'a ProbeOptions, started: u64) -> Self {
        Receiver {
            o,
            started,
            probes: vec![ProbeRecord::default(); o.count as usize],
            clock: ClockSync::new(),
            segment: Vec::new(),
            pending: Vec::new(),
            resets: Vec::new(),
            max_exchange: 0,
            answered: 0,
            rtts_seen: Vec::new(),
            refused: 0,
            pad_replies: 0,
            foreign: 0,
            other_kinds: 0,
            rejected: RejectCounters::default(),
            next_progress_us: started + 500_000,
            progress_drawn: false,
            hinted: false,
            tty: std::io::stderr().is_terminal(),
        }
    }

    fn handle(&mut self, bytes: &[u8], t4: u64) {
        let rd = match parse_reply(bytes, team_filter(self.o.team), self.o.key.as_ref()) {
            Ok(r) => r,
            Err(NotAReply::Rejected(r)) => return self.rejected.record(r),
            Err(NotAReply::OtherKind(_)) => {
                self.other_kinds += 1;
                return;
            }
        };
        let r = rd.reply;
        if r.exchange == PAD_EXCHANGE {
            self.pad_replies += 1;
            return;
        }
        let idx = r.exchange as usize - 1;
        let t1 = match self.probes.get(idx).map(|p| p.t1_local_us) {
            Some(t1) if t1 != 0 && t1 == r.t1_robot_us => t1,
            _ => {
                self.foreign += 1;
                return;
            }
        };
        let rec = &mut self.probes[idx];
        rec.copies += 1;
        if rec.copies > 1 {
            return;
        }
        rec.reordered = r.exchange < self.max_exchange;
        self.max_exchange = self.max_exchange.max(r.exchange);
        self.answered += 1;
        rec.reply = Some(ReplyRecord {
            t2_remote_us: r.t2_coproc_us,
            t3_remote_us: r.t3_coproc_us,
            t4_local_us: t4,
            server_session: r.server_session,
        });
        let ev = self
            .clock
            .add_exchange(t1, r.t2_coproc_us, r.t3_coproc_us, t4, r.server_session);
        rec.sync = Some(ev);
        if let Ok(x) = Exchange::new(t1, r.t2_coproc_us, r.t3_coproc_us, t4) {
            self.rtts_seen.push(x.rtt_us);
            match ev {
                SyncEvent::Accepted => {
                    self.pending.clear();
                    self.segment.push(x);
                }
                SyncEvent::Rejected(SyncReject::Inconsistent) => {
                    if self.pending.len() + 1 >= STEP_CONFIRM {
                        self.pending.remove(0);
                    }
                    self.pending.push(x);
                }
                SyncEvent::Rejected(_) => {}
                SyncEvent::Reset { reason } => {
                    self.segment.clear();
                    if reason == ResetReason::ClockStep {
                        self.segment.append(&mut self.pending);
                    }
                    self.pending.clear();
                    self.segment.push(x);
                    self.resets.push(ClockReset {
                        exchange: r.exchange,
                        t_local_us: t4,
                        reason,
                        synced_local_us: None,
                    });
                }
            }
        }
        if self.clock.is_synced()
            && let Some(last) = self.resets.last_mut()
            && last.synced_local_us.is_none()
        {
            last.synced_local_us = Some(t4);
        }
        rec.online_offset_us = self
            .clock
            .estimate()
            .map(|e| (e.offset_at(t4), e.uncertainty_at(t4)));
    }

    fn progress(&mut self, now: u64, sent: u32) {
        if now < self.next_progress_us {
            return;
        }
        if self.answered == 0
            && !self.hinted
            && sent > 0
            && now.saturating_sub(self.started) > NO_REPLY_HINT_US
        {
            self.hinted = true;
            if self.progress_drawn {
                eprintln!();
                self.progress_drawn = false;
            }
            eprintln!(
                "{}",
                no_reply_hint(self.o, self.refused > 0, &self.rejected)
            );
        }
        if !self.o.progress {
            self.next_progress_us = now + 500_000;
            return;
        }
        // The recent RTTs only: the line must stay cheap in a long run.
        let tail = self.rtts_seen.len().saturating_sub(5000);
        let mut rtts = self.rtts_seen[tail..].to_vec();
        let p50 = phil_tools_common::stats::percentile(&mut rtts, 50.0);
        let lost = sent.saturating_sub(self.answered);
        let offset = match self.clock.estimate() {
            Some(e) if self.clock.is_synced() => {
                format!(
                    "offset {:+.1} µs ± {:.1}",
                    e.offset_at(now),
                    e.uncertainty_at(now)
                )
            }
            _ => "offset: not synced yet".into(),
        };
        let line = format!(
            "phil-latency: {sent:>7}/{} sent, {:>7} replies, rtt p50 {}, in flight or lost {lost}, {offset}",
            self.o.count,
            self.answered,
            p50.map_or("-".into(), |v| format!("{v:.0} µs")),
        );
        if self.tty {
            eprint!("\r{line:<120}");
            let _ = std::io::stderr().flush();
            self.progress_drawn = true;
            self.next_progress_us = now + 250_000;
        } else {
            eprintln!("{line}");
            self.next_progress_us = now + 2_000_000;
        }
    }
}

/// What to check when nothing answers.
pub fn no_reply_hint(o: &ProbeOptions, refused: bool, rejected: &RejectCounters) -> String {
    let mut s = format!("phil-latency: no replies from {} yet.", o.target);
    if refused {
        s.push_str(" The host answered \"port unreachable\": nothing listens on that port (is phil-coproc or `phil-latency --serve` running there?).");
    } else {
        s.push_str(" Check the address and port, that the gateway (or `phil-latency --serve`) runs there, and any firewall.");
    }
    if o.team == 0 {
        s.push_str(" If the gateway's config sets `team = N`, it drops other teams' datagrams silently: pass --team N.");
    }
    if o.key.is_none() {
        s.push_str(" If it sets a `team_key`, it drops probes without its MAC: pass --team-key.");
    }
    if rejected.total() > 0 {
        s.push_str(&format!(
            " {} datagrams arrived but were not valid replies (version mismatch?).",
            rejected.total()
        ));
    }
    s
}
