//! A short history of gyro yaw readings, to read the yaw at a drive sample's time.
//!
//! Drive and IMU samples are measured at different instants; interpolating the gyro to the drive
//! sample's stamp keeps heading and wheel displacement consistent.

use std::collections::VecDeque;

use phil_wire::{ImuSample, imu_valid};

#[derive(Clone, Copy, Debug, PartialEq)]
struct Reading {
    t_us: u64,
    yaw_rad: f64,
    /// The IMU's own yaw rate, when it reports one.
    rate_rad_s: Option<f64>,
}

/// Why [`GyroHistory::push`] did not take a sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PushRejected {
    /// Not newer than the newest reading.
    OutOfOrder,
    /// No (finite) yaw reading in the sample.
    NoYaw,
}

/// Recent gyro yaw readings, oldest first, strictly increasing in time (co-processor clock).
#[derive(Clone, Debug)]
pub struct GyroHistory {
    readings: VecDeque<Reading>,
    capacity: usize,
    extrapolate_max_us: u64,
    timeout_us: u64,
}

impl GyroHistory {
    /// `capacity` readings are kept (at least 2); a query newer than the newest reading is
    /// extrapolated with the last yaw rate for at most `extrapolate_max_us`; beyond that, or
    /// beyond `timeout_us`, the gyro counts as absent (its yaw held at the last extrapolation
    /// would freeze the heading of a robot that keeps turning: the wheels know better).
    pub fn new(capacity: usize, extrapolate_max_us: u64, timeout_us: u64) -> Self {
        let capacity = capacity.max(2);
        Self {
            readings: VecDeque::with_capacity(capacity),
            capacity,
            extrapolate_max_us,
            timeout_us,
        }
    }

    pub fn push(&mut self, imu: &ImuSample) -> Result<(), PushRejected> {
        if !imu.has(imu_valid::YAW) || !imu.yaw_rad.is_finite() {
            return Err(PushRejected::NoYaw);
        }
        let t_us = imu.stamp.t_us;
        if self.readings.back().is_some_and(|r| t_us <= r.t_us) {
            return Err(PushRejected::OutOfOrder);
        }
        let rate = imu.rate_rad_s[2];
        let rate_rad_s = (imu.has(imu_valid::RATE) && rate.is_finite()).then_some(rate);
        if self.readings.len() == self.capacity {
            self.readings.pop_front();
        }
        self.readings.push_back(Reading {
            t_us,
            yaw_rad: imu.yaw_rad,
            rate_rad_s,
        });
        Ok(())
    }

    pub fn clear(&mut self) {
        self.readings.clear();
    }

    /// The gyro yaw at `t_us`: interpolated between readings, extrapolated (briefly) past the
    /// newest, clamped to the oldest. `None` without readings or when the gyro has gone silent.
    pub fn yaw_at(&self, t_us: u64) -> Option<f64> {
        let last = *self.readings.back()?;
        if t_us >= last.t_us {
            let dt_us = t_us - last.t_us;
            if dt_us > self.timeout_us.min(self.extrapolate_max_us) {
                return None;
            }
            let dt_s = dt_us as f64 * 1e-6;
            return Some(last.yaw_rad + self.last_rate_rad_s().unwrap_or(0.0) * dt_s);
        }
        // The newest reading is later than t_us, so some reading is; find the first one.
        let after = self.readings.partition_point(|r| r.t_us <= t_us);
        if after == 0 {
            return Some(self.readings[0].yaw_rad);
        }
        Some(between(
            self.readings[after - 1],
            self.readings[after],
            t_us,
        ))
    }

    /// The gyro yaw at `t_us` only where the readings cover it closely: interpolated between
    /// two readings at most `max_gap_us` apart, held at the newest for at most `max_hold_us`;
    /// `None` before the oldest, and never extrapolated. For a reader that must not guess: the
    /// camera's gyro-constrained solve, which would rather use no gyro than a wrong one.
    pub fn yaw_covered(&self, t_us: u64, max_gap_us: u64, max_hold_us: u64) -> Option<f64> {
        let last = *self.readings.back()?;
        if t_us >= last.t_us {
            return (t_us - last.t_us <= max_hold_us).then_some(last.yaw_rad);
        }
        let after = self.readings.partition_point(|r| r.t_us <= t_us);
        if after == 0 {
            return None;
        }
        let (a, b) = (self.readings[after - 1], self.readings[after]);
        (b.t_us - a.t_us <= max_gap_us).then(|| between(a, b, t_us))
    }

