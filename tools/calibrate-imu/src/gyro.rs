//! The gyroscope fit: misalignment (6), scale (3) and bias (3) such that integrating the
//! corrected rates from the end of each static interval to the start of the next rotates the
//! first interval's gravity direction onto the second's, and integrating them over a static
//! interval gives no rotation.
//!
//! Integration is RK4 on the unit quaternion, `q̇ = ½ q ⊗ (0, ω)`, with the rate interpolated
//! linearly between samples (each sample's own time step, so uneven spacing is fine).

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
    for w in poses.windows(2) {
        let q = integrate(cal, samples, w[0].range.end - 1, w[1].range.start);
        let predicted = q.inverse_transform_vector(&w[0].gravity);
        r.extend(
            (w[1].gravity - predicted)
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
    poses
        .windows(2)
        .map(|w| {
            let q = integrate(cal, samples, w[0].range.end - 1, w[1].range.start);
            let predicted = q.inverse_transform_vector(&w[0].gravity);
            predicted.angle(&w[1].gravity).to_degrees()
        })
        .collect()
}

/// Fits from identity misalignment and scale, the bias started at the static intervals' mean
/// rate (where the true rate is zero); then again with each residual kind weighted by its own
/// RMS from the first fit, which is the fit returned (with its weights).
pub fn fit(samples: &[Sample], poses: &[Pose]) -> (GyroCalibration, Fit, Weights) {
    let x0 = to_params(&initial(samples, poses));
    let first = lm::minimize(
        |p| residuals(&from_params(p), samples, poses, Weights::EQUAL),
        x0,
    );
    let r = residuals(&from_params(&first.params), samples, poses, Weights::EQUAL);
    let split = 3 * poses.len().saturating_sub(1);
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt();
    let (t, s) = (rms(&r.as_slice()[..split]), rms(&r.as_slice()[split..]));
    if !(first.converged && t > 0.0 && s > 0.0) {
        return (from_params(&first.params), first, Weights::EQUAL);
    }
    let weights = Weights {
        transition: 1.0 / t,
        static_interval: 1.0 / s,
    };
    let fit = lm::minimize(
        |p| residuals(&from_params(p), samples, poses, weights),
        first.params.clone(),
    );
    (from_params(&fit.params), fit, weights)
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
