//! The two I/O threads and the state they share with [`crate::Client`].
//!
//! - `feed` pushes its samples on a lock-free queue and unparks the sender thread: an atomic
//!   swap, plus one futex wake if the sender was asleep. The sender packs the queue into
//!   `Samples` datagrams, each led by the current clock report, and sends time-sync requests on
//!   their schedule. Until the next request is due it sleeps whenever the queue is empty or the
//!   clock is not synced (samples wait in the queue until it is); there is no poll period.
//! - The receiver blocks in `recv_from` (with a short timeout, so shutdown is prompt), stamps t4
//!   right after it returns, and handles sync replies, poses and health.
//!
//! Everything is allocated before the threads start; steady state allocates nothing.

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::time::Duration;

use crossbeam_queue::ArrayQueue;
use crossbeam_utils::CachePadded;
use crossbeam_utils::atomic::AtomicCell;
use phil_wire::{
    ClockReport, DatagramWriter, Header, Kind, MAX_DATAGRAM_BYTES, Message, PROTOCOL_VERSION,
    PoseEstimate, PushError, Reject, RejectCounters, ServiceHealth, TeamFilter, TeamKey,
    TimeSyncReply, TimeSyncRequest, decode_keyed, encode_one_keyed,
};
use socket2::SockRef;

use crate::clock_sync::{ClockSync, OffsetEstimate};
use crate::reading::Sample;
use crate::{FusedPose, monotonic_us};

/// Receive timeout: bounds how long shutdown waits for the receiver.
pub(crate) const RECV_TIMEOUT: Duration = Duration::from_millis(20);
/// Sync period until synced (or `sync_interval`, if shorter)...
const FAST_SYNC_US: u64 = 10_000;
/// ...as long as the co-processor answers: for this long after start, and for this long after
/// the last reply or pose. A co-processor that is absent gets `sync_interval`; its first reply
/// when it appears brings back the fast rate.
const FAST_SYNC_STARTUP_US: u64 = 2_000_000;
const FAST_SYNC_AFTER_CONTACT_US: u64 = 1_000_000;
/// Sync requests per round, this far apart. The first of a round often finds the co-processor's
/// CPU asleep, and waking it lengthens only the request leg: that exchange's offset is biased
/// (tens of µs on a VM). The next one finds it awake; the low-RTT selection in `ClockSync` then
/// prefers it.
const SYNC_BURST: u32 = 2;
const SYNC_BURST_SPACING_US: u64 = 300;
/// Outstanding sync requests remembered, by `exchange % SYNC_SLOTS`. A reply older than 16
/// requests (≥ 160 ms) is worthless anyway.
const SYNC_SLOTS: usize = 16;
/// Samples stamped further than this in the future, or older than [`MAX_SAMPLE_AGE_US`], are not
/// on the robot clock (e.g. an FPGA timestamp, a wrong clock): refused at `feed` (with a reason)
/// and, should one age in the queue, at send time; counted either way.
const MAX_SAMPLE_FUTURE_US: u64 = 1_000_000;
const MAX_SAMPLE_AGE_US: u64 = 10_000_000;

/// Is a sample stamped `t_us` plausibly on the robot clock, `now_us` being now?
pub(crate) fn stamp_plausible(t_us: u64, now_us: u64) -> bool {
    t_us <= now_us.saturating_add(MAX_SAMPLE_FUTURE_US)
        && t_us.saturating_add(MAX_SAMPLE_AGE_US) >= now_us
}
/// Datagrams per drain round, so a flood of samples cannot starve time sync.
const MAX_DATAGRAMS_PER_ROUND: usize = 64;
/// Big enough that anything over `MAX_DATAGRAM_BYTES` is seen as oversized, not cut to fit.
const RECV_BUF_BYTES: usize = 2048;
/// A pose seq this far behind the newest is a restarted publisher, not a reordered datagram.
const POSE_SEQ_REORDER_WINDOW: u32 = 1024;

/// The clock estimate as the I/O threads publish it.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct ClockState {
    pub estimate: Option<OffsetEstimate>,
    pub synced: bool,
    pub resets: u32,
}

