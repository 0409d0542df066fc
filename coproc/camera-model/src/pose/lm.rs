//! Levenberg–Marquardt refinement of a camera pose over SE(3), minimising pixel reprojection
//! error, and the covariance that falls out of the final linearisation.
//!
//! The pose is `optical_from_field`; a step δ = (ω, ρ) acts from the left,
//! `T ← (Exp(ω), ρ) ∘ T`, i.e. every camera-frame point moves as `P ← Exp(ω)·P + ρ`, whose
//! Jacobian is `[−[P]×  I]`. Residuals are in pixels: normalised-coordinate errors times the focal
//! lengths, so the covariance's scale is the corner noise measured in pixels.
//!
//! An optional [`FloorPrior`] adds three soft residuals for a camera on a robot standing on the
//! floor: the robot origin's height and the two components of its tilt, each zero with the mount's
//! uncertainty as σ. They are weighed against the corners in pixel units (`σ_px / σ_prior`), so
//! σ_px²·(JᵀJ)⁻¹ stays the covariance of the whole solve, prior included.

use nalgebra::{Isometry3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6};

/// The robot stands level on the floor, up to the mount's uncertainty.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FloorPrior {
    /// The robot frame in optical coordinates: the mount, inverted.
    pub optical_from_robot: Isometry3<f64>,
    /// σ of the robot origin's height above the floor (camera height error of the mount), m.
    pub height_sigma_m: f64,
    /// σ of each tilt component (mount roll / pitch error, robot rocking), rad.
    pub level_sigma_rad: f64,
    /// The corner noise the prior is weighed against, px.
    pub sigma_px: f64,
}

impl FloorPrior {
    /// The three weighted residuals (px units) at `optical_from_field`.
    pub fn residuals(&self, t: &Isometry3<f64>) -> Vector3<f64> {
        let field_from_robot = t.inverse() * self.optical_from_robot;
        let up = field_from_robot.rotation * Vector3::z();
        Vector3::new(
            field_from_robot.translation.z / self.height_sigma_m,
            up.x / self.level_sigma_rad,
            up.y / self.level_sigma_rad,
        ) * self.sigma_px
    }

    /// Residuals and their Jacobian in δ (central differences: three cheap residuals).
    fn linearize(&self, t: &Isometry3<f64>) -> (Vector3<f64>, nalgebra::Matrix3x6<f64>) {
        let r = self.residuals(t);
        let mut j = nalgebra::Matrix3x6::zeros();
        let h = 1e-7;
        for k in 0..6 {
            let mut d = Vector6::zeros();
            d[k] = h;
            let a = self.residuals(&apply_step(t, &d));
            let b = self.residuals(&apply_step(t, &(-d)));
            j.set_column(k, &((a - b) / (2.0 * h)));
        }
        (r, j)
    }

    pub fn is_valid(&self) -> bool {
        [self.height_sigma_m, self.level_sigma_rad, self.sigma_px]
            .iter()
            .all(|v| v.is_finite() && *v > 0.0)
    }
}

/// Result of a refinement.
#[derive(Clone, Copy, Debug)]
pub struct Refined {
    pub optical_from_field: Isometry3<f64>,
    /// Sum of squared pixel residuals (the prior's not included).
    pub cost_px2: f64,
    /// Sum of the prior's squared weighted residuals (px²); 0 without a prior.
    pub prior_cost_px2: f64,
    /// JᵀJ at the solution (px² per unit δ²): the information matrix up to the noise variance.
    pub jtj: Matrix6<f64>,
    pub points: usize,
}

impl Refined {
    pub fn rms_px(&self) -> f64 {
        (self.cost_px2 / self.points.max(1) as f64).sqrt()
    }

    /// The corner noise estimated from the residual (six parameters fitted), never below
    /// `min_sigma_px`.
    pub fn sigma_px(&self, min_sigma_px: f64) -> f64 {
        let dof = (2 * self.points).saturating_sub(6).max(1) as f64;
        (self.cost_px2 / dof)
            .max(min_sigma_px * min_sigma_px)
            .sqrt()
    }

