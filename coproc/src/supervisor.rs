//! The supervisor: starts gateway, fusion and publish, restarts whichever dies, and stops them all
//! cleanly on SIGINT/SIGTERM.
//!
//! Children are this same executable with a role argument, so one binary is all a deployment
//! ships. A crashed child leaves its iceoryx2 node behind; the supervisor removes such stale state
//! before restarting it.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use iceoryx2::node::Node;
use iceoryx2::port::publisher::Publisher;

use crate::runtime::clock::monotonic_us;
use crate::runtime::config::Config;
use crate::runtime::ipc::{self, Ipc};
use crate::runtime::launch::{PREVIOUS_STARTS_ENV, Role, STARTED_ENV};
use crate::runtime::logging::Log;
use crate::runtime::signals::Signals;

/// The roles this config runs, in start order (the record process with `[record] enabled`, then
/// [`Role::CHILDREN`], then the camera process when the config has `[[camera]]` entries).
pub fn roles(config: &Config) -> Vec<Role> {
    let mut r = Role::CHILDREN.to_vec();
    if !config.camera.is_empty() {
        r.push(Role::Camera);
    }
    if config.record.enabled {
        // First: a consumer of everything, subscribed before the others publish.
        r.insert(0, Role::Record);
    }
    r
}

/// How often the restart count is re-published even when nothing changes.
const HOUSEKEEPING: Duration = Duration::from_secs(1);

struct Supervised {
    role: Role,
    process: Option<Child>,
    started: Instant,
    /// Delay before the next restart.
    backoff: Duration,
    restart_at: Option<Instant>,
    /// Successful starts so far.
    starts: u64,
}

/// The effective config, written for the children; removed when the supervisor ends.
struct ConfigFile(PathBuf);

impl ConfigFile {
    fn write(config: &Config) -> Result<ConfigFile> {
        let dir = std::env::temp_dir();
        let prefix = format!("phil-coproc-{}-", config.instance);
        remove_orphaned_config_files(&dir, &prefix);
        let path = dir.join(format!("{prefix}{}.toml", std::process::id()));
        // Readable by the service's user only: it may hold the team key.
        use std::io::Write as _;
        use std::os::unix::fs::OpenOptionsExt as _;
        std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .mode(0o600)
            .open(&path)
            .and_then(|mut f| f.write_all(config.to_toml_string().as_bytes()))
            .with_context(|| format!("cannot write effective config {}", path.display()))?;
        Ok(ConfigFile(path))
    }
}

/// A SIGKILLed supervisor cannot remove its effective config; the next one does.
fn remove_orphaned_config_files(dir: &Path, prefix: &str) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(pid) = name
            .to_str()
            .and_then(|n| n.strip_prefix(prefix))
            .and_then(|n| n.strip_suffix(".toml"))
            .and_then(|n| n.parse::<u32>().ok())
        else {
            continue;
        };
        if !Path::new(&format!("/proc/{pid}")).exists() {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

impl Drop for ConfigFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

struct Supervisor<'a> {
    config: &'a Config,
    log: &'a Log,
    exe: PathBuf,
    config_path: &'a Path,
    started_us: u64,
    /// Owns the restart publisher's iceoryx2 resources.
    _node: Node<Ipc>,
    restarts_pub: Publisher<Ipc, u64, ()>,
    restarts: u64,
    children: Vec<Supervised>,
}