impl ClockState {
    pub(crate) fn report(&self, now_us: u64) -> ClockReport {
        match self.estimate {
            Some(e) => ClockReport {
                offset_us: e.offset_at(now_us).round() as i64,
                uncertainty_us: e.uncertainty_at(now_us).ceil().min(u32::MAX as f64) as u32,
                server_session: e.server_session,
                synced: self.synced,
            },
            None => ClockReport {
                offset_us: 0,
                uncertainty_us: u32::MAX,
                server_session: 0,
                synced: false,
            },
        }
    }
}

/// What `feed` counts, on a cache line of its own.
#[derive(Default)]
pub(crate) struct FeedLine {
    /// Samples evicted from the full queue.
    pub dropped: AtomicU64,
    pub rejected: AtomicU64,
}

#[derive(Default)]
pub(crate) struct IoCounters {
    /// Samples taken off the queue into datagrams. Samples queued = this + evicted + still
    /// queued, so `feed` need not count them separately.
    pub popped: AtomicU64,
    pub datagrams_sent: AtomicU64,
    pub send_errors: AtomicU64,
    /// Samples refused at send time (implausible timestamps); added to `samples_rejected`.
    pub samples_rejected: AtomicU64,
    pub poses_received: AtomicU64,
    pub poses_lost: AtomicU64,
    /// Robot time of the last sync reply or pose; 0 = never.
    pub last_contact_us: AtomicU64,
    pub rejects: [AtomicU32; Reject::COUNT],
}

impl IoCounters {
    pub(crate) fn rejects(&self) -> RejectCounters {
        let mut r = RejectCounters::default();
        for (dst, src) in r.by_reason.iter_mut().zip(&self.rejects) {
            *dst = src.load(Ordering::Relaxed);
        }
        r
    }

    fn reject(&self, reason: Reject) {
        self.rejects[reason as usize].fetch_add(1, Ordering::Relaxed);
    }
}

pub(crate) struct Shared {
    pub team: u16,
    pub session_id: u32,
    pub queue: ArrayQueue<Sample>,
    /// The socket (sends never wait; the receiver has its own handle) and where to.
    sock: UdpSocket,
    coproc: SocketAddr,
    pub feed: CachePadded<FeedLine>,
    pub stop: AtomicBool,
    pub io: CachePadded<IoCounters>,
    /// t1 of outstanding sync requests, by exchange % SYNC_SLOTS (0 = none).
    sync_t1: [AtomicU64; SYNC_SLOTS],
    pub clock: AtomicCell<ClockState>,
    pub pose: AtomicCell<Option<FusedPose>>,
    pub health: AtomicCell<Option<ServiceHealth>>,
    /// Seals what we send and must verify what we receive.
    key: Option<TeamKey>,
}

impl Shared {
    pub(crate) fn new(
        team: u16,
        session_id: u32,
        queue_capacity: usize,
        sock: UdpSocket,
        coproc: SocketAddr,
        key: Option<TeamKey>,
    ) -> Shared {
        Shared {
            key,
            team,
            session_id,
            queue: ArrayQueue::new(queue_capacity),
            sock,
            coproc,
            feed: CachePadded::new(FeedLine::default()),
            stop: AtomicBool::new(false),
            io: CachePadded::new(IoCounters::default()),
            sync_t1: Default::default(),
            clock: AtomicCell::new(ClockState::default()),
            pose: AtomicCell::new(None),
            health: AtomicCell::new(None),
        }
    }
}

fn header(shared: &Shared, kind: Kind, seq: u32) -> Header {
    Header {
        version: PROTOCOL_VERSION,
        kind,
        team: shared.team,
        session_id: shared.session_id,
        seq,
    }
}

