//! NT4 time sync (Cristian's algorithm, as the NT4 spec describes it): the client sends its own
//! time on topic id −1, the server answers with its time and the client's value; the exchange
//! with the lowest round trip wins. The offset maps the co-processor clock (`local_us`,
//! [`crate::runtime::clock::monotonic_us`]) onto the NT server's clock (`server_us`).
//!
//! The lowest round trip is taken over a sliding window of recent exchanges rather than forever,
//! so the estimate follows the drift between two machines' clocks (tens of ppm) over a match.

use std::collections::VecDeque;

/// One answered exchange.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Exchange {
    pub rtt_us: u64,
    /// `server_us - local_us` for the same instant.
    pub offset_us: i64,
    /// When the reply arrived, co-processor clock.
    pub at_local_us: u64,
}

/// The estimator of one connection (a new server may have a different clock: make a new one).
#[derive(Clone, Debug)]
pub struct TimeSync {
    window: VecDeque<Exchange>,
    capacity: usize,
    best: Option<Exchange>,
}

impl TimeSync {
    /// Keeps the last `window` exchanges (at least 1).
    pub fn new(window: usize) -> Self {
        Self {
            window: VecDeque::with_capacity(window.max(1)),
            capacity: window.max(1),
            best: None,
        }
    }

    /// A reply: the server's time `server_us` for our request sent at `sent_local_us`, arriving at
    /// `now_local_us`. Returns false (and changes nothing) for a reply that cannot be ours (sent
    /// in the future).
    pub fn on_reply(&mut self, sent_local_us: u64, server_us: u64, now_local_us: u64) -> bool {
        if sent_local_us > now_local_us || server_us == 0 {
            return false;
        }
        let rtt_us = now_local_us - sent_local_us;
        // The server's stamp is taken about half a round trip before we read it.
        let server_now = server_us as i128 + (rtt_us / 2) as i128;
        let offset_us =
            (server_now - now_local_us as i128).clamp(i64::MIN as i128, i64::MAX as i128);
        if self.window.len() == self.capacity {
            self.window.pop_front();
        }
        self.window.push_back(Exchange {
            rtt_us,
            offset_us: offset_us as i64,
            at_local_us: now_local_us,
        });
        // Lowest round trip wins; among equals, the newest.
        self.best = self.window.iter().rev().min_by_key(|e| e.rtt_us).copied();
        true
    }

    /// The winning exchange, once there is one.
    pub fn best(&self) -> Option<Exchange> {
        self.best
    }

    pub fn is_synced(&self) -> bool {
        self.best.is_some()
    }

    /// A co-processor time on the server's clock. NT4 reserves timestamps 0 and 1, so the result
    /// is at least 2.
    pub fn to_server_us(&self, local_us: u64) -> Option<u64> {
        let e = self.best?;
        let t = local_us as i128 + e.offset_us as i128;
        Some(t.clamp(2, u64::MAX as i128) as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lowest_rtt_wins() {
        let mut s = TimeSync::new(8);
        assert!(!s.is_synced());
        assert_eq!(s.to_server_us(5), None);
        // Server clock = local + 1_000_000; replies stamped mid-flight.
        // rtt 400: server stamps at sent+200 → estimate exact.
        assert!(s.on_reply(10_000, 1_010_200, 10_400));
        assert_eq!(s.best().unwrap().offset_us, 1_000_000);
        // rtt 2000 with an asymmetric path: worse estimate, not taken.
        assert!(s.on_reply(20_000, 1_021_900, 22_000));
        assert_eq!(s.best().unwrap().offset_us, 1_000_000);
        assert_eq!(s.to_server_us(50_000), Some(1_050_000));
        // rtt 100: taken.
        assert!(s.on_reply(30_000, 1_030_060, 30_100));
        assert_eq!(s.best().unwrap().rtt_us, 100);
        assert_eq!(s.best().unwrap().offset_us, 1_000_010);
    }

    #[test]
    fn window_forgets_old_exchanges() {
        let mut s = TimeSync::new(2);
        s.on_reply(0, 500_050, 100); // rtt 100, offset 500_000
        s.on_reply(1000, 501_700 + 500, 2000); // rtt 1000
        assert_eq!(s.best().unwrap().rtt_us, 100);
        s.on_reply(3000, 503_500 + 500, 4000); // rtt 1000; the rtt-100 one falls out
        assert_eq!(s.best().unwrap().rtt_us, 1000);
        assert_eq!(s.best().unwrap().at_local_us, 4000);
    }

    #[test]
    fn nonsense_replies_are_refused() {
        let mut s = TimeSync::new(4);
        assert!(!s.on_reply(2000, 5, 1000), "sent after it arrived");
        assert!(!s.on_reply(0, 0, 1000), "no server time");
        assert!(!s.is_synced());
        // A server far behind us never yields reserved timestamps 0 / 1.
        s.on_reply(1_000_000, 10, 1_000_010);
        assert_eq!(s.to_server_us(0), Some(2));
    }
}
