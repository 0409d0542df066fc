//! The real co-processor service in a test. It is started one way only, by
//! [`phil_tools::coproc_process::CoprocService`] (the demo's starter too); [`Service`] adds what
//! tests of the service's own behaviour need: its log in a file, its children by role, and a
//! teardown that leaves no process behind, whatever the test did to them.

use std::ops::{Deref, DerefMut};
use std::path::PathBuf;
use std::process::ExitStatus;
use std::time::Duration;

pub use phil_tools::coproc_process::{
    CoprocService, ServiceOptions, find_coproc_binary, free_udp_port, loopback_config,
    loopback_only, unique_instance,
};

use crate::process::{alive, kill, role_children};
use crate::wait::wait_for_some;

/// The `phil-coproc` binary (built by `cargo build --release --workspace --bins`).
pub fn coproc_bin() -> PathBuf {
    find_coproc_binary().expect("phil-coproc binary (run `cargo build --release` first)")
}

/// A running supervisor, its log in a file. Dropping it stops it and kills every child it left.
pub struct Service {
    service: CoprocService,
    /// The supervisor's pid.
    pub pid: u32,
    /// The service's stderr, as a file (read with [`Service::stderr`]).
    pub stderr_path: PathBuf,
    known_children: Vec<u32>,
}

impl Deref for Service {
    type Target = CoprocService;
    fn deref(&self) -> &CoprocService {
        &self.service
    }
}

impl DerefMut for Service {
    fn deref_mut(&mut self) -> &mut CoprocService {
        &mut self.service
    }
}

/// The config the service's own tests run with: they check its plumbing against exact values,
/// so the deterministic dead-reckoning estimator (the EKF has tests of its own).
pub const DEAD_RECKONING_TOML: &str = "[fusion]\nestimator = \"dead_reckoning\"\n";

impl Service {
    /// Instance `instance` on `127.0.0.1:port`, any team, dead reckoning.
    pub fn start(instance: &str, port: u16) -> Service {
        Self::start_with(instance, port, &[])
    }

    /// [`Service::start`] with extra command-line arguments after `run --config FILE`.
    pub fn start_with(instance: &str, port: u16, extra_args: &[&str]) -> Service {
        Self::start_with_env(instance, port, extra_args, &[])
    }

    /// [`Service::start_with`], with extra environment variables for the service's processes.
    pub fn start_with_env(
        instance: &str,
        port: u16,
        extra_args: &[&str],
        env: &[(&str, &str)],
    ) -> Service {
        let mut options = ServiceOptions::new(instance, 0, port);
        options.extra_toml = DEAD_RECKONING_TOML.into();
        options.extra_args = extra_args.iter().map(|a| a.to_string()).collect();
        options.env = env
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        Self::start_options(options)
    }

    /// A new instance named after `tag`, on a free port, with these config sections (instead of
    /// [`DEAD_RECKONING_TOML`]), and its three children running.
    pub fn start_with_config(tag: &str, toml: &str) -> Service {
        let mut svc = Self::start_config(tag, toml);
        svc.wait_children();
        svc
    }

    /// [`Service::start_with_config`] without waiting for the children.
    pub fn start_config(tag: &str, toml: &str) -> Service {
        let port = free_udp_port().expect("free port");
        let mut options = ServiceOptions::new(&unique_instance(tag), 0, port);
        options.extra_toml = toml.into();
        Self::start_options(options)
    }

    /// Starts the service with `options`, its stderr going to a file of its own.
    pub fn start_options(mut options: ServiceOptions) -> Service {
        let stderr_path =
            std::env::temp_dir().join(format!("{}.stderr", unique_instance(&options.instance)));
        options.stderr_file = Some(stderr_path.clone());
        let service = CoprocService::start(&coproc_bin(), options).expect("start phil-coproc");
        Service {
            pid: service.pid().expect("a supervisor just started"),
            service,
            stderr_path,
            known_children: Vec::new(),
        }
    }

    /// The instance name.
    pub fn instance(&self) -> &str {
        &self.service.options.instance
    }

    /// Everything the service wrote to stderr so far.
    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr_path).unwrap_or_default()
    }

    /// Waits until all three children run; returns them as (pid, role).
    pub fn wait_children(&mut self) -> Vec<(u32, String)> {
        self.wait_n_children(3)
    }

    /// Waits until `n` children run (three, plus one with cameras); returns them as (pid, role).
    pub fn wait_n_children(&mut self, n: usize) -> Vec<(u32, String)> {
        let pid = self.pid;
        let kids = wait_for_some(Duration::from_secs(10), || {
            let k = role_children(pid);
            (k.len() == n).then_some(k)
        })
        .unwrap_or_else(|| panic!("{n} children did not start; stderr:\n{}", self.stderr()));
        for (p, _) in &kids {
            if !self.known_children.contains(p) {
                self.known_children.push(*p);
            }
        }
        kids
    }

    /// The pid of the child running `role`; panics if it does not come up.
    pub fn child_pid(&mut self, role: &str) -> u32 {
        self.wait_children()
            .into_iter()
            .find(|(_, r)| r == role)
            .map(|(p, _)| p)
            .unwrap_or_else(|| panic!("no {role} child"))
    }

    /// Remembers a child pid for teardown.
    pub fn track(&mut self, pid: u32) {
        self.known_children.push(pid);
    }

    /// SIGTERM, and the supervisor's exit status if it exits within `timeout`.
    pub fn terminate(&mut self, timeout: Duration) -> Option<ExitStatus> {
        self.service.stop(timeout)
    }

    /// Kills everything without giving anyone a chance to clean up: SIGSTOP first, so no child
    /// reacts to the supervisor's death, then SIGKILL.
    pub fn kill_everything_hard(&mut self) {
        let mut pids: Vec<u32> = role_children(self.pid)
            .into_iter()
            .map(|(p, _)| p)
            .collect();
        pids.push(self.pid);
        for &p in &pids {
            kill(p, libc::SIGSTOP);
        }
        for &p in &pids {
            kill(p, libc::SIGKILL);
        }
        self.service.stop(Duration::from_secs(1));
        for &p in &pids {
            wait_for_some(Duration::from_secs(5), || (!alive(p)).then_some(()));
        }
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        let mut pids: Vec<u32> = role_children(self.pid)
            .into_iter()
            .map(|(p, _)| p)
            .collect();
        pids.extend(self.known_children.iter().copied());
        self.service.stop(Duration::from_secs(5));
        for p in pids {
            if alive(p) {
                kill(p, libc::SIGKILL);
            }
        }
        let _ = std::fs::remove_file(&self.stderr_path);
        // A supervisor that was SIGKILLed could not remove its effective config.
        let _ = std::fs::remove_file(std::env::temp_dir().join(format!(
            "phil-coproc-{}-{}.toml",
            self.instance(),
            self.pid
        )));
    }
}

/// iceoryx2's console logger marks warnings, errors and fatal errors like this.
pub fn iceoryx2_complaints(stderr: &str) -> Vec<&str> {
    stderr
        .lines()
        .filter(|l| l.contains("[W]") || l.contains("[E]") || l.contains("[F]"))
        .collect()
}
