//! IPPE (Collins & Bartoli, "Infinitesimal Plane-based Pose Estimation", IJCV 2014): both poses
//! of a planar square seen by a calibrated camera, in closed form.
//!
//! A small or distant tag is often compatible with two poses that mirror its tilt about the line
//! of sight; IPPE returns both, so the caller can score them (the ambiguity ratio) or break the
//! tie with other knowledge (the gyro, see [`super::planar`]).

use nalgebra::{
    Isometry3, Matrix2, Matrix3, Rotation3, SMatrix, SVector, Translation3, UnitQuaternion, Vector3,
};

/// The two poses of the square (plane frame: corners at (±s/2, ±s/2, 0)) in the optical frame,
/// best first, with their RMS reprojection errors in normalised image units.
pub fn square_poses(
    corners_norm: &[[f64; 2]; 4],
    plane_corners: &[[f64; 2]; 4],
) -> Option<[(Isometry3<f64>, f64); 2]> {
    // Homography from the unit-scaled model plane: better conditioned than metres.
    let half = (plane_corners[1][0] - plane_corners[0][0]).abs() * 0.5;
    if !(half.is_finite() && half > 0.0) {
        return None;
    }
    let unit: [[f64; 2]; 4] = plane_corners.map(|c| [c[0] / half, c[1] / half]);
    let h = homography(&unit, corners_norm)?;
    let (p, q) = (h[(0, 2)], h[(1, 2)]);
    // Jacobian of the plane → image map at the model origin (H normalised so h22 = 1).
    let j = Matrix2::new(
        h[(0, 0)] - h[(2, 0)] * p,
        h[(0, 1)] - h[(2, 1)] * p,
        h[(1, 0)] - h[(2, 0)] * q,
        h[(1, 1)] - h[(2, 1)] * q,
    );
    let [r1, r2] = rotations(&j, p, q)?;
    let mut out = [r1, r2].map(|r| {
        let t = translation(&r, plane_corners, corners_norm);
        let pose = Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
        );
        let err = rms_error(&pose, plane_corners, corners_norm);
        (pose, err)
    });
    if out
        .iter()
        .any(|(p, e)| !e.is_finite() || p.translation.z <= 0.0)
    {
        // Keep only a usable solution, duplicated, rather than none.
        let good = out
            .iter()
            .find(|(p, e)| e.is_finite() && p.translation.z > 0.0)
            .copied()?;
        return Some([good, (good.0, f64::INFINITY)]);
    }
    if out[1].1 < out[0].1 {
        out.swap(0, 1);
    }
    Some(out)
}

/// RMS distance between projected model corners and the observations, normalised units.
pub fn rms_error(
    optical_from_plane: &Isometry3<f64>,
    plane: &[[f64; 2]; 4],
    obs: &[[f64; 2]; 4],
) -> f64 {
    let mut ss = 0.0;
    for (m, o) in plane.iter().zip(obs) {
        let p = optical_from_plane * nalgebra::Point3::new(m[0], m[1], 0.0);
        if p.z <= 1e-9 {
            return f64::INFINITY;
        }
        ss += (p.x / p.z - o[0]).powi(2) + (p.y / p.z - o[1]).powi(2);
    }
    (ss / 4.0).sqrt()
}

/// Homography H (h22 = 1) with `to ~ H · from` for four point pairs.
fn homography(from: &[[f64; 2]; 4], to: &[[f64; 2]; 4]) -> Option<Matrix3<f64>> {
    let mut a = SMatrix::<f64, 8, 8>::zeros();
    let mut b = SVector::<f64, 8>::zeros();
    for i in 0..4 {
        let [x, y] = from[i];
        let [u, v] = to[i];
        let r = 2 * i;
        a.row_mut(r)
            .copy_from_slice(&[x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]);
        a.row_mut(r + 1)
            .copy_from_slice(&[0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]);
        b[r] = u;
        b[r + 1] = v;
    }
    let h = a.lu().solve(&b)?;
    if h.iter().any(|v| !v.is_finite()) {
        return None;
    }
    Some(Matrix3::new(
        h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0,
    ))
}

