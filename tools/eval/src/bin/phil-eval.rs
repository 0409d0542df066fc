//! phil-eval: score the fusion filter on a recorded trial against motion-capture truth.
//!
//! ```sh
//! phil-eval ../shared/datasets/phil/turtlebot_3_17_trial0 --plot trial0.png
//! phil-eval --json DIR                  # last line: one JSON object
//! phil-eval DIR --export-inputs in.json # the converted inputs, for peers/wpilib_estimator.py
//! phil-eval --field built.json DIR      # another tag layout instead of DIR/field.json
//! phil-eval phil-1766000000-launch.wpilog              # replay a service recording, bit for bit
//! phil-eval phil-1766000000-launch.wpilog --export DIR # ... and write it as a phil-eval-v1 trial
//! ```

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use phil_eval::{self as eval, EvalOptions};
use phil_fusion::ekf::EkfConfig;
use phil_fusion::imu_calibration::ImuCalibration;
use phil_fusion::settings::{EstimatorKind, FilterSections};

#[derive(Parser, Debug)]
#[command(
    name = "phil-eval",
    about = "Run phil's EKF on a phil-eval-v1 trial and score it against the truth"
)]
struct Args {
    /// Trial directory (meta.json, imu.csv, wheels.csv, truth.csv; optional tags.csv, field.json),
    /// or a service recording (`.wpilog`): replayed through the filter exactly as live, with the
    /// config it recorded, and compared with its live poses bit for bit.
    dir: PathBuf,
    /// With a recording: also write it as a phil-eval-v1 trial directory.
    #[arg(long, value_name = "DIR")]
    export: Option<PathBuf>,
    /// Print one JSON object as the last line.
    #[arg(long)]
    json: bool,
    /// Write a trajectory plot (.png or .svg).
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
    /// Write the converted, time-aligned inputs as JSON (for peer estimators).
    #[arg(long, value_name = "FILE")]
    export_inputs: Option<PathBuf>,
    /// Write the trajectories (t, estimate, baseline, truth) as CSV.
    #[arg(long, value_name = "FILE")]
    trajectory_csv: Option<PathBuf>,
    /// Filter config: the service's config file (its `[ekf]` section), or a TOML file of bare
    /// `[ekf]` keys.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Camera fixes reach the filter this long after exposure (exercises the rewind).
    #[arg(long, default_value_t = 50.0, value_name = "MS")]
    vision_latency_ms: f64,
    /// Ignore tags.csv (wheels + IMU only).
    #[arg(long)]
    no_vision: bool,
    /// Use only this camera (meta.json id); repeat for several.
    #[arg(long = "camera", value_name = "ID")]
    cameras: Vec<u32>,
    /// Use this tag layout (WPILib AprilTagFieldLayout JSON, e.g. from phil-map) instead of the
    /// directory's field.json.
    #[arg(long, value_name = "LAYOUT.json")]
    field: Option<PathBuf>,
    /// No progress line on stderr.
    #[arg(long, short)]
    quiet: bool,
}

