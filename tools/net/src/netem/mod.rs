//! A UDP impairment relay ("netem in user space"): clients talk to it as if it were the
//! upstream service, and it forwards each datagram after a fixed delay plus jitter, with loss,
//! duplication, reordering and corruption, separately per direction, and blackouts (every
//! datagram in both directions lost for a while, periodically). Kernel netem needs `tc` and
//! `CAP_NET_ADMIN` on the right interface; this works anywhere, on loopback, in tests.
//!
//! - Every decision (drop, duplicate, hold back, jitter draw, corrupt and where) comes from a
//!   per-direction random stream seeded by [`NetemConfig::seed`], six draws per datagram whatever
//!   happens to it, so the same traffic gets the same impairments on every run. (Timing itself,
//!   and so which datagrams a [`Blackout`] catches, is real time.)
//! - Each client gets its own upstream socket, like a NAT: replies go back to the client they
//!   belong to, and several clients (a rio-client and `phil-latency`) can share one relay.
//!   Whatever reaches that socket, from any port, goes back to its client: phil's poses come from
//!   the publish process, not the gateway's port, and take the impaired path too.
//! - Reordering: a datagram picked for it is held until the next datagram in the same direction
//!   has gone out (or [`NetemConfig::reorder_hold_max_us`] passed), so it really arrives late.
//!
//! `phil-netem` is the command-line front end.

mod relay;
mod rng;

pub use relay::{DirectionStats, Netem, NetemStats};
pub use rng::SplitMix64;

use std::net::SocketAddr;

/// Impairments of one direction. Times in µs, probabilities in [0, 1].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Impairment {
    /// Fixed one-way delay added to every datagram.
    pub delay_us: u64,
    /// Each datagram's delay is `delay_us` plus a uniform draw in ±`jitter_us` (never below 0),
    /// as kernel netem's default distribution.
    pub jitter_us: u64,
    pub loss: f64,
    pub duplicate: f64,
    pub reorder: f64,
    /// One byte of the datagram flipped (a bad cable, a broken switch): phil's CRC must catch it.
    pub corrupt: f64,
}

impl Impairment {
    /// Checks the ranges, naming the direction in the error.
    pub fn validate(&self, direction: &str) -> Result<(), String> {
        for (name, p) in [
            ("loss", self.loss),
            ("dup", self.duplicate),
            ("reorder", self.reorder),
            ("corrupt", self.corrupt),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(format!(
                    "{direction} {name} probability {p} is outside 0..=1 (0.05 means 5 %)"
                ));
            }
        }
        if self.delay_us > MAX_DELAY_US || self.jitter_us > MAX_DELAY_US {
            return Err(format!(
                "{direction} delay and jitter must be at most {} ms",
                MAX_DELAY_US / 1000
            ));
        }
        Ok(())
    }
}

/// Loss in bursts: every `every_us` the link goes dead in both directions for `length_us` (the
/// first blackout starts `every_us` after the relay does), like a radio dropping out or a cable
/// being swapped mid-match.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Blackout {
    pub every_us: u64,
    pub length_us: u64,
}

impl Blackout {
    /// Is the link dead `since_start_us` after the relay started?
    pub fn covers(&self, since_start_us: u64) -> bool {
        since_start_us >= self.every_us && since_start_us % self.every_us < self.length_us
    }
}

/// Longest delay or jitter accepted: beyond this nothing phil does still works anyway.
pub const MAX_DELAY_US: u64 = 10_000_000;

/// A relay: where it listens, where it forwards, and what it does to each direction.
#[derive(Clone, Debug, PartialEq)]
pub struct NetemConfig {
    /// Where clients send (port 0: any free port; see [`Netem::local_addr`]).
    pub listen: SocketAddr,
    /// The real service.
    pub upstream: SocketAddr,
    /// Client → upstream.
    pub up: Impairment,
    /// Upstream → client.
    pub down: Impairment,
    pub seed: u64,
    /// Longest a datagram picked for reordering waits for a later one to overtake it.
    pub reorder_hold_max_us: u64,
    /// Clients relayed at once; datagrams from further clients are dropped and counted.
    pub max_clients: usize,
    /// Periodic blackouts of both directions (none by default).
    pub blackout: Option<Blackout>,
}

impl NetemConfig {
    /// A transparent relay (no impairment) from `listen` to `upstream`.
    pub fn new(listen: SocketAddr, upstream: SocketAddr) -> Self {
        Self {
            listen,
            upstream,
            up: Impairment::default(),
            down: Impairment::default(),
            seed: 1,
            reorder_hold_max_us: 100_000,
            max_clients: 64,
            blackout: None,
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        self.up.validate("up (client → upstream)")?;
        self.down.validate("down (upstream → client)")?;
        if self.upstream.port() == 0 || self.upstream.ip().is_unspecified() {
            return Err(format!(
                "upstream {} must be a concrete address and port",
                self.upstream
            ));
        }
        if self.max_clients == 0 {
            return Err("max_clients must be at least 1".into());
        }
        if let Some(b) = self.blackout
            && (b.length_us == 0 || b.length_us >= b.every_us)
        {
            return Err(format!(
                "a blackout of {} ms every {} ms must be longer than 0 and shorter than its period",
                b.length_us / 1000,
                b.every_us / 1000
            ));
        }
        Ok(())
    }
}

/// What happens to one datagram, decided from six draws of its direction's stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Fate {
    pub drop: bool,
    pub duplicate: bool,
    pub hold_back: bool,
    /// Total one-way delay for this datagram (and its duplicate).
    pub delay_us: u64,
    /// Flip a byte: at this fraction of the datagram's length, in units of 2⁻³² (so [0, 1)).
    pub corrupt_at: Option<u32>,
}