/// The two rotations compatible with Jacobian `j` of the plane→image map at the point that
/// images to (p, q).
fn rotations(j: &Matrix2<f64>, p: f64, q: f64) -> Option<[Matrix3<f64>; 2]> {
    // Rotate the camera so the model origin's ray is the optical axis; there the Jacobian is
    // (up to scale) the top-left 2×2 block of the rotation.
    let v = Vector3::new(p, q, 1.0).normalize();
    let rv = Rotation3::rotation_between(&v, &Vector3::z())?;
    let rt = rv.inverse();
    let m = rt.matrix();
    let b = Matrix2::new(
        m[(0, 0)] - p * m[(2, 0)],
        m[(0, 1)] - p * m[(2, 1)],
        m[(1, 0)] - q * m[(2, 0)],
        m[(1, 1)] - q * m[(2, 1)],
    );
    let a = b.try_inverse()? * j;
    // Largest singular value of A.
    let ata00 = a[(0, 0)].powi(2) + a[(0, 1)].powi(2);
    let ata01 = a[(0, 0)] * a[(1, 0)] + a[(0, 1)] * a[(1, 1)];
    let ata11 = a[(1, 0)].powi(2) + a[(1, 1)].powi(2);
    let gamma2 = 0.5 * (ata00 + ata11 + ((ata00 - ata11).powi(2) + 4.0 * ata01 * ata01).sqrt());
    if !(gamma2.is_finite() && gamma2 > 1e-24) {
        return None;
    }
    let r = a / gamma2.sqrt();
    let b0 = (1.0 - r[(0, 0)].powi(2) - r[(1, 0)].powi(2))
        .max(0.0)
        .sqrt();
    let mut b1 = (1.0 - r[(0, 1)].powi(2) - r[(1, 1)].powi(2))
        .max(0.0)
        .sqrt();
    if -r[(0, 0)] * r[(0, 1)] - r[(1, 0)] * r[(1, 1)] < 0.0 {
        b1 = -b1;
    }
    let build = |s: f64| {
        let c1 = Vector3::new(r[(0, 0)], r[(1, 0)], s * b0);
        let c2 = Vector3::new(r[(0, 1)], r[(1, 1)], s * b1);
        let c3 = c1.cross(&c2);
        let local = Matrix3::from_columns(&[c1, c2, c3]);
        // Nearest true rotation: with noisy corners the two columns are only nearly orthogonal.
        Rotation3::from_matrix_eps(&(m * local), 1e-12, 50, Rotation3::identity()).into_inner()
    };
    Some([build(1.0), build(-1.0)])
}

/// Least-squares translation for a known rotation (linear in t once the depth is multiplied out).
fn translation(r: &Matrix3<f64>, plane: &[[f64; 2]; 4], obs: &[[f64; 2]; 4]) -> Vector3<f64> {
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for (m, o) in plane.iter().zip(obs) {
        let p = r * Vector3::new(m[0], m[1], 0.0);
        let (u, v) = (o[0], o[1]);
        for (row, rhs) in [
            (Vector3::new(1.0, 0.0, -u), u * p.z - p.x),
            (Vector3::new(0.0, 1.0, -v), v * p.z - p.y),
        ] {
            ata += row * row.transpose();
            atb += row * rhs;
        }
    }
    ata.try_inverse()
        .map(|inv| inv * atb)
        .unwrap_or_else(Vector3::zeros)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::plane_corners;

    fn project(pose: &Isometry3<f64>, plane: &[[f64; 2]; 4]) -> [[f64; 2]; 4] {
        plane.map(|m| {
            let p = pose * nalgebra::Point3::new(m[0], m[1], 0.0);
            [p.x / p.z, p.y / p.z]
        })
    }

    #[test]
    fn recovers_the_true_pose_among_the_two() {
        let plane = plane_corners(0.1651);
        for (t, rpy) in [
            (Vector3::new(0.2, -0.1, 2.0), (2.6, 0.3, 0.2)),
            (Vector3::new(-0.5, 0.3, 4.0), (3.0, -0.6, 1.0)),
            (Vector3::new(0.0, 0.0, 0.6), (2.2, 0.0, -0.4)),
        ] {
            let truth = Isometry3::from_parts(
                Translation3::from(t),
                UnitQuaternion::from_euler_angles(rpy.0, rpy.1, rpy.2),
            );
            let obs = project(&truth, &plane);
            let sols = square_poses(&obs, &plane).unwrap();
            let best = &sols[0].0;
            assert!(sols[0].1 < 1e-9, "{}", sols[0].1);
            assert!((best.translation.vector - t).norm() < 1e-6, "{best:?}");
            assert!(best.rotation.angle_to(&truth.rotation) < 1e-6);
            assert!(sols[1].1 >= sols[0].1);
        }
    }

    #[test]
    fn degenerate_input_is_none_not_a_panic() {
        let plane = plane_corners(0.1651);
        assert!(square_poses(&[[0.0; 2]; 4], &plane).is_none());
        assert!(square_poses(&[[f64::NAN; 2]; 4], &plane).is_none());
    }
}
