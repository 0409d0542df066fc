//! A phil recording (`.wpilog`, see `phil-recording`) as a [`MapProblem`].
//!
//! - **Odometry:** the recorded drive and IMU samples through phil's own dead reckoning
//!   (`phil_fusion::DeadReckoning`, with the recording's `[drive]` geometry), so any drivetrain
//!   maps: swerve, mecanum, differential. It gives a [`TrackSample`] path.
//! - **Cameras:** the recorded `[[camera]]` config: each camera's lens and mount.
//! - **Observations:** every recorded frame's tag corners (`/phil/camera/detections`), in the
//!   raw image, as the camera process detected them. A camera with `field = "none"` (a space
//!   without a map) lists every tag it sees.
//! - **Gauge:** the robot's first `SetPose` (robot code tells phil where it starts) is the
//!   default start pose; without one, the first drive sample is the origin.
//!
//! Every time is the co-processor clock, in seconds.

use std::path::Path;

use anyhow::{Context, Result, bail};
use phil_eval::recording::{RecordedCamera, recorded_cameras, recorded_filter};
use phil_fusion::{DeadReckoning, Estimator};
use phil_recording::{Data, Recording};

use super::odometry::Pose2;
use super::problem::{MapCamera, MapProblem, Measurement, Observation, TrackSample};

/// Corner noise assumed for a recorded detection before the solver learns each camera's own
/// from its residuals (px, 1σ): a sub-pixel-refined AprilTag corner.
pub const RECORDED_CORNER_SIGMA_PX: f64 = 1.0;

/// A recording and the problem made of it.
pub struct RecordingProblem {
    pub problem: MapProblem,
    pub cameras: Vec<RecordedCamera>,
    /// The first `SetPose`: the time of the first odometry sample it applies to, and the field
    /// pose; the default gauge.
    pub start: Option<(f64, Pose2)>,
    /// The simulator's truth, when the recording has it (the demo): for scoring only.
    pub truth: Vec<(f64, Pose2)>,
    /// Frames with at least one tag.
    pub frames_with_tags: usize,
}

/// Reads a recording and builds the problem.
pub fn load(path: &Path) -> Result<RecordingProblem> {
    let rec = Recording::open(path).with_context(|| format!("reading {}", path.display()))?;
    if rec.truncated_bytes > 0 {
        eprintln!(
            "phil-map: note: {} ends in {} bytes that are not a whole record (the recorder was \
             killed); read up to there",
            path.display(),
            rec.truncated_bytes
        );
    }
    from_recording(&rec)
}

/// The problem of an already read recording.
pub fn from_recording(rec: &Recording) -> Result<RecordingProblem> {
    let filter = recorded_filter(rec)?;
    let cameras = recorded_cameras(rec)?;
    if cameras.is_empty() {
        bail!("the recording's config has no [[camera]]: there is nothing to map");
    }
    let mut dead_reckoning = DeadReckoning::new(filter.dead_reckoning_params());
    let mut track = Vec::new();
    let mut start = None;
    let mut truth = Vec::new();
    let mut observations = Vec::new();
    let mut frames_with_tags = 0;
    let s = |t_us: u64| t_us as f64 * 1e-6;
    for r in &rec.records {
        match &r.data {
            Data::Imu(m) => dead_reckoning.on_imu(m),
            Data::Drive(m) => {
                if let Some(p) = dead_reckoning.on_drive(m) {
                    track.push(TrackSample {
                        t_s: s(m.stamp.t_us),
                        pose: [p.pose.x_m, p.pose.y_m, p.pose.yaw_rad],
                    });
                }
            }
            // Only the gauge: fed to the dead reckoning, a later reset would be a jump in the
            // odometry.
            Data::SetPose(m) if start.is_none() => {
                start = Some((s(m.stamp.t_us), [m.pose.x_m, m.pose.y_m, m.pose.yaw_rad]));
            }
            Data::Truth(p) => {
                truth.push((s(p.stamp.t_us), [p.pose.x_m, p.pose.y_m, p.pose.yaw_rad]))
            }
            Data::Detections(d) => {
                let camera = d.camera_id as usize;
                if camera >= cameras.len() {
                    continue;
                }
                let n = (d.count as usize).min(d.ids.len());
                frames_with_tags += usize::from(n > 0);
                for i in 0..n {
                    observations.push(Observation {
                        t_s: s(d.stamp.t_us),
                        camera,
                        tag_id: d.ids[i] as u32,
                        measurement: Measurement::Corners {
                            corners_px: d.corners_px[i],
                            sigma_px: RECORDED_CORNER_SIGMA_PX,
                        },
                    });
                }
            }
            _ => {}
        }
    }
    // Records are in arrival order; the streams must be in time order.
    track.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    if track.len() < 2 {
        bail!(
            "the recording has {} drive samples with a pose: the robot's odometry is missing",
            track.len()
        );
    }
    // A reset applies to the next drive sample (the order phil's filters use), so the robot is
    // at the SetPose pose at the first odometry sample from its time on.
    let start = start.and_then(|(t_s, pose): (f64, Pose2)| {
        let i = track.partition_point(|s| s.t_s < t_s);
        track.get(i).map(|s| (s.t_s, pose))
    });
    if observations.is_empty() {
        bail!("the recording has no tag detections: no camera saw a tag");
    }
    let tag_size_m = cameras[0].tag_size_m;
    if cameras.iter().any(|c| c.tag_size_m != tag_size_m) {
        bail!("the recorded cameras use different tag sizes; phil-map assumes one");
    }
    let problem = MapProblem {
        wheels: Vec::new(),
        track,
        heading: Vec::new(),
        track_width_m: filter.drive.track_width_m,
        cameras: cameras
            .iter()
            .enumerate()
            .map(|(i, c)| MapCamera {
                id: i as u32,
                name: c.name.clone(),
                robot_from_optical: c.mount.robot_from_optical(),
                model: c.model,
            })
            .collect(),
        observations,
        tag_size_m,
        tag_family: "36h11".into(),
    };
    Ok(RecordingProblem {
        problem,
        cameras,
        start,
        truth,
        frames_with_tags,
    })
}
