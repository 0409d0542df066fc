//! The optional team key end to end: with it set on both sides, the robot's datagrams carry a
//! MAC and poses flow; a same-team program on the network, without the key or with a wrong one,
//! gets none of its samples fused and cannot take the robot's endpoint; a robot without the
//! key is refused (and the refusals are counted), never half-accepted.

use std::net::UdpSocket;
use std::time::Duration;

use phil_rio::{Client, Config};
use phil_tests::*;
use phil_tools::coproc_process::{CoprocService, ServiceOptions, find_coproc_binary};
use phil_wire::{
    DatagramWriter, DriveReading, DriveSample, Header, Kind, MAX_DATAGRAM_BYTES, Message,
    PROTOCOL_VERSION, Pose2d, Reject, Stamp, TeamKey,
};

const PASSPHRASE: &str = "team 9999 practice-field key";

fn keyed_service() -> CoprocService {
    let binary = find_coproc_binary().expect("phil-coproc binary (cargo build --release)");
    let mut options = ServiceOptions::unique("e2e-key", TEAM).expect("options");
    options.top_level_toml = format!("team_key = \"{PASSPHRASE}\"\n");
    CoprocService::start(&binary, options).expect("start phil-coproc")
}

fn client(service: &CoprocService, key: Option<&str>) -> Client {
    let mut config = Config::for_team(TEAM as u32)
        .unwrap()
        .with_coproc(service.addr);
    if let Some(k) = key {
        config = config.with_team_key(k);
    }
    Client::start(config).expect("client")
}

/// A same-team program sending drive samples that would move the robot 1000 m.
fn spoof(service: &CoprocService, key: Option<&TeamKey>, datagrams: u32) {
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut buf = [0u8; MAX_DATAGRAM_BYTES];
    for seq in 0..datagrams {
        let mut w = DatagramWriter::with_key(
            &mut buf,
            Header {
                version: PROTOCOL_VERSION,
                kind: Kind::Samples,
                team: TEAM,
                session_id: 0x5bad_5eed,
                seq,
            },
            key,
        );
        w.push(&Message::Drive(DriveSample {
            stamp: Stamp::robot(phil_rio::monotonic_us()),
            reading: DriveReading::Differential {
                left_m: 1000.0 + seq as f64,
                right_m: 1000.0 + seq as f64,
                left_mps: 0.0,
                right_mps: 0.0,
            },
        }))
        .unwrap();
        sock.send_to(w.finish(), service.addr).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn unauthenticated(client: &Client) -> u32 {
    client
        .status()
        .health
        .map(|h| h.rejected[Reject::Unauthenticated as usize])
        .unwrap_or(0)
}

#[test]
fn with_the_key_only_the_robot_is_heard() {
    let service = keyed_service();
    let robot = client(&service, Some(PASSPHRASE));
    wait_until_serving(&robot, 0.0);
    robot.set_pose(Pose2d::new(0.0, 0.0, 0.0), None);
    let d = drive_straight(&robot, -0.01, 1.0, 51);

    // Spoofers, unkeyed and wrongly keyed, while the robot keeps driving.
    let wrong = TeamKey::from_passphrase("not the team's key at all");
    let spoofers = std::thread::scope(|s| {
        s.spawn(|| spoof(&service, None, 50));
        s.spawn(|| spoof(&service, Some(&wrong), 50));
        drive_straight(&robot, d, 1.0, 100)
    });
    let d = drive_straight(&robot, spoofers, 0.0, 20);
    assert!(
        wait_for(Duration::from_secs(3), || {
            drive_straight(&robot, d, 0.0, 5);
            unauthenticated(&robot) >= 100
        }),
        "the gateway did not count the 100 spoofed datagrams: {}",
        unauthenticated(&robot)
    );
    let p = robot.latest_pose().expect("a pose");
    eprintln!(
        "robot at {:?} (drove {d:.3} m); {} datagrams refused as unauthenticated",
        p.pose,
        unauthenticated(&robot)
    );
    assert!(
        (p.pose.x_m - d).abs() < 0.01,
        "the spoofers moved the pose: {:?}, the robot is at {d}",
        p.pose
    );
    // Health still reaches the robot: its endpoint was never taken.
    let before = robot.status().health.map(|h| h.uptime_ms).unwrap_or(0);
    assert!(wait_for(Duration::from_secs(3), || {
        drive_straight(&robot, d, 0.0, 5);
        robot.status().health.is_some_and(|h| h.uptime_ms > before)
    }));

    // A robot program without the key is refused, not half-accepted: it never syncs.
    let keyless = client(&service, None);
    std::thread::sleep(Duration::from_millis(1500));
    assert!(!keyless.status().clock_synced, "a keyless client synced");
}

/// `phil-latency --team-key` measures a keyed gateway; without the key its probes are refused
/// (counted) and it says what to pass.
#[test]
fn phil_latency_probes_a_keyed_gateway_with_the_key_only() {
    let service = keyed_service();
    let robot = client(&service, Some(PASSPHRASE));
    wait_until_serving(&robot, 0.0);
    let bin = phil_tests::process::find_binary("phil-latency", "PHIL_LATENCY_BIN")
        .expect("phil-latency binary");
    let run = |key: Option<&str>| {
        let mut cmd = std::process::Command::new(&bin);
        cmd.args([
            "--json",
            "--quiet",
            "--count",
            "50",
            "--rate",
            "200",
            "--timeout-ms",
            "300",
        ]);
        cmd.args(["--team", &TEAM.to_string()]);
        if let Some(k) = key {
            cmd.args(["--team-key", k]);
        }
        cmd.arg(service.addr.to_string());
        cmd.output().expect("run phil-latency")
    };
    let keyed = run(Some(PASSPHRASE));
    let stdout = String::from_utf8_lossy(&keyed.stdout);
    let json: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap_or(""))
        .unwrap_or_else(|e| panic!("no JSON ({e}): {stdout}"));
    assert!(keyed.status.success(), "{stdout}");
    assert!(
        json["samples"].as_u64().is_some_and(|n| n >= 48),
        "keyed probes answered: {json}"
    );

    let plain = run(None);
    let err = String::from_utf8_lossy(&plain.stderr);
    let out = String::from_utf8_lossy(&plain.stdout);
    let answered = serde_json::from_str::<serde_json::Value>(out.lines().last().unwrap_or(""))
        .ok()
        .and_then(|j| j["samples"].as_u64())
        .unwrap_or(0);
    assert_eq!(
        answered, 0,
        "a keyed gateway answered unkeyed probes: {out}"
    );
    assert!(err.contains("--team-key"), "no hint about the key: {err}");
    // The gateway counted them.
    assert!(
        wait_for(Duration::from_secs(3), || {
            drive_straight(&robot, 0.0, 0.0, 5);
            unauthenticated(&robot) >= 50
        }),
        "refused probes not counted: {}",
        unauthenticated(&robot)
    );
}
