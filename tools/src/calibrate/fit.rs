//! The calibration fit: OpenCV's pinhole model with 5 or 8 distortion coefficients from planar
//! board views, by nonlinear least squares (`tiny-solver`'s Levenberg–Marquardt with automatic
//! differentiation), with outlier rejection and parameter uncertainties.
//!
//! Needs only `phil-camera-model`: points in, a [`CameraModel`] out.
//!
//! 1. Start: principal point at the image centre, focal lengths from the views' homographies
//!    (Zhang's constraints with the principal point fixed, as OpenCV starts), no distortion, each
//!    view's pose from its homography.
//! 2. Fit everything with a Huber loss (1 px), so a bad corner cannot drag the solution.
//! 3. Reject corners whose residual is beyond max(1 px, 5 × the robust σ) and views whose RMS is
//!    beyond 3 × the median view's; refit with plain least squares.
//! 4. Uncertainties: σ² (JᵀJ)⁻¹ at the solution, σ² from the residuals.

use std::collections::HashMap;

use anyhow::{Result, bail};
use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use phil_camera_model::model::{CameraModel, Distortion};
use tiny_solver::factors::Factor;
use tiny_solver::loss_functions::HuberLoss;
use tiny_solver::optimizer::Optimizer;
use tiny_solver::{LevenbergMarquardtOptimizer, OptimizerOptions, Problem};

/// Which distortion model to fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DistortionModel {
    /// k1, k2, p1, p2, k3 (OpenCV's default).
    Five,
    /// Plus the rational terms k4, k5, k6 (`CALIB_RATIONAL_MODEL`), for wide lenses.
    Eight,
}

impl DistortionModel {
    fn coefficients(self) -> usize {
        match self {
            Self::Five => 5,
            Self::Eight => 8,
        }
    }
}

/// One board view: board points (board frame, m, z = 0) and where they were seen (px).
#[derive(Clone, Debug)]
pub struct View {
    pub name: String,
    pub board_m: Vec<Point3<f64>>,
    pub image_px: Vec<[f64; 2]>,
}

/// Where a corner's residual went.
#[derive(Clone, Copy, Debug)]
pub struct Residual {
    pub view: usize,
    pub image_px: [f64; 2],
    /// Measured − projected, px.
    pub error_px: [f64; 2],
    pub inlier: bool,
}

/// A view's share of the result.
#[derive(Clone, Debug)]
pub struct ViewResult {
    pub name: String,
    /// RMS of its inlier residuals, px (NaN if the view was rejected).
    pub rms_px: f64,
    pub corners: usize,
    pub rejected_corners: usize,
    /// The whole view dropped (its RMS was far beyond the others').
    pub rejected: bool,
    pub camera_from_board: Isometry3<f64>,
}

/// The fitted camera and how well it is known.
#[derive(Clone, Debug)]
pub struct Calibration {
    pub model: CameraModel,
    pub distortion_model: DistortionModel,
    /// RMS reprojection error over all inlier corners, px.
    pub rms_px: f64,
    pub views: Vec<ViewResult>,
    /// One standard deviation of fx, fy, cx, cy (px) and the distortion coefficients, in
    /// OpenCV's order.
    pub sigma: Vec<f64>,
    pub residuals: Vec<Residual>,
}

impl Calibration {
    /// Parameter names in the order of [`Self::sigma`].
    pub fn parameter_names(&self) -> &'static [&'static str] {
        &[
            "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6",
        ][..4 + self.distortion_model.coefficients()]
    }

    /// Parameter values in the order of [`Self::sigma`].
    pub fn parameters(&self) -> Vec<f64> {
        let m = &self.model;
        let d = &m.distortion;
        let all = [
            m.fx_px, m.fy_px, m.cx_px, m.cy_px, d.k1, d.k2, d.p1, d.p2, d.k3, d.k4, d.k5, d.k6,
        ];
        all[..4 + self.distortion_model.coefficients()].to_vec()
    }
}

/// Fewest corners a view needs to take part.
pub const MIN_CORNERS_PER_VIEW: usize = 8;
/// Fewest views a fit needs.
pub const MIN_VIEWS: usize = 4;

