//! The demo's robot loop.

use std::collections::VecDeque;
use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use phil_coproc::camera::sim_truth::TruthPublisher;
use phil_coproc::ipc;
use phil_fusion::{DeadReckoning, DeadReckoningParams, Estimator, angle};
use phil_rio::{Client, ImuReading};
use phil_tools_common::stats::percentile;
use phil_wire::{
    DriveSample, ImuSample, Pose2d, SetPose, Stamp, VisionFix, health_flags, imu_valid,
};

use super::{CameraTotals, Results, Vision};
use crate::sim::{Course, Readings, SimConfig, SimFix, Simulator, VisionConfig, VisionSim};

/// Adds what the camera process and fusion published since its last call to the totals.
type Drain = Box<dyn FnMut(&mut CameraTotals)>;

/// How the demo robot drives.
#[derive(Clone, Debug)]
pub struct DriveOptions {
    /// The simulated robot.
    pub sim: SimConfig,
    /// How long to drive, s.
    pub duration_s: f64,
    /// The robot loop's rate: how often sensors are read and fed, Hz.
    pub rate_hz: f64,
    /// Where camera fixes come from.
    pub vision: Vision,
    /// Where the robot starts and drives.
    pub course: Course,
}

/// Drives the simulated robot for `options.duration_s` against the service instance `instance`
/// through `client` (synced), scoring every pose that comes back.
pub fn drive(options: &DriveOptions, instance: &str, client: &Client) -> anyhow::Result<Results> {
    let mut run = Run::new(options, instance, client)?;
    run.warm_up()?;
    let ticks = (options.duration_s * options.rate_hz).round() as u64;
    let dt_s = 1.0 / options.rate_hz;
    let before = client.status();
    let start = Instant::now();
    let mut next_progress = start;
    for k in 1..=ticks {
        let deadline = start + Duration::from_secs_f64(k as f64 * dt_s);
        // Score the pose from the previous tick's reads, then wait for this tick.
        run.score();
        if let Some(wait) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        run.tick()?;
        if Instant::now() >= next_progress {
            next_progress += Duration::from_secs(1);
            run.progress(options.duration_s);
        }
    }
    // Let the last poses (and fusion's counters) arrive.
    std::thread::sleep(Duration::from_millis(300));
    run.score();
    run.drain_ipc();
    eprintln!();
    Ok(run.finish(start, &before))
}

/// One demo run's state between ticks.
struct Run<'a> {
    client: &'a Client,
    sim: Simulator,
    /// Dead reckoning over the same readings, in-process: the baseline.
    baseline: DeadReckoning,
    /// `--simulated-fixes`: made-up camera fixes, and those exposed but not yet "processed"
    /// (with their exposure time on the robot clock).
    vision: Option<VisionSim>,
    pending: VecDeque<(SimFix, u64)>,
    /// The synthetic camera's truth (`sim/truth`), with the service's camera.
    truth_out: Option<TruthPublisher>,
    /// Takes in what the camera process and fusion published since the last call.
    drain: Drain,
    camera: CameraTotals,
    /// Truth by feed time (robot clock), to score each pose at the instant it describes.
    truth_log: VecDeque<(u64, Pose2d)>,
    last_seq: Option<u32>,
    /// The robot-clock instant the simulator has been advanced to.
    sim_t_us: u64,
    r: Results,
}

impl<'a> Run<'a> {
    fn new(options: &DriveOptions, instance: &str, client: &'a Client) -> anyhow::Result<Self> {
        let mut baseline = DeadReckoning::new(DeadReckoningParams {
            track_width_m: options.sim.track_width_m,
            module_positions_m: options.sim.module_positions_m.clone(),
            ..DeadReckoningParams::default()
        });
        let sim = Simulator::on_course(options.sim.clone(), options.course.clone());
        client.set_pose(sim.start_pose(), None);
        baseline.on_set_pose(&SetPose {
            stamp: Stamp::robot(client.now_us()),
            pose: sim.start_pose(),
        });
        let truth_out = match options.vision {
            Vision::Camera => Some(TruthPublisher::new(instance).context("publishing sim/truth")?),
            _ => None,
        };
        let ticks = (options.duration_s * options.rate_hz).round() as usize;
        Ok(Self {
            client,
            sim,
            baseline,
            vision: (options.vision == Vision::Simulated)
                .then(|| VisionSim::new(VisionConfig::default())),
            pending: VecDeque::new(),
            truth_out,
            drain: camera_and_fusion_totals(instance)?,
            camera: CameraTotals::default(),
            truth_log: VecDeque::with_capacity(4096),
            last_seq: None,
            sim_t_us: 0,
            r: Results {
                e2e_us: Vec::with_capacity(ticks),
                to_fusion_us: Vec::with_capacity(ticks),
                pos_err_m: Vec::with_capacity(ticks),
                yaw_err_rad: Vec::with_capacity(ticks),
                baseline_pos_err_m: Vec::with_capacity(ticks),
                baseline_yaw_err_rad: Vec::with_capacity(ticks),
                final_error_m: f64::NAN,
                cpu_demo_s: f64::NAN,
                cpu_service_s: f64::NAN,
                ..Results::default()
            },
        })
    }

