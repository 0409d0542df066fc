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
    let th2 = w[0].clone() * w[0].clone() + w[1].clone() * w[1].clone() + w[2].clone() * w[2].clone();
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
    let yd = y.clone() * radial
        + (r2 + y.clone() * y.clone() * c(2.0)) * c(d.p1)
        + xy * c(2.0 * d.p2);
    (xd, yd)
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
        Isometry3::from_parts(
            t.into(),
            nalgebra::UnitQuaternion::from_matrix(&r),
        )
    }
}

/// A tag's four corners seen in one image. Variables: the frame's robot pose (x, y, yaw) and
/// the tag (see [`TagFrame`]).
#[derive(Clone, Debug)]
pub struct CornerFactor {
    /// Dead-reckoned motion from the frame's node to the capture time.
    pub offset: Pose2,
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
    pub fn pixel_errors(&self, node: &DVector<f64>, tag: &DVector<f64>) -> [f64; 8] {
        let r = self.eval(node, tag, 1.0);
        std::array::from_fn(|i| r[i])
    }

    fn eval<T: RealField>(&self, node: &DVector<T>, tag: &DVector<T>, w: f64) -> DVector<T> {
        let yaw = node[2].clone();
        let (s, co) = (yaw.clone().sin(), yaw.clone().cos());
        let (ox, oy) = (c::<T>(self.offset[0]), c::<T>(self.offset[1]));
        let rx = node[0].clone() + co.clone() * ox.clone() - s.clone() * oy.clone();
        let ry = node[1].clone() + s * ox + co * oy;
        let r_field_robot = rot_z(yaw + c(self.offset[2]));
        let r_field_optical = r_field_robot.clone() * self.r_robot_optical.map(c::<T>);
        let t_field_optical = r_field_robot * self.t_robot_optical.map(c::<T>)
            + Vector3::new(rx, ry, T::zero());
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
            let u = xd * c(self.model.fx_px) + c(self.model.cx_px);
            let v = yd * c(self.model.fy_px) + c(self.model.cy_px);
            out[2 * k] = (u - c(self.measured_px[k][0])) * c(w);
            out[2 * k + 1] = (v - c(self.measured_px[k][1])) * c(w);
        }
        out
    }
}

impl<T: RealField> Factor<T> for CornerFactor {
    fn residual_func(&self, params: &[DVector<T>]) -> DVector<T> {
        self.eval(&params[0], &params[1], self.inv_sigma_px)
    }
}

/// Wheels + gyro between two consecutive frames. Variables: both robot poses and the wheel
/// distance scale (one for the whole run: nominal wheel constants are a few % off).
#[derive(Clone, Copy, Debug)]
pub struct OdometryFactor {
    /// Dead-reckoned motion, in the first frame's robot frame.
    pub delta: Pose2,
    pub sigma_xy_m: f64,
    pub sigma_yaw_rad: f64,
}

impl<T: RealField> Factor<T> for OdometryFactor {
    fn residual_func(&self, params: &[DVector<T>]) -> DVector<T> {
        let (a, b, scale) = (&params[0], &params[1], params[2][0].clone());
        let (s, co) = (a[2].clone().sin(), a[2].clone().cos());
        let (dx, dy) = (b[0].clone() - a[0].clone(), b[1].clone() - a[1].clone());
        let lx = co.clone() * dx.clone() + s.clone() * dy.clone();
        let ly = co * dy - s * dx;
        let wxy = c::<T>(1.0 / self.sigma_xy_m);
        DVector::from_vec(vec![
            (lx - scale.clone() * c(self.delta[0])) * wxy.clone(),
            (ly - scale * c(self.delta[1])) * wxy,
            wrap(b[2].clone() - a[2].clone() - c(self.delta[2])) * c(1.0 / self.sigma_yaw_rad),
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
