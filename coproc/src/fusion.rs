//! The fusion process: samples from the gateway (and camera fixes) in, one pose per drive sample
//! out.
//!
//! Each round takes every input that arrived, skips those of a previous run (a restart resumes
//! from the last pose publish kept), and feeds them through `phil_fusion::Feeder` (the order
//! every replay uses too) to the estimator `[fusion]` chooses: the `phil-fusion` EKF, or dead
//! reckoning. A new robot client session starts a new wheel baseline. It publishes one pose per
//! drive sample and wakes publish; its counters go out at most every
//! [`ipc::FUSION_COUNTERS_PERIOD_US`], and at once after a camera fix.

use std::time::Duration;

use anyhow::{Context, Result};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;

use crate::runtime::clock::monotonic_us;
use crate::runtime::config::{Config, EstimatorKind};
use crate::runtime::ipc::{self, Ipc};
use crate::runtime::logging::Log;
use crate::runtime::signals::Signals;
use phil_fusion::imu_calibration::ImuCalibration;
use phil_fusion::{DeadReckoning, EkfEstimator, Estimator, EstimatorCounters, Feeder, Input};
use phil_wire::{
    ClientEndpoint, DriveSample, FeedEvent, FusionCounters, FusionFeed, ImuSample, PoseEstimate,
    SetPose, VisionFix,
};

/// Even without a wake-up, look at the inputs this often: samples published while this process
/// was (re)starting arrive before its listener existed.
const HOUSEKEEPING: Duration = Duration::from_secs(1);

/// The fusion process between rounds: its ports, the estimator, and what it counts.
struct Fusion {
    imu: Subscriber<Ipc, ImuSample, ()>,
    drive: Subscriber<Ipc, DriveSample, ()>,
    set_pose: Subscriber<Ipc, SetPose, ()>,
    vision: Subscriber<Ipc, VisionFix, ()>,
    /// The gateway names the robot's client session here (the samples do not carry it): a new
    /// session is a restarted robot program, whose wheels start a new baseline.
    endpoints: Subscriber<Ipc, ClientEndpoint, ()>,
    poses: Publisher<Ipc, PoseEstimate, ()>,
    wake_publish: Notifier<Ipc>,
    counters_out: Publisher<Ipc, FusionCounters, ()>,
    estimator: Box<dyn Estimator>,
    /// `[imu] calibration`: applied to every IMU sample before it is fed (as `phil-eval` does).
    imu_calibration: Option<ImuCalibration>,
    session: Option<u32>,
    new_sessions: u64,
    totals: FusionCounters,
    /// Inputs stamped before this were the previous run's (a restart): skipped and counted.
    resume_from_us: u64,
    previous_run_inputs: u64,
    batch: Feeder,
    seq: u32,
    /// A restarted fusion is a new epoch: the client takes its poses at once (seq starts over).
    fusion_epoch: u32,
    errors: u64,
    counters_behind: bool,
    /// With `[record] enabled`: every event of every round, for the recorder.
    feed: Option<Feed>,
}

/// What fusion fed its estimator, published event by event ([`ipc::FUSION_FEED`]), so a
/// recording replays the filter exactly as live. The run's `Start` (and `Resume`) go out with its
/// first event, not at launch: the record process, started after fusion, is there by then.
struct Feed {
    out: Publisher<Ipc, FusionFeed, ()>,
    epoch: u32,
    seq: u64,
    errors: u64,
    started: bool,
    resume: Option<PoseEstimate>,
}

impl Feed {
    fn send(&mut self, event: FeedEvent) {
        if !self.started {
            self.started = true;
            self.publish(FeedEvent::Start);
            if let Some(p) = self.resume.take() {
                self.publish(FeedEvent::Resume(p));
            }
        }
        self.publish(event);
    }

    fn publish(&mut self, event: FeedEvent) {
        let f = FusionFeed {
            fusion_epoch: self.epoch,
            seq: self.seq,
            event,
        };
        self.seq += 1;
        self.errors += self.out.send_copy(f).is_err() as u64;
    }
}

