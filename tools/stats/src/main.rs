//! `phil-stats DIR [--tags IDS] [--camera ID]… [--criterion-ms MS] [--json] [--histogram FILE]
//! [--plot FILE]`: frame-rate and pose-fix timing statistics of a phil-eval-v1 directory or of
//! a phil recording (`.wpilog`).

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Result, bail};
use clap::Parser;
use phil_stats::eval_dataset::{self, Gate, GateSummary};
use phil_stats::{GapStats, Report, StatsOptions, analyse, plot, recording};
use serde_json::{Value, json};

#[derive(Parser, Debug)]
#[command(
    name = "phil-stats",
    about = "Camera frame rates, gaps between tag detections and between accepted pose fixes, \
             and the share of the match with a global fix at least every 100 ms"
)]
struct Args {
    /// A phil-eval-v1 trial directory (its tags.csv), or a phil recording (.wpilog).
    dir: PathBuf,
    /// Use only these tag IDs (comma-separated), to simulate a sparser placement.
    #[arg(long, value_delimiter = ',')]
    tags: Vec<u32>,
    /// Use only this camera (meta.json id); repeatable.
    #[arg(long = "camera")]
    cameras: Vec<u32>,
    /// The criterion: a global fix at least this often, ms.
    #[arg(long, default_value_t = 100.0)]
    criterion_ms: f64,
    /// Print one JSON object as the last line.
    #[arg(long)]
    json: bool,
    /// Histogram of the gaps between accepted fixes (.png or .svg).
    #[arg(long)]
    histogram: Option<PathBuf>,
    /// The gap ending at each accepted fix over the match (.png or .svg).
    #[arg(long)]
    plot: Option<PathBuf>,
}

