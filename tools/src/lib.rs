//! phil's demo and simulator, the scenario suite, and `phil-detect`: the tools that need the
//! co-processor service or its camera code. The light tools have crates of their own, so they
//! cross-build without iceoryx2, the AprilTag C library or V4L2: `tools/eval` (`phil-eval`) and
//! `tools/net` (`phil-latency`, `phil-netem`); `tools/common` holds what all of them share.
//!
//! Binaries:
//! - `phil-demo`: the live demo (simulator → rio-client → co-processor service → pose back);
//! - `phil-detect`: AprilTag detections and the camera pose on image files (`src/detect/`).
//!
//! Also the demo's robot loop and report ([`demo`]), the simulator ([`sim`]), the scenario suite with exact truth ([`scenarios`]), the service
//! as a child process for the demo and the tests ([`coproc_process`]), paired replays of a
//! recording against two tag maps ([`paired`]), and the host measurements
//! the demo and benchmarks print beside their latency ([`host_canary`], [`priority`]).

pub mod calibrate;
pub mod coproc_process;
pub mod demo;
pub mod host_canary;
pub mod paired;
pub mod priority;
pub mod scenarios;
pub mod sim;
