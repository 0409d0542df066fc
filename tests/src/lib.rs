//! Helpers for phil's end-to-end tests: start the real service, find its processes, drive a
//! real client against it.

pub mod process;

use std::time::{Duration, Instant};

use phil_rio::{Client, Config, ImuReading};
use phil_tools::coproc_process::{CoprocService, ServiceOptions, find_coproc_binary};
use phil_wire::DriveReading;

pub const TEAM: u16 = 9999;

/// Starts a service instance with a unique name on a free loopback port.
pub fn start_service(prefix: &str) -> CoprocService {
    start_service_with(prefix, "")
}

/// Like [`start_service`] with the deterministic dead-reckoning estimator, for tests that check
/// the pipeline's plumbing against exact values.
pub fn start_dead_reckoning_service(prefix: &str) -> CoprocService {
    start_service_with(prefix, "[fusion]\nestimator = \"dead_reckoning\"\n")
}

fn start_service_with(prefix: &str, extra_toml: &str) -> CoprocService {
    let binary =
        find_coproc_binary().expect("phil-coproc binary (run `cargo build --release` first)");
    let mut options = ServiceOptions::unique(prefix, TEAM).expect("options");
    options.extra_toml = extra_toml.into();
    CoprocService::start(&binary, options).expect("start phil-coproc")
}

pub fn start_client(service: &CoprocService) -> Client {
    Client::start(
        Config::for_team(TEAM as u32)
            .unwrap()
            .with_coproc(service.addr),
    )
    .expect("client")
}

/// Waits until `cond` holds, polling; false on timeout.
pub fn wait_for(timeout: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    cond()
}

/// A robot driving straight along +x at `speed_mps`, fed at 100 Hz for `ticks` ticks starting at
/// distance `start_m`. Returns the distance reached.
pub fn drive_straight(client: &Client, start_m: f64, speed_mps: f64, ticks: u32) -> f64 {
    let mut d = start_m;
    for _ in 0..ticks {
        d += speed_mps * 0.01;
        let imu = ImuReading {
            yaw_rad: Some(0.0),
            rate_rad_s: Some([0.0; 3]),
            accel_m_s2: Some([0.0, 0.0, 9.81]),
            temperature_c: None,
        };
        let drive = DriveReading::Differential {
            left_m: d,
            right_m: d,
            left_mps: speed_mps,
            right_mps: speed_mps,
        };
        client.feed(None, Some(&imu), Some(&drive));
        std::thread::sleep(Duration::from_millis(10));
    }
    d
}

/// Direct children of `pid` with their command lines (from /proc).
pub fn children_of(pid: u32) -> Vec<(u32, String)> {
    process::children_of(pid)
        .into_iter()
        .map(|child| {
            let cmd = std::fs::read(format!("/proc/{child}/cmdline"))
                .map(|b| String::from_utf8_lossy(&b).replace('\0', " "))
                .unwrap_or_default();
            (child, cmd)
        })
        .collect()
}

/// A bare UDP echo server on loopback (std sockets, one blocking thread): the reference the
/// latency benchmarks compare phil with. A 1-byte datagram `0xFF` stops it.
pub fn spawn_udp_echo() -> std::net::SocketAddr {
    let server = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = server.local_addr().unwrap();
    std::thread::spawn(move || {
        let mut buf = [0u8; 1500];
        while let Ok((n, from)) = server.recv_from(&mut buf) {
            if n == 1 && buf[0] == 0xFF {
                break;
            }
            let _ = server.send_to(&buf[..n], from);
        }
    });
    addr
}

/// The pid of the service's child process running `role` (gateway, fusion, publish).
pub fn role_pid(service: &CoprocService, role: &str) -> Option<u32> {
    let sup = service.pid()?;
    children_of(sup)
        .into_iter()
        .find(|(_, cmd)| cmd.split_whitespace().any(|w| w == role))
        .map(|(pid, _)| pid)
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

/// Waits until the whole pipeline serves poses (time sync alone only proves the gateway is up;
/// fusion and publish may still be starting on a loaded machine), feeding a standing-still robot
/// at `distance_m`. Panics after 15 s.
pub fn wait_until_serving(client: &Client, distance_m: f64) {
    assert!(
        wait_for(Duration::from_secs(15), || client.status().clock_synced),
        "client never synced with the gateway"
    );
    let deadline = Instant::now() + Duration::from_secs(15);
    let still = DriveReading::Differential {
        left_m: distance_m,
        right_m: distance_m,
        left_mps: 0.0,
        right_mps: 0.0,
    };
    let imu = ImuReading {
        yaw_rad: Some(0.0),
        ..Default::default()
    };
    while client.latest_pose().is_none() {
        assert!(Instant::now() < deadline, "no pose came back within 15 s");
        client.feed(None, Some(&imu), Some(&still));
        std::thread::sleep(Duration::from_millis(10));
    }
}
