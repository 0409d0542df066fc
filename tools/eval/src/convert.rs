//! A trial's rows → the messages the live system receives (what a robot, its IMU and a camera
//! pipeline would send), on one microsecond clock.

use nalgebra::Vector3;
use phil_wire::{
    Clock, DriveReading, DriveSample, ImuSample, Pose2d, SetPose, Stamp, VisionFix, imu_valid,
};

use super::dataset::Trial;
use super::geometry::{VisionNoise, detection_fix};

/// A camera fix with where it came from.
#[derive(Clone, Copy, Debug)]
pub struct FixInfo {
    pub fix: VisionFix,
    /// `id` in meta.json.
    pub camera_meta_id: u32,
    pub tag_id: u32,
    pub range_m: f64,
}

/// All inputs of one run.
#[derive(Clone, Debug)]
pub struct Inputs {
    pub imu: Vec<ImuSample>,
    pub drive: Vec<DriveSample>,
    pub vision: Vec<FixInfo>,
    pub set_pose: SetPose,
    /// Trial-time of the start (first wheel row inside the truth span).
    pub t0_s: f64,
    /// Index of that wheel row.
    pub start_row: usize,
    /// `t_us = (t_s + offset_s) · 1e6` (stamps must be non-negative).
    pub offset_s: f64,
    /// Tag rows skipped: id not in field.json, or no field.json / tag size.
    pub tags_unmapped: usize,
    /// Camera index (VisionFix::camera_id) → meta.json id and name.
    pub cameras: Vec<(u32, String)>,
}

impl Inputs {
    pub fn t_us(&self, t_s: f64) -> u64 {
        ((t_s + self.offset_s) * 1e6).round().max(0.0) as u64
    }
    pub fn t_s(&self, t_us: u64) -> f64 {
        t_us as f64 * 1e-6 - self.offset_s
    }
}

/// Linear interpolation of the truth at `t_s` (yaw unwrapped first). `None` outside the span.
pub fn truth_at(
    truth: &[super::dataset::TruthRow],
    unwrapped_yaw: &[f64],
    t_s: f64,
) -> Option<[f64; 3]> {
    let first = truth.first()?;
    let last = truth.last()?;
    if t_s < first.t_s || t_s > last.t_s {
        return None;
    }
    let i = truth
        .partition_point(|r| r.t_s <= t_s)
        .clamp(1, truth.len() - 1);
    let (a, b) = (&truth[i - 1], &truth[i]);
    let span = b.t_s - a.t_s;
    let u = if span > 0.0 {
        (t_s - a.t_s) / span
    } else {
        0.0
    };
    Some([
        a.x_m + u * (b.x_m - a.x_m),
        a.y_m + u * (b.y_m - a.y_m),
        unwrapped_yaw[i - 1] + u * (unwrapped_yaw[i] - unwrapped_yaw[i - 1]),
    ])
}

pub fn unwrap(angles: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::new();
    for a in angles {
        match out.last() {
            None => out.push(a),
            Some(&prev) => out.push(prev + phil_fusion::angle::wrap(a - prev)),
        }
    }
    out
}

pub fn convert(trial: &Trial, noise: &VisionNoise) -> anyhow::Result<Inputs> {
    let min_t = trial
        .imu
        .iter()
        .map(|r| r.t_s)
        .chain(trial.wheels.iter().map(|r| r.t_s))
        .chain(trial.tags.iter().map(|r| r.t_s))
        .chain(trial.truth.iter().map(|r| r.t_s))
        .fold(f64::INFINITY, f64::min);
    let offset_s = 1.0 + (-min_t).max(0.0);
    let stamp = |t: f64| Stamp {
        t_us: ((t + offset_s) * 1e6).round() as u64,
        clock: Clock::Coproc,
    };
    let imu = imu_samples(trial, &stamp);
    let drive = drive_samples(trial, &stamp);
    let (start_row, t0_s, set_pose) = start_pose(trial, &stamp)?;
    let cameras: Vec<(u32, String)> = trial
        .meta
        .cameras
        .iter()
        .map(|c| (c.id, c.name.clone()))
        .collect();
    let (vision, tags_unmapped) = camera_fixes(trial, noise, &stamp)?;
    Ok(Inputs {
        imu,
        drive,
        vision,
        set_pose,
        t0_s,
        start_row,
        offset_s,
        tags_unmapped,
        cameras,
    })
}

