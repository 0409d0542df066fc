//! # phil-fusion
//!
//! phil's pose estimators as pure code: samples in (every stamp on the co-processor clock),
//! poses out, with no I/O and no clock of its own. The live fusion process (`phil-coproc`),
//! `phil-eval`'s replays and every test use this crate unchanged.
//!
//! - [`Estimator`]: what the fusion process drives; [`EkfEstimator`] (the filter, [`ekf`]) and
//!   [`DeadReckoning`] (wheels + gyro, the baseline) implement it.
//! - [`Feeder`]: the one order in which inputs reach an estimator.
//! - [`kinematics`]: wheel and module motion to robot motion; [`angle`]: the one angle wrap.
//! - [`imu_calibration`]: correcting accelerometer and gyro readings with a fitted calibration.
//! - [`settings`]: the config file's `[drive]`, `[fusion]`, `[ekf]` and `[imu]` sections, and how they
//!   combine into the estimators' parameters (for the service and `phil-eval` alike).
//!
//! Frames are WPILib's: field x along the long side, y left, yaw counter-clockwise from +x.

pub mod angle;
mod dead_reckoning;
pub mod ekf;
mod ekf_estimator;
mod feed;
pub mod gyro;
pub mod imu_calibration;
pub mod kinematics;
pub mod settings;

pub use dead_reckoning::{DeadReckoning, DeadReckoningParams};
pub use ekf_estimator::EkfEstimator;
pub use feed::{Feeder, Input, Kind, replay};

use phil_wire::{DriveSample, ImuSample, PoseEstimate, SetPose, VisionFix};

/// A pose estimator fed with time-ordered samples.
///
/// Samples may still arrive late, duplicated or out of order; implementations ignore (and count)
/// what they cannot use instead of panicking.
pub trait Estimator {
    fn on_imu(&mut self, imu: &ImuSample);
    /// Returns the pose at the drive sample's stamp, or `None` if the sample was ignored.
    /// `seq` and `published_coproc_us` are left for the publisher to fill in.
    fn on_drive(&mut self, drive: &DriveSample) -> Option<PoseEstimate>;
    fn on_set_pose(&mut self, set_pose: &SetPose);
    /// Carry on from the last pose a previous run published (the fusion process was restarted):
    /// like a SetPose, with that pose's covariance, inflated. The caller drops inputs stamped
    /// before it (the previous run had them).
    fn on_resume(&mut self, last: &PoseEstimate);
    /// A new client session (the robot program restarted): the next drive sample starts a new
    /// wheel baseline; the pose carries on.
    fn on_new_session(&mut self) {}
    /// An absolute fix (camera). Dead reckoning ignores it; the EKF fuses it at its stamp.
    fn on_vision(&mut self, _fix: &VisionFix) {}
    /// What was ignored and why, for health reporting.
    fn counters(&self) -> EstimatorCounters;
}

/// Counts of what an [`Estimator`] accepted and ignored.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EstimatorCounters {
    pub imu_accepted: u64,
    /// IMU samples not newer than the newest one seen (late or duplicate): dropped.
    pub imu_out_of_order: u64,
    /// Inputs stamped before ones already fused (late, reordered, or a clock that went
    /// backwards) that were still fused at their stamp (the EKF's history).
    pub inputs_late: u64,
    /// IMU samples without a yaw reading: they cannot steer the heading.
    pub imu_without_yaw: u64,
    /// IMU samples with physically implausible readings (beyond the configured limits).
    pub imu_rejected: u64,
    pub drive_accepted: u64,
    /// Drive samples not newer than the newest one integrated (late or duplicate).
    pub drive_out_of_order: u64,
    /// Drive samples that could not be used: non-finite, beyond the physical limits (speed,
    /// distance, a jump that came back), or a module count the config does not describe.
    pub drive_rejected: u64,
    /// Times integration restarted from a drive sample instead of continuing (first sample,
    /// drive kind changed, or a too-long chassis-speeds gap).
    pub drive_reinitialised: u64,
    /// New wheel baselines (encoder reset or wrap, new client session): not motion.
    pub drive_rebaselined: u64,
    /// Gyro re-zeros seen: the gyro's zero was tied to the heading again.
    pub gyro_rezeroed: u64,
    /// Times the estimate became unusable (non-finite, covariance not positive definite) and
    /// the last good one was restored.
    pub recoveries: u64,
    pub set_pose_accepted: u64,
    /// SetPoses (or resumes) with a pose that is not finite or on no field: ignored.
    pub set_pose_rejected: u64,
    /// Times the estimator carried on from a previous run's last pose.
    pub resumes: u64,
    /// Camera fixes applied to the estimate.
    pub vision_accepted: u64,
    /// Camera fixes gated out (chi-square, inconsistent with the others).
    pub vision_rejected: u64,
    /// Camera fixes that cannot be used at all: non-finite, unknown camera, a covariance that is
    /// not positive definite, a pose on no field.
    pub vision_invalid: u64,
    /// Camera fixes older than the history: dropped.
    pub vision_too_old: u64,
}
