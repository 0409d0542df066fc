//! A phil-eval-v1 trial directory as a [`MapProblem`]: wheels, the navX heading, the camera
//! mounts from meta.json, and `tags.csv`'s single-tag poses turned into corner observations.
//!
//! `tags.csv` has poses, not corners, so each row is a [`Measurement::TagPose`]: range, bearing
//! and orientation, each with its own noise, which the solver learns per camera. Reprojecting
//! the poses into pseudo-corners was tried and is wrong for these data: corner noise makes the
//! bearing sharp and the range loose, while these poses (computed with a calibration that does
//! not match the video) have good ranges (±1.5 % for the PS3 Eye against the truth) and poor
//! bearings (±1.4°); weighting them as corners made a map 10 cm off instead of 3.

use std::path::Path;

use anyhow::{Result, bail};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use phil_camera_model::model::{CameraModel, Distortion};
use phil_eval::dataset::Trial;

use super::odometry::Pose2;
use super::problem::{
    HeadingSample, MapCamera, MapProblem, Measurement, Observation, PoseSigma, WheelSample,
};

/// Noise of a `tags.csv` pose before the solver learns each camera's own: generic single-tag
/// numbers for a 640×480 webcam (range 2 %, bearing 0.5°, orientation 5°), not fitted.
pub const POSE_SIGMA: PoseSigma = PoseSigma {
    range_rel: 0.02,
    bearing_rad: 0.0087,
    rotation_rad: 0.087,
};

/// `R_aruco_wpi`: columns = the WPILib tag axes in ArUco marker coordinates (datasets/README.md).
pub fn aruco_from_wpilib() -> Matrix3<f64> {
    Matrix3::new(0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0)
}

/// A loaded trial and the problem made of it.
pub struct TrialProblem {
    pub trial: Trial,
    pub problem: MapProblem,
    /// tags.csv rows that could not be turned into corners (behind the camera, non-finite).
    pub skipped_rows: usize,
}

/// Loads `dir` and builds the problem.
pub fn load(dir: &Path) -> Result<TrialProblem> {
    let trial = Trial::load(dir)?;
    from_trial(trial)
}

/// The problem of an already loaded trial.
pub fn from_trial(trial: Trial) -> Result<TrialProblem> {
    let Some(tag_size_m) = trial.meta.tag_size_m else {
        bail!(
            "{}: meta.json has no tag size (`tags.size_m`): the trial has no tag data",
            trial.dir.display()
        );
    };
    if trial.tags.is_empty() {
        bail!("{}: no tags.csv rows: nothing to map", trial.dir.display());
    }
    let wheels = trial
        .wheels
        .iter()
        .map(|w| WheelSample {
            t_s: w.t_s,
            left_m: w.left_m,
            right_m: w.right_m,
        })
        .collect();
    // The navX's fused yaw where the trial has it, else its integrated z rate in robot axes.
    let mut heading: Vec<HeadingSample> = trial
        .imu
        .iter()
        .filter_map(|r| {
            r.yaw_rad.map(|y| HeadingSample {
                t_s: r.t_s,
                yaw_rad: y,
            })
        })
        .collect();
    if heading.len() < 2 {
        heading.clear();
        let mut yaw = 0.0;
        let mut prev: Option<f64> = None;
        for r in &trial.imu {
            let Some(g) = r.gyro_rad_s else { continue };
            let rate = (trial.meta.r_robot_imu * Vector3::from(g)).z;
            if let Some(t0) = prev {
                yaw += rate * (r.t_s - t0);
            }
            prev = Some(r.t_s);
            heading.push(HeadingSample {
                t_s: r.t_s,
                yaw_rad: yaw,
            });
        }
    }
    let cameras: Vec<MapCamera> = trial
        .meta
        .cameras
        .iter()
        .map(|c| MapCamera {
            id: c.id,
            name: c.name.clone(),
            robot_from_optical: Isometry3::from_parts(
                Translation3::from(c.t_robot_optical_m),
                UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
                    c.r_robot_optical,
                )),
            ),
            // The poses' own pinhole: the principal point cancels, the focal length sets the
            // pixel scale of the noise.
            model: CameraModel {
                width_px: 640,
                height_px: 480,
                fx_px: c.fx_px,
                fy_px: c.fy_px,
                cx_px: 319.5,
                cy_px: 239.5,
                distortion: Distortion::default(),
            },
        })
        .collect();
    let m = aruco_from_wpilib();
    let mut observations = Vec::with_capacity(trial.tags.len());
    let mut skipped_rows = 0;
    for row in &trial.tags {
        let Some(ci) = cameras.iter().position(|c| c.id == row.camera) else {
            skipped_rows += 1;
            continue;
        };
        let r_cam_wpi = Rotation3::new(Vector3::from(row.r_cam_tag)).into_inner() * m;
        let t = Vector3::from(row.t_cam_tag_m);
        if !(t.z > 1e-3 && r_cam_wpi.iter().all(|v| v.is_finite())) {
            skipped_rows += 1;
            continue;
        }
        observations.push(Observation {
            t_s: row.t_s,
            camera: ci,
            tag_id: row.id,
            measurement: Measurement::TagPose {
                optical_from_tag: Isometry3::from_parts(
                    Translation3::from(t),
                    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
                        r_cam_wpi,
                    )),
                ),
                sigma: POSE_SIGMA,
            },
        });
    }
    let problem = MapProblem {
        wheels,
        track: Vec::new(),
        heading,
        track_width_m: trial.meta.track_width_m,
        cameras,
        observations,
        tag_size_m,
        tag_family: "ARUCO_MIP_16h3".into(),
    };
    Ok(TrialProblem {
        trial,
        problem,
        skipped_rows,
    })
}

/// phil-eval's own start convention: the true pose at the first wheel row inside the truth
/// span (the only use of the truth).
pub fn start_pose(trial: &Trial) -> Result<(f64, Pose2)> {
    let yaw = phil_eval::convert::unwrap(trial.truth.iter().map(|r| r.yaw_rad));
    for w in &trial.wheels {
        if let Some(p) = phil_eval::convert::truth_at(&trial.truth, &yaw, w.t_s) {
            return Ok((w.t_s, p));
        }
    }
    bail!(
        "{}: no wheel row inside the truth time span",
        trial.dir.display()
    )
}
