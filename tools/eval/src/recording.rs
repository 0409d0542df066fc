//! Replaying a service recording (`.wpilog`, `phil-recording`) through the filter exactly as the
//! live fusion process ran it: the recorded config's `[drive]`/`[fusion]`/`[ekf]` sections, and
//! fusion's own feed (`/phil/fusion/feed`) round by round — each run's start and resume, each new
//! client session, each batch's inputs through `phil_fusion::Feeder`. The replayed poses are
//! compared with the recorded live ones, bit for bit.

use std::collections::HashMap;

use anyhow::{Context, Result, bail};
use phil_fusion::settings::{EstimatorKind, FilterSections};
use phil_fusion::{DeadReckoning, EkfEstimator, Estimator, Feeder, Input};
use phil_recording::{Data, Recording};
use phil_wire::{FeedEvent, ImuSample, PoseEstimate, VisionFix};

/// The filter fields of a pose (not the publisher's send time), as bits: what "bit for bit" means.
pub fn pose_bits(p: &PoseEstimate) -> [u64; 19] {
    let mut v = [0u64; 19];
    v[0] = p.stamp.t_us;
    v[1] = p.pose.x_m.to_bits();
    v[2] = p.pose.y_m.to_bits();
    v[3] = p.pose.yaw_rad.to_bits();
    v[4] = p.vx_mps.to_bits();
    v[5] = p.vy_mps.to_bits();
    v[6] = p.omega_rad_s.to_bits();
    v[7] = p.flags as u64;
    v[8] = ((p.fusion_epoch as u64) << 32) | p.seq as u64;
    for (k, c) in p.covariance.iter().enumerate() {
        v[10 + k] = c.to_bits();
    }
    v
}

/// What a replay did.
#[derive(Clone, Debug, Default)]
pub struct Replay {
    /// The poses of the runs replayed exactly (from their start), with the live process's `seq`
    /// and `fusion_epoch`, in order.
    pub poses: Vec<PoseEstimate>,
    /// Fusion runs replayed exactly, from their start.
    pub runs: usize,
    /// Runs the recording holds from their middle on (robot code started the recording): replayed
    /// from the live pose of their first whole batch (`Estimator::on_resume`, then that batch as
    /// the wheels' baseline), so only approximately: the filter's state beyond the pose (biases,
    /// scales, history) is not in the recording.
    pub approximate_runs: usize,
    /// The approximate runs' poses.
    pub approximate_poses: Vec<PoseEstimate>,
    /// Of those, how many have a live pose at the same stamp, and the largest position
    /// difference to it, m.
    pub approximate_compared: usize,
    pub approximate_max_diff_m: f64,
    /// Runs that lost feed events part-way (the recorder fell behind): not replayed past the loss.
    pub broken_runs: usize,
    /// Feed events not replayed (before an approximate run's first whole batch, after a loss).
    pub skipped_events: u64,
    /// Exactly replayed poses that have a recorded live pose (same run and seq).
    pub compared: usize,
    /// Of those, how many differ in any bit of the filter's fields.
    pub differing: usize,
    /// The first difference: (replayed, live).
    pub first_difference: Option<(PoseEstimate, PoseEstimate)>,
    /// Recorded live poses.
    pub live_poses: usize,
    /// With a [`Refix`]: recorded fixes it replaced, and those it dropped.
    pub refixed: usize,
    pub refix_dropped: usize,
}

/// A replay's stand-in for the cameras ([`replay_refixed`]): it sees what a camera process
/// sees (the IMU samples and the fused poses, in the order fusion had them) and makes its own
/// fix of each recorded one, e.g. by solving the same frame's recorded corners against another
/// tag map. Both maps' replays then share every input but the map: a paired comparison.
pub trait Refix {
    /// Each IMU sample fusion was fed.
    fn imu(&mut self, _s: &ImuSample) {}
    /// Each pose the replay produced.
    fn pose(&mut self, _p: &PoseEstimate) {}
    /// What to feed in place of `recorded`; `None` drops it.
    fn fix(&mut self, recorded: &VisionFix) -> Option<VisionFix>;
}

