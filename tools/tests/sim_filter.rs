//! The filter on the simulator's impaired 150 s match, in-process and deterministic (no
//! sockets, no wall clock): wheels with scale error and slip, drifting gyro bias, collisions, and
//! late, noisy, sometimes wrong camera fixes with gaps. The live demo runs the same inputs
//! through the real processes; this pins the filter's part of that result, once with an ideal
//! feed and once with the live path's timing (`live_feed`), for the differential robot and for
//! the swerve one (module states; heading turning independently of the direction of travel).

use std::collections::VecDeque;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use phil_coproc::config::Config;
use phil_fusion::angle::wrap as wrap_angle;
use phil_fusion::{DeadReckoning, DeadReckoningParams, EkfEstimator, Estimator};
use phil_fusion::{Feeder, Input};
use phil_tools::sim::{Drivetrain, SimConfig, SimFix, Simulator, VisionConfig, VisionSim};
use phil_tools_common::stats::rms;
use phil_wire::{DriveSample, ImuSample, Pose2d, SetPose, Stamp, VisionFix, imu_valid};

struct Run {
    pos_rmse_m: f64,
    yaw_rmse_deg: f64,
}

fn swerve() -> SimConfig {
    SimConfig {
        drive: Drivetrain::Swerve,
        ..SimConfig::default()
    }
}

fn run(estimator: &mut dyn Estimator, sim: SimConfig, vision: bool, duration_s: f64) -> Run {
    let mut sim = Simulator::new(sim);
    let mut cams = vision.then(|| VisionSim::new(VisionConfig::default()));
    let dt = 0.01;
    let t_us = |t_s: f64| 1_000_000 + (t_s * 1e6).round() as u64;
    estimator.on_set_pose(&SetPose {
        stamp: Stamp::coproc(t_us(0.0)),
        pose: sim.start_pose(),
    });
    let mut pending: VecDeque<SimFix> = VecDeque::new();
    let (mut pos, mut yaw) = (Vec::new(), Vec::new());
    while sim.time_s() < duration_s {
        let r = sim.step(dt);
        let t = t_us(sim.time_s());
        estimator.on_imu(&ImuSample {
            stamp: Stamp::coproc(t),
            valid: imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL,
            yaw_rad: r.yaw_rad,
            rate_rad_s: r.rate_rad_s,
            accel_m_s2: r.accel_m_s2,
            temperature_c: 0.0,
        });
        if let Some(c) = cams.as_mut()
            && let Some(f) = c.capture(sim.time_s(), sim.truth().pose)
        {
            pending.push_back(f);
        }
        while pending
            .front()
            .is_some_and(|f| f.deliver_at_s <= sim.time_s())
        {
            let f = pending.pop_front().unwrap();
            let (vxy, vyaw) = (f.sigma_xy_m.powi(2), f.sigma_yaw_rad.powi(2));
            estimator.on_vision(&VisionFix {
                stamp: Stamp::coproc(t_us(f.exposure_s)),
                camera_id: 0,
                tags_used: 2,
                pose: f.pose,
                covariance: [vxy, 0.0, 0.0, 0.0, vxy, 0.0, 0.0, 0.0, vyaw],
                ambiguity: 0.0,
            });
        }
        if let Some(p) = estimator.on_drive(&DriveSample {
            stamp: Stamp::coproc(t),
            reading: r.drive,
        }) {
            let truth = sim.truth().pose;
            pos.push((p.pose.x_m - truth.x_m).hypot(p.pose.y_m - truth.y_m));
            yaw.push(wrap_angle(p.pose.yaw_rad - truth.yaw_rad));
        }
    }
    let run = Run {
        pos_rmse_m: rms(&pos).unwrap(),
        yaw_rmse_deg: rms(&yaw).unwrap().to_degrees(),
    };
    eprintln!(
        "rmse {:.4} m, heading {:.3}° over {} poses",
        run.pos_rmse_m,
        run.yaw_rmse_deg,
        pos.len()
    );
    run
}

#[test]
fn filter_holds_5_cm_and_1_degree_through_the_impaired_match() {
    holds_through_the_impaired_match(SimConfig::default());
}

