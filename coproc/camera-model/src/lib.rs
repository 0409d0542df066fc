//! Camera geometry shared by the camera process and the tools that calibrate cameras and build
//! tag maps: pure code, light dependencies, so a tool needs neither iceoryx2 nor the detector.
//!
//! - [`model`]: the pinhole camera with OpenCV's distortion (pixel ↔ ray);
//! - [`aprilgrid`]: Kalibr's AprilTag calibration board layout;
//! - [`calib`]: OpenCV YAML/JSON and PhotonVision calibration files → a [`model::CameraModel`];
//! - [`field`]: WPILib `AprilTagFieldLayout` JSON and the built-in FRC fields;
//! - [`geometry`]: the field, robot, camera, optical and tag frames and the transforms between them;
//! - [`pose`]: camera pose from tag corners (IPPE, multi-tag PnP, its covariance, planar projection).
//!
//! `phil_coproc::camera` re-exports these modules under their old paths.

pub mod aprilgrid;
pub mod calib;
pub mod field;
pub mod geometry;
pub mod model;
pub mod pose;
