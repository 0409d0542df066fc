//! The robot's field heading at a frame's exposure time, from the gyro.
//!
//! The IMU's yaw has an arbitrary zero (wherever it was reset), so it is related to the field by
//! an offset learned from two sources: the fused pose once it is anchored to the field (an
//! applied camera fix or an explicit SetPose), and this camera's own multi-tag fixes, which are
//! unambiguous. The offset drifts as slowly as the gyro does, so recent samples are averaged.

use std::collections::VecDeque;

use phil_wire::{Clock, ImuSample, PoseEstimate, pose_flags};

use phil_fusion::angle;
use phil_fusion::gyro::GyroHistory;

/// Recent gyro yaw readings, to read the yaw at a frame's exposure: the fusion crate's
/// [`GyroHistory`], read strictly ([`GyroHistory::yaw_covered`]: no extrapolation, no guess
/// across a gap).
#[derive(Clone, Debug)]
pub struct ImuYawHistory {
    history: GyroHistory,
    /// Longest gap between two samples still interpolated across.
    max_gap_us: u64,
    /// Longest a query may lie past the newest sample (held at its value).
    max_hold_us: u64,
}

impl ImuYawHistory {
    /// Keeps `capacity` samples (at least 2).
    pub fn new(capacity: usize, max_gap_us: u64, max_hold_us: u64) -> Self {
        Self {
            // Never extrapolated, so the extrapolation limits do not matter here.
            history: GyroHistory::new(capacity, 0, 0),
            max_gap_us,
            max_hold_us,
        }
    }

    /// Takes a sample if it has a finite yaw on the co-processor clock and is not older than the
    /// newest one; returns whether it was taken.
    pub fn push(&mut self, s: &ImuSample) -> bool {
        s.stamp.clock == Clock::Coproc && self.history.push(s).is_ok()
    }

    /// Gyro yaw (the IMU's own zero, unwrapped) at `t_us`, if the history covers it.
    pub fn yaw_at(&self, t_us: u64) -> Option<f64> {
        self.history
            .yaw_covered(t_us, self.max_gap_us, self.max_hold_us)
    }
}

/// Weighted samples of `field_yaw − gyro_yaw`.
#[derive(Clone, Debug)]
pub struct YawOffset {
    /// (time, offset, weight = 1/σ²).
    samples: VecDeque<(u64, f64, f64)>,
    window_us: u64,
}

impl YawOffset {
    pub fn new(window_us: u64) -> Self {
        Self {
            samples: VecDeque::new(),
            window_us,
        }
    }

    pub fn add(&mut self, t_us: u64, offset_rad: f64, sigma_rad: f64) {
        if !(offset_rad.is_finite() && sigma_rad.is_finite() && sigma_rad > 0.0) {
            return;
        }
        if self.samples.len() >= 256 {
            self.samples.pop_front();
        }
        self.samples
            .push_back((t_us, angle::wrap(offset_rad), 1.0 / (sigma_rad * sigma_rad)));
    }

    /// Weighted circular mean over the window ending at `now_us`, and its standard error.
    pub fn estimate(&mut self, now_us: u64) -> Option<(f64, f64)> {
        let cutoff = now_us.saturating_sub(self.window_us);
        while self.samples.front().is_some_and(|s| s.0 < cutoff) {
            self.samples.pop_front();
        }
        let (mut s, mut c, mut w) = (0.0, 0.0, 0.0);
        for &(_, o, wt) in &self.samples {
            s += wt * o.sin();
            c += wt * o.cos();
            w += wt;
        }
        (w > 0.0).then(|| (s.atan2(c), (1.0 / w).sqrt()))
    }
}

/// Field yaw at exposure time from the gyro plus the learned offset.
#[derive(Clone, Debug)]
pub struct GyroHeading {
    pub imu: ImuYawHistory,
    offset: YawOffset,
    /// σ added to the offset's standard error: the gyro's drift and interpolation error over the
    /// window, so a few perfect samples never pin heading tighter than the gyro can hold it.
    pub extra_sigma_rad: f64,
}

impl GyroHeading {
    /// A camera's heading as its pose settings ask: 2048 gyro samples (20 s at 100 Hz),
    /// interpolated across gaps up to 100 ms and held 50 ms past the newest. The camera process
    /// and every replay of its solves build it here.
    pub fn for_camera(pose: &super::pipeline::PoseConfig) -> Self {
        Self::new(
            ImuYawHistory::new(2048, 100_000, 50_000),
            (pose.gyro_offset_window_s * 1e6) as u64,
            pose.gyro_sigma_rad,
        )
    }