/// Fits a camera to the views.
pub fn calibrate(
    views: &[View],
    width_px: u32,
    height_px: u32,
    dm: DistortionModel,
) -> Result<Calibration> {
    let views: Vec<&View> = views
        .iter()
        .filter(|v| v.board_m.len() >= MIN_CORNERS_PER_VIEW && v.board_m.len() == v.image_px.len())
        .collect();
    if views.len() < MIN_VIEWS {
        bail!(
            "{} usable board views (each with at least {MIN_CORNERS_PER_VIEW} corners); need at least {MIN_VIEWS}",
            views.len()
        );
    }
    for v in &views {
        if v.image_px
            .iter()
            .flatten()
            .chain(v.board_m.iter().flat_map(|p| p.coords.iter()))
            .any(|x| !x.is_finite())
        {
            bail!("view {}: non-finite point", v.name);
        }
    }
    let (fx, fy) = initial_focal(&views, width_px, height_px);
    let cx = 0.5 * (width_px as f64 - 1.0);
    let cy = 0.5 * (height_px as f64 - 1.0);
    let nd = dm.coefficients();
    let mut intr = DVector::zeros(4 + nd);
    intr[0] = fx;
    intr[1] = fy;
    intr[2] = cx;
    intr[3] = cy;
    let mut poses: Vec<DVector<f64>> = Vec::with_capacity(views.len());
    for v in &views {
        poses.push(
            initial_pose(v, fx, fy, cx, cy)
                .unwrap_or_else(|| DVector::from_vec(vec![0.0, 0.0, 0.0, 0.0, 0.0, 1.0])),
        );
    }
    let mut inlier: Vec<Vec<bool>> = views.iter().map(|v| vec![true; v.board_m.len()]).collect();
    let mut view_ok = vec![true; views.len()];
    // Robust pass, then rejection, then the plain least-squares pass.
    solve(
        &views,
        &inlier,
        &view_ok,
        &mut intr,
        &mut poses,
        Some(1.0),
        false,
    )?;
    let errs = |intr: &DVector<f64>, poses: &[DVector<f64>]| -> Vec<Vec<[f64; 2]>> {
        views
            .iter()
            .zip(poses)
            .map(|(v, p)| {
                v.board_m
                    .iter()
                    .zip(&v.image_px)
                    .map(|(b, m)| {
                        let q = project(intr.as_slice(), p.as_slice(), [b.x, b.y, b.z]);
                        [m[0] - q[0], m[1] - q[1]]
                    })
                    .collect()
            })
            .collect()
    };
    let e = errs(&intr, &poses);
    let mut norms: Vec<f64> = e.iter().flatten().map(|r| r[0].hypot(r[1])).collect();
    norms.sort_by(f64::total_cmp);
    // Median of |r| for a 2-D Gaussian is 1.177 σ.
    let sigma_robust = norms[norms.len() / 2] / 1.177;
    let cut = (5.0 * sigma_robust).max(1.0);
    for (vi, ve) in e.iter().enumerate() {
        for (ci, r) in ve.iter().enumerate() {
            inlier[vi][ci] = r[0].hypot(r[1]) <= cut;
        }
    }
    let view_rms: Vec<f64> = e
        .iter()
        .zip(&inlier)
        .map(|(ve, il)| rms(ve.iter().zip(il).filter(|(_, k)| **k).map(|(r, _)| *r)))
        .collect();
    let mut sorted = view_rms.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    for (vi, r) in view_rms.iter().enumerate() {
        let kept = inlier[vi].iter().filter(|k| **k).count();
        view_ok[vi] = *r <= (3.0 * median).max(0.5) && kept >= MIN_CORNERS_PER_VIEW;
    }
    if view_ok.iter().filter(|k| **k).count() < MIN_VIEWS {
        bail!("too few views left after outlier rejection");
    }
    solve(
        &views, &inlier, &view_ok, &mut intr, &mut poses, None, false,
    )?;

    let e = errs(&intr, &poses);
    let mut residuals = Vec::new();
    let mut sse = 0.0;
    let mut n_in = 0usize;
    let mut out_views = Vec::new();
    for (vi, v) in views.iter().enumerate() {
        let mut vs = 0.0;
        let mut vn = 0usize;
        for (ci, r) in e[vi].iter().enumerate() {
            let ok = inlier[vi][ci] && view_ok[vi];
            residuals.push(Residual {
                view: vi,
                image_px: v.image_px[ci],
                error_px: *r,
                inlier: ok,
            });
            if ok {
                vs += r[0] * r[0] + r[1] * r[1];
                vn += 1;
            }
        }
        sse += vs;
        n_in += vn;
        out_views.push(ViewResult {
            name: v.name.clone(),
            rms_px: if view_ok[vi] {
                (vs / vn.max(1) as f64).sqrt()
            } else {
                f64::NAN
            },
            corners: v.board_m.len(),
            rejected_corners: inlier[vi].iter().filter(|k| !**k).count(),
            rejected: !view_ok[vi],
            camera_from_board: isometry(poses[vi].as_slice()),
        });
    }
    let sigma = uncertainties(&views, &inlier, &view_ok, &intr, &poses, sse, n_in);
    let d = intr.as_slice();
    let mut coeffs = d[4..].to_vec();
    coeffs.resize(8, 0.0);
    let model = CameraModel {
        width_px,
        height_px,
        fx_px: d[0],
        fy_px: d[1],
        cx_px: d[2],
        cy_px: d[3],
        distortion: Distortion::from_opencv(&coeffs)?,
    };
    model.validate()?;
    Ok(Calibration {
        model,
        distortion_model: dm,
        // Per-coordinate RMS over 2·n residuals would be √2 smaller; OpenCV reports this one.
        rms_px: (sse / n_in.max(1) as f64).sqrt(),
        views: out_views,
        sigma,
        residuals,
    })
}

