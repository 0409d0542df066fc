//! The fault suite (issue 17): a robot drives straight at 1 m/s through the real client, UDP and
//! service while one fault strikes, and each case asserts
//! * its outage at the robot: the longest time without a new pose, from the fault on;
//! * its counters: where the fault shows up (health, the client's status);
//! * the pose error after recovery, against the encoders' distance (the exact truth here).
//!
//! Faults: SIGKILL of each process and of the whole service (then a clean restart of the same
//! instance), a robot-code restart, 30 % loss, 2 s loss bursts, duplication, reordering,
//! corruption (through `phil-netem`'s relay), floods of each kind of bad datagram, a same-team
//! spoofer, and bad values in every input. Prints the table (`-- --nocapture`).

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use phil_coproc::camera::sim_truth::TruthPublisher;
use phil_net::netem::{Blackout, Impairment, Netem, NetemConfig};
use phil_rio::{Client, Config, FeedOutcome, ImuReading};
use phil_tests::*;
use phil_wire::{
    DatagramWriter, DriveReading, DriveSample, Header, Kind, MAX_DATAGRAM_BYTES, Message,
    PROTOCOL_VERSION, Pose2d, Reject, ServiceHealth, Stamp, VisionFix,
};

/// Each process restart's outage at the robot (issue 17).
const RESTART_OUTAGE: Duration = Duration::from_millis(250);
/// What a fault may cost that should cost nothing (scheduling on a loaded 2-core machine).
const NO_OUTAGE: Duration = Duration::from_millis(150);
/// Pose error after recovery.
const ERROR_AFTER_M: f64 = 0.01;
const TICK: Duration = Duration::from_millis(10);

/// A robot driving straight along +x at 1 m/s, read at 100 Hz, that watches its poses.
struct Robot {
    client: Client,
    /// Distance driven (the truth: x).
    driven_m: f64,
    /// The encoders read `driven_m − encoder_zero_m` (a restarted program's start from 0).
    encoder_zero_m: f64,
    speed_mps: f64,
    last_arrival: Option<u64>,
    last_change: Instant,
    longest: Duration,
    /// When the last read was taken (robot clock).
    last_read_us: Option<u64>,
    /// Reads are stamped this far from when they are taken (0: right; else a wrong clock).
    stamp_shift_us: i64,
    /// `feed` calls that returned `Rejected`.
    feeds_refused: u64,
    /// Where the robot starts on the field (it drives along +x from here).
    start: (f64, f64),
    /// The synthetic camera's truth, when the service has one.
    truth: Option<TruthPublisher>,
}

impl Robot {
    fn new(client: Client) -> Robot {
        Robot {
            client,
            driven_m: 0.0,
            encoder_zero_m: 0.0,
            speed_mps: 1.0,
            last_arrival: None,
            last_change: Instant::now(),
            longest: Duration::ZERO,
            last_read_us: None,
            stamp_shift_us: 0,
            feeds_refused: 0,
            start: (0.0, 0.0),
            truth: None,
        }
    }

    /// One loop: move (at the speed, over the time since the last read), feed gyro and wheels
    /// stamped now, look for a new pose.
    fn tick(&mut self) {
        let now_us = self.client.now_us();
        let dt_s = self
            .last_read_us
            .map_or(0.0, |t| (now_us - t) as f64 * 1e-6);
        self.last_read_us = Some(now_us);
        self.driven_m += self.speed_mps * dt_s;
        let imu = ImuReading {
            yaw_rad: Some(0.0),
            rate_rad_s: Some([0.0; 3]),
            ..Default::default()
        };
        let e = self.driven_m - self.encoder_zero_m;
        let drive = DriveReading::Differential {
            left_m: e,
            right_m: e,
            left_mps: self.speed_mps,
            right_mps: self.speed_mps,
        };
        let stamp_us = now_us.saturating_add_signed(self.stamp_shift_us);
        if let FeedOutcome::Rejected(_) = self.client.feed(Some(stamp_us), Some(&imu), Some(&drive))
        {
            self.feeds_refused += 1;
        }
        if let (Some(t), Some(coproc_us)) = (&self.truth, self.client.robot_to_coproc_us(now_us)) {
            let _ = t.publish(coproc_us, self.truth_pose());
        }
        std::thread::sleep(TICK);
        self.observe();
    }

    fn observe(&mut self) {
        if let Some(p) = self.client.latest_pose()
            && self.last_arrival != Some(p.received_robot_us)
        {
            self.longest = self.longest.max(self.last_change.elapsed());
            self.last_arrival = Some(p.received_robot_us);
            self.last_change = Instant::now();
        }
    }