    /// Time sync only proves the gateway is up; on a loaded machine fusion and publish may
    /// still be starting. The robot stands at its start (as it does, disabled, before a match),
    /// its reads fed every 10 ms, until a fused pose comes back; then the run starts.
    fn warm_up(&mut self) -> anyhow::Result<()> {
        let warm_up = Instant::now();
        while self.client.latest_pose().is_none() {
            if warm_up.elapsed() > Duration::from_secs(15) {
                bail!("no fused pose came back within 15 s of time sync");
            }
            let reads = self.sim.step(0.0);
            let t_us = self.client.now_us();
            self.client
                .feed(Some(t_us), Some(&imu_reading(&reads)), Some(&reads.drive));
            if let Some(t) = &self.truth_out {
                t.publish(t_us, self.sim.truth().pose)?;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        self.drain_ipc();
        self.camera.frames_before_run = self.camera.frames;
        self.last_seq = self.client.latest_pose().map(|p| p.seq);
        self.sim_t_us = self.client.now_us();
        Ok(())
    }

    /// One robot loop: read the sensors, feed them, publish the camera's truth, deliver due
    /// camera fixes, and run the baseline on the same reads.
    fn tick(&mut self) -> anyhow::Result<()> {
        // A real robot reads its sensors when its loop runs: a late loop reads the motion of a
        // longer interval, and a loop catching up reads almost none. So the simulated robot
        // moves by the robot-clock time that really passed since the last read, not by a fixed
        // tick (which would put 10 ms of motion between stamps microseconds apart).
        let t_us = self.client.now_us();
        let reads = self
            .sim
            .step(t_us.saturating_sub(self.sim_t_us) as f64 * 1e-6);
        self.sim_t_us = t_us;
        self.client
            .feed(Some(t_us), Some(&imu_reading(&reads)), Some(&reads.drive));
        self.r.samples_sent += 2;
        self.r.drive_samples_sent += 1;
        // The synthetic camera renders from where the robot really is at this read (same host:
        // the robot clock is the co-processor's `CLOCK_MONOTONIC`).
        if let Some(t) = &self.truth_out {
            t.publish(t_us, self.sim.truth().pose)?;
        }
        self.drain_ipc();
        self.simulated_fixes(t_us);
        self.run_baseline(t_us, &reads);
        if self.truth_log.len() == self.truth_log.capacity() {
            self.truth_log.pop_front();
        }
        self.truth_log.push_back((t_us, self.sim.truth().pose));
        Ok(())
    }

    /// `--simulated-fixes`: expose now, deliver when the (simulated) pipeline is done.
    fn simulated_fixes(&mut self, t_us: u64) {
        let Some(v) = self.vision.as_mut() else {
            return;
        };
        if let Some(fix) = v.capture(self.sim.time_s(), self.sim.truth().pose) {
            self.pending.push_back((fix, t_us));
        }
        while let Some((fix, exposure_us)) = self.pending.front().copied() {
            if fix.deliver_at_s > self.sim.time_s() {
                break;
            }
            self.pending.pop_front();
            let (sxy, syaw) = (
                fix.sigma_xy_m * fix.sigma_xy_m,
                fix.sigma_yaw_rad * fix.sigma_yaw_rad,
            );
            self.client.feed_vision(&VisionFix {
                stamp: Stamp::robot(exposure_us),
                camera_id: 0,
                tags_used: 2,
                pose: fix.pose,
                covariance: [sxy, 0.0, 0.0, 0.0, sxy, 0.0, 0.0, 0.0, syaw],
                ambiguity: 0.0,
            });
            self.r.samples_sent += 1;
            self.r.vision_fixes_sent += 1;
            self.r.vision_outliers_sent += fix.is_outlier as u64;
        }
    }

    /// The baseline: the same wheel and gyro readings, dead reckoned, scored at once.
    fn run_baseline(&mut self, t_us: u64, reads: &Readings) {
        self.baseline.on_imu(&ImuSample {
            stamp: Stamp::robot(t_us),
            valid: imu_valid::YAW | imu_valid::RATE | imu_valid::ACCEL,
            yaw_rad: reads.yaw_rad,
            rate_rad_s: reads.rate_rad_s,
            accel_m_s2: reads.accel_m_s2,
            temperature_c: 0.0,
        });
        if let Some(b) = self.baseline.on_drive(&DriveSample {
            stamp: Stamp::robot(t_us),
            reading: reads.drive,
        }) {
            let truth = self.sim.truth().pose;
            self.r
                .baseline_pos_err_m
                .push((b.pose.x_m - truth.x_m).hypot(b.pose.y_m - truth.y_m));
            self.r
                .baseline_yaw_err_rad
                .push(angle::wrap(b.pose.yaw_rad - truth.yaw_rad));
        }
    }

    /// Scores the newest fused pose, once, against the truth at the instant it describes.
    fn score(&mut self) {
        let Some(p) = self.client.latest_pose() else {
            return;
        };
        if self.last_seq == Some(p.seq) {
            return;
        }
        self.last_seq = Some(p.seq);
        let r = &mut self.r;
        r.e2e_us
            .push(p.received_robot_us.saturating_sub(p.t_robot_us) as f64);
        r.to_fusion_us
            .push(p.published_robot_us.saturating_sub(p.t_robot_us) as f64);
        if let Some(truth) = truth_at(&self.truth_log, p.t_robot_us) {
            let e = (p.pose.x_m - truth.x_m).hypot(p.pose.y_m - truth.y_m);
            r.pos_err_m.push(e);
            r.yaw_err_rad
                .push(angle::wrap(p.pose.yaw_rad - truth.yaw_rad));
            r.final_error_m = e;
        }
    }

    /// What the camera process and fusion published since the last call.
    fn drain_ipc(&mut self) {
        (self.drain)(&mut self.camera);
    }

    /// The progress line on stderr.
    fn progress(&self, duration_s: f64) {
        let s = self.client.status();
        let err = self.r.pos_err_m.last().copied().unwrap_or(f64::NAN);
        let p50 = percentile(&mut self.r.e2e_us.clone(), 50.0).unwrap_or(f64::NAN);
        eprint!(
            "\r  t {:5.1}/{:.0} s  poses {:6}  lost {:3}  err {:5.3} m  e2e p50 {:4.0} µs  {}   ",
            self.sim.time_s(),
            duration_s,
            s.poses_received,
            s.poses_lost,
            err,
            p50,
            if s.connected {
                "connected"
            } else {
                "DISCONNECTED"
            }
        );
        let _ = std::io::stderr().flush();
    }

    /// The results, with the client's counts over the run (since `before`).
    fn finish(mut self, start: Instant, before: &phil_rio::Status) -> Results {
        let s = self.client.status();
        let r = &mut self.r;
        r.camera = std::mem::take(&mut self.camera);
        r.duration_s = start.elapsed().as_secs_f64();
        r.poses_received = s.poses_received - before.poses_received;
        r.poses_lost = s.poses_lost - before.poses_lost;
        r.offset_us = s.offset_us;
        r.rtt_us = s.rtt_us;
        r.cpus_held_awake = s
            .health
            .is_some_and(|h| h.flags & health_flags::CPUS_HELD_AWAKE != 0);
        self.r
    }
}

/// Subscribes to the camera process's detection records and fusion's counters; the closure
/// adds what arrived since its last call to the totals.
fn camera_and_fusion_totals(instance: &str) -> anyhow::Result<Drain> {
    let node = ipc::create_node(instance, "demo")?;
    let records = ipc::subscriber(&node, instance, &ipc::TAG_DETECTIONS)?;
    let fusion_counters = ipc::subscriber(&node, instance, &ipc::FUSION_COUNTERS)?;
    Ok(Box::new(move |camera: &mut CameraTotals| {
        // The node owns the subscribers' service connections: it lives as long as they do.
        let _ = &node;
        while let Ok(Some(m)) = records.receive() {
            camera.frames += 1;
            camera.fixes_published += m.has_fix as u64;
            camera.multi_tag_fixes += (m.has_fix && m.fix.tags_used >= 2) as u64;
            camera
                .latency_us
                .push(m.published_coproc_us.saturating_sub(m.stamp.t_us) as f64);
        }
        while let Ok(Some(c)) = fusion_counters.receive() {
            camera.fusion = *c;
        }
    }))
}

/// The simulated IMU's reads as the robot feeds them (no temperature sensor).
fn imu_reading(reads: &Readings) -> ImuReading {
    ImuReading {
        yaw_rad: Some(reads.yaw_rad),
        rate_rad_s: Some(reads.rate_rad_s),
        accel_m_s2: Some(reads.accel_m_s2),
        temperature_c: None,
    }
}

/// The logged truth nearest to `t_us` (poses describe the instant of a drive sample we fed).
fn truth_at(log: &VecDeque<(u64, Pose2d)>, t_us: u64) -> Option<Pose2d> {
    let i = log.partition_point(|(t, _)| *t < t_us);
    let candidates = [i.checked_sub(1), Some(i)];
    candidates
        .into_iter()
        .flatten()
        .filter_map(|j| log.get(j))
        .min_by_key(|(t, _)| t.abs_diff(t_us))
        .filter(|(t, _)| t.abs_diff(t_us) < 5_000)
        .map(|(_, p)| *p)
}
