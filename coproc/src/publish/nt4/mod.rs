//! NetworkTables 4: the fused pose, its uncertainty and the service's health, published the way
//! WPILib tools (robot code, AdvantageScope, Glass, Elastic) expect. See [`topics`] for what is
//! published.
//!
//! The boundary: the publish process owns an [`NtHandle`] and hands it every pose and health
//! report with [`NtHandle::offer`], which never blocks. Behind it, a thread of its own runs the
//! client ([`client`]): a bounded channel in between, so a dead, absent or slow NT server costs
//! the pose path one `try_send`, and what does not fit is dropped and counted.
//!
//! - [`msgpack`]: the binary frames `[id, timestamp_us, type, value]`;
//! - [`timesync`]: the server's clock (topic id −1 exchanges, lowest round trip wins);
//! - [`client`]: WebSocket (4.1, falling back to 4.0), publish, announce, pings, reconnects;
//! - [`topics`]: topic names and types, struct schemas, value conversion;
//! - the `[nt]` config section is [`NtConfig`], in the runtime's config.

pub mod client;
pub mod msgpack;
pub mod timesync;
pub mod topics;

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{Context, Result};
use crossbeam_channel::{Sender, TrySendError};
use phil_wire::{PoseEstimate, ServiceHealth};

pub use crate::runtime::config::NtConfig;
use crate::runtime::logging::Log;

/// What the publish process hands the NT thread.
#[derive(Clone, Copy, Debug)]
pub enum Update {
    Pose(PoseEstimate),
    Health(ServiceHealth),
}

/// Counters shared between the NT thread and the publish process (for its stop summary).
#[derive(Debug, Default)]
pub struct Shared {
    /// Updates not published: channel full, server not connected, or its socket full.
    pub dropped: AtomicU64,
    /// Successful connections (handshake done).
    pub connects: AtomicU64,
    /// Frames from the server that were not valid NT4 (counted, ignored).
    pub rejected_frames: AtomicU64,
}

/// The publish process's end of the NT client.
pub struct NtHandle {
    tx: Sender<Update>,
    shared: Arc<Shared>,
    pub server: String,
}

impl NtHandle {
    /// Starts the client thread for `server` (`host:port`).
    pub fn start(cfg: &NtConfig, server: String, log: &Log) -> Result<NtHandle> {
        let (tx, rx) = crossbeam_channel::bounded(cfg.queue_len);
        let shared = Arc::new(Shared::default());
        let (c, s, sh, l) = (cfg.clone(), server.clone(), shared.clone(), log.clone());
        std::thread::Builder::new()
            .name("nt4".into())
            .spawn(move || {
                // It wakes every few ms whether or not poses come: not on the pose path's core.
                if let Err(e) = crate::runtime::affinity::leave_pose_core() {
                    l.say(format_args!(
                        "NT client: {e:#}; it stays on the pose path's core"
                    ));
                }
                client::run(c, s, rx, sh, l)
            })
            .context("cannot start the NT4 client thread")?;
        Ok(NtHandle { tx, shared, server })
    }

    /// Queues an update for NetworkTables; never blocks. A full queue drops it (counted).
    pub fn offer(&self, u: Update) {
        match self.tx.try_send(u) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.shared.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    pub fn connects(&self) -> u64 {
        self.shared.connects.load(Ordering::Relaxed)
    }

    pub fn rejected_frames(&self) -> u64 {
        self.shared.rejected_frames.load(Ordering::Relaxed)
    }
}
