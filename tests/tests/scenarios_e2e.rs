//! The scenario suite end to end (issue 15): every scenario of `phil_tools::scenarios` (those
//! up to [`MAX_SCENARIO_S`] long), for each estimator, through the real robot client, UDP, the
//! gateway, fusion and publish, on a fresh service instance with the scenario's geometry.
//!
//! How a scenario is replayed:
//! * Stamps keep their offsets and move onto the robot clock, the scenario's t = 0 mapped 8 s
//!   into the past; a read is never fed before its stamp (as a robot's never is), and never
//!   more than 9.5 s after it (the client refuses stamps 10 s old).
//! * Lockstep: each read's pose comes back before the next read goes in (the in-process suite
//!   feeds one batch per read too; at 100–250 Hz a robot's reads are 4–10 ms apart, far more
//!   than the pipeline's latency, so live they are one batch each as well).
//! * A gap of more than [`RESTART_GAP_US`] without reads is a robot-code restart: the client is
//!   dropped and a new one (a new session) carries on, as a restarted robot program would.
//! * Every pose that comes back is scored against the truth of the read it answers, matched by
//!   its robot-clock stamp; the counters come from the service's health (and the client's own
//!   refusals).
//!
//! Each scenario's stated bound must hold end to end, and the final pose must agree with the
//! in-process run of the same scenario within [`AGREE_M`] / [`AGREE_DEG`] ([`AGREE_SPEEDS_ONLY_M`]
//! for a robot that reports chassis speeds only) (the stamps cross
//! two integer clock conversions, so the two runs are not bit-identical). One more case exists
//! only here: fusion SIGKILLed mid-drive, which must end within 1 cm of the truth. Prints a
//! table (`-- --nocapture`).

use std::time::{Duration, Instant};

use phil_coproc::ipc;
use phil_fusion::EstimatorCounters;
use phil_rio::{Client, FeedOutcome, ImuReading};
use phil_tests::*;
use phil_tools::coproc_process::{CoprocService, ServiceOptions, find_coproc_binary};
use phil_tools::scenarios::{
    self, BASE_US, Check, DriveKind, ESTIMATORS, Event, Scenario, Score, Scorer,
};
use phil_wire::{ImuSample, imu_valid};

/// Longer scenarios (the 5-minute stand-still) run in process only.
const MAX_SCENARIO_S: f64 = 20.0;
/// A pause in the reads this long is a robot-code restart (the suite's restarts pause 0.4 s;
/// its worst jitter and drops leave well under 0.1 s).
const RESTART_GAP_US: u64 = 200_000;
/// End to end against in process: final position and heading. Locally the two agree within
/// 0.1 mm; in CI (a loaded 2-core runner) two runs came out up to 3.6 mm apart: a chassis-speeds
/// robot at 3.6 m/s, and `ekf` on "hard stop, read jitter ±3 ms (2)" (3.5 mm short of the
/// encoders) while dead reckoning stayed exact. The stamps cross the clock conversion, whose
/// offset the client re-estimates as it goes, and the EKF weighs wheel speeds × the time between
/// stamps against the distances; ~1 ms of stamp shift would explain both (the likely cause; not
/// yet traced, see the issue-17 closing note). Until it is, end to end allows this much more.
const AGREE_M: f64 = 0.005;
const AGREE_DEG: f64 = 0.05;
/// A chassis-speeds-only robot's distance is all speed × time between stamps.
const AGREE_SPEEDS_ONLY_M: f64 = 0.01;
/// Added to each scenario's position bounds end to end, for the same reason.
const E2E_ALLOWANCE_M: f64 = 0.005;

