//! The gyroscope fit: misalignment (6), scale (3) and bias (3) such that integrating the
//! corrected rates from the end of each static interval to the start of the next rotates the
//! first interval's gravity direction onto the second's, and integrating them over a static
//! interval gives no rotation.
//!
//! Integration is RK4 on the unit quaternion, `q̇ = ½ q ⊗ (0, ω)`, with the rate interpolated
//! linearly between samples (each sample's own time step, so uneven spacing is fine).
//!
//! Which parameters a log determines is decided by cross-validation ([`select`]): each
//! [`Model`] (bias; scale and bias; the paper's full model) is fitted without one block of
//! static poses and scored on that block's transitions. Hand rotations can leave the
//! misalignments undetermined: on the 2018 study's navX logs the full model fits its own poses
//! best and predicts held-out ones worst.

use std::ops::Range;

use nalgebra::{DVector, Quaternion, UnitQuaternion, Vector3};
use phil_fusion::imu_calibration::GyroCalibration;

use crate::Sample;
use crate::lm::{self, Fit};

/// Parameter vector `[γ_yz, γ_zy, γ_xz, γ_xy, γ_zx, γ_yx, s_x, s_y, s_z, b_x, b_y, b_z]` →
/// calibration.
pub fn from_params(p: &DVector<f64>) -> GyroCalibration {
    GyroCalibration {
        misalignment: [p[0], p[1], p[2], p[3], p[4], p[5]],
        scale: [p[6], p[7], p[8]],
        bias_rad_s: [p[9], p[10], p[11]],
    }
}

fn to_params(c: &GyroCalibration) -> DVector<f64> {
    let mut v = Vec::with_capacity(12);
    v.extend_from_slice(&c.misalignment);
    v.extend_from_slice(&c.scale);
    v.extend_from_slice(&c.bias_rad_s);
    DVector::from_vec(v)
}

fn q_dot(q: &Quaternion<f64>, w: &Vector3<f64>) -> Quaternion<f64> {
    q * Quaternion::new(0.0, w.x, w.y, w.z) * 0.5
}

/// The body's rotation from sample `from` to sample `to` (`R_from_to`: maps vectors in the
/// later body frame to the earlier one), integrating corrected rates.
pub fn integrate(
    cal: &GyroCalibration,
    samples: &[Sample],
    from: usize,
    to: usize,
) -> UnitQuaternion<f64> {
    let mut q = Quaternion::identity();
    let rate = |s: &Sample| cal.correct(&Vector3::from(s.gyro_rad_s));
    for k in from..to {
        let (a, b) = (&samples[k], &samples[k + 1]);
        let dt = b.t_s - a.t_s;
        let (w0, w1) = (rate(a), rate(b));
        let wm = (w0 + w1) * 0.5;
        let k1 = q_dot(&q, &w0);
        let k2 = q_dot(&(q + k1 * (0.5 * dt)), &wm);
        let k3 = q_dot(&(q + k2 * (0.5 * dt)), &wm);
        let k4 = q_dot(&(q + k3 * dt), &w1);
        q += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0);
        q = q.normalize();
    }
    UnitQuaternion::new_unchecked(q)
}

/// One static interval for the gyro fit: its samples and its gravity direction (unit, from the
/// calibrated accelerometer).
#[derive(Clone, Debug)]
pub struct Pose {
    pub range: Range<usize>,
    pub gravity: Vector3<f64>,
    /// No transition from the previous pose in the list (poses left out between them).
    pub after_gap: bool,
}

impl Pose {
    pub fn new(range: Range<usize>, gravity: Vector3<f64>) -> Self {
        Self {
            range,
            gravity,
            after_gap: false,
        }
    }
}

/// The transitions of a pose list: each pose and the next, but across no gap.
fn transitions(poses: &[Pose]) -> impl Iterator<Item = (&Pose, &Pose)> {
    poses
        .windows(2)
        .filter(|w| !w[1].after_gap)
        .map(|w| (&w[0], &w[1]))
}

/// Which gyroscope parameters a fit frees; the others stay at identity.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Model {
    /// Bias only (3).
    Bias,
    /// Scale and bias (6).
    ScaleBias,
    /// Misalignment, scale and bias (12): Tedaldi et al.'s model.
    Full,
}

impl Model {
    /// Simplest first.
    pub const ALL: [Model; 3] = [Model::Bias, Model::ScaleBias, Model::Full];

    pub fn name(self) -> &'static str {
        match self {
            Model::Bias => "bias",
            Model::ScaleBias => "scale+bias",
            Model::Full => "full",
        }
    }

    /// The freed entries of the parameter vector (see [`from_params`]).
    fn free(self) -> Range<usize> {
        match self {
            Model::Bias => 9..12,
            Model::ScaleBias => 6..12,
            Model::Full => 0..12,
        }
    }
}

/// How much each residual kind counts: `1/σ` of its own noise, so the two kinds share one
/// unit and the fit's covariance describes both (one pooled variance made the bias's σ,
/// set by the static residuals, ≈ 3× optimistic).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Weights {
    pub transition: f64,
    pub static_interval: f64,
}

impl Weights {
    pub const EQUAL: Weights = Weights {
        transition: 1.0,
        static_interval: 1.0,
    };
}

