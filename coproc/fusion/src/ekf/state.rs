//! The EKF core: state vector, covariance, process model and the generic gated update.

use nalgebra::{Cholesky, SMatrix, SVector};

use super::config::EkfConfig;
use crate::angle::wrap;

/// Number of states.
pub const N: usize = 11;
/// Field x of the robot's turning centre (m).
pub const X: usize = 0;
/// Field y (m).
pub const Y: usize = 1;
/// Field yaw, CCW from field +x (rad, wrapped).
pub const TH: usize = 2;
/// Body-frame forward speed as the wheels measure it (m/s); the robot moves at `KS · VX`.
pub const VX: usize = 3;
/// Body-frame leftward speed as the wheels measure it (m/s); the robot moves at `KS · VY`.
pub const VY: usize = 4;
/// Yaw rate (rad/s).
pub const W: usize = 5;
/// Gyro z bias (rad/s): `gyro = W + BG`.
pub const BG: usize = 6;
/// IMU yaw offset (rad): `imu_yaw = TH + PSI` (the IMU's zero is wherever it was zeroed).
pub const PSI: usize = 7;
/// Effective-track scale of a differential drive: `wheel_yaw_rate = KT · W`.
pub const KT: usize = 8;
/// Wheel distance scale: true travel = `KS` × what the wheels (encoders × nominal radius) say.
/// Wheel radius, tread wear and carpet compression make it differ from 1 by a few per cent, the
/// same for every interval: a bias, which white per-interval speed noise cannot represent (the
/// position error it causes grows with distance, not with √time).
pub const KS: usize = 9;
/// Drift rate of the IMU's yaw against the field (rad/s): `PSI` changes at this rate. An
/// integrating gyro's yaw drifts at its rate bias left after calibration; a fused-yaw IMU's
/// barely drifts. The yaw change over an odometry interval, less this, is its rotation.
pub const YD: usize = 10;

pub type Vec9 = SVector<f64, N>;
pub type Mat9 = SMatrix<f64, N, N>;

/// Why an update was not applied.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum UpdateError {
    /// The innovation was outside the χ² gate (carries the squared Mahalanobis distance).
    Gated(f64),
    /// The innovation covariance was not positive definite (bad measurement covariance).
    Singular,
}

/// Mean and covariance of the filter at one instant.
#[derive(Clone, Debug)]
pub struct Filter {
    pub x: Vec9,
    pub p: Mat9,
}

impl Filter {
    pub fn new(cfg: &EkfConfig) -> Self {
        let mut x = Vec9::zeros();
        x[KT] = 1.0;
        x[KS] = 1.0;
        let mut p = Mat9::zeros();
        let diag = [
            cfg.initial_sigma_m.powi(2),
            cfg.initial_sigma_m.powi(2),
            cfg.initial_sigma_rad.powi(2),
            1.0,
            1.0,
            1.0,
            cfg.gyro_bias_sigma_rad_s.powi(2),
            cfg.initial_sigma_rad.powi(2),
            cfg.track_scale_sigma.powi(2).max(1e-12),
            cfg.wheel_scale_sigma.powi(2).max(1e-12),
            cfg.yaw_drift_sigma_rad_s.powi(2).max(1e-12),
        ];
        for (i, d) in diag.iter().enumerate() {
            p[(i, i)] = *d;
        }
        Self { x, p }
    }

    /// Constant body-velocity, constant yaw-rate motion over `dt_s` (one step, no splitting).
    ///
    /// Position integrates the body velocity along the mid-step heading (the same second-order
    /// rule the dead-reckoning baseline uses), so one odometry interval lands exactly where the
    /// wheels say (times the learned wheel scale `KS`) when the velocity state equals the
    /// interval's mean wheel speed.
    /// `velocity_known`: the body velocity over this step is the current odometry interval's
    /// mean, already known (it was set as the input); then no acceleration noise applies.
    /// `rate_known`: the same for the yaw rate (the gyro's yaw change over the interval).
    pub fn predict_step(
        &mut self,
        cfg: &EkfConfig,
        dt_s: f64,
        velocity_known: bool,
        rate_known: bool,
    ) {
        if dt_s <= 0.0 {
            return;
        }
        let x = &mut self.x;
        let (vx, vy, w, ks) = (x[VX], x[VY], x[W], x[KS]);
        let th_m = x[TH] + 0.5 * w * dt_s;
        let (s, c) = th_m.sin_cos();
        // Field-frame displacement at the wheels' scale, and at the true scale.
        let dxw = (vx * c - vy * s) * dt_s;
        let dyw = (vx * s + vy * c) * dt_s;
        let (dxf, dyf) = (ks * dxw, ks * dyw);
        x[X] += dxf;
        x[Y] += dyf;
        x[TH] = wrap(x[TH] + w * dt_s);
        x[PSI] = wrap(x[PSI] + x[YD] * dt_s);

        let mut f = Mat9::identity();
        f[(X, TH)] = -dyf;
        f[(X, W)] = -dyf * 0.5 * dt_s;
        f[(X, VX)] = ks * c * dt_s;
        f[(X, VY)] = -ks * s * dt_s;
        f[(X, KS)] = dxw;
        f[(Y, TH)] = dxf;
        f[(Y, W)] = dxf * 0.5 * dt_s;
        f[(Y, VX)] = ks * s * dt_s;
        f[(Y, VY)] = ks * c * dt_s;
        f[(Y, KS)] = dyw;
        f[(TH, W)] = dt_s;
        f[(PSI, YD)] = dt_s;

        let mut p = f * self.p * f.transpose();
        if !velocity_known {
            p[(VX, VX)] += cfg.accel_psd_m2_s3 * dt_s;
            p[(VY, VY)] += cfg.accel_psd_m2_s3 * dt_s;
        }
        if !rate_known {
            p[(W, W)] += cfg.yaw_accel_psd_rad2_s3 * dt_s;
        }
        p[(BG, BG)] += cfg.gyro_bias_psd_rad2_s3 * dt_s;
        p[(PSI, PSI)] += cfg.imu_yaw_drift_psd_rad2_s * dt_s;
        p[(KT, KT)] += cfg.track_scale_psd_1_s * dt_s;
        p[(KS, KS)] += cfg.wheel_scale_psd_1_s * dt_s;
        p[(YD, YD)] += cfg.yaw_drift_psd_rad2_s3 * dt_s;
        self.p = symmetrize(&p);
    }

