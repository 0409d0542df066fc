//! Helpers for the end-to-end tests: the real `phil-coproc` binary, real UDP, real iceoryx2.

#![allow(dead_code)]

use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use phil_coproc::clock::monotonic_us;
use phil_wire::{
    ClockReport, DatagramWriter, DriveReading, DriveSample, Header, ImuSample, Kind,
    MAX_DATAGRAM_BYTES, Message, PROTOCOL_VERSION, PoseEstimate, ServiceHealth, Stamp, TeamFilter,
    TimeSyncReply, TimeSyncRequest, decode, encode_one, imu_valid,
};

pub const BIN: &str = env!("CARGO_BIN_EXE_phil-coproc");

/// A free UDP port on loopback (bound once, then released).
pub fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A unique instance name per test and run.
pub fn unique_instance(tag: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos();
    format!("t-{tag}-{}-{nanos:x}", std::process::id())
}

/// Pids of `parent`'s live children, with their role (the first argument).
pub fn children(parent: u32) -> Vec<(u32, String)> {
    let mut out = Vec::new();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return out;
    };
    for entry in dir.flatten() {
        let Some(pid) = entry
            .file_name()
            .to_str()
            .and_then(|s| s.parse::<u32>().ok())
        else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        // The command name may contain spaces; fields after the closing ')' are fixed.
        let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
            continue;
        };
        let fields: Vec<&str> = rest.split_whitespace().collect();
        let (state, ppid) = (
            fields.first().copied(),
            fields.get(1).and_then(|p| p.parse().ok()),
        );
        if ppid != Some(parent) || state == Some("Z") {
            continue;
        }
        let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        let role = cmdline
            .split(|&b| b == 0)
            .nth(1)
            .map(|r| String::from_utf8_lossy(r).into_owned())
            .unwrap_or_default();
        out.push((pid, role));
    }
    out
}

/// utime + stime of a process, in clock ticks.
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

pub fn clock_ticks_per_s() -> u64 {
    // SAFETY: sysconf has no preconditions.
    let v = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if v > 0 { v as u64 } else { 100 }
}

pub fn kill(pid: u32, sig: libc::c_int) {
    // SAFETY: plain kill(2).
    unsafe { libc::kill(pid as libc::pid_t, sig) };
}

pub fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| {
            !s.rsplit_once(')')
                .is_some_and(|(_, r)| r.trim_start().starts_with('Z'))
        })
        .unwrap_or(false)
}