    fn drive_for(&mut self, d: Duration) {
        let end = Instant::now() + d;
        while Instant::now() < end {
            self.tick();
        }
    }

    /// Drives until a pose is back, for the start.
    fn until_serving(&mut self) {
        let end = Instant::now() + Duration::from_secs(15);
        self.speed_mps = 0.0;
        while self.client.latest_pose().is_none() {
            assert!(Instant::now() < end, "no pose within 15 s");
            self.tick();
        }
        let _ = self.set_pose_to_truth();
        self.drive_for(Duration::from_millis(200));
        self.speed_mps = 1.0;
    }

    /// Outages count from now on.
    fn start_watching(&mut self) {
        self.observe();
        self.longest = Duration::ZERO;
        self.last_change = Instant::now();
    }

    fn outage(&self) -> Duration {
        self.longest.max(self.last_change.elapsed())
    }

    /// Stops, stands 0.5 s (and for as long as the link is still down), and returns the
    /// distance from the truth of a pose of the standing robot.
    fn stop_and_error(&mut self) -> f64 {
        self.speed_mps = 0.0;
        let stopped_us = self.client.now_us();
        self.drive_for(Duration::from_millis(500));
        let end = Instant::now() + Duration::from_secs(5);
        while self
            .client
            .latest_pose()
            .is_none_or(|p| p.t_robot_us < stopped_us + 100_000)
            && Instant::now() < end
        {
            self.tick();
        }
        self.error()
    }

    /// Where the robot is.
    fn truth_pose(&self) -> Pose2d {
        Pose2d::new(self.start.0 + self.driven_m, self.start.1, 0.0)
    }

    /// "The robot is here", as robot code says it.
    fn set_pose_to_truth(&self) -> FeedOutcome {
        self.client.set_pose(self.truth_pose(), None)
    }

    /// Stops, sets the pose as robot code does standing still (a set_pose applies at the next
    /// drive sample), and drives on at 1 m/s.
    fn reanchor_standing(&mut self) -> FeedOutcome {
        self.speed_mps = 0.0;
        self.drive_for(Duration::from_millis(50));
        let set = self.set_pose_to_truth();
        self.drive_for(Duration::from_millis(50));
        self.speed_mps = 1.0;
        set
    }

    fn error(&self) -> f64 {
        let t = self.truth_pose();
        self.client.latest_pose().map_or(f64::INFINITY, |p| {
            (p.pose.x_m - t.x_m).hypot(p.pose.y_m - t.y_m)
        })
    }

    /// The newest health report, after one more has come in.
    fn fresh_health(&mut self) -> ServiceHealth {
        let old = self.client.status().health.map(|h| h.stamp.t_us);
        let end = Instant::now() + Duration::from_secs(3);
        while Instant::now() < end {
            if let Some(h) = self.client.status().health
                && Some(h.stamp.t_us) != old
            {
                return h;
            }
            self.tick();
        }
        panic!("no health report within 3 s");
    }
}

fn client_to(addr: SocketAddr) -> Client {
    Client::start(Config::for_team(TEAM as u32).unwrap().with_coproc(addr)).expect("client")
}

struct Row {
    fault: String,
    outage: Duration,
    error_m: f64,
    counters: String,
}

#[derive(Default)]
struct Suite {
    rows: Vec<Row>,
    failures: Vec<String>,
}

impl Suite {
    fn check(&mut self, fault: &str, what: &str, ok: bool) {
        if !ok {
            self.failures.push(format!("{fault}: {what}"));
        }
    }

    fn row(
        &mut self,
        fault: &str,
        outage: Duration,
        max_outage: Duration,
        error_m: f64,
        counters: String,
    ) {
        self.check(
            fault,
            &format!("outage {outage:?} > {max_outage:?}"),
            outage <= max_outage,
        );
        self.check(
            fault,
            &format!("pose {error_m:.4} m off after recovery"),
            error_m <= ERROR_AFTER_M,
        );
        eprintln!("{fault}: outage {outage:?}, error {error_m:.4} m, {counters}");
        self.rows.push(Row {
            fault: fault.into(),
            outage,
            error_m,
            counters,
        });
    }

    fn table(&self) -> String {
        let mut s = String::from(
            "| fault | longest gap between poses at the robot | pose error after | counters |\n|---|---|---|---|\n",
        );
        for r in &self.rows {
            s += &format!(
                "| {} | {} ms | {:.1} mm | {} |\n",
                r.fault,
                r.outage.as_millis(),
                r.error_m * 1e3,
                r.counters
            );
        }
        s
    }
}

