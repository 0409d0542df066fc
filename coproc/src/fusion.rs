//! The fusion process: samples from the gateway in, one pose per drive sample out.

use std::time::Duration;

use anyhow::{Context, Result};
use iceoryx2::prelude::*;

use crate::runtime::clock::monotonic_us;
use crate::runtime::config::{Config, EstimatorKind};
use crate::runtime::ipc::{self, Ipc};
use crate::runtime::logging::Log;
use crate::runtime::signals::Signals;
use phil_fusion::{DeadReckoning, EkfEstimator, Estimator, EstimatorCounters, Feeder, Input};
use phil_wire::{FusionCounters, PoseEstimate};

/// Even without a wake-up, look at the inputs this often: samples published while this process
/// was (re)starting arrive before its listener existed.
const HOUSEKEEPING: Duration = Duration::from_secs(1);

/// Runs the fusion process until SIGINT/SIGTERM.
pub fn run(config: &Config, signals: &Signals, log: &Log) -> Result<()> {
    let inst = config.instance.as_str();
    let node = ipc::create_node(inst, "fusion")?;
    let imu = ipc::subscriber(&node, inst, &ipc::IMU)?;
    let drive = ipc::subscriber(&node, inst, &ipc::DRIVE)?;
    let set_pose = ipc::subscriber(&node, inst, &ipc::SET_POSE)?;
    let vision = ipc::subscriber(&node, inst, &ipc::VISION)?;
    // The gateway names the robot's client session here (the samples do not carry it): a new
    // session is a restarted robot program, whose wheels start a new baseline.
    let endpoints = ipc::subscriber(&node, inst, &ipc::CLIENT_ENDPOINT)?;
    let mut session: Option<u32> = None;
    let mut new_sessions: u64 = 0;
    let wake = ipc::listener(&node, inst, ipc::FUSION_WAKE)?;
    let poses = ipc::publisher(&node, inst, &ipc::POSE)?;
    let wake_publish = ipc::notifier(&node, inst, ipc::PUBLISH_WAKE)?;
    let counters_out = ipc::publisher(&node, inst, &ipc::FUSION_COUNTERS)?;
    let last_pose = ipc::subscriber(&node, inst, &ipc::LAST_POSE)?;
    let mut totals = FusionCounters::default();
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .context("cannot create iceoryx2 WaitSet")?;
    let wake_guard = waitset
        .attach_notification(&wake)
        .context("cannot attach listener to WaitSet")?;
    let signal_guard = waitset
        .attach_notification(signals.wake_fd())
        .context("cannot attach signal pipe to WaitSet")?;
    let wakeups = ipc::Wakeups {
        waitset: &waitset,
        wake: &wake,
        wake_guard: &wake_guard,
        signal_guard: &signal_guard,
    };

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
    // A restarted fusion carries on from the last pose the previous run published; inputs
    // stamped before it (the topics' history hands them over again) were that run's.
    let mut resume_from_us = 0;
    if crate::runtime::launch::is_restart() {
        match wait_for_last_pose(&last_pose, signals)? {
            Some(p) => {
                estimator.on_resume(&p);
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
    let mut previous_run_inputs: u64 = 0;
    let mut batch = Feeder::new();
    let mut seq: u32 = 0;
    // A restarted fusion is a new epoch: the client takes its poses at once (seq starts over).
    let fusion_epoch = rand::random::<u32>().max(1);
    let mut errors: u64 = 0;
    let mut counters_behind = false;
    log.say(format_args!("ready ({name})"));

    while !signals.terminate_requested() {
        // Any attachment firing (or the timeout) means: look at all inputs.
        wakeups.wait(signals, HOUSEKEEPING)?;

        while let Some(e) = endpoints.receive().context("receiving client endpoint")? {
            let id = e.session_id;
            if session.is_some_and(|s| s != id) {
                // Applies to the next drive sample fed: this batch's, or a later one's.
                estimator.on_new_session();
                new_sessions += 1;
            }
            session = Some(id);
        }
        let mut take = |input: Input| {
            if input.t_us() < resume_from_us {
                previous_run_inputs += 1;
            } else {
                batch.push(input);
            }
        };
        while let Some(s) = imu.receive().context("receiving imu")? {
            take(Input::Imu(*s));
        }
        while let Some(s) = set_pose.receive().context("receiving set_pose")? {
            take(Input::SetPose(*s));
        }
        while let Some(s) = vision.receive().context("receiving vision")? {
            take(Input::Vision(*s));
            totals.vision_received += 1;
        }
        while let Some(s) = drive.receive().context("receiving drive")? {
            take(Input::Drive(*s));
            totals.drive_received += 1;
        }
        if batch.is_empty() {
            // Idle (the robot stopped feeding): the counters still go out once they changed,
            // so health never shows a run's counts short of its last inputs.
            if counters_behind && publish_counters_due(&totals) {
                errors += publish_counters(&counters_out, &mut totals, estimator.as_ref());
                counters_behind = false;
            }
            continue;
        }
        let had_vision = batch.has_vision();
        let mut published = 0;
        batch.feed(estimator.as_mut(), |_, mut pose| {
            pose.seq = seq;
            pose.fusion_epoch = fusion_epoch;
            seq = seq.wrapping_add(1);
            pose.published_coproc_us = monotonic_us();
            match poses.send_copy(pose) {
                Ok(_) => published += 1,
                Err(_) => errors += 1,
            }
        });
        if published > 0 && wake_publish.notify().is_err() {
            errors += 1;
        }
        counters_behind = true;
        if had_vision || publish_counters_due(&totals) {
            errors += publish_counters(&counters_out, &mut totals, estimator.as_ref());
            counters_behind = false;
        }
    }
    let c = estimator.counters();
    log.say(format_args!(
        "stopping: {seq} poses, {} drive samples out of order, {} rejected; vision fixes {} \
         received, {} accepted, {} rejected, {} too old; {new_sessions} new client sessions; \
         {errors} send errors; {previous_run_inputs} inputs of the previous run skipped",
        c.drive_out_of_order,
        c.drive_rejected,
        totals.vision_received,
        c.vision_accepted,
        c.vision_rejected,
        c.vision_too_old
    ));
    Ok(())
}

/// At most every [`ipc::FUSION_COUNTERS_PERIOD_US`] (a camera fix sends them at once).
fn publish_counters_due(totals: &FusionCounters) -> bool {
    monotonic_us().saturating_sub(totals.published_coproc_us) >= ipc::FUSION_COUNTERS_PERIOD_US
}

/// Sends the counters as they are now; 1 if the send failed.
fn publish_counters(
    out: &iceoryx2::port::publisher::Publisher<Ipc, FusionCounters, ()>,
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
    last_pose: &iceoryx2::port::subscriber::Subscriber<Ipc, PoseEstimate, ()>,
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