/// Polls `f` until it returns `Some` or `timeout` passes.
pub fn wait_for<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let end = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() >= end {
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A running supervisor. Dropping it kills it and every child it left.
/// `toml` with NetworkTables off unless it has an `[nt]` section of its own (pointing at a local
/// server): a test given a team number must not dial that team's roboRIO (`10.TE.AM.2`).
pub fn loopback_only(toml: &str) -> String {
    if toml.lines().any(|l| l.trim() == "[nt]") {
        toml.to_string()
    } else {
        format!("{toml}\n[nt]\nenabled = false\n")
    }
}

pub struct Service {
    pub child: Option<Child>,
    pub pid: u32,
    pub instance: String,
    pub addr: SocketAddr,
    pub stderr_path: PathBuf,
    known_children: Vec<u32>,
}

impl Service {
    pub fn start(instance: &str, port: u16) -> Service {
        Self::start_with(instance, port, &[])
    }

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
        let stderr_path = std::env::temp_dir().join(format!(
            "{instance}-{}.stderr",
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_nanos()
        ));
        let stderr = std::fs::File::create(&stderr_path).unwrap();
        let addr: SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
        // These tests check the service's plumbing against exact values, so they run the
        // deterministic dead-reckoning estimator (the EKF has tests of its own).
        let mut config_args: Vec<String> = Vec::new();
        if !extra_args.contains(&"--config") {
            let path = stderr_path.with_extension("toml");
            std::fs::write(
                &path,
                loopback_only("[fusion]\nestimator = \"dead_reckoning\"\n"),
            )
            .unwrap();
            config_args = vec!["--config".into(), path.display().to_string()];
        }
        let child = Command::new(BIN)
            .arg("run")
            .args(&config_args)
            .arg("--instance")
            .arg(instance)
            .arg("--bind")
            .arg(addr.to_string())
            .args(extra_args)
            .envs(env.iter().copied())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .expect("spawn phil-coproc");
        let pid = child.id();
        Service {
            child: Some(child),
            pid,
            instance: instance.into(),
            addr,
            stderr_path,
            known_children: Vec::new(),
        }
    }

    /// A new instance (named after `tag`) with this config file, its children running.
    pub fn start_with_config(tag: &str, toml: &str) -> Service {
        let instance = unique_instance(tag);
        let path = std::env::temp_dir().join(format!("{instance}.toml"));
        std::fs::write(&path, loopback_only(toml)).unwrap();
        let mut svc = Self::start_with(
            &instance,
            free_port(),
            &["--config", path.to_str().unwrap()],
        );
        svc.wait_children();
        svc
    }

    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr_path).unwrap_or_default()
    }

    /// Waits until all three children run; returns them as (pid, role).
    pub fn wait_children(&mut self) -> Vec<(u32, String)> {
        let pid = self.pid;
        let kids = wait_for(Duration::from_secs(10), || {
            let k = children(pid);
            (k.len() == 3).then_some(k)
        })
        .unwrap_or_else(|| panic!("children did not start; stderr:\n{}", self.stderr()));
        for (p, _) in &kids {
            if !self.known_children.contains(p) {
                self.known_children.push(*p);
            }
        }
        kids
    }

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

    /// SIGTERM and wait for the supervisor's exit.
    pub fn terminate(&mut self, timeout: Duration) -> Option<ExitStatus> {
        kill(self.pid, libc::SIGTERM);
        let child = self.child.as_mut()?;
        let status = wait_for(timeout, || child.try_wait().ok().flatten());
        if status.is_some() {
            self.child = None;
        }
        status
    }

    /// Kills everything without giving anyone a chance to clean up: SIGSTOP first, so no child
    /// reacts to the supervisor's death, then SIGKILL.
    pub fn kill_everything_hard(&mut self) {
        let mut pids: Vec<u32> = children(self.pid).into_iter().map(|(p, _)| p).collect();
        pids.push(self.pid);
        for &p in &pids {
            kill(p, libc::SIGSTOP);
        }
        for &p in &pids {
            kill(p, libc::SIGKILL);
        }
        if let Some(mut c) = self.child.take() {
            let _ = c.wait();
        }
        for &p in &pids {
            wait_for(Duration::from_secs(5), || (!alive(p)).then_some(()));
        }
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        let mut pids: Vec<u32> = children(self.pid).into_iter().map(|(p, _)| p).collect();
        pids.extend(self.known_children.iter().copied());
        if let Some(mut c) = self.child.take() {
            kill(self.pid, libc::SIGTERM);
            if wait_for(Duration::from_secs(5), || c.try_wait().ok().flatten()).is_none() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
        for p in pids {
            if alive(p) {
                kill(p, libc::SIGKILL);
            }
        }
        let _ = std::fs::remove_file(&self.stderr_path);
        // A supervisor that was SIGKILLed could not remove its effective config.
        let _ = std::fs::remove_file(
            std::env::temp_dir().join(format!("phil-coproc-{}-{}.toml", self.instance, self.pid)),
        );
    }
}

/// iceoryx2's console logger marks warnings, errors and fatal errors like this.
pub fn iceoryx2_complaints(stderr: &str) -> Vec<&str> {
    stderr
        .lines()
        .filter(|l| l.contains("[W]") || l.contains("[E]") || l.contains("[F]"))
        .collect()
}

/// A stand-in for the roboRIO client: one UDP socket, raw phil-wire datagrams.
pub struct Robot {
    pub socket: UdpSocket,
    pub server: SocketAddr,
    pub team: u16,
    pub session: u32,
    seq: u32,
}

impl Robot {
    pub fn new(server: SocketAddr, team: u16) -> Robot {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
        Robot {
            socket,
            server,
            team,
            session: rand::random::<u32>() | 1,
            seq: 0,
        }
    }

    pub fn send_raw(&self, bytes: &[u8]) {
        self.socket.send_to(bytes, self.server).unwrap();
    }

    pub fn send(&mut self, kind: Kind, msgs: &[Message]) {
        let mut buf = [0u8; MAX_DATAGRAM_BYTES];
        let mut w = DatagramWriter::new(
            &mut buf,
            Header {
                version: PROTOCOL_VERSION,
                kind,
                team: self.team,
                session_id: self.session,
                seq: self.seq,
            },
        );
        for m in msgs {
            w.push(m).unwrap();
        }
        self.seq += 1;
        let bytes = w.finish().to_vec();
        self.send_raw(&bytes);
    }

    /// Everything the service sent us within `timeout`.
    pub fn receive(&self, timeout: Duration) -> Vec<(Header, Message)> {
        let end = Instant::now() + timeout;
        let mut out = Vec::new();
        let mut buf = [0u8; 2048];
        while Instant::now() < end {
            if let Ok((n, _)) = self.socket.recv_from(&mut buf)
                && let Ok(d) = decode(&buf[..n], TeamFilter::Any)
            {
                for m in d.messages() {
                    out.push((d.header, m));
                }
            }
        }
        out
    }