fn kill(pid: u32) {
    // SAFETY: SIGKILL to a process this test started (the service or one of its children).
    unsafe { libc::kill(pid as i32, libc::SIGKILL) };
}

/// SIGKILL of one of the service's processes mid-drive.
fn process_kill(suite: &mut Suite, role: &str) {
    let fault = format!("SIGKILL {role}");
    let service = start_service(&format!("fault-kill-{role}"));
    let mut robot = Robot::new(start_client(&service));
    robot.until_serving();
    robot.drive_for(Duration::from_secs(1));
    let victim = role_pid(&service, role).expect("the process");
    robot.start_watching();
    kill(victim);
    robot.drive_for(Duration::from_secs(2));
    let outage = robot.outage();
    let error = robot.stop_and_error();
    let h = robot.fresh_health();
    let restarted = role_pid(&service, role);
    suite.check(
        &fault,
        "not restarted",
        restarted.is_some_and(|p| p != victim),
    );
    suite.check(&fault, "health shows no restart", h.process_restarts >= 1);
    if role == "fusion" {
        suite.check(&fault, "fusion did not resume", h.fusion.resumed == 1);
    }
    let counters = format!(
        "process_restarts {}{}",
        h.process_restarts,
        if role == "fusion" {
            format!(", fusion resumed {}", h.fusion.resumed)
        } else {
            String::new()
        }
    );
    suite.row(&fault, outage, RESTART_OUTAGE, error, counters);
}

/// SIGKILL of the supervisor: its children go with it; the same instance starts again clean
/// (as systemd restarts it) and the robot, seeing a new co-processor session, sets its pose.
fn whole_service_kill(suite: &mut Suite) {
    let fault = "SIGKILL supervisor (whole tree), same instance restarted";
    let binary = coproc_bin();
    let mut service = start_service("fault-kill-all");
    let options = service.options.clone();
    let mut robot = Robot::new(start_client(&service));
    robot.until_serving();
    robot.drive_for(Duration::from_secs(1));
    let children: Vec<u32> = role_children(service.pid().unwrap())
        .into_iter()
        .map(|(p, _)| p)
        .collect();
    robot.start_watching();
    kill(service.pid().unwrap());
    robot.drive_for(Duration::from_millis(300));
    let orphans = children.iter().filter(|&&p| alive(p)).count();
    suite.check(
        fault,
        &format!("{orphans} children outlived the supervisor"),
        orphans == 0,
    );
    service.stop(Duration::from_millis(100));
    drop(service);
    let restarted_at = Instant::now();
    let service = CoprocService::start(&binary, options).expect("restart");
    let sessions_before = robot.client.status().clock_resets;
    let end = Instant::now() + Duration::from_secs(10);
    let first_pose = loop {
        robot.tick();
        if robot.last_change > restarted_at {
            break Some(robot.last_change - restarted_at);
        }
        if Instant::now() > end {
            break None;
        }
    };
    suite.check(
        fault,
        "no pose within 10 s of the restart",
        first_pose.is_some(),
    );
    // A new service starts at the origin; robot code re-anchors it (README: "Where the pose
    // starts"): here with the pose it knows.
    let error_before = robot.error();
    let set = robot.reanchor_standing();
    robot.drive_for(Duration::from_secs(1));
    let outage = robot.outage();
    let error = robot.stop_and_error();
    let resets = robot.client.status().clock_resets - sessions_before;
    let h = robot.fresh_health();
    let counters = format!(
        "first pose {} ms after the restart; before set_pose {:.2} m off; client clock_resets +{resets}; set_pose {set:?}, {} rejected, gateway samples unsynced {}",
        first_pose.map_or(0, |d| d.as_millis()),
        error_before,
        h.fusion.set_pose_rejected,
        h.samples_unsynced
    );
    // The outage is the restart's (a few hundred ms to start four processes) plus the 300 ms
    // the service was down; not a process restart's bound.
    suite.row(fault, outage, Duration::from_secs(3), error, counters);
    drop(service);
}

