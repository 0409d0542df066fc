//! # phil-calibrate-imu
//!
//! Accelerometer and gyroscope calibration without external equipment, after Tedaldi, Pretto &
//! Menegatti, "A robust and easy to implement method for IMU calibration without external
//! equipments" (ICRA 2014):
//!
//! 1. an initial still period sets the static detector's threshold (windowed accelerometer
//!    variance × a multiplier; [`detector`]);
//! 2. in the static intervals between hand rotations, Levenberg–Marquardt fits the
//!    accelerometer's misalignment, scale and bias so that every interval's magnitude is 1 g
//!    ([`accel`]); the multiplier is the one whose intervals fit best;
//! 3. then the gyroscope's misalignment, scale and bias, so that integrating the rates (RK4 on
//!    a quaternion) carries each interval's gravity direction to the next one's ([`gyro`]);
//!    the gyro model applied (bias; scale and bias; full) is the one that best predicts static
//!    poses held out of its fit ([`gyro::cross_validate`]).
//!
//! Input is a plain list of [`Sample`]s; [`csv`] reads the navX logs of the 2018 study,
//! [`recording`] a phil recording's IMU samples. The
//! result is a [`phil_fusion::imu_calibration::ImuCalibration`], the file the service's
//! `[imu]` section loads. [`synthetic`] makes logs of a known miscalibration (tests);
//! [`guide`] is the guided mode's instructions and progress line.

pub mod accel;
mod calibrate;
pub mod csv;
pub mod detector;
pub mod guide;
pub mod gyro;
mod lm;
pub mod plot;
pub mod recording;
mod sample;
pub mod synthetic;

pub use calibrate::{
    BeforeAfter, Calibration, IntervalResidual, Options, Still, Trial, calibrate, rate_hz,
};
pub use sample::Sample;
