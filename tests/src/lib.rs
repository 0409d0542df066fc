//! phil's end-to-end test harness, in the spirit of ripgrep's `testutil`: the real service, real
//! child processes, real sockets. Every process-level test in the workspace lives in this
//! crate's `tests/` and uses these helpers; library tests stay beside their crates.
//!
//! - [`service`]: the co-processor service ([`Service`] for tests of the service itself; the
//!   [`start_service`] family for tests driving it through the real client);
//! - [`process`]: other child processes (the tools, in a shifted clock if asked), and `/proc`;
//! - [`raw`]: a robot that speaks raw datagrams;
//! - [`wait`]: polling until something holds;
//! - here: the real client against a service ([`start_client`], [`drive_straight`],
//!   [`wait_until_serving`]).

pub mod process;
pub mod raw;
pub mod service;
pub mod wait;

use std::time::{Duration, Instant};

use phil_rio::{Client, Config, ImuReading};
use phil_wire::DriveReading;

pub use process::{alive, role_children};
pub use service::{CoprocService, Service, ServiceOptions, coproc_bin, free_udp_port};
pub use wait::{wait_for, wait_for_some};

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

/// [`start_service`] with these config sections.
pub fn start_service_with(prefix: &str, extra_toml: &str) -> CoprocService {
    let mut options = ServiceOptions::unique(prefix, TEAM).expect("options");
    options.extra_toml = extra_toml.into();
    CoprocService::start(&coproc_bin(), options).expect("start phil-coproc")
}

/// A service instance (`instance`, `team`, loopback `port`) whose `CLOCK_MONOTONIC` runs
/// `shift_s` seconds away from ours ([`ServiceOptions::monotonic_shift_s`]); `None`: unshifted.
pub fn start_shifted_service(
    instance: &str,
    team: u16,
    port: u16,
    shift_s: Option<i64>,
) -> anyhow::Result<CoprocService> {
    let mut options = ServiceOptions::new(instance, team, port);
    options.monotonic_shift_s = shift_s;
    // A clock-shifted service's log is noise in these tests' output, as a ToolProcess's is.
    options.stderr_file = Some("/dev/null".into());
    CoprocService::start(&coproc_bin(), options)
}

pub fn start_client(service: &CoprocService) -> Client {
    Client::start(
        Config::for_team(TEAM as u32)
            .unwrap()
            .with_coproc(service.addr),
    )
    .expect("client")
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

/// The pid of the service's child process running `role` (gateway, fusion, publish, camera).
pub fn role_pid(service: &CoprocService, role: &str) -> Option<u32> {
    role_children(service.pid()?)
        .into_iter()
        .find(|(_, r)| r == role)
        .map(|(pid, _)| pid)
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