/// The co-processor comes back on another clock (rebooted, or its service restarted in a time
/// namespace 1000 s ahead): the client sees a new session and a clock step, re-syncs, holds its
/// samples meanwhile, and the robot's poses carry correct robot-clock stamps again.
fn coproc_clock_step(suite: &mut Suite) {
    let fault = "co-processor back on a clock 1000 s ahead (whole tree killed)";
    if let Err(why) = phil_tests::process::time_namespaces_available() {
        suite.check(fault, &format!("needs time namespaces: {why}"), false);
        return;
    }
    let mut service = start_service("fault-clock-step");
    let (instance, port) = (service.options.instance.clone(), service.options.port);
    let mut robot = Robot::new(start_client(&service));
    robot.until_serving();
    robot.drive_for(Duration::from_secs(1));
    robot.start_watching();
    kill(service.pid().unwrap());
    robot.drive_for(Duration::from_millis(300));
    service.stop(Duration::from_millis(100));
    drop(service);
    let shifted = phil_tests::start_shifted_service(&instance, TEAM, port, Some(1000))
        .expect("restart on a shifted clock");
    let resets_before = robot.client.status().clock_resets;
    let restarted_at = Instant::now();
    while robot.last_change < restarted_at && restarted_at.elapsed() < Duration::from_secs(10) {
        robot.tick();
    }
    robot.reanchor_standing();
    robot.drive_for(Duration::from_secs(1));
    let outage = robot.outage();
    let error = robot.stop_and_error();
    let st = robot.client.status();
    let offset_s = st.offset_us as f64 * 1e-6;
    let age_ms = robot
        .client
        .latest_pose()
        .map_or(f64::INFINITY, |p| p.age_us as f64 * 1e-3);
    suite.check(
        fault,
        &format!("offset {offset_s:.6} s, not 1000 s"),
        (offset_s - 1000.0).abs() < 0.001,
    );
    suite.check(
        fault,
        &format!("the newest pose is {age_ms:.1} ms old: its stamp is off"),
        age_ms < 50.0,
    );
    let counters = format!(
        "client offset {offset_s:.6} s, clock_resets +{}, newest pose {age_ms:.1} ms old",
        st.clock_resets - resets_before
    );
    suite.row(fault, outage, Duration::from_secs(3), error, counters);
    drop(shifted);
}

/// The robot stamps its reads from a wrong clock for 0.5 s (1 h ahead, then 1 h behind): the
/// client refuses and counts them; the wheels' distance carries over the gap.
fn robot_clock_step(suite: &mut Suite) {
    let fault = "robot stamps from a wrong clock for 0.5 s (1 h ahead, then 1 h behind)";
    let service = start_service("fault-robot-clock");
    let mut robot = Robot::new(start_client(&service));
    robot.until_serving();
    robot.drive_for(Duration::from_millis(500));
    let before = robot.client.status().samples_rejected;
    robot.start_watching();
    robot.stamp_shift_us = 3_600_000_000;
    robot.drive_for(Duration::from_millis(250));
    robot.stamp_shift_us = -3_600_000_000;
    robot.drive_for(Duration::from_millis(250));
    robot.stamp_shift_us = 0;
    robot.drive_for(Duration::from_secs(1));
    let outage = robot.outage();
    let error = robot.stop_and_error();
    let refused = robot.client.status().samples_rejected - before;
    // Two samples (IMU, drive) a read, ~50 reads: all refused, each feed call saying so.
    suite.check(
        fault,
        &format!("{refused} samples refused, not the ~100 stamped wrong"),
        (90..=110).contains(&refused),
    );
    suite.check(
        fault,
        &format!(
            "{} feed calls returned Rejected, not the ~50 stamped wrong",
            robot.feeds_refused
        ),
        (45..=55).contains(&robot.feeds_refused),
    );
    let counters = format!(
        "client samples_rejected +{refused}, {} feed calls returned Rejected",
        robot.feeds_refused
    );
    suite.row(
        fault,
        outage,
        Duration::from_millis(500) + RESTART_OUTAGE,
        error,
        counters,
    );
}

