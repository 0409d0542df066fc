//! `phil-demo`: the live demo. Starts the real co-processor service on loopback, drives a
//! simulated robot around the 2026 field, feeds its sensor reads through the real roboRIO client
//! over UDP, and scores the fused pose that comes back against the simulator's ground truth.

use std::collections::VecDeque;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Parser;

use phil_coproc::fusion::{DeadReckoning, DeadReckoningParams, Estimator};
use phil_rio::{Client, Config, ImuReading};
use phil_tools::coproc_process::{CoprocService, ServiceOptions, find_coproc_binary};
use phil_tools::sim::{SimConfig, SimFix, Simulator, VisionConfig, VisionSim, wrap_angle};
use phil_tools::stats::{percentile, rms};
use phil_wire::{DriveSample, ImuSample, Pose2d, SetPose, Stamp, VisionFix, imu_valid};

#[derive(Parser, Debug)]
#[command(
    name = "phil-demo",
    about = "Live demo: simulated robot → rio-client → UDP → co-processor service → fused pose back"
)]
struct Args {
    /// How long to drive, in seconds (an FRC match is 150 s).
    #[arg(long, default_value_t = 150.0)]
    duration: f64,
    /// Robot loop rate: how often sensors are read and fed.
    #[arg(long, default_value_t = 100.0)]
    rate_hz: f64,
    /// Simulator seed (noise, slip, bias drift).
    #[arg(long, default_value_t = 2026)]
    seed: u64,
    /// Team number the client and service use.
    #[arg(long, default_value_t = 9999)]
    team: u16,
    /// Print one JSON object with the results as the last line.
    #[arg(long)]
    json: bool,
    /// Show the co-processor service's own log lines.
    #[arg(long)]
    verbose: bool,
    /// Drive without camera fixes (wheels and gyro only).
    #[arg(long)]
    no_vision: bool,
    /// Path to the phil-coproc binary (default: next to this one).
    #[arg(long)]
    coproc_bin: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("phil-demo: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// What the demo measured.
struct Results {
    duration_s: f64,
    samples_sent: u64,
    drive_samples_sent: u64,
    poses_received: u64,
    poses_lost: u64,
    e2e_us: Vec<f64>,
    /// Sensor read → pose published by the fusion process (the rest is the way back).
    to_fusion_us: Vec<f64>,
    pos_err_m: Vec<f64>,
    yaw_err_rad: Vec<f64>,
    final_error_m: f64,
    /// The same readings through plain dead reckoning (wheels + gyro), run here in-process.
    baseline_pos_err_m: Vec<f64>,
    baseline_yaw_err_rad: Vec<f64>,
    vision_fixes_sent: u64,
    vision_outliers_sent: u64,
    offset_us: i64,
    rtt_us: Option<u32>,
}

fn run(args: &Args) -> anyhow::Result<()> {
    if !(args.duration > 0.0 && args.rate_hz > 0.0 && args.rate_hz <= 1000.0) {
        bail!("--duration must be > 0 and --rate-hz in (0, 1000]");
    }
    let binary = match &args.coproc_bin {
        Some(p) => p.clone(),
        None => find_coproc_binary()?,
    };
    let mut options = ServiceOptions::unique("demo", args.team)?;
    options.inherit_stderr = args.verbose;
    eprintln!(
        "phil-demo: starting the co-processor service ({}, instance {}, udp 127.0.0.1:{})",
        binary.display(),
        options.instance,
        options.port
    );
    let mut service = CoprocService::start(&binary, options)?;
    let client = Client::start(Config::for_team(args.team as u32)?.with_coproc(service.addr))
        .context("starting the roboRIO client")?;

    // The gateway answers time sync once it is up; until then samples would be dropped.
    let t0 = Instant::now();
    while !client.status().clock_synced {
        if !service.is_running() {
            bail!(
                "the co-processor service exited during start-up (run with --verbose to see why)"
            );
        }
        if t0.elapsed() > Duration::from_secs(10) {
            bail!("the co-processor service did not answer time sync within 10 s");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    eprintln!(
        "phil-demo: clock synced in {} ms; driving for {:.0} s at {:.0} Hz",
        t0.elapsed().as_millis(),
        args.duration,
        args.rate_hz
    );

    let results = drive(args, &client)?;
    let status = client.status();
    client.close();
    service.stop(Duration::from_secs(5));
    report(args, &results, &status);
    Ok(())
}

fn drive(args: &Args, client: &Client) -> anyhow::Result<Results> {
    let mut sim = Simulator::new(SimConfig {
        seed: args.seed,
        ..SimConfig::default()
    });
    let dt_s = 1.0 / args.rate_hz;
    let ticks = (args.duration * args.rate_hz).round() as u64;
    client.set_pose(sim.start_pose(), None);
    let mut baseline = DeadReckoning::new(DeadReckoningParams::default());
    baseline.on_set_pose(&SetPose {
        stamp: Stamp::robot(client.now_us()),
        pose: sim.start_pose(),
    });
    let mut vision = (!args.no_vision).then(|| VisionSim::new(VisionConfig::default()));
    // Fixes exposed but not yet "processed": (fix, exposure time on the robot clock).
    let mut pending: VecDeque<(SimFix, u64)> = VecDeque::new();

    // Truth by feed time (robot clock), to score each pose at the instant it describes.
    let mut truth_log: VecDeque<(u64, Pose2d)> = VecDeque::with_capacity(4096);
    let mut r = Results {
        duration_s: 0.0,
        samples_sent: 0,
        drive_samples_sent: 0,
        poses_received: 0,
        poses_lost: 0,
        e2e_us: Vec::with_capacity(ticks as usize),
        to_fusion_us: Vec::with_capacity(ticks as usize),
        pos_err_m: Vec::with_capacity(ticks as usize),
        yaw_err_rad: Vec::with_capacity(ticks as usize),
        final_error_m: f64::NAN,
        baseline_pos_err_m: Vec::with_capacity(ticks as usize),
        baseline_yaw_err_rad: Vec::with_capacity(ticks as usize),
        vision_fixes_sent: 0,
        vision_outliers_sent: 0,
        offset_us: 0,
        rtt_us: None,
    };
    let mut last_seq = None;
    let start = Instant::now();
    let mut next_progress = start;

    let mut score = |client: &Client, truth_log: &VecDeque<(u64, Pose2d)>, r: &mut Results| {
        let Some(p) = client.latest_pose() else {
            return;
        };
        if last_seq == Some(p.seq) {
            return;
        }
        last_seq = Some(p.seq);
        r.e2e_us
            .push(p.received_robot_us.saturating_sub(p.t_robot_us) as f64);
        r.to_fusion_us
            .push(p.published_robot_us.saturating_sub(p.t_robot_us) as f64);
        if let Some(truth) = truth_at(truth_log, p.t_robot_us) {
            let e = (p.pose.x_m - truth.x_m).hypot(p.pose.y_m - truth.y_m);
            r.pos_err_m.push(e);
            r.yaw_err_rad
                .push(wrap_angle(p.pose.yaw_rad - truth.yaw_rad));
            r.final_error_m = e;
        }
    };

    // The robot-clock instant the simulator has been advanced to.
    let mut sim_t_us = client.now_us();
    for k in 1..=ticks {
        let deadline = start + Duration::from_secs_f64(k as f64 * dt_s);
        // Score the pose from the previous tick's reads, then wait for this tick.
        score(client, &truth_log, &mut r);
        if let Some(wait) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        // A real robot reads its sensors when its loop runs: a late loop reads the motion of a
        // longer interval, and a loop catching up reads almost none. So the simulated robot
        // moves by the robot-clock time that really passed since the last read, not by a fixed
        // tick (which would put 10 ms of motion between stamps microseconds apart).
        let t_us = client.now_us();
        let reads = sim.step(t_us.saturating_sub(sim_t_us) as f64 * 1e-6);
        sim_t_us = t_us;
        let imu = ImuReading {
            yaw_rad: Some(reads.yaw_rad),
            rate_rad_s: Some(reads.rate_rad_s),
            accel_m_s2: Some(reads.accel_m_s2),
            temperature_c: None,
        };
        client.feed(Some(t_us), Some(&imu), Some(&reads.drive));
        r.samples_sent += 2;
        r.drive_samples_sent += 1;

        // Camera: expose now, deliver when the (simulated) pipeline is done with the frame.
        if let Some(v) = vision.as_mut()
            && let Some(fix) = v.capture(sim.time_s(), sim.truth().pose)
        {
            pending.push_back((fix, t_us));
        }
        while let Some((fix, exposure_us)) = pending.front().copied() {
            if fix.deliver_at_s > sim.time_s() {
                break;
            }
            pending.pop_front();
            let (sxy, syaw) = (
                fix.sigma_xy_m * fix.sigma_xy_m,
                fix.sigma_yaw_rad * fix.sigma_yaw_rad,
            );
            client.feed_vision(&VisionFix {
                stamp: Stamp::robot(exposure_us),
                camera_id: 0,
                tags_used: 2,
                pose: fix.pose,
                covariance: [sxy, 0.0, 0.0, 0.0, sxy, 0.0, 0.0, 0.0, syaw],
                ambiguity: 0.0,
            });
            r.samples_sent += 1;
            r.vision_fixes_sent += 1;
            r.vision_outliers_sent += fix.is_outlier as u64;
        }

        // Baseline: the same wheel and gyro readings, dead reckoned.
        baseline.on_imu(&ImuSample {
            stamp: Stamp::robot(t_us),
            valid: imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL,
            yaw_rad: reads.yaw_rad,
            rate_rad_s: reads.rate_rad_s,
            accel_m_s2: reads.accel_m_s2,
            temperature_c: 0.0,
        });
        if let Some(b) = baseline.on_drive(&DriveSample {
            stamp: Stamp::robot(t_us),
            reading: reads.drive,
        }) {
            let truth = sim.truth().pose;
            r.baseline_pos_err_m
                .push((b.pose.x_m - truth.x_m).hypot(b.pose.y_m - truth.y_m));
            r.baseline_yaw_err_rad
                .push(wrap_angle(b.pose.yaw_rad - truth.yaw_rad));
        }
        if truth_log.len() == truth_log.capacity() {
            truth_log.pop_front();
        }
        truth_log.push_back((t_us, sim.truth().pose));

        if Instant::now() >= next_progress {
            next_progress += Duration::from_secs(1);
            progress(client, &sim, &r, args.duration);
        }
    }
    // Let the last poses arrive.
    std::thread::sleep(Duration::from_millis(100));
    score(client, &truth_log, &mut r);
    eprintln!();

    let s = client.status();
    r.duration_s = start.elapsed().as_secs_f64();
    r.poses_received = s.poses_received;
    r.poses_lost = s.poses_lost;
    r.offset_us = s.offset_us;
    r.rtt_us = s.rtt_us;
    Ok(r)
}

/// The logged truth nearest to `t_us` (poses describe the instant of a drive sample we fed).
fn truth_at(log: &VecDeque<(u64, Pose2d)>, t_us: u64) -> Option<Pose2d> {
    let i = log.partition_point(|(t, _)| *t < t_us);
    let candidates = [i.checked_sub(1), Some(i)];
    candidates
        .into_iter()
        .flatten()
        .filter_map(|j| log.get(j))
        .min_by_key(|(t, _)| t.abs_diff(t_us))
        .filter(|(t, _)| t.abs_diff(t_us) < 5_000)
        .map(|(_, p)| *p)
}

fn progress(client: &Client, sim: &Simulator, r: &Results, duration_s: f64) {
    let s = client.status();
    let err = r.pos_err_m.last().copied().unwrap_or(f64::NAN);
    let p50 = percentile(&mut r.e2e_us.clone(), 50.0).unwrap_or(f64::NAN);
    eprint!(
        "\r  t {:5.1}/{:.0} s  poses {:6}  lost {:3}  err {:5.3} m  e2e p50 {:4.0} µs  {}   ",
        sim.time_s(),
        duration_s,
        s.poses_received,
        s.poses_lost,
        err,
        p50,
        if s.connected {
            "connected"
        } else {
            "DISCONNECTED"
        }
    );
    let _ = std::io::stderr().flush();
}

fn report(args: &Args, r: &Results, status: &phil_rio::Status) {
    let mut e2e = r.e2e_us.clone();
    let p50 = percentile(&mut e2e, 50.0).unwrap_or(f64::NAN);
    let p99 = percentile(&mut e2e, 99.0).unwrap_or(f64::NAN);
    let max = percentile(&mut e2e, 100.0).unwrap_or(f64::NAN);
    let mut to_fusion = r.to_fusion_us.clone();
    let f50 = percentile(&mut to_fusion, 50.0).unwrap_or(f64::NAN);
    let f99 = percentile(&mut to_fusion, 99.0).unwrap_or(f64::NAN);
    let pos_rmse = rms(&r.pos_err_m).unwrap_or(f64::NAN);
    let pos_max = r.pos_err_m.iter().copied().fold(0.0, f64::max);
    let yaw_rmse_deg = rms(&r.yaw_err_rad).unwrap_or(f64::NAN).to_degrees();
    let ratio = r.poses_received as f64 / r.drive_samples_sent.max(1) as f64;

    eprintln!("phil-demo: {:.1} s on the 2026 field", r.duration_s);
    eprintln!(
        "  samples sent      {} ({} drive)   poses received {} ({:.1} %), lost {}",
        r.samples_sent,
        r.drive_samples_sent,
        r.poses_received,
        100.0 * ratio,
        r.poses_lost
    );
    eprintln!(
        "  end-to-end        p50 {p50:.0} µs  p99 {p99:.0} µs  max {max:.0} µs (sensor read → fused pose back at the robot)"
    );
    eprintln!("                    of which read → fused: p50 {f50:.0} µs  p99 {f99:.0} µs");
    eprintln!(
        "  position error    rmse {pos_rmse:.3} m  max {pos_max:.3} m  final {:.3} m",
        r.final_error_m
    );
    eprintln!("  heading error     rmse {yaw_rmse_deg:.2}°");
    let b_rmse = rms(&r.baseline_pos_err_m).unwrap_or(f64::NAN);
    let b_max = r.baseline_pos_err_m.iter().copied().fold(0.0, f64::max);
    let b_final = r.baseline_pos_err_m.last().copied().unwrap_or(f64::NAN);
    let b_yaw = rms(&r.baseline_yaw_err_rad)
        .unwrap_or(f64::NAN)
        .to_degrees();
    eprintln!(
        "  dead reckoning    rmse {b_rmse:.3} m  max {b_max:.3} m  final {b_final:.3} m  heading {b_yaw:.2}° (same readings, no camera)"
    );
    eprintln!(
        "  camera fixes      {} sent ({} deliberately wrong){}",
        r.vision_fixes_sent,
        r.vision_outliers_sent,
        if args.no_vision { ", vision off" } else { "" }
    );
    eprintln!(
        "  clock             offset {} µs ± {} µs, best rtt {} µs, sends failed {}",
        r.offset_us,
        status.offset_uncertainty_us,
        r.rtt_us
            .map(|v| v.to_string())
            .unwrap_or_else(|| "-".into()),
        status.send_errors
    );
    if args.json {
        let json = serde_json::json!({
            "samples_sent": r.samples_sent,
            "drive_samples_sent": r.drive_samples_sent,
            "poses_received": r.poses_received,
            "poses_lost": r.poses_lost,
            "e2e_latency_us": { "p50": p50, "p99": p99, "max": max },
            "to_fusion_latency_us": { "p50": f50, "p99": f99 },
            "position_rmse_m": pos_rmse,
            "position_max_m": pos_max,
            "final_error_m": r.final_error_m,
            "heading_rmse_deg": yaw_rmse_deg,
            "duration_s": r.duration_s,
            "baseline": {
                "position_rmse_m": b_rmse,
                "position_max_m": b_max,
                "final_error_m": b_final,
                "heading_rmse_deg": b_yaw,
            },
            "vision_fixes_sent": r.vision_fixes_sent,
            "vision_outliers_sent": r.vision_outliers_sent,
            "clock_offset_us": r.offset_us,
            "rate_hz": args.rate_hz,
            "seed": args.seed,
        });
        println!("{json}");
    }
}
