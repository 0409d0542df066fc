//! Issue 15 end to end: a robot-code restart (a new client session whose encoders start from 0)
//! is an event, not motion, through the real client, UDP, gateway, fusion and publish.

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
