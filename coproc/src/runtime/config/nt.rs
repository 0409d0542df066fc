//! The `[nt]` config section: where the NetworkTables server is and what to publish under.

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

/// NT4's standard port.
pub const NT4_PORT: u16 = 5810;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NtConfig {
    /// Publish on NetworkTables. Off, or with no server known (`server` empty and `team` 0), the
    /// publish process starts no NT client.
    pub enabled: bool,
    /// `host` or `host:port` (port 5810 if absent). Empty: the roboRIO of `team`, `10.TE.AM.2`.
    pub server: String,
    /// Table everything is published under (a Field2d at `<table>/Field`).
    pub table: String,
    /// Our name on the server (`$clients`); letters, digits, `-`, `_`, `.`.
    pub client_name: String,
    /// Updates queued between the publish process and the NT thread; beyond it they are dropped.
    pub queue_len: usize,
    /// TCP connect and WebSocket handshake limit.
    pub connect_timeout_ms: u64,
    /// Delay before reconnecting; doubles per failed attempt up to the maximum.
    pub reconnect_backoff_initial_ms: u64,
    pub reconnect_backoff_max_ms: u64,
    /// A server that sends nothing (pongs, time-sync replies) this long is reconnected.
    pub server_timeout_ms: u64,
    /// Non-empty (e.g. `"limelight"`): also publish `/<limelight_table>/botpose_wpiblue`, the
    /// array Limelight-reading robot code expects.
    pub limelight_table: String,
}

impl Default for NtConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            server: String::new(),
            table: "/phil".into(),
            client_name: "phil".into(),
            queue_len: 1024,
            connect_timeout_ms: 1000,
            reconnect_backoff_initial_ms: 100,
            reconnect_backoff_max_ms: 1000,
            server_timeout_ms: 3000,
            limelight_table: String::new(),
        }
    }
}

impl NtConfig {
    /// `host:port` of the server, or `None` when there is none to use.
    pub fn server_address(&self, team: u16) -> Option<String> {
        if !self.enabled {
            return None;
        }
        let s = self.server.trim();
        if s.is_empty() {
            return (team != 0).then(|| format!("{}:{NT4_PORT}", roborio_address(team)));
        }
        let has_port = if s.starts_with('[') {
            s.contains("]:")
        } else {
            s.matches(':').count() == 1
        };
        Some(if has_port {
            s.to_string()
        } else if s.contains(':') && !s.starts_with('[') {
            format!("[{s}]:{NT4_PORT}")
        } else {
            format!("{s}:{NT4_PORT}")
        })
    }

    /// Checks each key; errors name it (relative to `[nt]`).
    pub fn validate(&self) -> Result<()> {
        let t = &self.table;
        if !t.starts_with('/') || t.len() < 2 || t.ends_with('/') || t.contains("//") {
            bail!(
                "key `nt.table`: {t:?} must look like \"/phil\" (starts with '/', no trailing '/')"
            );
        }
        let name_ok = |s: &str| {
            !s.is_empty()
                && s.chars()
                    .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
        };
        if !name_ok(&self.client_name) {
            bail!("key `nt.client_name`: letters, digits, '-', '_', '.' only");
        }
        if !self.limelight_table.is_empty() && !name_ok(&self.limelight_table) {
            bail!("key `nt.limelight_table`: a table name like \"limelight\"");
        }
        if self.queue_len == 0 {
            bail!("key `nt.queue_len`: must be at least 1");
        }
        for (key, v) in [
            ("connect_timeout_ms", self.connect_timeout_ms),
            (
                "reconnect_backoff_initial_ms",
                self.reconnect_backoff_initial_ms,
            ),
            ("server_timeout_ms", self.server_timeout_ms),
        ] {
            if v == 0 {
                bail!("key `nt.{key}`: must be at least 1");
            }
        }
        if self.reconnect_backoff_max_ms < self.reconnect_backoff_initial_ms {
            bail!("key `nt.reconnect_backoff_max_ms`: less than reconnect_backoff_initial_ms");
        }
        if self.server.chars().any(|c| c.is_whitespace() || c == '/') {
            bail!("key `nt.server`: a host or host:port, e.g. \"10.12.34.2\"");
        }
        Ok(())
    }
}

/// The roboRIO's address for a team: `10.TE.AM.2`.
pub fn roborio_address(team: u16) -> String {
    format!("10.{}.{}.2", team / 100, team % 100)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn server_from_team_and_overrides() {
        let c = NtConfig::default();
        assert_eq!(c.server_address(1234).as_deref(), Some("10.12.34.2:5810"));
        assert_eq!(c.server_address(254).as_deref(), Some("10.2.54.2:5810"));
        assert_eq!(c.server_address(0), None);
        let with = |s: &str| NtConfig {
            server: s.into(),
            ..Default::default()
        };
        assert_eq!(
            with("127.0.0.1").server_address(0).as_deref(),
            Some("127.0.0.1:5810")
        );
        assert_eq!(
            with("127.0.0.1:5999").server_address(0).as_deref(),
            Some("127.0.0.1:5999")
        );
        assert_eq!(
            with("roborio-1234-frc.local").server_address(0).as_deref(),
            Some("roborio-1234-frc.local:5810")
        );
        assert_eq!(with("::1").server_address(0).as_deref(), Some("[::1]:5810"));
        assert_eq!(
            with("[::1]:6000").server_address(0).as_deref(),
            Some("[::1]:6000")
        );
        let off = NtConfig {
            enabled: false,
            ..with("127.0.0.1")
        };
        assert_eq!(off.server_address(1234), None);
    }

    #[test]
    fn validation_names_keys() {
        let bad = |c: NtConfig| format!("{:#}", c.validate().unwrap_err());
        assert!(
            bad(NtConfig {
                table: "phil".into(),
                ..Default::default()
            })
            .contains("nt.table")
        );
        assert!(
            bad(NtConfig {
                table: "/phil/".into(),
                ..Default::default()
            })
            .contains("nt.table")
        );
        assert!(
            bad(NtConfig {
                client_name: "a b".into(),
                ..Default::default()
            })
            .contains("nt.client_name")
        );
        assert!(
            bad(NtConfig {
                queue_len: 0,
                ..Default::default()
            })
            .contains("nt.queue_len")
        );
        assert!(
            bad(NtConfig {
                server: "http://x".into(),
                ..Default::default()
            })
            .contains("nt.server")
        );
        NtConfig::default().validate().unwrap();
    }
}
