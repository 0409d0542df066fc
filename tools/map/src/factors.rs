//! The residuals of the joint problem, generic over the scalar so tiny-solver differentiates
//! them (forward-mode dual numbers). Every residual is whitened: unit variance when the model
//! holds.

use nalgebra::{DVector, Isometry3, Matrix3, RealField, Vector3};
use phil_camera_model::model::{CameraModel, Distortion};
use tiny_solver::factors::Factor;

use super::odometry::Pose2;

fn c<T: RealField>(v: f64) -> T {
    T::from_f64(v).expect("f64 converts")
}

/// Rotation of a rotation vector (Rodrigues), exact derivative at zero.
pub fn rot_exp<T: RealField>(w: [T; 3]) -> Matrix3<T> {
    let th2 =
        w[0].clone() * w[0].clone() + w[1].clone() * w[1].clone() + w[2].clone() * w[2].clone();
    let (a, b) = if th2 < c(1e-10) {
        (
            c::<T>(1.0) - th2.clone() / c(6.0),
            c::<T>(0.5) - th2.clone() / c(24.0),
        )
    } else {
        let th = th2.clone().sqrt();
        (
            th.clone().sin() / th.clone(),
            (c::<T>(1.0) - th.clone().cos()) / th2.clone(),
        )
    };
    let [x, y, z] = w;
    let k = Matrix3::new(
        T::zero(),
        -z.clone(),
        y.clone(),
        z,
        T::zero(),
        -x.clone(),
        -y,
        x,
        T::zero(),
    );
    Matrix3::identity() + k.clone() * a + (k.clone() * k) * b
}

fn rot_z<T: RealField>(yaw: T) -> Matrix3<T> {
    let (s, co) = (yaw.clone().sin(), yaw.cos());
    Matrix3::new(
        co.clone(),
        -s.clone(),
        T::zero(),
        s,
        co,
        T::zero(),
        T::zero(),
        T::zero(),
        T::one(),
    )
}

fn wrap<T: RealField>(a: T) -> T {
    a.clone().sin().atan2(a.cos())
}

/// OpenCV distortion on normalised coordinates, any scalar.
fn distort<T: RealField>(d: &Distortion, x: T, y: T) -> (T, T) {
    let r2 = x.clone() * x.clone() + y.clone() * y.clone();
    let r4 = r2.clone() * r2.clone();
    let r6 = r4.clone() * r2.clone();
    let radial = (c::<T>(1.0) + r2.clone() * c(d.k1) + r4.clone() * c(d.k2) + r6.clone() * c(d.k3))
        / (c::<T>(1.0) + r2.clone() * c(d.k4) + r4 * c(d.k5) + r6 * c(d.k6));
    let xy = x.clone() * y.clone();
    let xd = x.clone() * radial.clone()
        + xy.clone() * c(2.0 * d.p1)
        + (r2.clone() + x.clone() * x.clone() * c(2.0)) * c(d.p2);
    let yd =
        y.clone() * radial + (r2 + y.clone() * y.clone() * c(2.0)) * c(d.p1) + xy * c(2.0 * d.p2);
    (xd, yd)
}

/// The motion from a frame's node to the capture time, moved by the camera's clock error `dt`
/// along the robot's velocity there (robot frame at capture: vx, vy m/s, yaw rate rad/s).
fn shifted_offset<T: RealField>(offset: &Pose2, velocity: &[f64; 3], dt: T) -> (T, T, T) {
    let (s, co) = offset[2].sin_cos();
    let (vx, vy) = (
        co * velocity[0] - s * velocity[1],
        s * velocity[0] + co * velocity[1],
    );
    (
        c::<T>(offset[0]) + dt.clone() * c(vx),
        c::<T>(offset[1]) + dt.clone() * c(vy),
        c::<T>(offset[2]) + dt * c(velocity[2]),
    )
}

