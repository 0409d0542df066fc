//! `phil-demo`: the live demo. Starts the real co-processor service on loopback, drives a
//! simulated robot (swerve by default, `--drive differential`) around the 2026 field, feeds its
//! sensor reads through the real roboRIO client over UDP, and scores the fused pose that comes
//! back against the simulator's ground truth.
//!
//! Camera fixes, by default, come from the service's own camera process: a `synthetic` camera
//! renders the field's tags from the robot's true pose (which the demo publishes on `sim/truth`
//! every tick), detects them and solves the pose exactly as it would on a live camera, and
//! publishes the fixes to fusion over iceoryx2. `--simulated-fixes` instead feeds noisy fixes
//! made up from the truth through the roboRIO client (the previous demo); `--no-vision` has none.

use std::collections::VecDeque;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Parser;

use phil_coproc::camera::sim_truth::TruthPublisher;
use phil_coproc::{affinity, ipc};
use phil_fusion::{DeadReckoning, DeadReckoningParams, Estimator, angle};
use phil_rio::{Client, Config, ImuReading};
use phil_tools::coproc_process::{CoprocService, ServiceOptions, find_coproc_binary};
use phil_tools::host_canary::{ComputeStalls, HostCanary, WakeupLateness};
use phil_tools::sim::{
    Drivetrain, Readings, SimConfig, SimFix, Simulator, VisionConfig, VisionSim,
};
use phil_tools_common::stats::{percentile, rms};
use phil_wire::{
    DriveSample, ImuSample, Pose2d, SetPose, Stamp, VisionFix, health_flags, imu_valid,
};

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
    /// The simulated robot's drivetrain: swerve (four modules, fed as module states) or
    /// differential (left and right wheel distances).
    #[arg(long, value_enum, default_value_t = Drive::Swerve)]
    drive: Drive,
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
    /// Feed made-up camera fixes (truth plus noise and outliers) through the roboRIO client
    /// instead of running the synthetic camera in the service.
    #[arg(long, conflicts_with = "no_vision")]
    simulated_fixes: bool,
    /// Frame rate of the service's synthetic camera.
    #[arg(long, default_value_t = 30.0)]
    camera_fps: f64,
    /// Where the simulated robot (this process, and the roboRIO client's threads) runs: "auto"
    /// puts it on the service's pose-path core (`[supervisor] pipeline_core`), "off" lets the
    /// kernel choose, or a core number. A real robot is another computer; on one machine, a
    /// robot on another core makes every datagram a cross-core wake-up, which on a VM can cost
    /// milliseconds and would be measured as phil's latency.
    #[arg(long, default_value = "auto")]
    robot_core: phil_coproc::affinity::PipelineCore,
    /// The cores the whole service may use (`[supervisor] cores`), e.g. `1,2,3`: the service on
    /// the controller itself, with the robot's core left to robot code (pair with
    /// `--robot-core 0`). Default: every core.
    #[arg(long, value_delimiter = ',')]
    service_cores: Vec<usize>,
    /// The service's nice value (`[supervisor] nice`); 5 on a controller running robot code.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    service_nice: i32,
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

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Drive {
    Swerve,
    Differential,
}

impl Drive {
    fn drivetrain(self) -> Drivetrain {
        match self {
            Drive::Swerve => Drivetrain::Swerve,
            Drive::Differential => Drivetrain::Differential,
        }
    }
}

/// The simulated robot of this run.
fn sim_config(args: &Args) -> SimConfig {
    SimConfig {
        seed: args.seed,
        drive: args.drive.drivetrain(),
        ..SimConfig::default()
    }
}

/// The service's `[drive]` section: the simulated robot's geometry, so fusion's kinematics are
/// the robot's whichever drivetrain it has.
fn drive_toml(sim: &SimConfig) -> String {
    format!(
        "\n[drive]\ntrack_width_m = {:?}\nmodule_positions_m = {:?}\n",
        sim.track_width_m, sim.module_positions_m
    )
}