/// How well an existing calibration explains the views: each view's board pose fitted with the
/// camera held fixed (Huber loss, as the fit's first pass), then the RMS reprojection error over
/// all corners and per view, px.
pub fn check(views: &[View], model: &CameraModel) -> Result<(f64, Vec<f64>)> {
    let views: Vec<&View> = views
        .iter()
        .filter(|v| v.board_m.len() >= MIN_CORNERS_PER_VIEW && v.board_m.len() == v.image_px.len())
        .collect();
    if views.is_empty() {
        bail!("no usable board views");
    }
    let d = &model.distortion;
    let mut intr = DVector::from_vec(vec![
        model.fx_px,
        model.fy_px,
        model.cx_px,
        model.cy_px,
        d.k1,
        d.k2,
        d.p1,
        d.p2,
        d.k3,
        d.k4,
        d.k5,
        d.k6,
    ]);
    let mut poses: Vec<DVector<f64>> = views
        .iter()
        .map(|v| {
            initial_pose(v, model.fx_px, model.fy_px, model.cx_px, model.cy_px)
                .unwrap_or_else(|| DVector::from_vec(vec![0.0, 0.0, 0.0, 0.0, 0.0, 1.0]))
        })
        .collect();
    let inlier: Vec<Vec<bool>> = views.iter().map(|v| vec![true; v.board_m.len()]).collect();
    let ok = vec![true; views.len()];
    solve(&views, &inlier, &ok, &mut intr, &mut poses, Some(1.0), true)?;
    let (mut sse, mut n) = (0.0, 0usize);
    let mut per_view = Vec::new();
    for (v, p) in views.iter().zip(&poses) {
        let (mut vs, mut vn) = (0.0, 0usize);
        for (b, m) in v.board_m.iter().zip(&v.image_px) {
            let q = project(intr.as_slice(), p.as_slice(), [b.x, b.y, b.z]);
            vs += (m[0] - q[0]).powi(2) + (m[1] - q[1]).powi(2);
            vn += 1;
        }
        per_view.push((vs / vn as f64).sqrt());
        sse += vs;
        n += vn;
    }
    Ok(((sse / n as f64).sqrt(), per_view))
}

fn rms(it: impl Iterator<Item = [f64; 2]>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for r in it {
        s += r[0] * r[0] + r[1] * r[1];
        n += 1;
    }
    if n == 0 {
        f64::NAN
    } else {
        (s / n as f64).sqrt()
    }
}

/// One corner's reprojection residual for the solver.
struct CornerFactor {
    board: [f64; 3],
    measured: [f64; 2],
}

