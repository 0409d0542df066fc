//! Camera pose from tag corners: single-tag IPPE with both solutions and their ambiguity,
//! multi-tag PnP (best IPPE start, then Levenberg–Marquardt over every visible corner), the
//! covariance of the solve, and its projection onto the robot's planar pose.

pub mod ippe;
pub mod lm;
pub mod planar;

use nalgebra::{Isometry3, Matrix3, Matrix6, Point3, SMatrix, Translation3, Vector6};
use phil_wire::Pose2d;

use super::geometry::{Mount, plane_corners, pose2d_from_isometry, tag_corners, tag_from_plane};

/// Iterations LM may take; it converges in a handful from an IPPE start.
const MAX_ITERATIONS: usize = 30;

/// One tag in one frame, ready for the solvers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TagObservation {
    pub id: u16,
    /// Undistorted normalised image coordinates (x/z, y/z) of the corners, canonical order.
    pub corners_norm: [[f64; 2]; 4],
    pub field_from_tag: Isometry3<f64>,
}

/// A 6-DoF camera pose solve.
#[derive(Clone, Copy, Debug)]
pub struct CameraSolve {
    pub optical_from_field: Isometry3<f64>,
    /// Covariance of the left perturbation δ = (ω rad, ρ m) of `optical_from_field`.
    pub covariance: Matrix6<f64>,
    pub rms_px: f64,
    /// Corner noise behind `covariance` (residual-estimated, floored), px.
    pub sigma_px: f64,
    pub tags_used: usize,
    /// Single tag: RMS error of the best solution over the other's (0..1, near 1 = ambiguous);
    /// 0 for multi-tag.
    pub ambiguity: f64,
    /// Single tag: the other IPPE solution, refined.
    pub alternative: Option<Isometry3<f64>>,
}

impl CameraSolve {
    pub fn field_from_optical(&self) -> Isometry3<f64> {
        self.optical_from_field.inverse()
    }
}

/// Solves the camera pose from every observation; `None` when no start is usable or the
/// geometry is degenerate. `min_sigma_px` floors the corner noise behind the covariance.
pub fn solve(
    obs: &[TagObservation],
    tag_size_m: f64,
    focal_px: [f64; 2],
    min_sigma_px: f64,
) -> Option<CameraSolve> {
    if obs.is_empty() || tag_size_m.is_nan() || tag_size_m <= 0.0 {
        return None;
    }
    let plane = plane_corners(tag_size_m);
    let (points, norm) = flatten(obs, tag_size_m);
    // Each tag's two IPPE poses, as camera poses in the field.
    let mut starts: Vec<Isometry3<f64>> = Vec::with_capacity(2 * obs.len());
    let plane_in_tag = Isometry3::from_parts(Translation3::identity(), tag_from_plane());
    for o in obs {
        if let Some(sols) = ippe::square_poses(&o.corners_norm, &plane) {
            let plane_from_field = (o.field_from_tag * plane_in_tag).inverse();
            for (optical_from_plane, err) in sols {
                if err.is_finite() {
                    starts.push(optical_from_plane * plane_from_field);
                }
            }
        }
    }
    if obs.len() == 1 {
        // Both solutions refined separately: their residual ratio is the ambiguity.
        let mut refined: Vec<lm::Refined> = starts
            .iter()
            .filter_map(|s| lm::refine(s, &points, &norm, focal_px, MAX_ITERATIONS))
            .collect();
        refined.sort_by(|a, b| a.cost_px2.total_cmp(&b.cost_px2));
        let best = *refined.first()?;
        let alt = refined.get(1).filter(|a| {
            // The same minimum reached from both starts is no alternative.
            a.optical_from_field
                .rotation
                .angle_to(&best.optical_from_field.rotation)
                > 1e-3
        });
        let ambiguity = match alt {
            Some(a) if a.cost_px2 > 0.0 => (best.cost_px2 / a.cost_px2).sqrt().min(1.0),
            Some(_) => 1.0,
            None => 0.0,
        };
        return Some(CameraSolve {
            optical_from_field: best.optical_from_field,
            covariance: best.covariance(min_sigma_px)?,
            rms_px: best.rms_px(),
            sigma_px: best.sigma_px(min_sigma_px),
            tags_used: 1,
            ambiguity,
            alternative: alt.map(|a| a.optical_from_field),
        });
    }
    // Multi-tag: rank every tag's starts on all corners, refine the two best.
    let mut ranked: Vec<(f64, Isometry3<f64>)> = starts
        .iter()
        .filter_map(|s| lm::cost(s, &points, &norm, focal_px).map(|c| (c, *s)))
        .collect();
    ranked.sort_by(|a, b| a.0.total_cmp(&b.0));
    let best = ranked
        .iter()
        .take(2)
        .filter_map(|(_, s)| lm::refine(s, &points, &norm, focal_px, MAX_ITERATIONS))
        .min_by(|a, b| a.cost_px2.total_cmp(&b.cost_px2))?;
    Some(CameraSolve {
        optical_from_field: best.optical_from_field,
        covariance: best.covariance(min_sigma_px)?,
        rms_px: best.rms_px(),
        sigma_px: best.sigma_px(min_sigma_px),
        tags_used: obs.len(),
        ambiguity: 0.0,
        alternative: None,
    })
}

