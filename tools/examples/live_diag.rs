// Scratch: live-like feed (jittered stamps, batches) to find the divergence.
use std::collections::VecDeque;
use phil_coproc::config::Config;
use phil_coproc::ekf::Ekf;
use phil_tools::sim::{SimConfig, SimFix, Simulator, VisionConfig, VisionSim, wrap_angle};
use phil_wire::{DriveSample, ImuSample, SetPose, Stamp, VisionFix, imu_valid};
use rand::{Rng, SeedableRng, rngs::StdRng};

enum In { Imu(ImuSample), Drive(DriveSample), Vis(VisionFix), Set(SetPose) }
fn key(i: &In) -> (u64, u8) { match i { In::Imu(s) => (s.stamp.t_us, 0), In::Set(s) => (s.stamp.t_us, 1), In::Vis(s) => (s.stamp.t_us, 2), In::Drive(s) => (s.stamp.t_us, 3) } }

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let arg = |k: &str, d: f64| a.iter().position(|x| x == k).map(|i| a[i+1].parse().unwrap()).unwrap_or(d);
    let base = arg("--base", 3.6e9) as u64;
    let jitter_us = arg("--jitter", 0.0);
    let offset_us = arg("--offset", 0.0);
    let batch = arg("--batch", 1.0) as usize;
    let vision = arg("--vision", 1.0) > 0.5;
    let dur = arg("--dur", 150.0);
    let every = arg("--every", 1000.0);
    let stall_ms = arg("--stall", 0.0);
    let mut clock: u64 = 0; let consistent = arg("--consistent", 0.0) > 0.5; let mut prev_t = base;
    let mut rng = StdRng::seed_from_u64(1);
    let mut ekf = Ekf::new(Config::default().effective_ekf()).unwrap();
    let mut sim = Simulator::new(SimConfig::default());
    let mut cams = vision.then(|| VisionSim::new(VisionConfig::default()));
    let mut pending: VecDeque<(SimFix, u64)> = VecDeque::new();
    let mut q: Vec<In> = Vec::new();
    let mut truth: VecDeque<(u64, phil_wire::Pose2d)> = VecDeque::new();
    let mut k: u64 = 0;
    let (mut se, mut sy, mut n) = (0.0, 0.0, 0.0);
    let mut next = 0.0;
    let mut off = |rng: &mut StdRng| if offset_us > 0.0 { rng.random_range(-offset_us..offset_us) as i64 } else { 0 };
    let o = off(&mut rng);
    q.push(In::Set(SetPose { stamp: Stamp::coproc((base as i64 + o) as u64), pose: sim.start_pose() }));
    while sim.time_s() < dur {
        k += 1;
        let j = if jitter_us > 0.0 { let u: f64 = rng.random(); (jitter_us * u * u * u) as u64 } else { 0 };
        let nominal = base + k * 10_000 + j;
        if stall_ms > 0.0 && rng.random::<f64>() < 0.002 { clock = clock.max(nominal) + (stall_ms * 1e3) as u64; if a.iter().any(|x| x == "--show-stalls") { println!("STALL at {:.2}", (clock - base) as f64 * 1e-6); } }
        clock = (clock + 20).max(nominal);
        let t_robot = clock;
        let dt_real = if consistent { (t_robot - prev_t) as f64 * 1e-6 } else { 0.01 };
        prev_t = t_robot;
        let r = sim.step(dt_real.max(1e-6));
        let o = off(&mut rng);
        let t = (t_robot as i64 + o) as u64;
        q.push(In::Imu(ImuSample { stamp: Stamp::coproc(t), valid: imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL,
            yaw_rad: r.yaw_rad, rate_rad_s: r.rate_rad_s, accel_m_s2: r.accel_m_s2, temperature_c: 0.0 }));
        q.push(In::Drive(DriveSample { stamp: Stamp::coproc(t), reading: r.drive }));
        truth.push_back((t, sim.truth().pose));
        if let Some(c) = cams.as_mut() && let Some(f) = c.capture(sim.time_s(), sim.truth().pose) { pending.push_back((f, t_robot)); }
        while pending.front().is_some_and(|f| f.0.deliver_at_s <= sim.time_s()) {
            let (f, te) = pending.pop_front().unwrap();
            let (vxy, vyaw) = (f.sigma_xy_m.powi(2), f.sigma_yaw_rad.powi(2));
            let o = off(&mut rng);
            q.push(In::Vis(VisionFix { stamp: Stamp::coproc((te as i64 + o) as u64), camera_id: 0, tags_used: 2, pose: f.pose,
                covariance: [vxy, 0.0, 0.0, 0.0, vxy, 0.0, 0.0, 0.0, vyaw], ambiguity: 0.0 }));
        }
        if (k as usize) % batch != 0 { continue; }
        q.sort_by_key(key);
        for i in q.drain(..) {
            match i {
                In::Imu(s) => ekf.on_imu(&s),
                In::Set(s) => ekf.on_set_pose(&s),
                In::Vis(s) => ekf.on_vision(&s),
                In::Drive(s) => if let Some(p) = ekf.on_drive(&s) {
                    let tr = truth.iter().find(|(tt, _)| *tt == s.stamp.t_us).map(|x| x.1).unwrap();
                    let e = (p.pose.x_m - tr.x_m).hypot(p.pose.y_m - tr.y_m);
                    let ey = wrap_angle(p.pose.yaw_rad - tr.yaw_rad);
                    se += e*e; sy += ey*ey; n += 1.0;
                    if sim.time_s() >= next || !e.is_finite() || e > 1.0 && next < 1e9 {
                        next += every;
                        let (x, pm) = ekf.state();
                        println!("t {:.2} err {:.3} yaw {:.2} x {:?} pdiag {:?}", sim.time_s(), e, ey.to_degrees(), x.as_slice(), (0..10).filter(|&i| i < x.len()).map(|i| pm[(i,i)]).collect::<Vec<_>>());
                        if e > 1.0 { println!("{:?}", ekf.counters()); next = 1e12; }
                    }
                }
            }
        }
        while truth.len() > 500 { truth.pop_front(); }
    }
    println!("RMSE {:.4} m heading {:.3}°", (se/n).sqrt(), (sy/n).sqrt().to_degrees());
    println!("{:?}", ekf.counters());
}
