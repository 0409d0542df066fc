//! Absolute pose fixes: per-camera consistency, correlation inflation, relocalisation.

use nalgebra::{Matrix3, Vector3};

use super::config::EkfConfig;
use crate::angle::wrap;

/// Cameras tracked separately (by `VisionFix::camera_id`); fixes from higher ids are invalid.
pub const MAX_CAMERAS: usize = 8;
/// Gated-out fixes kept as relocalisation evidence.
pub const RELOC_CAPACITY: usize = 32;

/// χ² with 1 degree of freedom at 99.9 %.
pub const CHI2_1DOF_999: f64 = 10.83;
/// χ² with 3 degrees of freedom at 99.9 %.
pub const CHI2_3DOF_999: f64 = 16.27;

/// How long a camera's errors stay correlated: a camera's error depends on the viewpoint (which
/// tags, at what range and angle, through which part of a mis-calibrated lens), so successive
/// fixes are independent only once the robot has moved `vision_correlation_m` or turned
/// `vision_correlation_rad` — or, standing still, after `vision_correlation_max_s`.
pub fn correlation_interval_s(cfg: &EkfConfig, speed_mps: f64, rate_rad_s: f64) -> f64 {
    let change_per_s = speed_mps.abs() / cfg.vision_correlation_m.max(1e-6)
        + rate_rad_s.abs() / cfg.vision_correlation_rad.max(1e-6);
    (1.0 / change_per_s.max(1e-9)).min(cfg.vision_correlation_max_s)
}

/// Median of a χ² variable with 3 degrees of freedom.
pub const CHI2_3DOF_MEDIAN: f64 = 2.366;
/// `f(m)·m` of the χ²₃ density `f` at its median `m`.
const CHI2_3DOF_MEDIAN_DENSITY_X_MEDIAN: f64 = 0.445;

/// The largest covariance scale a camera whose claims are exact still shows: the
/// stochastic-approximation median of [`CameraStats::observe_nis`] (steps `δ = ln(1 + 1/n)` in
/// log scale) wanders about the truth with σ² = δ / (4 f(m) m); this is `exp(2σ)` (1.24 for
/// n = 50). Below it, an excess is not evidence of a systematic error.
pub fn scale_resolution(cfg: &EkfConfig) -> f64 {
    let step = (1.0 / cfg.vision_consistency_fixes).ln_1p();
    (2.0 * (step / (4.0 * CHI2_3DOF_MEDIAN_DENSITY_X_MEDIAN)).sqrt()).exp()
}

/// What the filter has learned about one camera.
#[derive(Clone, Copy, Debug)]
pub struct CameraStats {
    last_t_us: Option<u64>,
    /// Fixes of this camera within the current correlation interval (exponentially forgotten
    /// with the interval as time constant), this one included.
    recent: f64,
    /// The same over `vision_systematic_s` (for the systematic part of the error).
    recent_long: f64,
    /// Covariance-matching estimate of how much more its fixes scatter than they claim (not
    /// clamped; [`Self::scale`] is).
    nis_scale: f64,
    /// Gated-out fixes not yet counted: they count as "above the median" once another fix is
    /// accepted (then the filter was right and the camera wrong); a relocalisation discards
    /// them (then the filter was wrong).
    pending_rejects: u32,
}

impl CameraStats {
    pub fn new(cfg: &EkfConfig) -> Self {
        Self {
            last_t_us: None,
            recent: 0.0,
            recent_long: 0.0,
            nis_scale: cfg.vision_initial_scale,
            pending_rejects: 0,
        }
    }

    /// Counts a fix at `t_us`; `tau_s` is the current correlation interval
    /// ([`correlation_interval_s`]).
    pub fn observe_time(&mut self, t_us: u64, tau_s: f64, systematic_s: f64) {
        let dt = match self.last_t_us {
            Some(last) => t_us.saturating_sub(last) as f64 * 1e-6,
            None => f64::INFINITY,
        };
        self.recent = self.recent * (-dt / tau_s.max(1e-3)).exp() + 1.0;
        self.recent_long = self.recent_long * (-dt / systematic_s.max(1e-3)).exp() + 1.0;
        self.last_t_us = Some(t_us);
    }

    /// Covariance scale for gating and updating: how much more an accepted fix of this camera
    /// scatters than its covariance claims (robust: a median, so flipped poses do not drive it).
    pub fn scale(&self, cfg: &EkfConfig) -> f64 {
        self.nis_scale.clamp(1.0, cfg.vision_max_scale)
    }

    /// The unclamped estimate, for the NIS of the next fix ([`Self::observe_nis`]).
    pub fn raw_scale(&self) -> f64 {
        self.nis_scale
    }

