//! The client against a real UDP stand-in co-processor on loopback.

mod common;

use std::net::UdpSocket;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use common::*;
use phil_rio::{Client, Config, Error, FeedOutcome, ImuReading, Pose2d, VisionFix};
use phil_wire::{MAX_DATAGRAM_BYTES, Message, PoseEstimate, Reject, Stamp, encode_one};

const OFFSET_US: i64 = 3_000_000_000; // the "co-processor" booted 50 min before us

// One session told start to finish (sync, echo, poses, every counter): each step's counts
// depend on the ones before, so it stays one test rather than ten with repeated set-up.
#[test]
fn syncs_echoes_poses_and_counts_everything() {
    let resp = Responder::start(Options {
        coproc_offset_us: OFFSET_US,
        skip_seq_every: 7,
        ..Options::default()
    });
    let client = Client::start(config(resp.addr)).unwrap();

    // Fast sync at start: 10 ms requests, synced after 4.
    let t0 = Instant::now();
    assert!(wait_until(Duration::from_secs(2), || client
        .status()
        .clock_synced));
    let sync_time = t0.elapsed();
    assert!(sync_time < Duration::from_millis(500), "{sync_time:?}");
    assert!(client.status().connected);
    // On an idle machine the first estimate is already within a few µs; under heavy load the
    // first exchanges can be skewed by scheduling, so allow a few more rounds.
    assert!(
        wait_until(Duration::from_secs(2), || {
            (client.status().offset_us - OFFSET_US).abs() < 50
        }),
        "offset never converged: {:?}",
        client.status()
    );
    let st = client.status();
    assert!(st.rtt_us.is_some_and(|r| r < 5_000), "{st:?}");
    assert!(st.offset_uncertainty_us < 5_000);

    // Drive samples, each identified by its vx; the responder echoes a pose per sample.
    let mut stamps = Vec::new();
    for i in 1..=60 {
        let t = client.now_us();
        stamps.push(t);
        let imu = ImuReading {
            yaw_rad: Some(0.01 * i as f64),
            ..ImuReading::default()
        };
        assert_eq!(
            client.feed(Some(t), Some(&imu), Some(&drive(i as f64))),
            FeedOutcome::Queued
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(wait_until(Duration::from_secs(2), || {
        client.latest_pose().is_some_and(|p| p.pose.x_m == 60.0)
    }));
    let p = client.latest_pose().unwrap();
    // Converted back from the coproc clock onto ours: the sample's own time, to within the
    // sync error.
    let conv_err = p.t_robot_us as i64 - stamps[59] as i64;
    assert!(conv_err.abs() < 50, "conversion error {conv_err} µs: {p:?}");
    assert!(p.received_robot_us >= p.t_robot_us);
    assert!(p.age_us >= p.received_robot_us - p.t_robot_us);
    assert_eq!(p.vx_mps, 60.0);
    assert_eq!(p.covariance[8], 0.001);

    let seen = &resp.seen;
    assert_eq!(seen.clock_not_first.load(Ordering::Relaxed), 0);
    assert_eq!(seen.wrong_clock_samples.load(Ordering::Relaxed), 0);
    assert_eq!(seen.drive_samples.load(Ordering::Relaxed), 60);
    assert_eq!(seen.imu_samples.load(Ordering::Relaxed), 60);
    assert!(seen.last_clock_synced.load(Ordering::Relaxed));
    let reported = seen.last_clock_offset_us.load(Ordering::Relaxed);
    assert!((reported - OFFSET_US).abs() < 50, "reported {reported}");

    let st = client.status();
    let err = st.offset_us - OFFSET_US;
    assert!(err.abs() < 50, "offset error {err} µs: {st:?}");
    assert_eq!(st.poses_received, 60);
    let skipped = seen.seqs_skipped.load(Ordering::Relaxed);
    assert!(skipped >= 8);
    assert_eq!(st.poses_lost, skipped);
    assert_eq!(st.samples_queued, 120);
    assert_eq!(st.samples_dropped, 0);
    assert_eq!(st.samples_rejected, 0);
    assert_eq!(st.send_errors, 0);
    let received =
        seen.samples_datagrams.load(Ordering::Relaxed) + seen.sync_requests.load(Ordering::Relaxed);
    assert!(st.datagrams_sent >= received && received > 4, "{st:?}");

    // NaN readings are refused and counted, never sent; the good reading of the call still goes.
    let nan_imu = ImuReading {
        rate_rad_s: Some([0.0, 0.0, f64::NAN]),
        ..ImuReading::default()
    };
    assert!(matches!(
        client.feed(None, Some(&nan_imu), Some(&drive(61.0))),
        FeedOutcome::Rejected(_)
    ));
    assert!(matches!(
        client.feed(None, None, Some(&drive(f64::INFINITY))),
        FeedOutcome::Rejected(_)
    ));
    assert!(matches!(
        client.set_pose(Pose2d::new(f64::NAN, 0.0, 0.0), None),
        FeedOutcome::Rejected(_)
    ));
    assert!(matches!(
        client.feed(None, None, None),
        FeedOutcome::Rejected(_)
    ));
    assert_eq!(
        client.set_pose(Pose2d::new(1.0, 2.0, 3.0), None),
        FeedOutcome::Queued
    );
    assert!(wait_until(Duration::from_secs(2), || {
        seen.set_poses.load(Ordering::Relaxed) == 1
            && client.latest_pose().is_some_and(|p| p.pose.x_m == 61.0)
    }));
    let fix = VisionFix {
        stamp: Stamp::robot(client.now_us() - 30_000),
        pose: Pose2d::new(1.0, 2.0, 0.1),
        covariance: [0.04, 0.0, 0.0, 0.0, 0.04, 0.0, 0.0, 0.0, 0.01],
        tags_used: 2,
        ..VisionFix::default()
    };
    assert_eq!(client.feed_vision(&fix), FeedOutcome::Queued);
    let coproc_stamped = VisionFix {
        stamp: Stamp::coproc(1),
        ..fix
    };
    assert!(matches!(
        client.feed_vision(&coproc_stamped),
        FeedOutcome::Rejected(_)
    ));
    assert!(wait_until(Duration::from_secs(2), || {
        seen.vision_fixes.load(Ordering::Relaxed) == 1
    }));
    assert_eq!(client.status().samples_rejected, 4);
    assert_eq!(seen.non_finite_samples.load(Ordering::Relaxed), 0);
    assert_eq!(seen.imu_samples.load(Ordering::Relaxed), 60);

    // Datagrams from any source are accepted when valid, rejected and counted when not.
    let target = client_target(&client);
    let stranger = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut buf = [0u8; MAX_DATAGRAM_BYTES];
    let foreign = Message::Pose(PoseEstimate {
        stamp: Stamp::coproc(1),
        pose: Pose2d::new(-99.0, 0.0, 0.0),
        seq: 1_000_000,
        ..PoseEstimate::default()
    });
    let b = encode_one(&mut buf, TEAM + 1, 5, 1, &foreign).unwrap();
    stranger.send_to(b, target).unwrap();
    stranger.send_to(b"definitely not phil", target).unwrap();
    stranger.send_to(&[0u8; 1500], target).unwrap();
    send_health(target, TEAM);
    assert!(wait_until(Duration::from_secs(2), || {
        let st = client.status();
        st.rejected.total() >= 3 && st.health.is_some()
    }));
    let st = client.status();
    assert_eq!(st.rejected.get(Reject::WrongTeam), 1);
    assert_eq!(st.rejected.get(Reject::BadMagic), 1);
    assert_eq!(st.rejected.get(Reject::Oversized), 1);
    assert_eq!(st.health.unwrap().uptime_ms, 4242);
    assert_ne!(client.latest_pose().unwrap().pose.x_m, -99.0);

    let t = Instant::now();
    client.close();
    assert!(
        t.elapsed() < Duration::from_millis(100),
        "{:?}",
        t.elapsed()
    );
}

#[test]
fn no_coproc_never_blocks_and_is_not_connected() {
    let client = Client::start(config(dead_port())).unwrap();
    let mut times = Vec::with_capacity(10_000);
    for i in 0..10_000 {
        let t = Instant::now();
        let out = client.feed(None, None, Some(&drive(i as f64)));
        let d = t.elapsed();
        assert!(matches!(
            out,
            FeedOutcome::Queued | FeedOutcome::QueueFullDroppedOldest
        ));
        times.push(d);
        if i % 100 == 0 {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    times.sort();
    let p99 = times[times.len() * 99 / 100];
    let slow = times
        .iter()
        .filter(|&&d| d > Duration::from_millis(1))
        .count();
    // Generous bounds: this is about never waiting on the network, not about speed. (A few
    // calls may be preempted on a busy machine; waiting on a socket would show in all of them.)
    assert!(p99 < Duration::from_micros(100), "p99 {p99:?}");
    assert!(slow <= 10, "{slow} calls took over 1 ms");
    assert!(wait_until(Duration::from_secs(2), || {
        client.status().samples_queued == 10_000
    }));
    let st = client.status();
    assert!(!st.connected);
    assert!(!st.clock_synced);
    assert_eq!(st.rtt_us, None);
    assert_eq!(st.offset_uncertainty_us, u32::MAX);
    assert_eq!(st.poses_received, 0);
    assert!(client.latest_pose().is_none());
    // Unsynced, samples wait in the queue for a co-processor to answer (the gateway would drop
    // samples it cannot put on its clock): the newest queue-full stay, the rest are dropped and
    // counted. Time-sync requests keep going out (UDP to a closed port is not an error on an
    // unconnected socket), every 10 ms while unsynced.
    let capacity = config(dead_port()).queue_capacity as u64;
    assert_eq!(st.samples_dropped, 10_000 - capacity, "{st:?}");
    assert!(st.datagrams_sent >= 2, "{st:?}");
    assert_eq!(st.send_errors, 0, "{st:?}");
    let t = Instant::now();
    drop(client);
    assert!(
        t.elapsed() < Duration::from_millis(100),
        "{:?}",
        t.elapsed()
    );
}

#[test]
fn coproc_restart_resets_and_resyncs_fast() {
    let resp = Responder::start(Options {
        coproc_offset_us: OFFSET_US,
        echo_poses: false,
        ..Options::default()
    });
    let mut cfg = config(resp.addr);
    cfg.sync_interval = Duration::from_millis(50);
    let client = Client::start(cfg).unwrap();
    assert!(wait_until(Duration::from_secs(2), || client
        .status()
        .clock_synced));
    assert_eq!(client.status().clock_resets, 0);

    // The co-processor reboots: new session, a different clock.
    let new_offset = -1_000_000;
    resp.offset_us.store(new_offset, Ordering::Relaxed);
    resp.server_session.fetch_add(1, Ordering::Relaxed);
    assert!(wait_until(Duration::from_secs(2), || {
        client.status().clock_resets == 1
    }));
    let t0 = Instant::now();
    assert!(wait_until(Duration::from_secs(2), || client
        .status()
        .clock_synced));
    assert!(
        t0.elapsed() < Duration::from_millis(300),
        "{:?}",
        t0.elapsed()
    );
    assert!(
        wait_until(Duration::from_secs(2), || {
            (client.status().offset_us - new_offset).abs() < 50
        }),
        "{:?}",
        client.status()
    );
    assert_eq!(client.status().clock_resets, 1);
}

#[test]
fn concurrent_feeders_lose_nothing_and_count_exactly() {
    // Four robot threads feeding flat out through a tiny queue: whoever holds the socket sends
    // the others' samples. Every sample is either sent or counted as dropped, never both, never
    // neither.
    let mut cfg = config(dead_port());
    cfg.queue_capacity = 4;
    let client = std::sync::Arc::new(Client::start(cfg).unwrap());
    let threads: Vec<_> = (0..4)
        .map(|k| {
            let client = std::sync::Arc::clone(&client);
            std::thread::spawn(move || {
                let mut dropped = 0u64;
                for i in 0..5_000 {
                    match client.feed(None, None, Some(&drive((k * 10_000 + i) as f64))) {
                        FeedOutcome::Queued => {}
                        FeedOutcome::QueueFullDroppedOldest => dropped += 1,
                        FeedOutcome::Rejected(r) => panic!("{r}"),
                    }
                }
                dropped
            })
        })
        .collect();
    let dropped: u64 = threads.into_iter().map(|t| t.join().unwrap()).sum();
    // The sender may still be packing the last samples: a status snapshot can miss the one it
    // holds between taking it off the queue and counting it, never more, never an extra.
    wait_until(Duration::from_secs(2), || {
        let st = client.status();
        assert!(st.samples_queued <= 20_000, "{st:?}");
        st.samples_queued == 20_000
    });
    let st = client.status();
    assert_eq!(st.samples_queued, 20_000, "{st:?}");
    assert_eq!(st.samples_dropped, dropped, "{st:?}");
    assert!(st.datagrams_sent > 0 && st.send_errors == 0, "{st:?}");
}

#[test]
fn bad_config_is_a_clear_error() {
    let e = Config::for_team(0).unwrap_err();
    assert!(matches!(e, Error::BadTeam(_)));
    assert!(e.to_string().contains("team number 0 is not valid"), "{e}");
    let e = Config::for_team(30_000).unwrap_err();
    assert!(e.to_string().contains("30000"), "{e}");

    let mut cfg = config(dead_port());
    cfg.team = 0;
    assert!(matches!(Client::start(cfg), Err(Error::BadTeam(_))));
    let mut cfg = config(dead_port());
    cfg.queue_capacity = 0;
    let e = Client::start(cfg).unwrap_err();
    assert!(e.to_string().contains("queue_capacity"), "{e}");
    // Binding an address this host does not have.
    let cfg = config(dead_port()).with_bind("192.0.2.1:0".parse().unwrap());
    let e = Client::start(cfg).unwrap_err();
    assert!(matches!(e, Error::Io(_)));
    assert!(e.to_string().contains("192.0.2.1"), "{e}");
}

#[test]
fn timestamps_off_the_robot_clock_are_rejected_at_feed() {
    let resp = Responder::start(Options::default());
    let client = Client::start(config(resp.addr)).unwrap();
    let now = client.now_us();
    // 10 s ahead, 60 s behind: not robot-clock times (e.g. an FPGA timestamp). `feed` says so.
    for t in [now + 10_000_000, now.saturating_sub(60_000_000)] {
        assert!(
            matches!(
                client.feed(Some(t), None, Some(&drive(1.0))),
                FeedOutcome::Rejected(r) if r.contains("robot clock")
            ),
            "a stamp {t} with now {now} was not refused"
        );
    }
    assert_eq!(
        client.feed(Some(now), None, Some(&drive(2.0))),
        FeedOutcome::Queued
    );
    assert!(wait_until(Duration::from_secs(2), || {
        client.status().samples_rejected == 2
            && resp.seen.drive_samples.load(Ordering::Relaxed) == 1
    }));
}
