//! Paired replays: one recording, its camera frames solved again against each of two tag maps
//! ([`MapRefix`], the cameras' half of [`phil_eval::recording::replay_refixed`]), and each
//! replay scored against the recorded truth ([`Paired`]).
//!
//! Two live drives never see the same frames at the same instants, so their errors differ by
//! more than a few millimetres of map error (run to run, one map alone scatters ±30 %). Replayed
//! from one recording, both maps get the same corners, the same wheel and gyro samples and the
//! same timing: only the map differs. Each camera's recorded detections go through the same
//! [`Pipeline::solve_accepted`] and gyro heading ([`GyroHeading`]) the camera process runs,
//! fed with the replay's own IMU samples and fused poses.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{Context, Result};
use phil_coproc::camera::pipeline::Pipeline;
use phil_coproc::camera::yaw::GyroHeading;
use phil_coproc::config::Config;
use phil_eval::recording::Refix;
use phil_recording::{Data, Recording};
use phil_tools_common::stats::rms;
use phil_wire::{ImuSample, Pose2d, PoseEstimate, TagDetections, VisionFix};

/// One recorded camera, solving against the other map.
struct Camera {
    pipeline: Pipeline,
    heading: GyroHeading,
    use_gyro: bool,
}

/// A recording's frames, re-solved against the layout `field` (a built-in name or a file).
pub struct MapRefix {
    cameras: Vec<Camera>,
    /// Each frame's recorded detections, by (camera ID, exposure time on the co-processor
    /// clock): what a recorded fix was solved from.
    frames: HashMap<(u8, u64), Box<TagDetections>>,
    /// Recorded fixes with no recorded frame (the recorder lost it): dropped.
    pub frames_missing: usize,
    /// Frames the other map gave no fix for (its tags, or a check, rejected them): dropped.
    pub rejected: usize,
    /// Fixes equal to the recorded one in every bit (the same map gives all of them but for
    /// the gyro heading's history).
    pub identical: usize,
    /// The largest position change from a recorded fix to its re-solved one, m.
    pub max_change_m: f64,
}

impl MapRefix {
    /// The recorded cameras (the recorded config's `[[camera]]` tables), localizing on `field`.
    pub fn new(rec: &Recording, field: &str) -> Result<Self> {
        let text = rec
            .config()
            .context("the recording holds no config (/phil/config)")?;
        let mut config: Config = toml::from_str(text)
            .map_err(|e| anyhow::anyhow!("recorded config: {}", e.message()))?;
        let mut cameras = Vec::with_capacity(config.camera.len());
        for (i, cam) in config.camera.iter_mut().enumerate() {
            cam.field = field.to_string();
            let loaded = cam.load(i).with_context(|| format!("camera[{i}]"))?;
            cameras.push(Camera {
                pipeline: cam.pipeline(i, &loaded)?,
                heading: GyroHeading::for_camera(&cam.pose),
                use_gyro: cam.pose.use_gyro,
            });
        }
        let frames = rec
            .records
            .iter()
            .filter_map(|r| match &r.data {
                Data::Detections(d) => Some(((d.camera_id, d.stamp.t_us), d.clone())),
                _ => None,
            })
            .collect();
        Ok(Self {
            cameras,
            frames,
            frames_missing: 0,
            rejected: 0,
            identical: 0,
            max_change_m: 0.0,
        })
    }
}

impl Refix for MapRefix {
    fn imu(&mut self, s: &ImuSample) {
        for c in &mut self.cameras {
            c.heading.imu.push(s);
        }
    }

    fn pose(&mut self, p: &PoseEstimate) {
        for c in &mut self.cameras {
            c.heading.on_fused_pose(p);
        }
    }

    fn fix(&mut self, recorded: &VisionFix) -> Option<VisionFix> {
        let Some(frame) = self.frames.get(&(recorded.camera_id, recorded.stamp.t_us)) else {
            self.frames_missing += 1;
            return None;
        };
        let camera = self.cameras.get_mut(recorded.camera_id as usize)?;
        let accepted = Pipeline::detections_of(frame);
        let heading = camera.use_gyro.then_some(&mut camera.heading);
        match camera
            .pipeline
            .solve_accepted(frame.stamp, &accepted, heading)
            .1
        {
            Ok(fix) => {
                self.identical += (fix.vision == *recorded) as usize;
                let (a, b) = (fix.vision.pose, recorded.pose);
                self.max_change_m = self.max_change_m.max((a.x_m - b.x_m).hypot(a.y_m - b.y_m));
                Some(fix.vision)
            }
            Err(_) => {
                self.rejected += 1;
                None
            }
        }
    }
}