/// What the demo measured.
struct Results {
    /// Cores the simulated robot ran on (`None`: wherever the kernel put it).
    robot_cores: Option<Vec<usize>>,
    /// The machine's own wake-up lateness over the run ([`HostCanary`]).
    host: Option<(WakeupLateness, ComputeStalls)>,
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
    /// The gateway's last health said it holds the co-processor's CPUs out of deep idle.
    cpus_held_awake: bool,
    camera: CameraTotals,
    /// CPU time (user + system) of this process and of the service (all its processes), s.
    cpu_demo_s: f64,
    cpu_service_s: f64,
}

/// What the camera process and fusion reported over iceoryx2.
#[derive(Default)]
struct CameraTotals {
    /// Frames the camera process processed (one `camera/detections` record each); these totals,
    /// like fusion's, include the warm-up before the run.
    frames: u64,
    /// Of those, before the run started (for the frame rate over the run).
    frames_before_run: u64,
    /// Of those, with a fix published to fusion.
    fixes_published: u64,
    multi_tag_fixes: u64,
    /// Exposure → record published, per frame, µs.
    latency_us: Vec<f64>,
    /// Fusion's own totals.
    fusion: phil_wire::FusionCounters,
}

/// Which camera fixes the demo drives with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Vision {
    /// The service's synthetic camera through the camera process.
    Camera,
    /// Made-up fixes fed through the roboRIO client.
    Simulated,
    Off,
}

impl Vision {
    fn of(args: &Args) -> Self {
        if args.no_vision {
            Vision::Off
        } else if args.simulated_fixes {
            Vision::Simulated
        } else {
            Vision::Camera
        }
    }

    fn name(self) -> &'static str {
        match self {
            Vision::Camera => "camera",
            Vision::Simulated => "simulated",
            Vision::Off => "off",
        }
    }
}

/// The demo robot's camera: a typical 640x480 FRC camera with a 70 deg lens, at the front,
/// 0.45 m up, tilted up 15 deg, rendering the 2026 field.
fn camera_toml(fps: f64) -> String {
    format!(
        r#"[[camera]]
name = "front"
source = "synthetic"
width_px = 640
height_px = 480
fps = {fps}
field = "2026-welded"
mount_translation_m = [0.25, 0.0, 0.45]
mount_rotation_rad = [0.0, -0.2618, 0.0]

[camera.synthetic]
hfov_deg = 70.0
blur_sigma_px = 0.5
read_noise_dn = 2.0
"#
    )
}

/// CPU time of this process, and of the children it waited for (the service tree), s.
fn cpu_times_s() -> (f64, f64) {
    let get = |who| {
        // SAFETY: getrusage writes into the struct we pass.
        let mut u: libc::rusage = unsafe { std::mem::zeroed() };
        if unsafe { libc::getrusage(who, &mut u) } != 0 {
            return f64::NAN;
        }
        let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
        t(u.ru_utime) + t(u.ru_stime)
    };
    (get(libc::RUSAGE_SELF), get(libc::RUSAGE_CHILDREN))
}