impl Supervisor<'_> {
    fn spawn(&self, role: Role, previous_starts: u64) -> std::io::Result<Child> {
        let parent = std::process::id() as libc::pid_t;
        let mut cmd = Command::new(&self.exe);
        cmd.arg(role.name())
            .arg("--config")
            .arg(self.config_path)
            .env(STARTED_ENV, self.started_us.to_string())
            .env(PREVIOUS_STARTS_ENV, previous_starts.to_string())
            .stdin(Stdio::null());
        // SAFETY: prctl, getppid and _exit are async-signal-safe, as required after fork.
        unsafe {
            cmd.pre_exec(move || {
                // If the supervisor is SIGKILLed, its children must not live on as orphans.
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                if libc::getppid() != parent {
                    libc::_exit(1);
                }
                Ok(())
            });
        }
        cmd.spawn()
    }

    fn start(&mut self, i: usize) {
        let role = self.children[i].role;
        let name = role.name();
        let now = Instant::now();
        match self.spawn(role, self.children[i].starts) {
            Ok(child) => {
                self.log
                    .say(format_args!("started {name} (pid {})", child.id()));
                let c = &mut self.children[i];
                c.process = Some(child);
                c.starts += 1;
                c.started = now;
                c.restart_at = None;
            }
            Err(e) => {
                let delay = self.children[i].backoff;
                let next = self.next_backoff(delay);
                let c = &mut self.children[i];
                c.backoff = next;
                c.restart_at = Some(now + delay);
                self.log.say(format_args!(
                    "cannot start {name}: {e}; retrying in {} ms",
                    delay.as_millis()
                ));
            }
        }
    }

    fn next_backoff(&self, d: Duration) -> Duration {
        let max = Duration::from_millis(self.config.supervisor.restart_backoff_max_ms);
        (d * 2).min(max)
    }

    /// Collects exited children; schedules restarts unless `stopping`. True if any exited.
    fn reap(&mut self, stopping: bool) -> bool {
        let now = Instant::now();
        let initial = Duration::from_millis(self.config.supervisor.restart_backoff_initial_ms);
        let stable = Duration::from_millis(self.config.supervisor.restart_stable_after_ms);
        let mut any = false;
        for i in 0..self.children.len() {
            let c = &mut self.children[i];
            let Some(process) = c.process.as_mut() else {
                continue;
            };
            let status = match process.try_wait() {
                Ok(Some(status)) => status.to_string(),
                Ok(None) => continue,
                Err(e) => format!("unknown status ({e})"),
            };
            let pid = process.id();
            c.process = None;
            any = true;
            let ran = now - c.started;
            if stopping {
                self.log.say(format_args!(
                    "{} (pid {pid}) exited: {status}",
                    c.role.name()
                ));
                continue;
            }
            if ran >= stable {
                c.backoff = initial;
            }
            let delay = c.backoff;
            c.restart_at = Some(now + delay);
            let role = c.role.name();
            self.children[i].backoff = self.next_backoff(delay);
            self.log.say(format_args!(
                "{role} (pid {pid}) exited after {:.1} s: {status}; restarting in {} ms",
                ran.as_secs_f64(),
                delay.as_millis()
            ));
        }
        if any {
            self.cleanup_dead_nodes();
        }
        any
    }

    /// Removes iceoryx2 resources of processes that died without cleaning up.
    fn cleanup_dead_nodes(&self) {
        report_cleanup(self.log, ipc::remove_dead_nodes());
    }

    fn restart_due(&mut self) {
        let now = Instant::now();
        for i in 0..self.children.len() {
            if self.children[i].restart_at.is_some_and(|t| t <= now) {
                self.restarts += 1;
                self.log.say(format_args!(
                    "restarting {} (restart #{})",
                    self.children[i].role.name(),
                    self.restarts
                ));
                self.start(i);
                self.publish_restarts();
            }
        }
    }

    fn publish_restarts(&self) {
        let _ = self.restarts_pub.send_copy(self.restarts);
    }

    fn running(&self) -> impl Iterator<Item = &Supervised> {
        self.children.iter().filter(|c| c.process.is_some())
    }

    fn signal_all(&self, sig: libc::c_int) {
        for c in self.running() {
            if let Some(p) = &c.process {
                // SAFETY: plain kill(2) on a child we have not reaped, so the pid is still ours.
                unsafe { libc::kill(p.id() as libc::pid_t, sig) };
            }
        }
    }

    /// SIGTERM, wait up to the stop timeout, SIGKILL what is left.
    fn stop_all(&mut self, signals: &Signals) {
        for c in self.running() {
            if let Some(p) = &c.process {
                self.log
                    .say(format_args!("stopping {} (pid {})", c.role.name(), p.id()));
            }
        }
        self.signal_all(libc::SIGTERM);
        let deadline =
            Instant::now() + Duration::from_millis(self.config.supervisor.stop_timeout_ms);
        loop {
            self.reap(true);
            if self.running().next().is_none() {
                break;
            }
            let now = Instant::now();
            if now >= deadline {
                for c in self.running() {
                    if let Some(p) = &c.process {
                        self.log.say(format_args!(
                            "{} (pid {}) ignored SIGTERM; killing it",
                            c.role.name(),
                            p.id()
                        ));
                    }
                }
                self.signal_all(libc::SIGKILL);
                for c in &mut self.children {
                    if let Some(mut p) = c.process.take() {
                        let _ = p.wait();
                    }
                }
                break;
            }
            // SIGCHLD wakes us as soon as a child exits.
            signals.wait((deadline - now).min(Duration::from_millis(100)));
        }
        self.cleanup_dead_nodes();
    }
}

fn report_cleanup(log: &Log, c: ipc::Cleanup) {
    if c.removed > 0 || c.failed > 0 {
        log.say(format_args!(
            "removed stale iceoryx2 state of {} dead node(s){}",
            c.removed,
            match c.failed {
                0 => String::new(),
                n => format!(", {n} could not be removed"),
            }
        ));
    }
}

/// Runs the service until SIGINT/SIGTERM; returns once every child has exited.
pub fn run(config: &Config, signals: &Signals, log: &Log) -> Result<()> {
    let exe = std::env::current_exe().context("cannot find own executable")?;
    let config_file = ConfigFile::write(config)?;
    // Before anything of ours exists: whatever a crashed earlier run left behind goes now.
    report_cleanup(log, ipc::remove_dead_nodes());
    let node = ipc::create_node(&config.instance, "supervisor")?;
    let restarts_pub = ipc::publisher(&node, &config.instance, &ipc::RESTARTS)?;
    let initial = Duration::from_millis(config.supervisor.restart_backoff_initial_ms);
    let now = Instant::now();
    let mut sup = Supervisor {
        config,
        log,
        exe,
        config_path: &config_file.0,
        started_us: monotonic_us(),
        _node: node,
        restarts_pub,
        restarts: 0,
        children: roles(config)
            .into_iter()
            .map(|role| Supervised {
                role,
                process: None,
                started: now,
                backoff: initial,
                restart_at: None,
                starts: 0,
            })
            .collect(),
    };
    log.say(format_args!(
        "supervising instance {:?}, udp {}",
        config.instance, config.gateway.bind
    ));
    for i in 0..sup.children.len() {
        sup.start(i);
    }
    sup.publish_restarts();

    let mut next_tick = Instant::now() + HOUSEKEEPING;
    while !signals.terminate_requested() {
        sup.reap(false);
        sup.restart_due();
        let now = Instant::now();
        if now >= next_tick {
            sup.publish_restarts();
            next_tick = now + HOUSEKEEPING;
        }
        let wake_at = sup
            .children
            .iter()
            .filter_map(|c| c.restart_at)
            .fold(next_tick, Instant::min);
        signals.wait(wake_at.saturating_duration_since(Instant::now()));
    }
    log.say(format_args!("shutting down"));
    sup.stop_all(signals);
    log.say(format_args!("stopped"));
    Ok(())
}
