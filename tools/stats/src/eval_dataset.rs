//! A phil-eval-v1 directory (`tags.csv`) as a [`FrameLog`].
//!
//! **Accepted pose fix** (for tags.csv data): a detection whose single-tag robot pose
//! (`T_field_tag · T_tag_cam · T_cam_robot`, as phil-eval computes it) is plausible for a
//! robot on the floor of this field — the robot origin within [`Gate::max_height_m`] of the
//! floor, the robot tilted by at most [`Gate::max_tilt_deg`], and its position within
//! [`Gate::field_margin_m`] of the tags' bounding box. The gate uses no ground truth (a live
//! robot has none); the truth only grades it ([`GateSummary`]). A frame with at least one
//! accepted detection is an accepted fix. Detections of tags not in field.json, or of cameras
//! not in meta.json, are never accepted.

use std::path::Path;

use anyhow::Result;
use nalgebra::Vector3;
use phil_eval::convert::{truth_at, unwrap};
use phil_eval::dataset::Trial;
use phil_eval::geometry::{robot_pose, rodrigues};

use crate::{Frame, FrameLog};

/// The plausibility gate of an accepted fix.
#[derive(Clone, Copy, Debug)]
pub struct Gate {
    pub max_height_m: f64,
    pub max_tilt_deg: f64,
    pub field_margin_m: f64,
}

impl Default for Gate {
    fn default() -> Self {
        Self {
            max_height_m: 0.15,
            max_tilt_deg: 15.0,
            field_margin_m: 0.5,
        }
    }
}

/// How the gate sorted the detections, graded against the truth where there is one.
#[derive(Clone, Debug, Default)]
pub struct GateSummary {
    pub detections: usize,
    pub accepted: usize,
    /// Tag not in field.json or camera not in meta.json.
    pub unmapped: usize,
    pub rejected_height: usize,
    pub rejected_tilt: usize,
    pub rejected_outside: usize,
    /// Median position error against the truth of accepted / rejected detections, m.
    pub accepted_median_error_m: Option<f64>,
    pub rejected_median_error_m: Option<f64>,
}

/// Loads a trial directory and builds its frame log.
pub fn load(dir: &Path, gate: &Gate) -> Result<(FrameLog, GateSummary)> {
    let trial = Trial::load(dir)?;
    Ok(frames(&trial, gate))
}

/// The frames of a loaded trial: one per (camera, capture time) with detections; the span is
/// the truth's (the match).
pub fn frames(trial: &Trial, gate: &Gate) -> (FrameLog, GateSummary) {
    let mut summary = GateSummary::default();
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for t in trial.field.values() {
        for k in 0..2 {
            lo[k] = lo[k].min(t.t_field_m[k] - gate.field_margin_m);
            hi[k] = hi[k].max(t.t_field_m[k] + gate.field_margin_m);
        }
    }
    let yaw_u = unwrap(trial.truth.iter().map(|r| r.yaw_rad));
    let (mut err_ok, mut err_bad) = (Vec::new(), Vec::new());
    let mut frames: Vec<Frame> = Vec::new();
    for row in &trial.tags {
        summary.detections += 1;
        let (tag, cam) = (
            trial.field.get(&row.id),
            trial.meta.cameras.iter().find(|c| c.id == row.camera),
        );
        let accepted = match (tag, cam) {
            (Some(tag), Some(cam)) => {
                let r = rodrigues(&row.r_cam_tag);
                let (pose, z) = robot_pose(tag, cam, &r, &Vector3::from(row.t_cam_tag_m));
                // The robot's up axis in the field: R_field_robot · e_z.
                let r_field_robot =
                    tag.r_field_marker * r.transpose() * cam.r_robot_optical.transpose();
                let tilt_deg = r_field_robot[(2, 2)].clamp(-1.0, 1.0).acos().to_degrees();
                let ok = if !(pose.iter().all(|v| v.is_finite()) && z.abs() <= gate.max_height_m) {
                    summary.rejected_height += 1;
                    false
                } else if tilt_deg > gate.max_tilt_deg {
                    summary.rejected_tilt += 1;
                    false
                } else if !(lo[0]..=hi[0]).contains(&pose[0]) || !(lo[1]..=hi[1]).contains(&pose[1])
                {
                    summary.rejected_outside += 1;
                    false
                } else {
                    summary.accepted += 1;
                    true
                };
                if let Some(t) = truth_at(&trial.truth, &yaw_u, row.t_s) {
                    let e = (pose[0] - t[0]).hypot(pose[1] - t[1]);
                    if e.is_finite() {
                        if ok { &mut err_ok } else { &mut err_bad }.push(e);
                    }
                }
                ok
            }
            _ => {
                summary.unmapped += 1;
                false
            }
        };
        match frames
            .iter_mut()
            .rev()
            .take(8)
            .find(|f| f.t_s == row.t_s && f.camera == row.camera)
        {
            Some(f) => {
                f.tags.push(row.id);
                if accepted {
                    f.accepted.push(row.id);
                }
            }
            None => frames.push(Frame {
                t_s: row.t_s,
                camera: row.camera,
                tags: vec![row.id],
                accepted: if accepted { vec![row.id] } else { vec![] },
            }),
        }
    }
    let median = |v: &mut Vec<f64>| phil_tools_common::stats::percentile(v, 50.0);
    summary.accepted_median_error_m = median(&mut err_ok);
    summary.rejected_median_error_m = median(&mut err_bad);
    let start_s = trial
        .imu
        .iter()
        .map(|r| r.t_s)
        .chain(trial.wheels.iter().map(|r| r.t_s))
        .chain(trial.tags.iter().map(|r| r.t_s))
        .chain(trial.truth.iter().map(|r| r.t_s))
        .fold(f64::INFINITY, f64::min);
    let span_s = match (trial.truth.first(), trial.truth.last()) {
        (Some(a), Some(b)) => (a.t_s, b.t_s),
        _ => (start_s, frames.last().map(|f| f.t_s).unwrap_or(start_s)),
    };
    (
        FrameLog {
            frames,
            start_s: if start_s.is_finite() { start_s } else { 0.0 },
            span_s,
        },
        summary,
    )
}
