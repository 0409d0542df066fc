//! Every input fusion drops or treats specially is counted, and the counts reach robot code in
//! its client status (through health), end to end: client, UDP, gateway, fusion, publish.

use std::time::Duration;

use phil_rio::Client;
use phil_tests::*;
use phil_wire::{FusionCounters, Pose2d, Stamp, VisionFix};

/// Fusion's counters from the newest health report once `cond` holds on them (health comes
/// once a second), feeding a standing robot meanwhile.
fn counters_when(client: &Client, cond: impl Fn(&FusionCounters) -> bool) -> FusionCounters {
    let mut last = FusionCounters::default();
    let ok = wait_for(Duration::from_secs(5), || {
        drive_straight(client, 1.0, 0.0, 5);
        if let Some(h) = client.status().health {
            last = h.fusion;
        }
        cond(&last)
    });
    assert!(ok, "fusion counters never got there: {last:?}");
    last
}

fn fix(t_us: u64, pose: Pose2d, covariance_diag: [f64; 3]) -> VisionFix {
    let [a, b, c] = covariance_diag;
    VisionFix {
        stamp: Stamp::robot(t_us),
        camera_id: 0,
        tags_used: 2,
        pose,
        covariance: [a, 0.0, 0.0, 0.0, b, 0.0, 0.0, 0.0, c],
        ambiguity: 0.0,
    }
}

#[test]
fn implausible_and_late_inputs_are_counted_in_the_client_status() {
    let service = start_service("e2e-counters");
    let client = start_client(&service);
    wait_until_serving(&client, 1.0);
    client.set_pose(Pose2d::new(1.0, 0.0, 0.0), None);
    drive_straight(&client, 1.0, 0.0, 20);
    let before = counters_when(&client, |c| c.drive_received > 0);
    let pose_before = client.latest_pose().expect("a pose").pose;

    // A SetPose a long way off any field, and camera fixes that cannot be used.
    client.set_pose(Pose2d::new(1e300, 0.0, 0.0), None);
    let now = client.now_us();
    for f in [
        fix(now - 20_000, Pose2d::new(1.0, 0.0, 0.0), [-1.0, 0.01, 0.01]),
        fix(now - 20_000, Pose2d::new(1.0, 0.0, 0.0), [0.0, 0.0, 0.0]),
        fix(
            now - 20_000,
            Pose2d::new(1e300, 0.0, 0.0),
            [0.01, 0.01, 0.01],
        ),
    ] {
        client.feed_vision(&f);
    }
    // A drive sample stamped half a second back (a robot loop that reuses an old stamp).
    let still = phil_wire::DriveReading::Differential {
        left_m: 1.0,
        right_m: 1.0,
        left_mps: 0.0,
        right_mps: 0.0,
    };
    client.feed(Some(client.now_us() - 500_000), None, Some(&still));

    let c = counters_when(&client, |c| {
        c.set_pose_rejected > before.set_pose_rejected
            && c.vision_invalid >= before.vision_invalid + 3
            && c.inputs_late > before.inputs_late
    });
    eprintln!("fusion counters: {c:?}");
    assert_eq!(c.set_pose_rejected - before.set_pose_rejected, 1);
    assert_eq!(c.vision_invalid - before.vision_invalid, 3);
    assert_eq!(c.vision_accepted, before.vision_accepted);
    // None of it moved the robot.
    let p = client.latest_pose().expect("a pose").pose;
    assert!(
        (p.x_m - pose_before.x_m).abs() < 1e-3 && (p.y_m - pose_before.y_m).abs() < 1e-3,
        "{p:?} vs {pose_before:?}"
    );
}