/// Per transition, `u_next − R_prevᵀ·u_prev` (3 components, ≈ rad); then per static interval,
/// the rotation vector of integrating over it (3 components, rad); each kind times its weight.
pub fn residuals(
    cal: &GyroCalibration,
    samples: &[Sample],
    poses: &[Pose],
    weights: Weights,
) -> DVector<f64> {
    let mut r = Vec::with_capacity(6 * poses.len());
    for (a, b) in transitions(poses) {
        let q = integrate(cal, samples, a.range.end - 1, b.range.start);
        let predicted = q.inverse_transform_vector(&a.gravity);
        r.extend(
            (b.gravity - predicted)
                .iter()
                .map(|v| v * weights.transition),
        );
    }
    for p in poses {
        let q = integrate(cal, samples, p.range.start, p.range.end - 1);
        r.extend(q.scaled_axis().iter().map(|v| v * weights.static_interval));
    }
    DVector::from_vec(r)
}

/// The gravity-direction error of each transition, degrees.
pub fn transition_errors_deg(
    cal: &GyroCalibration,
    samples: &[Sample],
    poses: &[Pose],
) -> Vec<f64> {
    transitions(poses)
        .map(|(a, b)| {
            let q = integrate(cal, samples, a.range.end - 1, b.range.start);
            let predicted = q.inverse_transform_vector(&a.gravity);
            predicted.angle(&b.gravity).to_degrees()
        })
        .collect()
}

/// Fits the full model from identity misalignment and scale, the bias started at the static
/// intervals' mean rate (where the true rate is zero); then again with each residual kind
/// weighted by its own RMS from the first fit, which is the fit returned (with its weights).
pub fn fit(samples: &[Sample], poses: &[Pose]) -> (GyroCalibration, Fit, Weights) {
    fit_model(samples, poses, Model::Full)
}

/// [`fit`] with only `model`'s parameters free (its `Fit` holds those alone).
pub fn fit_model(
    samples: &[Sample],
    poses: &[Pose],
    model: Model,
) -> (GyroCalibration, Fit, Weights) {
    let start = to_params(&initial(samples, poses));
    let free = model.free();
    let expand = |p: &DVector<f64>| {
        let mut full = start.clone();
        full.rows_mut(free.start, free.len()).copy_from(p);
        from_params(&full)
    };
    let x0 = start.rows(free.start, free.len()).into_owned();
    let first = lm::minimize(
        |p| residuals(&expand(p), samples, poses, Weights::EQUAL),
        x0,
    );
    let r = residuals(&expand(&first.params), samples, poses, Weights::EQUAL);
    let split = 3 * transitions(poses).count();
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt();
    let (t, s) = (rms(&r.as_slice()[..split]), rms(&r.as_slice()[split..]));
    if !(first.converged && t > 0.0 && s > 0.0) {
        return (expand(&first.params), first, Weights::EQUAL);
    }
    let weights = Weights {
        transition: 1.0 / t,
        static_interval: 1.0 / s,
    };
    let fit = lm::minimize(
        |p| residuals(&expand(p), samples, poses, weights),
        first.params.clone(),
    );
    (expand(&fit.params), fit, weights)
}

/// Blocks of static poses held out in turn by [`select`].
pub const FOLDS: usize = 4;

/// Each model's held-out error: the RMS gravity-direction error (degrees) of every transition
/// inside each of [`FOLDS`] consecutive blocks of poses, fitted on the poses outside it. `None`
/// with too few poses to split.
pub fn cross_validate(samples: &[Sample], poses: &[Pose]) -> Option<Vec<(Model, f64)>> {
    let n = poses.len();
    if n < 4 * FOLDS {
        return None;
    }
    let mut squares = [0.0f64; 3];
    let mut count = 0usize;
    for k in 0..FOLDS {
        let held = (k * n / FOLDS)..((k + 1) * n / FOLDS);
        let mut train: Vec<Pose> = poses[..held.start].to_vec();
        let mut after: Vec<Pose> = poses[held.end..].to_vec();
        if let Some(first) = after.first_mut() {
            first.after_gap = !train.is_empty();
        }
        train.append(&mut after);
        let test = &poses[held];
        for (i, model) in Model::ALL.into_iter().enumerate() {
            let (cal, _, _) = fit_model(samples, &train, model);
            let e = transition_errors_deg(&cal, samples, test);
            squares[i] += e.iter().map(|v| v * v).sum::<f64>();
            if i == 0 {
                count += e.len();
            }
        }
    }
    Some(
        Model::ALL
            .into_iter()
            .zip(squares)
            .map(|(m, s)| (m, (s / count.max(1) as f64).sqrt()))
            .collect(),
    )
}

/// The model the log determines: the one with the smallest held-out error ([`cross_validate`]);
/// the full model when there are too few poses to tell.
pub fn select(held_out: Option<&[(Model, f64)]>) -> Model {
    held_out
        .and_then(|h| {
            h.iter()
                .filter(|(_, e)| e.is_finite())
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(m, _)| *m)
        })
        .unwrap_or(Model::Full)
}

/// Identity misalignment and scale, bias = the mean raw rate over every static interval.
pub fn initial(samples: &[Sample], poses: &[Pose]) -> GyroCalibration {
    let (mut sum, mut n) = (Vector3::zeros(), 0usize);
    for p in poses {
        for s in &samples[p.range.clone()] {
            sum += Vector3::from(s.gyro_rad_s);
            n += 1;
        }
    }
    let bias = sum / n.max(1) as f64;
    GyroCalibration {
        bias_rad_s: bias.into(),
        ..GyroCalibration::identity()
    }
}
