//! The accelerometer fit: misalignment (3), scale (3) and bias (3) such that the corrected mean
//! of every static interval has a magnitude of 1 g.

use nalgebra::{DVector, Vector3};
use phil_fusion::imu_calibration::AccelCalibration;

use crate::lm::{self, Fit};

/// Parameter vector `[α_yz, α_zy, α_zx, s_x, s_y, s_z, b_x, b_y, b_z]` → calibration.
pub fn from_params(p: &DVector<f64>) -> AccelCalibration {
    AccelCalibration {
        misalignment: [p[0], p[1], p[2]],
        scale: [p[3], p[4], p[5]],
        bias_g: [p[6], p[7], p[8]],
    }
}

/// `1 − ‖corrected mean‖` per interval, g.
pub fn residuals(cal: &AccelCalibration, means_g: &[Vector3<f64>]) -> DVector<f64> {
    DVector::from_iterator(
        means_g.len(),
        means_g.iter().map(|m| 1.0 - cal.correct(m).norm()),
    )
}

/// Fits the calibration to the static intervals' mean readings (g), from identity.
pub fn fit(means_g: &[Vector3<f64>]) -> (AccelCalibration, Fit) {
    let x0 = DVector::from_vec(vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
    let fit = lm::minimize(|p| residuals(&from_params(p), means_g), x0);
    (from_params(&fit.params), fit)
}