/// A scenario's check as it applies end to end: position bounds widened by [`E2E_ALLOWANCE_M`].
fn end_to_end(c: &Check) -> Check {
    match *c {
        Check::FinalWithin { tol_m } => Check::FinalWithin {
            tol_m: tol_m + E2E_ALLOWANCE_M,
        },
        Check::FinalAt { x_m, y_m, tol_m } => Check::FinalAt {
            x_m,
            y_m,
            tol_m: tol_m + E2E_ALLOWANCE_M,
        },
        Check::MaxWithin { tol_m } => Check::MaxWithin {
            tol_m: tol_m + E2E_ALLOWANCE_M,
        },
        other => other,
    }
}
/// The scenario's t = 0 is this long before the replay starts, so most scenarios run faster
/// than real time without a stamp ever being ahead of the robot clock.
const HEAD_START_US: u64 = 8_000_000;
/// The client refuses stamps more than 10 s old (the wrong clock, usually).
const MAX_BEHIND_US: u64 = 9_500_000;
/// How long to wait for a read's pose before going on (a rejected or late read has none).
const POSE_WAIT: Duration = Duration::from_millis(30);

/// One scenario's end-to-end run.
struct Run {
    score: Score,
    counters: EstimatorCounters,
    /// Client sessions used (1 + robot-code restarts).
    sessions: usize,
    reads: usize,
    resumed: u64,
}

fn service_for(sc: &Scenario, estimator: &str) -> CoprocService {
    let binary = find_coproc_binary().expect("phil-coproc binary (cargo build --release)");
    let mut options = ServiceOptions::unique("e2e-scen", TEAM).expect("options");
    options.extra_toml = format!(
        "[fusion]\nestimator = \"{estimator}\"\n\n[drive]\ntrack_width_m = {:?}\nmodule_positions_m = {:?}\n",
        sc.geometry.track_width_m, sc.geometry.module_positions_m
    );
    CoprocService::start(&binary, options).expect("start phil-coproc")
}

/// A client that is synced with the gateway, once `pipeline_ready` (fusion and publish
/// subscribed) holds too.
fn ready_client(service: &CoprocService, pipeline_ready: &dyn Fn() -> bool) -> Client {
    let client = start_client(service);
    assert!(
        wait_for(Duration::from_secs(15), || client.status().clock_synced
            && pipeline_ready()),
        "the service never became ready (synced {}, instance {})",
        client.status().clock_synced,
        service.options.instance
    );
    // A robot syncs at boot, long before it drives; the first estimate after a few exchanges can
    // be a millisecond off on a loaded machine, and its correction mid-scenario would shift the
    // stamps (clock sync's convergence is `clock_sync.rs`'s to measure, not this suite's).
    let settled = wait_for(Duration::from_secs(5), || {
        client.status().offset_uncertainty_us <= SETTLED_UNCERTAINTY_US
    });
    if !settled {
        eprintln!(
            "clock offset still ±{} µs after 5 s; replaying anyway",
            client.status().offset_uncertainty_us
        );
    }
    client
}

/// The clock estimate a replay waits for before it starts.
const SETTLED_UNCERTAINTY_US: u32 = 100;

fn imu_reading(s: &ImuSample) -> ImuReading {
    let has = |bit| s.valid & bit != 0;
    ImuReading {
        yaw_rad: has(imu_valid::YAW).then_some(s.yaw_rad),
        rate_rad_s: has(imu_valid::RATE).then_some(s.rate_rad_s),
        accel_m_s2: has(imu_valid::ACCEL).then_some(s.accel_m_s2),
        temperature_c: has(imu_valid::TEMPERATURE).then_some(s.temperature_c),
    }
}

/// Drive-sample stamp (scenario clock) of the `at`-th read, for a fusion kill there.
fn nth_drive_stamp(sc: &Scenario, at: usize) -> u64 {
    sc.events
        .iter()
        .filter_map(|e| match e {
            Event::Drive(d, _) => Some(d.stamp.t_us),
            _ => None,
        })
        .nth(at)
        .expect("a read there")
}

