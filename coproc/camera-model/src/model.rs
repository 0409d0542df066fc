//! The pinhole camera model with OpenCV's lens distortion: what turns a pixel into a ray.
//!
//! Pixel coordinates follow OpenCV: pixel centres at integers, (0, 0) the centre of the top-left
//! pixel. Distortion is OpenCV's: Brown–Conrady radial k1, k2, k3 and tangential p1, p2, plus the
//! optional rational terms k4, k5, k6 that PhotonVision's 8-coefficient calibrations carry.

use anyhow::{Result, bail};
use nalgebra::{Matrix2, Vector2, Vector3};

/// OpenCV distortion coefficients, in OpenCV's order (k1, k2, p1, p2, k3, k4, k5, k6).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
    pub k4: f64,
    pub k5: f64,
    pub k6: f64,
}

impl Distortion {
    /// From OpenCV's coefficient vector (4, 5, 8 or more entries; beyond 8 must be zero, since
    /// the thin-prism and tilt terms are not modelled).
    pub fn from_opencv(c: &[f64]) -> Result<Self> {
        if !matches!(c.len(), 0 | 4 | 5 | 8 | 12 | 14) {
            bail!(
                "{} distortion coefficients; OpenCV uses 4, 5, 8, 12 or 14",
                c.len()
            );
        }
        if c.iter().any(|v| !v.is_finite()) {
            bail!("distortion coefficients must be finite numbers");
        }
        if c.iter().skip(8).any(|&v| v != 0.0) {
            bail!("thin-prism / tilted-sensor distortion (coefficients 9..14) is not supported");
        }
        let g = |i: usize| c.get(i).copied().unwrap_or(0.0);
        Ok(Self {
            k1: g(0),
            k2: g(1),
            p1: g(2),
            p2: g(3),
            k3: g(4),
            k4: g(5),
            k5: g(6),
            k6: g(7),
        })
    }

    pub fn is_zero(&self) -> bool {
        *self == Self::default()
    }

    /// Normalised undistorted → normalised distorted coordinates.
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let r4 = r2 * r2;
        let r6 = r4 * r2;
        let radial = (1.0 + self.k1 * r2 + self.k2 * r4 + self.k3 * r6)
            / (1.0 + self.k4 * r2 + self.k5 * r4 + self.k6 * r6);
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        (xd, yd)
    }

    /// Inverts [`Self::apply`] by Newton's method; `None` where it does not converge (far outside
    /// the calibrated field of view, where the polynomial folds back).
    pub fn remove(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        if self.is_zero() {
            return Some((xd, yd));
        }
        let target = Vector2::new(xd, yd);
        let mut p = target;
        for _ in 0..20 {
            let (fx, fy) = self.apply(p.x, p.y);
            let err = Vector2::new(fx, fy) - target;
            if err.norm() < 1e-12 {
                return Some((p.x, p.y));
            }
            let h = 1e-7;
            let (ax, ay) = self.apply(p.x + h, p.y);
            let (bx, by) = self.apply(p.x, p.y + h);
            let j = Matrix2::new((ax - fx) / h, (bx - fx) / h, (ay - fy) / h, (by - fy) / h);
            let step = j.try_inverse()? * err;
            p -= step;
            if !p.x.is_finite() || !p.y.is_finite() {
                return None;
            }
        }
        let (fx, fy) = self.apply(p.x, p.y);
        ((Vector2::new(fx, fy) - target).norm() < 1e-9).then_some((p.x, p.y))
    }
}

/// Intrinsics, distortion and the image size they were calibrated for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraModel {
    pub width_px: u32,
    pub height_px: u32,
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
    pub distortion: Distortion,
}

impl CameraModel {
    /// A distortion-free camera with the given horizontal field of view, principal point at the
    /// image centre: the synthetic camera when no calibration file is given.
    pub fn ideal(width_px: u32, height_px: u32, hfov_rad: f64) -> Self {
        let f = 0.5 * width_px as f64 / (0.5 * hfov_rad).tan();
        Self {
            width_px,
            height_px,
            fx_px: f,
            fy_px: f,
            cx_px: 0.5 * (width_px as f64 - 1.0),
            cy_px: 0.5 * (height_px as f64 - 1.0),
            distortion: Distortion::default(),
        }
    }

    /// Checks the numbers make a camera; errors say which is wrong.
    pub fn validate(&self) -> Result<()> {
        if self.width_px == 0 || self.height_px == 0 {
            bail!("image size {}x{} is empty", self.width_px, self.height_px);
        }
        for (name, v) in [
            ("fx", self.fx_px),
            ("fy", self.fy_px),
            ("cx", self.cx_px),
            ("cy", self.cy_px),
        ] {
            if !v.is_finite() {
                bail!("{name} is not a finite number");
            }
        }
        if self.fx_px <= 0.0 || self.fy_px <= 0.0 {
            bail!(
                "focal lengths must be positive (fx {}, fy {})",
                self.fx_px,
                self.fy_px
            );
        }
        Ok(())
    }

