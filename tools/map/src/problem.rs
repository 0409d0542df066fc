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

/// What a camera reported about one tag in one image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Measurement {
    /// The tag's four corners in the raw (distorted) image, OpenCV pixel convention, order
    /// bottom-left, bottom-right, top-right, top-left seen from the tag's front
    /// ([`phil_camera_model::geometry::tag_corners`]), with their noise (px, 1σ).
    Corners {
        corners_px: [[f64; 2]; 4],
        sigma_px: f64,
    },
    /// Only a single-tag pose (a source without corners): the WPILib tag frame in the camera's
    /// optical frame, with its noise as range (relative), bearing and orientation σ.
    TagPose {
        optical_from_tag: Isometry3<f64>,
        sigma: PoseSigma,
    },
}

/// Noise of a single-tag pose, 1σ. The solver scales each part per camera from the residuals.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseSigma {
    /// Range error as a fraction of the range.
    pub range_rel: f64,
    /// Direction of the tag centre (rad).
    pub bearing_rad: f64,
    /// The tag's orientation (rad).
    pub rotation_rad: f64,
}

/// One tag seen in one image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    /// Image capture time on the robot clock (s).
    pub t_s: f64,
    /// Index into [`MapProblem::cameras`].
    pub camera: usize,
    pub tag_id: u32,
    pub measurement: Measurement,
}

/// A dead-reckoned robot pose (any drivetrain: swerve, mecanum, differential), from an
/// arbitrary origin: what a recording gives once its drive and gyro samples went through
/// `phil_fusion::DeadReckoning`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackSample {
    pub t_s: f64,
    /// x (m), y (m), yaw (rad, unwrapped or wrapped).
    pub pose: [f64; 3],
}

/// Everything the map is built from.
#[derive(Clone, Debug, Default)]
pub struct MapProblem {
    /// Sorted by time. Ignored when [`MapProblem::track`] is given.
    pub wheels: Vec<WheelSample>,
    /// The robot's dead-reckoned path, sorted by time: when not empty, the odometry between
    /// frames comes from it instead of `wheels` and `heading`.
    pub track: Vec<TrackSample>,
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
