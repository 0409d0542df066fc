//! The runtime plumbing every role shares, and no role owns: the config, iceoryx2 ([`ipc`]),
//! signals, CPU placement, the log, the clock, and what the supervisor tells a child it starts
//! ([`launch`]).
//!
//! Facts two roles must agree on live here (or in `phil-wire`), never in one of the roles: a
//! role module imports the runtime, never another role.

pub mod affinity;
pub mod clock;
pub mod config;
pub mod ipc;
pub mod launch;
pub mod logging;
pub mod signals;
pub mod wake_latency;