impl Replay {
    pub fn text(&self) -> String {
        let mut s = format!(
            "replayed {} fusion run(s), {} poses; {} of {} recorded live poses compared: {}\n",
            self.runs,
            self.poses.len(),
            self.compared,
            self.live_poses,
            if self.differing == 0 {
                "all bit-identical".to_string()
            } else {
                format!("{} DIFFER", self.differing)
            }
        );
        if self.approximate_runs > 0 {
            s += &format!(
                "approximately replayed {} run(s) recorded from their middle (from the first \
                 recorded pose; record from launch for an exact replay): {} poses, {} compared \
                 with the live ones, largest position difference {:.4} m\n",
                self.approximate_runs,
                self.approximate_poses.len(),
                self.approximate_compared,
                self.approximate_max_diff_m
            );
        }
        if self.broken_runs > 0 || self.skipped_events > 0 {
            s += &format!(
                "{} run(s) lost feed events part-way (not replayed past the loss); {} feed \
                 events not replayed\n",
                self.broken_runs, self.skipped_events
            );
        }
        if let Some((r, l)) = &self.first_difference {
            s += &format!("first difference: replayed {r:?}\n            live {l:?}\n");
        }
        s
    }
}

/// The filter sections of the recorded config.
pub fn recorded_filter(rec: &Recording) -> Result<FilterSections> {
    let text = rec
        .config()
        .context("the recording holds no config (/phil/config)")?;
    let sections: FilterSections =
        toml::from_str(text).map_err(|e| anyhow::anyhow!("recorded config: {}", e.message()))?;
    sections
        .validate()
        .map_err(|e| anyhow::anyhow!("recorded config: {e}"))?;
    Ok(sections)
}

fn estimator(f: &FilterSections) -> Result<Box<dyn Estimator>> {
    Ok(match f.fusion.estimator {
        EstimatorKind::Ekf => Box::new(
            EkfEstimator::new(f.effective_ekf()).map_err(|e| anyhow::anyhow!("[ekf]: {e}"))?,
        ),
        EstimatorKind::DeadReckoning => Box::new(DeadReckoning::new(f.dead_reckoning_params())),
    })
}

struct Run {
    epoch: u32,
    next_seq: u64,
    estimator: Box<dyn Estimator>,
    feeder: Feeder,
    pose_seq: u32,
    /// Recorded from its start.
    exact: bool,
    /// An approximate run before its first whole batch and seed pose.
    waiting: bool,
}

/// Replays `rec` with the filter settings `filter` (normally [`recorded_filter`]).
pub fn replay(rec: &Recording, filter: &FilterSections) -> Result<Replay> {
    replay_with(rec, filter, None)
}

/// [`replay`] with every recorded fix passed through `refix` (its poses then differ from the
/// live ones wherever its fixes do).
pub fn replay_refixed(
    rec: &Recording,
    filter: &FilterSections,
    refix: &mut dyn Refix,
) -> Result<Replay> {
    replay_with(rec, filter, Some(refix))
}