/// The robot program restarts: a new client session, encoders from 0.
fn robot_code_restart(suite: &mut Suite) {
    let fault = "robot-code restart (new session, encoders at 0)";
    let service = start_service("fault-robot-restart");
    let mut robot = Robot::new(start_client(&service));
    robot.until_serving();
    robot.drive_for(Duration::from_secs(1));
    robot.speed_mps = 0.0;
    robot.drive_for(Duration::from_millis(100));
    robot.start_watching();
    robot.client = start_client(&service);
    robot.encoder_zero_m = robot.driven_m;
    // A restarting program leaves the robot disabled: it stands until the new session is the
    // robot (its first pose), then drives on. (Moving at that instant can cost one read's
    // motion: fusion learns of the new session from the gateway's endpoint topic, which may
    // reach it a batch after the session's first samples; see the closing note of issue 17.)
    let restarted_at = Instant::now();
    while robot.last_change < restarted_at && restarted_at.elapsed() < Duration::from_secs(3) {
        robot.tick();
    }
    robot.drive_for(Duration::from_millis(100));
    robot.speed_mps = 1.0;
    robot.drive_for(Duration::from_secs(1));
    let outage = robot.outage();
    let error = robot.stop_and_error();
    let h = robot.fresh_health();
    suite.check(
        fault,
        "not counted as a rebaseline",
        h.fusion.rebaselines >= 1,
    );
    let counters = format!("fusion rebaselines {}", h.fusion.rebaselines);
    // From the old program's last read to the new one's first pose: the new client starts,
    // syncs its clock and takes over once the old session has gone quiet. A real robot program
    // takes seconds to restart; this is what phil adds to it.
    suite.row(fault, outage, Duration::from_secs(1), error, counters);
}

/// The link through `phil-netem`'s relay with `config` applied; returns (outage, error, stats).
fn through_relay(
    suite: &mut Suite,
    fault: &str,
    tag: &str,
    impair: impl Fn(&mut NetemConfig),
    run_for: Duration,
    max_outage: Duration,
    counted: impl Fn(&ServiceHealth, &phil_net::netem::NetemStats) -> Result<String, String>,
) {
    let service = start_service(tag);
    let mut config = NetemConfig::new("127.0.0.1:0".parse().unwrap(), service.addr);
    impair(&mut config);
    let netem = Netem::start(config).expect("relay");
    let mut robot = Robot::new(client_to(netem.local_addr()));
    robot.until_serving();
    robot.start_watching();
    robot.drive_for(run_for);
    let outage = robot.outage();
    let error = robot.stop_and_error();
    let h = robot.fresh_health();
    let stats = netem.stats();
    let counters = match counted(&h, &stats) {
        Ok(c) => c,
        Err(e) => {
            suite.check(fault, &e, false);
            e
        }
    };
    suite.row(fault, outage, max_outage, error, counters);
}

/// The same impairment in both directions.
fn both_ways(c: &mut NetemConfig, i: Impairment) {
    c.up = i;
    c.down = i;
}

fn lossy(p: f64) -> Impairment {
    Impairment {
        loss: p,
        ..Impairment::default()
    }
}

fn impaired_links(suite: &mut Suite) {
    through_relay(
        suite,
        "30 % loss both ways",
        "fault-loss",
        |c| both_ways(c, lossy(0.3)),
        Duration::from_secs(3),
        RESTART_OUTAGE,
        |_, s| {
            let ok = s.up.dropped > 0 && s.down.dropped > 0;
            let c = format!("relay dropped {} up, {} down", s.up.dropped, s.down.dropped);
            if ok { Ok(c) } else { Err(c) }
        },
    );
    // The relay started before the robot synced: blackouts at 4 s and 8 s after its start.
    through_relay(
        suite,
        "2 s loss bursts (every 4 s)",
        "fault-burst",
        |c| {
            c.blackout = Some(Blackout {
                every_us: 4_000_000,
                length_us: 2_000_000,
            })
        },
        Duration::from_secs(7),
        Duration::from_millis(2000) + RESTART_OUTAGE,
        |h, s| {
            let c = format!(
                "relay blacked out {} up, {} down; fusion drive received {}, inputs late {}, dropped late {}",
                s.up.blacked_out,
                s.down.blacked_out,
                h.fusion.drive_received,
                h.fusion.inputs_late,
                h.fusion.inputs_dropped_late
            );
            if s.up.blacked_out > 50 { Ok(c) } else { Err(c) }
        },
    );
    through_relay(
        suite,
        "20 % duplication, 20 % reordering",
        "fault-dup",
        |c| {
            both_ways(
                c,
                Impairment {
                    duplicate: 0.2,
                    reorder: 0.2,
                    ..Impairment::default()
                },
            )
        },
        Duration::from_secs(3),
        NO_OUTAGE,
        |h, s| {
            let c = format!(
                "relay duplicated {}, reordered {}; fusion inputs late {}, dropped late {}",
                s.up.duplicated + s.down.duplicated,
                s.up.reordered + s.down.reordered,
                h.fusion.inputs_late,
                h.fusion.inputs_dropped_late
            );
            if s.up.duplicated > 0 && s.up.reordered > 0 {
                Ok(c)
            } else {
                Err(c)
            }
        },
    );
    through_relay(
        suite,
        "10 % corruption both ways",
        "fault-corrupt",
        |c| {
            both_ways(
                c,
                Impairment {
                    corrupt: 0.1,
                    ..Impairment::default()
                },
            )
        },
        Duration::from_secs(3),
        RESTART_OUTAGE,
        |h, s| {
            let bad = h.rejected.iter().map(|&n| n as u64).sum::<u64>();
            let c = format!(
                "relay corrupted {} up; gateway rejected {bad} (bad CRC {}, other reasons {})",
                s.up.corrupted,
                h.rejected[Reject::BadCrc as usize],
                bad - h.rejected[Reject::BadCrc as usize] as u64
            );
            // Every corrupted datagram is refused (a flipped header byte may be refused for
            // its magic, version, team or kind before the CRC is looked at).
            if s.up.corrupted > 0 && bad >= s.up.corrupted * 9 / 10 && bad <= s.up.corrupted {
                Ok(c)
            } else {
                Err(c)
            }
        },
    );
}

