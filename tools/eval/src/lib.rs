//! `phil-eval`: runs the fusion filter on a recorded trial (format `phil-eval-v1`, see
//! `shared/datasets/README.md`) and scores it, and the README's dead-reckoning baseline,
//! against the motion-capture truth.
//!
//! The trial is turned into exactly the messages the live system receives ([`convert`]): IMU
//! samples in robot axes, differential drive samples, and one `VisionFix` per tag detection
//! (pose through field.json and the camera mount, covariance from a pixel-noise model), fed in
//! arrival order — camera fixes `vision_latency_ms` after their exposure, as a real pipeline
//! delivers them. The only use of the truth as input is the start pose (a SetPose at the first
//! wheel row inside the truth span), as for the baseline.

pub mod baseline;
pub mod convert;
pub mod dataset;
pub mod export;
pub mod geometry;
pub mod metrics;
pub mod plot;
pub mod recording;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use phil_fusion::EkfEstimator;
use phil_fusion::Input;
use phil_fusion::ekf::{EkfConfig, EkfCounters};
use phil_fusion::imu_calibration::ImuCalibration;
use serde_json::{Value, json};

use convert::{Inputs, truth_at, unwrap};
use dataset::Trial;
use geometry::VisionNoise;
use metrics::Errors;

/// How to run one evaluation.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    pub dir: PathBuf,
    pub ekf: EkfConfig,
    pub noise: VisionNoise,
    /// Camera fixes reach the filter this long after their exposure.
    pub vision_latency_ms: f64,
    /// Feed no camera fixes (wheels + IMU only).
    pub no_vision: bool,
    /// Use only these cameras (meta.json ids); `None` = all.
    pub cameras: Option<Vec<u32>>,
    /// Use this tag layout instead of the directory's field.json.
    pub field: Option<PathBuf>,
    /// Print progress on stderr.
    pub progress: bool,
    /// `[imu] calibration`: every IMU sample is corrected with it before it is fed, as the
    /// fusion process does.
    pub imu_calibration: Option<ImuCalibration>,
}

impl EvalOptions {
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self {
            dir: dir.into(),
            ekf: EkfConfig::default(),
            noise: VisionNoise::default(),
            vision_latency_ms: 50.0,
            no_vision: false,
            cameras: None,
            field: None,
            progress: false,
            imu_calibration: None,
        }
    }
}

/// Everything one run produced.
pub struct Report {
    pub trial: Trial,
    pub inputs: Inputs,
    pub filter: Errors,
    pub baseline: Errors,
    pub baseline_source: &'static str,
    pub counters: EkfCounters,
    /// Learned covariance scale per camera index.
    pub camera_scales: Vec<f64>,
    /// (t_s, pose) of the filter at every wheel row from the start on, inside the truth span.
    pub estimate: Vec<(f64, [f64; 3])>,
    pub baseline_path: Vec<[f64; 3]>,
    pub truth_path: Vec<[f64; 3]>,
    pub runtime_s: f64,
}

/// Loads, converts and runs one trial.
pub fn run(opts: &EvalOptions) -> Result<Report> {
    let started = Instant::now();
    let mut trial = Trial::load(&opts.dir)?;
    if let Some(f) = &opts.field {
        trial.replace_field(f)?;
    }
    let inputs = convert::convert(&trial, &opts.noise)?;
    let name = trial.meta.name.clone();
    if opts.progress {
        eprintln!(
            "phil-eval: {name}: {} IMU, {} wheel rows, {} camera fixes ({} tag rows unused){}",
            inputs.imu.len(),
            inputs.drive.len(),
            if opts.no_vision {
                0
            } else {
                inputs.vision.len()
            },
            trial.tags.len().saturating_sub(inputs.vision.len()),
            trial
                .warnings
                .iter()
                .map(|w| format!("; {w}"))
                .collect::<String>()
        );
    }

    let mut cfg = opts.ekf.clone();
    cfg.track_width_m = trial.meta.track_width_m;
    let mut ekf = EkfEstimator::new(cfg).map_err(|e| anyhow::anyhow!("filter config: {e}"))?;

    let events = arrival_order(&inputs, opts);
    let row_of: std::collections::HashMap<u64, usize> = inputs
        .drive
        .iter()
        .enumerate()
        .rev()
        .map(|(i, d)| (d.stamp.t_us, i))
        .collect();

    let yaw_u = unwrap(trial.truth.iter().map(|r| r.yaw_rad));
    let mut estimate = Vec::new();
    let total = inputs.drive.len().max(1);
    let (mut poses, mut last_pct) = (0usize, usize::MAX);
    // The live process's batching and order: the same function the replay tests check
    // against the live fusion process, bit for bit.
    phil_fusion::replay(&mut ekf, &events, |d, p| {
        poses += 1;
        if opts.progress {
            let pct = poses * 100 / total;
            if pct / 10 != last_pct / 10 {
                last_pct = pct;
                eprint!("\rphil-eval: {name}: filtering {pct:3}%");
                let _ = std::io::stderr().flush();
            }
        }
        let Some(&i) = row_of.get(&d.stamp.t_us) else {
            return;
        };
        let t = trial.wheels[i].t_s;
        if i >= inputs.start_row && truth_at(&trial.truth, &yaw_u, t).is_some() {
            estimate.push((t, [p.pose.x_m, p.pose.y_m, p.pose.yaw_rad]));
        }
    });
    if opts.progress {
        eprintln!(" ({:.2} s)", started.elapsed().as_secs_f64());
    }

    let truth_path: Vec<[f64; 3]> = estimate
        .iter()
        .map(|(t, _)| truth_at(&trial.truth, &yaw_u, *t).unwrap_or([0.0; 3]))
        .collect();
    let est_path: Vec<[f64; 3]> = estimate.iter().map(|e| e.1).collect();
    let filter = metrics::errors(&est_path, &truth_path);

    let (baseline, b_est, baseline_source) = baseline_at_wheel_rows(&trial, &inputs, &yaw_u);
    Ok(Report {
        counters: *ekf.ekf_counters(),
        camera_scales: ekf.ekf().camera_scales()[..inputs.cameras.len()].to_vec(),
        trial,
        inputs,
        filter,
        baseline,
        baseline_source,
        estimate,
        baseline_path: b_est,
        truth_path,
        runtime_s: started.elapsed().as_secs_f64(),
    })
}