fn run(args: &Args) -> anyhow::Result<()> {
    if !(args.duration > 0.0 && args.rate_hz > 0.0 && args.rate_hz <= 1000.0) {
        bail!("--duration must be > 0 and --rate-hz in (0, 1000]");
    }
    if !(args.camera_fps > 0.0 && args.camera_fps <= 240.0) {
        bail!("--camera-fps must be in (0, 240]");
    }
    let vision = Vision::of(args);
    let binary = match &args.coproc_bin {
        Some(p) => p.clone(),
        None => find_coproc_binary()?,
    };
    let mut options = ServiceOptions::unique("demo", args.team)?;
    options.inherit_stderr = args.verbose;
    if vision == Vision::Camera {
        options.extra_toml = camera_toml(args.camera_fps);
    }
    options.extra_toml.push_str(&drive_toml(&sim_config(args)));
    if !args.service_cores.is_empty() || args.service_nice != 0 {
        options.extra_toml.push_str(&format!(
            "\n[supervisor]\ncores = {:?}\nnice = {}\n",
            args.service_cores, args.service_nice
        ));
    }
    eprintln!(
        "phil-demo: starting the co-processor service ({}, instance {}, udp 127.0.0.1:{})",
        binary.display(),
        options.instance,
        options.port
    );
    let mut service = CoprocService::start(&binary, options)?;
    // After the service started (it keeps the full set of cores), before the client's threads
    // start (they inherit this thread's placement).
    let robot_cores = match affinity::apply(args.robot_core, affinity::Placement::PosePath) {
        Ok(cores) => cores,
        Err(e) => {
            eprintln!("phil-demo: {e:#}; the robot runs wherever the kernel puts it");
            None
        }
    };
    let client = Client::start(Config::for_team(args.team as u32)?.with_coproc(service.addr))
        .context("starting the roboRIO client")?;
    // Beside the robot, on its cores: how late this machine wakes a sleeping thread.
    let canary = HostCanary::start().context("starting the host wake-up canary")?;
    // The robot's own work after each feed (the simulator's bookkeeping) runs on a roboRIO on a
    // real robot; here it would share the pose path's core with the samples just fed and be
    // measured as phil's latency. So this thread (not the client's, started above) gives way to
    // every other thread: the pose goes through first. (A second wake-up per tick, to do the
    // bookkeeping mid-period instead, made the tail worse on the development VM.)
    if let Err(e) = phil_tools::priority::set_calling_thread_sched_idle() {
        eprintln!(
            "phil-demo: cannot lower the robot thread's priority ({e}); its bookkeeping may add \
             to the latency"
        );
    }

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

    let mut results = drive(args, vision, &service.options.instance, &client)?;
    results.host = canary.finish();
    let status = client.status();
    let service_survived = service.is_running();
    client.close();
    service.stop(Duration::from_secs(5));
    (results.cpu_demo_s, results.cpu_service_s) = cpu_times_s();
    results.robot_cores = robot_cores;
    report(args, vision, &results, &status);
    verdict(service_survived, &results)
}

/// The share of drive samples that must come back as poses for a run to count as healthy.
const MIN_POSE_RATIO: f64 = 0.9;

/// A run whose service died, or whose poses stopped coming, is a failure, whatever its RMSE.
fn verdict(service_survived: bool, r: &Results) -> anyhow::Result<()> {
    if !service_survived {
        bail!(
            "the co-processor service exited during the run ({} poses for {} drive samples); \
             run with --verbose to see why",
            r.poses_received,
            r.drive_samples_sent
        );
    }
    let ratio = r.poses_received as f64 / r.drive_samples_sent.max(1) as f64;
    if ratio < MIN_POSE_RATIO {
        bail!(
            "poses stopped arriving: {} poses for {} drive samples ({:.0} %, below {:.0} %)",
            r.poses_received,
            r.drive_samples_sent,
            100.0 * ratio,
            100.0 * MIN_POSE_RATIO
        );
    }
    Ok(())
}

