//! `phil-calibrate-imu FILE [--format a|b] [--out CAL.toml] [--plot FILE] [--json]`: fits an
//! IMU calibration (Tedaldi et al. 2014) to a log and writes the file the service's `[imu]`
//! section loads.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, ValueEnum};
use phil_calibrate_imu::{Calibration, Options, calibrate, csv, guide, plot, recording};
use serde_json::json;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum FormatArg {
    A,
    B,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum TimingArg {
    Sensor,
    Rows,
}

#[derive(Parser, Debug)]
#[command(
    name = "phil-calibrate-imu",
    about = "Calibrates an IMU's accelerometer and gyroscope (misalignment, scale, bias) from a \
             log of a still period and 36–50 static orientations (Tedaldi, Pretto & Menegatti, \
             ICRA 2014)"
)]
struct Args {
    /// The log: a navX CSV (format A or B, told apart by the header).
    #[arg(required_unless_present = "guide")]
    file: Option<PathBuf>,
    /// Force the CSV format instead of reading it from the header.
    #[arg(long, value_enum)]
    format: Option<FormatArg>,
    /// Row rate, Hz (the logs' time columns are useless; default: the format's nominal rate,
    /// A 97.5, B 100).
    #[arg(long)]
    rate_hz: Option<f64>,
    /// When each reading was taken: on the sensor's fixed update period fitted to the rows
    /// (`sensor`), or at the row it first appears in (`rows`).
    #[arg(long, value_enum, default_value_t = TimingArg::Sensor)]
    timing: TimingArg,
    /// Length of the initial still period, seconds.
    #[arg(long, default_value_t = 30.0)]
    init_s: f64,
    /// Write the calibration file (TOML) here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Plot the static detector over the signal (.png or .svg).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Write the residuals of every static interval here (CSV).
    #[arg(long)]
    residuals: Option<PathBuf>,
    /// Print one JSON object as the last line.
    #[arg(long)]
    json: bool,
    /// Print the instructions for recording a calibration (with FILE: also replay the progress
    /// line over it).
    #[arg(long)]
    guide: bool,
}

