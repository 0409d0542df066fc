//! SIGINT/SIGTERM (and, for the supervisor, SIGCHLD) as a flag plus a wake-up file descriptor.
//!
//! The file descriptor is what makes shutdown race-free without polling: it is attached to the
//! iceoryx2 WaitSet (or `poll`ed) next to the real inputs, and a signal that arrives just before
//! the wait still leaves a byte in it.

use std::io::Read;
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixStream;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result};
use iceoryx2::prelude::{FileDescriptor, FileDescriptorBased, SynchronousMultiplexing};
use signal_hook::consts::{SIGCHLD, SIGINT, SIGTERM};

/// The read end of the signal pipe, attachable to an iceoryx2 WaitSet.
#[derive(Debug)]
pub struct WakeFd {
    fd: FileDescriptor,
}

impl FileDescriptorBased for WakeFd {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.fd
    }
}

impl SynchronousMultiplexing for WakeFd {}

/// Installed signal handlers of this process.
pub struct Signals {
    terminate: Arc<AtomicBool>,
    // Declared before `read_end`: it borrows that socket's descriptor without owning it.
    wake: WakeFd,
    read_end: UnixStream,
}

impl Signals {
    /// Installs the handlers; `watch_children` adds SIGCHLD to the wake-ups (supervisor only).
    pub fn install(watch_children: bool) -> Result<Signals> {
        // iceoryx2 installs its own SIGINT/SIGTERM handlers lazily, the first time it creates
        // shared memory, and would then replace ours. Let it install them now: signal-hook chains
        // to a handler that was there before it, so both keep working.
        let _ = iceoryx2_bb_posix::signal::SignalHandler::last_signal();

        let terminate = Arc::new(AtomicBool::new(false));
        let (read_end, write_end) = UnixStream::pair().context("cannot create signal pipe")?;
        read_end
            .set_nonblocking(true)
            .context("cannot configure signal pipe")?;
        write_end
            .set_nonblocking(true)
            .context("cannot configure signal pipe")?;
        let mut signals = vec![SIGINT, SIGTERM];
        if watch_children {
            signals.push(SIGCHLD);
        }
        for &sig in &signals {
            if sig != SIGCHLD {
                signal_hook::flag::register(sig, terminate.clone())
                    .with_context(|| format!("cannot install handler for signal {sig}"))?;
            }
            let w = write_end
                .try_clone()
                .context("cannot duplicate signal pipe")?;
            signal_hook::low_level::pipe::register(sig, w)
                .with_context(|| format!("cannot install handler for signal {sig}"))?;
        }
        let fd = FileDescriptor::non_owning_new(read_end.as_raw_fd())
            .context("signal pipe has no valid file descriptor")?;
        Ok(Signals {
            terminate,
            wake: WakeFd { fd },
            read_end,
        })
    }

    /// SIGINT or SIGTERM was received.
    pub fn terminate_requested(&self) -> bool {
        self.terminate.load(Ordering::SeqCst)
    }

    /// The descriptor that becomes readable on every handled signal.
    pub fn wake_fd(&self) -> &WakeFd {
        &self.wake
    }

    /// Consumes pending wake-ups so the descriptor stops being readable.
    pub fn drain(&self) {
        let mut buf = [0u8; 64];
        while matches!((&self.read_end).read(&mut buf), Ok(n) if n > 0) {}
    }

    /// Sleeps until a handled signal arrives or `timeout` passes; true if a signal woke us.
    pub fn wait(&self, timeout: Duration) -> bool {
        let mut pfd = libc::pollfd {
            fd: self.read_end.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        let ms = timeout.as_millis().min(i32::MAX as u128) as i32;
        // SAFETY: one valid pollfd, count 1.
        let rc = unsafe { libc::poll(&mut pfd, 1, ms) };
        let woke = rc > 0 && pfd.revents & libc::POLLIN != 0;
        self.drain();
        woke
    }
}
