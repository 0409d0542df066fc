//! `phil-calibrate-camera`'s work: camera calibration from views of a Kalibr aprilgrid board,
//! found by phil's own 36h11 detector (no OpenCV).
//!
//! - [`fit`]: the fit (pinhole + 5 or 8 OpenCV coefficients, Levenberg–Marquardt via
//!   `tiny-solver`, outlier rejection, uncertainties); needs only `phil-camera-model`;
//! - [`collect`]: board corners from an image;
//! - [`board`]: the printable board, PDF or PNG;
//! - [`report`]: RMS per image, uncertainties, the coverage map, the residual plot;
//! - [`output`]: OpenCV YAML and PhotonVision JSON;
//! - [`live`]: views collected from a V4L2 camera, with a progress line.

pub mod board;
pub mod collect;
pub mod fit;
pub mod live;
pub mod output;
pub mod report;

pub use fit::{Calibration, DistortionModel, View, calibrate};

#[cfg(test)]
mod tests;