impl<T: nalgebra::RealField> Factor<T> for CornerFactor {
    fn residual_func(&self, params: &[DVector<T>]) -> DVector<T> {
        let c = |v: f64| T::from_f64(v).expect("f64 converts");
        let intr: Vec<T> = params[0].iter().cloned().collect();
        let pose: Vec<T> = params[1].iter().cloned().collect();
        let [u, v] = project_generic(
            &intr,
            &pose,
            [c(self.board[0]), c(self.board[1]), c(self.board[2])],
        );
        DVector::from_vec(vec![u - c(self.measured[0]), v - c(self.measured[1])])
    }
}

/// Board point → pixel: `pose` = (rotation vector, translation) of camera_from_board, `intr` =
/// fx, fy, cx, cy and OpenCV's coefficients (5 or 8).
fn project_generic<T: nalgebra::RealField>(intr: &[T], pose: &[T], p: [T; 3]) -> [T; 2] {
    let c = |v: f64| T::from_f64(v).expect("f64 converts");
    let (rx, ry, rz) = (pose[0].clone(), pose[1].clone(), pose[2].clone());
    let th2 = rx.clone() * rx.clone() + ry.clone() * ry.clone() + rz.clone() * rz.clone();
    let [px, py, pz] = p;
    // r × p
    let cx_ = ry.clone() * pz.clone() - rz.clone() * py.clone();
    let cy_ = rz.clone() * px.clone() - rx.clone() * pz.clone();
    let cz_ = rx.clone() * py.clone() - ry.clone() * px.clone();
    let (mut x, mut y, mut z);
    if th2 > c(1e-14) {
        let th = th2.clone().sqrt();
        let (s, co) = (th.clone().sin(), th.clone().cos());
        let dot = (rx.clone() * px.clone() + ry.clone() * py.clone() + rz.clone() * pz.clone())
            / th2.clone();
        let a = s / th.clone();
        let b = (c(1.0) - co.clone()) * dot;
        x = px.clone() * co.clone() + cx_ * a.clone() + rx.clone() * b.clone();
        y = py.clone() * co.clone() + cy_ * a.clone() + ry.clone() * b.clone();
        z = pz.clone() * co + cz_ * a + rz.clone() * b;
    } else {
        x = px + cx_;
        y = py + cy_;
        z = pz + cz_;
    }
    x += pose[3].clone();
    y += pose[4].clone();
    z += pose[5].clone();
    let xn = x / z.clone();
    let yn = y / z;
    let k = |i: usize| intr.get(4 + i).cloned().unwrap_or_else(|| c(0.0));
    let (k1, k2, p1, p2, k3, k4, k5, k6) = (k(0), k(1), k(2), k(3), k(4), k(5), k(6), k(7));
    let r2 = xn.clone() * xn.clone() + yn.clone() * yn.clone();
    let r4 = r2.clone() * r2.clone();
    let r6 = r4.clone() * r2.clone();
    let radial = (c(1.0) + k1 * r2.clone() + k2 * r4.clone() + k3 * r6.clone())
        / (c(1.0) + k4 * r2.clone() + k5 * r4 + k6 * r6);
    let two = c(2.0);
    let xd = xn.clone() * radial.clone()
        + two.clone() * p1.clone() * xn.clone() * yn.clone()
        + p2.clone() * (r2.clone() + two.clone() * xn.clone() * xn.clone());
    let yd = yn.clone() * radial
        + p1 * (r2 + two.clone() * yn.clone() * yn.clone())
        + two * p2 * xn * yn;
    [
        intr[0].clone() * xd + intr[2].clone(),
        intr[1].clone() * yd + intr[3].clone(),
    ]
}

fn project(intr: &[f64], pose: &[f64], p: [f64; 3]) -> [f64; 2] {
    project_generic(intr, pose, p)
}

fn isometry(pose: &[f64]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(pose[3], pose[4], pose[5]),
        UnitQuaternion::from_scaled_axis(Vector3::new(pose[0], pose[1], pose[2])),
    )
}

