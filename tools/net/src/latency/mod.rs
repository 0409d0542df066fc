//! `phil-latency`: measures the robot network the way phil uses it, with the protocol phil
//! uses. Probes are `TimeSyncRequest` datagrams, so the same tool runs against the real gateway
//! or against its own responder (`--serve`) on another machine.
//!
//! - [`probe`]: probe and reply datagrams (padding to the requested size);
//! - [`prober`]: sending on a schedule, receiving, feeding the rio-client's clock estimator;
//! - [`responder`]: `--serve`, answering exactly as the gateway does;
//! - [`report`]: RTT percentiles, jitter, loss, duplicates, reordering, the clock offset with
//!   its uncertainty and drift, as a table, JSON or CSV; [`plot`]: the picture;
//! - [`stop`]: Ctrl-C / SIGTERM as a flag.

pub mod plot;
pub mod probe;
pub mod prober;
pub mod report;
pub mod responder;
pub mod stop;

pub use probe::{DEFAULT_PROBE_BYTES, MIN_PROBE_BYTES};
pub use prober::{ProbeOptions, ProbeRecord, Run, run};
pub use report::Summary;
pub use responder::{Responder, SimulatedClock};