    /// Update covariance of one fix, from its claimed covariance `r` (stamp term included).
    ///
    /// Error model: the claimed part is independent between viewpoints, so the fixes within one
    /// correlation interval share one fix's information (×`recent`); the excess the camera has
    /// shown beyond its claim, `(scale − 1)·r`, is taken as systematic (mis-calibration, mount
    /// error: it does not average out when the viewpoint changes) and shares one fix's
    /// information over `vision_systematic_s` (×`recent_long`). A consistent camera (scale 1)
    /// is averaged over viewpoints; a badly calibrated one cannot pull the filter further than
    /// its own bias allows.
    ///
    /// Hundreds of fixes share the systematic part, so even a small excess costs a camera most
    /// of its weight; only the excess beyond what the estimate itself wanders for a camera whose
    /// claims are exact counts ([`scale_resolution`]).
    pub fn update_covariance(&self, cfg: &EkfConfig, r: &Matrix3<f64>) -> Matrix3<f64> {
        let excess = (self.scale(cfg) - scale_resolution(cfg)).max(0.0);
        r * (self.recent.max(1.0) + excess * self.recent_long.max(1.0))
    }

    /// Feeds the NIS of an accepted fix, `d2 = νᵀ (H P Hᵀ + s·R)⁻¹ ν` with `s` =
    /// [`Self::raw_scale`]: covariance matching (Mehra 1972), `E[ν νᵀ] = H P Hᵀ + s·R`, solved
    /// for `s` by a stochastic-approximation median (the median NIS of a consistent camera is
    /// the χ²₃ median; steps of `1/vision_consistency_fixes` in log space). The filter's own
    /// uncertainty is part of `S`: leaving it out would blame the camera for it.
    pub fn observe_nis(&mut self, cfg: &EkfConfig, d2: f64) {
        let step = 1.0 + 1.0 / cfg.vision_consistency_fixes;
        if d2 > CHI2_3DOF_MEDIAN {
            self.nis_scale *= step;
        } else {
            self.nis_scale /= step;
        }
        self.nis_scale = self.nis_scale.clamp(0.01, 1e6);
    }

    pub fn observe_reject(&mut self) {
        self.pending_rejects = self.pending_rejects.saturating_add(1).min(10_000);
    }

    /// The filter agreed with some camera after rejecting fixes that did not point at the filter
    /// ([`RelocBuffer::blames_filter`]): this camera's pending rejections were its own fault.
    pub fn settle_rejects(&mut self, cfg: &EkfConfig) {
        let step = 1.0 + 1.0 / cfg.vision_consistency_fixes;
        for _ in 0..self.pending_rejects {
            self.nis_scale = (self.nis_scale * step).min(1e6);
        }
        self.pending_rejects = 0;
    }

    pub fn discard_rejects(&mut self) {
        self.pending_rejects = 0;
    }

    /// Whether this camera's fixes are consistent enough to overrule the filter.
    pub fn trusted(&self, cfg: &EkfConfig) -> bool {
        self.scale(cfg) <= cfg.reloc_max_camera_scale
    }
}

/// One gated-out fix, kept to decide whether the filter (not the camera) is wrong.
#[derive(Clone, Copy, Debug, Default)]
pub struct RelocSample {
    pub t_us: u64,
    pub fix: [f64; 3],
    pub est: [f64; 3],
    /// Fix covariance as gated (scaled, with the timing term).
    pub cov: [f64; 9],
    pub multi_tag: bool,
    pub camera: u8,
    /// Filter's cumulative travelled distance / turned angle at the fix (viewpoint diversity).
    pub odo_dist_m: f64,
    pub odo_turn_rad: f64,
}

/// The relocalisation decision.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Reloc {
    /// Shift the position by (dx, dy).
    Position { dx_m: f64, dy_m: f64, cov: [f64; 9] },
    /// Rigid correction: rotate by `dyaw` about the field origin, then translate.
    Full {
        dyaw_rad: f64,
        tx_m: f64,
        ty_m: f64,
        cov: [f64; 9],
    },
}

/// Consecutive gated-out fixes (any camera) since the last accepted one.
#[derive(Clone, Copy, Debug)]
pub struct RelocBuffer {
    items: [RelocSample; RELOC_CAPACITY],
    len: usize,
    head: usize,
}

impl Default for RelocBuffer {
    fn default() -> Self {
        Self {
            items: [RelocSample::default(); RELOC_CAPACITY],
            len: 0,
            head: 0,
        }
    }
}

impl RelocBuffer {
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn clear(&mut self) {
        self.len = 0;
        self.head = 0;
    }

    /// Keeps samples at least `spacing_us` apart, so a camera sending hundreds of fixes a second
    /// still fills the buffer with evidence spanning time, not one burst.
    pub fn push(&mut self, s: RelocSample, spacing_us: u64) {
        if let Some(last) = self.iter().last()
            && s.t_us < last.t_us.saturating_add(spacing_us)
        {
            return;
        }
        let idx = (self.head + self.len) % RELOC_CAPACITY;
        self.items[idx] = s;
        if self.len < RELOC_CAPACITY {
            self.len += 1;
        } else {
            self.head = (self.head + 1) % RELOC_CAPACITY;
        }
    }