/// IMU rows as samples: sensor axes → robot axes; yaw made continuous.
fn imu_samples(trial: &Trial, stamp: &impl Fn(f64) -> Stamp) -> Vec<ImuSample> {
    let r = trial.meta.r_robot_imu;
    let mut imu = Vec::with_capacity(trial.imu.len());
    let mut yaw_prev: Option<(f64, f64)> = None; // (raw, continuous)
    for row in &trial.imu {
        let mut s = ImuSample {
            stamp: stamp(row.t_s),
            ..Default::default()
        };
        if let Some(y) = row.yaw_rad {
            let cont = match yaw_prev {
                None => y,
                Some((raw, c)) => c + phil_fusion::angle::wrap(y - raw),
            };
            yaw_prev = Some((y, cont));
            s.yaw_rad = cont;
            s.valid |= imu_valid::YAW;
        }
        if let Some(g) = row.gyro_rad_s
            && trial.meta.imu_has_gyro
        {
            let v = r * Vector3::from(g);
            s.rate_rad_s = [v[0], v[1], v[2]];
            s.valid |= imu_valid::RATE;
        }
        if let Some(a) = row.accel_m_s2 {
            let v = r * Vector3::from(a);
            s.accel_m_s2 = [v[0], v[1], v[2]];
            s.valid |= imu_valid::ACCEL;
        }
        if s.valid != 0 {
            imu.push(s);
        }
    }
    imu
}

/// Wheel rows as differential drive samples: integrated distances; speeds as a robot would
/// compute them (a causal difference over two rows).
fn drive_samples(trial: &Trial, stamp: &impl Fn(f64) -> Stamp) -> Vec<DriveSample> {
    let w = &trial.wheels;
    let mut drive = Vec::with_capacity(w.len());
    for (k, row) in w.iter().enumerate() {
        let j = k.saturating_sub(2);
        let dt = row.t_s - w[j].t_s;
        let (lv, rv) = if dt > 0.0 {
            (
                (row.left_m - w[j].left_m) / dt,
                (row.right_m - w[j].right_m) / dt,
            )
        } else {
            (0.0, 0.0)
        };
        drive.push(DriveSample {
            stamp: stamp(row.t_s),
            reading: DriveReading::Differential {
                left_m: row.left_m,
                right_m: row.right_m,
                left_mps: lv,
                right_mps: rv,
            },
        });
    }
    drive
}

/// The start: the first wheel row inside the truth span, its time, and the truth there as a
/// SetPose (the only use of the truth as input).
fn start_pose(
    trial: &Trial,
    stamp: &impl Fn(f64) -> Stamp,
) -> anyhow::Result<(usize, f64, SetPose)> {
    let w = &trial.wheels;
    let yaw_u = unwrap(trial.truth.iter().map(|r| r.yaw_rad));
    let start_row = w
        .iter()
        .position(|r| truth_at(&trial.truth, &yaw_u, r.t_s).is_some())
        .ok_or_else(|| {
            anyhow::anyhow!(
                "{}: no wheels.csv row lies inside the truth.csv time span",
                trial.dir.display()
            )
        })?;
    let t0_s = w[start_row].t_s;
    let p0 = truth_at(&trial.truth, &yaw_u, t0_s).unwrap_or([0.0; 3]);
    let set_pose = SetPose {
        stamp: stamp(t0_s),
        pose: Pose2d::new(p0[0], p0[1], phil_fusion::angle::wrap(p0[2])),
    };
    Ok((start_row, t0_s, set_pose))
}

/// One camera fix per tag detection whose tag and camera are known, and how many were not.
fn camera_fixes(
    trial: &Trial,
    noise: &VisionNoise,
    stamp: &impl Fn(f64) -> Stamp,
) -> anyhow::Result<(Vec<FixInfo>, usize)> {
    let mut vision = Vec::new();
    let mut tags_unmapped = 0;
    for row in &trial.tags {
        let (Some(tag), Some(size)) = (trial.field.get(&row.id), trial.meta.tag_size_m) else {
            tags_unmapped += 1;
            continue;
        };
        let Some(cam_idx) = trial.meta.cameras.iter().position(|c| c.id == row.camera) else {
            tags_unmapped += 1;
            continue;
        };
        if cam_idx >= phil_fusion::ekf::vision::MAX_CAMERAS {
            anyhow::bail!(
                "{}: more than {} cameras are not supported",
                trial.dir.join("meta.json").display(),
                phil_fusion::ekf::vision::MAX_CAMERAS
            );
        }
        let cam = &trial.meta.cameras[cam_idx];
        let Some(f) = detection_fix(noise, tag, cam, size, &row.r_cam_tag, &row.t_cam_tag_m) else {
            tags_unmapped += 1;
            continue;
        };
        vision.push(FixInfo {
            fix: VisionFix {
                stamp: stamp(row.t_s),
                camera_id: cam_idx as u8,
                tags_used: 1,
                pose: Pose2d::new(f.pose[0], f.pose[1], f.pose[2]),
                covariance: f.cov,
                // The detections carry no reprojection errors, so no ambiguity ratio.
                ambiguity: 0.0,
            },
            camera_meta_id: row.camera,
            tag_id: row.id,
            range_m: f.range_m,
        });
    }
    Ok((vision, tags_unmapped))
}