fn header(team: u16, seq: u32) -> Header {
    Header {
        version: PROTOCOL_VERSION,
        kind: Kind::Samples,
        team,
        session_id: 0x0bad_f00d,
        seq,
    }
}

fn drive_datagram(team: u16, seq: u32, distance_m: f64) -> Vec<u8> {
    let mut buf = [0u8; MAX_DATAGRAM_BYTES];
    let mut w = DatagramWriter::new(&mut buf, header(team, seq));
    w.push(&Message::Drive(DriveSample {
        stamp: Stamp::robot(phil_rio::monotonic_us()),
        reading: DriveReading::Differential {
            left_m: distance_m,
            right_m: distance_m,
            left_mps: 0.0,
            right_mps: 0.0,
        },
    }))
    .unwrap();
    w.finish().to_vec()
}

/// Floods of each kind of bad datagram at the gateway, 400 of each over 1 s, while the robot
/// drives: each counted exactly by its reason.
fn floods(suite: &mut Suite) {
    let fault = "floods: random, truncated, bad CRC, other team, 64 KB (400 each in 1 s)";
    let service = start_service("fault-flood");
    let mut robot = Robot::new(start_client(&service));
    robot.until_serving();
    let before = robot.fresh_health().rejected;
    robot.start_watching();
    let target = service.addr;
    const EACH: u32 = 400;
    let flooder = std::thread::spawn(move || {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        for i in 0..EACH {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let random: Vec<u8> = (0..40).map(|k| (x >> (k % 8 * 8)) as u8 ^ k).collect();
            let mut random = random;
            random[0] = b'X'; // never "PH" by chance
            let mut bad_crc = drive_datagram(TEAM, i, 1.0);
            let n = bad_crc.len();
            bad_crc[n - 1] ^= 0xFF;
            for d in [
                random,
                b"PH".to_vec(),
                bad_crc,
                drive_datagram(1234, i, 500.0),
                vec![b'P'; 65_000],
            ] {
                let _ = sock.send_to(&d, target);
            }
            std::thread::sleep(Duration::from_micros(2500));
        }
    });
    robot.drive_for(Duration::from_millis(1500));
    flooder.join().unwrap();
    robot.drive_for(Duration::from_millis(500));
    let outage = robot.outage();
    let error = robot.stop_and_error();
    let h = robot.fresh_health();
    let delta = |r: Reject| h.rejected[r as usize] - before[r as usize];
    let mut counters = Vec::new();
    for (r, name) in [
        (Reject::BadMagic, "random"),
        (Reject::Truncated, "truncated"),
        (Reject::BadCrc, "bad CRC"),
        (Reject::WrongTeam, "other team"),
        (Reject::Oversized, "64 KB"),
    ] {
        let n = delta(r);
        counters.push(format!("{name} {n}/{EACH}"));
        suite.check(
            fault,
            &format!("{name}: {n} of {EACH} counted ({r:?})"),
            n == EACH,
        );
    }
    suite.row(fault, outage, NO_OUTAGE, error, counters.join(", "));
}