/// The other frame an observation between two frames is also placed from, and how much.
///
/// The dead reckoning from one frame to a capture a few tens of ms away has errors of its own
/// (direction-dependent wheel scale, slip), the same sign capture after capture. Placed from
/// its nearest frame alone, every capture inherits them; placed as the time-weighted blend of
/// the poses the two frames around it predict, the error the odometry makes between the two
/// frames (which the frames themselves, fixed by the cameras, expose) is shared out linearly.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Blend {
    /// Dead-reckoned motion from the other frame to the capture time.
    pub offset: Pose2,
    /// The other frame's weight in the blend, in (0, 1): the capture's time between the two
    /// frames, from the nearest.
    pub weight: f64,
}

/// The robot's pose at a capture (field x, y, yaw), from its frame's node, or blended with the
/// other frame around it, both moved by the camera's clock offset `dt`.
fn robot_at_capture<T: RealField>(
    node: &DVector<T>,
    offset: &Pose2,
    velocity: &[f64; 3],
    dt: T,
    other: Option<(&DVector<T>, &Blend)>,
) -> (T, T, T) {
    let from = |node: &DVector<T>, offset: &Pose2| {
        let yaw = node[2].clone();
        let (s, co) = (yaw.clone().sin(), yaw.clone().cos());
        let (ox, oy, oyaw) = shifted_offset(offset, velocity, dt.clone());
        (
            node[0].clone() + co.clone() * ox.clone() - s.clone() * oy.clone(),
            node[1].clone() + s * ox + co * oy,
            yaw + oyaw,
        )
    };
    let a = from(node, offset);
    match other {
        None => a,
        Some((other, blend)) => {
            let b = from(other, &blend.offset);
            let w = c::<T>(blend.weight);
            let keep = c::<T>(1.0 - blend.weight);
            (
                a.0 * keep.clone() + b.0 * w.clone(),
                a.1 * keep + b.1 * w.clone(),
                a.2.clone() + wrap(b.2 - a.2) * w,
            )
        }
    }
}

/// A tag's pose as the solver holds it: a fixed reference pose composed with a 6-vector
/// (rotation vector in the tag frame, translation in the field frame), so the variable stays
/// small and the parametrisation has no singularity near the solution.
#[derive(Clone, Copy, Debug)]
pub struct TagFrame {
    pub r0: Matrix3<f64>,
    pub t0: Vector3<f64>,
}

impl TagFrame {
    pub fn new(field_from_tag: &Isometry3<f64>) -> Self {
        Self {
            r0: field_from_tag.rotation.to_rotation_matrix().into_inner(),
            t0: field_from_tag.translation.vector,
        }
    }

    fn apply<T: RealField>(&self, d: &DVector<T>) -> (Matrix3<T>, Vector3<T>) {
        let r = self.r0.map(c::<T>) * rot_exp([d[0].clone(), d[1].clone(), d[2].clone()]);
        let t = Vector3::new(
            c::<T>(self.t0.x) + d[3].clone(),
            c::<T>(self.t0.y) + d[4].clone(),
            c::<T>(self.t0.z) + d[5].clone(),
        );
        (r, t)
    }

    /// The pose for a variable value.
    pub fn pose(&self, d: &DVector<f64>) -> Isometry3<f64> {
        let (r, t) = self.apply(d);
        Isometry3::from_parts(t.into(), nalgebra::UnitQuaternion::from_matrix(&r))
    }
}

/// A tag's four corners seen in one image. Variables: the frame's robot pose (x, y, yaw), the
/// tag (see [`TagFrame`]) and the camera's (κx, κy, ρ, dt): focal-length scales (fx·κx, fy·κy),
/// which let a calibration that does not match the images be corrected by the gyro and the
/// wheels; a range scale (poses only); and its clock offset (s).
#[derive(Clone, Debug)]
pub struct CornerFactor {
    /// Dead-reckoned motion from the frame's node to the capture time, and the robot's
    /// velocity then (for the camera's clock offset, the fourth camera variable).
    pub offset: Pose2,
    pub velocity: [f64; 3],
    /// The other frame around the capture, when there is one (its node is the factor's
    /// fourth variable).
    pub blend: Option<Blend>,
    pub r_robot_optical: Matrix3<f64>,
    pub t_robot_optical: Vector3<f64>,
    pub tag: TagFrame,
    /// Tag-frame corners (m).
    pub corners: [Vector3<f64>; 4],
    pub measured_px: [[f64; 2]; 4],
    pub model: CameraModel,
    pub inv_sigma_px: f64,
}