    pub fn new(imu: ImuYawHistory, window_us: u64, extra_sigma_rad: f64) -> Self {
        Self {
            imu,
            offset: YawOffset::new(window_us),
            extra_sigma_rad,
        }
    }

    /// Learns the offset from a fused pose that is anchored to the field.
    pub fn on_fused_pose(&mut self, p: &PoseEstimate) {
        if p.flags & (pose_flags::ABSOLUTE | pose_flags::RESET) == 0
            || p.stamp.clock != Clock::Coproc
        {
            return;
        }
        let var = p.covariance[8];
        if !(var.is_finite() && var > 0.0 && p.pose.yaw_rad.is_finite()) {
            return;
        }
        if let Some(g) = self.imu.yaw_at(p.stamp.t_us) {
            self.offset
                .add(p.stamp.t_us, p.pose.yaw_rad - g, var.sqrt());
        }
    }

    /// Learns the offset from an unambiguous (multi-tag) fix of this camera.
    pub fn on_fix(&mut self, t_us: u64, field_yaw_rad: f64, sigma_rad: f64) {
        if let Some(g) = self.imu.yaw_at(t_us) {
            self.offset.add(t_us, field_yaw_rad - g, sigma_rad);
        }
    }

    /// The robot's field yaw at `t_us` and its σ, when both the gyro and an offset are known.
    pub fn field_yaw_at(&mut self, t_us: u64) -> Option<(f64, f64)> {
        let g = self.imu.yaw_at(t_us)?;
        let (o, se) = self.offset.estimate(t_us)?;
        Some((
            angle::wrap(g + o),
            (se * se + self.extra_sigma_rad * self.extra_sigma_rad).sqrt(),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use phil_wire::{Pose2d, Stamp, imu_valid};

    fn imu(t_us: u64, yaw: f64) -> ImuSample {
        ImuSample {
            stamp: Stamp::coproc(t_us),
            valid: imu_valid::YAW,
            yaw_rad: yaw,
            ..Default::default()
        }
    }

    #[test]
    fn interpolates_holds_and_refuses() {
        let mut h = ImuYawHistory::new(8, 50_000, 20_000);
        assert!(h.push(&imu(1000, 0.0)));
        assert!(h.push(&imu(11_000, 1.0)));
        assert!(!h.push(&imu(5000, 9.0)), "out of order");
        assert!(!h.push(&ImuSample {
            stamp: Stamp::robot(20_000),
            ..imu(20_000, 0.0)
        }));
        assert!((h.yaw_at(6000).unwrap() - 0.5).abs() < 1e-12);
        assert_eq!(h.yaw_at(25_000), Some(1.0));
        assert_eq!(h.yaw_at(40_000), None);
        assert_eq!(h.yaw_at(500), None);
        assert!(h.push(&imu(200_000, 2.0)));
        assert_eq!(h.yaw_at(100_000), None, "gap too long");
    }

    #[test]
    fn offset_from_anchored_poses_only() {
        let mut g = GyroHeading::new(ImuYawHistory::new(64, 50_000, 20_000), 10_000_000, 0.01);
        for i in 0..10 {
            g.imu.push(&imu(i * 10_000, 0.1 * i as f64));
        }
        let mut p = PoseEstimate {
            stamp: Stamp::coproc(50_000),
            pose: Pose2d::new(1.0, 1.0, 2.5),
            covariance: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1e-4],
            ..Default::default()
        };
        g.on_fused_pose(&p);
        assert_eq!(
            g.field_yaw_at(50_000),
            None,
            "dead-reckoned pose has no field anchor"
        );
        p.flags = pose_flags::ABSOLUTE;
        g.on_fused_pose(&p);
        let (yaw, sigma) = g.field_yaw_at(90_000).unwrap();
        // offset = 2.5 − 0.5 = 2.0; gyro 0.9 at 90 ms.
        assert!((yaw - 2.9).abs() < 1e-9, "{yaw}");
        assert!(sigma > 0.01 && sigma < 0.02);
    }

    #[test]
    fn circular_mean_across_pi() {
        let mut o = YawOffset::new(1_000_000);
        o.add(0, 3.1, 0.1);
        o.add(1, -3.1, 0.1);
        let (m, _) = o.estimate(2).unwrap();
        assert!((m.abs() - std::f64::consts::PI).abs() < 1e-9, "{m}");
    }
}