/// Sends without ever waiting: a full socket buffer or an absent co-processor is a counted send
/// error, never a stall.
fn send(sock: &UdpSocket, to: SocketAddr, bytes: &[u8], io: &IoCounters) {
    match SockRef::from(sock).send_to_with_flags(bytes, &to.into(), libc::MSG_DONTWAIT) {
        Ok(_) => io.datagrams_sent.fetch_add(1, Ordering::Relaxed),
        // ECONNREFUSED (nobody listening), ENETUNREACH (cable out), EAGAIN: all transient.
        Err(_) => io.send_errors.fetch_add(1, Ordering::Relaxed),
    };
}

/// The sender thread: the sample queue as soon as `feed` wakes it, time-sync requests on their
/// schedule, asleep in between.
pub(crate) struct Sender {
    pub shared: Arc<Shared>,
    pub sync_interval_us: u64,
    buf: [u8; MAX_DATAGRAM_BYTES],
    /// A sample that did not fit the last datagram of a round.
    carry: Option<Sample>,
    /// Datagram sequence number, shared by sample and sync datagrams.
    seq: u32,
    exchange: u32,
    next_sync_us: u64,
    /// Requests sent so far in this round.
    round_sent: u32,
    started_us: u64,
}

impl Sender {
    pub(crate) fn new(shared: Arc<Shared>, sync_interval: Duration) -> Sender {
        Sender {
            shared,
            sync_interval_us: u64::try_from(sync_interval.as_micros())
                .unwrap_or(u64::MAX)
                .max(1),
            buf: [0; MAX_DATAGRAM_BYTES],
            carry: None,
            seq: 0,
            exchange: 0,
            next_sync_us: 0,
            round_sent: 0,
            started_us: monotonic_us(),
        }
    }

    pub(crate) fn run(mut self) {
        while !self.shared.stop.load(Ordering::Acquire) {
            // Until the clock is synced (at start, and again after the co-processor restarts),
            // samples wait in the queue (the oldest dropped when it is full, and counted): the
            // gateway could not put them on its clock and would drop them, a set_pose among them.
            let synced = self.shared.clock.load().synced;
            // Samples first: they are what the robot waits on.
            if synced && (self.carry.is_some() || !self.shared.queue.is_empty()) {
                self.drain();
            }
            let now = monotonic_us();
            if now >= self.next_sync_us {
                self.send_sync();
                self.round_sent += 1;
                if self.round_sent < SYNC_BURST {
                    self.next_sync_us = now + SYNC_BURST_SPACING_US;
                } else {
                    self.round_sent = 0;
                    self.next_sync_us = now + self.sync_period_us(now);
                }
            }
            if synced && (self.carry.is_some() || !self.shared.queue.is_empty()) {
                continue; // more than one round's worth was queued
            }
            // `feed` pushes, then unparks: an unpark between our look at the queue and this park
            // makes the park return at once, so no sample waits for the next sync round.
            let until = self.next_sync_us.saturating_sub(monotonic_us());
            if until > 0 {
                std::thread::park_timeout(Duration::from_micros(until));
            }
        }
        // What was queued before close goes out (e.g. a stop_recording just before it).
        if self.shared.clock.load().synced
            && (self.carry.is_some() || !self.shared.queue.is_empty())
        {
            self.drain();
        }
    }

