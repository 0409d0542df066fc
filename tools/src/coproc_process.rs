//! Runs the real co-processor service (`phil-coproc`, the supervisor and its children) as a child
//! process on loopback, for the demo and the end-to-end tests.

use std::io::Write;
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};

/// Where to find the `phil-coproc` binary: `$PHIL_COPROC_BIN`, else next to the running
/// executable ([`find_binary`]).
pub fn find_coproc_binary() -> anyhow::Result<PathBuf> {
    find_binary("phil-coproc", "PHIL_COPROC_BIN")
}

/// Where to find one of phil's binaries (`phil-coproc`, `phil-latency`, `phil-netem`):
/// `$env_var` if set, else next to the running executable or its parent (test binaries live in
/// `target/<profile>/deps`).
pub fn find_binary(name: &str, env_var: &str) -> anyhow::Result<PathBuf> {
    if let Some(p) = std::env::var_os(env_var) {
        return Ok(PathBuf::from(p));
    }
    let exe = std::env::current_exe().context("cannot locate the running executable")?;
    let mut dir = exe.parent();
    for _ in 0..2 {
        if let Some(d) = dir {
            let candidate = d.join(name);
            if candidate.is_file() {
                return Ok(candidate);
            }
            dir = d.parent();
        }
    }
    bail!(
        "{name} was not found next to {}; build it first with \
         `cargo build --release --workspace --bins` (or set {env_var})",
        exe.display()
    )
}

/// A free UDP port on loopback (bound once and released; fine for tests on one machine).
pub fn free_udp_port() -> anyhow::Result<u16> {
    let s = UdpSocket::bind("127.0.0.1:0").context("binding a probe socket on loopback")?;
    Ok(s.local_addr()?.port())
}

/// The config of a service that talks to nothing but loopback: `extra_toml` (top-level keys and
/// tables, `[gateway]` among them if it likes) with the instance, the team and the gateway on
/// `127.0.0.1:port` set, and NetworkTables off unless it has an `[nt]` section of its own
/// ([`loopback_only`]). Text that is not valid TOML is passed on as it is, after those keys, for
/// the service to report.
pub fn loopback_config(instance: &str, team: u16, port: u16, extra_toml: &str) -> String {
    let Ok(mut table) = extra_toml.parse::<toml::Table>() else {
        return loopback_only(&format!(
            "instance = \"{instance}\"\nteam = {team}\n\n[gateway]\nbind = \"127.0.0.1:{port}\"\n\n{extra_toml}\n"
        ));
    };
    table.insert("instance".into(), instance.into());
    table.insert("team".into(), i64::from(team).into());
    let gateway = table
        .entry("gateway")
        .or_insert_with(|| toml::Table::new().into());
    if let Some(gateway) = gateway.as_table_mut() {
        gateway.insert("bind".into(), format!("127.0.0.1:{port}").into());
    }
    let nt = table
        .entry("nt")
        .or_insert_with(|| toml::Table::new().into());
    if let Some(nt) = nt.as_table_mut()
        && !extra_toml.lines().any(|l| l.trim() == "[nt]")
    {
        nt.insert("enabled".into(), false.into());
    }
    toml::to_string(&table).unwrap_or_default()
}

/// `toml` with NetworkTables off, unless it has an `[nt]` section of its own (which must then
/// name a local server). Without this, a team number makes the NT client dial that team's
/// roboRIO at `10.TE.AM.2`: the demo and the tests must never reach for another machine.
pub fn loopback_only(toml: &str) -> String {
    if toml.lines().any(|l| l.trim() == "[nt]") {
        toml.to_string()
    } else {
        format!("{toml}\n[nt]\nenabled = false\n")
    }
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
    /// Extra arguments after `run --config FILE` (command-line overrides such as `--team 254`).
    pub extra_args: Vec<String>,
    /// Extra environment variables for the service's processes.
    pub env: Vec<(String, String)>,
    /// Run the service with its `CLOCK_MONOTONIC` shifted by this many seconds (a Linux time
    /// namespace, `unshare --time --fork --monotonic S`): a known clock offset between the robot
    /// and the co-processor on one machine.
    pub monotonic_shift_s: Option<i64>,
    /// Forward the service's stderr to ours (the demo does; tests capture it).
    pub inherit_stderr: bool,
    /// Write the service's stderr to this file instead (e.g. `/dev/full`, a full disk).
    pub stderr_file: Option<PathBuf>,
}

impl ServiceOptions {
    /// A unique instance on a free port.
    pub fn unique(prefix: &str, team: u16) -> anyhow::Result<Self> {
        Ok(Self::new(&unique_instance(prefix), team, free_udp_port()?))
    }

    /// This instance on this loopback port, nothing else set.
    pub fn new(instance: &str, team: u16, port: u16) -> Self {
        Self {
            instance: instance.into(),
            team,
            port,
            extra_toml: String::new(),
            top_level_toml: String::new(),
            extra_args: Vec::new(),
            env: Vec::new(),
            monotonic_shift_s: None,
            inherit_stderr: false,
            stderr_file: None,
        }
    }
}

