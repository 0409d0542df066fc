//! # phil-coproc
//!
//! phil's co-processor service. One binary (`phil-coproc`, roles chosen on its command line), its
//! processes talking only over iceoryx2 ([`ipc`]). The roles, each a private module that imports
//! the runtime and never another role:
//!
//! - `supervisor`: starts the others, restarts what dies, stops everything on SIGINT/SIGTERM;
//! - `gateway`: the robot's UDP datagrams in, typed samples out, time-sync replies;
//! - `fusion`: samples in, one pose per drive sample out, from the estimators of the
//!   `phil-fusion` crate (pure code, shared with `phil-eval` and the tests);
//! - `publish`: poses and health out to the robot, and onto NetworkTables (its own NT4 client);
//! - `record` (with `[record] enabled`): everything on iceoryx2, and what fusion fed its filter,
//!   into `.wpilog` files (`phil-recording`), off the pose path;
//! - `camera` (one process for every `[[camera]]`, only when some are configured): frames in
//!   (V4L2, recorded, synthetic), AprilTag detection and pose solve, camera fixes out to fusion.
//!   Its vision code is public as [`camera`]: `phil-detect`, the benches and the tests run
//!   exactly what the camera process runs.
//!
//! The runtime plumbing the roles share (the private `runtime` module): [`config`], [`ipc`],
//! signals, [`affinity`], [`logging`], launch (what the supervisor tells a child), and
//! [`wake_latency`]. Every timestamp inside the service is on the co-processor clock ([`clock`]).

mod cli;
mod fusion;
mod gateway;
mod publish;
mod record;
mod runtime;
mod supervisor;

pub mod camera;

/// The `phil-coproc` command line: parses it and runs the chosen role (the binary's `main`).
pub use cli::main;

/// CPU placement: the cores and priority of the service and of the pose path (`[supervisor]`);
/// tools and benches place themselves the same way.
pub use runtime::affinity;
/// The co-processor clock, `CLOCK_MONOTONIC` in µs (`phil_wire::clock`): every stamp in the
/// service is on it.
pub use runtime::clock;
/// The service's one TOML config file, with its documented defaults and validation.
pub use runtime::config;
/// The iceoryx2 topics, events and their QoS, so tools and tests open the services exactly as
/// the processes do.
pub use runtime::ipc;
/// The one-line log every process writes (and routes iceoryx2's messages through).
pub use runtime::logging;
/// Holding every CPU's wake-up latency at 0 µs while the robot streams (`/dev/cpu_dma_latency`).
pub use runtime::wake_latency;