/// Another program with the robot's team number (no key) streams its own session's samples,
/// 1000 m away, while the robot drives: its samples are refused, the endpoint stays the robot's.
fn spoofer(suite: &mut Suite) {
    let fault = "same-team spoofer, no key (a real client, 50 Hz for 2 s)";
    let service = start_service("fault-spoof");
    let mut robot = Robot::new(start_client(&service));
    robot.until_serving();
    let before = robot.fresh_health().rejected[Reject::NotTheRobot as usize];
    robot.start_watching();
    let spoof = start_client(&service);
    let end = Instant::now() + Duration::from_secs(2);
    let mut sent = 0u32;
    while Instant::now() < end {
        let far = DriveReading::Differential {
            left_m: 1000.0 + sent as f64,
            right_m: 1000.0 + sent as f64,
            left_mps: 0.0,
            right_mps: 0.0,
        };
        if spoof.status().clock_synced {
            spoof.feed(None, None, Some(&far));
            sent += 1;
        }
        robot.tick();
        robot.tick();
    }
    let outage = robot.outage();
    let error = robot.stop_and_error();
    let h = robot.fresh_health();
    let refused = h.rejected[Reject::NotTheRobot as usize] - before;
    suite.check(fault, "the spoofer never synced", sent > 50);
    suite.check(
        fault,
        &format!("only {refused} of {sent} spoofed samples refused"),
        refused as f64 >= 0.9 * sent as f64,
    );
    suite.check(
        fault,
        "the robot lost its poses",
        robot.client.status().poses_received > 0 && spoof.latest_pose().is_none(),
    );
    let counters = format!(
        "{refused} of {sent} spoofed datagrams refused (not the robot); spoofer got {} poses",
        spoof.status().poses_received
    );
    suite.row(fault, outage, NO_OUTAGE, error, counters);
}

/// Bad values in every input mid-drive: each refused and counted, the pose unharmed.
fn bad_values(suite: &mut Suite) {
    let fault = "bad values (NaN, 1e300, 1000 m jump, set_pose 1e300, vision σ² < 0 and 1e300)";
    let service = start_service("fault-values");
    let mut robot = Robot::new(start_client(&service));
    robot.until_serving();
    robot.start_watching();
    robot.drive_for(Duration::from_millis(500));
    let c = &robot.client;
    let e = robot.driven_m - robot.encoder_zero_m;
    let wild = |left_m: f64, speed: f64| DriveReading::Differential {
        left_m,
        right_m: left_m,
        left_mps: speed,
        right_mps: speed,
    };
    let refused_at_feed = [
        c.feed(None, None, Some(&wild(f64::NAN, 1.0))),
        c.feed(
            None,
            Some(&ImuReading {
                yaw_rad: Some(f64::INFINITY),
                ..Default::default()
            }),
            None,
        ),
    ]
    .iter()
    .filter(|o| matches!(o, FeedOutcome::Rejected(_)))
    .count();
    std::thread::sleep(TICK);
    c.feed(None, None, Some(&wild(1e300, 1.0)));
    std::thread::sleep(TICK);
    c.feed(None, None, Some(&wild(e + 1000.0, 1.0)));
    std::thread::sleep(TICK);
    c.feed(None, None, Some(&wild(e, 1e300)));
    c.set_pose(Pose2d::new(1e300, 0.0, 0.0), None);
    let now = c.now_us();
    for cov in [-1.0, 1e300] {
        c.feed_vision(&VisionFix {
            stamp: Stamp::robot(now),
            camera_id: 0,
            tags_used: 2,
            pose: Pose2d::new(1e300, 0.0, 0.0),
            covariance: [cov, 0.0, 0.0, 0.0, cov, 0.0, 0.0, 0.0, cov],
            ambiguity: 0.0,
        });
    }
    robot.drive_for(Duration::from_secs(1));
    let outage = robot.outage();
    let error = robot.stop_and_error();
    let f = robot.fresh_health().fusion;
    suite.check(fault, "NaN / ∞ not refused at feed", refused_at_feed == 2);
    suite.check(
        fault,
        "wild drive samples not counted",
        f.drive_rejected >= 2,
    );
    suite.check(fault, "set_pose not counted", f.set_pose_rejected >= 1);
    suite.check(
        fault,
        "vision not counted",
        f.vision_invalid + f.vision_rejected >= 2,
    );
    let counters = format!(
        "refused at feed {refused_at_feed}; fusion drive_rejected {}, set_pose_rejected {}, vision invalid {} / rejected {}",
        f.drive_rejected, f.set_pose_rejected, f.vision_invalid, f.vision_rejected
    );
    suite.row(fault, outage, NO_OUTAGE, error, counters);
}

