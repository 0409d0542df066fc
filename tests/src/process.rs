//! Starting phil's tools and service as child processes, optionally inside a Linux time
//! namespace whose `CLOCK_MONOTONIC` is shifted by a known amount (`unshare --time --fork
//! --monotonic S`): every phil binary reads that clock through `clock_gettime`, so the shift is
//! a known "clock offset between two hosts" on one machine. For tests and benchmarks.

use std::io::{BufRead, BufReader, Write};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

/// Where to find a phil binary (`phil-latency`, `phil-netem`, `phil-coproc`): `$env_var` if
/// set, else next to the running executable or its parent (test binaries live in
/// `target/<profile>/deps`).
pub fn find_binary(name: &str, env_var: &str) -> Result<PathBuf> {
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

/// Why time namespaces cannot be used here, or `Ok` if they can. Needs Linux ≥ 5.6, the
/// `unshare` tool (util-linux ≥ 2.36) and the privilege to create namespaces (root here).
pub fn time_namespaces_available() -> std::result::Result<(), String> {
    if !Path::new("/proc/self/ns/time").exists() {
        return Err(
            "this kernel has no time namespaces (/proc/self/ns/time is missing; \
                    Linux ≥ 5.6 with CONFIG_TIME_NS is needed)"
                .into(),
        );
    }
    let out = Command::new("unshare")
        .args(["--time", "--fork", "--monotonic", "1", "--", "true"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .output();
    match out {
        Ok(o) if o.status.success() => Ok(()),
        Ok(o) => Err(format!(
            "`unshare --time` failed: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        )),
        Err(e) => Err(format!("cannot run `unshare` (util-linux): {e}")),
    }
}

/// A child process whose stdout is read line by line in the background (so it never blocks on
/// a full pipe). With a monotonic shift it runs under `unshare`, and signals go to the real
/// program, not to `unshare` (which ignores SIGTERM while it waits).
pub struct ToolProcess {
    child: Child,
    /// The program's own pid (the `unshare` child when shifted).
    pid: u32,
    lines: Arc<Mutex<Vec<String>>>,
    new_line: mpsc::Receiver<String>,
    name: String,
}

impl ToolProcess {
    /// Starts `program args`, with `CLOCK_MONOTONIC` shifted by `shift_s` seconds if given.
    /// `stderr`: inherit it (to see the tool's log) or discard it.
    pub fn spawn(
        program: &Path,
        args: &[String],
        shift_s: Option<i64>,
        show_stderr: bool,
    ) -> Result<ToolProcess> {
        let mut cmd = match shift_s {
            Some(s) => {
                let mut c = Command::new("unshare");
                c.args(["--time", "--fork", "--monotonic", &s.to_string(), "--"])
                    .arg(program);
                c
            }
            None => Command::new(program),
        };
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(if show_stderr {
                Stdio::inherit()
            } else {
                Stdio::null()
            });
        let mut child = cmd
            .spawn()
            .with_context(|| format!("starting {}", program.display()))?;
        let stdout = child.stdout.take().context("child stdout")?;
        let lines = Arc::new(Mutex::new(Vec::new()));
        let (tx, new_line) = mpsc::channel();
        let store = Arc::clone(&lines);
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(|l| l.ok()) {
                if let Ok(mut v) = store.lock() {
                    v.push(line.clone());
                }
                let _ = tx.send(line);
            }
        });
        let name = program
            .file_name()
            .map_or("child".into(), |n| n.to_string_lossy().into_owned());
        let mut p = ToolProcess {
            pid: child.id(),
            child,
            lines,
            new_line,
            name,
        };
        if shift_s.is_some() {
            p.pid = p.find_grandchild(Duration::from_secs(5))?;
        }
        Ok(p)
    }

    fn find_grandchild(&mut self, timeout: Duration) -> Result<u32> {
        let parent = self.child.id();
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Some(pid) = children_of(parent).first() {
                return Ok(*pid);
            }
            if let Ok(Some(status)) = self.child.try_wait() {
                bail!("unshare exited ({status}) before starting {}", self.name);
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        bail!("unshare did not start {} within {timeout:?}", self.name)
    }

    /// The program's pid (inside the namespace setup, the real program, not `unshare`).
    pub fn pid(&self) -> u32 {
        self.pid
    }

    /// Waits for a stdout line containing `marker` and returns it.
    pub fn wait_for_line(&mut self, marker: &str, timeout: Duration) -> Result<String> {
        if let Some(l) = self.lines().into_iter().find(|l| l.contains(marker)) {
            return Ok(l);
        }
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.new_line.recv_timeout(left) {
                Ok(l) if l.contains(marker) => return Ok(l),
                Ok(_) => {}
                Err(_) => bail!(
                    "{} printed no line containing {marker:?} within {timeout:?} (stdout so far: \
                     {:?})",
                    self.name,
                    self.lines()
                ),
            }
        }
    }

    /// Waits for the "listening"-style line and parses the first `ADDR:PORT` after `marker`.
    pub fn wait_for_addr(&mut self, marker: &str, timeout: Duration) -> Result<SocketAddr> {
        let line = self.wait_for_line(marker, timeout)?;
        let rest = &line[line.find(marker).map_or(0, |i| i + marker.len())..];
        rest.split_whitespace()
            .find_map(|w| w.trim_end_matches([',', ')', ';']).parse().ok())
            .with_context(|| format!("no address in {line:?}"))
    }

    /// Stdout lines so far.
    pub fn lines(&self) -> Vec<String> {
        self.lines.lock().map(|v| v.clone()).unwrap_or_default()
    }

    /// Waits for the program to exit by itself, up to `timeout`; its stdout lines then.
    pub fn wait(&mut self, timeout: Duration) -> Result<(std::process::ExitStatus, Vec<String>)> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait()? {
                // Let the reader thread drain what is left.
                let t = Instant::now();
                while t.elapsed() < Duration::from_millis(500) {
                    if self
                        .new_line
                        .recv_timeout(Duration::from_millis(50))
                        .is_err()
                    {
                        break;
                    }
                }
                return Ok((status, self.lines()));
            }
            if Instant::now() >= deadline {
                bail!("{} still running after {timeout:?}", self.name);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Sends SIGTERM and waits for a clean exit (up to `timeout`); its stdout lines then (a
    /// tool's closing counts).
    pub fn terminate(
        &mut self,
        timeout: Duration,
    ) -> Result<(std::process::ExitStatus, Vec<String>)> {
        // SAFETY: kill(2) on a pid we started (or its direct child).
        unsafe { libc::kill(self.pid as i32, libc::SIGTERM) };
        self.wait(timeout)
    }

    /// Sends SIGTERM to the program and waits up to `timeout`, then SIGKILL.
    pub fn stop(&mut self, timeout: Duration) {
        if matches!(self.child.try_wait(), Ok(Some(_))) {
            return;
        }
        // SAFETY: kill(2) on a pid we started (or its direct child).
        unsafe { libc::kill(self.pid as i32, libc::SIGTERM) };
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        // SAFETY: as above.
        unsafe { libc::kill(self.pid as i32, libc::SIGKILL) };
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for ToolProcess {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(3));
    }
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
        // After the parenthesised command: state, ppid, ...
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

/// The real co-processor service (`phil-coproc run`) on a loopback port, optionally with its
/// clock shifted. The config is `coproc_process::loopback_config`'s.
pub struct ShiftedService {
    pub process: ToolProcess,
    pub addr: SocketAddr,
    config_path: PathBuf,
}

impl ShiftedService {
    pub fn start(
        coproc: &Path,
        instance: &str,
        team: u16,
        port: u16,
        shift_s: Option<i64>,
    ) -> Result<ShiftedService> {
        let config_path = std::env::temp_dir().join(format!("phil-{instance}.toml"));
        let toml = phil_tools::coproc_process::loopback_config(instance, team, port, "");
        std::fs::File::create(&config_path)
            .and_then(|mut f| f.write_all(toml.as_bytes()))
            .with_context(|| format!("writing {}", config_path.display()))?;
        let args = vec![
            "run".to_string(),
            "--config".to_string(),
            config_path.display().to_string(),
        ];
        let process = ToolProcess::spawn(coproc, &args, shift_s, false)?;
        Ok(ShiftedService {
            process,
            addr: SocketAddr::from(([127, 0, 0, 1], port)),
            config_path,
        })
    }

    /// The supervisor's child running `role` (gateway, fusion, publish), by command line.
    pub fn role_pid(&self, role: &str) -> Option<u32> {
        children_of(self.process.pid()).into_iter().find(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline"))
                .map(|b| b.split(|&c| c == 0).any(|w| w == role.as_bytes()))
                .unwrap_or(false)
        })
    }

    pub fn stop(&mut self) {
        self.process.stop(Duration::from_secs(5));
    }
}

impl Drop for ShiftedService {
    fn drop(&mut self) {
        self.stop();
        let _ = std::fs::remove_file(&self.config_path);
    }
}