    /// The newest yaw rate: the IMU's own, else the slope of the last two readings.
    pub fn last_rate_rad_s(&self) -> Option<f64> {
        let n = self.readings.len();
        let last = self.readings.back()?;
        if let Some(rate) = last.rate_rad_s {
            return Some(rate);
        }
        if n < 2 {
            return None;
        }
        let prev = self.readings[n - 2];
        Some((last.yaw_rad - prev.yaw_rad) / ((last.t_us - prev.t_us) as f64 * 1e-6))
    }

    /// The yaw rate to report at `t_us`, if the gyro is alive then.
    pub fn rate_at(&self, t_us: u64) -> Option<f64> {
        self.yaw_at(t_us)?;
        self.last_rate_rad_s()
    }
}

/// The yaw at `t_us` on the straight line between readings `a` and `b` (`a.t_us <= t_us < b.t_us`).
fn between(a: Reading, b: Reading, t_us: u64) -> f64 {
    let f = (t_us - a.t_us) as f64 / (b.t_us - a.t_us) as f64;
    a.yaw_rad + (b.yaw_rad - a.yaw_rad) * f
}

#[cfg(test)]
mod tests {
    use super::*;
    use phil_wire::Stamp;

    fn imu(t_us: u64, yaw_rad: f64, rate: Option<f64>) -> ImuSample {
        let mut s = ImuSample {
            stamp: Stamp::coproc(t_us),
            valid: imu_valid::YAW,
            yaw_rad,
            ..Default::default()
        };
        if let Some(r) = rate {
            s.valid |= imu_valid::RATE;
            s.rate_rad_s[2] = r;
        }
        s
    }

    #[test]
    fn interpolates_extrapolates_and_times_out() {
        let mut g = GyroHistory::new(8, 50_000, 500_000);
        assert_eq!(g.yaw_at(0), None);
        g.push(&imu(1_000_000, 0.0, None)).unwrap();
        g.push(&imu(1_020_000, 0.2, None)).unwrap();
        assert!((g.yaw_at(1_010_000).unwrap() - 0.1).abs() < 1e-12);
        assert_eq!(g.yaw_at(900_000), Some(0.0));
        // Slope 10 rad/s, extrapolated 10 ms and up to 50 ms; silent for longer: absent.
        assert!((g.yaw_at(1_030_000).unwrap() - 0.3).abs() < 1e-12);
        assert!((g.yaw_at(1_070_000).unwrap() - 0.7).abs() < 1e-12);
        assert_eq!(g.yaw_at(1_070_001), None);
        assert_eq!(g.yaw_at(1_600_000), None);
        assert_eq!(
            g.push(&imu(1_020_000, 5.0, None)),
            Err(PushRejected::OutOfOrder)
        );
    }

    #[test]
    fn prefers_reported_rate_and_keeps_capacity() {
        let mut g = GyroHistory::new(2, 50_000, 500_000);
        for i in 0..5u64 {
            g.push(&imu(i * 10_000, i as f64, Some(-1.0))).unwrap();
        }
        assert_eq!(g.readings.len(), 2);
        assert_eq!(g.last_rate_rad_s(), Some(-1.0));
        assert!((g.yaw_at(50_000).unwrap() - 3.99).abs() < 1e-12);
        let mut no_yaw = imu(100_000, 0.0, None);
        no_yaw.valid = imu_valid::RATE;
        assert_eq!(g.push(&no_yaw), Err(PushRejected::NoYaw));
    }

    #[test]
    fn covered_reads_interpolate_and_hold_but_never_guess() {
        let mut g = GyroHistory::new(8, 50_000, 500_000);
        assert_eq!(g.yaw_covered(0, 50_000, 20_000), None);
        g.push(&imu(1000, 0.0, Some(3.0))).unwrap();
        g.push(&imu(11_000, 1.0, Some(3.0))).unwrap();
        // Between readings: the same line yaw_at draws.
        assert_eq!(g.yaw_covered(6000, 50_000, 20_000), g.yaw_at(6000));
        assert!((g.yaw_covered(6000, 50_000, 20_000).unwrap() - 0.5).abs() < 1e-12);
        // Past the newest: held (not extrapolated with the 3 rad/s), and only so long.
        assert_eq!(g.yaw_covered(25_000, 50_000, 20_000), Some(1.0));
        assert_eq!(g.yaw_covered(31_001, 50_000, 20_000), None);
        // Before the oldest, and across a gap longer than allowed: unknown.
        assert_eq!(g.yaw_covered(500, 50_000, 20_000), None);
        g.push(&imu(200_000, 2.0, None)).unwrap();
        assert_eq!(g.yaw_covered(100_000, 50_000, 20_000), None);
        assert!(g.yaw_covered(100_000, 200_000, 20_000).is_some());
    }
}
