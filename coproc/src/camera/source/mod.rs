//! Where frames come from: a V4L2 camera, recorded image files, or the synthetic renderer, all
//! behind [`FrameSource`]; and [`Reopening`], which re-opens a source that failed (a camera
//! unplugged, a driver error) without restarting the process.

pub mod files;
pub mod synthetic;
pub mod v4l2;

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::time::{Duration, Instant};

use super::frame::Frame;

/// What can go wrong reading a frame.
#[derive(Debug)]
pub enum SourceError {
    /// The device went away or failed: drop it and open it again.
    Lost(String),
    /// One bad frame (corrupt MJPEG, unreadable file): skip it, keep going.
    BadFrame(String),
    /// No more frames will come (a file list played once).
    Finished,
}

impl std::fmt::Display for SourceError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SourceError::Lost(m) => write!(f, "source lost: {m}"),
            SourceError::BadFrame(m) => write!(f, "bad frame: {m}"),
            SourceError::Finished => write!(f, "no more frames"),
        }
    }
}

/// A source of time-stamped grayscale frames.
pub trait FrameSource {
    /// Waits (bounded, well under a second) for the next frame. `Ok(None)` means none yet: the
    /// caller checks for shutdown and asks again.
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError>;
    /// One line for logs: what this is and how it is configured.
    fn describe(&self) -> String;
}

/// Opens a source; called again after each failure.
pub type Opener = Box<dyn FnMut() -> anyhow::Result<Box<dyn FrameSource>> + Send>;

/// Events a [`Reopening`] source reports, for logs and counters.
#[derive(Clone, Debug, PartialEq)]
pub enum SourceEvent {
    Opened(String),
    OpenFailed(String),
    Lost(String),
    BadFrame(String),
}

/// Re-opens its source whenever it fails, with a retry delay that doubles up to `max_retry`.
/// Panics inside a source are caught and treated as a lost device.
pub struct Reopening {
    open: Opener,
    source: Option<Box<dyn FrameSource>>,
    retry_at: Instant,
    retry: Duration,
    min_retry: Duration,
    max_retry: Duration,
    /// Frames seen since the last successful open (to reset the backoff only once it works).
    frames_since_open: u64,
    pub opens: u64,
    pub losses: u64,
    pub bad_frames: u64,
}

impl Reopening {
    pub fn new(open: Opener, min_retry: Duration, max_retry: Duration) -> Self {
        Self {
            open,
            source: None,
            retry_at: Instant::now(),
            retry: min_retry,
            min_retry,
            max_retry,
            frames_since_open: 0,
            opens: 0,
            losses: 0,
            bad_frames: 0,
        }
    }

    /// The next frame, opening the source first if needed. Never blocks longer than the source
    /// does or than ~100 ms while waiting to retry.
    pub fn next_frame(
        &mut self,
        mut on_event: impl FnMut(SourceEvent),
    ) -> Result<Option<Frame>, SourceError> {
        if self.source.is_none() {
            let now = Instant::now();
            if now < self.retry_at {
                std::thread::sleep((self.retry_at - now).min(Duration::from_millis(100)));
                return Ok(None);
            }
            match catch_unwind(AssertUnwindSafe(|| (self.open)())) {
                Ok(Ok(s)) => {
                    on_event(SourceEvent::Opened(s.describe()));
                    self.source = Some(s);
                    self.opens += 1;
                    self.frames_since_open = 0;
                }
                Ok(Err(e)) => {
                    on_event(SourceEvent::OpenFailed(format!("{e:#}")));
                    self.schedule_retry();
                    return Ok(None);
                }
                Err(_) => {
                    on_event(SourceEvent::OpenFailed("panicked while opening".into()));
                    self.schedule_retry();
                    return Ok(None);
                }
            }
        }
        let Some(src) = self.source.as_mut() else {
            return Ok(None);
        };
        let r = catch_unwind(AssertUnwindSafe(|| src.next_frame()))
            .unwrap_or_else(|_| Err(SourceError::Lost("panicked while reading".into())));
        match r {
            Ok(Some(f)) => {
                self.frames_since_open += 1;
                if self.frames_since_open == 10 {
                    self.retry = self.min_retry;
                }
                Ok(Some(f))
            }
            Ok(None) => Ok(None),
            Err(SourceError::BadFrame(m)) => {
                self.bad_frames += 1;
                on_event(SourceEvent::BadFrame(m));
                Ok(None)
            }
            Err(SourceError::Lost(m)) => {
                self.losses += 1;
                on_event(SourceEvent::Lost(m));
                self.close();
                self.schedule_retry();
                Ok(None)
            }
            Err(SourceError::Finished) => {
                self.close();
                Err(SourceError::Finished)
            }
        }
    }

    fn schedule_retry(&mut self) {
        self.retry_at = Instant::now() + self.retry;
        self.retry = (self.retry * 2).min(self.max_retry);
    }

    /// Drops the source; a panic while dropping it is contained here.
    fn close(&mut self) {
        if let Some(s) = self.source.take() {
            let _ = catch_unwind(AssertUnwindSafe(move || drop(s)));
        }
    }
}

impl Drop for Reopening {
    fn drop(&mut self) {
        self.close();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicU32, Ordering};

    /// Fails to open once, then delivers two frames and "unplugs".
    struct Flaky {
        left: u32,
    }

    impl FrameSource for Flaky {
        fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
            if self.left == 0 {
                return Err(SourceError::Lost("unplugged".into()));
            }
            self.left -= 1;
            Ok(Some(
                Frame::new(16, 16, vec![0; 256], phil_wire::Stamp::coproc(1), 0).unwrap(),
            ))
        }
        fn describe(&self) -> String {
            "flaky".into()
        }
    }

    #[test]
    fn reopens_after_loss_and_failed_open() {
        let opens = Arc::new(AtomicU32::new(0));
        let o = opens.clone();
        let mut r = Reopening::new(
            Box::new(move || {
                if o.fetch_add(1, Ordering::SeqCst) == 0 {
                    anyhow::bail!("no such device");
                }
                Ok(Box::new(Flaky { left: 2 }) as Box<dyn FrameSource>)
            }),
            Duration::from_millis(1),
            Duration::from_millis(4),
        );
        let mut frames = 0;
        let mut events = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(5);
        while frames < 6 && Instant::now() < deadline {
            if let Ok(Some(_)) = r.next_frame(|e| events.push(e)) {
                frames += 1;
            }
        }
        assert_eq!(frames, 6);
        assert!(r.losses >= 2 && r.opens >= 3, "{} {}", r.losses, r.opens);
        assert!(matches!(events[0], SourceEvent::OpenFailed(_)));
    }

    #[test]
    fn a_panicking_source_is_a_lost_source() {
        struct Bomb;
        impl FrameSource for Bomb {
            fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
                panic!("driver bug");
            }
            fn describe(&self) -> String {
                "bomb".into()
            }
        }
        let mut r = Reopening::new(
            Box::new(|| Ok(Box::new(Bomb) as Box<dyn FrameSource>)),
            Duration::from_millis(1),
            Duration::from_millis(1),
        );
        // (The panic message printed below is expected.)
        let out = r.next_frame(|_| {});
        assert!(matches!(out, Ok(None)));
        assert_eq!(r.losses, 1);
    }
}