/// Every input in arrival order: (arrival µs, input); camera fixes `vision_latency_ms` after
/// their exposure. What arrives at the same instant is one batch, which the live process's
/// feeder orders ([`phil_fusion::Feeder`]).
fn arrival_order(inputs: &Inputs, opts: &EvalOptions) -> Vec<(u64, Input)> {
    let latency_us = (opts.vision_latency_ms.max(0.0) * 1e3).round() as u64;
    let mut events: Vec<(u64, Input)> = Vec::new();
    events.push((inputs.set_pose.stamp.t_us, Input::SetPose(inputs.set_pose)));
    events.extend(
        inputs
            .drive
            .iter()
            .map(|d| (d.stamp.t_us, Input::Drive(*d))),
    );
    events.extend(inputs.imu.iter().map(|s| {
        let s = match &opts.imu_calibration {
            Some(cal) => cal.apply(s),
            None => *s,
        };
        (s.stamp.t_us, Input::Imu(s))
    }));
    if !opts.no_vision {
        events.extend(
            inputs
                .vision
                .iter()
                .filter(|v| {
                    opts.cameras
                        .as_ref()
                        .is_none_or(|c| c.contains(&v.camera_meta_id))
                })
                .map(|v| (v.fix.stamp.t_us + latency_us, Input::Vision(v.fix))),
        );
    }
    events.sort_by_key(|e| e.0);
    events
}

/// The dataset's dead-reckoning baseline ([`baseline`]) scored at the same wheel rows as the
/// filter: its errors, its path, and which heading source it used.
fn baseline_at_wheel_rows(
    trial: &Trial,
    inputs: &Inputs,
    yaw_u: &[f64],
) -> (Errors, Vec<[f64; 3]>, &'static str) {
    let start_pose = [inputs.set_pose.pose.x_m, inputs.set_pose.pose.y_m, {
        truth_at(&trial.truth, yaw_u, inputs.t0_s)
            .map(|p| p[2])
            .unwrap_or(0.0)
    }];
    let (dr, baseline_source) = baseline::dead_reckoning(trial, inputs.start_row, start_pose);
    let mut b_est = Vec::new();
    let mut b_truth = Vec::new();
    for (k, p) in dr.iter().enumerate() {
        let t = trial.wheels[inputs.start_row + k].t_s;
        if let Some(tr) = truth_at(&trial.truth, yaw_u, t) {
            b_est.push(*p);
            b_truth.push(tr);
        }
    }
    (metrics::errors(&b_est, &b_truth), b_est, baseline_source)
}

fn errors_json(e: &Errors) -> Value {
    json!({
        "position_rmse_m": round6(e.position_rmse_m),
        "position_max_m": round6(e.position_max_m),
        "final_error_m": round6(e.final_error_m),
        "heading_rmse_deg": round6(e.heading_rmse_deg),
        "samples": e.samples,
    })
}

fn round6(v: f64) -> f64 {
    (v * 1e6).round() / 1e6
}

impl Report {
    /// Rejected measurements per source; cameras are named by their meta.json id.
    pub fn rejected_json(&self) -> Value {
        let r = &self.counters.rejected;
        let mut m = serde_json::Map::new();
        m.insert("wheels".into(), json!(r.wheels));
        m.insert("gyro_rate".into(), json!(r.gyro_rate));
        m.insert("gyro_yaw".into(), json!(r.gyro_yaw));
        m.insert("zupt".into(), json!(r.zupt));
        for (idx, (id, _)) in self.inputs.cameras.iter().enumerate() {
            m.insert(format!("camera_{id}"), json!(r.vision[idx]));
        }
        Value::Object(m)
    }