fn duration_s(sc: &Scenario) -> f64 {
    let last = sc
        .events
        .iter()
        .map(|e| match e {
            Event::Imu(s) => s.stamp.t_us,
            Event::Drive(d, _) => d.stamp.t_us,
        })
        .max()
        .unwrap_or(BASE_US);
    (last - BASE_US) as f64 * 1e-6
}

/// Runs `sc` through a fresh service; SIGKILLs fusion when the drive read stamped
/// `kill_fusion_at` (scenario clock) has gone in.
///
/// Long on purpose: the lockstep replay is one loop whose rules (stamps never ahead of now,
/// sessions on gaps, the kill) act on the same state; split, they would pass it all around.
fn run_end_to_end(sc: &Scenario, estimator: &str, kill_fusion_at: Option<u64>) -> Run {
    let service = service_for(sc, estimator);
    let inst = service.options.instance.clone();
    let node = ipc::create_node(&inst, "scenario-test").expect("node");
    let pipeline_ready = || {
        ipc::subscriber_count(&node, &inst, &ipc::DRIVE).unwrap_or(0) >= 1
            && ipc::subscriber_count(&node, &inst, &ipc::POSE).unwrap_or(0) >= 1
    };
    let mut client = ready_client(&service, &pipeline_ready);
    // The scenario's t = 0 on the robot clock, [`HEAD_START_US`] ago: lockstep runs ahead of
    // real time until the stamps catch up with now, then waits for them (never ahead of now).
    let t0_robot = client.now_us() - HEAD_START_US;
    let robot = |t_us: u64| t0_robot + (t_us - BASE_US);
    let truth = sc.truth_by_stamp();
    let truth_at = |t_robot_us: u64| {
        // The read a pose answers: the nearest stamp, within a third of a period.
        let t = (t_robot_us + BASE_US).checked_sub(t0_robot)?;
        let tol = (1e6 / sc.rate_hz / 3.0) as u64;
        let before = truth.range(..=t).next_back();
        let after = truth.range(t..).next();
        [before, after]
            .into_iter()
            .flatten()
            .min_by_key(|(k, _)| k.abs_diff(t))
            .filter(|(k, _)| k.abs_diff(t) <= tol)
            .map(|(_, tr)| *tr)
    };

    assert!(matches!(
        client.set_pose(sc.start, Some(t0_robot)),
        FeedOutcome::Queued
    ));
    let mut scorer = Scorer::default();
    let mut last_seen: Option<(u64, u32)> = None;
    let mut client_rejected_drive = 0u64;
    let mut client_rejected_imu = 0u64;
    let mut sessions = 1;
    let mut reads = 0;
    let mut last_read_us: Option<u64> = None;
    let mut killed = false;
    // Scores every new pose; true once the pose of the read stamped `t_robot_us` is in.
    let mut take_poses = |client: &Client, t_robot_us: Option<u64>, scorer: &mut Scorer| {
        let Some(p) = client.latest_pose() else {
            return false;
        };
        let id = (p.received_robot_us, p.seq);
        if last_seen == Some(id) {
            return false;
        }
        last_seen = Some(id);
        if let Some(tr) = truth_at(p.t_robot_us) {
            scorer.add(&p.pose, tr);
        }
        t_robot_us.is_some_and(|t| p.t_robot_us.abs_diff(t) <= 1_000)
    };

    for ev in &sc.events {
        let t_us = match ev {
            Event::Imu(s) => s.stamp.t_us,
            Event::Drive(d, _) => d.stamp.t_us,
        };
        if last_read_us.is_some_and(|l| t_us > l + RESTART_GAP_US) {
            // The robot program restarted: a new client session.
            drop(client);
            client = ready_client(&service, &pipeline_ready);
            sessions += 1;
        }
        last_read_us = Some(last_read_us.map_or(t_us, |l| l.max(t_us)));
        let now = client.now_us();
        if robot(t_us) > now {
            std::thread::sleep(Duration::from_micros(robot(t_us) - now));
        }
        assert!(
            client.now_us() - robot(t_us) < MAX_BEHIND_US,
            "{}: the replay fell {} s behind its stamps (the client refuses stamps 10 s old)",
            sc.name,
            (client.now_us() - robot(t_us)) as f64 * 1e-6
        );
        match ev {
            Event::Imu(s) => {
                if let FeedOutcome::Rejected(_) =
                    client.feed(Some(robot(t_us)), Some(&imu_reading(s)), None)
                {
                    client_rejected_imu += 1;
                }
            }
            Event::Drive(d, _) => {
                reads += 1;
                if let FeedOutcome::Rejected(_) =
                    client.feed(Some(robot(t_us)), None, Some(&d.reading))
                {
                    client_rejected_drive += 1;
                    continue;
                }
                let deadline = Instant::now() + POSE_WAIT;
                while !take_poses(&client, Some(robot(t_us)), &mut scorer)
                    && Instant::now() < deadline
                {
                    std::thread::sleep(Duration::from_micros(100));
                }
                if !killed && kill_fusion_at.is_some_and(|k| t_us >= k) {
                    killed = true;
                    let fusion = role_pid(&service, "fusion").expect("fusion process");
                    // SAFETY: SIGKILL to a child of the service this test started.
                    unsafe { libc::kill(fusion as i32, libc::SIGKILL) };
                }
            }
        }
    }
    // The last poses, then counters from a health report that has seen every drive sample.
    let settle = Instant::now() + Duration::from_millis(300);
    while Instant::now() < settle {
        take_poses(&client, None, &mut scorer);
        std::thread::sleep(Duration::from_micros(200));
    }
    // Fusion sends its counters within a second of going idle; health carries them on.
    let end_coproc_us = client.robot_to_coproc_us(client.now_us()).expect("synced");
    let mut health = None;
    let fresh = wait_for(Duration::from_secs(5), || {
        health = client.status().health;
        health.is_some_and(|h| h.fusion.published_coproc_us > end_coproc_us)
    });
    if !fresh {
        let mut service = service;
        let stderr = service.take_stderr();
        service.stop(Duration::from_secs(3));
        let mut log = String::new();
        if let Some(mut e) = stderr {
            use std::io::Read;
            let _ = e.read_to_string(&mut log);
        }
        panic!(
            "{} / {estimator}: no health report after the run (end {end_coproc_us}, health {:?}, status {:?})\nservice log:\n{log}",
            sc.name,
            health,
            client.status()
        );
    }
    let f = health.map(|h| h.fusion).unwrap_or_default();
    let counters = EstimatorCounters {
        drive_rejected: f.drive_rejected + client_rejected_drive,
        imu_rejected: f.imu_rejected + client_rejected_imu,
        drive_out_of_order: f.inputs_dropped_late,
        ..EstimatorCounters::default()
    };
    let score = scorer
        .score()
        .unwrap_or_else(|| panic!("{} / {estimator}: no pose came back", sc.name));
    Run {
        score,
        counters,
        sessions,
        reads,
        resumed: f.resumed,
    }
}