    /// One time-sync exchange; retried until the gateway answers (it may still be starting).
    pub fn time_sync(&mut self, timeout: Duration) -> Option<(Header, TimeSyncReply, u64, u64)> {
        let end = Instant::now() + timeout;
        let mut buf = [0u8; 2048];
        let mut exchange = 0;
        while Instant::now() < end {
            exchange += 1;
            let t1 = monotonic_us();
            let req = Message::TimeSyncRequest(TimeSyncRequest {
                exchange,
                t1_robot_us: t1,
            });
            let mut out = [0u8; MAX_DATAGRAM_BYTES];
            let bytes = encode_one(&mut out, self.team, self.session, self.seq, &req).unwrap();
            self.seq += 1;
            self.socket.send_to(bytes, self.server).unwrap();
            let wait_end = Instant::now() + Duration::from_millis(200);
            while Instant::now() < wait_end {
                let Ok((n, _)) = self.socket.recv_from(&mut buf) else {
                    continue;
                };
                let t4 = monotonic_us();
                let Ok(d) = decode(&buf[..n], TeamFilter::Any) else {
                    continue;
                };
                for m in d.messages() {
                    if let Message::TimeSyncReply(r) = m
                        && r.exchange == exchange
                    {
                        return Some((d.header, r, t1, t4));
                    }
                }
            }
        }
        None
    }

    /// Poses received within `timeout`, in arrival order.
    pub fn poses(&self, timeout: Duration) -> Vec<PoseEstimate> {
        self.receive(timeout)
            .into_iter()
            .filter_map(|(_, m)| match m {
                Message::Pose(p) => Some(p),
                _ => None,
            })
            .collect()
    }

    /// Waits for a pose matching `pred`, collecting every pose seen on the way.
    pub fn wait_pose(
        &self,
        timeout: Duration,
        mut pred: impl FnMut(&PoseEstimate) -> bool,
    ) -> (Option<PoseEstimate>, Vec<PoseEstimate>) {
        let end = Instant::now() + timeout;
        let mut seen = Vec::new();
        while Instant::now() < end {
            for p in self.poses(Duration::from_millis(50)) {
                seen.push(p);
                if pred(&p) {
                    return (Some(p), seen);
                }
            }
        }
        (None, seen)
    }

    /// Sends a stand-still drive sample at wheel distance `d_m` until its pose comes back: proves
    /// gateway, fusion and publish are all connected. Harmless to the estimate (no motion).
    pub fn wait_pipeline(&mut self, d_m: f64, timeout: Duration) -> Option<PoseEstimate> {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            let t = monotonic_us();
            self.send(Kind::Samples, &[clock_synced(), tank(t, d_m, d_m)]);
            if let (Some(p), _) = self.wait_pose(Duration::from_millis(200), |p| p.stamp.t_us == t)
            {
                return Some(p);
            }
        }
        None
    }

    pub fn wait_health(
        &self,
        timeout: Duration,
        mut pred: impl FnMut(&ServiceHealth) -> bool,
    ) -> Option<ServiceHealth> {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            for (_, m) in self.receive(Duration::from_millis(50)) {
                if let Message::Health(h) = m
                    && pred(&h)
                {
                    return Some(h);
                }
            }
        }
        None
    }
}

pub fn clock_synced() -> Message {
    Message::Clock(ClockReport {
        offset_us: 0,
        uncertainty_us: 50,
        server_session: 0,
        synced: true,
    })
}

pub fn imu_yaw(t_us: u64, yaw_rad: f64) -> Message {
    Message::Imu(ImuSample {
        stamp: Stamp::robot(t_us),
        valid: imu_valid::YAW,
        yaw_rad,
        ..Default::default()
    })
}

pub fn tank(t_us: u64, left_m: f64, right_m: f64) -> Message {
    Message::Drive(DriveSample {
        stamp: Stamp::robot(t_us),
        reading: DriveReading::Differential {
            left_m,
            right_m,
            left_mps: 0.0,
            right_mps: 0.0,
        },
    })
}

/// Drives straight ahead `metres` in `steps` datagrams (clock report, gyro, wheels), like a robot
/// at 50 Hz would, with stamps from `t0_us` (robot clock = co-processor clock here) and wheel
/// distances from `d0_m`. Returns the stamp of the last drive sample.
pub fn drive_from(
    robot: &mut Robot,
    t0_us: u64,
    d0_m: f64,
    metres: f64,
    steps: u64,
    gyro: f64,
) -> u64 {
    let mut t = t0_us;
    for i in 0..=steps {
        t = t0_us + i * 20_000;
        let d = d0_m + metres * i as f64 / steps as f64;
        robot.send(
            Kind::Samples,
            &[clock_synced(), imu_yaw(t, gyro), tank(t, d, d)],
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    t
}

/// [`drive_from`] wheel distance 0.
pub fn drive_straight(robot: &mut Robot, t0_us: u64, metres: f64, steps: u64, gyro: f64) -> u64 {
    drive_from(robot, t0_us, 0.0, metres, steps, gyro)
}
