//! Correcting raw IMU readings with a calibration fitted by `phil-calibrate-imu` (the model of
//! Tedaldi, Pretto & Menegatti, ICRA 2014).
//!
//! For each triad (accelerometer, gyroscope) the corrected reading is
//! `T · K · (raw − b)`: `b` the bias (what the sensor reads for a true zero), `K` the diagonal
//! scale, `T` the misalignment that maps the sensor's non-orthogonal axes onto an orthogonal
//! frame. The accelerometer's `T` is lower-triangular in the paper's sense (its frame is defined
//! by the accelerometer's own x axis and xy plane, three angles); the gyroscope's has all six
//! angles, so the corrected rates come out in the accelerometer's orthogonal frame.
//!
//! **Frame.** A calibration is fitted in the axes of the samples it was fitted on: a raw log's
//! sensor axes, or robot axes when the samples came through the service (`ImuSample` is in robot
//! axes). `robot_from_sensor` is the rotation taking the calibration's axes to robot axes
//! (identity when they are robot axes), so that [`ImuCalibration::apply`] can correct an
//! `ImuSample` in robot axes: rotate back to the calibration's axes, correct, rotate forward.
//! The gyro's fused yaw (`yaw_rad`) is the IMU's own and is left unchanged.

use nalgebra::{Matrix3, Vector3};
use phil_wire::{ImuSample, imu_valid};
use serde::{Deserialize, Serialize};

/// The `format` key every calibration file carries.
pub const FORMAT: &str = "phil-imu-calibration-v1";

/// Standard gravity: the unit of the accelerometer bias (`bias_g`).
pub const STANDARD_GRAVITY_M_S2: f64 = 9.80665;

/// Accelerometer triad: three misalignment angles (rad, small), scale (dimensionless), bias (g).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AccelCalibration {
    /// `[α_yz, α_zy, α_zx]`: `T = [[1, −α_yz, α_zy], [0, 1, −α_zx], [0, 0, 1]]`.
    pub misalignment: [f64; 3],
    pub scale: [f64; 3],
    /// Reading of a true zero specific force, g.
    pub bias_g: [f64; 3],
}

/// Gyroscope triad: six misalignment angles (rad, small), scale (dimensionless), bias (rad/s).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GyroCalibration {
    /// `[γ_yz, γ_zy, γ_xz, γ_xy, γ_zx, γ_yx]`:
    /// `T = [[1, −γ_yz, γ_zy], [γ_xz, 1, −γ_zx], [−γ_xy, γ_yx, 1]]`.
    pub misalignment: [f64; 6],
    pub scale: [f64; 3],
    /// Reading of a true zero rate, rad/s.
    pub bias_rad_s: [f64; 3],
}

/// A calibration file (TOML), as `phil-calibrate-imu` writes it and the `[imu]` section loads it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuCalibration {
    /// Always [`FORMAT`].
    pub format: String,
    /// Rows of the rotation from the calibration's axes to robot axes (see the module docs).
    #[serde(default = "identity_rows")]
    pub robot_from_sensor: [[f64; 3]; 3],
    /// What "1 g" is in m/s² when correcting `accel_m_s2`.
    #[serde(default = "standard_gravity")]
    pub gravity_m_s2: f64,
    pub accel: AccelCalibration,
    pub gyro: GyroCalibration,
}

fn identity_rows() -> [[f64; 3]; 3] {
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
}

fn standard_gravity() -> f64 {
    STANDARD_GRAVITY_M_S2
}

/// The accelerometer's misalignment matrix of `[α_yz, α_zy, α_zx]`.
pub fn accel_misalignment(m: &[f64; 3]) -> Matrix3<f64> {
    Matrix3::new(1.0, -m[0], m[1], 0.0, 1.0, -m[2], 0.0, 0.0, 1.0)
}

/// The gyroscope's misalignment matrix of `[γ_yz, γ_zy, γ_xz, γ_xy, γ_zx, γ_yx]`.
pub fn gyro_misalignment(m: &[f64; 6]) -> Matrix3<f64> {
    Matrix3::new(1.0, -m[0], m[1], m[2], 1.0, -m[4], -m[3], m[5], 1.0)
}

impl AccelCalibration {
    pub fn identity() -> Self {
        Self {
            misalignment: [0.0; 3],
            scale: [1.0; 3],
            bias_g: [0.0; 3],
        }
    }