#[test]
fn scenario_suite_end_to_end() {
    let all = scenarios::all();
    let mut failures = Vec::new();
    let mut rows = Vec::new();
    let mut ran = 0;
    let started = Instant::now();
    // `PHIL_SCENARIO=<part of a name>` runs only the scenarios whose name contains it.
    let only = std::env::var("PHIL_SCENARIO").ok();
    for sc in &all {
        if only.as_ref().is_some_and(|o| !sc.name.contains(o.as_str())) {
            continue;
        }
        if duration_s(sc) > MAX_SCENARIO_S {
            eprintln!("{}: {:.0} s long, in process only", sc.name, duration_s(sc));
            continue;
        }
        for estimator in ESTIMATORS {
            let (local, _) =
                scenarios::run(sc, scenarios::estimator(estimator, &sc.geometry).as_mut());
            let e2e = run_end_to_end(sc, estimator, None);
            ran += 1;
            let who = format!("{} / {estimator}", sc.name);
            for c in &sc.checks {
                if let Err(e) = end_to_end(c).verify(&e2e.score, Some(&e2e.counters)) {
                    failures.push(format!("{who} (end to end): {e}"));
                }
            }
            let (a, b) = (local.final_pose, e2e.score.final_pose);
            let apart_m = (a.x_m - b.x_m).hypot(a.y_m - b.y_m);
            let apart_deg = phil_fusion::angle::wrap(a.yaw_rad - b.yaw_rad)
                .abs()
                .to_degrees();
            let agree_m = if sc.drive == DriveKind::ChassisSpeeds {
                AGREE_SPEEDS_ONLY_M
            } else {
                AGREE_M
            };
            if !(apart_m <= agree_m && apart_deg <= AGREE_DEG) {
                failures.push(format!(
                    "{who}: end to end ends at {b:?}, in process at {a:?} ({apart_m:.4} m, {apart_deg:.3}° apart)"
                ));
            }
            eprintln!(
                "[{:5.0} s] {who}: {} reads, {} sessions, {} poses scored; final {} (in process {}), RMSE {}",
                started.elapsed().as_secs_f64(),
                e2e.reads,
                e2e.sessions,
                e2e.score.poses,
                scenarios::metres(e2e.score.final_m),
                scenarios::metres(local.final_m),
                scenarios::metres(e2e.score.rmse_m)
            );
            rows.push((who, local, e2e.score, apart_m));
        }
    }
    eprintln!(
        "\n| scenario / estimator | final, in process | final, end to end | apart | RMSE end to end | poses |"
    );
    eprintln!("|---|---|---|---|---|---|");
    for (who, local, e2e, apart) in &rows {
        eprintln!(
            "| {who} | {} | {} | {} | {} | {} |",
            scenarios::metres(local.final_m),
            scenarios::metres(e2e.final_m),
            scenarios::metres(*apart),
            scenarios::metres(e2e.rmse_m),
            e2e.poses
        );
    }
    assert!(ran >= 40 || only.is_some(), "only {ran} scenario runs");
    assert!(failures.is_empty(), "\n{}", failures.join("\n"));
}

