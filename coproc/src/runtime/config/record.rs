//! The `[record]` section: the `record` process, which writes everything that flows through the
//! service to `.wpilog` files (see `phil-recording`).

use std::path::PathBuf;

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecordConfig {
    /// Run the record process (and have fusion publish what it feeds its filter). Off: robot
    /// requests to record are ignored.
    pub enabled: bool,
    /// Where the files go (created if missing).
    pub directory: PathBuf,
    /// Record from the service's start; false: only while robot code asks
    /// (`Client::start_recording`).
    pub start_on_launch: bool,
    /// A file reaching this size is closed and the next one started.
    pub max_file_mb: u64,
    /// At most this many recording files stay in `directory`; the oldest go first.
    pub files_kept: usize,
    /// Buffered records reach the disk (write + fdatasync) at least this often: a killed service
    /// loses at most this much.
    pub flush_interval_ms: u64,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            directory: "/var/lib/phil/recordings".into(),
            start_on_launch: true,
            max_file_mb: 256,
            files_kept: 20,
            flush_interval_ms: 250,
        }
    }
}

/// The flush interval's bounds: often enough to lose little, rarely enough not to wear a card.
pub const FLUSH_INTERVAL_MS: std::ops::RangeInclusive<u64> = 10..=5000;

impl RecordConfig {
    pub fn validate(&self) -> Result<()> {
        if self.enabled && self.directory.as_os_str().is_empty() {
            bail!("key `record.directory`: empty (where should recordings go?)");
        }
        if !(1..=1 << 20).contains(&self.max_file_mb) {
            bail!(
                "key `record.max_file_mb`: {} is outside 1..=1048576",
                self.max_file_mb
            );
        }
        if self.files_kept == 0 {
            bail!("key `record.files_kept`: must be at least 1");
        }
        if !FLUSH_INTERVAL_MS.contains(&self.flush_interval_ms) {
            bail!(
                "key `record.flush_interval_ms`: {} is outside {}..={}",
                self.flush_interval_ms,
                FLUSH_INTERVAL_MS.start(),
                FLUSH_INTERVAL_MS.end()
            );
        }
        Ok(())
    }
}