    /// The `--json` object.
    pub fn json(&self) -> Value {
        let mut o = errors_json(&self.filter);
        let c = &self.counters;
        if let Value::Object(m) = &mut o {
            m.insert("trial".into(), json!(self.trial.meta.name));
            m.insert("baseline".into(), errors_json(&self.baseline));
            m.insert("baseline_source".into(), json!(self.baseline_source));
            m.insert("rejected".into(), self.rejected_json());
            let per_cam: Vec<Value> = self
                .inputs
                .cameras
                .iter()
                .enumerate()
                .map(|(idx, (id, name))| {
                    let n = self
                        .inputs
                        .vision
                        .iter()
                        .filter(|v| v.fix.camera_id as usize == idx)
                        .count();
                    json!({"id": id, "name": name, "fixes": n, "rejected": c.rejected.vision[idx], "covariance_scale": round6(self.camera_scales[idx])})
                })
                .collect();
            m.insert("cameras".into(), json!(per_cam));
            m.insert(
                "counters".into(),
                json!({
                    "imu_accepted": c.imu_accepted, "drive_accepted": c.drive_accepted,
                    "vision_accepted": c.vision_accepted, "too_old": c.too_old,
                    "too_old_vision": c.too_old_vision, "invalid": c.invalid,
                    "relocalizations": c.relocalizations, "slip_events": c.slip_events,
                    "zupts": c.zupts, "static_intervals": c.static_intervals,
                    "yaw_reinits": c.yaw_reinits, "drive_gaps": c.drive_gaps,
                    "rewinds": c.rewinds, "replayed": c.replayed,
                }),
            );
            m.insert("runtime_s".into(), json!(round6(self.runtime_s)));
        }
        o
    }

    /// `t,x,y,yaw,baseline_x,baseline_y,baseline_yaw,truth_x,truth_y,truth_yaw` at every scored
    /// wheel row.
    pub fn trajectory_csv(&self) -> String {
        let mut s = String::from(
            "t,x,y,yaw,baseline_x,baseline_y,baseline_yaw,truth_x,truth_y,truth_yaw\n",
        );
        for (k, (t, e)) in self.estimate.iter().enumerate() {
            let b = self.baseline_path.get(k).copied().unwrap_or([f64::NAN; 3]);
            let tr = self.truth_path[k];
            s += &format!(
                "{t:.6},{:.5},{:.5},{:.6},{:.5},{:.5},{:.6},{:.5},{:.5},{:.6}\n",
                e[0], e[1], e[2], b[0], b[1], b[2], tr[0], tr[1], tr[2]
            );
        }
        s
    }

    /// Human-readable summary.
    pub fn text(&self) -> String {
        let f = &self.filter;
        let b = &self.baseline;
        let c = &self.counters;
        let mut s = String::new();
        s += &format!("trial {}\n", self.trial.meta.name);
        s += &format!(
            "{:<28} {:>10} {:>10} {:>10} {:>12}\n",
            "", "RMSE m", "max m", "final m", "heading °"
        );
        s += &format!(
            "{:<28} {:>10.4} {:>10.4} {:>10.4} {:>12.3}\n",
            "phil EKF", f.position_rmse_m, f.position_max_m, f.final_error_m, f.heading_rmse_deg
        );
        s += &format!(
            "{:<28} {:>10.4} {:>10.4} {:>10.4} {:>12.3}\n",
            format!("baseline ({})", self.baseline_source),
            b.position_rmse_m,
            b.position_max_m,
            b.final_error_m,
            b.heading_rmse_deg
        );
        s += &format!(
            "rejected: wheels {}, gyro rate {}, gyro yaw {}, zupt {}",
            c.rejected.wheels, c.rejected.gyro_rate, c.rejected.gyro_yaw, c.rejected.zupt
        );
        for (idx, (id, _)) in self.inputs.cameras.iter().enumerate() {
            let n = self
                .inputs
                .vision
                .iter()
                .filter(|v| v.fix.camera_id as usize == idx)
                .count();
            s += &format!(
                ", camera {id} {}/{n} (covariance scale {:.1})",
                c.rejected.vision[idx], self.camera_scales[idx]
            );
        }
        s += &format!(
            "\nfilter: {} fixes applied, {} too old, {} relocalisations, {} slip events, {} ZUPTs in {} static intervals, {} rewinds\n",
            c.vision_accepted,
            c.too_old,
            c.relocalizations,
            c.slip_events,
            c.zupts,
            c.static_intervals,
            c.rewinds
        );
        s
    }
}

/// Writes the plot (PNG or SVG by extension).
pub fn write_plot(report: &Report, path: &Path) -> Result<()> {
    plot::plot(report, path).with_context(|| format!("cannot write plot {}", path.display()))
}
