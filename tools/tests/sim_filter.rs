//! The filter on the simulator's impaired 150 s match, in-process and deterministic (no
//! sockets, no wall clock): wheels with scale error and slip, drifting gyro bias, collisions, and
//! late, noisy, sometimes wrong camera fixes with gaps. The live demo runs the same inputs
//! through the real processes; this pins the filter's part of that result.

use std::collections::VecDeque;

use phil_coproc::config::Config;
use phil_coproc::fusion::{DeadReckoning, DeadReckoningParams, EkfEstimator, Estimator};
use phil_tools::sim::{SimConfig, SimFix, Simulator, VisionConfig, VisionSim, wrap_angle};
use phil_tools::stats::rms;
use phil_wire::{DriveSample, ImuSample, SetPose, Stamp, VisionFix, imu_valid};

struct Run {
    pos_rmse_m: f64,
    yaw_rmse_deg: f64,
}

fn run(estimator: &mut dyn Estimator, vision: bool, duration_s: f64) -> Run {
    let mut sim = Simulator::new(SimConfig::default());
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
        while pending.front().is_some_and(|f| f.deliver_at_s <= sim.time_s()) {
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
    let config = Config::default();
    let mut ekf = EkfEstimator::from_config(&config).unwrap();
    let fused = run(&mut ekf, true, 150.0);
    let mut dr = DeadReckoning::new(DeadReckoningParams::default());
    let baseline = run(&mut dr, false, 150.0);
    eprintln!(
        "phil {:.3} m / {:.2}°, dead reckoning {:.3} m / {:.2}°",
        fused.pos_rmse_m, fused.yaw_rmse_deg, baseline.pos_rmse_m, baseline.yaw_rmse_deg
    );
    assert!(fused.pos_rmse_m <= 0.05, "position rmse {} m", fused.pos_rmse_m);
    assert!(fused.yaw_rmse_deg <= 1.0, "heading rmse {}°", fused.yaw_rmse_deg);
    assert!(baseline.pos_rmse_m > 2.0 * fused.pos_rmse_m, "dead reckoning should drift well beyond");
}
