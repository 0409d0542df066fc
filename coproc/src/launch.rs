//! What the supervisor tells each child process when it starts it, through the environment.
//!
//! A role started by hand (`phil-coproc fusion --config …`) has none of these and behaves as a
//! first start.

use crate::clock::monotonic_us;

/// When the service started (co-processor clock, µs), so health reports service uptime across
/// child restarts.
pub const STARTED_ENV: &str = "PHIL_COPROC_STARTED_US";

/// How many times this role was started before by this supervisor: 0 for the first start, so a
/// restarted fusion process knows to resume from the last published pose.
pub const PREVIOUS_STARTS_ENV: &str = "PHIL_COPROC_PREVIOUS_STARTS";

/// The service's start time, or now when not started by a supervisor.
pub fn service_started_us() -> u64 {
    std::env::var(STARTED_ENV)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(monotonic_us)
}

/// Whether this process replaces an earlier run of the same role.
pub fn is_restart() -> bool {
    std::env::var(PREVIOUS_STARTS_ENV)
        .ok()
        .and_then(|v| v.parse::<u64>().ok())
        .is_some_and(|n| n > 0)
}