fn main() -> ExitCode {
    match run(&Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("phil-calibrate-imu: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: &Args) -> Result<()> {
    let opts = Options {
        init_s: args.init_s,
        ..Options::default()
    };
    if args.guide {
        print!("{}", guide::instructions(&opts));
    }
    let Some(file) = &args.file else {
        return Ok(());
    };
    let format = args.format.map(|f| match f {
        FormatArg::A => csv::Format::A,
        FormatArg::B => csv::Format::B,
    });
    let is_recording = file.extension().is_some_and(|e| e == "wpilog");
    let log = if is_recording {
        let r = recording::read(file)?;
        println!(
            "{}: phil recording, {} IMU samples at {:.1} Hz ({:.1} s, robot axes); {} without \
             accelerometer or rate skipped",
            file.display(),
            r.samples.len(),
            r.rate_hz,
            r.samples.last().map_or(0.0, |l| l.t_s - r.samples[0].t_s),
            r.skipped
        );
        csv::CsvLog {
            format: csv::Format::A,
            rate_hz: r.rate_hz,
            samples: r.samples,
            leading_zero_rows: 0,
            repeated_rows: 0,
            timing: csv::Timing::Sensor,
            sensor_period_s: None,
        }
    } else {
        let timing = match args.timing {
            TimingArg::Sensor => csv::Timing::Sensor,
            TimingArg::Rows => csv::Timing::Rows,
        };
        let log = csv::read(file, format, args.rate_hz, timing)?;
        let timed = match log.sensor_period_s {
            Some(p) => format!(
                "readings on the sensor's period, {:.2} ms ({:.2} Hz)",
                p * 1e3,
                1.0 / p
            ),
            None => "readings at their row times".to_string(),
        };
        println!(
            "{}: format {:?}, {} samples, rows at {} Hz ({:.1} s); {} leading zero rows dropped, \
             {} repeated rows dropped (held readings); {timed}",
            file.display(),
            log.format,
            log.samples.len(),
            log.rate_hz,
            log.samples
                .last()
                .map_or(0.0, |l| l.t_s - log.samples[0].t_s),
            log.leading_zero_rows,
            log.repeated_rows
        );
        log
    };
    let source = if is_recording {
        "a phil recording (robot axes: robot_from_sensor stays the identity)".to_string()
    } else {
        format!("format {:?}", log.format)
    };
    if args.guide {
        // Samples per second (a CSV log's repeated rows are dropped).
        let span_s = log
            .samples
            .last()
            .map_or(0.0, |l| l.t_s - log.samples[0].t_s);
        let rate = if span_s > 0.0 {
            (log.samples.len() - 1) as f64 / span_s
        } else {
            log.rate_hz
        };
        let mut progress = guide::Progress::new(opts.clone(), rate);
        for s in &log.samples {
            progress.push(s);
        }
        println!("progress at the end of the log: {}", progress.line());
    }
    let cal = calibrate(&log.samples, &opts)?;
    print!("{}", text(&cal));
    if let Some(p) = &args.out {
        let body = format!(
            "# IMU calibration by phil-calibrate-imu from {} ({source}).\n# Fitted in the \
             log's axes: if they are the sensor's and robot code rotates them into robot axes \
             before sending, set robot_from_sensor to that rotation (rows).\n{}",
            file.display(),
            cal.imu.to_toml_string()
        );
        std::fs::write(p, body).with_context(|| format!("cannot write {}", p.display()))?;
        println!("calibration: {}", p.display());
    }
    if let Some(p) = &args.residuals {
        std::fs::write(p, residuals_csv(&cal))
            .with_context(|| format!("cannot write {}", p.display()))?;
        println!("residuals: {}", p.display());
    }
    if let Some(p) = &args.plot {
        plot::write(&cal, &log.samples, p)?;
        println!("plot: {}", p.display());
    }
    if args.json {
        println!("{}", json_line(&cal));
    }
    Ok(())
}

fn text(c: &Calibration) -> String {
    let a = &c.imu.accel;
    let g = &c.imu.gyro;
    let v = |x: &[f64]| {
        x.iter()
            .map(|v| format!("{v:+.6}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut out = String::new();
    out += &format!("still period: {}\n", c.still.describe());
    out += &format!(
        "static detector: ς_init {:.3e} g², multiplier {} (threshold {:.3e} g²), {} static \
         intervals\n",
        c.init_variance_g2,
        c.multiplier,
        c.threshold_g2,
        c.intervals.len()
    );
    out += "multiplier search (intervals, accel residual rms g):";
    for t in &c.search {
        match t.residual_rms_g {
            Some(r) => out += &format!(" {}:{}/{r:.2e}", t.multiplier, t.intervals),
            None => out += &format!(" {}:{}/-", t.multiplier, t.intervals),
        }
    }
    out += "\n";
    out += &format!(
        "accelerometer: misalignment [{}] rad, scale [{}], bias [{}] g ({}, {} evaluations)\n",
        v(&a.misalignment),
        v(&a.scale),
        v(&a.bias_g),
        c.accel_fit.termination,
        c.accel_fit.evaluations
    );
    out += &format!(
        "gyroscope (applied): misalignment [{}] rad, scale [{}], bias [{}] rad/s\n",
        v(&g.misalignment),
        v(&g.scale),
        v(&g.bias_rad_s),
    );
    let f = &c.gyro_full;
    out += &format!(
        "gyroscope model applied: {} ({}); the full model: misalignment [{}] rad, scale [{}], \
         bias [{}] rad/s ({}, {} evaluations)\n",
        c.gyro_model.name(),
        match &c.gyro_held_out_deg {
            Some(h) => format!(
                "the smallest error on held-out poses, fitted without them, {} blocks in turn: {}",
                phil_calibrate_imu::gyro::FOLDS,
                h.iter()
                    .map(|(m, e)| format!("{} {e:.3}°", m.name()))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            None => "too few poses to hold some out".to_string(),
        },
        v(&f.misalignment),
        v(&f.scale),
        v(&f.bias_rad_s),
        c.gyro_fit.termination,
        c.gyro_fit.evaluations
    );
    out += &format!(
        "accelerometer 1σ: misalignment [{}] rad, scale [{}], bias [{}] g\n",
        v(&c.accel_fit.sigma[0..3]),
        v(&c.accel_fit.sigma[3..6]),
        v(&c.accel_fit.sigma[6..9])
    );
    out += &format!(
        "gyroscope 1σ (full model): misalignment [{}] rad, scale [{}], bias [{}] rad/s \
         (residual noise: transitions {:.2e} rad, static intervals {:.2e} rad)\n",
        v(&c.gyro_fit.sigma[0..6]),
        v(&c.gyro_fit.sigma[6..9]),
        v(&c.gyro_fit.sigma[9..12]),
        1.0 / c.gyro_weights.transition,
        1.0 / c.gyro_weights.static_interval,
    );
    out += &format!(
        "gyroscope correlations above 0.5: {}\n",
        strong(&c.gyro_fit.correlation, &GYRO_NAMES)
    );
    out += &format!(
        "residuals: static |a| spread σ {:.5} → {:.5} g, |1 − |a|| rms {:.5} → {:.5} g; gravity \
         direction carried by the gyro, rms error {:.3}° → {:.3}°\n",
        c.magnitude_std_g.before,
        c.magnitude_std_g.after,
        c.magnitude_rms_error_g.before,
        c.magnitude_rms_error_g.after,
        c.gravity_direction_rms_deg.before,
        c.gravity_direction_rms_deg.after
    );
    out
}

const GYRO_NAMES: [&str; 12] = [
    "γ_yz", "γ_zy", "γ_xz", "γ_xy", "γ_zx", "γ_yx", "s_x", "s_y", "s_z", "b_x", "b_y", "b_z",
];

/// The pairs of parameters whose fitted values are strongly correlated.
fn strong(corr: &[Vec<f64>], names: &[&str]) -> String {
    let mut out = Vec::new();
    for i in 0..corr.len() {
        for k in i + 1..corr.len() {
            if corr[i][k].abs() > 0.5 {
                out.push(format!("{}/{} {:+.2}", names[i], names[k], corr[i][k]));
            }
        }
    }
    if out.is_empty() {
        "none".into()
    } else {
        out.join(", ")
    }
}

/// One row per static interval: where it is, its magnitude and its gravity direction error.
fn residuals_csv(c: &Calibration) -> String {
    let mut out = String::from(
        "interval,start_s,end_s,samples,magnitude_before_g,magnitude_after_g,\
         gravity_direction_before_deg,gravity_direction_after_deg\n",
    );
    for (i, r) in c.residuals.iter().enumerate() {
        let (db, da) = match r.gravity_direction_deg {
            Some(d) => (format!("{:.4}", d.before), format!("{:.4}", d.after)),
            None => (String::new(), String::new()),
        };
        out += &format!(
            "{i},{:.3},{:.3},{},{:.6},{:.6},{db},{da}\n",
            r.start_s, r.end_s, r.samples, r.magnitude_g.before, r.magnitude_g.after
        );
    }
    out
}

fn json_line(c: &Calibration) -> serde_json::Value {
    let a = &c.imu.accel;
    let g = &c.imu.gyro;
    json!({
        "accel": {"misalignment": a.misalignment, "scale": a.scale, "bias": a.bias_g},
        "gyro": {"misalignment": g.misalignment, "scale": g.scale, "bias": g.bias_rad_s},
        "static_intervals": c.intervals.len(),
        "magnitude_std_g": {"before": c.magnitude_std_g.before, "after": c.magnitude_std_g.after},
        "magnitude_rms_error_g": {"before": c.magnitude_rms_error_g.before,
                                  "after": c.magnitude_rms_error_g.after},
        "gravity_direction_rms_deg": {"before": c.gravity_direction_rms_deg.before,
                                      "after": c.gravity_direction_rms_deg.after},
        "threshold_multiplier": c.multiplier,
        "gyro_model": c.gyro_model.name(),
        "gyro_held_out_deg": c.gyro_held_out_deg.as_ref().map(|h| h
            .iter()
            .map(|(m, e)| (m.name().to_string(), json!(e)))
            .collect::<serde_json::Map<_, _>>()),
        "gyro_full": {"misalignment": c.gyro_full.misalignment, "scale": c.gyro_full.scale,
                      "bias": c.gyro_full.bias_rad_s},
        "gyro_sigma": {"misalignment": &c.gyro_fit.sigma[0..6], "scale": &c.gyro_fit.sigma[6..9],
                       "bias": &c.gyro_fit.sigma[9..12]},
        "gyro_correlation": &c.gyro_fit.correlation,
        "accel_sigma": {"misalignment": &c.accel_fit.sigma[0..3], "scale": &c.accel_fit.sigma[3..6],
                        "bias": &c.accel_fit.sigma[6..9]},
    })
}
