//! `phil-latency --serve`: answers time-sync requests exactly as the gateway does (one reply
//! datagram per request message, t2 at receive, t3 just before send, a random session id per
//! start), so two machines can test their link with nothing else installed.
//!
//! For checking the estimator end to end it can also pretend its clock drifts or steps
//! ([`SimulatedClock`]); by default its clock is plain `CLOCK_MONOTONIC`.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result};
use phil_wire::{
    MAX_DATAGRAM_BYTES, Message, Reject, RejectCounters, TimeSyncReply, decode, encode_one,
};

use super::probe::team_filter;

/// Longest a receive waits before looking at the stop flag.
const POLL: Duration = Duration::from_millis(100);

/// The responder's clock as it reports it: `CLOCK_MONOTONIC` (µs), optionally with a simulated
/// rate error and a one-off step, both relative to the moment it started.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SimulatedClock {
    /// Rate error, ppm (e.g. 40: this clock gains 40 µs per second).
    pub drift_ppm: f64,
    /// A step of this many µs (signed) ...
    pub step_us: i64,
    /// ... this long after start (`None`: never).
    pub step_after_us: Option<u64>,
}

impl SimulatedClock {
    /// The reported time for local monotonic time `mono_us`, started at `start_us`.
    pub fn at(&self, start_us: u64, mono_us: u64) -> u64 {
        let elapsed = mono_us.saturating_sub(start_us);
        let mut t = mono_us as f64 + self.drift_ppm * 1e-6 * elapsed as f64;
        if self.step_after_us.is_some_and(|after| elapsed >= after) {
            t += self.step_us as f64;
        }
        t.round().max(0.0) as u64
    }

    pub fn is_plain(&self) -> bool {
        self.drift_ppm == 0.0 && self.step_after_us.is_none()
    }
}

/// Counts of a responder.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ResponderStats {
    pub datagrams_in: u64,
    /// Request messages answered (probes and their padding).
    pub replies: u64,
    pub rejects: RejectCounters,
    pub send_errors: u64,
}

/// A bound responder.
pub struct Responder {
    socket: UdpSocket,
    team: u16,
    session: u32,
    clock: SimulatedClock,
    start_us: u64,
    seq: u32,
    stats: ResponderStats,
}

impl Responder {
    /// Binds `bind`; `team` 0 answers any team (as a default gateway does).
    pub fn bind(bind: SocketAddr, team: u16, clock: SimulatedClock) -> Result<Responder> {
        let socket = UdpSocket::bind(bind).with_context(|| format!("cannot bind UDP {bind}"))?;
        socket.set_read_timeout(Some(POLL))?;
        Ok(Responder {
            socket,
            team,
            session: random_nonzero(),
            clock,
            start_us: phil_rio::monotonic_us(),
            seq: 0,
            stats: ResponderStats::default(),
        })
    }

    pub fn local_addr(&self) -> Result<SocketAddr> {
        Ok(self.socket.local_addr()?)
    }

    /// The random session id this responder reports (a new one each start, like the gateway).
    pub fn session(&self) -> u32 {
        self.session
    }

    pub fn stats(&self) -> ResponderStats {
        self.stats
    }

    fn now(&self) -> u64 {
        let mono = phil_rio::monotonic_us();
        if self.clock.is_plain() {
            mono
        } else {
            self.clock.at(self.start_us, mono)
        }
    }

    /// Answers until `stop` is set (checked at least every 100 ms).
    pub fn run(&mut self, stop: &AtomicBool) {
        // Big enough that an oversized datagram is seen as such.
        let mut buf = [0u8; 2 * MAX_DATAGRAM_BYTES];
        while !stop.load(Ordering::Acquire) {
            match self.socket.recv_from(&mut buf) {
                Ok((n, from)) => {
                    let t2 = self.now();
                    self.answer(&buf[..n], from, t2);
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::TimedOut
                            | std::io::ErrorKind::Interrupted
                            | std::io::ErrorKind::ConnectionRefused
                    ) => {}
                Err(_) => std::thread::sleep(Duration::from_millis(10)),
            }
        }
    }

    fn answer(&mut self, bytes: &[u8], from: SocketAddr, t2: u64) {
        self.stats.datagrams_in += 1;
        let d = match decode(bytes, team_filter(self.team)) {
            Ok(d) => d,
            Err(r) => return self.stats.rejects.record(r),
        };
        if d.header.kind != phil_wire::Kind::TimeSyncRequest {
            return self.stats.rejects.record(Reject::UnknownKind);
        }
        let team = d.header.team;
        let mut out = [0u8; MAX_DATAGRAM_BYTES];
        for msg in d.messages() {
            let Message::TimeSyncRequest(req) = msg else {
                continue;
            };
            let reply = Message::TimeSyncReply(TimeSyncReply {
                exchange: req.exchange,
                t1_robot_us: req.t1_robot_us,
                t2_coproc_us: t2,
                t3_coproc_us: self.now(),
                server_session: self.session,
            });
            let seq = self.seq;
            self.seq = self.seq.wrapping_add(1);
            match encode_one(&mut out, team, self.session, seq, &reply) {
                Ok(b) if self.socket.send_to(b, from).is_ok() => self.stats.replies += 1,
                _ => self.stats.send_errors += 1,
            }
        }
    }
}

/// A random non-zero u32 (rand's OS-seeded generator): session ids must differ between starts.
pub fn random_nonzero() -> u32 {
    loop {
        let v: u32 = rand::random();
        if v != 0 {
            return v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simulated_clock_drifts_and_steps() {
        let c = SimulatedClock {
            drift_ppm: 100.0,
            step_us: -5000,
            step_after_us: Some(2_000_000),
        };
        assert_eq!(c.at(1_000_000, 1_000_000), 1_000_000);
        assert_eq!(c.at(1_000_000, 2_000_000), 2_000_100);
        assert_eq!(c.at(1_000_000, 3_000_000), 3_000_200 - 5000);
        assert!(SimulatedClock::default().is_plain());
    }
}