fn main() -> ExitCode {
    match run(&Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("phil-stats: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: &Args) -> Result<()> {
    if !(args.criterion_ms.is_finite() && args.criterion_ms > 0.0) {
        bail!("--criterion-ms must be a positive number");
    }
    let opts = StatsOptions {
        criterion_s: args.criterion_ms * 1e-3,
        tags: (!args.tags.is_empty()).then(|| args.tags.iter().copied().collect::<BTreeSet<_>>()),
        cameras: (!args.cameras.is_empty())
            .then(|| args.cameras.iter().copied().collect::<BTreeSet<_>>()),
    };
    let gate = Gate::default();
    if args.dir.is_file() {
        return run_recording(args, &opts);
    }
    let (log, summary) = eval_dataset::load(&args.dir, &gate)?;
    if log.frames.is_empty() {
        bail!(
            "{}: no tag detections (tags.csv missing or empty)",
            args.dir.display()
        );
    }
    let report = analyse(&log, &opts);
    print!("{}", text(args, &report, &summary, &gate));
    write_plots(args, &report)?;
    if args.json {
        println!("{}", json_line(&report, &summary));
    }
    Ok(())
}

/// A recording: the camera's own accepted fixes, no gate.
fn run_recording(args: &Args, opts: &StatsOptions) -> Result<()> {
    let (log, summary) = recording::load(&args.dir)?;
    if log.frames.is_empty() {
        bail!("{}: no camera frame saw a tag", args.dir.display());
    }
    let report = analyse(&log, opts);
    let mut out = text_common(args, &report);
    out += &format!(
        "accepted fix = a fix the camera sent fusion: {} of {} frames ({} with tags); {} frames \
         missing from the cameras' counters\n",
        summary.fixes,
        summary.frames,
        log.frames.len(),
        summary.frame_seq_gaps
    );
    print!("{out}");
    write_plots(args, &report)?;
    if args.json {
        let mut v = json_common(&report);
        v["recording"] = json!({"frames": summary.frames, "fixes": summary.fixes,
            "frames_with_tags": log.frames.len(), "frame_seq_gaps": summary.frame_seq_gaps});
        println!("{v}");
    }
    Ok(())
}

fn write_plots(args: &Args, report: &Report) -> Result<()> {
    if let Some(p) = &args.histogram {
        plot::histogram(report, p)?;
        println!("histogram: {}", p.display());
    }
    if let Some(p) = &args.plot {
        plot::gaps_over_time(report, p)?;
        println!("plot: {}", p.display());
    }
    Ok(())
}

fn ms(v: f64) -> String {
    format!("{:.0}", v * 1e3)
}

fn gap_row(name: &str, n: usize, g: &GapStats) -> String {
    format!(
        "{name:<22} {n:>7} {:>9} {:>9} {:>9} {:>9}\n",
        ms(g.worst_s),
        ms(g.p95_s),
        ms(g.mean_s),
        ms(g.median_s)
    )
}

fn text(args: &Args, r: &Report, s: &GateSummary, gate: &Gate) -> String {
    let mut out = text_common(args, r);
    let e = |v: Option<f64>| v.map(|m| format!("{m:.3} m")).unwrap_or("-".into());
    out += &format!(
        "accepted fix = single-tag robot pose within {} m of the floor, tilted ≤ {}°, within \
         {} m of the tags: {} of {} detections accepted ({} off the floor, {} tilted, {} off the \
         field, {} unmapped); median error vs truth: accepted {}, rejected {}\n",
        gate.max_height_m,
        gate.max_tilt_deg,
        gate.field_margin_m,
        s.accepted,
        s.detections,
        s.rejected_height,
        s.rejected_tilt,
        s.rejected_outside,
        s.unmapped,
        e(s.accepted_median_error_m),
        e(s.rejected_median_error_m)
    );
    out
}

/// The span, the cameras' frame rates, the gaps and the criterion.
fn text_common(args: &Args, r: &Report) -> String {
    let mut out = format!(
        "{}: match {:.1}–{:.1} s{}{}\n",
        args.dir.display(),
        r.span_s.0,
        r.span_s.1,
        if args.tags.is_empty() {
            String::new()
        } else {
            format!(", tags {:?}", args.tags)
        },
        if args.cameras.is_empty() {
            String::new()
        } else {
            format!(", cameras {:?}", args.cameras)
        },
    );
    out += "camera  frames  mean fps  median fps  min fps  max fps  start-up lag s  dropped\n";
    for c in &r.cameras {
        out += &format!(
            "{:>6} {:>7} {:>9.2} {:>11.2} {:>8.2} {:>8.2} {:>15.3} {:>8}\n",
            c.camera,
            c.frames,
            c.mean_fps,
            c.median_fps,
            c.min_fps,
            c.max_fps,
            c.startup_lag_s,
            c.dropped_frames
        );
    }
    out += "(frames = frames with a detection: one that saw no tag counts as dropped)\n";
    out += "gaps (ms)               frames     worst       p95      mean    median\n";
    out += &gap_row("tag detections", r.detection_frames, &r.detection_gaps);
    out += &gap_row("accepted pose fixes", r.fix_frames, &r.fix_gaps);
    out += &format!(
        "global fix at least every {:.0} ms: {:.1} % of the match\n",
        r.criterion_s * 1e3,
        100.0 * r.within_criterion
    );
    out
}

fn gaps_json(g: &GapStats) -> Value {
    json!({"count": g.count, "worst_s": g.worst_s, "p95_s": g.p95_s, "mean_s": g.mean_s,
           "median_s": g.median_s})
}

fn json_line(r: &Report, s: &GateSummary) -> Value {
    let mut v = json_common(r);
    v["gate"] = json!({"detections": s.detections, "accepted": s.accepted, "unmapped": s.unmapped,
             "rejected_height": s.rejected_height, "rejected_tilt": s.rejected_tilt,
             "rejected_outside": s.rejected_outside,
             "accepted_median_error_m": s.accepted_median_error_m,
             "rejected_median_error_m": s.rejected_median_error_m});
    v
}

fn json_common(r: &Report) -> Value {
    json!({
        "span_s": [r.span_s.0, r.span_s.1],
        "cameras": r.cameras.iter().map(|c| json!({
            "camera": c.camera, "frames": c.frames, "mean_fps": c.mean_fps,
            "median_fps": c.median_fps, "min_fps": c.min_fps, "max_fps": c.max_fps,
            "startup_lag_s": c.startup_lag_s, "dropped_frames": c.dropped_frames,
        })).collect::<Vec<_>>(),
        "detection_gaps": gaps_json(&r.detection_gaps),
        "fix_gaps": gaps_json(&r.fix_gaps),
        "criterion_s": r.criterion_s,
        "within_criterion": r.within_criterion,
    })
}
