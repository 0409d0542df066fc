//! Starting phil's tools and service as child processes, optionally inside a Linux time
//! namespace whose `CLOCK_MONOTONIC` is shifted by a known amount (`unshare --time --fork
//! --monotonic S`): every phil binary reads that clock through `clock_gettime`, so the shift is
//! a known "clock offset between two hosts" on one machine. For tests and benchmarks.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

pub use phil_tools::coproc_process::{children_of, find_binary};
use phil_tools::coproc_process::{command_with_clock_shift, unshared_child};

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
        let mut cmd = command_with_clock_shift(program, shift_s);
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
            p.pid = unshared_child(&mut p.child)?;
        }
        Ok(p)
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

/// Live (not zombie) direct children of `parent`, each with its role: the argument after the
/// `phil-coproc` program on its command line (`gateway`, `fusion`, `publish`, `camera`; `run`
/// for a supervisor). Under qemu-user through binfmt_misc the command line starts with the
/// emulator and the program's path (`qemu-aarch64 /…/phil-coproc fusion …`), so the role is
/// found after the program, not at a fixed place.
pub fn role_children(parent: u32) -> Vec<(u32, String)> {
    children_of(parent)
        .into_iter()
        .filter(|&pid| alive(pid))
        .map(|pid| {
            let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            let args: Vec<String> = cmdline
                .split(|&b| b == 0)
                .map(|a| String::from_utf8_lossy(a).into_owned())
                .collect();
            (pid, role_in(&args))
        })
        .collect()
}

/// The argument after the `phil-coproc` program in `args` (else the first argument).
fn role_in(args: &[String]) -> String {
    let program = args
        .iter()
        .position(|a| std::path::Path::new(a).file_name() == Some("phil-coproc".as_ref()))
        .unwrap_or(0);
    args.get(program + 1).cloned().unwrap_or_default()
}

/// Is the process alive (and not a zombie)?
pub fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| {
            let state = s
                .rsplit_once(')')
                .and_then(|(_, r)| r.split_whitespace().next());
            !matches!(state, Some("Z") | Some("X"))
        })
        .unwrap_or(false)
}

/// Sends `sig` to `pid`.
pub fn kill(pid: u32, sig: libc::c_int) {
    // SAFETY: plain kill(2).
    unsafe { libc::kill(pid as libc::pid_t, sig) };
}

/// utime + stime of a process, in clock ticks ([`clock_ticks_per_s`]).
pub fn cpu_ticks(pid: u32) -> u64 {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return 0;
    };
    let rest = stat.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    // After ')': state(0) ppid(1) ... utime is field 14 overall → index 11 here, stime 12.
    let utime: u64 = f.get(11).and_then(|v| v.parse().ok()).unwrap_or(0);
    let stime: u64 = f.get(12).and_then(|v| v.parse().ok()).unwrap_or(0);
    utime + stime
}

/// The kernel's clock ticks per second (`_SC_CLK_TCK`).
pub fn clock_ticks_per_s() -> u64 {
    // SAFETY: sysconf has no preconditions.
    let v = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if v > 0 { v as u64 } else { 100 }
}

#[cfg(test)]
mod tests {
    use super::role_in;

    fn args(line: &str) -> Vec<String> {
        line.split(' ').map(String::from).collect()
    }

    #[test]
    fn the_role_is_found_natively_and_under_qemu() {
        assert_eq!(
            role_in(&args("/t/release/phil-coproc fusion --config x")),
            "fusion"
        );
        assert_eq!(role_in(&args("phil-coproc run --config x")), "run");
        assert_eq!(
            role_in(&args(
                "/usr/bin/qemu-aarch64 /t/aarch64/phil-coproc gateway --config x"
            )),
            "gateway"
        );
        assert_eq!(role_in(&args("other-tool serve")), "serve");
        assert_eq!(role_in(&args("phil-coproc")), "");
    }
}