/// How level the robot is known to stand: the mount's uncertainty as the floor prior's σ.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FloorSigmas {
    /// Camera height error of the mount (and the robot's own bounce), m.
    pub height_m: f64,
    /// Mount roll / pitch error (and the robot rocking on its wheels), rad.
    pub level_rad: f64,
}

/// A solve with the robot held (softly) level on the floor.
#[derive(Clone, Copy, Debug)]
pub struct FloorSolve {
    pub optical_from_field: Isometry3<f64>,
    /// Covariance of δ (corners and floor prior together), as in [`CameraSolve::covariance`].
    pub covariance: Matrix6<f64>,
    /// RMS pixel reprojection error of the corners (the prior not included).
    pub rms_px: f64,
    /// How much worse corners + prior fit than the free 6-DoF solve, in units of the corner
    /// variance: about χ²(3) when the mount is right, large when it is not.
    pub chi2_increase: f64,
}

/// Refines `free` (the unconstrained multi-tag solve) with the floor prior of `mount`: the
/// robot's height, roll and pitch are known up to `sigmas`, so the solve trades only x, y and
/// yaw against the corners. The corner noise is the free solve's (`free.sigma_px`).
pub fn solve_on_floor(
    obs: &[TagObservation],
    tag_size_m: f64,
    focal_px: [f64; 2],
    free: &CameraSolve,
    mount: &Mount,
    sigmas: FloorSigmas,
) -> Option<FloorSolve> {
    let prior = lm::FloorPrior {
        optical_from_robot: mount.robot_from_optical().inverse(),
        height_sigma_m: sigmas.height_m,
        level_sigma_rad: sigmas.level_rad,
        sigma_px: free.sigma_px,
    };
    if !prior.is_valid() {
        return None;
    }
    let (points, norm) = flatten(obs, tag_size_m);
    let free_cost = lm::cost(&free.optical_from_field, &points, &norm, focal_px)?;
    let r = lm::refine_with_prior(
        &free.optical_from_field,
        &points,
        &norm,
        focal_px,
        MAX_ITERATIONS,
        Some(&prior),
    )?;
    let s2 = free.sigma_px * free.sigma_px;
    Some(FloorSolve {
        optical_from_field: r.optical_from_field,
        covariance: r.covariance_for_sigma(free.sigma_px)?,
        rms_px: r.rms_px(),
        chi2_increase: ((r.cost_px2 + r.prior_cost_px2 - free_cost) / s2).max(0.0),
    })
}

/// The corners' field points and normalised observations, flattened, for the planar solve.
pub fn flatten(obs: &[TagObservation], tag_size_m: f64) -> (Vec<Point3<f64>>, Vec<[f64; 2]>) {
    let tag_pts = tag_corners(tag_size_m);
    let mut points = Vec::with_capacity(4 * obs.len());
    let mut norm = Vec::with_capacity(4 * obs.len());
    for o in obs {
        for (c, n) in tag_pts.iter().zip(&o.corners_norm) {
            points.push(o.field_from_tag * c);
            norm.push(*n);
        }
    }
    (points, norm)
}

