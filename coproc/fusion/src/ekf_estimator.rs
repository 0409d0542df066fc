//! The EKF behind the fusion process's [`Estimator`] interface.

use phil_wire::{DriveSample, ImuSample, PoseEstimate, SetPose, VisionFix};

use crate::ekf::{Ekf, EkfConfig, EkfCounters};
use crate::{Estimator, EstimatorCounters};

/// [`Ekf`] as an [`Estimator`].
pub struct EkfEstimator {
    ekf: Ekf,
}

impl EkfEstimator {
    /// Builds the filter; an invalid config is an error naming the `[ekf]` key.
    pub fn new(cfg: EkfConfig) -> Result<Self, String> {
        let ekf = Ekf::new(cfg).map_err(|e| format!("[ekf]: {e}"))?;
        Ok(Self { ekf })
    }

    /// The filter itself (diagnostics: counters, camera scales).
    pub fn ekf(&self) -> &Ekf {
        &self.ekf
    }

    pub fn ekf_counters(&self) -> &EkfCounters {
        self.ekf.counters()
    }
}

impl Estimator for EkfEstimator {
    fn on_imu(&mut self, imu: &ImuSample) {
        self.ekf.on_imu(imu);
    }

    fn on_drive(&mut self, drive: &DriveSample) -> Option<PoseEstimate> {
        self.ekf.on_drive(drive)
    }

    fn on_set_pose(&mut self, set_pose: &SetPose) {
        self.ekf.on_set_pose(set_pose);
    }

    fn on_resume(&mut self, last: &PoseEstimate) {
        self.ekf.on_resume(last);
    }

    fn on_new_session(&mut self) {
        self.ekf.on_new_session();
    }

    fn on_vision(&mut self, fix: &VisionFix) {
        self.ekf.on_vision(fix);
    }

    fn counters(&self) -> EstimatorCounters {
        let c = self.ekf.counters();
        EstimatorCounters {
            imu_accepted: c.imu_accepted,
            drive_accepted: c.drive_accepted,
            drive_rejected: c.rejected.wheels + c.implausible_drive + c.wheel_glitches,
            imu_rejected: c.implausible_imu,
            drive_rebaselined: c.wheel_rebaselines,
            gyro_rezeroed: c.gyro_rezeros,
            recoveries: c.recoveries,
            set_pose_accepted: c.set_pose_accepted,
            set_pose_rejected: c.set_pose_rejected,
            resumes: c.resumes,
            inputs_late: c.inputs_late,
            vision_invalid: c.vision_invalid,
            drive_out_of_order: c.too_old + c.duplicates,
            vision_accepted: c.vision_accepted,
            vision_rejected: c.rejected.vision.iter().sum(),
            vision_too_old: c.too_old_vision,
            ..EstimatorCounters::default()
        }
    }
}