fn replay_with(
    rec: &Recording,
    filter: &FilterSections,
    mut refix: Option<&mut dyn Refix>,
) -> Result<Replay> {
    let mut out = Replay::default();
    let mut run: Option<Run> = None;
    // Runs that lost events: the rest of their events are skipped.
    let mut broken: Vec<u32> = Vec::new();
    // The live poses by run and stamp: an approximate run's seed, and what it is compared with.
    let live_by_stamp: HashMap<(u32, u64), PoseEstimate> = rec
        .records
        .iter()
        .filter_map(|r| match &r.data {
            Data::Pose(p) => Some(((p.fusion_epoch, p.stamp.t_us), *p)),
            _ => None,
        })
        .collect();
    let mut batch_drive_us: Option<u64> = None;
    // Fixes the refix dropped from the batch being assembled.
    let mut dropped_in_batch = 0u32;
    for r in &rec.records {
        let Data::Feed(f) = &r.data else { continue };
        if broken.contains(&f.fusion_epoch) {
            out.skipped_events += 1;
            continue;
        }
        if run.as_ref().is_none_or(|run| run.epoch != f.fusion_epoch) {
            let exact = f.seq == 0 && f.event == FeedEvent::Start;
            if exact {
                out.runs += 1;
            } else {
                out.approximate_runs += 1;
            }
            run = Some(Run {
                epoch: f.fusion_epoch,
                next_seq: f.seq,
                estimator: estimator(filter)?,
                feeder: Feeder::new(),
                pose_seq: 0,
                exact,
                waiting: !exact,
            });
        }
        let Some(run_ref) = run.as_mut() else {
            continue;
        };
        if f.seq != run_ref.next_seq {
            // Lost feed events: from here on this run cannot be replayed.
            broken.push(f.fusion_epoch);
            out.broken_runs += 1;
            out.skipped_events += 1;
            run = None;
            continue;
        }
        run_ref.next_seq += 1;
        let run = run_ref;
        // What the cameras would have seen, and their fix in place of the recorded one.
        let event = match (f.event, refix.as_deref_mut()) {
            (FeedEvent::Imu(s), Some(rf)) => {
                rf.imu(&s);
                f.event
            }
            (FeedEvent::Vision(v), Some(rf)) => match rf.fix(&v) {
                Some(fix) => {
                    out.refixed += 1;
                    FeedEvent::Vision(fix)
                }
                None => {
                    out.refix_dropped += 1;
                    dropped_in_batch += 1;
                    continue;
                }
            },
            (e, _) => e,
        };
        if run.waiting {
            // Start at a whole batch: resume from the live pose it made, then feed it (its
            // drive sample is the wheels' baseline), its poses not counted.
            out.skipped_events += 1;
            match event {
                FeedEvent::Imu(s) => run.feeder.push(Input::Imu(s)),
                FeedEvent::SetPose(s) => run.feeder.push(Input::SetPose(s)),
                FeedEvent::Vision(s) => run.feeder.push(Input::Vision(s)),
                FeedEvent::Drive(s) => {
                    run.feeder.push(Input::Drive(s));
                    batch_drive_us = batch_drive_us.max(Some(s.stamp.t_us));
                }
                FeedEvent::EndBatch { inputs } => {
                    let whole = run.feeder.len() + dropped_in_batch as usize == inputs as usize;
                    dropped_in_batch = 0;
                    let seed = batch_drive_us
                        .and_then(|t| live_by_stamp.get(&(run.epoch, t)))
                        .filter(|_| whole);
                    if let Some(p) = seed {
                        run.estimator.on_resume(p);
                        run.pose_seq = p.seq.wrapping_add(1);
                        run.waiting = false;
                        run.feeder.feed(run.estimator.as_mut(), |_, _| {});
                    } else {
                        run.feeder = Feeder::new();
                    }
                    batch_drive_us = None;
                }
                _ => {}
            }
            continue;
        }
        match event {
            FeedEvent::Start => {}
            FeedEvent::Resume(p) => run.estimator.on_resume(&p),
            FeedEvent::NewSession { .. } => run.estimator.on_new_session(),
            FeedEvent::Imu(s) => run.feeder.push(Input::Imu(s)),
            FeedEvent::SetPose(s) => run.feeder.push(Input::SetPose(s)),
            FeedEvent::Vision(s) => run.feeder.push(Input::Vision(s)),
            FeedEvent::Drive(s) => run.feeder.push(Input::Drive(s)),
            FeedEvent::EndBatch { inputs } => {
                let held = run.feeder.len() + dropped_in_batch as usize;
                dropped_in_batch = 0;
                if held != inputs as usize {
                    bail!(
                        "fusion run {:08x}: a batch of {inputs} inputs holds {held} in the recording",
                        run.epoch,
                    );
                }
                let poses = match run.exact {
                    true => &mut out.poses,
                    false => &mut out.approximate_poses,
                };
                let (epoch, seq) = (run.epoch, &mut run.pose_seq);
                let mut rf = refix.as_deref_mut();
                run.feeder.feed(run.estimator.as_mut(), |_, mut p| {
                    p.seq = *seq;
                    p.fusion_epoch = epoch;
                    *seq = seq.wrapping_add(1);
                    if let Some(rf) = rf.as_deref_mut() {
                        rf.pose(&p);
                    }
                    poses.push(p);
                });
            }
        }
    }
    let live: HashMap<(u32, u32), PoseEstimate> = rec
        .records
        .iter()
        .filter_map(|r| match &r.data {
            Data::Pose(p) => Some(((p.fusion_epoch, p.seq), *p)),
            _ => None,
        })
        .collect();
    out.live_poses = live.len();
    for p in &out.poses {
        if let Some(l) = live.get(&(p.fusion_epoch, p.seq)) {
            out.compared += 1;
            if pose_bits(p) != pose_bits(l) {
                out.differing += 1;
                if out.first_difference.is_none() {
                    out.first_difference = Some((*p, *l));
                }
            }
        }
    }
    // Approximate runs: by stamp (their seq numbering is the live one only if no pose was lost).
    for p in &out.approximate_poses {
        if let Some(l) = live_by_stamp.get(&(p.fusion_epoch, p.stamp.t_us)) {
            out.approximate_compared += 1;
            let d = (p.pose.x_m - l.pose.x_m).hypot(p.pose.y_m - l.pose.y_m);
            out.approximate_max_diff_m = out.approximate_max_diff_m.max(d);
        }
    }
    Ok(out)
}