/// The robot's planar pose and its (x, y, yaw) covariance, marginalised from the 6-DoF camera
/// covariance through the mount (first-order, central differences).
pub fn robot_pose(
    optical_from_field: &Isometry3<f64>,
    covariance: &Matrix6<f64>,
    mount: &Mount,
) -> (Pose2d, Matrix3<f64>) {
    let pose_of = |d: &Vector6<f64>| {
        let t = lm::apply_step(optical_from_field, d);
        pose2d_from_isometry(&mount.field_from_robot(&t.inverse()))
    };
    let center = pose_of(&Vector6::zeros());
    let mut g = SMatrix::<f64, 3, 6>::zeros();
    let h = 1e-6;
    for k in 0..6 {
        let mut d = Vector6::zeros();
        d[k] = h;
        let a = pose_of(&d);
        let b = pose_of(&(-d));
        g[(0, k)] = (a.x_m - b.x_m) / (2.0 * h);
        g[(1, k)] = (a.y_m - b.y_m) / (2.0 * h);
        g[(2, k)] = phil_fusion::angle::wrap(a.yaw_rad - b.yaw_rad) / (2.0 * h);
    }
    let cov = g * covariance * g.transpose();
    (center, 0.5 * (cov + cov.transpose()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::FieldLayout;
    use crate::geometry::isometry_from_pose2d;

    fn observe(
        field: &FieldLayout,
        ids: &[u16],
        field_from_optical: &Isometry3<f64>,
        s: f64,
    ) -> Vec<TagObservation> {
        let optical_from_field = field_from_optical.inverse();
        ids.iter()
            .map(|&id| {
                let t = field.tag(id).unwrap();
                let corners = tag_corners(s).map(|c| {
                    let p = optical_from_field * (t.field_from_tag * c);
                    [p.x / p.z, p.y / p.z]
                });
                TagObservation {
                    id,
                    corners_norm: corners,
                    field_from_tag: t.field_from_tag,
                }
            })
            .collect()
    }

    #[test]
    fn multi_tag_exact_and_robot_covariance_is_sane() {
        let field = FieldLayout::preset("2026-welded").unwrap();
        let mount = Mount::new([0.2, 0.0, 0.5], [0.0, -0.35, 0.0]);
        // Facing the red-side hub tags 9 and 10 (on x = 12.519, facing +x) from 3 m.
        let robot = Pose2d::new(15.5, 3.9, std::f64::consts::PI);
        let cam = mount.field_from_optical(&isometry_from_pose2d(&robot));
        let obs = observe(&field, &[9, 10], &cam, 0.1651);
        let sol = solve(&obs, 0.1651, [600.0, 600.0], 0.2).unwrap();
        assert_eq!(sol.tags_used, 2);
        let est = sol.field_from_optical();
        assert!((est.translation.vector - cam.translation.vector).norm() < 1e-6);
        let (p, cov) = robot_pose(&sol.optical_from_field, &sol.covariance, &mount);
        assert!((p.x_m - robot.x_m).abs() < 1e-6 && (p.y_m - robot.y_m).abs() < 1e-6);
        // 0.2 px corner noise at 3 m: millimetres to centimetres, not metres or micrometres.
        let sx = cov[(0, 0)].sqrt();
        assert!((1e-4..0.2).contains(&sx), "{sx}");
        assert!(cov.determinant() > 0.0);
    }

    #[test]
    fn floor_solve_is_exact_for_a_right_mount_and_flags_a_wrong_one() {
        let field = FieldLayout::preset("2026-welded").unwrap();
        let mount = Mount::new([0.2, 0.0, 0.5], [0.0, -0.35, 0.0]);
        let robot = Pose2d::new(15.5, 3.9, std::f64::consts::PI);
        let cam = mount.field_from_optical(&isometry_from_pose2d(&robot));
        let obs = observe(&field, &[9, 10], &cam, 0.1651);
        let f = [600.0, 600.0];
        let free = solve(&obs, 0.1651, f, 0.2).unwrap();
        let sigmas = FloorSigmas {
            height_m: 0.005,
            level_rad: 0.002,
        };
        let fl = solve_on_floor(&obs, 0.1651, f, &free, &mount, sigmas).unwrap();
        let est = fl.optical_from_field.inverse();
        assert!((est.translation.vector - cam.translation.vector).norm() < 1e-6);
        assert!(fl.chi2_increase < 1e-6, "{}", fl.chi2_increase);
        // The prior tightens the robot's covariance compared with the free solve.
        let (_, c_free) = robot_pose(&free.optical_from_field, &free.covariance, &mount);
        let (_, c_floor) = robot_pose(&fl.optical_from_field, &fl.covariance, &mount);
        assert!(c_floor.trace() < c_free.trace());
        // The config says 10 cm higher than the camera is: the floor no longer fits.
        let wrong = Mount::new([0.2, 0.0, 0.6], [0.0, -0.35, 0.0]);
        let fl = solve_on_floor(&obs, 0.1651, f, &free, &wrong, sigmas).unwrap();
        assert!(fl.chi2_increase > 100.0, "{}", fl.chi2_increase);
        // Invalid σ: no solve rather than a division by zero.
        let bad = FloorSigmas {
            height_m: 0.0,
            level_rad: 0.002,
        };
        assert!(solve_on_floor(&obs, 0.1651, f, &free, &mount, bad).is_none());
    }
}
