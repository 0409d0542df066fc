//! What the robot loop hands to [`crate::Client::feed`], and the wire samples it becomes.

use phil_wire::{
    DriveReading, DriveSample, ImuSample, Message, Pose2d, RecordControl, SetPose, Stamp,
    VisionFix, imu_valid,
};

/// One IMU read. `None` means "this IMU does not provide it" and becomes a cleared
/// [`ImuSample::valid`] bit, so the co-processor never mistakes a missing reading for a zero.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ImuReading {
    /// Continuous (unwrapped) gyro yaw, CCW positive, as the IMU reports it.
    pub yaw_rad: Option<f64>,
    /// Angular rate about robot x, y, z (z = yaw rate, CCW positive).
    pub rate_rad_s: Option<[f64; 3]>,
    /// Specific force along robot x, y, z, including gravity.
    pub accel_m_s2: Option<[f64; 3]>,
    /// IMU temperature, °C.
    pub temperature_c: Option<f64>,
}

impl ImuReading {
    /// The wire sample, measured at `t_us` on the robot clock.
    pub fn to_sample(&self, t_us: u64) -> ImuSample {
        let mut s = ImuSample {
            stamp: Stamp::robot(t_us),
            ..ImuSample::default()
        };
        if let Some(v) = self.yaw_rad {
            s.valid |= imu_valid::YAW;
            s.yaw_rad = v;
        }
        if let Some(v) = self.rate_rad_s {
            s.valid |= imu_valid::RATE;
            s.rate_rad_s = v;
        }
        if let Some(v) = self.accel_m_s2 {
            s.valid |= imu_valid::ACCEL;
            s.accel_m_s2 = v;
        }
        if let Some(v) = self.temperature_c {
            s.valid |= imu_valid::TEMPERATURE;
            s.temperature_c = v;
        }
        s
    }
}

/// A queued sample: only the kinds the client sends, so queue slots stay small.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Sample {
    Imu(ImuSample),
    Drive(DriveSample),
    SetPose(SetPose),
    Vision(VisionFix),
    RecordControl(RecordControl),
}

impl Sample {
    pub(crate) fn drive(t_us: u64, reading: &DriveReading) -> Sample {
        Sample::Drive(DriveSample {
            stamp: Stamp::robot(t_us),
            reading: *reading,
        })
    }

    pub(crate) fn set_pose(t_us: u64, pose: Pose2d) -> Sample {
        Sample::SetPose(SetPose {
            stamp: Stamp::robot(t_us),
            pose,
        })
    }

    pub(crate) fn is_finite(&self) -> bool {
        match self {
            Sample::Imu(s) => s.is_finite(),
            Sample::Drive(s) => s.is_finite(),
            Sample::SetPose(s) => s.pose.is_finite(),
            Sample::Vision(s) => s.is_finite(),
            Sample::RecordControl(_) => true,
        }
    }

    /// Measurement time, robot clock.
    pub(crate) fn t_robot_us(&self) -> u64 {
        match self {
            Sample::Imu(s) => s.stamp.t_us,
            Sample::Drive(s) => s.stamp.t_us,
            Sample::SetPose(s) => s.stamp.t_us,
            Sample::Vision(s) => s.stamp.t_us,
            Sample::RecordControl(s) => s.stamp.t_us,
        }
    }

    pub(crate) fn to_message(self) -> Message {
        match self {
            Sample::Imu(s) => Message::Imu(s),
            Sample::Drive(s) => Message::Drive(s),
            Sample::SetPose(s) => Message::SetPose(s),
            Sample::Vision(s) => Message::Vision(s),
            Sample::RecordControl(s) => Message::RecordControl(s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn valid_bits_follow_options() {
        let r = ImuReading {
            yaw_rad: Some(1.5),
            accel_m_s2: Some([0.0, 0.0, 9.81]),
            ..ImuReading::default()
        };
        let s = r.to_sample(42);
        assert_eq!(s.stamp, Stamp::robot(42));
        assert_eq!(s.valid, imu_valid::YAW | imu_valid::ACCEL);
        assert_eq!(s.yaw_rad, 1.5);
        assert_eq!(s.rate_rad_s, [0.0; 3]);
        assert!(s.is_finite());
        let bad = ImuReading {
            rate_rad_s: Some([0.0, f64::NAN, 0.0]),
            ..ImuReading::default()
        };
        assert!(!Sample::Imu(bad.to_sample(1)).is_finite());
        // A NaN in a field the IMU does not claim is ignored by the wire check, and cannot
        // happen here anyway: absent fields are written as 0.
        assert_eq!(ImuReading::default().to_sample(1).valid, 0);
    }
}
