//! The camera process: frames in, time-stamped AprilTag detections and a field pose fix with its
//! covariance out, on iceoryx2, for every camera of the co-processor.
//!
//! Per camera: a [`source`] (V4L2 device, recorded files, or the synthetic [`render`]er) on its
//! own capture thread hands the newest [`frame::Frame`] to a detection thread, which runs the
//! [`pipeline`]: [`detect`] (AprilTag 36h11, the reference C library) → corners undistorted by the
//! [`model`] → [`pose`] against the [`field`] layout → robot pose through the mount
//! ([`geometry`]), gyro-constrained ([`yaw`]) when one tag alone is ambiguous → `VisionFix` to
//! fusion and `TagDetections` for tools (the camera process, `process`).
//!
//! Public for `phil-detect`, the benches and the tests, which run exactly this code; the process
//! itself (threads, iceoryx2) and the detector's internals stay private.

pub mod config;
// Pure camera geometry lives in its own light crate; these are its modules under their old paths.
pub use phil_camera_model::{aprilgrid, calib, field, geometry, model, pose};
pub mod detect;
pub mod family;
pub mod frame;
pub mod pipeline;
pub(crate) mod process;
mod refine;
pub mod render;
pub mod sim_truth;
pub mod source;
pub mod yaw;
