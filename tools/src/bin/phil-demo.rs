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

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Parser;

use phil_coproc::affinity;
use phil_rio::{Client, Config};
use phil_tools::coproc_process::{CoprocService, ServiceOptions, find_coproc_binary};
use phil_tools::demo::{self, DriveOptions, Results, RunInfo, Vision, practice_space};
use phil_tools::host_canary::HostCanary;
use phil_tools::sim::{Course, Drivetrain, SimConfig};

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
    /// Have the service record the run (`phil-coproc --record DIR`): a `.wpilog` with the
    /// simulator's truth, for AdvantageScope and `phil-eval` (replay, `--export`).
    #[arg(long, value_name = "DIR")]
    record: Option<PathBuf>,
    /// A practice space without a map: a room with tags on its walls and carts, unknown to
    /// phil. Drives a 60 s mapping lap while recording, builds the map from the recording
    /// (`phil-map`), then drives the match (`--duration`) localizing on it, and the same match
    /// on the true map; reports the map's error and both matches' pose errors against truth.
    #[arg(long, conflicts_with_all = ["no_vision", "simulated_fixes", "record"])]
    practice_space: bool,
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

/// Which camera fixes the flags ask for.
fn vision_of(args: &Args) -> Vision {
    if args.no_vision {
        Vision::Off
    } else if args.simulated_fixes {
        Vision::Simulated
    } else {
        Vision::Camera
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
    if args.practice_space {
        return practice_space(args);
    }
    let vision = vision_of(args);
    let camera = (vision == Vision::Camera).then(|| camera_toml(args.camera_fps));
    let mut options = service_options(args, camera.as_deref().unwrap_or(""))?;
    if let Some(dir) = &args.record {
        options.extra_args = vec!["--record".into(), dir.display().to_string()];
    }
    let drive_options = DriveOptions {
        sim: sim_config(args),
        duration_s: args.duration,
        rate_hz: args.rate_hz,
        vision,
        course: Course::match_loop(),
    };
    let s = drive_session(args, options, &drive_options)?;
    let info = RunInfo {
        sim: &drive_options.sim,
        vision,
        rate_hz: args.rate_hz,
        status: &s.status,
        json: args.json,
    };
    demo::report(&info, &s.results);
    verdict(s.service_survived, &s.results)
}

/// The service's options for this run: a unique instance, the flags' `[supervisor]` placement,
/// the simulated robot's `[drive]` geometry, and `camera_toml` (its `[[camera]]` tables).
fn service_options(args: &Args, camera_toml: &str) -> anyhow::Result<ServiceOptions> {
    let mut options = ServiceOptions::unique("demo", args.team)?;
    options.inherit_stderr = args.verbose;
    options.extra_toml = camera_toml.to_string();
    options.extra_toml.push_str(&drive_toml(&sim_config(args)));
    if !args.service_cores.is_empty() || args.service_nice != 0 {
        options.extra_toml.push_str(&format!(
            "\n[supervisor]\ncores = {:?}\nnice = {}\n",
            args.service_cores, args.service_nice
        ));
    }
    Ok(options)
}

/// One drive against a freshly started service.
struct Session {
    results: Results,
    status: phil_rio::Status,
    service_survived: bool,
}

/// Starts the service with `options`, the roboRIO client, syncs, drives `drive_options`, and
/// stops both.
fn drive_session(
    args: &Args,
    options: ServiceOptions,
    drive_options: &DriveOptions,
) -> anyhow::Result<Session> {
    let binary = match &args.coproc_bin {
        Some(p) => p.clone(),
        None => find_coproc_binary()?,
    };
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
        drive_options.duration_s,
        args.rate_hz
    );

    let mut results = demo::drive(drive_options, &service.options.instance, &client)?;
    results.host = canary.finish();
    let status = client.status();
    let service_survived = service.is_running();
    client.close();
    service.stop(Duration::from_secs(5));
    (results.cpu_demo_s, results.cpu_service_s) = cpu_times_s();
    results.robot_cores = robot_cores;
    Ok(Session {
        results,
        status,
        service_survived,
    })
}

/// `--practice-space`: map a room nobody surveyed, then drive a match on the map (beside the
/// same match on the true map); see `phil_tools::demo::practice_space`.
fn practice_space(args: &Args) -> anyhow::Result<()> {
    let space = practice_space::Space::new(args.seed)?;
    let drive = |name: &str,
                 camera_toml: String,
                 course: Course,
                 duration_s: f64,
                 record: Option<&std::path::Path>| {
        eprintln!("phil-demo: practice space: {name}");
        let mut options = service_options(args, &camera_toml)?;
        if let Some(dir) = record {
            options.extra_args = vec!["--record".into(), dir.display().to_string()];
        }
        let drive_options = DriveOptions {
            sim: space.sim_config(sim_config(args)),
            duration_s,
            rate_hz: args.rate_hz,
            vision: Vision::Camera,
            course,
        };
        let s = drive_session(args, options, &drive_options)?;
        verdict(s.service_survived, &s.results)?;
        Ok(s.results)
    };
    let report = practice_space::run(&space, args.camera_fps, args.duration, drive)?;
    report.print(args.json);
    Ok(())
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
