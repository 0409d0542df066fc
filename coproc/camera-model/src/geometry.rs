//! The coordinate frames the camera code moves between, and the rigid transforms that join them.
//!
//! - **field** (WPILib): blue-alliance origin, x along the field, y left, z up;
//! - **robot**: x forward, y left, z up, origin on the floor under the robot's centre;
//! - **camera** (WPILib / PhotonVision camera frame): x out of the lens, y left, z up in the image;
//! - **optical** (OpenCV): x right, y down, z out of the lens — the frame projection works in;
//! - **tag** (WPILib): x out of the tag's visible face, y to the right of a viewer facing it, z up;
//! - **plane**: the tag's own 2-D plane for the planar solvers: x = tag y, y = tag z, z = tag x.
//!
//! An `Isometry3` named `a_from_b` maps coordinates in frame b to frame a, so
//! `a_from_c = a_from_b * b_from_c`.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use phil_wire::Pose2d;

/// Rotation taking optical-frame coordinates to camera-frame coordinates.
pub fn camera_from_optical() -> UnitQuaternion<f64> {
    // Columns: the optical x (right), y (down), z (forward) axes expressed in the camera frame.
    let m = Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

/// Rotation taking plane-frame coordinates to tag-frame coordinates.
pub fn tag_from_plane() -> UnitQuaternion<f64> {
    // Columns: plane x = tag y, plane y = tag z, plane z = tag x (a cyclic, right-handed swap).
    let m = Matrix3::new(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

/// WPILib `Rotation3d(roll, pitch, yaw)`: extrinsic rotations about x, then y, then z.
///
/// In WPILib's frames a positive pitch tips the x axis *down*: a camera tilted up by 15° has
/// pitch −15°, as in PhotonVision's `robotToCamera`.
pub fn rotation_from_rpy(roll_rad: f64, pitch_rad: f64, yaw_rad: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(roll_rad, pitch_rad, yaw_rad)
}

/// The tag's four corners in the tag frame, in phil's canonical order: bottom-left, bottom-right,
/// top-right, top-left as seen by a viewer facing the tag (the order the AprilTag library and
/// WPILib report detections in).
pub fn tag_corners(tag_size_m: f64) -> [Point3<f64>; 4] {
    let h = 0.5 * tag_size_m;
    [
        Point3::new(0.0, -h, -h),
        Point3::new(0.0, h, -h),
        Point3::new(0.0, h, h),
        Point3::new(0.0, -h, h),
    ]
}

/// The same corners as 2-D plane-frame coordinates (plane x = tag y, plane y = tag z).
pub fn plane_corners(tag_size_m: f64) -> [[f64; 2]; 4] {
    let h = 0.5 * tag_size_m;
    [[-h, -h], [h, -h], [h, h], [-h, h]]
}

/// The robot's planar field pose from its 3-D pose: position on the floor and heading of its x
/// axis projected onto the floor.
pub fn pose2d_from_isometry(field_from_robot: &Isometry3<f64>) -> Pose2d {
    let r = field_from_robot.rotation.to_rotation_matrix();
    let m = r.matrix();
    Pose2d::new(
        field_from_robot.translation.x,
        field_from_robot.translation.y,
        m[(1, 0)].atan2(m[(0, 0)]),
    )
}

/// A robot standing level on the floor at a planar pose.
pub fn isometry_from_pose2d(p: &Pose2d) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p.x_m, p.y_m, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), p.yaw_rad),
    )
}

/// Rotation angle between two orientations, radians.
pub fn angle_between(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.angle_to(b)
}

/// Where a camera sits on the robot: WPILib's `robotToCamera` transform.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mount {
    /// Camera frame (x out of the lens, y left, z up) in robot coordinates.
    pub robot_from_camera: Isometry3<f64>,
}

impl Mount {
    /// From the config's translation (robot frame, m) and WPILib roll/pitch/yaw (rad).
    pub fn new(translation_m: [f64; 3], rotation_rpy_rad: [f64; 3]) -> Self {
        let [r, p, y] = rotation_rpy_rad;
        Self {
            robot_from_camera: Isometry3::from_parts(
                Translation3::new(translation_m[0], translation_m[1], translation_m[2]),
                rotation_from_rpy(r, p, y),
            ),
        }
    }

    pub fn robot_from_optical(&self) -> Isometry3<f64> {
        self.robot_from_camera
            * Isometry3::from_parts(Translation3::identity(), camera_from_optical())
    }

    /// The robot's field pose given the camera's optical-frame field pose.
    pub fn field_from_robot(&self, field_from_optical: &Isometry3<f64>) -> Isometry3<f64> {
        field_from_optical * self.robot_from_optical().inverse()
    }

    /// The camera's optical-frame field pose given the robot's.
    pub fn field_from_optical(&self, field_from_robot: &Isometry3<f64>) -> Isometry3<f64> {
        field_from_robot * self.robot_from_optical()
    }
}

/// The WPILib camera-frame orientation (x forward, y left, z up) of an optical-frame pose: what
/// `phil-detect` and `TagDetections` report.
pub fn field_from_camera(field_from_optical: &Isometry3<f64>) -> Isometry3<f64> {
    field_from_optical
        * Isometry3::from_parts(Translation3::identity(), camera_from_optical().inverse())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn optical_axes_point_where_documented() {
        let q = camera_from_optical();
        // Optical z (out of the lens) is camera x; optical x (right) is camera −y; y (down) −z.
        assert!((q * Vector3::z() - Vector3::x()).norm() < 1e-12);
        assert!((q * Vector3::x() + Vector3::y()).norm() < 1e-12);
        assert!((q * Vector3::y() + Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn plane_frame_is_a_right_handed_relabeling_of_the_tag_frame() {
        let q = tag_from_plane();
        assert!((q * Vector3::x() - Vector3::y()).norm() < 1e-12);
        assert!((q * Vector3::y() - Vector3::z()).norm() < 1e-12);
        assert!((q * Vector3::z() - Vector3::x()).norm() < 1e-12);
        let s = 0.2;
        for (c3, c2) in tag_corners(s).iter().zip(plane_corners(s)) {
            let p = q * Vector3::new(c2[0], c2[1], 0.0);
            assert!((p - c3.coords).norm() < 1e-12);
        }
    }

    #[test]
    fn positive_pitch_tips_the_camera_down() {
        let q = rotation_from_rpy(0.0, 0.3, 0.0);
        assert!((q * Vector3::x()).z < 0.0);
    }

    #[test]
    fn mount_round_trips() {
        let m = Mount::new([0.3, -0.1, 0.5], [0.05, -0.25, 0.4]);
        let robot = isometry_from_pose2d(&Pose2d::new(3.0, 2.0, 1.0));
        let cam = m.field_from_optical(&robot);
        let back = pose2d_from_isometry(&m.field_from_robot(&cam));
        assert!((back.x_m - 3.0).abs() < 1e-12 && (back.y_m - 2.0).abs() < 1e-12);
        assert!((back.yaw_rad - 1.0).abs() < 1e-12);
    }
}
