//! phil's tools: the simulator and the pieces the command-line tools share.
//!
//! Binaries: `phil-demo` (the live demo: simulator → rio-client → co-processor service → pose back).

pub mod coproc_process;
pub mod eval;
pub mod host_canary;
pub mod latency;
pub mod netem;
pub mod plot_file;
pub mod priority;
pub mod scenarios;
pub mod sim;
pub mod stats;