/// One Levenberg–Marquardt solve over the inlier corners of the kept views.
fn solve(
    views: &[&View],
    inlier: &[Vec<bool>],
    view_ok: &[bool],
    intr: &mut DVector<f64>,
    poses: &mut [DVector<f64>],
    huber_px: Option<f64>,
    fix_intrinsics: bool,
) -> Result<()> {
    let mut problem = Problem::new();
    let mut init = HashMap::new();
    init.insert("intrinsics".to_string(), intr.clone());
    for (vi, v) in views.iter().enumerate() {
        if !view_ok[vi] {
            continue;
        }
        let name = format!("view{vi}");
        init.insert(name.clone(), poses[vi].clone());
        for (ci, (b, m)) in v.board_m.iter().zip(&v.image_px).enumerate() {
            if !inlier[vi][ci] {
                continue;
            }
            let f = CornerFactor {
                board: [b.x, b.y, b.z],
                measured: *m,
            };
            let loss = huber_px.map(|h| {
                Box::new(HuberLoss::new(h)) as Box<dyn tiny_solver::loss_functions::Loss + Send>
            });
            problem.add_residual_block(2, &["intrinsics", &name], Box::new(f), loss);
        }
    }
    if fix_intrinsics {
        for i in 0..intr.len() {
            problem.fix_variable("intrinsics", i);
        }
    }
    let options = OptimizerOptions {
        max_iteration: 200,
        min_abs_error_decrease_threshold: 1e-10,
        min_rel_error_decrease_threshold: 1e-10,
        ..Default::default()
    };
    let Some(out) = LevenbergMarquardtOptimizer::default().optimize(&problem, &init, Some(options))
    else {
        bail!("the least-squares solve failed");
    };
    let get = |k: &str| out.get(k).filter(|v| v.iter().all(|x| x.is_finite()));
    let Some(i) = get("intrinsics") else {
        bail!("the least-squares solve diverged");
    };
    *intr = i.clone();
    for (vi, p) in poses.iter_mut().enumerate() {
        if let Some(v) = get(&format!("view{vi}")) {
            *p = v.clone();
        }
    }
    Ok(())
}

/// σ of the intrinsic parameters: (JᵀJ)⁻¹ σ² with the view poses as nuisance parameters (the
/// intrinsic block of the full inverse, by Schur complement over each view's 6 pose columns).
fn uncertainties(
    views: &[&View],
    inlier: &[Vec<bool>],
    view_ok: &[bool],
    intr: &DVector<f64>,
    poses: &[DVector<f64>],
    sse: f64,
    n: usize,
) -> Vec<f64> {
    let ni = intr.len();
    let mut a = DMatrix::<f64>::zeros(ni, ni);
    let mut kept_views = 0;
    for (vi, v) in views.iter().enumerate() {
        if !view_ok[vi] {
            continue;
        }
        kept_views += 1;
        let mut jii = DMatrix::<f64>::zeros(ni, ni);
        let mut jip = DMatrix::<f64>::zeros(ni, 6);
        let mut jpp = DMatrix::<f64>::zeros(6, 6);
        for (ci, b) in v.board_m.iter().enumerate() {
            if !inlier[vi][ci] {
                continue;
            }
            let p = [b.x, b.y, b.z];
            let jac = |which: usize, k: usize| -> [f64; 2] {
                let mut i2 = intr.clone();
                let mut p2 = poses[vi].clone();
                let h;
                if which == 0 {
                    h = 1e-6 * intr[k].abs().max(1e-3);
                    i2[k] += h;
                } else {
                    h = 1e-7;
                    p2[k] += h;
                }
                let q1 = project(i2.as_slice(), p2.as_slice(), p);
                if which == 0 {
                    i2[k] -= 2.0 * h;
                } else {
                    p2[k] -= 2.0 * h;
                }
                let q0 = project(i2.as_slice(), p2.as_slice(), p);
                [(q1[0] - q0[0]) / (2.0 * h), (q1[1] - q0[1]) / (2.0 * h)]
            };
            let ji: Vec<[f64; 2]> = (0..ni).map(|k| jac(0, k)).collect();
            let jp: Vec<[f64; 2]> = (0..6).map(|k| jac(1, k)).collect();
            for r in 0..2 {
                for x in 0..ni {
                    for y in 0..ni {
                        jii[(x, y)] += ji[x][r] * ji[y][r];
                    }
                    for y in 0..6 {
                        jip[(x, y)] += ji[x][r] * jp[y][r];
                    }
                }
                for x in 0..6 {
                    for y in 0..6 {
                        jpp[(x, y)] += jp[x][r] * jp[y][r];
                    }
                }
            }
        }
        let Some(inv) = jpp.try_inverse() else {
            continue;
        };
        a += &jii - &jip * inv * jip.transpose();
    }
    let dof = (2 * n).saturating_sub(ni + 6 * kept_views).max(1);
    // Per-coordinate variance.
    let s2 = sse / dof as f64;
    match a.try_inverse() {
        Some(c) => (0..ni).map(|k| (c[(k, k)] * s2).max(0.0).sqrt()).collect(),
        None => vec![f64::NAN; ni],
    }
}

