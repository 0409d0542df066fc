//! Runs the real co-processor service (`phil-coproc`, the supervisor and its children) as a child
//! process on loopback, for the demo and the end-to-end tests.

use std::io::Write;
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};

/// Where to find the `phil-coproc` binary: `$PHIL_COPROC_BIN`, else next to the running
/// executable (or its parent, for test binaries in `target/<profile>/deps`).
pub fn find_coproc_binary() -> anyhow::Result<PathBuf> {
    if let Some(p) = std::env::var_os("PHIL_COPROC_BIN") {
        return Ok(PathBuf::from(p));
    }
    let exe = std::env::current_exe().context("cannot locate the running executable")?;
    let mut dir = exe.parent();
    for _ in 0..2 {
        if let Some(d) = dir {
            let candidate = d.join("phil-coproc");
            if candidate.is_file() {
                return Ok(candidate);
            }
            dir = d.parent();
        }
    }
    bail!(
        "phil-coproc was not found next to {}; build it first with `cargo build --release` \
         (or set PHIL_COPROC_BIN)",
        exe.display()
    )
}

/// A free UDP port on loopback (bound once and released; fine for tests on one machine).
pub fn free_udp_port() -> anyhow::Result<u16> {
    let s = UdpSocket::bind("127.0.0.1:0").context("binding a probe socket on loopback")?;
    Ok(s.local_addr()?.port())
}

/// The config of a service that talks to nothing but loopback: its gateway on `127.0.0.1:port`,
/// and NetworkTables off unless `extra_toml` has an `[nt]` section of its own (which must then
/// name a local server). Without this, a team number makes the NT client dial that team's
/// roboRIO at `10.TE.AM.2`: the demo and the tests must never reach for another machine.
pub fn loopback_config(instance: &str, team: u16, port: u16, extra_toml: &str) -> String {
    let nt = if extra_toml.lines().any(|l| l.trim() == "[nt]") {
        ""
    } else {
        "\n[nt]\nenabled = false\n"
    };
    format!(
        "instance = \"{instance}\"\nteam = {team}\n\n[gateway]\nbind = \"127.0.0.1:{port}\"\n\n{extra_toml}\n{nt}"
    )
}

/// Options for one service instance.
#[derive(Clone, Debug)]
pub struct ServiceOptions {
    pub instance: String,
    pub team: u16,
    pub port: u16,
    /// Extra TOML appended to the generated config (tables).
    pub extra_toml: String,
    /// Extra top-level keys (`team_key = "…"`), written before the first table.
    pub top_level_toml: String,
    /// Forward the service's stderr to ours (the demo does; tests capture it).
    pub inherit_stderr: bool,
    /// Write the service's stderr to this file instead (e.g. `/dev/full`, a full disk).
    pub stderr_file: Option<PathBuf>,
}

impl ServiceOptions {
    /// A unique instance on a free port.
    pub fn unique(prefix: &str, team: u16) -> anyhow::Result<Self> {
        let nonce = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        Ok(Self {
            instance: format!("{prefix}-{}-{nonce:x}", std::process::id()),
            team,
            port: free_udp_port()?,
            extra_toml: String::new(),
            top_level_toml: String::new(),
            inherit_stderr: false,
            stderr_file: None,
        })
    }
}

/// A running co-processor service. Dropping it stops the service (SIGTERM, then SIGKILL).
pub struct CoprocService {
    child: Option<Child>,
    pub addr: SocketAddr,
    pub options: ServiceOptions,
    config_path: PathBuf,
}

impl CoprocService {
    pub fn start(binary: &Path, options: ServiceOptions) -> anyhow::Result<Self> {
        let config_path = std::env::temp_dir().join(format!("phil-{}.toml", options.instance));
        let toml = format!(
            "{}\n{}",
            options.top_level_toml,
            loopback_config(
                &options.instance,
                options.team,
                options.port,
                &options.extra_toml,
            )
        );
        std::fs::File::create(&config_path)
            .and_then(|mut f| f.write_all(toml.as_bytes()))
            .with_context(|| format!("writing {}", config_path.display()))?;
        let stderr = match &options.stderr_file {
            Some(path) => std::fs::OpenOptions::new()
                .append(true)
                .create(true)
                .open(path)
                .with_context(|| format!("opening {} for the service's log", path.display()))?
                .into(),
            None if options.inherit_stderr => Stdio::inherit(),
            None => Stdio::piped(),
        };
        let child = Command::new(binary)
            .arg("run")
            .arg("--config")
            .arg(&config_path)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .with_context(|| format!("starting {}", binary.display()))?;
        Ok(Self {
            child: Some(child),
            addr: SocketAddr::from(([127, 0, 0, 1], options.port)),
            options,
            config_path,
        })
    }

    /// The config file the service runs with.
    pub fn config_path(&self) -> &Path {
        &self.config_path
    }

    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(|c| c.id())
    }

    /// Is the supervisor still running?
    pub fn is_running(&mut self) -> bool {
        matches!(self.child.as_mut().map(|c| c.try_wait()), Some(Ok(None)))
    }

    /// Sends SIGTERM and waits up to `timeout` for a clean exit; SIGKILL after that.
    /// Returns the exit status if it exited by itself.
    pub fn stop(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let mut child = self.child.take()?;
        // SAFETY: plain kill(2) on our own child's pid.
        unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Ok(Some(status)) = child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = child.kill();
        let _ = child.wait();
        None
    }

    /// The service's captured stderr, after it stopped (empty when inherited).
    pub fn take_stderr(&mut self) -> Option<std::process::ChildStderr> {
        self.child.as_mut().and_then(|c| c.stderr.take())
    }
}

impl Drop for CoprocService {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(3));
        let _ = std::fs::remove_file(&self.config_path);
    }
}
