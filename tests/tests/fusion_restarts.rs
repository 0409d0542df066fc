//! Issue 15 end to end: a robot-code restart (a new client session whose encoders start from 0)
//! is an event, not motion, and a fusion process the supervisor restarts carries on from the
//! last published pose, through the real client, UDP, gateway, fusion and publish.

use std::time::Duration;

use phil_tests::*;
use phil_tools::coproc_process::CoprocService;
use phil_wire::Pose2d;

fn restart_keeps_the_pose(service: CoprocService) {
    let first = start_client(&service);
    wait_until_serving(&first, 0.0);
    first.set_pose(Pose2d::new(0.0, 0.0, 0.0), None);
    // The reset takes effect at the next drive sample (distance 0): then 1 m at 1 m/s.
    let d = drive_straight(&first, -0.01, 1.0, 101);
    let d = drive_straight(&first, d, 0.0, 30);
    assert!(wait_for(Duration::from_secs(2), || first
        .latest_pose()
        .is_some_and(|p| (p.pose.x_m - d).abs() < 0.01)));
    drop(first);

    // The robot program restarts: a new session, encoders at 0, the robot where it stopped.
    let second = start_client(&service);
    wait_until_serving(&second, 0.0);
    drive_straight(&second, 0.0, 0.0, 100);
    let p = second.latest_pose().expect("a pose");
    eprintln!("after the restart: {:?} (drove {d} m)", p.pose);
    assert!(
        (p.pose.x_m - d).abs() < 0.01 && p.pose.y_m.abs() < 0.01,
        "the restart moved the pose to {:?}; the robot is at x = {d}",
        p.pose
    );
}

#[test]
fn robot_code_restart_keeps_the_ekf_pose() {
    restart_keeps_the_pose(start_service("e2e-restart-ekf"));
}

#[test]
fn robot_code_restart_keeps_the_dead_reckoning_pose() {
    restart_keeps_the_pose(start_dead_reckoning_service("e2e-restart-dr"));
}

/// SIGKILL fusion mid-drive: the supervisor restarts it, it resumes from the last pose publish
/// kept, and the samples sent while it was down (the topics' history) carry the wheels on, so the
/// robot ends where its encoders say.
fn fusion_kill_keeps_the_pose(service: CoprocService) {
    let client = start_client(&service);
    wait_until_serving(&client, 0.0);
    client.set_pose(Pose2d::new(0.0, 0.0, 0.0), None);
    let d = drive_straight(&client, -0.01, 1.0, 151);
    let fusion = role_pid(&service, "fusion").expect("fusion process");
    // SAFETY: SIGKILL to a process this test started (the service's child).
    unsafe { libc::kill(fusion as i32, libc::SIGKILL) };
    let d = drive_straight(&client, d, 1.0, 100);
    let d = drive_straight(&client, d, 0.0, 50);
    let restarted = role_pid(&service, "fusion").expect("restarted fusion process");
    assert_ne!(restarted, fusion, "fusion was not restarted");
    // Poses for the standing robot keep coming; give the new fusion time to catch up.
    wait_for(Duration::from_secs(3), || {
        drive_straight(&client, d, 0.0, 1);
        client
            .latest_pose()
            .is_some_and(|p| (p.pose.x_m - d).abs() < 0.01)
    });
    let p = client.latest_pose().expect("a pose");
    eprintln!("after the fusion restart: {:?} (drove {d:.3} m)", p.pose);
    assert!(
        (p.pose.x_m - d).abs() < 0.01 && p.pose.y_m.abs() < 0.01,
        "the fusion restart moved the pose to {:?}; the robot is at x = {d:.3}",
        p.pose
    );
    // And robot code can see that it happened (health, once a second).
    assert!(
        wait_for(Duration::from_secs(3), || {
            drive_straight(&client, d, 0.0, 5);
            client
                .status()
                .health
                .is_some_and(|h| h.fusion.resumed == 1)
        }),
        "the client status never said fusion resumed"
    );
}

#[test]
fn fusion_kill_mid_drive_keeps_the_ekf_pose() {
    fusion_kill_keeps_the_pose(start_service("e2e-fkill-ekf"));
}

#[test]
fn fusion_kill_mid_drive_keeps_the_dead_reckoning_pose() {
    fusion_kill_keeps_the_pose(start_dead_reckoning_service("e2e-fkill-dr"));
}

/// A `set_pose` robot code sends while fusion is down (killed, not yet restarted) reaches the
/// restarted fusion and is applied: the gateway hands the SetPose topic's history to the new
/// subscriber, although no further SetPose comes to carry it. (Before, the reset was lost, and
/// the restarted fusion carried on from its old pose.)
#[test]
fn a_set_pose_sent_while_fusion_restarts_is_applied() {
    let service = start_dead_reckoning_service("e2e-setpose-restart");
    let client = start_client(&service);
    wait_until_serving(&client, 0.0);
    client.set_pose(Pose2d::new(0.0, 0.0, 0.0), None);
    let d = drive_straight(&client, -0.01, 1.0, 51);
    let fusion = role_pid(&service, "fusion").expect("fusion process");
    // SAFETY: SIGKILL to a process this test started (the service's child).
    unsafe { libc::kill(fusion as i32, libc::SIGKILL) };
    assert!(wait_for(Duration::from_secs(2), || !alive(fusion)));
    // The robot is picked up and put down at (5, 3), facing +y, while fusion is down.
    client.set_pose(Pose2d::new(5.0, 3.0, std::f64::consts::FRAC_PI_2), None);
    let restarted = phil_tests::wait_for_some(Duration::from_secs(10), || {
        role_pid(&service, "fusion").filter(|&p| p != fusion)
    })
    .expect("fusion restarted");
    eprintln!("fusion {fusion} restarted as {restarted}");
    // Standing there (the same wheel distances), the pose must be the reset's, exactly.
    let at_reset = |p: &phil_rio::FusedPose| {
        (p.pose.x_m - 5.0).abs() < 1e-6 && (p.pose.y_m - 3.0).abs() < 1e-6
    };
    let applied = wait_for(Duration::from_secs(5), || {
        drive_straight(&client, d, 0.0, 1);
        client.latest_pose().is_some_and(|p| at_reset(&p))
    });
    assert!(
        applied,
        "the restarted fusion ignored the set_pose: {:?}",
        client.latest_pose().map(|p| p.pose)
    );
}