impl CornerFactor {
    /// Unwhitened pixel residuals (predicted − measured), for the noise estimates.
    pub fn pixel_errors(
        &self,
        node: &DVector<f64>,
        tag: &DVector<f64>,
        focal: &DVector<f64>,
        other: Option<&DVector<f64>>,
    ) -> [f64; 8] {
        let r = self.eval(node, tag, focal, other, 1.0);
        std::array::from_fn(|i| r[i])
    }

    fn eval<T: RealField>(
        &self,
        node: &DVector<T>,
        tag: &DVector<T>,
        focal: &DVector<T>,
        other: Option<&DVector<T>>,
        w: f64,
    ) -> DVector<T> {
        let fx = focal[0].clone() * c(self.model.fx_px);
        let fy = focal[1].clone() * c(self.model.fy_px);
        let (rx, ry, yaw) = robot_at_capture(
            node,
            &self.offset,
            &self.velocity,
            focal[3].clone(),
            other.zip(self.blend.as_ref()),
        );
        let r_field_robot = rot_z(yaw);
        let r_field_optical = r_field_robot.clone() * self.r_robot_optical.map(c::<T>);
        let t_field_optical =
            r_field_robot * self.t_robot_optical.map(c::<T>) + Vector3::new(rx, ry, T::zero());
        let r_optical_field = r_field_optical.transpose();
        let (r_tag, t_tag) = self.tag.apply(tag);
        let mut out = DVector::<T>::zeros(8);
        for (k, corner) in self.corners.iter().enumerate() {
            let p_field = r_tag.clone() * corner.map(c::<T>) + t_tag.clone();
            let p = r_optical_field.clone() * (p_field - t_field_optical.clone());
            // Behind the camera only while far from the solution: keep the numbers finite.
            let z = if p.z < c(1e-3) { c(1e-3) } else { p.z.clone() };
            let (xd, yd) = distort(
                &self.model.distortion,
                p.x.clone() / z.clone(),
                p.y.clone() / z,
            );
            let u = xd * fx.clone() + c(self.model.cx_px);
            let v = yd * fy.clone() + c(self.model.cy_px);
            out[2 * k] = (u - c(self.measured_px[k][0])) * c(w);
            out[2 * k + 1] = (v - c(self.measured_px[k][1])) * c(w);
        }
        out
    }
}

impl<T: RealField> Factor<T> for CornerFactor {
    fn residual_func(&self, params: &[DVector<T>]) -> DVector<T> {
        self.eval(
            &params[0],
            &params[1],
            &params[2],
            params.get(3),
            self.inv_sigma_px,
        )
    }
}

/// Which half of a single-tag pose a [`PoseFactor`] scores: they get separate robust losses, so
/// a flipped orientation does not throw away a good position.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PosePart {
    /// Range (relative) and the two bearing angles of the tag centre.
    Position,
    /// The tag's orientation in the camera frame.
    Rotation,
}

/// A single-tag pose (tag in the optical frame). Variables: as [`CornerFactor`]; the focal
/// scales compress or stretch the measured bearings (x/z by κx, y/z by κy), as a calibration
/// with the wrong focal length does to a pose; the third component scales the ranges (a pose
/// computed for the wrong marker size or focal length has all its ranges scaled).
#[derive(Clone, Debug)]
pub struct PoseFactor {
    pub offset: Pose2,
    pub velocity: [f64; 3],
    pub blend: Option<Blend>,
    pub r_robot_optical: Matrix3<f64>,
    pub t_robot_optical: Vector3<f64>,
    pub tag: TagFrame,
    pub part: PosePart,
    /// Measured tag centre (optical frame, m), its unit direction's two perpendiculars, and
    /// the measured rotation (tag → optical).
    pub t_meas: Vector3<f64>,
    pub e1: Vector3<f64>,
    pub e2: Vector3<f64>,
    pub r_meas: Matrix3<f64>,
    /// 1σ of (relative range, bearing) or of the rotation.
    pub sigma: [f64; 2],
}