#[test]
fn filter_holds_5_cm_and_1_degree_through_the_impaired_match_on_swerve() {
    holds_through_the_impaired_match(swerve());
}

fn holds_through_the_impaired_match(sim: SimConfig) {
    let config = Config::default();
    let mut ekf = EkfEstimator::new(config.effective_ekf()).unwrap();
    let fused = run(&mut ekf, sim.clone(), true, 150.0);
    let mut dr = DeadReckoning::new(DeadReckoningParams::default());
    let baseline = run(&mut dr, sim, false, 150.0);
    eprintln!(
        "phil {:.3} m / {:.2}°, dead reckoning {:.3} m / {:.2}°",
        fused.pos_rmse_m, fused.yaw_rmse_deg, baseline.pos_rmse_m, baseline.yaw_rmse_deg
    );
    assert!(
        fused.pos_rmse_m <= 0.05,
        "position rmse {} m",
        fused.pos_rmse_m
    );
    assert!(
        fused.yaw_rmse_deg <= 1.0,
        "heading rmse {}°",
        fused.yaw_rmse_deg
    );
    assert!(
        baseline.pos_rmse_m > 2.0 * fused.pos_rmse_m,
        "dead reckoning should drift well beyond"
    );
}

/// The same match with the live path's timing, deterministically: stamps on the co-processor
/// clock (an hour of uptime in µs); a 100 Hz robot loop whose reads come 0.05–3 ms late and now
/// and then 20–80 ms late, after which the missed ticks run back to back, microseconds apart
/// (sometimes on the same µs); the robot moving by the time that really passed between reads
/// (as it does: the loop reads the sensors when it runs); the IMU and drive samples of one read
/// sharing a stamp; the clock-offset estimate moving stamps by a few µs between datagrams;
/// SetPose first; camera fixes 30–120 ms late; and the fusion process handling what arrived in
/// batches of one to four reads, through the process's own [`Feeder`].
fn live_feed(estimator: &mut dyn Estimator, sim: SimConfig, vision: bool, duration_s: f64) -> Run {
    const BASE_US: u64 = 3_600_000_000;
    let mut rng = StdRng::seed_from_u64(99);
    let mut sim = Simulator::new(sim);
    let mut cams = vision.then(|| VisionSim::new(VisionConfig::default()));
    let mut offset_us: i64 = 0;
    let to_coproc = |t_robot: u64, offset: i64| (t_robot as i64 + offset) as u64;
    let mut batch = Feeder::new();
    batch.push(Input::SetPose(SetPose {
        stamp: Stamp::coproc(BASE_US),
        pose: sim.start_pose(),
    }));
    let mut pending: VecDeque<(SimFix, u64)> = VecDeque::new();
    let mut truth: VecDeque<(u64, Pose2d)> = VecDeque::new();
    let (mut pos, mut yaw) = (Vec::new(), Vec::new());
    let mut read_us = BASE_US;
    let mut k: u64 = 0;
    while sim.time_s() < duration_s {
        k += 1;
        // When this tick's read happens (robot clock).
        let deadline = BASE_US + k * 10_000;
        let late_us = if rng.random::<f64>() < 0.003 {
            rng.random_range(20_000..80_000)
        } else {
            (3_000.0 * rng.random::<f64>().powi(4)) as u64 + 50
        };
        let t_read = if read_us >= deadline {
            read_us + rng.random_range(0..30) // catching up
        } else {
            (deadline + late_us).max(read_us)
        };
        let r = sim.step((t_read - read_us) as f64 * 1e-6);
        read_us = t_read;
        if rng.random::<f64>() < 0.05 {
            offset_us = (offset_us + rng.random_range(-3..=3)).clamp(-8, 8);
        }
        let t = to_coproc(t_read, offset_us);
        truth.push_back((t, sim.truth().pose));
        batch.push(Input::Imu(ImuSample {
            stamp: Stamp::coproc(t),
            valid: imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL,
            yaw_rad: r.yaw_rad,
            rate_rad_s: r.rate_rad_s,
            accel_m_s2: r.accel_m_s2,
            temperature_c: 0.0,
        }));
        batch.push(Input::Drive(DriveSample {
            stamp: Stamp::coproc(t),
            reading: r.drive,
        }));
        if let Some(c) = cams.as_mut()
            && let Some(f) = c.capture(sim.time_s(), sim.truth().pose)
        {
            pending.push_back((f, t_read));
        }
        while pending
            .front()
            .is_some_and(|(f, _)| f.deliver_at_s <= sim.time_s())
        {
            let (f, exposure_us) = pending.pop_front().unwrap();
            let (vxy, vyaw) = (f.sigma_xy_m.powi(2), f.sigma_yaw_rad.powi(2));
            batch.push(Input::Vision(VisionFix {
                stamp: Stamp::coproc(to_coproc(exposure_us, offset_us)),
                camera_id: 0,
                tags_used: 2,
                pose: f.pose,
                covariance: [vxy, 0.0, 0.0, 0.0, vxy, 0.0, 0.0, 0.0, vyaw],
                ambiguity: 0.0,
            }));
        }
        if rng.random::<f64>() < 0.6 {
            continue; // the fusion process has not woken up for these yet
        }
        batch.feed(estimator, |s, p| {
            if let Some((_, tp)) = truth.iter().find(|(ts, _)| *ts == s.stamp.t_us) {
                pos.push((p.pose.x_m - tp.x_m).hypot(p.pose.y_m - tp.y_m));
                yaw.push(wrap_angle(p.pose.yaw_rad - tp.yaw_rad));
            }
        });
        while truth.len() > 64 {
            truth.pop_front();
        }
    }
    let run = Run {
        pos_rmse_m: rms(&pos).unwrap(),
        yaw_rmse_deg: rms(&yaw).unwrap().to_degrees(),
    };
    eprintln!(
        "live feed: rmse {:.4} m, heading {:.3}° over {} poses",
        run.pos_rmse_m,
        run.yaw_rmse_deg,
        pos.len()
    );
    run
}

