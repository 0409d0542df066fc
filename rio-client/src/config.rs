//! Client configuration and errors.

use std::fmt;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::time::Duration;

use phil_wire::TeamKey;
use phil_wire::frc::{self, BadTeam};

/// Largest queue accepted: a second of samples at 1 kHz is plenty; more only hides a stall.
pub const MAX_QUEUE_CAPACITY: usize = 1 << 16;

/// How to reach the co-processor. Start from [`Config::for_team`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Config {
    /// FRC team number, written in every datagram; the co-processor drops other teams'.
    pub team: u16,
    /// The co-processor gateway (default `10.TE.AM.11:5808`).
    pub coproc: SocketAddr,
    /// Local address to bind (default `0.0.0.0:0`: any interface, any port).
    pub bind: SocketAddr,
    /// Samples the queue holds for the sender thread (see the crate docs), also while the clock
    /// is not synced; the oldest are dropped beyond this (default 512).
    pub queue_capacity: usize,
    /// Time-sync request period once synced (default 100 ms). Until synced (at start, after a
    /// reset) requests go out every 10 ms (or this, if shorter) while the co-processor answers,
    /// so the gateway stops dropping samples quickly; an absent one gets this period.
    pub sync_interval: Duration,
    /// "Connected" means a pose or a sync reply arrived within this (default 500 ms).
    pub pose_timeout: Duration,
    /// The team key, if the co-processor has one too (`team_key` in its config): every
    /// datagram then carries a MAC, and only the co-processor's verified ones are taken.
    pub team_key: Option<TeamKey>,
}

impl Config {
    /// Defaults for a team: the co-processor at `10.TE.AM.11:5808`.
    pub fn for_team(team: u32) -> Result<Config, Error> {
        let ip = frc::team_ipv4(team, frc::COPROC_HOST)?;
        Ok(Config {
            team: frc::check_team(team)?,
            coproc: SocketAddr::new(IpAddr::from(ip), frc::DEFAULT_PORT),
            bind: SocketAddr::new(IpAddr::V4(Ipv4Addr::UNSPECIFIED), 0),
            queue_capacity: 512,
            sync_interval: Duration::from_millis(100),
            pose_timeout: Duration::from_millis(500),
            team_key: None,
        })
    }

    /// Sign and verify every datagram with the team key derived from `passphrase` (the same
    /// passphrase as the co-processor's `team_key`).
    pub fn with_team_key(mut self, passphrase: &str) -> Self {
        self.team_key = Some(TeamKey::from_passphrase(passphrase));
        self
    }

    /// Another co-processor address (simulation, a non-default host or port).
    pub fn with_coproc(mut self, addr: SocketAddr) -> Self {
        self.coproc = addr;
        self
    }

    /// Another local address; keep the family of `coproc`.
    pub fn with_bind(mut self, addr: SocketAddr) -> Self {
        self.bind = addr;
        self
    }

    /// Checks everything `Client::start` relies on, so a bad config fails at start with a
    /// message rather than misbehaving later.
    pub fn validate(&self) -> Result<(), Error> {
        frc::check_team(u32::from(self.team))?;
        if self.queue_capacity == 0 || self.queue_capacity > MAX_QUEUE_CAPACITY {
            return Err(Error::Config(
                "queue_capacity must be between 1 and 65536 samples",
            ));
        }
        if self.sync_interval.is_zero() || self.sync_interval > Duration::from_secs(10) {
            return Err(Error::Config(
                "sync_interval must be more than 0 and at most 10 s",
            ));
        }
        if self.pose_timeout.is_zero() {
            return Err(Error::Config("pose_timeout must be more than 0"));
        }
        if self.coproc.port() == 0 || self.coproc.ip().is_unspecified() {
            return Err(Error::Config(
                "coproc must be a concrete address and port (e.g. 10.TE.AM.11:5808)",
            ));
        }
        if self.coproc.is_ipv4() != self.bind.is_ipv4() {
            return Err(Error::Config(
                "bind and coproc must both be IPv4 or both be IPv6",
            ));
        }
        Ok(())
    }
}

/// Why the client could not start.
#[derive(Debug)]
pub enum Error {
    /// The team number is outside 1..=25599.
    BadTeam(BadTeam),
    /// Binding the socket or spawning a thread failed.
    Io(std::io::Error),
    /// A [`Config`] field is out of range; the message says which and why.
    Config(&'static str),
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::BadTeam(e) => write!(f, "phil: {e}"),
            Error::Io(e) => write!(f, "phil: I/O error: {e}"),
            Error::Config(msg) => write!(f, "phil: invalid config: {msg}"),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Io(e) => Some(e),
            _ => None,
        }
    }
}

impl From<BadTeam> for Error {
    fn from(e: BadTeam) -> Self {
        Error::BadTeam(e)
    }
}

impl From<std::io::Error> for Error {
    fn from(e: std::io::Error) -> Self {
        Error::Io(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn team_defaults() {
        let c = Config::for_team(1234).unwrap();
        assert_eq!(c.team, 1234);
        assert_eq!(c.coproc, "10.12.34.11:5808".parse().unwrap());
        assert_eq!(c.bind, "0.0.0.0:0".parse().unwrap());
        assert_eq!(c.queue_capacity, 512);
        assert!(c.validate().is_ok());
        let c = c.with_coproc("127.0.0.1:9".parse().unwrap());
        assert_eq!(c.coproc.port(), 9);
    }

    #[test]
    fn bad_team_is_a_clear_error() {
        for team in [0, 25600, u32::MAX] {
            let e = Config::for_team(team).unwrap_err();
            assert!(matches!(e, Error::BadTeam(BadTeam(t)) if t == team));
            let msg = e.to_string();
            assert!(
                msg.contains(&team.to_string()) && msg.contains("1..=25599"),
                "{msg}"
            );
        }
    }

    #[test]
    fn bad_fields_are_refused() {
        let ok = Config::for_team(254).unwrap();
        let mut c = ok.clone();
        c.queue_capacity = 0;
        assert!(matches!(c.validate(), Err(Error::Config(_))));
        let mut c = ok.clone();
        c.team = 0;
        assert!(matches!(c.validate(), Err(Error::BadTeam(_))));
        let c = ok.clone().with_coproc("[::1]:5808".parse().unwrap());
        assert!(c.validate().unwrap_err().to_string().contains("IPv6"));
        let mut c = ok;
        c.sync_interval = Duration::ZERO;
        assert!(c.validate().is_err());
    }
}