impl PoseFactor {
    /// Unwhitened residuals: (relative range, bearing 1, bearing 2) or the rotation vector.
    pub fn raw(
        &self,
        node: &DVector<f64>,
        tag: &DVector<f64>,
        focal: &DVector<f64>,
        other: Option<&DVector<f64>>,
    ) -> [f64; 3] {
        let r = self.eval(node, tag, focal, other, [1.0, 1.0]);
        [r[0], r[1], r[2]]
    }

    fn eval<T: RealField>(
        &self,
        node: &DVector<T>,
        tag: &DVector<T>,
        focal: &DVector<T>,
        other: Option<&DVector<T>>,
        w: [f64; 2],
    ) -> DVector<T> {
        let (rx, ry, yaw) = robot_at_capture(
            node,
            &self.offset,
            &self.velocity,
            focal[3].clone(),
            other.zip(self.blend.as_ref()),
        );
        let r_field_robot = rot_z(yaw);
        let r_field_optical = r_field_robot.clone() * self.r_robot_optical.map(c::<T>);
        let t_field_optical =
            r_field_robot * self.t_robot_optical.map(c::<T>) + Vector3::new(rx, ry, T::zero());
        let r_optical_field = r_field_optical.transpose();
        let (r_tag, t_tag) = self.tag.apply(tag);
        match self.part {
            PosePart::Position => {
                let p = r_optical_field * (t_tag - t_field_optical);
                let range = p.dot(&p).sqrt();
                let m = self.t_meas.norm();
                let q = Vector3::new(
                    p.x.clone() * focal[0].clone(),
                    p.y.clone() * focal[1].clone(),
                    p.z.clone(),
                );
                let u = q.clone() / q.dot(&q).sqrt();
                DVector::from_vec(vec![
                    (range * focal[2].clone() - c(m)) * c(w[0] / m),
                    u.dot(&self.e1.map(c::<T>)) * c(w[1]),
                    u.dot(&self.e2.map(c::<T>)) * c(w[1]),
                ])
            }
            PosePart::Rotation => {
                let r_pred = r_optical_field * r_tag;
                let e = self.r_meas.transpose().map(c::<T>) * r_pred;
                let k = c::<T>(0.5 * w[0]);
                DVector::from_vec(vec![
                    (e[(2, 1)].clone() - e[(1, 2)].clone()) * k.clone(),
                    (e[(0, 2)].clone() - e[(2, 0)].clone()) * k.clone(),
                    (e[(1, 0)].clone() - e[(0, 1)].clone()) * k,
                ])
            }
        }
    }
}

impl<T: RealField> Factor<T> for PoseFactor {
    fn residual_func(&self, params: &[DVector<T>]) -> DVector<T> {
        self.eval(
            &params[0],
            &params[1],
            &params[2],
            params.get(3),
            [1.0 / self.sigma[0], 1.0 / self.sigma[1]],
        )
    }
}

/// Wheels + gyro between two consecutive frames. Variables: both robot poses, the wheel
/// distance scale (one for the whole run: nominal wheel constants are a few % off) and the
/// gyro's bias (rad/s, one for the whole run: a gyro's heading drifts steadily, even while the
/// robot stands still, and uncorrected that drift turns the whole map about the start).
#[derive(Clone, Copy, Debug)]
pub struct OdometryFactor {
    /// Dead-reckoned motion, in the first frame's robot frame.
    pub delta: Pose2,
    /// Time between the two frames (s): the bias's share of the turn.
    pub dt_s: f64,
    pub sigma_xy_m: f64,
    pub sigma_yaw_rad: f64,
}

impl<T: RealField> Factor<T> for OdometryFactor {
    fn residual_func(&self, params: &[DVector<T>]) -> DVector<T> {
        let (a, b, scale) = (&params[0], &params[1], params[2][0].clone());
        let gyro_bias = params[3][0].clone();
        let (s, co) = (a[2].clone().sin(), a[2].clone().cos());
        let (dx, dy) = (b[0].clone() - a[0].clone(), b[1].clone() - a[1].clone());
        let lx = co.clone() * dx.clone() + s.clone() * dy.clone();
        let ly = co * dy - s * dx;
        let wxy = c::<T>(1.0 / self.sigma_xy_m);
        let turn = c::<T>(self.delta[2]) - gyro_bias * c(self.dt_s);
        DVector::from_vec(vec![
            (lx - scale.clone() * c(self.delta[0])) * wxy.clone(),
            (ly - scale * c(self.delta[1])) * wxy,
            wrap(b[2].clone() - a[2].clone() - turn) * c(1.0 / self.sigma_yaw_rad),
        ])
    }
}