/// An instance name no other test or run uses: `prefix`, this process, and a nonce.
pub fn unique_instance(prefix: &str) -> String {
    format!("{prefix}-{}-{:x}", std::process::id(), nonce())
}

/// Distinct on every call within a process, and unlikely to repeat across processes.
fn nonce() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos() as u64)
        .unwrap_or(0);
    (nanos << 8) | (COUNTER.fetch_add(1, Ordering::Relaxed) & 0xFF)
}

/// A running co-processor service. Dropping it stops the service (SIGTERM, then SIGKILL).
pub struct CoprocService {
    child: Option<Child>,
    /// The supervisor's pid (under a time shift: `unshare`'s child, not `unshare`).
    supervisor_pid: u32,
    pub addr: SocketAddr,
    pub options: ServiceOptions,
    config_path: PathBuf,
}

impl CoprocService {
    /// Writes the config (see [`loopback_config`]) and starts `binary run --config FILE`.
    pub fn start(binary: &Path, options: ServiceOptions) -> anyhow::Result<Self> {
        let config_path =
            std::env::temp_dir().join(format!("phil-{}-{:x}.toml", options.instance, nonce()));
        let toml = loopback_config(
            &options.instance,
            options.team,
            options.port,
            &format!("{}\n{}", options.top_level_toml, options.extra_toml),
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
        let mut child = command_with_clock_shift(binary, options.monotonic_shift_s)
            .arg("run")
            .arg("--config")
            .arg(&config_path)
            .args(&options.extra_args)
            .envs(options.env.iter().map(|(k, v)| (k, v)))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .with_context(|| format!("starting {}", binary.display()))?;
        let supervisor_pid = match options.monotonic_shift_s {
            Some(_) => match unshared_child(&mut child) {
                Ok(pid) => pid,
                Err(e) => {
                    let _ = child.kill();
                    let _ = child.wait();
                    return Err(e);
                }
            },
            None => child.id(),
        };
        Ok(Self {
            child: Some(child),
            supervisor_pid,
            addr: SocketAddr::from(([127, 0, 0, 1], options.port)),
            options,
            config_path,
        })
    }

    /// The config file the service runs with.
    pub fn config_path(&self) -> &Path {
        &self.config_path
    }

    /// The supervisor's pid while it runs.
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(|_| self.supervisor_pid)
    }

    /// Is the supervisor still running?
    pub fn is_running(&mut self) -> bool {
        matches!(self.child.as_mut().map(|c| c.try_wait()), Some(Ok(None)))
    }

    /// Sends SIGTERM and waits up to `timeout` for a clean exit; SIGKILL after that.
    /// Returns the exit status if it exited by itself.
    pub fn stop(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let mut child = self.child.take()?;
        // SAFETY: plain kill(2) on our own child's (or, shifted, grandchild's) pid.
        unsafe { libc::kill(self.supervisor_pid as i32, libc::SIGTERM) };
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Ok(Some(status)) = child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        // SAFETY: as above.
        unsafe { libc::kill(self.supervisor_pid as i32, libc::SIGKILL) };
        let _ = child.kill();
        let _ = child.wait();
        None
    }

    /// The service's captured stderr, after it stopped (empty when inherited or sent to a file).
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

/// `program`, run with its `CLOCK_MONOTONIC` shifted by `shift_s` seconds when given (under
/// `unshare --time --fork --monotonic S`; then the program is [`unshared_child`]).
pub fn command_with_clock_shift(program: &Path, shift_s: Option<i64>) -> Command {
    match shift_s {
        Some(s) => {
            let mut c = Command::new("unshare");
            c.args(["--time", "--fork", "--monotonic", &s.to_string(), "--"])
                .arg(program);
            c
        }
        None => Command::new(program),
    }
}

/// The program `unshare --fork` started: its only child. `unshare` itself ignores SIGTERM
/// while it waits, so signals must go to this pid.
pub fn unshared_child(unshare: &mut Child) -> anyhow::Result<u32> {
    let deadline = Instant::now() + Duration::from_secs(5);
    while Instant::now() < deadline {
        if let Some(pid) = children_of(unshare.id()).first() {
            return Ok(*pid);
        }
        if let Ok(Some(status)) = unshare.try_wait() {
            bail!(
                "unshare exited ({status}) before starting its program (are time namespaces available?)"
            );
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    bail!("unshare did not start its program within 5 s")
}

/// Direct children of `pid` (from /proc).
pub fn children_of(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return out;
    };
    for entry in dir.flatten() {
        let Some(child) = entry
            .file_name()
            .to_str()
            .and_then(|s| s.parse::<u32>().ok())
        else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{child}/stat")) else {
            continue;
        };
        // After the parenthesised command (which may hold spaces): state, ppid, ...
        let ppid = stat
            .rsplit_once(')')
            .and_then(|(_, r)| r.split_whitespace().nth(1))
            .and_then(|s| s.parse::<u32>().ok());
        if ppid == Some(pid) {
            out.push(child);
        }
    }
    out
}
