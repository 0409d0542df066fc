//! # phil-coproc
//!
//! phil's co-processor service. One binary (`phil-coproc`, roles chosen by [`cli`]), its processes
//! talking only over iceoryx2 ([`ipc`]):
//!
//! - [`supervisor`]: starts the others, restarts what dies, stops everything on SIGINT/SIGTERM;
//! - [`gateway`]: the robot's UDP datagrams in, typed samples out, time-sync replies;
//! - [`fusion`]: samples in, one pose per drive sample out, from the estimators of the
//!   `phil-fusion` crate (pure code, shared with `phil-eval` and the tests);
//! - [`publish`]: poses and health out to the robot, and onto NetworkTables ([`nt4`]);
//! - [`camera`] (one process per `[[camera]]`, only when some are configured): frames in
//!   (V4L2, recorded, synthetic), AprilTag detection and pose solve, camera fixes out to fusion.
//!
//! Runtime plumbing shared by the roles: [`config`], [`ipc`], [`signals`], [`affinity`],
//! [`logging`], [`launch`] (restart bookkeeping), [`wake_latency`]. Every timestamp inside the
//! service is on the co-processor clock ([`clock`]).

pub mod affinity;
pub mod camera;
pub mod cli;
pub mod clock;
pub mod config;
pub mod fusion;
pub mod gateway;
pub mod ipc;
pub mod launch;
pub mod logging;
pub mod nt4;
pub mod publish;
pub mod signals;
pub mod supervisor;
pub mod wake_latency;
