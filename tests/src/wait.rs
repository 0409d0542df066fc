//! Waiting for something to happen, polling.

use std::time::{Duration, Instant};

/// Waits until `cond` holds, polling every 5 ms; false on timeout.
pub fn wait_for(timeout: Duration, mut cond: impl FnMut() -> bool) -> bool {
    wait_for_some(timeout, || cond().then_some(())).is_some()
}

/// Polls `f` every 5 ms until it returns `Some`; `None` once `timeout` has passed.
pub fn wait_for_some<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let end = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() >= end {
            return None;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}
