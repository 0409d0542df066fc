//! phil-calibrate-imu-live: the guided IMU calibration on a connected robot. Prints the pose
//! sequence, takes the IMU samples the service receives from the robot (its `imu` topic, robot
//! axes) with a live progress line, and when enough orientations were held fits the
//! calibration (`phil_calibrate_imu`) and writes the file the service's `[imu]` section loads.
//!
//! Here rather than in `tools/calibrate-imu` because it subscribes through phil-coproc's ipc;
//! the fitting stays in the light crate.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;
use phil_calibrate_imu::{Options, Sample, calibrate, guide};
use phil_coproc::ipc;
use phil_fusion::imu_calibration::STANDARD_GRAVITY_M_S2;

#[derive(Parser, Debug)]
#[command(
    name = "phil-calibrate-imu-live",
    about = "Guided IMU calibration of a connected robot: instructions, a live progress line, \
             then the calibration file for the service's [imu] section"
)]
struct Args {
    /// The service instance (its config's `instance`).
    #[arg(long, default_value = "default")]
    instance: String,
    /// Write the calibration file (TOML) here.
    #[arg(long, default_value = "imu-calibration.toml")]
    out: PathBuf,
    /// Length of the initial still period, seconds.
    #[arg(long, default_value_t = 30.0)]
    init_s: f64,
    /// The IMU's sample rate, Hz (sizes the live detector's window).
    #[arg(long, default_value_t = 100.0)]
    rate_hz: f64,
    /// Give up (and fit what there is) after this long, seconds.
    #[arg(long, default_value_t = 600.0)]
    max_s: f64,
    /// Stop once this many orientations were held (default: the paper's 36).
    #[arg(long, default_value_t = guide::TARGET_ORIENTATIONS)]
    orientations: usize,
}

fn main() -> ExitCode {
    match run(&Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("phil-calibrate-imu-live: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: &Args) -> Result<()> {
    let opts = Options {
        init_s: args.init_s,
        ..Options::default()
    };
    print!("{}", guide::instructions(&opts));
    let node = ipc::create_node(&args.instance, "calibrate-imu")?;
    let imu = ipc::subscriber(&node, &args.instance, &ipc::IMU)?;
    let mut progress =
        guide::Progress::new(opts.clone(), args.rate_hz).with_target(args.orientations);
    let mut samples: Vec<Sample> = Vec::new();
    let (started, mut printed) = (Instant::now(), Instant::now());
    let mut done_at: Option<f64> = None;
    loop {
        while let Some(s) = imu.receive().context("receiving imu")? {
            let Some(s) = Sample::from_imu(&s, STANDARD_GRAVITY_M_S2) else {
                continue;
            };
            // The topic's history may repeat what was already taken.
            if samples.last().is_some_and(|l| s.t_s <= l.t_s) {
                continue;
            }
            progress.push(&s);
            samples.push(s);
        }
        if printed.elapsed() > Duration::from_millis(250) {
            print!("\r{:<80}", progress.line());
            let _ = std::io::stdout().flush();
            printed = Instant::now();
        }
        // Enough orientations, and the last one held for its full time: stop.
        if progress.done() {
            let t = samples.last().map(|s| s.t_s).unwrap_or(0.0);
            if t - *done_at.get_or_insert(t) >= 2.0 {
                break;
            }
        }
        if started.elapsed().as_secs_f64() > args.max_s {
            println!();
            println!("time is up ({} s)", args.max_s);
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    println!("\r{:<80}", progress.line());
    if samples.is_empty() {
        bail!(
            "no IMU samples with accelerometer and gyro arrived on instance {:?}",
            args.instance
        );
    }
    let cal = calibrate(&samples, &opts)?;
    println!(
        "{} samples, {} static intervals; accel scale {:?}, gyro scale {:?}; static |a| spread σ \
         {:.5} → {:.5} g; gravity direction carried by the gyro {:.3}° → {:.3}°",
        samples.len(),
        cal.intervals.len(),
        cal.imu.accel.scale,
        cal.imu.gyro.scale,
        cal.magnitude_std_g.before,
        cal.magnitude_std_g.after,
        cal.gravity_direction_rms_deg.before,
        cal.gravity_direction_rms_deg.after
    );
    let body = format!(
        "# IMU calibration by phil-calibrate-imu-live (instance {:?}), fitted on the samples the\n\
         # service received: robot axes, so robot_from_sensor is the identity.\n{}",
        args.instance,
        cal.imu.to_toml_string()
    );
    std::fs::write(&args.out, body)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    println!("calibration: {}", args.out.display());
    Ok(())
}