#[test]
fn filter_holds_with_the_live_paths_timing() {
    holds_with_the_live_paths_timing(SimConfig::default());
}

#[test]
fn filter_holds_with_the_live_paths_timing_on_swerve() {
    holds_with_the_live_paths_timing(swerve());
}

fn holds_with_the_live_paths_timing(sim: SimConfig) {
    let config = Config::default();
    let mut ekf = EkfEstimator::new(config.effective_ekf()).unwrap();
    let fused = live_feed(&mut ekf, sim.clone(), true, 150.0);
    let mut ekf_blind = EkfEstimator::new(config.effective_ekf()).unwrap();
    let blind = live_feed(&mut ekf_blind, sim.clone(), false, 150.0);
    let mut dr = DeadReckoning::new(DeadReckoningParams::default());
    let baseline = live_feed(&mut dr, sim, false, 150.0);
    eprintln!(
        "phil {:.3} m / {:.2}°, without camera {:.3} m / {:.2}°, dead reckoning {:.3} m / {:.2}°",
        fused.pos_rmse_m,
        fused.yaw_rmse_deg,
        blind.pos_rmse_m,
        blind.yaw_rmse_deg,
        baseline.pos_rmse_m,
        baseline.yaw_rmse_deg
    );
    assert!(
        fused.pos_rmse_m <= 0.05,
        "position rmse {} m",
        fused.pos_rmse_m
    );
    assert!(
        fused.yaw_rmse_deg <= 1.0,
        "heading rmse {}°",
        fused.yaw_rmse_deg
    );
    assert!(
        baseline.pos_rmse_m > 2.0 * fused.pos_rmse_m,
        "dead reckoning should drift well beyond"
    );
    // Without the camera the filter is dead reckoning with a better model: it must not diverge.
    assert!(
        blind.pos_rmse_m <= 1.5 * baseline.pos_rmse_m
            && blind.yaw_rmse_deg <= 1.5 * baseline.yaw_rmse_deg,
        "without camera {} m / {}°",
        blind.pos_rmse_m,
        blind.yaw_rmse_deg
    );
}