    /// The same lens at another resolution of the same aspect ratio (a camera calibrated at
    /// 1280×960 run at 640×480): intrinsics scale, distortion (normalised) does not.
    pub fn scaled_to(&self, width_px: u32, height_px: u32) -> Result<Self> {
        if width_px == self.width_px && height_px == self.height_px {
            return Ok(*self);
        }
        let sx = width_px as f64 / self.width_px as f64;
        let sy = height_px as f64 / self.height_px as f64;
        if (sx - sy).abs() > 1e-3 * sx.max(sy) {
            bail!(
                "calibration is for {}x{}, not the same aspect ratio as {width_px}x{height_px}; \
                 calibrate at this resolution",
                self.width_px,
                self.height_px
            );
        }
        // Pixel centres at integers: the image edge is at −0.5, so scale about it.
        Ok(Self {
            width_px,
            height_px,
            fx_px: self.fx_px * sx,
            fy_px: self.fy_px * sy,
            cx_px: (self.cx_px + 0.5) * sx - 0.5,
            cy_px: (self.cy_px + 0.5) * sy - 0.5,
            distortion: self.distortion,
        })
    }

    /// Optical-frame point → pixel, with distortion; `None` behind (or at) the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<[f64; 2]> {
        if p.z <= 1e-9 {
            return None;
        }
        let (xd, yd) = self.distortion.apply(p.x / p.z, p.y / p.z);
        Some([self.fx_px * xd + self.cx_px, self.fy_px * yd + self.cy_px])
    }

    /// Pixel → normalised undistorted image coordinates (x/z, y/z of the ray).
    pub fn undistort(&self, px: [f64; 2]) -> Option<[f64; 2]> {
        let xd = (px[0] - self.cx_px) / self.fx_px;
        let yd = (px[1] - self.cy_px) / self.fy_px;
        self.distortion.remove(xd, yd).map(|(x, y)| [x, y])
    }

    /// Pixel → normalised distorted coordinates (no lens model applied).
    pub fn normalize_distorted(&self, px: [f64; 2]) -> [f64; 2] {
        [
            (px[0] - self.cx_px) / self.fx_px,
            (px[1] - self.cy_px) / self.fy_px,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lens() -> CameraModel {
        CameraModel {
            width_px: 640,
            height_px: 480,
            fx_px: 600.0,
            fy_px: 601.0,
            cx_px: 321.0,
            cy_px: 238.0,
            distortion: Distortion::from_opencv(&[-0.28, 0.09, 0.001, -0.0005, -0.012]).unwrap(),
        }
    }

    #[test]
    fn undistort_inverts_project_over_the_whole_image() {
        let m = lens();
        for v in (0..480).step_by(40) {
            for u in (0..640).step_by(40) {
                let n = m.undistort([u as f64, v as f64]).expect("converges");
                let back = m.project(&Vector3::new(n[0], n[1], 1.0)).unwrap();
                assert!((back[0] - u as f64).abs() < 1e-6, "{u},{v}: {back:?}");
                assert!((back[1] - v as f64).abs() < 1e-6, "{u},{v}: {back:?}");
            }
        }
    }

    #[test]
    fn rational_model_round_trips() {
        let mut m = lens();
        m.distortion =
            Distortion::from_opencv(&[0.1, -0.05, 0.0, 0.0, 0.01, 0.05, 0.0, 0.001]).unwrap();
        let n = m.undistort([10.0, 470.0]).unwrap();
        let back = m.project(&Vector3::new(n[0], n[1], 1.0)).unwrap();
        assert!((back[0] - 10.0).abs() < 1e-6 && (back[1] - 470.0).abs() < 1e-6);
    }

    #[test]
    fn scaling_keeps_rays() {
        let m = lens();
        let half = m.scaled_to(320, 240).unwrap();
        // The top-left image corner (−0.5, −0.5) is the same ray at both resolutions.
        let a = m.undistort([-0.5, -0.5]).unwrap();
        let b = half.undistort([-0.5, -0.5]).unwrap();
        assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
        assert!(m.scaled_to(640, 360).is_err());
    }

    #[test]
    fn bad_coefficients_are_errors() {
        assert!(Distortion::from_opencv(&[0.0; 3]).is_err());
        assert!(Distortion::from_opencv(&[f64::NAN, 0.0, 0.0, 0.0, 0.0]).is_err());
        let mut c = [0.0; 14];
        c[9] = 0.1;
        assert!(Distortion::from_opencv(&c).is_err());
    }
}
