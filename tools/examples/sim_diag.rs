// Scratch diagnostic (not to be committed).
use phil_coproc::config::Config;
use phil_coproc::ekf::Ekf;
use phil_tools::sim::{SimConfig, SimFix, Simulator, VisionConfig, VisionSim, wrap_angle};
use phil_wire::{DriveSample, ImuSample, SetPose, Stamp, VisionFix, imu_valid};
use std::collections::VecDeque;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let vision = !args.iter().any(|a| a == "--no-vision");
    let base: u64 = args
        .iter()
        .position(|a| a == "--base")
        .map(|i| args[i + 1].parse().unwrap())
        .unwrap_or(1_000_000);
    let every: f64 = args
        .iter()
        .position(|a| a == "--every")
        .map(|i| args[i + 1].parse().unwrap())
        .unwrap_or(1.0);
    let config = Config::default();
    let mut ecfg = config.effective_ekf();
    if let Ok(t) = std::env::var("EKF") {
        let o: phil_coproc::ekf::EkfConfig = toml::from_str(&t).unwrap();
        ecfg = phil_coproc::ekf::EkfConfig {
            track_width_m: ecfg.track_width_m,
            module_positions_m: ecfg.module_positions_m.clone(),
            ..o
        };
    }
    let mut ekf = Ekf::new(ecfg).unwrap();
    let mut sc = SimConfig::default();
    if let Ok(v) = std::env::var("SEED") {
        sc.seed = v.parse().unwrap();
    }
    let has = |k: &str| std::env::var(k).is_ok();
    if has("NOSCALE") {
        sc.wheel_scale_error = 0.0;
    }
    if has("NOSLIP") {
        sc.slip_per_accel = 0.0;
    }
    if has("NOBIAS") {
        sc.gyro_bias_rad_s = 0.0;
        sc.gyro_bias_walk_rad_s_per_sqrt_s = 0.0;
    }
    if has("NOCOLL") {
        sc.collisions.clear();
    }
    let mut sim = Simulator::new(sc);
    let mut cams = vision.then(|| {
        VisionSim::new(VisionConfig {
            seed: std::env::var("VSEED")
                .map(|v| v.parse().unwrap())
                .unwrap_or(7),
            ..VisionConfig::default()
        })
    });
    let dt = 0.01;
    let t_us = |t_s: f64| base + (t_s * 1e6).round() as u64;
    ekf.on_set_pose(&SetPose {
        stamp: Stamp::coproc(t_us(0.0)),
        pose: sim.start_pose(),
    });
    let mut pending: VecDeque<SimFix> = VecDeque::new();
    let mut next_print = 0.0;
    let mut last_fix = 0.0f64;
    let mut gap_se = 0.0;
    let mut gap_n = 0.0;
    let mut se = 0.0;
    let mut n = 0.0;
    let mut sy = 0.0;
    while sim.time_s() < 150.0 {
        let r = sim.step(dt);
        let t = t_us(sim.time_s());
        ekf.on_imu(&ImuSample {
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
            last_fix = f.exposure_s;
            let (vxy, vyaw) = (f.sigma_xy_m.powi(2), f.sigma_yaw_rad.powi(2));
            ekf.on_vision(&VisionFix {
                stamp: Stamp::coproc(t_us(f.exposure_s)),
                camera_id: 0,
                tags_used: 2,
                pose: f.pose,
                covariance: [vxy, 0.0, 0.0, 0.0, vxy, 0.0, 0.0, 0.0, vyaw],
                ambiguity: 0.0,
            });
        }
        if let Some(p) = ekf.on_drive(&DriveSample {
            stamp: Stamp::coproc(t),
            reading: r.drive,
        }) {
            let tr = sim.truth();
            let e = (p.pose.x_m - tr.pose.x_m).hypot(p.pose.y_m - tr.pose.y_m);
            let ey = wrap_angle(p.pose.yaw_rad - tr.pose.yaw_rad);
            se += e * e;
            sy += ey * ey;
            n += 1.0;
            if sim.time_s() - last_fix > 0.3 {
                gap_se += e * e;
                gap_n += 1.0;
            }
            if sim.time_s() >= next_print {
                next_print += every;
                let (x, pm) = ekf.state();
                let c = ekf.counters();
                println!(
                    "gap {:5.2} t {:6.2} v {:5.2} w {:5.2} err {:6.3} yawerr {:6.2}° sc {:6.2} kt {:.4} ks {:.4} bg {:.5} psi {:7.4} sxy {:.3} acc {} rej {} reloc {} slip {} zupt {} yawrej {} whrej {} reinit {}",
                    sim.time_s() - last_fix,
                    sim.time_s(),
                    tr.v_mps,
                    tr.omega_rad_s,
                    e,
                    ey.to_degrees(),
                    ekf.camera_scales()[0],
                    x[8],
                    x[9],
                    x[6],
                    x[7],
                    pm[(0, 0)].sqrt(),
                    c.vision_accepted,
                    c.rejected.vision[0],
                    c.relocalizations,
                    c.slip_events,
                    c.zupts,
                    c.rejected.gyro_yaw,
                    c.rejected.wheels,
                    c.yaw_reinits
                );
            }
        }
    }
    println!(
        "in gaps>0.3s: {} samples, sum sq share {:.2}",
        gap_n,
        gap_se / se
    );
    println!(
        "RMSE {:.4} m heading {:.3}°",
        (se / n).sqrt(),
        (sy / n).sqrt().to_degrees()
    );
    println!("{:?}", ekf.counters());
}