    /// Corrected specific force (g) of a raw reading (g).
    pub fn correct(&self, raw_g: &Vector3<f64>) -> Vector3<f64> {
        accel_misalignment(&self.misalignment)
            * Vector3::from(self.scale).component_mul(&(raw_g - Vector3::from(self.bias_g)))
    }

    /// The raw reading (g) a sensor with this calibration gives for a true specific force (g):
    /// the inverse of [`Self::correct`] (simulations).
    pub fn distort(&self, true_g: &Vector3<f64>) -> Vector3<f64> {
        let t_inv = accel_misalignment(&self.misalignment)
            .try_inverse()
            .unwrap_or_else(Matrix3::identity);
        (t_inv * true_g).component_div(&Vector3::from(self.scale)) + Vector3::from(self.bias_g)
    }
}

impl GyroCalibration {
    pub fn identity() -> Self {
        Self {
            misalignment: [0.0; 6],
            scale: [1.0; 3],
            bias_rad_s: [0.0; 3],
        }
    }

    /// Corrected rate (rad/s) of a raw reading (rad/s).
    pub fn correct(&self, raw_rad_s: &Vector3<f64>) -> Vector3<f64> {
        gyro_misalignment(&self.misalignment)
            * Vector3::from(self.scale).component_mul(&(raw_rad_s - Vector3::from(self.bias_rad_s)))
    }

    /// The raw reading a sensor with this calibration gives for a true rate (simulations).
    pub fn distort(&self, true_rad_s: &Vector3<f64>) -> Vector3<f64> {
        let t_inv = gyro_misalignment(&self.misalignment)
            .try_inverse()
            .unwrap_or_else(Matrix3::identity);
        (t_inv * true_rad_s).component_div(&Vector3::from(self.scale))
            + Vector3::from(self.bias_rad_s)
    }
}

impl ImuCalibration {
    /// No correction at all.
    pub fn identity() -> Self {
        Self::new(AccelCalibration::identity(), GyroCalibration::identity())
    }

    /// A calibration in robot axes with standard gravity.
    pub fn new(accel: AccelCalibration, gyro: GyroCalibration) -> Self {
        Self {
            format: FORMAT.into(),
            robot_from_sensor: identity_rows(),
            gravity_m_s2: STANDARD_GRAVITY_M_S2,
            accel,
            gyro,
        }
    }

    /// `robot_from_sensor` as a matrix.
    pub fn robot_from_sensor(&self) -> Matrix3<f64> {
        Matrix3::from_fn(|r, c| self.robot_from_sensor[r][c])
    }

    /// Parses and validates a calibration file's text.
    pub fn from_toml_str(text: &str) -> Result<Self, String> {
        let cal: Self = toml::from_str(text).map_err(|e| e.message().trim().to_string())?;
        cal.validate()?;
        Ok(cal)
    }

    /// The calibration file's text.
    pub fn to_toml_string(&self) -> String {
        // Plain structs of numbers and a string: serialising cannot fail.
        toml::to_string(self).unwrap_or_default()
    }

    /// Semantic checks serde cannot do; each error names its key. The limits are loose (a
    /// working MEMS IMU is within a few percent and milliradians); they catch a wrong file.
    pub fn validate(&self) -> Result<(), String> {
        if self.format != FORMAT {
            return Err(format!(
                "key `format`: {:?}, expected {FORMAT:?}",
                self.format
            ));
        }
        let r = self.robot_from_sensor();
        if !r.iter().all(|v| v.is_finite())
            || (r.transpose() * r - Matrix3::identity()).abs().max() > 1e-6
            || (r.determinant() - 1.0).abs() > 1e-6
        {
            return Err("key `robot_from_sensor`: must be a rotation matrix (rows)".into());
        }
        if !(self.gravity_m_s2.is_finite() && (9.7..=9.9).contains(&self.gravity_m_s2)) {
            return Err("key `gravity_m_s2`: must be within 9.7..=9.9".into());
        }
        let check = |key: &str, vals: &[f64], ok: &dyn Fn(f64) -> bool| {
            if vals.iter().all(|v| v.is_finite() && ok(*v)) {
                Ok(())
            } else {
                Err(format!("key `{key}`: {vals:?} is out of range"))
            }
        };
        let angle = |v: f64| v.abs() <= 0.2;
        let scale = |v: f64| (0.5..=2.0).contains(&v);
        check("accel.misalignment", &self.accel.misalignment, &angle)?;
        check("accel.scale", &self.accel.scale, &scale)?;
        check("accel.bias_g", &self.accel.bias_g, &|v| v.abs() <= 0.5)?;
        check("gyro.misalignment", &self.gyro.misalignment, &angle)?;
        check("gyro.scale", &self.gyro.scale, &scale)?;
        check("gyro.bias_rad_s", &self.gyro.bias_rad_s, &|v| {
            v.abs() <= 0.5
        })?;
        Ok(())
    }