/// What [`export`] wrote.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Exported {
    pub imu_rows: usize,
    pub wheel_rows: usize,
    pub truth_rows: usize,
    /// tags.csv rows (0: no cameras, no tags.csv or field.json).
    pub tag_rows: usize,
}

fn wrap(a: f64) -> f64 {
    let w = phil_fusion::angle::wrap(a);
    // (−π, π], as phil-eval-v1 says.
    if w <= -std::f64::consts::PI {
        w + 2.0 * std::f64::consts::PI
    } else {
        w
    }
}

fn opt(v: Option<f64>) -> String {
    v.map(|v| format!("{v}")).unwrap_or_default()
}

/// Writes `rec` as a phil-eval-v1 trial directory `dir` named `name`: `meta.json`, `imu.csv`,
/// `wheels.csv` (differential drive) and `truth.csv` when the recording has the simulator's
/// truth (`/phil/sim/truth`, e.g. from the demo). The time base is the recording's co-processor
/// clock, t = 0 at the first truth sample (else the first sample); IMU axes are the robot's (the
/// client sends robot-frame readings). With recorded cameras, also `tags.csv` and `field.json`
/// (see `camera_export`).
pub fn export(rec: &Recording, dir: &std::path::Path, name: &str) -> Result<Exported> {
    use phil_wire::{DriveReading, imu_valid};
    let filter = recorded_filter(rec)?;
    let imu: Vec<_> = rec
        .records
        .iter()
        .filter_map(|r| match &r.data {
            Data::Imu(s) => Some(*s),
            _ => None,
        })
        .collect();
    let mut wheels = Vec::new();
    for r in &rec.records {
        if let Data::Drive(d) = &r.data {
            match d.reading {
                DriveReading::Differential {
                    left_m, right_m, ..
                } => wheels.push((d.stamp.t_us, left_m, right_m)),
                _ => bail!(
                    "only differential drive recordings can be exported (phil-eval-v1 is \
                     differential); this one has {:?}",
                    d.reading
                ),
            }
        }
    }
    let truth: Vec<_> = rec
        .records
        .iter()
        .filter_map(|r| match &r.data {
            Data::Truth(p) => Some(*p),
            _ => None,
        })
        .collect();
    if wheels.len() < 2 {
        bail!("the recording has {} drive samples, need 2", wheels.len());
    }
    let t0 = truth
        .first()
        .map(|p| p.stamp.t_us)
        .or(imu
            .iter()
            .map(|s| s.stamp.t_us)
            .chain(wheels.iter().map(|w| w.0))
            .min())
        .unwrap_or(0);
    let t = |us: u64| (us as i64 - t0 as i64) as f64 * 1e-6;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let write = |file: &str, text: String| {
        let p = dir.join(file);
        std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))
    };

    let mut s = String::from("t,yaw,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z\n");
    let mut imu_sorted = imu.clone();
    imu_sorted.sort_by_key(|s| s.stamp.t_us);
    for i in &imu_sorted {
        let rate = i.has(imu_valid::RATE).then_some(i.rate_rad_s);
        let accel = i.has(imu_valid::ACCEL).then_some(i.accel_m_s2);
        s += &format!(
            "{:.6},{},{},{},{},{},{},{}\n",
            t(i.stamp.t_us),
            opt(i.has(imu_valid::YAW).then(|| wrap(i.yaw_rad))),
            opt(rate.map(|r| r[0])),
            opt(rate.map(|r| r[1])),
            opt(rate.map(|r| r[2])),
            opt(accel.map(|a| a[0])),
            opt(accel.map(|a| a[1])),
            opt(accel.map(|a| a[2])),
        );
    }
    write("imu.csv", s)?;

    wheels.sort_by_key(|w| w.0);
    let (l0, r0) = (wheels[0].1, wheels[0].2);
    let mut s = String::from("t,left,right\n");
    for (us, l, r) in &wheels {
        s += &format!("{:.6},{},{}\n", t(*us), l - l0, r - r0);
    }
    write("wheels.csv", s)?;

    if !truth.is_empty() {
        let mut s = String::from("t,x,y,yaw\n");
        for p in &truth {
            s += &format!(
                "{:.6},{},{},{}\n",
                t(p.stamp.t_us),
                p.pose.x_m,
                p.pose.y_m,
                wrap(p.pose.yaw_rad)
            );
        }
        write("truth.csv", s)?;
    }
    let cameras = camera_export(rec)?;
    if let Some(c) = &cameras {
        let mut rows = c.rows.clone();
        rows.sort_by_key(|r| r.0);
        let mut s = String::from("t,camera,id,tx,ty,tz,rx,ry,rz\n");
        for (us, cam, id, v) in &rows {
            s += &format!(
                "{:.6},{cam},{id},{},{},{},{},{},{}\n",
                t(*us),
                v[0],
                v[1],
                v[2],
                v[3],
                v[4],
                v[5]
            );
        }
        write("tags.csv", s)?;
        write("field.json", serde_json::to_string_pretty(&c.field_json)?)?;
    }
    let duration_s = truth
        .last()
        .map(|p| t(p.stamp.t_us))
        .unwrap_or_else(|| t(wheels[wheels.len() - 1].0));
    let has_gyro = imu.iter().any(|s| s.has(imu_valid::RATE));
    let span_s = imu_sorted
        .last()
        .zip(imu_sorted.first())
        .map(|(a, b)| (a.stamp.t_us - b.stamp.t_us) as f64 * 1e-6)
        .unwrap_or(0.0);
    let rate_hz = if span_s > 0.0 {
        ((imu.len() - 1) as f64 / span_s).round()
    } else {
        0.0
    };
    let meta = serde_json::json!({
        "format": "phil-eval-v1",
        "source": format!("phil recording ({})", rec.extra_header),
        "trial": {"name": name, "source_dir": null, "date": null},
        "robot": {
            "name": "phil client",
            "drive": "differential",
            "track_width_m": filter.drive.track_width_m,
            "wheel_notes": "wheel distances as the robot sent them, less their first value",
        },
        "imu": {
            "name": "phil client IMU",
            "rate_hz": rate_hz,
            "has_gyro": has_gyro,
            "axes": "robot frame: +x forward, +y left, +z up",
        },
        "cameras": cameras.as_ref().map(|c| c.meta_cameras.clone()).unwrap_or_default(),
        "tags": cameras.as_ref().map(|c| serde_json::json!({"family": "tag36h11", "size_m": c.tag_size_m})),
        "duration_s": duration_s,
        "notes": [
            "exported by phil-eval --export from a phil-coproc recording (.wpilog)",
            "time base: the co-processor clock, t = 0 at the first truth sample (or the first sample without truth)",
            if truth.is_empty() { "no truth.csv: the recording holds no /phil/sim/truth" }
            else { "truth.csv: the simulator's true pose (/phil/sim/truth)" },
            if cameras.is_some() {
                "tags.csv: each solved camera frame's tags, posed in the camera's optical frame from \
                 the frame's solved camera pose and field.json (the recorded layout), so rows of one \
                 frame agree with its multi-tag fix"
            } else {
                "no cameras recorded: no tags.csv"
            },
        ],
    });
    write("meta.json", serde_json::to_string_pretty(&meta)?)?;
    Ok(Exported {
        imu_rows: imu.len(),
        wheel_rows: wheels.len(),
        truth_rows: truth.len(),
        tag_rows: cameras.map_or(0, |c| c.rows.len()),
    })
}