    /// Squared Mahalanobis distance of innovation `nu` with `S = H P Hᵀ + R`.
    pub fn mahalanobis<const M: usize>(
        &self,
        h: &SMatrix<f64, M, N>,
        nu: &SVector<f64, M>,
        r: &SMatrix<f64, M, M>,
    ) -> Result<f64, UpdateError> {
        let s = h * self.p * h.transpose() + r;
        let chol = Cholesky::new(symmetrize(&s)).ok_or(UpdateError::Singular)?;
        let d2 = nu.dot(&chol.solve(nu));
        if d2.is_finite() {
            Ok(d2)
        } else {
            Err(UpdateError::Singular)
        }
    }

    /// Gated EKF update (Joseph form). `gate_r` is the covariance used for the χ² test (often
    /// the same as `r`); `r` is the one the update uses. Returns the squared Mahalanobis
    /// distance of the gate test.
    pub fn update<const M: usize>(
        &mut self,
        h: &SMatrix<f64, M, N>,
        nu: &SVector<f64, M>,
        r: &SMatrix<f64, M, M>,
        gate: Option<(f64, &SMatrix<f64, M, M>)>,
    ) -> Result<f64, UpdateError> {
        let mut d2_gate = 0.0;
        if let Some((chi2, gate_r)) = gate {
            d2_gate = self.mahalanobis(h, nu, gate_r)?;
            if d2_gate > chi2 {
                return Err(UpdateError::Gated(d2_gate));
            }
        }
        let pht = self.p * h.transpose();
        let s = symmetrize(&(h * pht + r));
        let chol = Cholesky::new(s).ok_or(UpdateError::Singular)?;
        // K = P Hᵀ S⁻¹  ⇔  Kᵀ = S⁻¹ H P.
        let k = chol.solve(&pht.transpose()).transpose();
        let dx = k * nu;
        if !dx.iter().all(|v| v.is_finite()) {
            return Err(UpdateError::Singular);
        }
        self.x += dx;
        self.x[TH] = wrap(self.x[TH]);
        self.x[PSI] = wrap(self.x[PSI]);
        let ikh = Mat9::identity() - k * h;
        let p = ikh * self.p * ikh.transpose() + k * r * k.transpose();
        self.p = symmetrize(&p);
        Ok(d2_gate)
    }

    /// Forgets everything the filter knew about state `i` (cross-covariances zeroed, variance
    /// set): used by resets, where keeping old correlations would be wrong.
    pub fn reset_state(&mut self, i: usize, value: f64, variance: f64) {
        self.x[i] = value;
        for j in 0..N {
            self.p[(i, j)] = 0.0;
            self.p[(j, i)] = 0.0;
        }
        self.p[(i, i)] = variance;
    }

    /// State `i` becomes the input `measured − x[j]` (a reading that carries state `j`'s
    /// error): fully correlated with `j`, plus the reading's own `variance`.
    pub fn reset_state_minus(&mut self, i: usize, measured: f64, j: usize, variance: f64) {
        self.x[i] = measured - self.x[j];
        for k in 0..N {
            if k != i {
                let v = -self.p[(j, k)];
                self.p[(i, k)] = v;
                self.p[(k, i)] = v;
            }
        }
        self.p[(i, i)] = self.p[(j, j)] + variance;
    }

    /// True when P is finite, symmetric and positive definite.
    pub fn covariance_ok(&self) -> bool {
        self.p.iter().all(|v| v.is_finite())
            && (self.p - self.p.transpose()).abs().max() <= 1e-9 * self.p.abs().max().max(1.0)
            && Cholesky::new(self.p).is_some()
    }
}

pub fn symmetrize<const M: usize>(m: &SMatrix<f64, M, M>) -> SMatrix<f64, M, M> {
    (m + m.transpose()) * 0.5
}