    /// The sample with its accelerometer and rate readings corrected (those it has); stamp,
    /// yaw and temperature unchanged.
    pub fn apply(&self, s: &ImuSample) -> ImuSample {
        let r = self.robot_from_sensor();
        let mut out = *s;
        if s.has(imu_valid::ACCEL) {
            let g = self.gravity_m_s2;
            let raw_g = r.transpose() * Vector3::from(s.accel_m_s2) / g;
            out.accel_m_s2 = (r * self.accel.correct(&raw_g) * g).into();
        }
        if s.has(imu_valid::RATE) {
            let raw = r.transpose() * Vector3::from(s.rate_rad_s);
            out.rate_rad_s = (r * self.gyro.correct(&raw)).into();
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use phil_wire::Stamp;

    fn sample() -> ImuSample {
        ImuSample {
            stamp: Stamp::coproc(1_000),
            valid: imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL,
            yaw_rad: 0.3,
            rate_rad_s: [0.1, -0.2, 0.5],
            accel_m_s2: [0.4, -0.3, 9.7],
            temperature_c: 0.0,
        }
    }

    fn miscalibrated() -> ImuCalibration {
        let mut cal = ImuCalibration::new(
            AccelCalibration {
                misalignment: [0.004, -0.003, 0.002],
                scale: [1.01, 0.99, 1.005],
                bias_g: [0.01, -0.02, 0.015],
            },
            GyroCalibration {
                misalignment: [0.003, -0.002, 0.004, 0.001, -0.003, 0.002],
                scale: [1.02, 0.98, 1.03],
                bias_rad_s: [0.01, -0.005, 0.02],
            },
        );
        // Sensor x = robot left, y = robot back, z up (the TurtleBot's navX).
        cal.robot_from_sensor = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
        cal
    }

    #[test]
    fn identity_changes_nothing() {
        let s = sample();
        assert_eq!(ImuCalibration::identity().apply(&s), s);
    }

    #[test]
    fn correct_undoes_distort_in_robot_axes() {
        let cal = miscalibrated();
        let r = cal.robot_from_sensor();
        let truth = sample();
        // What the miscalibrated sensor reports, rotated to robot axes by the robot code.
        let mut raw = truth;
        let g = cal.gravity_m_s2;
        raw.accel_m_s2 = (r
            * cal
                .accel
                .distort(&(r.transpose() * Vector3::from(truth.accel_m_s2) / g))
            * g)
            .into();
        raw.rate_rad_s = (r * cal
            .gyro
            .distort(&(r.transpose() * Vector3::from(truth.rate_rad_s))))
        .into();
        assert!((raw.accel_m_s2[2] - truth.accel_m_s2[2]).abs() > 0.05);
        let fixed = cal.apply(&raw);
        for i in 0..3 {
            assert!((fixed.accel_m_s2[i] - truth.accel_m_s2[i]).abs() < 1e-12);
            assert!((fixed.rate_rad_s[i] - truth.rate_rad_s[i]).abs() < 1e-12);
        }
        assert_eq!(fixed.yaw_rad, truth.yaw_rad);
        // Fields the sample does not have are left alone.
        let mut no_accel = raw;
        no_accel.valid = imu_valid::RATE;
        assert_eq!(cal.apply(&no_accel).accel_m_s2, raw.accel_m_s2);
    }

    #[test]
    fn file_round_trips_and_bad_files_are_errors() {
        let cal = miscalibrated();
        let text = cal.to_toml_string();
        assert_eq!(ImuCalibration::from_toml_str(&text).unwrap(), cal);
        let bad_scale = text.replace("1.03", "3.0");
        assert!(
            ImuCalibration::from_toml_str(&bad_scale)
                .unwrap_err()
                .contains("gyro.scale")
        );
        let nan = text.replace("1.03", "nan");
        assert!(ImuCalibration::from_toml_str(&nan).is_err());
        let not_rotation = text.replace("[0.0, -1.0, 0.0]", "[0.0, -2.0, 0.0]");
        assert!(
            ImuCalibration::from_toml_str(&not_rotation)
                .unwrap_err()
                .contains("robot_from_sensor")
        );
        assert!(ImuCalibration::from_toml_str("format = 3").is_err());
        assert!(ImuCalibration::from_toml_str("").is_err());
    }
}