/// The camera part of an export: `tags.csv` (one row per tag of each solved frame: the tag's
/// pose in the camera's optical frame, from the frame's solved camera pose and the field layout,
/// in phil-eval-v1's marker-frame convention), `field.json` and the `meta.json` cameras, from the
/// recorded `[[camera]]` config (mount; intrinsics of an ideal `synthetic.hfov_deg` lens, or
/// the calibration file when it is readable here). `None` when the recording has no cameras.
struct CameraExport {
    meta_cameras: Vec<serde_json::Value>,
    tag_size_m: f64,
    field_json: serde_json::Value,
    rows: Vec<(u64, u32, u16, [f64; 6])>,
}

/// One `[[camera]]` of a recording's config, as the camera process ran it.
#[derive(Clone, Debug)]
pub struct RecordedCamera {
    pub name: String,
    /// The calibration file's model when it is readable here, else an ideal lens of the
    /// recorded `synthetic.hfov_deg` (see `model_from_file`).
    pub model: phil_camera_model::model::CameraModel,
    pub model_from_file: bool,
    pub mount: phil_camera_model::geometry::Mount,
    pub tag_size_m: f64,
    /// The `field` it localized on: a built-in name, a layout path, or `"none"` (mapping).
    pub field: String,
}

/// The cameras of the recorded config, in camera-ID order (empty without cameras or config).
pub fn recorded_cameras(rec: &Recording) -> Result<Vec<RecordedCamera>> {
    use phil_camera_model::geometry::Mount;
    use phil_camera_model::model::CameraModel;
    let Some(text) = rec.config() else {
        return Ok(Vec::new());
    };
    let table: toml::Table =
        toml::from_str(text).map_err(|e| anyhow::anyhow!("recorded config: {}", e.message()))?;
    let Some(cams) = table.get("camera").and_then(|c| c.as_array()) else {
        return Ok(Vec::new());
    };
    let f64s = |v: Option<&toml::Value>| -> Option<Vec<f64>> {
        v?.as_array()?
            .iter()
            .map(|x| x.as_float().or(x.as_integer().map(|i| i as f64)))
            .collect()
    };
    let num =
        |v: Option<&toml::Value>| v.and_then(|x| x.as_float().or(x.as_integer().map(|i| i as f64)));
    let mut out = Vec::with_capacity(cams.len());
    for (i, c) in cams.iter().enumerate() {
        let (w, h) = (
            num(c.get("width_px")).unwrap_or(640.0),
            num(c.get("height_px")).unwrap_or(480.0),
        );
        let calib = c.get("calibration").and_then(|v| v.as_str()).unwrap_or("");
        let from_file = (!calib.is_empty())
            .then(|| {
                phil_camera_model::calib::load(calib)
                    .and_then(|m| m.scaled_to(w as u32, h as u32))
                    .ok()
            })
            .flatten();
        let hfov = num(c.get("synthetic").and_then(|s| s.get("hfov_deg"))).unwrap_or(70.0);
        let t = f64s(c.get("mount_translation_m")).unwrap_or(vec![0.0, 0.0, 0.5]);
        let r = f64s(c.get("mount_rotation_rad")).unwrap_or(vec![0.0; 3]);
        if t.len() != 3 || r.len() != 3 {
            bail!("recorded camera[{i}]: mount_translation_m / mount_rotation_rad need 3 numbers");
        }
        out.push(RecordedCamera {
            name: c
                .get("name")
                .and_then(|n| n.as_str())
                .map_or_else(|| format!("camera{i}"), str::to_string),
            model_from_file: from_file.is_some(),
            model: from_file
                .unwrap_or_else(|| CameraModel::ideal(w as u32, h as u32, hfov.to_radians())),
            mount: Mount::new([t[0], t[1], t[2]], [r[0], r[1], r[2]]),
            tag_size_m: num(c.get("tag_size_m")).unwrap_or(0.1651),
            field: c
                .get("field")
                .and_then(|f| f.as_str())
                .unwrap_or("2026-welded")
                .to_string(),
        });
    }
    Ok(out)
}