    /// Covariance of δ: σ²·(JᵀJ)⁻¹, σ² estimated from the residual (sum of squares over the
    /// degrees of freedom left), never below `min_sigma_px`² — with one tag only two degrees of
    /// freedom remain and a lucky near-zero residual would otherwise claim absurd confidence.
    pub fn covariance(&self, min_sigma_px: f64) -> Option<Matrix6<f64>> {
        let sigma = self.sigma_px(min_sigma_px);
        let inv = self.jtj.try_inverse()?;
        let cov = inv * (sigma * sigma);
        // Symmetrise away round-off; a non-positive diagonal means the geometry is degenerate.
        let cov = 0.5 * (cov + cov.transpose());
        (cov.diagonal().iter().all(|v| v.is_finite() && *v > 0.0)).then_some(cov)
    }

    /// Covariance of δ for a known corner noise: σ²·(JᵀJ)⁻¹. With a [`FloorPrior`] weighed
    /// against the same σ, this is the posterior of corners and prior together.
    pub fn covariance_for_sigma(&self, sigma_px: f64) -> Option<Matrix6<f64>> {
        let cov = self.jtj.try_inverse()? * (sigma_px * sigma_px);
        let cov = 0.5 * (cov + cov.transpose());
        (cov.diagonal().iter().all(|v| v.is_finite() && *v > 0.0)).then_some(cov)
    }
}

/// Applies a left step δ = (ω, ρ).
pub fn apply_step(t: &Isometry3<f64>, d: &Vector6<f64>) -> Isometry3<f64> {
    let step = Isometry3::from_parts(
        Translation3::new(d[3], d[4], d[5]),
        UnitQuaternion::from_scaled_axis(Vector3::new(d[0], d[1], d[2])),
    );
    step * t
}

/// Sum of squared pixel residuals; `None` if any point is behind the camera.
pub fn cost(
    t: &Isometry3<f64>,
    points: &[Point3<f64>],
    obs: &[[f64; 2]],
    focal_px: [f64; 2],
) -> Option<f64> {
    let mut c = 0.0;
    for (x, o) in points.iter().zip(obs) {
        let p = t * x;
        if p.z <= 1e-6 {
            return None;
        }
        let ex = focal_px[0] * (p.x / p.z - o[0]);
        let ey = focal_px[1] * (p.y / p.z - o[1]);
        c += ex * ex + ey * ey;
    }
    Some(c)
}

/// JᵀJ, Jᵀr and the cost at `t`.
fn linearize(
    t: &Isometry3<f64>,
    points: &[Point3<f64>],
    obs: &[[f64; 2]],
    focal_px: [f64; 2],
) -> Option<(Matrix6<f64>, Vector6<f64>, f64)> {
    let mut jtj = Matrix6::zeros();
    let mut jtr = Vector6::zeros();
    let mut c = 0.0;
    for (x, o) in points.iter().zip(obs) {
        let p = t * x;
        if p.z <= 1e-6 {
            return None;
        }
        let iz = 1.0 / p.z;
        let (u, v) = (p.x * iz, p.y * iz);
        let r = [focal_px[0] * (u - o[0]), focal_px[1] * (v - o[1])];
        c += r[0] * r[0] + r[1] * r[1];
        // d(u, v)/dP, scaled by the focal lengths.
        let du = Vector3::new(focal_px[0] * iz, 0.0, -focal_px[0] * u * iz);
        let dv = Vector3::new(0.0, focal_px[1] * iz, -focal_px[1] * v * iz);
        for (g, ri) in [(du, r[0]), (dv, r[1])] {
            // dP/dω = −[P]×, so g·(−[P]× e_k) = (P × g)_k; dP/dρ = I.
            let w = p.coords.cross(&g);
            let row = Vector6::new(w.x, w.y, w.z, g.x, g.y, g.z);
            jtj += row * row.transpose();
            jtr += row * ri;
        }
    }
    Some((jtj, jtr, c))
}