    /// Queue → datagrams, each starting with the current ClockReport.
    fn drain(&mut self) {
        let shared = &*self.shared;
        // Counted at once, not per round: `status()` adds this to what is still queued, and a
        // round's worth of samples counted late read as samples missing.
        let pop = || {
            let s = shared.queue.pop();
            if s.is_some() {
                shared.io.popped.fetch_add(1, Ordering::Relaxed);
            }
            s
        };
        for _ in 0..MAX_DATAGRAMS_PER_ROUND {
            let Some(first) = self.carry.take().or_else(pop) else {
                break;
            };
            let now = monotonic_us();
            let report = shared.clock.load().report(now);
            self.seq = self.seq.wrapping_add(1);
            let mut w = DatagramWriter::with_key(
                &mut self.buf,
                header(shared, Kind::Samples, self.seq),
                shared.key.as_ref(),
            );
            // An empty datagram always has room for a ClockReport.
            let _ = w.push(&Message::Clock(report));
            let mut next = Some(first);
            while let Some(s) = next.take().or_else(pop) {
                if !stamp_plausible(s.t_robot_us(), now) {
                    shared.io.samples_rejected.fetch_add(1, Ordering::Relaxed);
                    continue;
                }
                match w.push(&s.to_message()) {
                    Ok(()) => {}
                    Err(PushError::Full) => {
                        self.carry = Some(s);
                        break;
                    }
                    Err(PushError::WrongKind) => {
                        shared.io.samples_rejected.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
            if w.message_count() > 1 {
                send(&shared.sock, shared.coproc, w.finish(), &shared.io);
            }
        }
    }

    fn send_sync(&mut self) {
        let shared = &*self.shared;
        self.exchange = self.exchange.wrapping_add(1);
        let t1 = monotonic_us();
        shared.sync_t1[self.exchange as usize % SYNC_SLOTS].store(t1, Ordering::Release);
        let msg = Message::TimeSyncRequest(TimeSyncRequest {
            exchange: self.exchange,
            t1_robot_us: t1,
        });
        self.seq = self.seq.wrapping_add(1);
        let seq = self.seq;
        let header = Header {
            version: PROTOCOL_VERSION,
            kind: msg.kind(),
            team: shared.team,
            session_id: shared.session_id,
            seq,
        };
        if let Ok(bytes) = encode_one_keyed(&mut self.buf, shared.key.as_ref(), header, &msg) {
            send(&shared.sock, shared.coproc, bytes, &shared.io);
        }
    }

    fn sync_period_us(&self, now_us: u64) -> u64 {
        if self.shared.clock.load().synced {
            return self.sync_interval_us;
        }
        let contact = self.shared.io.last_contact_us.load(Ordering::Acquire);
        let answering = contact != 0 && now_us.saturating_sub(contact) < FAST_SYNC_AFTER_CONTACT_US;
        if answering || now_us.saturating_sub(self.started_us) < FAST_SYNC_STARTUP_US {
            self.sync_interval_us.min(FAST_SYNC_US)
        } else {
            self.sync_interval_us
        }
    }
}

pub(crate) struct Receiver {
    pub sock: UdpSocket,
    buf: [u8; RECV_BUF_BYTES],
    state: RxState,
}

/// What the receiver knows, apart from its buffer (so a datagram borrowed from the buffer can be
/// handled by `&mut self` methods).
struct RxState {
    shared: Arc<Shared>,
    clock: ClockSync,
    /// (publisher session, fusion epoch, seq) of the newest pose.
    last_pose: Option<(u32, u32, u32)>,
}

impl Receiver {
    pub(crate) fn new(shared: Arc<Shared>, sock: UdpSocket) -> Receiver {
        Receiver {
            sock,
            buf: [0; RECV_BUF_BYTES],
            state: RxState {
                shared,
                clock: ClockSync::new(),
                last_pose: None,
            },
        }
    }

    pub(crate) fn run(mut self) {
        while !self.state.shared.stop.load(Ordering::Acquire) {
            match self.sock.recv_from(&mut self.buf) {
                Ok((n, _from)) => {
                    let t4 = monotonic_us();
                    if self.state.shared.stop.load(Ordering::Acquire) {
                        break; // most likely the shutdown wake-up
                    }
                    self.state.handle(&self.buf[..n.min(RECV_BUF_BYTES)], t4);
                }
                Err(e) => match e.kind() {
                    std::io::ErrorKind::WouldBlock
                    | std::io::ErrorKind::TimedOut
                    | std::io::ErrorKind::Interrupted => {}
                    // Linux reports ICMP errors for earlier sends on whichever call comes next.
                    std::io::ErrorKind::ConnectionRefused
                    | std::io::ErrorKind::ConnectionReset
                    | std::io::ErrorKind::HostUnreachable
                    | std::io::ErrorKind::NetworkUnreachable => {
                        let io = &self.state.shared.io;
                        io.send_errors.fetch_add(1, Ordering::Relaxed);
                    }
                    // Anything else: do not spin on it.
                    _ => std::thread::sleep(Duration::from_millis(1)),
                },
            }
        }
    }
}

impl RxState {
    fn handle(&mut self, bytes: &[u8], t4: u64) {
        let shared = Arc::clone(&self.shared);
        let dg = match decode_keyed(bytes, TeamFilter::Only(shared.team), shared.key.as_ref()) {
            Ok(dg) => dg,
            Err(reason) => return shared.io.reject(reason),
        };
        let session = dg.header.session_id;
        match dg.header.kind {
            Kind::TimeSyncReply | Kind::Pose | Kind::Health => {}
            // Valid phil datagrams, but not ones a client should ever receive.
            Kind::Samples | Kind::TimeSyncRequest => return shared.io.reject(Reject::UnknownKind),
        }
        for msg in dg.messages() {
            match msg {
                Message::TimeSyncReply(r) => self.on_sync_reply(&r, t4),
                Message::Pose(p) => self.on_pose(session, &p, t4),
                Message::Health(h) => shared.health.store(Some(h)),
                _ => {}
            }
        }
    }

    fn on_sync_reply(&mut self, r: &TimeSyncReply, t4: u64) {
        let shared = &*self.shared;
        // Only a reply to a request we sent, once: the slot must still hold its t1.
        let slot = &shared.sync_t1[r.exchange as usize % SYNC_SLOTS];
        if r.t1_robot_us == 0
            || slot
                .compare_exchange(r.t1_robot_us, 0, Ordering::AcqRel, Ordering::Relaxed)
                .is_err()
        {
            return;
        }
        shared.io.last_contact_us.store(t4, Ordering::Release);
        self.clock.add_exchange(
            r.t1_robot_us,
            r.t2_coproc_us,
            r.t3_coproc_us,
            t4,
            r.server_session,
        );
        shared.clock.store(ClockState {
            estimate: self.clock.estimate(),
            synced: self.clock.is_synced(),
            resets: self.clock.resets(),
        });
    }

    fn on_pose(&mut self, session: u32, p: &PoseEstimate, t4: u64) {
        let shared = &*self.shared;
        // A new publish session or a new fusion epoch (a restarted process) starts afresh.
        if let Some((last_session, last_epoch, last_seq)) = self.last_pose
            && last_session == session
            && last_epoch == p.fusion_epoch
        {
            let ahead = p.seq.wrapping_sub(last_seq);
            if ahead == 0 {
                return; // duplicate
            }
            if ahead < u32::MAX / 2 {
                shared
                    .io
                    .poses_lost
                    .fetch_add(u64::from(ahead - 1), Ordering::Relaxed);
            } else if last_seq.wrapping_sub(p.seq) < POSE_SEQ_REORDER_WINDOW {
                return; // reordered: older than what we hold
            }
            // else: far behind, the fusion process restarted; start counting afresh.
        }
        self.last_pose = Some((session, p.fusion_epoch, p.seq));
        let t_robot_us = match p.stamp.clock {
            phil_wire::Clock::Robot => p.stamp.t_us,
            // Without any estimate the arrival time is the best (if late) bound there is.
            phil_wire::Clock::Coproc => self.clock.remote_to_local(p.stamp.t_us).unwrap_or(t4),
        }
        // Captured before it arrived; a later value is offset error.
        .min(t4);
        shared.pose.store(Some(FusedPose {
            pose: p.pose,
            covariance: p.covariance,
            t_robot_us,
            age_us: 0,
            vx_mps: p.vx_mps,
            vy_mps: p.vy_mps,
            omega_rad_s: p.omega_rad_s,
            seq: p.seq,
            flags: p.flags,
            received_robot_us: t4,
            published_robot_us: self
                .clock
                .remote_to_local(p.published_coproc_us)
                .unwrap_or(t4)
                .min(t4),
        }));
        shared.io.poses_received.fetch_add(1, Ordering::Relaxed);
        shared.io.last_contact_us.store(t4, Ordering::Release);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clock_report_without_estimate_is_unsynced() {
        let r = ClockState::default().report(123);
        assert!(!r.synced);
        assert_eq!(r.uncertainty_us, u32::MAX);
    }
}