/// The filter settings of a config file, applied as the service applies them
/// ([`phil_fusion::settings`]): the service's own `phil.toml` (its `[drive]`, `[fusion]`, `[imu]` and
/// `[ekf]` sections; the other sections are the service's and are not read here; the trial's
/// track width still wins), or a file of bare `[ekf]` keys (no section header).
fn load_config(path: &PathBuf) -> anyhow::Result<(EkfConfig, Option<ImuCalibration>)> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow::anyhow!("cannot read config file {}: {e}", path.display()))?;
    let table: toml::Table = toml::from_str(&text)
        .map_err(|e| anyhow::anyhow!("config file {}: {}", path.display(), e.message()))?;
    // A service config is sections (`[gateway]`, `[ekf]`, …); a bare file is `[ekf]`'s keys.
    let is_service_config = table.values().any(|v| v.is_table() || v.is_array());
    let mut imu_calibration = None;
    let ekf = if is_service_config {
        let sections: FilterSections = toml::from_str(&text)
            .map_err(|e| anyhow::anyhow!("config file {}: {}", path.display(), e.message()))?;
        sections
            .validate()
            .map_err(|e| anyhow::anyhow!("config file {}: {e}", path.display()))?;
        if sections.fusion.estimator != EstimatorKind::Ekf {
            eprintln!(
                "phil-eval: note: {} runs `[fusion] estimator = \"dead_reckoning\"`; phil-eval scores \
                 the EKF, with its `[ekf]` settings",
                path.display()
            );
        }
        imu_calibration = sections
            .imu
            .load_calibration()
            .map_err(|e| anyhow::anyhow!("config file {}: {e}", path.display()))?;
        sections.effective_ekf()
    } else {
        let bare: EkfConfig = toml::from_str(&text).map_err(|e| {
            anyhow::anyhow!(
                "config file {} ([ekf] keys): {}",
                path.display(),
                e.message()
            )
        })?;
        bare.validate()
            .map_err(|e| anyhow::anyhow!("{}: [ekf]: {e}", path.display()))?;
        bare
    };
    Ok((ekf, imu_calibration))
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("phil-eval: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// A recording: replayed with its own config (a `--config` file's filter sections instead, if
/// given); fails when a replayed pose differs from the live one.
fn run_recording(args: &Args) -> anyhow::Result<()> {
    use phil_eval::recording;
    let rec = phil_recording::Recording::open(&args.dir)?;
    if rec.truncated_bytes > 0 {
        eprintln!(
            "phil-eval: note: {} ends in {} bytes that are not a whole record (the recorder was \
             killed); read up to there",
            args.dir.display(),
            rec.truncated_bytes
        );
    }
    let filter = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| anyhow::anyhow!("cannot read config file {}: {e}", path.display()))?;
            let f: FilterSections = toml::from_str(&text)
                .map_err(|e| anyhow::anyhow!("config file {}: {}", path.display(), e.message()))?;
            f.validate()
                .map_err(|e| anyhow::anyhow!("config file {}: {e}", path.display()))?;
            f
        }
        None => recording::recorded_filter(&rec)?,
    };
    let replay = recording::replay(&rec, &filter)?;
    print!("{}", replay.text());
    if let Some(dir) = &args.export {
        let name = args
            .dir
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("recording");
        let e = recording::export(&rec, dir, name)?;
        println!(
            "exported: {} ({} IMU, {} wheel, {} truth, {} tag rows)",
            dir.display(),
            e.imu_rows,
            e.wheel_rows,
            e.truth_rows,
            e.tag_rows
        );
    }
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "runs": replay.runs, "approximate_runs": replay.approximate_runs,
                "approximate_max_diff_m": replay.approximate_max_diff_m,
                "broken_runs": replay.broken_runs,
                "poses": replay.poses.len(), "live_poses": replay.live_poses,
                "compared": replay.compared, "differing": replay.differing,
            })
        );
    }
    if args.config.is_none() && replay.differing > 0 {
        anyhow::bail!(
            "{} replayed poses differ from the live ones",
            replay.differing
        );
    }
    Ok(())
}

fn run(args: &Args) -> anyhow::Result<()> {
    if args.dir.is_file() {
        return run_recording(args);
    }
    if args.export.is_some() {
        anyhow::bail!("--export takes a recording (.wpilog), not a trial directory");
    }
    let mut opts = EvalOptions::new(&args.dir);
    if let Some(c) = &args.config {
        (opts.ekf, opts.imu_calibration) = load_config(c)?;
    }
    opts.vision_latency_ms = args.vision_latency_ms;
    opts.no_vision = args.no_vision;
    if !args.cameras.is_empty() {
        opts.cameras = Some(args.cameras.clone());
    }
    opts.progress = !args.quiet;
    opts.field = args.field.clone();
    let report = eval::run(&opts)?;
    print!("{}", report.text());
    if let Some(p) = &args.plot {
        eval::write_plot(&report, p)?;
        println!("plot: {}", p.display());
    }
    if let Some(p) = &args.export_inputs {
        eval::export::write(&report, p)?;
        println!("inputs: {}", p.display());
    }
    if let Some(p) = &args.trajectory_csv {
        std::fs::write(p, report.trajectory_csv())
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", p.display()))?;
        println!("trajectories: {}", p.display());
    }
    if args.json {
        println!("{}", report.json());
    }
    Ok(())
}