/// Refines `init` by Levenberg–Marquardt; `None` if the start is unusable (points behind).
pub fn refine(
    init: &Isometry3<f64>,
    points: &[Point3<f64>],
    obs: &[[f64; 2]],
    focal_px: [f64; 2],
    max_iterations: usize,
) -> Option<Refined> {
    refine_with_prior(init, points, obs, focal_px, max_iterations, None)
}

/// Pixel cost plus the prior's.
fn total_cost(
    t: &Isometry3<f64>,
    points: &[Point3<f64>],
    obs: &[[f64; 2]],
    focal_px: [f64; 2],
    prior: Option<&FloorPrior>,
) -> Option<f64> {
    let c = cost(t, points, obs, focal_px)?;
    Some(c + prior.map_or(0.0, |p| p.residuals(t).norm_squared()))
}

/// Linearisation of corners and prior: (JᵀJ, Jᵀr, pixel cost, prior cost).
fn linearize_all(
    t: &Isometry3<f64>,
    points: &[Point3<f64>],
    obs: &[[f64; 2]],
    focal_px: [f64; 2],
    prior: Option<&FloorPrior>,
) -> Option<(Matrix6<f64>, Vector6<f64>, f64, f64)> {
    let (mut jtj, mut jtr, c) = linearize(t, points, obs, focal_px)?;
    let mut pc = 0.0;
    if let Some(p) = prior {
        let (r, j) = p.linearize(t);
        jtj += j.transpose() * j;
        jtr += j.transpose() * r;
        pc = r.norm_squared();
    }
    Some((jtj, jtr, c, pc))
}