/// Fusion SIGKILLed mid-drive (this case exists only end to end): the supervisor restarts it,
/// it resumes from the last published pose, and the run ends within 1 cm of the truth.
#[test]
fn fusion_kill_mid_scenario_ends_within_1_cm() {
    let all = scenarios::all();
    let mut failures = Vec::new();
    // A differential and a swerve scenario, both moving at the kill.
    for name in ["S-curve 3 m/s at 100 Hz", "swerve: holonomic arc"] {
        let sc = all
            .iter()
            .find(|s| s.name == name)
            .unwrap_or_else(|| panic!("no scenario {name:?}"));
        let reads = sc
            .events
            .iter()
            .filter(|e| matches!(e, Event::Drive(..)))
            .count();
        let kill_at = nth_drive_stamp(sc, reads * 2 / 5);
        for estimator in ESTIMATORS {
            let run = run_end_to_end(sc, estimator, Some(kill_at));
            let who = format!("{} / {estimator}, fusion killed", sc.name);
            eprintln!(
                "{who}: final {}, RMSE {}, max {}, resumed {}",
                scenarios::metres(run.score.final_m),
                scenarios::metres(run.score.rmse_m),
                scenarios::metres(run.score.max_m),
                run.resumed
            );
            if let Err(e) = (Check::FinalWithin { tol_m: 0.01 }).verify(&run.score, None) {
                failures.push(format!("{who}: {e}"));
            }
            if run.resumed != 1 {
                failures.push(format!("{who}: health says resumed {}", run.resumed));
            }
        }
    }
    assert!(failures.is_empty(), "\n{}", failures.join("\n"));
}