/// A Gaussian prior `(x − mean) / σ` on a variable's components.
#[derive(Clone, Debug)]
pub struct PriorFactor {
    pub mean: Vec<f64>,
    pub sigma: Vec<f64>,
}

impl<T: RealField> Factor<T> for PriorFactor {
    fn residual_func(&self, params: &[DVector<T>]) -> DVector<T> {
        DVector::from_iterator(
            self.mean.len(),
            (0..self.mean.len())
                .map(|i| (params[0][i].clone() - c(self.mean[i])) * c(1.0 / self.sigma[i])),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_vector_matches_nalgebra() {
        let w = [0.3, -0.2, 1.1];
        let r = rot_exp(w);
        let n = nalgebra::Rotation3::new(Vector3::from(w)).into_inner();
        assert!((r - n).norm() < 1e-12);
        assert!((rot_exp([0.0; 3]) - Matrix3::identity()).norm() < 1e-15);
    }

    #[test]
    fn distortion_matches_the_camera_model() {
        let d = Distortion::from_opencv(&[-0.28, 0.09, 0.001, -0.0005, -0.012]).unwrap();
        let (a, b) = distort(&d, 0.3, -0.2);
        let (x, y) = d.apply(0.3, -0.2);
        assert!((a - x).abs() < 1e-15 && (b - y).abs() < 1e-15);
    }
}

#[cfg(test)]
mod corner_tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use phil_camera_model::geometry::{Mount, isometry_from_pose2d, tag_corners};
    use phil_camera_model::model::CameraModel;

    /// A corner factor for `tag` (size 0.165 m or as given) seen exactly, from the camera on
    /// `mount` with the robot at `robot`: the measured corners are the true projections.
    fn seen_exactly(
        model: CameraModel,
        mount: &Mount,
        robot: &phil_wire::Pose2d,
        tag: &Isometry3<f64>,
        size_m: f64,
        offset: Pose2,
        velocity: [f64; 3],
    ) -> CornerFactor {
        let field_from_optical = mount.field_from_optical(&isometry_from_pose2d(robot));
        let corners = tag_corners(size_m);
        let px: Vec<[f64; 2]> = corners
            .iter()
            .map(|c| {
                model
                    .project(&(field_from_optical.inverse() * (tag * c)).coords)
                    .unwrap()
            })
            .collect();
        CornerFactor {
            offset,
            velocity,
            blend: None,
            r_robot_optical: mount
                .robot_from_optical()
                .rotation
                .to_rotation_matrix()
                .into_inner(),
            t_robot_optical: mount.robot_from_optical().translation.vector,
            tag: TagFrame::new(tag),
            corners: corners.map(|c| c.coords),
            measured_px: [px[0], px[1], px[2], px[3]],
            model,
            inv_sigma_px: 1.0,
        }
    }

    /// The residual is zero at the truth: the factor projects exactly as the camera model and
    /// the mount do.
    #[test]
    fn corner_residual_vanishes_at_the_truth() {
        let model = CameraModel {
            width_px: 1280,
            height_px: 800,
            fx_px: 900.0,
            fy_px: 905.0,
            cx_px: 641.0,
            cy_px: 398.0,
            distortion: Distortion::from_opencv(&[-0.2, 0.05, 0.001, -0.001, 0.0]).unwrap(),
        };
        let mount = Mount::new([0.25, -0.1, 0.4], [0.02, -0.15, 0.3]);
        let robot = phil_wire::Pose2d::new(1.0, 2.0, 0.7);
        let node = [0.9, 1.95, 0.65];
        // offset from node to the robot at capture time
        let offset = crate::odometry::between(&node, &[robot.x_m, robot.y_m, robot.yaw_rad]);
        let field_from_optical = mount.field_from_optical(&isometry_from_pose2d(&robot));
        // A tag 3 m ahead of the camera, facing back at it, tilted.
        let tag_pos = field_from_optical * nalgebra::Point3::new(0.3, 0.1, 3.0);
        let tag = Isometry3::from_parts(
            Translation3::from(tag_pos.coords),
            UnitQuaternion::from_euler_angles(0.1, -0.3, 0.7 + 0.3 + std::f64::consts::PI),
        );
        let f = seen_exactly(model, &mount, &robot, &tag, 0.165, offset, [0.3, 0.1, 0.2]);
        let e = f.pixel_errors(
            &DVector::from_row_slice(&node),
            &DVector::zeros(6),
            &DVector::from_vec(vec![1.0, 1.0, 1.0, 0.0]),
            None,
        );
        assert!(e.iter().all(|v| v.abs() < 1e-9), "{e:?}");
    }

    /// A capture between two frames, with dead reckoning that reads 3 % long: from its nearest
    /// frame alone the predicted corners are off; blended with the other frame they are exact
    /// (the error is linear in the travel, and the blend shares it out linearly).
    #[test]
    fn a_capture_between_two_frames_is_placed_from_both() {
        let model = CameraModel::ideal(640, 480, 70f64.to_radians());
        let mount = Mount::new([0.25, 0.0, 0.45], [0.0, -0.17, 0.0]);
        // The robot strafes 0.4 m to its left at yaw 0.3 between the frames (across the
        // camera's view, where an error shows most); the capture is 30 % of the way.
        let at = |u: f64| {
            [
                1.0 - 0.4 * u * 0.3f64.sin(),
                2.0 + 0.4 * u * 0.3f64.cos(),
                0.3,
            ]
        };
        let (a, b, capture) = (at(0.0), at(1.0), at(0.3));
        let robot = phil_wire::Pose2d::new(capture[0], capture[1], capture[2]);
        let field_from_optical = mount.field_from_optical(&isometry_from_pose2d(&robot));
        let tag_pos = field_from_optical * nalgebra::Point3::new(0.2, -0.1, 2.5);
        let tag = Isometry3::from_parts(
            Translation3::from(tag_pos.coords),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3 + std::f64::consts::PI),
        );
        let long = |from: &Pose2| {
            let d = crate::odometry::between(from, &capture);
            [1.03 * d[0], 1.03 * d[1], d[2]]
        };
        let mut f = seen_exactly(model, &mount, &robot, &tag, 0.1651, long(&a), [0.0; 3]);
        let (node_a, node_b) = (DVector::from_row_slice(&a), DVector::from_row_slice(&b));
        let focal = DVector::from_vec(vec![1.0, 1.0, 1.0, 0.0]);
        let worst = |e: [f64; 8]| e.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let alone = worst(f.pixel_errors(&node_a, &DVector::zeros(6), &focal, None));
        f.blend = Some(Blend {
            offset: long(&b),
            weight: 0.3,
        });
        let blended = worst(f.pixel_errors(&node_a, &DVector::zeros(6), &focal, Some(&node_b)));
        assert!(alone > 0.4, "the 3.6 mm error shows: {alone} px");
        assert!(blended < 1e-6, "blended: {blended} px");
    }

    /// The gyro's bias is the turn the odometry adds per second: at the true bias the turn
    /// residual vanishes.
    #[test]
    fn the_gyro_bias_is_taken_out_of_the_turn() {
        let f = OdometryFactor {
            // 0.1 rad really, read with 2 mrad/s of bias over 0.1 s.
            delta: [0.1, 0.0, 0.1 + 0.0002],
            dt_s: 0.1,
            sigma_xy_m: 0.001,
            sigma_yaw_rad: 0.0001,
        };
        let (a, b) = (
            DVector::from_row_slice(&[0.0, 0.0, 0.0]),
            DVector::from_row_slice(&[0.1, 0.0, 0.1]),
        );
        let r = |bias: f64| -> f64 {
            let e: DVector<f64> = f.residual_func(&[
                a.clone(),
                b.clone(),
                DVector::from_element(1, 1.0),
                DVector::from_element(1, bias),
            ]);
            e[2]
        };
        assert!(r(0.002).abs() < 1e-9, "{}", r(0.002));
        assert!((r(0.0) + 2.0).abs() < 1e-6, "{}", r(0.0));
    }
}