/// Normalised DLT homography board (x, y) → pixel.
fn homography(v: &View) -> Option<Matrix3<f64>> {
    let n = v.board_m.len();
    let mean = |it: &mut dyn Iterator<Item = [f64; 2]>| {
        let pts: Vec<[f64; 2]> = it.collect();
        let m = [
            pts.iter().map(|p| p[0]).sum::<f64>() / n as f64,
            pts.iter().map(|p| p[1]).sum::<f64>() / n as f64,
        ];
        let s = pts
            .iter()
            .map(|p| (p[0] - m[0]).hypot(p[1] - m[1]))
            .sum::<f64>()
            / n as f64;
        let k = if s > 0.0 {
            std::f64::consts::SQRT_2 / s
        } else {
            1.0
        };
        Matrix3::new(k, 0.0, -k * m[0], 0.0, k, -k * m[1], 0.0, 0.0, 1.0)
    };
    let tb = mean(&mut v.board_m.iter().map(|p| [p.x, p.y]));
    let ti = mean(&mut v.image_px.iter().copied());
    let mut a = DMatrix::<f64>::zeros(2 * n, 9);
    for (i, (b, m)) in v.board_m.iter().zip(&v.image_px).enumerate() {
        let bp = tb * Vector3::new(b.x, b.y, 1.0);
        let mp = ti * Vector3::new(m[0], m[1], 1.0);
        let (x, y, u, w) = (bp.x, bp.y, mp.x, mp.y);
        let r0 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r1 = [0.0, 0.0, 0.0, -x, -y, -1.0, w * x, w * y, w];
        for k in 0..9 {
            a[(2 * i, k)] = r0[k];
            a[(2 * i + 1, k)] = r1[k];
        }
    }
    let ata = a.transpose() * a;
    let eig = ata.symmetric_eigen();
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))?;
    let h = eig.eigenvectors.column(k);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let hm = ti.try_inverse()? * hn * tb;
    hm.iter().all(|x| x.is_finite()).then_some(hm)
}

