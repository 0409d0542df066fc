//! The mapping problem as plain data: what any source (a phil-eval-v1 directory, a recording,
//! the synthetic practice space) is turned into before solving.

use nalgebra::Isometry3;
use phil_camera_model::model::CameraModel;

/// Cumulative wheel travel since an arbitrary zero (what a differential drive's encoders give).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelSample {
    /// Robot clock (s); every stream of one problem is on the same clock.
    pub t_s: f64,
    pub left_m: f64,
    pub right_m: f64,
}

/// The gyro's integrated heading (any zero, CCW positive, may be wrapped): only its changes
/// between frames are used.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeadingSample {
    pub t_s: f64,
    pub yaw_rad: f64,
}

/// One camera on the robot.
#[derive(Clone, Debug)]
pub struct MapCamera {
    /// The source's camera id (meta.json `id`, recording camera index).
    pub id: u32,
    pub name: String,
    /// OpenCV optical frame (x right, y down, z out of the lens) in robot coordinates.
    pub robot_from_optical: Isometry3<f64>,
    /// Intrinsics and distortion the observation corners are in.
    pub model: CameraModel,
}

/// One tag seen in one image: its four corners in the raw (distorted) image, OpenCV pixel
/// convention, order bottom-left, bottom-right, top-right, top-left seen from the tag's front
/// ([`phil_camera_model::geometry::tag_corners`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    /// Image capture time on the robot clock (s).
    pub t_s: f64,
    /// Index into [`MapProblem::cameras`].
    pub camera: usize,
    pub tag_id: u32,
    pub corners_px: [[f64; 2]; 4],
    /// Corner noise of this observation (px, 1σ), before the per-camera scale the solver learns.
    pub sigma_px: f64,
}

/// Everything the map is built from.
#[derive(Clone, Debug, Default)]
pub struct MapProblem {
    /// Sorted by time.
    pub wheels: Vec<WheelSample>,
    /// Sorted by time; empty = heading from the wheel difference and `track_width_m`.
    pub heading: Vec<HeadingSample>,
    pub track_width_m: f64,
    pub cameras: Vec<MapCamera>,
    /// Any order.
    pub observations: Vec<Observation>,
    /// Printed black-square side (m), the same for every tag.
    pub tag_size_m: f64,
    /// Tag family, for the `.fmap` (e.g. `36h11`).
    pub tag_family: String,
}