fn drive(args: &Args, mode: Vision, instance: &str, client: &Client) -> anyhow::Result<Results> {
    let sim_cfg = sim_config(args);
    let mut baseline = DeadReckoning::new(DeadReckoningParams {
        track_width_m: sim_cfg.track_width_m,
        module_positions_m: sim_cfg.module_positions_m.clone(),
        ..DeadReckoningParams::default()
    });
    let mut sim = Simulator::new(sim_cfg);
    let dt_s = 1.0 / args.rate_hz;
    let ticks = (args.duration * args.rate_hz).round() as u64;
    client.set_pose(sim.start_pose(), None);
    baseline.on_set_pose(&SetPose {
        stamp: Stamp::robot(client.now_us()),
        pose: sim.start_pose(),
    });
    let mut vision = (mode == Vision::Simulated).then(|| VisionSim::new(VisionConfig::default()));
    // The synthetic camera's truth, and what the camera process and fusion report.
    let truth_out = match mode {
        Vision::Camera => Some(TruthPublisher::new(instance).context("publishing sim/truth")?),
        _ => None,
    };
    let node = ipc::create_node(instance, "demo")?;
    let records = ipc::subscriber(&node, instance, &ipc::TAG_DETECTIONS)?;
    let fusion_counters = ipc::subscriber(&node, instance, &ipc::FUSION_COUNTERS)?;
    let mut camera = CameraTotals::default();
    let drain = |camera: &mut CameraTotals| {
        while let Ok(Some(m)) = records.receive() {
            camera.frames += 1;
            camera.fixes_published += m.has_fix as u64;
            camera.multi_tag_fixes += (m.has_fix && m.fix.tags_used >= 2) as u64;
            camera
                .latency_us
                .push(m.published_coproc_us.saturating_sub(m.stamp.t_us) as f64);
        }
        while let Ok(Some(c)) = fusion_counters.receive() {
            camera.fusion = *c;
        }
    };
    // Fixes exposed but not yet "processed": (fix, exposure time on the robot clock).
    let mut pending: VecDeque<(SimFix, u64)> = VecDeque::new();

    // Truth by feed time (robot clock), to score each pose at the instant it describes.
    let mut truth_log: VecDeque<(u64, Pose2d)> = VecDeque::with_capacity(4096);
    let mut r = Results {
        robot_cores: None,
        host: None,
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
        cpus_held_awake: false,
        camera: CameraTotals::default(),
        cpu_demo_s: f64::NAN,
        cpu_service_s: f64::NAN,
    };
    // Time sync only proves the gateway is up; on a loaded machine fusion and publish may still
    // be starting. The robot stands at its start (as it does, disabled, before a match), its
    // reads fed every 10 ms, until a fused pose comes back; then the run starts.
    let warm_up = Instant::now();
    while client.latest_pose().is_none() {
        if warm_up.elapsed() > Duration::from_secs(15) {
            bail!("no fused pose came back within 15 s of time sync");
        }
        let reads = sim.step(0.0);
        let t_us = client.now_us();
        let imu = imu_reading(&reads);
        client.feed(Some(t_us), Some(&imu), Some(&reads.drive));
        if let Some(t) = &truth_out {
            t.publish(t_us, sim.truth().pose)?;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    drain(&mut camera);
    camera.frames_before_run = camera.frames;
    let mut last_seq = client.latest_pose().map(|p| p.seq);
    let before = client.status();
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
                .push(angle::wrap(p.pose.yaw_rad - truth.yaw_rad));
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
        let imu = imu_reading(&reads);
        client.feed(Some(t_us), Some(&imu), Some(&reads.drive));
        r.samples_sent += 2;
        r.drive_samples_sent += 1;
        // The synthetic camera renders from where the robot really is at this read (same host:
        // the robot clock is the co-processor's `CLOCK_MONOTONIC`).
        if let Some(t) = &truth_out {
            t.publish(t_us, sim.truth().pose)?;
        }
        drain(&mut camera);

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
                .push(angle::wrap(b.pose.yaw_rad - truth.yaw_rad));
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
    // Let the last poses (and fusion's counters) arrive.
    std::thread::sleep(Duration::from_millis(300));
    score(client, &truth_log, &mut r);
    drain(&mut camera);
    r.camera = camera;
    eprintln!();

    let s = client.status();
    r.duration_s = start.elapsed().as_secs_f64();
    r.poses_received = s.poses_received - before.poses_received;
    r.poses_lost = s.poses_lost - before.poses_lost;
    r.offset_us = s.offset_us;
    r.rtt_us = s.rtt_us;
    r.cpus_held_awake = s
        .health
        .is_some_and(|h| h.flags & health_flags::CPUS_HELD_AWAKE != 0);
    Ok(r)
}

/// The simulated IMU's reads as the robot feeds them (no temperature sensor).
fn imu_reading(reads: &Readings) -> ImuReading {
    ImuReading {
        yaw_rad: Some(reads.yaw_rad),
        rate_rad_s: Some(reads.rate_rad_s),
        accel_m_s2: Some(reads.accel_m_s2),
        temperature_c: None,
    }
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

fn report(args: &Args, vision: Vision, r: &Results, status: &phil_rio::Status) {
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
    let sim = sim_config(args);
    match sim.drive {
        Drivetrain::Swerve => eprintln!(
            "  drive             swerve: {} modules at {:?} m, fed as module states (--drive)",
            sim.module_positions_m.len(),
            sim.module_positions_m
        ),
        Drivetrain::Differential => eprintln!(
            "  drive             differential: track {} m, fed as wheel distances (--drive)",
            sim.track_width_m
        ),
    }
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
    if let Some((h, c)) = &r.host {
        eprintln!(
            "                    this machine: 10 ms sleeps woke p50 {:.0} µs, p99 {:.0} µs late, \
             {} of {} over 1 ms;",
            h.p50_us, h.p99_us, h.over_1ms, h.wakeups
        );
        eprintln!(
            "                    {:.0} µs of plain computation after each took p50 {:.0} µs, \
             p99 {:.0} µs, {} of {} over 1 ms",
            c.work_us, c.p50_us, c.p99_us, c.over_1ms, c.runs
        );
    }
    eprintln!(
        "                    robot on {} (--robot-core)",
        match &r.robot_cores {
            Some(c) => format!("core {c:?}, with the service's pose path"),
            None => "any core".to_string(),
        }
    );
    eprintln!(
        "                    co-processor CPUs {} (gateway.keep_cpus_awake)",
        if r.cpus_held_awake {
            "held out of deep idle while streaming"
        } else {
            "free to idle deeply"
        }
    );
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
    let c = &r.camera;
    let camera_fps = (c.frames - c.frames_before_run) as f64 / r.duration_s.max(1e-3);
    let mut cam_latency = c.latency_us.clone();
    let cam_p50 = percentile(&mut cam_latency, 50.0).unwrap_or(f64::NAN);
    let cam_p99 = percentile(&mut cam_latency, 99.0).unwrap_or(f64::NAN);
    match vision {
        Vision::Camera => eprintln!(
            "  camera            {} frames ({camera_fps:.1} fps), {} fixes published ({} multi-tag), \
             exposure→fix p50 {:.1} ms p99 {:.1} ms",
            c.frames,
            c.fixes_published,
            c.multi_tag_fixes,
            cam_p50 / 1e3,
            cam_p99 / 1e3
        ),
        Vision::Simulated => eprintln!(
            "  camera fixes      {} simulated fixes sent ({} deliberately wrong)",
            r.vision_fixes_sent, r.vision_outliers_sent
        ),
        Vision::Off => eprintln!("  camera fixes      vision off"),
    }
    let f = &c.fusion;
    eprintln!(
        "  fusion            vision fixes {} received, {} accepted, {} rejected, {} too old",
        f.vision_received, f.vision_accepted, f.vision_rejected, f.vision_too_old
    );
    eprintln!(
        "  cpu               demo {:.1} s, service {:.1} s ({:.0} % of one core over the run)",
        r.cpu_demo_s,
        r.cpu_service_s,
        100.0 * r.cpu_service_s / r.duration_s.max(1e-3)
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
            "drive": sim.drive.name(),
            "baseline": {
                "position_rmse_m": b_rmse,
                "position_max_m": b_max,
                "final_error_m": b_final,
                "heading_rmse_deg": b_yaw,
            },
            "vision_fixes_sent": r.vision_fixes_sent,
            "vision_outliers_sent": r.vision_outliers_sent,
            "vision_source": vision.name(),
            "robot_cores": r.robot_cores,
            "coproc_cpus_held_awake": r.cpus_held_awake,
            "host_wakeup_late": r.host.map(|h| h.0),
            "host_compute_stalls": r.host.map(|h| h.1),
            "camera_frames": c.frames,
            "camera_fps": camera_fps,
            "camera_fixes_published": c.fixes_published,
            "camera_multi_tag_fixes": c.multi_tag_fixes,
            "camera_latency_us": { "p50": cam_p50, "p99": cam_p99 },
            "fusion_vision_received": f.vision_received,
            "fusion_vision_accepted": f.vision_accepted,
            "fusion_vision_rejected": f.vision_rejected,
            "cpu_s": { "demo": r.cpu_demo_s, "service": r.cpu_service_s },
            "clock_offset_us": r.offset_us,
            "rate_hz": args.rate_hz,
            "seed": args.seed,
        });
        println!("{json}");
    }
}