/// Runs the fusion process until SIGINT/SIGTERM.
pub fn run(config: &Config, signals: &Signals, log: &Log) -> Result<()> {
    let inst = config.instance.as_str();
    let node = ipc::create_node(inst, "fusion")?;
    let imu = ipc::subscriber(&node, inst, &ipc::IMU)?;
    let drive = ipc::subscriber(&node, inst, &ipc::DRIVE)?;
    let set_pose = ipc::subscriber(&node, inst, &ipc::SET_POSE)?;
    let vision = ipc::subscriber(&node, inst, &ipc::VISION)?;
    let endpoints = ipc::subscriber(&node, inst, &ipc::CLIENT_ENDPOINT)?;
    let wakeups = ipc::Wakeups::listen(&node, inst, &ipc::FUSION_WAKE)?;
    let poses = ipc::publisher(&node, inst, &ipc::POSE)?;
    let wake_publish = ipc::notifier(&node, inst, &ipc::PUBLISH_WAKE)?;
    let counters_out = ipc::publisher(&node, inst, &ipc::FUSION_COUNTERS)?;
    let last_pose = ipc::subscriber(&node, inst, &ipc::LAST_POSE)?;

    let (mut estimator, name): (Box<dyn Estimator>, &str) = match config.fusion.estimator {
        EstimatorKind::Ekf => (
            Box::new(EkfEstimator::new(config.effective_ekf()).map_err(anyhow::Error::msg)?),
            "ekf",
        ),
        EstimatorKind::DeadReckoning => (
            Box::new(DeadReckoning::new(config.dead_reckoning_params())),
            "dead reckoning",
        ),
    };
    let fusion_epoch = rand::random::<u32>().max(1);
    let mut feed = match config.record.enabled {
        true => Some(Feed {
            out: ipc::publisher(&node, inst, &ipc::FUSION_FEED)?,
            epoch: fusion_epoch,
            seq: 0,
            errors: 0,
            started: false,
            resume: None,
        }),
        false => None,
    };
    // A restarted fusion carries on from the last pose the previous run published; inputs
    // stamped before it (the topics' history hands them over again) were that run's.
    let mut resume_from_us = 0;
    if crate::runtime::launch::is_restart() {
        match wait_for_last_pose(&last_pose, signals)? {
            Some(p) => {
                estimator.on_resume(&p);
                if let Some(f) = &mut feed {
                    f.resume = Some(p);
                }
                resume_from_us = p.stamp.t_us;
                log.say(format_args!(
                    "restarted: resuming from the last published pose ({:.3}, {:.3}, {:.1}°)",
                    p.pose.x_m,
                    p.pose.y_m,
                    p.pose.yaw_rad.to_degrees()
                ));
            }
            None => log.say(format_args!(
                "restarted, but no last pose was published: starting from the origin"
            )),
        }
    }
    drop(last_pose);
    let imu_calibration = config.imu.load_calibration().map_err(anyhow::Error::msg)?;
    if imu_calibration.is_some() {
        log.say(format_args!("IMU calibration: {}", config.imu.calibration));
    }
    let mut fusion = Fusion {
        imu,
        drive,
        set_pose,
        vision,
        endpoints,
        poses,
        wake_publish,
        counters_out,
        estimator,
        imu_calibration,
        session: None,
        new_sessions: 0,
        totals: FusionCounters::default(),
        resume_from_us,
        previous_run_inputs: 0,
        batch: Feeder::new(),
        seq: 0,
        fusion_epoch,
        errors: 0,
        counters_behind: false,
        feed,
    };
    log.say(format_args!("ready ({name})"));
    wakeups.serve(signals, HOUSEKEEPING, || fusion.round())?;
    fusion.report_stop(log);
    Ok(())
}

impl Fusion {
    /// Everything that arrived since the last round: into the estimator, poses out.
    fn round(&mut self) -> Result<()> {
        while let Some(e) = self
            .endpoints
            .receive()
            .context("receiving client endpoint")?
        {
            let id = e.session_id;
            if self.session.is_some_and(|s| s != id) {
                // Applies to the next drive sample fed: this batch's, or a later one's.
                self.estimator.on_new_session();
                self.new_sessions += 1;
                if let Some(f) = &mut self.feed {
                    f.send(FeedEvent::NewSession { session_id: id });
                }
            }
            self.session = Some(id);
        }
        let mut take = |input: Input| {
            if input.t_us() < self.resume_from_us {
                self.previous_run_inputs += 1;
            } else {
                if let Some(f) = &mut self.feed {
                    f.send(match input {
                        Input::Imu(s) => FeedEvent::Imu(s),
                        Input::SetPose(s) => FeedEvent::SetPose(s),
                        Input::Vision(s) => FeedEvent::Vision(s),
                        Input::Drive(s) => FeedEvent::Drive(s),
                    });
                }
                self.batch.push(input);
            }
        };
        while let Some(s) = self.imu.receive().context("receiving imu")? {
            let s = match &self.imu_calibration {
                Some(cal) => cal.apply(&s),
                None => *s,
            };
            take(Input::Imu(s));
        }
        while let Some(s) = self.set_pose.receive().context("receiving set_pose")? {
            take(Input::SetPose(*s));
        }
        while let Some(s) = self.vision.receive().context("receiving vision")? {
            take(Input::Vision(*s));
            self.totals.vision_received += 1;
        }
        while let Some(s) = self.drive.receive().context("receiving drive")? {
            take(Input::Drive(*s));
            self.totals.drive_received += 1;
        }
        if self.batch.is_empty() {
            // Idle (the robot stopped feeding): the counters still go out once they changed,
            // so health never shows a run's counts short of its last inputs.
            if self.counters_behind && publish_counters_due(&self.totals) {
                self.publish_counters();
            }
            return Ok(());
        }
        let had_vision = self.batch.has_vision();
        if let Some(f) = &mut self.feed {
            f.send(FeedEvent::EndBatch {
                inputs: self.batch.len() as u32,
            });
        }
        let mut published = 0;
        let (seq, epoch, poses, errors) = (
            &mut self.seq,
            self.fusion_epoch,
            &self.poses,
            &mut self.errors,
        );
        self.batch.feed(self.estimator.as_mut(), |_, mut pose| {
            pose.seq = *seq;
            pose.fusion_epoch = epoch;
            *seq = seq.wrapping_add(1);
            pose.published_coproc_us = monotonic_us();
            match poses.send_copy(pose) {
                Ok(_) => published += 1,
                Err(_) => *errors += 1,
            }
        });
        if published > 0 && self.wake_publish.notify().is_err() {
            self.errors += 1;
        }
        self.counters_behind = true;
        if had_vision || publish_counters_due(&self.totals) {
            self.publish_counters();
        }
        Ok(())
    }