/// [`refine`] with an optional floor prior; `None` also for an invalid prior.
pub fn refine_with_prior(
    init: &Isometry3<f64>,
    points: &[Point3<f64>],
    obs: &[[f64; 2]],
    focal_px: [f64; 2],
    max_iterations: usize,
    prior: Option<&FloorPrior>,
) -> Option<Refined> {
    if points.len() != obs.len() || points.len() < 3 || prior.is_some_and(|p| !p.is_valid()) {
        return None;
    }
    let mut t = *init;
    let (mut jtj, mut jtr, mut c_px, mut c_prior) =
        linearize_all(&t, points, obs, focal_px, prior)?;
    let mut c = c_px + c_prior;
    let mut lambda = 1e-3;
    for _ in 0..max_iterations {
        let mut a = jtj;
        for k in 0..6 {
            a[(k, k)] += lambda * (jtj[(k, k)] + 1e-9);
        }
        let Some(step) = a.cholesky().map(|ch| ch.solve(&(-jtr))) else {
            lambda *= 10.0;
            if lambda > 1e12 {
                break;
            }
            continue;
        };
        let candidate = apply_step(&t, &step);
        match total_cost(&candidate, points, obs, focal_px, prior) {
            Some(nc) if nc < c => {
                let improvement = c - nc;
                t = candidate;
                let Some(lin) = linearize_all(&t, points, obs, focal_px, prior) else {
                    break;
                };
                (jtj, jtr, c_px, c_prior) = lin;
                c = c_px + c_prior;
                lambda = (lambda / 3.0).max(1e-12);
                if improvement <= 1e-12 * (1.0 + c) || step.norm() < 1e-12 {
                    break;
                }
            }
            _ => {
                lambda *= 4.0;
                if lambda > 1e12 {
                    break;
                }
            }
        }
    }
    Some(Refined {
        optical_from_field: t,
        cost_px2: c_px,
        prior_cost_px2: c_prior,
        jtj,
        points: points.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> (Isometry3<f64>, Vec<Point3<f64>>) {
        let truth = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 3.0),
            UnitQuaternion::from_euler_angles(0.1, -0.3, 0.05),
        );
        let pts = vec![
            Point3::new(-0.3, -0.2, 0.0),
            Point3::new(0.3, -0.2, 0.1),
            Point3::new(0.3, 0.2, -0.1),
            Point3::new(-0.3, 0.25, 0.0),
            Point3::new(0.0, 0.0, 0.3),
            Point3::new(0.1, -0.1, -0.2),
        ];
        (truth, pts)
    }

    fn observe(t: &Isometry3<f64>, pts: &[Point3<f64>]) -> Vec<[f64; 2]> {
        pts.iter()
            .map(|x| {
                let p = t * x;
                [p.x / p.z, p.y / p.z]
            })
            .collect()
    }

    #[test]
    fn converges_from_a_rough_start() {
        let (truth, pts) = scene();
        let obs = observe(&truth, &pts);
        let start = apply_step(&truth, &Vector6::new(0.05, -0.04, 0.03, 0.1, -0.1, 0.3));
        let r = refine(&start, &pts, &obs, [600.0, 600.0], 50).unwrap();
        assert!(r.rms_px() < 1e-6, "{}", r.rms_px());
        assert!((r.optical_from_field.translation.vector - truth.translation.vector).norm() < 1e-6);
    }

    #[test]
    fn analytic_jacobian_matches_finite_differences() {
        let (truth, pts) = scene();
        let mut obs = observe(&truth, &pts);
        obs[0][0] += 0.01;
        let f = [600.0, 610.0];
        let (_, jtr, c0) = linearize(&truth, &pts, &obs, f).unwrap();
        // ∇cost = 2·Jᵀr.
        for k in 0..6 {
            let mut d = Vector6::zeros();
            d[k] = 1e-7;
            let cp = cost(&apply_step(&truth, &d), &pts, &obs, f).unwrap();
            let cm = cost(&apply_step(&truth, &(-d)), &pts, &obs, f).unwrap();
            let g = (cp - cm) / 2e-7;
            assert!(
                (g - 2.0 * jtr[k]).abs() < 1e-4 * (1.0 + g.abs()),
                "{k}: {g} vs {}",
                2.0 * jtr[k]
            );
        }
        assert!(c0 > 0.0);
    }

    #[test]
    fn covariance_matches_monte_carlo() {
        let (truth, pts) = scene();
        let f = [600.0, 600.0];
        let sigma_px = 0.5;
        let clean = observe(&truth, &pts);
        let mut rng = 12345u64;
        let mut gauss = move || {
            // Box–Muller on a 64-bit LCG: enough for a statistics check.
            let mut u = || {
                rng = rng
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((rng >> 11) as f64 + 0.5) / (1u64 << 53) as f64
            };
            let (a, b) = (u(), u());
            (-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos()
        };
        let n = 400;
        let mut tz = Vec::with_capacity(n);
        let mut predicted = 0.0;
        for _ in 0..n {
            let obs: Vec<[f64; 2]> = clean
                .iter()
                .map(|o| {
                    [
                        o[0] + sigma_px * gauss() / f[0],
                        o[1] + sigma_px * gauss() / f[1],
                    ]
                })
                .collect();
            let r = refine(&truth, &pts, &obs, f, 50).unwrap();
            tz.push(r.optical_from_field.translation.z);
            // t' = Exp(ω)·t + ρ, so dt'_z/dδ = (t_y, −t_x, 0, 0, 0, 1).
            let t = r.optical_from_field.translation.vector;
            let g = Vector6::new(t.y, -t.x, 0.0, 0.0, 0.0, 1.0);
            predicted += (g.transpose() * r.covariance(0.0).unwrap() * g)[(0, 0)];
        }
        let mean = tz.iter().sum::<f64>() / n as f64;
        let var = tz.iter().map(|z| (z - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let ratio = var / (predicted / n as f64);
        assert!(
            (0.6..1.6).contains(&ratio),
            "empirical / predicted variance {ratio}"
        );
    }
}
