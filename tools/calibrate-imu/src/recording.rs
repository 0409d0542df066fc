//! A phil recording (`.wpilog`) as calibration samples: the robot's IMU samples as the service
//! received them (`/phil/imu`, robot axes, co-processor clock), so the calibration is fitted in
//! robot axes and its `robot_from_sensor` stays the identity.

use std::path::Path;

use anyhow::{Context, Result, bail};
use phil_fusion::imu_calibration::STANDARD_GRAVITY_M_S2;
use phil_recording::{Data, Recording};

use crate::Sample;

/// The recording's IMU samples with both accelerometer and gyro rate, in time order.
pub struct RecordedImu {
    pub samples: Vec<Sample>,
    /// Samples without an accelerometer or a rate reading, or not finite: skipped.
    pub skipped: usize,
    /// The samples' median rate, Hz.
    pub rate_hz: f64,
}

pub fn read(path: &Path) -> Result<RecordedImu> {
    let rec = Recording::open(path).with_context(|| format!("reading {}", path.display()))?;
    let mut samples = Vec::new();
    let mut skipped = 0;
    for r in &rec.records {
        if let Data::Imu(s) = &r.data {
            match Sample::from_imu(s, STANDARD_GRAVITY_M_S2) {
                Some(s) => samples.push(s),
                None => skipped += 1,
            }
        }
    }
    samples.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    if samples.len() < 100 {
        bail!(
            "{}: {} IMU samples with accelerometer and gyro rate ({} without): too few to \
             calibrate",
            path.display(),
            samples.len(),
            skipped
        );
    }
    let mut dt: Vec<f64> = samples
        .windows(2)
        .map(|w| w[1].t_s - w[0].t_s)
        .filter(|d| *d > 0.0)
        .collect();
    let rate_hz = phil_tools_common::stats::percentile(&mut dt, 50.0).map_or(f64::NAN, |d| 1.0 / d);
    Ok(RecordedImu {
        samples,
        skipped,
        rate_hz,
    })
}