    /// Sends the counters as they are now.
    fn publish_counters(&mut self) {
        self.errors += publish_counters(
            &self.counters_out,
            &mut self.totals,
            self.estimator.as_ref(),
        );
        self.counters_behind = false;
    }

    fn report_stop(&self, log: &Log) {
        let c = self.estimator.counters();
        log.say(format_args!(
            "stopping: {} poses, {} drive samples out of order, {} rejected; vision fixes {} \
             received, {} accepted, {} rejected, {} too old; {} new client sessions; {} send \
             errors; {} inputs of the previous run skipped; {} feed send errors",
            self.seq,
            c.drive_out_of_order,
            c.drive_rejected,
            self.totals.vision_received,
            c.vision_accepted,
            c.vision_rejected,
            c.vision_too_old,
            self.new_sessions,
            self.errors,
            self.previous_run_inputs,
            self.feed.as_ref().map_or(0, |f| f.errors)
        ));
    }
}

/// At most every [`ipc::FUSION_COUNTERS_PERIOD_US`] (a camera fix sends them at once).
fn publish_counters_due(totals: &FusionCounters) -> bool {
    monotonic_us().saturating_sub(totals.published_coproc_us) >= ipc::FUSION_COUNTERS_PERIOD_US
}

/// Sends the counters as they are now; 1 if the send failed.
fn publish_counters(
    out: &Publisher<Ipc, FusionCounters, ()>,
    totals: &mut FusionCounters,
    estimator: &dyn Estimator,
) -> u64 {
    totals.published_coproc_us = monotonic_us();
    fill_counters(totals, &estimator.counters());
    out.send_copy(*totals).is_err() as u64
}

/// The estimator's counters, in the form the robot sees them.
fn fill_counters(out: &mut FusionCounters, c: &EstimatorCounters) {
    out.vision_accepted = c.vision_accepted;
    out.vision_rejected = c.vision_rejected;
    out.vision_too_old = c.vision_too_old;
    out.vision_invalid = c.vision_invalid;
    out.drive_rejected = c.drive_rejected;
    out.imu_rejected = c.imu_rejected;
    out.set_pose_rejected = c.set_pose_rejected;
    out.inputs_late = c.inputs_late;
    out.inputs_dropped_late = c.drive_out_of_order + c.imu_out_of_order;
    out.rebaselines = c.drive_rebaselined + c.gyro_rezeroed;
    out.recoveries = c.recoveries;
    out.resumed = c.resumes;
}

/// How long a restarted fusion waits for publish to hand over the last pose (publish does so
/// within its 50 ms housekeeping period; the robot's samples queue meanwhile).
const LAST_POSE_WAIT: Duration = Duration::from_millis(300);

/// The last pose publish kept, if it has one, within [`LAST_POSE_WAIT`].
fn wait_for_last_pose(
    last_pose: &Subscriber<Ipc, PoseEstimate, ()>,
    signals: &Signals,
) -> Result<Option<PoseEstimate>> {
    let until = std::time::Instant::now() + LAST_POSE_WAIT;
    while std::time::Instant::now() < until && !signals.terminate_requested() {
        if let Some(p) = last_pose.receive().context("receiving last pose")? {
            return Ok(Some(*p));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(None)
}
