//! The gyro-constrained solve: the robot stands level on the floor and the IMU knows its heading,
//! so only (x, y, yaw) are free, and yaw has a prior from the gyro.
//!
//! This is what breaks single-tag ambiguity: IPPE's two poses differ by a mirror of the tag's tilt
//! about the line of sight, which for a camera on a level robot means a different camera height,
//! roll and heading. With the robot pinned to the floor and yaw pinned near the gyro's, the wrong
//! one no longer fits the corners.

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};
use phil_wire::Pose2d;

use crate::geometry::{Mount, isometry_from_pose2d};
use phil_fusion::angle;

/// A planar solution.
#[derive(Clone, Copy, Debug)]
pub struct PlanarSolution {
    pub pose: Pose2d,
    /// Covariance of (x_m, y_m, yaw_rad).
    pub covariance: Matrix3<f64>,
    /// RMS pixel reprojection error (the yaw prior not included).
    pub rms_px: f64,
    /// Total weighted cost (px²), prior included: what candidates are ranked by.
    pub cost: f64,
}

/// The heading prior: field yaw and its standard deviation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct YawPrior {
    pub yaw_rad: f64,
    pub sigma_rad: f64,
}

struct Problem<'a> {
    points: &'a [Point3<f64>],
    obs: &'a [[f64; 2]],
    focal_px: [f64; 2],
    robot_from_optical: Isometry3<f64>,
    prior: YawPrior,
    /// Pixel noise assumed when weighting the prior against the corners.
    sigma_px: f64,
}

impl Problem<'_> {
    /// Pixel residuals then the scaled yaw residual; `None` if a point falls behind the camera.
    fn residuals(&self, x: &Vector3<f64>, out: &mut Vec<f64>) -> Option<()> {
        out.clear();
        let field_from_robot = isometry_from_pose2d(&Pose2d::new(x[0], x[1], x[2]));
        let optical_from_field = (field_from_robot * self.robot_from_optical).inverse();
        for (pt, o) in self.points.iter().zip(self.obs) {
            let p = optical_from_field * pt;
            if p.z <= 1e-6 {
                return None;
            }
            out.push(self.focal_px[0] * (p.x / p.z - o[0]));
            out.push(self.focal_px[1] * (p.y / p.z - o[1]));
        }
        out.push(angle::wrap(x[2] - self.prior.yaw_rad) * self.sigma_px / self.prior.sigma_rad);
        Some(())
    }
}

/// Solves from each start and keeps the lowest cost; `sigma_px` is the corner noise the prior is
/// weighed against (and the floor of the residual-derived noise in the covariance).
pub fn solve(
    points: &[Point3<f64>],
    obs: &[[f64; 2]],
    focal_px: [f64; 2],
    mount: &Mount,
    prior: YawPrior,
    starts: &[Pose2d],
    sigma_px: f64,
) -> Option<PlanarSolution> {
    if points.len() != obs.len()
        || points.len() < 2
        || prior.sigma_rad.is_nan()
        || prior.sigma_rad <= 0.0
    {
        return None;
    }
    let problem = Problem {
        points,
        obs,
        focal_px,
        robot_from_optical: mount.robot_from_optical(),
        prior,
        sigma_px: sigma_px.max(1e-3),
    };
    starts
        .iter()
        .filter_map(|s| refine(&problem, Vector3::new(s.x_m, s.y_m, prior.yaw_rad)))
        .min_by(|a, b| a.cost.total_cmp(&b.cost))
}

fn refine(p: &Problem, start: Vector3<f64>) -> Option<PlanarSolution> {
    let mut x = start;
    let mut r = Vec::with_capacity(2 * p.points.len() + 1);
    let mut r2 = r.clone();
    p.residuals(&x, &mut r)?;
    let mut c: f64 = r.iter().map(|v| v * v).sum();
    let mut lambda = 1e-3;
    let mut jac = vec![Vector3::zeros(); r.len()];
    for _ in 0..60 {
        // Forward differences: three parameters, cheap and robust.
        let h = [1e-6, 1e-6, 1e-7];
        for k in 0..3 {
            let mut xk = x;
            xk[k] += h[k];
            p.residuals(&xk, &mut r2)?;
            for (i, j) in jac.iter_mut().enumerate() {
                j[k] = (r2[i] - r[i]) / h[k];
            }
        }
        let mut jtj = Matrix3::zeros();
        let mut jtr = Vector3::zeros();
        for (j, ri) in jac.iter().zip(&r) {
            jtj += j * j.transpose();
            jtr += j * *ri;
        }
        let mut improved = false;
        while lambda < 1e12 {
            let mut a = jtj;
            for k in 0..3 {
                a[(k, k)] += lambda * (jtj[(k, k)] + 1e-9);
            }
            let Some(step) = a.cholesky().map(|ch| ch.solve(&(-jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let xn = x + step;
            if p.residuals(&xn, &mut r2).is_some() {
                let cn: f64 = r2.iter().map(|v| v * v).sum();
                if cn < c {
                    let done = c - cn <= 1e-12 * (1.0 + c) || step.norm() < 1e-12;
                    x = xn;
                    std::mem::swap(&mut r, &mut r2);
                    c = cn;
                    lambda = (lambda / 3.0).max(1e-12);
                    improved = !done;
                    break;
                }
            }
            lambda *= 4.0;
        }
        if !improved {
            break;
        }
    }
    // Final Jacobian for the covariance.
    let h = [1e-6, 1e-6, 1e-7];
    for k in 0..3 {
        let mut xk = x;
        xk[k] += h[k];
        p.residuals(&xk, &mut r2)?;
        for (i, j) in jac.iter_mut().enumerate() {
            j[k] = (r2[i] - r[i]) / h[k];
        }
    }
    let mut jtj = Matrix3::zeros();
    for j in &jac {
        jtj += j * j.transpose();
    }
    let n_px = 2 * p.points.len();
    let px_cost: f64 = r[..n_px].iter().map(|v| v * v).sum();
    let dof = n_px.saturating_sub(3).max(1) as f64;
    let sigma2 = (px_cost / dof).max(p.sigma_px * p.sigma_px);
    let cov = jtj.try_inverse()? * sigma2;
    let cov = 0.5 * (cov + cov.transpose());
    if !cov.diagonal().iter().all(|v| v.is_finite() && *v > 0.0) {
        return None;
    }
    Some(PlanarSolution {
        pose: Pose2d::new(x[0], x[1], angle::wrap(x[2])),
        covariance: cov,
        rms_px: (px_cost / p.points.len() as f64).sqrt(),
        cost: c,
    })
}
