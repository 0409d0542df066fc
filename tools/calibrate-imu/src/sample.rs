//! The calibration's input: one reading of both triads.

use phil_wire::{ImuSample, imu_valid};

/// One IMU reading in the axes the calibration is fitted in (a raw log's sensor axes, or the
/// service's robot axes).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// Sample time, seconds, on any clock (only differences are used).
    pub t_s: f64,
    /// Specific force (gravity included), g.
    pub accel_g: [f64; 3],
    /// Angular rate, rad/s.
    pub gyro_rad_s: [f64; 3],
}

impl Sample {
    /// A service sample (robot axes, m/s² and rad/s); `None` unless it has both triads.
    pub fn from_imu(s: &ImuSample, gravity_m_s2: f64) -> Option<Sample> {
        if !(s.has(imu_valid::ACCEL) && s.has(imu_valid::RATE) && s.is_finite()) {
            return None;
        }
        Some(Sample {
            t_s: s.stamp.t_us as f64 * 1e-6,
            accel_g: s.accel_m_s2.map(|a| a / gravity_m_s2),
            gyro_rad_s: s.rate_rad_s,
        })
    }
}