/// One map's replay of the match recording.
#[derive(Clone, Debug, Default)]
pub struct Replayed {
    /// Position errors against the recorded truth, one pose per [`SCORE_PERIOD_US`], m.
    pub pos_err_m: Vec<f64>,
    /// Fixes fed, and those dropped (the map gave none, or the frame was not recorded).
    pub fixes: usize,
    pub dropped: usize,
    /// Fixes bit-identical to the live ones.
    pub identical: usize,
}

impl Replayed {
    pub fn rmse_m(&self) -> f64 {
        rms(&self.pos_err_m).unwrap_or(f64::NAN)
    }
}

/// The paired comparison: the same recording, its frames solved against each map.
#[derive(Clone, Debug, Default)]
pub struct Paired {
    pub built: Replayed,
    pub truth: Replayed,
}

impl Paired {
    /// Replays `recording` once per map.
    pub fn replay(recording: &Path, built_map: &Path, true_map: &Path) -> Result<Self> {
        let rec = Recording::open(recording)?;
        let filter = phil_eval::recording::recorded_filter(&rec)?;
        let truth = recorded_truth(&rec);
        let one = |map: &Path| -> Result<Replayed> {
            let mut refix = MapRefix::new(&rec, &map.display().to_string())?;
            let r = phil_eval::recording::replay_refixed(&rec, &filter, &mut refix)?;
            Ok(Replayed {
                pos_err_m: score(&r.poses, &truth),
                fixes: r.refixed,
                dropped: r.refix_dropped,
                identical: refix.identical,
            })
        };
        Ok(Self {
            built: one(built_map)?,
            truth: one(true_map)?,
        })
    }

    /// The recording's live poses, scored as the replays are (fixes: none counted).
    pub fn live(recording: &Path) -> Result<Replayed> {
        let rec = Recording::open(recording)?;
        let poses: Vec<_> = rec
            .records
            .iter()
            .filter_map(|r| match &r.data {
                Data::Pose(p) => Some(*p),
                _ => None,
            })
            .collect();
        Ok(Replayed {
            pos_err_m: score(&poses, &recorded_truth(&rec)),
            ..Replayed::default()
        })
    }

    /// The built map's RMSE over the true map's, on the same recording.
    pub fn rmse_ratio(&self) -> f64 {
        self.built.rmse_m() / self.truth.rmse_m()
    }
}

/// The simulator's truth in a recording, by stamp (co-processor clock).
pub fn recorded_truth(rec: &Recording) -> Vec<(u64, Pose2d)> {
    let mut truth: Vec<(u64, Pose2d)> = rec
        .records
        .iter()
        .filter_map(|r| match &r.data {
            Data::Truth(p) => Some((p.stamp.t_us, p.pose)),
            _ => None,
        })
        .collect();
    truth.sort_by_key(|t| t.0);
    truth
}

/// How often a pose is scored: one per robot loop of the demo (10 ms).
pub const SCORE_PERIOD_US: u64 = 10_000;

/// Position errors against the truth at the pose's stamp, m: the newest pose of each
/// [`SCORE_PERIOD_US`] of stamps, so every stretch of the match counts alike (a robot loop
/// catching up after a stall feeds a burst of samples microseconds apart, and each of their
/// poses would otherwise weigh as much as a whole loop of driving). Poses the truth does not
/// cover are left out.
pub fn score(poses: &[PoseEstimate], truth: &[(u64, Pose2d)]) -> Vec<f64> {
    let mut sorted: Vec<&PoseEstimate> = poses.iter().collect();
    sorted.sort_by_key(|p| p.stamp.t_us);
    let newest_of_each_period = sorted.iter().enumerate().filter(|(i, p)| {
        sorted
            .get(i + 1)
            .is_none_or(|next| next.stamp.t_us / SCORE_PERIOD_US != p.stamp.t_us / SCORE_PERIOD_US)
    });
    newest_of_each_period
        .filter_map(|(_, p)| {
            let t = truth_at(truth, p.stamp.t_us)?;
            Some((p.pose.x_m - t.x_m).hypot(p.pose.y_m - t.y_m))
        })
        .collect()
}

/// The truth at `t_us`, interpolated between the recorded truths around it (at most 50 ms
/// apart: the simulator publishes one every robot loop).
pub fn truth_at(truth: &[(u64, Pose2d)], t_us: u64) -> Option<Pose2d> {
    let i = truth.partition_point(|(t, _)| *t < t_us);
    let (t1, p1) = *truth.get(i)?;
    if t1 == t_us {
        return Some(p1);
    }
    let (t0, p0) = *truth.get(i.checked_sub(1)?)?;
    if t1 - t0 > 50_000 {
        return None;
    }
    let f = (t_us - t0) as f64 / (t1 - t0) as f64;
    let yaw = p0.yaw_rad + f * phil_fusion::angle::wrap(p1.yaw_rad - p0.yaw_rad);
    Some(Pose2d::new(
        p0.x_m + f * (p1.x_m - p0.x_m),
        p0.y_m + f * (p1.y_m - p0.y_m),
        yaw,
    ))
}
