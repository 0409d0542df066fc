//! `--export-inputs`: the converted, time-aligned inputs as JSON, so a peer estimator (e.g.
//! WPILib's, `peers/wpilib_estimator.py`) sees exactly what phil saw.

use std::path::Path;

use anyhow::{Context, Result};
use serde_json::json;

use super::Report;
use super::baseline::{imu_yaw_table, interp};

pub fn write(report: &Report, path: &Path) -> Result<()> {
    let trial = &report.trial;
    let inputs = &report.inputs;
    let yaw = imu_yaw_table(trial);
    let mut odometry = Vec::new();
    let mut truth = Vec::new();
    for (k, (t, _)) in report.estimate.iter().enumerate() {
        // `estimate` holds exactly the wheel rows scored (start row on, inside the truth span).
        let row = trial.wheels[inputs.start_row..]
            .iter()
            .find(|r| r.t_s == *t)
            .copied();
        let Some(row) = row else { continue };
        let g = yaw.as_ref().and_then(|(ts, ys)| interp(ts, ys, row.t_s));
        odometry.push(
            json!({"t": row.t_s, "left_m": row.left_m, "right_m": row.right_m, "gyro_yaw_rad": g}),
        );
        truth.push(json!(report.truth_path[k]));
    }
    let vision: Vec<_> = inputs
        .vision
        .iter()
        .map(|v| {
            json!({
                "t": inputs.t_s(v.fix.stamp.t_us),
                "camera": v.camera_meta_id,
                "tag": v.tag_id,
                "x": v.fix.pose.x_m, "y": v.fix.pose.y_m, "yaw": v.fix.pose.yaw_rad,
                "cov": v.fix.covariance,
            })
        })
        .collect();
    let sp = &inputs.set_pose;
    let doc = json!({
        "format": "phil-eval-inputs-v1",
        "trial": trial.meta.name,
        "track_width_m": trial.meta.track_width_m,
        "start": {"t": inputs.t0_s, "x": sp.pose.x_m, "y": sp.pose.y_m, "yaw": sp.pose.yaw_rad},
        "odometry": odometry,
        "vision": vision,
        "truth": truth,
        "note": "odometry rows = wheels.csv rows scored by phil-eval (first row inside the truth span on); gyro_yaw_rad = IMU yaw unwrapped and linearly interpolated to the row (null without yaw); vision = one pose fix per tag detection (t = exposure, trial time base) with its 3x3 row-major covariance of (x, y, yaw); truth = interpolated truth at the odometry rows",
    });
    let text = serde_json::to_string(&doc)?;
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}
