//! What the supervisor tells each child process when it starts it: which [`Role`] it is (its
//! command-line argument), and through the environment when the service started and whether this
//! is a restart.
//!
//! A role started by hand (`phil-coproc fusion --config …`) has none of the environment and
//! behaves as a first start.

use clap::Subcommand;

use crate::runtime::clock::monotonic_us;

/// The roles of the one binary: its subcommands, and the processes the supervisor starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Subcommand)]
pub enum Role {
    /// Supervise gateway, fusion and publish (the default).
    Run,
    /// Child: robot UDP in, samples on iceoryx2 out, time-sync replies.
    Gateway,
    /// Child: samples in, poses out.
    Fusion,
    /// Child: poses and health out to the robot over UDP.
    Publish,
    /// Child: camera frames in, tag detections and pose fixes out (every `[[camera]]`).
    Camera,
    /// Child: everything on iceoryx2 to `.wpilog` files (`[record] enabled`).
    Record,
}

impl Role {
    /// The child processes every service runs, in start order: consumers first, so the gateway's
    /// first samples already have somewhere to go. [`Role::Camera`] comes last, and only when the
    /// config has `[[camera]]` entries (one process runs all of them).
    pub const CHILDREN: [Role; 3] = [Role::Publish, Role::Fusion, Role::Gateway];

    /// The role's name: its subcommand (what the supervisor passes a child), and its name in the
    /// log. The one place these strings are written.
    pub fn name(self) -> &'static str {
        match self {
            Role::Run => "supervisor",
            Role::Gateway => "gateway",
            Role::Fusion => "fusion",
            Role::Publish => "publish",
            Role::Camera => "camera",
            Role::Record => "record",
        }
    }
}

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

#[cfg(test)]
mod tests {
    use super::Role;
    use clap::{FromArgMatches, Subcommand};

    /// A child's name is the subcommand the supervisor starts it with.
    #[test]
    fn child_names_are_their_subcommands() {
        for role in [Role::Camera, Role::Record].iter().chain(&Role::CHILDREN) {
            let cmd = Role::augment_subcommands(clap::Command::new("phil-coproc"));
            let m = cmd
                .try_get_matches_from(["phil-coproc", role.name()])
                .unwrap();
            assert_eq!(Role::from_arg_matches(&m).unwrap(), *role);
        }
    }
}