    fn iter(&self) -> impl Iterator<Item = &RelocSample> {
        (0..self.len).map(move |k| &self.items[(self.head + k) % RELOC_CAPACITY])
    }

    /// Mean position offset (fix − estimate) of the buffered fixes.
    fn mean_offset(&self) -> (f64, f64) {
        let n = self.len.max(1) as f64;
        let (mut dx, mut dy) = (0.0, 0.0);
        for s in self.iter() {
            dx += (s.fix[0] - s.est[0]) / n;
            dy += (s.fix[1] - s.est[1]) / n;
        }
        (dx, dy)
    }

    /// Every buffered fix agrees with the estimate moved by one rigid correction (rotation by
    /// `dyaw` about the field origin, then translation by `(tx, ty)`).
    fn consistent(&self, cfg: &EkfConfig, dyaw: f64, tx: f64, ty: f64) -> bool {
        let (sn, cs) = dyaw.sin_cos();
        self.iter().all(|s| {
            let px = cs * s.est[0] - sn * s.est[1] + tx;
            let py = sn * s.est[0] + cs * s.est[1] + ty;
            let nu = Vector3::new(
                s.fix[0] - px,
                s.fix[1] - py,
                wrap(s.fix[2] - s.est[2] - dyaw),
            );
            let r = Matrix3::from_row_slice(&s.cov);
            match r.cholesky() {
                Some(ch) => nu.dot(&ch.solve(&nu)) <= cfg.vision_gate_chi2,
                None => false,
            }
        })
    }

    /// Whether the gated-out fixes since the last accepted one point at the filter rather than
    /// at the cameras: several of them, agreeing with each other under one position correction.
    /// (Outliers scatter independently; fixes rejected because the filter was off all show the
    /// same offset.)
    pub fn blames_filter(&self, cfg: &EkfConfig) -> bool {
        if self.len < 2 {
            return false;
        }
        let (dx, dy) = self.mean_offset();
        self.consistent(cfg, 0.0, dx, dy)
    }

    /// Decides whether the buffered fixes prove the filter wrong. They must be numerous, span
    /// enough time and robot motion, and agree with each other under one correction; a heading
    /// change also needs a longer span and multi-tag fixes or two cameras.
    pub fn decide(&self, cfg: &EkfConfig) -> Option<Reloc> {
        if self.len < cfg.reloc_min_fixes as usize {
            return None;
        }
        let first = self.iter().next()?;
        let last = self.iter().last()?;
        let span_s = last.t_us.saturating_sub(first.t_us) as f64 * 1e-6;
        if span_s < cfg.reloc_min_span_s {
            return None;
        }
        let n = self.len as f64;
        let mean_cov = {
            let mut c = [0.0; 9];
            for s in self.iter() {
                for (ci, si) in c.iter_mut().zip(s.cov.iter()) {
                    *ci += si / n;
                }
            }
            c
        };
        // 1. Pure translation (heading agrees).
        let (dx, dy) = self.mean_offset();
        let consistent = |dyaw: f64, tx: f64, ty: f64| self.consistent(cfg, dyaw, tx, ty);
        // The evidence must span a change of viewpoint: a mis-calibrated camera's error changes
        // when the robot moves, a wrong filter pose's correction does not. (A robot put down
        // elsewhere re-localises once it moves.)
        let moved = (last.odo_dist_m - first.odo_dist_m).abs() >= cfg.reloc_min_motion_m
            || (last.odo_turn_rad - first.odo_turn_rad).abs() >= cfg.reloc_min_turn_rad;
        if !moved {
            return None;
        }
        if consistent(0.0, dx, dy) {
            return Some(Reloc::Position {
                dx_m: dx,
                dy_m: dy,
                cov: mean_cov,
            });
        }
        // 2. Rigid correction including heading. A single tag's flipped pose is a rotation about
        // that tag, which stays self-consistent while the robot moves, so a heading change needs
        // multi-tag solves or two cameras agreeing, and a longer span.
        if span_s < cfg.reloc_heading_min_span_s {
            return None;
        }
        let multi = self.iter().any(|s| s.multi_tag);
        let two_cameras = self.iter().any(|s| s.camera != first.camera);
        if !(multi || two_cameras) {
            return None;
        }
        let (mut sn, mut cs) = (0.0, 0.0);
        for s in self.iter() {
            let d = wrap(s.fix[2] - s.est[2]);
            sn += d.sin();
            cs += d.cos();
        }
        let dyaw = sn.atan2(cs);
        let (s_, c_) = dyaw.sin_cos();
        let (mut tx, mut ty) = (0.0, 0.0);
        for s in self.iter() {
            tx += (s.fix[0] - (c_ * s.est[0] - s_ * s.est[1])) / n;
            ty += (s.fix[1] - (s_ * s.est[0] + c_ * s.est[1])) / n;
        }
        if consistent(dyaw, tx, ty) {
            return Some(Reloc::Full {
                dyaw_rad: dyaw,
                tx_m: tx,
                ty_m: ty,
                cov: mean_cov,
            });
        }
        None
    }
}