/// Focal lengths from Zhang's two constraints per view with the principal point at the centre.
fn initial_focal(views: &[&View], w: u32, h: u32) -> (f64, f64) {
    let (cx, cy) = (0.5 * (w as f64 - 1.0), 0.5 * (h as f64 - 1.0));
    let t = Matrix3::new(1.0, 0.0, -cx, 0.0, 1.0, -cy, 0.0, 0.0, 1.0);
    let mut rows: Vec<([f64; 2], f64)> = Vec::new();
    for v in views {
        let Some(hm) = homography(v) else { continue };
        let hm = t * hm;
        let (h1, h2) = (hm.column(0), hm.column(1));
        rows.push(([h1[0] * h2[0], h1[1] * h2[1]], -h1[2] * h2[2]));
        rows.push((
            [h1[0] * h1[0] - h2[0] * h2[0], h1[1] * h1[1] - h2[1] * h2[1]],
            -(h1[2] * h1[2] - h2[2] * h2[2]),
        ));
    }
    let fallback = w as f64 * 0.8;
    let (mut a11, mut a12, mut a22, mut b1, mut b2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (r, b) in &rows {
        a11 += r[0] * r[0];
        a12 += r[0] * r[1];
        a22 += r[1] * r[1];
        b1 += r[0] * b;
        b2 += r[1] * b;
    }
    let det = a11 * a22 - a12 * a12;
    if det.abs() > 1e-300 {
        let u = (a22 * b1 - a12 * b2) / det;
        let v = (a11 * b2 - a12 * b1) / det;
        if u > 0.0 && v > 0.0 {
            return (1.0 / u.sqrt(), 1.0 / v.sqrt());
        }
    }
    // One focal length for both axes.
    let (mut s, mut b) = (0.0, 0.0);
    for (r, bb) in &rows {
        let a = r[0] + r[1];
        s += a * a;
        b += a * bb;
    }
    let u = b / s;
    if u > 0.0 && u.is_finite() {
        let f = 1.0 / u.sqrt();
        (f, f)
    } else {
        (fallback, fallback)
    }
}

/// camera_from_board from the view's homography and the intrinsics (no distortion).
fn initial_pose(v: &View, fx: f64, fy: f64, cx: f64, cy: f64) -> Option<DVector<f64>> {
    let hm = homography(v)?;
    let kinv = Matrix3::new(
        1.0 / fx,
        0.0,
        -cx / fx,
        0.0,
        1.0 / fy,
        -cy / fy,
        0.0,
        0.0,
        1.0,
    );
    let m = kinv * hm;
    let mut lambda = 1.0 / m.column(0).norm();
    if (m[(2, 2)] * lambda) < 0.0 {
        lambda = -lambda;
    }
    let r1 = m.column(0) * lambda;
    let r2 = m.column(1) * lambda;
    let t = m.column(2) * lambda;
    let r3 = r1.cross(&r2);
    let r = Matrix3::from_columns(&[r1, r2, r3]);
    let svd = r.svd(true, true);
    let mut rot = svd.u? * svd.v_t?;
    if rot.determinant() < 0.0 {
        rot = -rot;
    }
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rot));
    let sa = q.scaled_axis();
    Some(DVector::from_vec(vec![sa.x, sa.y, sa.z, t[0], t[1], t[2]]))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Exact projections of a planar grid from 12 poses: the fit recovers the camera exactly and
    /// a gross outlier is rejected.
    #[test]
    fn recovers_a_known_camera_from_exact_points_and_rejects_an_outlier() {
        let truth = CameraModel {
            width_px: 640,
            height_px: 480,
            fx_px: 520.0,
            fy_px: 515.0,
            cx_px: 325.0,
            cy_px: 236.0,
            distortion: Distortion::from_opencv(&[-0.2, 0.08, 0.001, -0.0005, -0.01]).unwrap(),
        };
        let grid: Vec<Point3<f64>> = (0..8)
            .flat_map(|i| (0..6).map(move |j| Point3::new(i as f64 * 0.05, j as f64 * 0.05, 0.0)))
            .collect();
        let mut views = Vec::new();
        for k in 0..12 {
            let a = k as f64;
            let rot = UnitQuaternion::from_euler_angles(
                0.4 * (a * 0.7).sin(),
                0.4 * (a * 1.3).cos(),
                0.2 * a,
            );
            let centre = Vector3::new(0.175, 0.125, 0.0);
            let t = Vector3::new(
                0.1 * (a * 0.9).sin(),
                0.08 * (a * 1.7).cos(),
                0.6 + 0.03 * a,
            ) - rot * centre;
            let pose = Isometry3::from_parts(Translation3::from(t), rot);
            let mut image_px: Vec<[f64; 2]> = grid
                .iter()
                .map(|p| truth.project(&(pose * p).coords).unwrap())
                .collect();
            if k == 3 {
                image_px[5][0] += 25.0;
            }
            views.push(View {
                name: format!("v{k}"),
                board_m: grid.clone(),
                image_px,
            });
        }
        let cal = calibrate(&views, 640, 480, DistortionModel::Five).unwrap();
        assert!(
            (cal.model.fx_px - truth.fx_px).abs() < 1e-3,
            "{:?}",
            cal.model
        );
        assert!(
            (cal.model.cy_px - truth.cy_px).abs() < 1e-3,
            "{:?}",
            cal.model
        );
        assert!((cal.model.distortion.k1 - truth.distortion.k1).abs() < 1e-4);
        assert!(cal.rms_px < 1e-3, "{}", cal.rms_px);
        assert_eq!(cal.views[3].rejected_corners, 1);
        assert_eq!(cal.residuals.iter().filter(|r| !r.inlier).count(), 1);
        assert!(calibrate(&views[..3], 640, 480, DistortionModel::Five).is_err());
    }
}