impl Fate {
    /// Flips one byte of `bytes` if this fate says so (every bit of it: never a no-op).
    pub fn corrupt(&self, bytes: &mut [u8]) -> bool {
        match self.corrupt_at {
            Some(at) if !bytes.is_empty() => {
                let i = ((u64::from(at) * bytes.len() as u64) >> 32) as usize;
                bytes[i] ^= 0xFF;
                true
            }
            _ => false,
        }
    }
}

impl Fate {
    pub fn draw(imp: &Impairment, rng: &mut SplitMix64) -> Fate {
        // Always six draws, so one datagram's fate never shifts the next one's.
        let (l, d, r, j) = (rng.unit(), rng.unit(), rng.unit(), rng.unit());
        let (c, at) = (rng.unit(), rng.unit());
        let jitter = (2.0 * j - 1.0) * imp.jitter_us as f64;
        Fate {
            drop: l < imp.loss,
            duplicate: d < imp.duplicate,
            hold_back: r < imp.reorder,
            delay_us: (imp.delay_us as f64 + jitter).round().max(0.0) as u64,
            corrupt_at: (c < imp.corrupt).then_some((at * 4_294_967_296.0) as u32),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fates_are_deterministic_and_match_the_probabilities() {
        let imp = Impairment {
            delay_us: 2000,
            jitter_us: 1000,
            loss: 0.05,
            duplicate: 0.01,
            reorder: 0.02,
            corrupt: 0.03,
        };
        let run = |seed| {
            let mut rng = SplitMix64::new(seed);
            (0..20_000)
                .map(|_| Fate::draw(&imp, &mut rng))
                .collect::<Vec<_>>()
        };
        let a = run(7);
        assert_eq!(a, run(7));
        assert_ne!(a, run(8));
        let frac = |f: fn(&Fate) -> bool| a.iter().filter(|x| f(x)).count() as f64 / 20_000.0;
        assert!((frac(|f| f.drop) - 0.05).abs() < 0.006);
        assert!((frac(|f| f.duplicate) - 0.01).abs() < 0.003);
        assert!((frac(|f| f.hold_back) - 0.02).abs() < 0.004);
        assert!((frac(|f| f.corrupt_at.is_some()) - 0.03).abs() < 0.005);
        let mut bytes = [0u8; 40];
        let flipped = a.iter().find(|f| f.corrupt_at.is_some()).unwrap();
        assert!(flipped.corrupt(&mut bytes));
        assert_eq!(bytes.iter().filter(|&&b| b == 0xFF).count(), 1);
        let (lo, hi) = a.iter().fold((u64::MAX, 0), |(lo, hi), f| {
            (lo.min(f.delay_us), hi.max(f.delay_us))
        });
        assert!(
            (1000..1010).contains(&lo) && (2990..=3000).contains(&hi),
            "{lo} {hi}"
        );
        let mean = a.iter().map(|f| f.delay_us as f64).sum::<f64>() / a.len() as f64;
        assert!((mean - 2000.0).abs() < 15.0, "{mean}");
    }

    #[test]
    fn bad_settings_are_refused_with_the_reason() {
        let mut c = NetemConfig::new(
            "127.0.0.1:0".parse().unwrap(),
            "127.0.0.1:5808".parse().unwrap(),
        );
        assert!(c.validate().is_ok());
        c.up.loss = 5.0;
        let e = c.validate().unwrap_err();
        assert!(e.contains("loss") && e.contains("0..=1"), "{e}");
        c.up.loss = 0.0;
        c.down.jitter_us = MAX_DELAY_US + 1;
        assert!(c.validate().unwrap_err().contains("down"));
        c.down.jitter_us = 0;
        c.upstream = "0.0.0.0:5808".parse().unwrap();
        assert!(c.validate().unwrap_err().contains("concrete"));
        c.upstream = "127.0.0.1:5808".parse().unwrap();
        c.blackout = Some(Blackout {
            every_us: 1_000_000,
            length_us: 2_000_000,
        });
        assert!(
            c.validate()
                .unwrap_err()
                .contains("shorter than its period")
        );
    }

    #[test]
    fn a_blackout_covers_its_span_of_every_period_after_the_first() {
        let b = Blackout {
            every_us: 10_000_000,
            length_us: 2_000_000,
        };
        assert!(!b.covers(0) && !b.covers(1_000_000) && !b.covers(9_999_999));
        assert!(b.covers(10_000_000) && b.covers(11_999_999));
        assert!(!b.covers(12_000_000) && !b.covers(19_999_999));
        assert!(b.covers(20_000_000));
    }
}
