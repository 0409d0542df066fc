//! Tag detection → robot field pose, and an honest covariance for it.
//!
//! The covariance comes from a camera-agnostic pixel-noise model propagated through the same
//! pose composition (finite-difference Jacobian): a small tag far away has an uncertain
//! orientation, and a rotation error of the tag swings the computed robot position around the
//! tag — so position and heading errors of a single-tag fix are strongly correlated, and the
//! covariance says so. Nothing here knows which camera is well calibrated.

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::Serialize;

use super::dataset::{Camera, FieldTag};

/// Noise of one single-tag detection. Defaults are generic webcam/tag numbers, not fitted.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct VisionNoise {
    /// Corner localisation noise (px): sub-pixel corner refinement on a moving 640×480 webcam.
    pub corner_sigma_px: f64,
    /// Relative focal-length (range scale) uncertainty of a typical calibration.
    pub focal_scale_sigma: f64,
    /// Bearing error from principal point / distortion calibration (rad).
    pub bearing_sigma_rad: f64,
    /// Tag map and camera mount error, position (m) and yaw (rad).
    pub map_sigma_m: f64,
    pub map_sigma_rad: f64,
    /// Out-of-plane angle uncertainty grows as 1/sin(view angle); below this sine (nearly
    /// head-on, where a square's tilt is ambiguous) it stops growing.
    pub min_view_sin: f64,
    /// Upper bound of the tag orientation σ (rad).
    pub max_rot_sigma_rad: f64,
}

impl Default for VisionNoise {
    fn default() -> Self {
        Self {
            corner_sigma_px: 0.5,
            focal_scale_sigma: 0.02,
            bearing_sigma_rad: 0.005,
            map_sigma_m: 0.015,
            map_sigma_rad: 0.017,
            min_view_sin: 0.25,
            max_rot_sigma_rad: 0.5,
        }
    }
}

/// Robot pose `(x, y, yaw)` from one detection, plus the robot origin's height (a sanity check:
/// ~0 for a good detection).
pub fn robot_pose(
    tag: &FieldTag,
    cam: &Camera,
    r_cam_tag: &Matrix3<f64>,
    t_cam_tag: &Vector3<f64>,
) -> ([f64; 3], f64) {
    // T_field_robot = T_field_tag · T_tag_cam · T_cam_robot.
    let r_tag_cam = r_cam_tag.transpose();
    let t_tag_cam = -(r_tag_cam * t_cam_tag);
    let r_cam_robot = cam.r_robot_optical.transpose();
    let t_cam_robot = -(r_cam_robot * cam.t_robot_optical_m);
    let r_field_cam = tag.r_field_marker * r_tag_cam;
    let t_field_cam = tag.r_field_marker * t_tag_cam + tag.t_field_m;
    let r_field_robot = r_field_cam * r_cam_robot;
    let t_field_robot = r_field_cam * t_cam_robot + t_field_cam;
    let yaw = r_field_robot[(1, 0)].atan2(r_field_robot[(0, 0)]);
    ([t_field_robot[0], t_field_robot[1], yaw], t_field_robot[2])
}

/// Rotation matrix of a Rodrigues vector.
pub fn rodrigues(r: &[f64; 3]) -> Matrix3<f64> {
    Rotation3::new(Vector3::new(r[0], r[1], r[2])).into_inner()
}

/// A converted detection.
#[derive(Clone, Copy, Debug)]
pub struct Fix {
    pub pose: [f64; 3],
    /// Row-major covariance of (x, y, yaw).
    pub cov: [f64; 9],
    pub range_m: f64,
    pub z_m: f64,
}

/// Pose and covariance of one detection.
pub fn detection_fix(
    noise: &VisionNoise,
    tag: &FieldTag,
    cam: &Camera,
    tag_size_m: f64,
    r_vec: &[f64; 3],
    t_vec: &[f64; 3],
) -> Option<Fix> {
    let r = rodrigues(r_vec);
    let t = Vector3::from(*t_vec);
    let range = t.norm();
    if !(range.is_finite() && range > 1e-3) {
        return None;
    }
    let (pose, z) = robot_pose(tag, cam, &r, &t);
    if !pose.iter().all(|v| v.is_finite()) {
        return None;
    }
    let f = 0.5 * (cam.fx_px + cam.fy_px);
    let size_px = f * tag_size_m / range;
    let los = t / range;
    // View angle: between the tag's face normal and the line to the camera.
    let normal = r.column(2).into_owned();
    let sin_view = (1.0 - normal.dot(&(-los)).powi(2)).max(0.0).sqrt();
    let rel_px = noise.corner_sigma_px / size_px;
    let s_out = (std::f64::consts::SQRT_2 * rel_px / sin_view.max(noise.min_view_sin))
        .min(noise.max_rot_sigma_rad);
    let s_in = rel_px.min(noise.max_rot_sigma_rad);
    let s_range = range * (rel_px.powi(2) + noise.focal_scale_sigma.powi(2)).sqrt();
    let s_lat =
        range * ((noise.corner_sigma_px / f).powi(2) + noise.bearing_sigma_rad.powi(2)).sqrt();
    // Perpendiculars to the line of sight.
    let e1 = {
        let c = los.cross(&Vector3::y());
        if c.norm() > 1e-6 {
            c.normalize()
        } else {
            Vector3::x()
        }
    };
    let e2 = los.cross(&e1);
    let sig = [s_out, s_out, s_in, s_range, s_lat, s_lat];
    let h = 1e-6;
    let mut cov = Matrix3::<f64>::zeros();
    for (k, s) in sig.iter().enumerate() {
        let (mut rp, mut tp) = (r, t);
        match k {
            0..=2 => {
                let mut d = Vector3::zeros();
                d[k] = h;
                rp = r * Rotation3::new(d).into_inner();
            }
            3 => tp = t + los * h,
            4 => tp = t + e1 * h,
            _ => tp = t + e2 * h,
        }
        let (p2, _) = robot_pose(tag, cam, &rp, &tp);
        let j = Vector3::new(
            (p2[0] - pose[0]) / h,
            (p2[1] - pose[1]) / h,
            phil_fusion::angle::wrap(p2[2] - pose[2]) / h,
        );
        cov += j * j.transpose() * (s * s);
    }
    cov[(0, 0)] += noise.map_sigma_m.powi(2);
    cov[(1, 1)] += noise.map_sigma_m.powi(2);
    cov[(2, 2)] += noise.map_sigma_rad.powi(2);
    let cov = (cov + cov.transpose()) * 0.5;
    let mut out = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            out[i * 3 + j] = cov[(i, j)];
        }
    }
    Some(Fix {
        pose,
        cov: out,
        range_m: range,
        z_m: z,
    })
}
