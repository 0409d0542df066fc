//! phil's tools: the simulator and the pieces the command-line tools share.
//!
//! Binaries:
//! - `phil-demo`: the live demo (simulator → rio-client → co-processor service → pose back);
//! - `phil-eval`: the fusion crate on recorded data against motion-capture truth ([`eval`]);
//! - `phil-latency`: the link and clock offset between two machines ([`latency`]);
//! - `phil-netem`: a UDP relay that impairs a link ([`netem`]);
//! - `phil-detect`: AprilTag detections and the camera pose on image files (`src/detect/`).
//!
//! Also the scenario suite with exact truth ([`scenarios`]) and the service as a child process
//! for the demo and the tests ([`coproc_process`]).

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
