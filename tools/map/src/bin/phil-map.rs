//! `phil-map SOURCE --out LAYOUT.json [--fmap FILE.fmap] [--plot FILE] [--json]`

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Parser;
use nalgebra::{Isometry3, Translation3};
use phil_camera_model::field::FieldLayout;
use phil_camera_model::geometry::rotation_from_rpy;
use phil_map::output::{self, Comparison};
use phil_map::{Gauge, MapOptions, build_map, dataset, plot, recording};
use serde_json::json;

/// Builds a tag map from a robot's wheels, gyro and tag observations.
#[derive(Parser, Debug)]
#[command(name = "phil-map", version)]
struct Args {
    /// A phil-eval-v1 trial directory (meta.json, wheels.csv, imu.csv, tags.csv, truth.csv),
    /// or a phil recording (`.wpilog`).
    source: PathBuf,
    /// Where to write the WPILib AprilTagFieldLayout JSON.
    #[arg(long, value_name = "LAYOUT.json")]
    out: PathBuf,
    /// Also write a Limelight .fmap.
    #[arg(long, value_name = "FILE.fmap")]
    fmap: Option<PathBuf>,
    /// Shift the .fmap's origin to the field centre (half the layout's length and width), as
    /// Limelight's FRC maps have it; use when the layout's origin is a field corner.
    #[arg(long)]
    fmap_centre: bool,
    /// Plot the map from above (PNG or SVG by extension).
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
    /// Print one JSON object as the last line.
    #[arg(long)]
    json: bool,
    /// Gauge: the robot's pose at the first wheel sample is the origin (instead of the
    /// directory's default, the true start pose).
    #[arg(long, conflicts_with_all = ["pin_tag", "nominal"])]
    origin_start: bool,
    /// Gauge: pin a tag, `ID` (at the origin, facing +x) or `ID:x,y,z,roll,pitch,yaw` (m, deg,
    /// WPILib Rotation3d).
    #[arg(long, value_name = "ID[:POSE]", conflicts_with = "nominal")]
    pin_tag: Option<String>,
    /// Gauge: start from this nominal layout (file or built-in field name) and estimate each
    /// tag's deviation; tags that moved more than the thresholds are reported.
    #[arg(long, value_name = "LAYOUT")]
    nominal: Option<String>,
    /// Nominal mode: a tag counts as moved beyond this distance (m) ...
    #[arg(long, default_value_t = 0.03, value_name = "M")]
    moved_m: f64,
    /// ... or this rotation (deg).
    #[arg(long, default_value_t = 3.0, value_name = "DEG")]
    moved_deg: f64,
    /// Nominal mode: how far a tag is believed to be from nominal before the data speak (1σ, m
    /// and deg; the prior is robust, so a moved tag escapes it).
    #[arg(long, default_value_t = 0.01, value_name = "M")]
    nominal_sigma_m: f64,
    #[arg(long, default_value_t = 1.0, value_name = "DEG")]
    nominal_sigma_deg: f64,
    /// Use only this camera (meta.json id); repeat for several.
    #[arg(long = "camera", value_name = "ID")]
    cameras: Vec<u32>,
    /// One robot pose per this much time where tags are seen (s).
    #[arg(long, default_value_t = 0.1, value_name = "S")]
    frame_spacing_s: f64,
    /// Compare the map with a reference layout (e.g. the trial's field.json): position and
    /// orientation errors, raw and after the best rigid alignment.
    #[arg(long, value_name = "LAYOUT")]
    compare: Option<String>,
    /// Keep the cameras' focal lengths (and single-tag range scale) as calibrated (default:
    /// refine a scale on each per camera, prior 1 ± 10 %).
    #[arg(long)]
    fixed_intrinsics: bool,
    /// No progress lines on stderr.
    #[arg(long, short)]
    quiet: bool,
}