/// SIGKILL of the camera process: poses never depend on it (fusion dead-reckons on), the
/// supervisor restarts it, and its fixes come back.
fn camera_kill(suite: &mut Suite) {
    let fault = "SIGKILL camera (synthetic camera at 15 fps)";
    let binary = coproc_bin();
    let mut options = ServiceOptions::unique("fault-kill-camera", TEAM).unwrap();
    // Tags 25/26 (2026 field) on x = 4.022 face −x; the robot drives slowly towards them.
    options.extra_toml = "[[camera]]\nname = \"front\"\nsource = \"synthetic\"\nfps = 15.0\n\
        mount_translation_m = [0.25, 0.0, 0.45]\nmount_rotation_rad = [0.0, -0.2, 0.0]\n"
        .into();
    let instance = options.instance.clone();
    let service = CoprocService::start(&binary, options).expect("start");
    let mut robot = Robot::new(start_client(&service));
    robot.start = (0.5, 4.21);
    robot.truth = Some(TruthPublisher::new(&instance).expect("sim truth"));
    robot.until_serving();
    robot.speed_mps = 0.3;
    robot.drive_for(Duration::from_secs(2));
    let before = robot.fresh_health().fusion.vision_received;
    let victim = role_pid(&service, "camera").expect("camera process");
    robot.start_watching();
    kill(victim);
    robot.drive_for(Duration::from_secs(3));
    let outage = robot.outage();
    let error = robot.stop_and_error();
    let h = robot.fresh_health();
    let restarted = role_pid(&service, "camera");
    suite.check(
        fault,
        "not restarted",
        restarted.is_some_and(|p| p != victim),
    );
    suite.check(
        fault,
        &format!("no camera fixes before the kill ({before})"),
        before > 5,
    );
    let after = h.fusion.vision_received - before;
    suite.check(
        fault,
        &format!("only {after} fixes after the restart"),
        after > 5,
    );
    let counters = format!(
        "process_restarts {}, camera fixes {before} before the kill, {after} after ({} accepted in all)",
        h.process_restarts, h.fusion.vision_accepted
    );
    suite.row(fault, outage, NO_OUTAGE, error, counters);
}

/// The log's disk is full: every write to the service's stderr fails (ENOSPC, `/dev/full`).
/// Logging is best effort; the service runs, restarts a killed process and stops cleanly.
fn full_disk(suite: &mut Suite) {
    let fault = "log disk full (stderr → /dev/full), fusion SIGKILLed";
    let binary = coproc_bin();
    let mut options = ServiceOptions::unique("fault-full-disk", TEAM).unwrap();
    options.stderr_file = Some("/dev/full".into());
    let mut service = CoprocService::start(&binary, options).expect("start");
    let mut robot = Robot::new(start_client(&service));
    robot.until_serving();
    robot.drive_for(Duration::from_millis(500));
    let victim = role_pid(&service, "fusion").expect("fusion");
    robot.start_watching();
    kill(victim);
    robot.drive_for(Duration::from_secs(2));
    let outage = robot.outage();
    let error = robot.stop_and_error();
    let h = robot.fresh_health();
    suite.check(fault, "fusion not restarted", h.process_restarts >= 1);
    let status = service.stop(Duration::from_secs(5));
    suite.check(
        fault,
        &format!("did not stop cleanly: {status:?}"),
        status.is_some_and(|s| s.success()),
    );
    let counters = format!(
        "process_restarts {}, fusion resumed {}, clean stop {}",
        h.process_restarts,
        h.fusion.resumed,
        status.is_some_and(|s| s.success())
    );
    suite.row(fault, outage, RESTART_OUTAGE, error, counters);
}

/// The cases of one `PHIL_FAULT` group.
type Group = fn(&mut Suite);

#[test]
fn fault_suite() {
    let mut suite = Suite::default();
    // `PHIL_FAULT=<name>` runs one group: kill, whole, clock, restart, links, floods, spoofer,
    // values, disk.
    let only = std::env::var("PHIL_FAULT").ok();
    let groups: [(&str, Group); 9] = [
        ("kill", |s| {
            for role in ["gateway", "fusion", "publish"] {
                process_kill(s, role);
            }
            camera_kill(s);
        }),
        ("whole", whole_service_kill),
        ("clock", |s| {
            coproc_clock_step(s);
            robot_clock_step(s);
        }),
        ("restart", robot_code_restart),
        ("links", impaired_links),
        ("floods", floods),
        ("spoofer", spoofer),
        ("values", bad_values),
        ("disk", full_disk),
    ];
    for (name, run_group) in groups {
        if only.as_deref().is_none_or(|o| o == name) {
            run_group(&mut suite);
        }
    }
    assert!(!suite.rows.is_empty(), "PHIL_FAULT={only:?} names no group");
    eprintln!("\n{}", suite.table());
    assert!(suite.failures.is_empty(), "\n{}", suite.failures.join("\n"));
}
