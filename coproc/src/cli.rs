//! The `phil-coproc` command line: one binary, the supervisor by default, a child role otherwise
//! (the roles and their names: [`Role`]).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;

use crate::runtime::affinity::{self, Placement};
use crate::runtime::config::Config;
use crate::runtime::launch::Role;
use crate::runtime::logging::Log;
use crate::runtime::signals::Signals;

/// Exit code for a bad command line or config: the same clap uses for usage errors.
pub const EXIT_CONFIG: u8 = 2;
/// Exit code for a failure while running.
pub const EXIT_RUNTIME: u8 = 1;

/// phil co-processor service: fuses the robot's sensor samples and sends the pose back.
#[derive(Debug, Parser)]
#[command(name = "phil-coproc", version)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Role>,
    /// TOML config file (defaults for everything when absent).
    #[arg(long, global = true, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Service instance name; overrides `instance` from the config.
    #[arg(long, global = true, value_name = "NAME")]
    pub instance: Option<String>,
    /// UDP address to listen on; overrides `gateway.bind` from the config.
    #[arg(long, global = true, value_name = "ADDR:PORT")]
    pub bind: Option<SocketAddr>,
    /// Accept this team's datagrams only (0 = any); overrides `team` from the config.
    #[arg(long, global = true, value_name = "N")]
    pub team: Option<u16>,
    /// Record everything to `.wpilog` files in DIR from the start; sets `record.enabled`,
    /// `record.directory` and `record.start_on_launch`.
    #[arg(long, global = true, value_name = "DIR")]
    pub record: Option<PathBuf>,
}

impl Cli {
    /// The config file (or defaults) with the command-line overrides applied, validated.
    pub fn effective_config(&self) -> Result<Config> {
        let mut config = match &self.config {
            Some(path) => Config::from_file(path)?,
            None => Config::default(),
        };
        if let Some(i) = &self.instance {
            config.instance = i.clone();
        }
        if let Some(b) = self.bind {
            config.gateway.bind = b;
        }
        if let Some(t) = self.team {
            config.team = t;
        }
        if let Some(dir) = &self.record {
            config.record.enabled = true;
            config.record.directory = dir.clone();
            config.record.start_on_launch = true;
        }
        config.validate()?;
        Ok(config)
    }
}

/// The camera files (calibration, field layout), checked once by the supervisor before it starts
/// anything: a missing or broken one is one clear error at start, not a camera process
/// crash-looping with backoff. (The camera process loads them itself; the others never read them.)
fn check_camera_files(config: &Config) -> Result<()> {
    for (i, camera) in config.camera.iter().enumerate() {
        camera.load(i).with_context(|| format!("camera[{i}]"))?;
    }
    Ok(())
}

/// Parses the command line and runs the chosen role.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let role = cli.command.unwrap_or(Role::Run);
    let config = match cli.effective_config().and_then(|c| {
        if role == Role::Run {
            check_camera_files(&c)?;
        }
        Ok(c)
    }) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("phil-coproc: error: {e:#}");
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    let log = Log::new(&config.instance, role.name());
    match run(role, &config, &log) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            log.say(format_args!("error: {e:#}"));
            ExitCode::from(EXIT_RUNTIME)
        }
    }
}

fn run(role: Role, config: &Config, log: &Log) -> Result<()> {
    crate::runtime::ipc::init_logging(log);
    let signals = Signals::install(role == Role::Run)?;
    let placement = match role {
        Role::Gateway | Role::Fusion | Role::Publish => Some(Placement::PosePath),
        // The recorder runs where the cameras do, off the pose path's core and at their lower
        // priority: its disk writes must never delay a pose.
        Role::Camera | Role::Record => Some(Placement::Camera),
        Role::Run => None,
    };
    if role == Role::Run {
        // Before any child starts, so every process inherits the cores and the priority.
        let s = &config.supervisor;
        match affinity::confine(&s.cores, s.nice) {
            Ok(did) if !did.is_empty() => log.say(format_args!("service {did}")),
            Ok(_) => {}
            Err(e) => log.say(format_args!("{e:#}; running unconfined")),
        }
    }
    if let Some(what) = placement {
        // Before any thread starts, so they all inherit it. Not fatal: only slower.
        match affinity::apply(config.supervisor.pipeline_core, what) {
            Ok(Some(cores)) => log.say(format_args!("on cores {cores:?}")),
            Ok(None) => {}
            Err(e) => log.say(format_args!("{e:#}; running wherever the kernel puts it")),
        }
    }
    match role {
        Role::Run => crate::supervisor::run(config, &signals, log),
        Role::Gateway => crate::gateway::run(config, &signals, log),
        Role::Fusion => crate::fusion::run(config, &signals, log),
        Role::Publish => crate::publish::run(config, &signals, log),
        Role::Camera => crate::camera::process::run(config, &signals, log),
        Role::Record => crate::record::run(config, &signals, log),
    }
}