fn camera_export(rec: &Recording) -> Result<Option<CameraExport>> {
    use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
    use phil_camera_model::field::FieldLayout;
    use phil_camera_model::geometry::camera_from_optical;
    let cams = recorded_cameras(rec)?;
    if cams.is_empty() {
        return Ok(None);
    }
    let mut meta_cameras = Vec::new();
    // `None`: a camera that mapped (no layout): its frames give no tag poses.
    let mut layouts: Vec<Option<FieldLayout>> = Vec::new();
    let mut tag_size_m = 0.0;
    for (i, c) in cams.iter().enumerate() {
        let layout = if c.field == "none" {
            None
        } else {
            Some(
                FieldLayout::resolve(&c.field)
                    .with_context(|| format!("camera[{i}]: the field layout {:?}", c.field))?,
            )
        };
        layouts.push(layout);
        tag_size_m = c.tag_size_m;
        let m = &c.model;
        let k = m.distortion;
        let t = c.mount.robot_from_optical().translation.vector;
        let ro = c.mount.robot_from_optical().rotation.to_rotation_matrix();
        let r = ro.matrix();
        meta_cameras.push(serde_json::json!({
            "id": i + 1,
            "name": c.name,
            "width": m.width_px, "height": m.height_px,
            "fx": m.fx_px, "fy": m.fy_px, "cx": m.cx_px, "cy": m.cy_px,
            "distortion": [k.k1, k.k2, k.p1, k.p2, k.k3],
            "robot_to_camera": {
                "x": t.x, "y": t.y, "z": t.z,
                "R_robot_optical": [[r[(0, 0)], r[(0, 1)], r[(0, 2)]],
                                    [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
                                    [r[(2, 0)], r[(2, 1)], r[(2, 2)]]],
            },
            "notes": [if c.model_from_file { "intrinsics from the recorded calibration file" }
                      else { "intrinsics of an ideal lens of the recorded synthetic.hfov_deg" }],
        }));
    }
    // Marker frame (x right, y up, z out of the face, seen from the front) in the WPILib tag
    // frame (x out of the face, y right, z up): phil-eval-v1's `M`ᵀ.
    let wpi_from_marker = UnitQuaternion::from_matrix(&nalgebra::Matrix3::new(
        0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0,
    ));
    let mut rows = Vec::new();
    for r in &rec.records {
        let Data::Detections(d) = &r.data else {
            continue;
        };
        let Some(Some(layout)) = layouts.get(d.camera_id as usize) else {
            continue;
        };
        if !d.has_fix {
            continue;
        }
        let [qw, qx, qy, qz] = d.camera_quaternion;
        let p = d.camera_position_m;
        let field_from_camera = Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            UnitQuaternion::from_quaternion(Quaternion::new(qw, qx, qy, qz)),
        );
        let field_from_optical = field_from_camera
            * Isometry3::from_parts(Translation3::identity(), camera_from_optical());
        for &id in &d.ids[..(d.count as usize).min(d.ids.len())] {
            let Some(tag) = layout.tag(id) else { continue };
            let optical_from_marker = field_from_optical.inverse()
                * tag.field_from_tag
                * Isometry3::from_parts(Translation3::identity(), wpi_from_marker);
            let t = optical_from_marker.translation.vector;
            let rv = optical_from_marker.rotation.scaled_axis();
            rows.push((
                d.stamp.t_us,
                d.camera_id as u32 + 1,
                id,
                [t.x, t.y, t.z, rv.x, rv.y, rv.z],
            ));
        }
    }
    let Some(layout) = layouts.iter().flatten().next() else {
        // Every camera mapped: there is no layout to write, nor tag poses.
        return Ok(None);
    };
    Ok(Some(CameraExport {
        meta_cameras,
        tag_size_m,
        field_json: layout.to_json(),
        rows,
    }))
}