fn parse_pin(s: &str) -> Result<(u32, Isometry3<f64>)> {
    let (id, pose) = match s.split_once(':') {
        Some((a, b)) => (a, Some(b)),
        None => (s, None),
    };
    let id: u32 = id
        .trim()
        .parse()
        .with_context(|| format!("--pin-tag {s:?}: {id:?} is not a tag id"))?;
    let iso = match pose {
        None => Isometry3::identity(),
        Some(p) => {
            let v: Vec<f64> = p
                .split(',')
                .map(|x| x.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .with_context(|| format!("--pin-tag {s:?}: the pose is not 6 numbers"))?;
            if v.len() != 6 || v.iter().any(|x| !x.is_finite()) {
                bail!("--pin-tag {s:?}: the pose must be x,y,z,roll,pitch,yaw (6 finite numbers)");
            }
            Isometry3::from_parts(
                Translation3::new(v[0], v[1], v[2]),
                rotation_from_rpy(v[3].to_radians(), v[4].to_radians(), v[5].to_radians()),
            )
        }
    };
    Ok((id, iso))
}

fn layout_map(l: &FieldLayout) -> BTreeMap<u32, Isometry3<f64>> {
    l.tags
        .iter()
        .map(|t| (t.id as u32, t.field_from_tag))
        .collect()
}

fn run(args: &Args) -> Result<serde_json::Value> {
    let source = Source::load(&args.source)?;
    let problem = source.problem();
    let nominal = match &args.nominal {
        Some(n) => Some(FieldLayout::resolve(n)?),
        None => None,
    };
    let gauge = if args.origin_start {
        Gauge::Start {
            t_s: source.first_odometry_s(),
            pose: [0.0; 3],
        }
    } else if let Some(p) = &args.pin_tag {
        let (id, field_from_tag) = parse_pin(p)?;
        Gauge::PinTag { id, field_from_tag }
    } else if let Some(l) = &nominal {
        if !(args.nominal_sigma_m > 0.0 && args.nominal_sigma_deg > 0.0) {
            bail!("--nominal-sigma-m and --nominal-sigma-deg must be positive");
        }
        Gauge::Nominal {
            layout: layout_map(l),
            sigma_m: args.nominal_sigma_m,
            sigma_rad: args.nominal_sigma_deg.to_radians(),
            threshold_m: args.moved_m,
            threshold_rad: args.moved_deg.to_radians(),
        }
    } else {
        let (t_s, pose) = source.default_start()?;
        Gauge::Start { t_s, pose }
    };
    let mut opts = MapOptions::new(gauge);
    opts.progress = !args.quiet;
    opts.frame_spacing_s = args.frame_spacing_s;
    if args.fixed_intrinsics {
        opts.focal_scale_sigma = None;
    }
    if !args.cameras.is_empty() {
        for c in &args.cameras {
            if !problem.cameras.iter().any(|m| m.id == *c) {
                bail!(
                    "--camera {c}: not a camera of the source (meta.json id, or recording index)"
                );
            }
        }
        opts.cameras = Some(args.cameras.clone());
    }
    if opts.progress {
        eprintln!("phil-map: {}", source.describe());
    }
    let result = build_map(problem, &opts)?;
    let (length, width) = match &nominal {
        Some(l) if l.length_m > 0.0 => (l.length_m, l.width_m),
        _ => output::centred_field_size(&result.tags),
    };
    let layout = output::layout_json(&result.tags, length, width)?;
    std::fs::write(&args.out, serde_json::to_string_pretty(&layout)? + "\n")
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    // The file must read back as a layout.
    FieldLayout::load(&args.out)?;
    if let Some(f) = &args.fmap {
        let shift = if args.fmap_centre {
            [0.5 * length, 0.5 * width]
        } else {
            [0.0, 0.0]
        };
        let fm = output::fmap_json(&result.tags, &problem.tag_family, problem.tag_size_m, shift);
        std::fs::write(f, serde_json::to_string_pretty(&fm)? + "\n")
            .with_context(|| format!("cannot write {}", f.display()))?;
    }
    let reference = match &args.compare {
        Some(r) => Some(layout_map(&FieldLayout::resolve(r)?)),
        None => None,
    };
    let comparison = reference.as_ref().map(|r| output::compare(&result.tags, r));
    if let Some(p) = &args.plot {
        plot::plot(&result, reference.as_ref(), p)?;
    }

    // Human-readable table.
    println!(
        "{:>4} {:>8} {:>8} {:>7} {:>7} {:>8} {:>6} {:>6} {:>6}{}",
        "tag",
        "x m",
        "y m",
        "z m",
        "yaw°",
        "σ mm",
        "obs",
        "frames",
        "inl",
        if comparison.is_some() {
            "  err cm  err°"
        } else {
            ""
        }
    );
    for t in &result.tags {
        let p = &t.field_from_tag;
        let facing = p.rotation * nalgebra::Vector3::x();
        let cmp = comparison
            .as_ref()
            .and_then(|c| c.per_tag.iter().find(|e| e.0 == t.id))
            .map(|e| format!("  {:6.1} {:5.1}", e.1 * 100.0, e.2.to_degrees()))
            .unwrap_or_default();
        let moved = match t.deviation {
            Some((d, a, true)) => format!("  MOVED {:.1} cm {:.1}°", d * 100.0, a.to_degrees()),
            _ => String::new(),
        };
        println!(
            "{:>4} {:8.3} {:8.3} {:7.3} {:7.1} {:8.1} {:6} {:6} {:6}{cmp}{moved}",
            t.id,
            p.translation.x,
            p.translation.y,
            p.translation.z,
            facing.y.atan2(facing.x).to_degrees(),
            t.sigma_m * 1000.0,
            t.observations,
            t.frames,
            t.inliers
        );
    }
    for u in &result.unplaced {
        println!(
            "tag {} NOT PLACED ({} observations): {}",
            u.id, u.observations, u.reason
        );
    }
    for c in &result.cameras {
        println!(
            "camera {}: {} observations, {:.0} % inliers{}{}{}",
            c.id,
            c.observations,
            100.0 * c.inlier_share,
            c.noise_ratio
                .map(|z| format!(", angular noise {z:.1}× the best camera's"))
                .unwrap_or_default(),
            c.sigma_px
                .map(|s| format!(
                    ", corner noise {s:.2} px, focal scale fx {:.4} fy {:.4}",
                    c.focal_scale[0], c.focal_scale[1]
                ))
                .unwrap_or_default(),
            c.pose_sigma
                .map(|p| format!(
                    ", pose noise at 1 m: range {:.1} %, bearing {:.2}°, orientation {:.1}°; \
                     bearing scale x {:.3} y {:.3}, range scale {:.3}, clock {:+.0} ms",
                    100.0 * p[0],
                    p[1].to_degrees(),
                    p[2].to_degrees(),
                    c.focal_scale[0],
                    c.focal_scale[1],
                    c.focal_scale[2],
                    c.clock_offset_s * 1000.0
                ))
                .unwrap_or_default()
        );
        if let Some(w) = &c.why {
            println!("camera {}: NOT USED: {w}", c.id);
        }
    }
    if let Some(c) = &comparison {
        let s = Comparison::summary(&c.per_tag);
        let a = Comparison::summary(&c.aligned);
        println!(
            "vs reference ({} tags): position median {:.1} cm, p90 {:.1} cm; orientation median \
             {:.1}°, p90 {:.1}° (rigidly aligned: {:.1} cm, {:.1} cm; {:.1}°, {:.1}°)",
            c.common,
            s["median_m"].as_f64().unwrap_or(f64::NAN) * 100.0,
            s["p90_m"].as_f64().unwrap_or(f64::NAN) * 100.0,
            s["median_deg"].as_f64().unwrap_or(f64::NAN),
            s["p90_deg"].as_f64().unwrap_or(f64::NAN),
            a["median_m"].as_f64().unwrap_or(f64::NAN) * 100.0,
            a["p90_m"].as_f64().unwrap_or(f64::NAN) * 100.0,
            a["median_deg"].as_f64().unwrap_or(f64::NAN),
            a["p90_deg"].as_f64().unwrap_or(f64::NAN),
        );
    }
    // Truth (a trial's motion capture, the simulator's) only scores the solved path.
    let truth_at = source.truth();
    let mut path_err: Vec<f64> = result
        .trajectory
        .iter()
        .filter_map(|(t, p)| truth_at(*t).map(|q| (p[0] - q[0]).hypot(p[1] - q[1])))
        .collect();
    let path_rms = phil_tools_common::stats::rms(&path_err);
    let path_max = phil_tools_common::stats::percentile(&mut path_err, 100.0);
    if let (Some(r), Some(m)) = (path_rms, path_max) {
        println!(
            "solved path vs truth: RMS {:.1} cm, max {:.1} cm",
            r * 100.0,
            m * 100.0
        );
    }
    let moved: Vec<u32> = result
        .tags
        .iter()
        .filter(|t| matches!(t.deviation, Some((_, _, true))))
        .map(|t| t.id)
        .collect();
    println!(
        "{} tags placed, {} not placed, median σ {:.1} mm, wheel scale {:.4}, {:.1} s → {}",
        result.tags.len(),
        result.unplaced.len(),
        result.median_sigma_m().unwrap_or(f64::NAN) * 1000.0,
        result.wheel_scale,
        result.seconds,
        args.out.display()
    );
    Ok(json!({
        "tags": result.tags.len(),
        "unplaced": result.unplaced.iter().map(|u| json!({"id": u.id, "observations": u.observations, "reason": u.reason})).collect::<Vec<_>>(),
        "median_sigma_m": result.median_sigma_m(),
        "seconds": result.seconds,
        "wheel_scale": result.wheel_scale,
        "moved": if nominal.is_some() { json!(moved) } else { serde_json::Value::Null },
        "cameras": result.cameras.iter().map(|c| json!({"id": c.id, "observations": c.observations, "sigma_px": c.sigma_px, "pose_sigma": c.pose_sigma, "inlier_share": c.inlier_share, "focal_scale": c.focal_scale, "clock_offset_s": c.clock_offset_s, "noise_ratio": c.noise_ratio, "used": c.used, "why": c.why})).collect::<Vec<_>>(),
        "rejected": result.rejected,
        "compare": comparison.as_ref().map(|c| c.to_json()),
        "path_rms_m": path_rms,
        "per_tag": result.tags.iter().map(|t| json!({
            "id": t.id, "sigma_m": t.sigma_m, "sigma_rad": t.sigma_rad,
            "observations": t.observations, "frames": t.frames, "inliers": t.inliers,
            "deviation_m": t.deviation.map(|d| d.0), "deviation_rad": t.deviation.map(|d| d.1),
        })).collect::<Vec<_>>(),
    }))
}

/// What the map is built from: a phil-eval-v1 directory or a recording.
enum Source {
    Trial(Box<dataset::TrialProblem>),
    Recording(Box<recording::RecordingProblem>),
}

impl Source {
    fn load(path: &std::path::Path) -> Result<Self> {
        if path.is_dir() {
            Ok(Self::Trial(Box::new(dataset::load(path)?)))
        } else if path.is_file() {
            Ok(Self::Recording(Box::new(recording::load(path)?)))
        } else {
            bail!(
                "{}: neither a phil-eval-v1 directory nor a recording file",
                path.display()
            )
        }
    }

    fn problem(&self) -> &phil_map::MapProblem {
        match self {
            Self::Trial(t) => &t.problem,
            Self::Recording(r) => &r.problem,
        }
    }

    fn first_odometry_s(&self) -> f64 {
        let p = self.problem();
        p.track
            .first()
            .map(|s| s.t_s)
            .or(p.wheels.first().map(|w| w.t_s))
            .unwrap_or(0.0)
    }

    /// A directory: the true pose at the first wheel row inside the truth span (phil-eval's
    /// convention). A recording: the robot's first SetPose, else the origin.
    fn default_start(&self) -> Result<(f64, [f64; 3])> {
        match self {
            Self::Trial(t) => dataset::start_pose(&t.trial),
            Self::Recording(r) => Ok(r.start.unwrap_or((self.first_odometry_s(), [0.0; 3]))),
        }
    }

    /// The truth at any instant (for scoring only); the trial's yaw is unwrapped once.
    fn truth(&self) -> Box<dyn Fn(f64) -> Option<[f64; 3]> + '_> {
        match self {
            Self::Trial(t) => {
                let yaw_u = phil_eval::convert::unwrap(t.trial.truth.iter().map(|r| r.yaw_rad));
                Box::new(move |t_s| phil_eval::convert::truth_at(&t.trial.truth, &yaw_u, t_s))
            }
            Self::Recording(r) => Box::new(move |t_s| {
                let i = r.truth.partition_point(|(t, _)| *t < t_s);
                [i.checked_sub(1), Some(i)]
                    .into_iter()
                    .flatten()
                    .filter_map(|j| r.truth.get(j))
                    .min_by(|a, b| (a.0 - t_s).abs().total_cmp(&(b.0 - t_s).abs()))
                    .filter(|(t, _)| (t - t_s).abs() < 0.02)
                    .map(|(_, p)| *p)
            }),
        }
    }

    fn describe(&self) -> String {
        let p = self.problem();
        match self {
            Self::Trial(t) => format!(
                "{}: {} wheel rows, {} heading samples, {} tag observations ({} rows skipped)",
                t.trial.meta.name,
                p.wheels.len(),
                p.heading.len(),
                p.observations.len(),
                t.skipped_rows
            ),
            Self::Recording(r) => format!(
                "recording: {} odometry poses, {} cameras, {} frames with tags, {} tag \
                 observations{}",
                p.track.len(),
                p.cameras.len(),
                r.frames_with_tags,
                p.observations.len(),
                if r.start.is_some() {
                    ""
                } else {
                    "; no SetPose: the start is the origin"
                }
            ),
        }
    }
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(v) => {
            if args.json {
                println!("{v}");
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("phil-map: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
