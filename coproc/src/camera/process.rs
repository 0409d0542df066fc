//! The camera process (`phil-coproc camera`): every `[[camera]]` of the config in one process,
//! each camera on two threads of its own.
//!
//! - The **capture** thread owns the source (re-opened on failure, see
//!   [`super::source::Reopening`]) and hands over only the newest frame: if detection is still
//!   busy, the waiting frame is replaced (and counted as dropped), so latency never builds up.
//! - The **detection** thread owns the detector (single-threaded) and its own iceoryx2 node: it
//!   reads the gyro (`imu`) and the fused pose (`pose`) for the heading, runs the pipeline,
//!   publishes the fix on `vision` (the same service the gateway feeds fusion through) and wakes
//!   fusion, and publishes the frame's record on `camera/detections`.
//!
//! One process for all cameras keeps the supervisor's bookkeeping unchanged; a camera's own
//! failures (unplugged, bad frames) stay inside its threads, and only a failure to set up
//! iceoryx2 ends the process, which the supervisor then restarts.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TrySendError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use phil_wire::{ImuSample, PoseEstimate, TagDetections, VisionFix};

use super::config::{CameraConfig, Loaded};
use super::frame::Frame;
use super::pipeline::Pipeline;
use super::source::{Opener, SourceError, SourceEvent};
use super::yaw::GyroHeading;
use crate::runtime::clock::monotonic_us;
use crate::runtime::config::Config;
use crate::runtime::ipc::{self, Ipc};
use crate::runtime::logging::Log;
use crate::runtime::signals::Signals;

/// How often each camera logs its rates, latency and counters.
const REPORT_PERIOD: Duration = Duration::from_secs(10);

/// How far below the pose path the camera process runs. Detection (and the synthetic renderer) is
/// the heaviest work on the co-processor but not the most urgent: a pose is owed to the robot
/// every loop, a camera fix may come a frame later. Below the gateway, fusion and publish, a busy
/// camera never delays the pose path; it only gets less of the CPU they leave over.
pub const CAMERA_NICE_BELOW_POSE_PATH: i32 = 10;

/// The camera process's nice value when the service runs at `service_nice`.
pub fn camera_nice(service_nice: i32) -> i32 {
    (service_nice + CAMERA_NICE_BELOW_POSE_PATH).min(19)
}

/// Runs every configured camera until SIGINT/SIGTERM.
pub fn run(config: &Config, signals: &Signals, log: &Log) -> Result<()> {
    if config.camera.is_empty() {
        log.say(format_args!("no [[camera]] configured; idle"));
        while !signals.terminate_requested() {
            signals.wait(Duration::from_secs(1));
        }
        return Ok(());
    }
    let nice = camera_nice(config.supervisor.nice);
    match crate::runtime::affinity::set_nice(nice) {
        Ok(()) => log.say(format_args!("running at nice {nice}, below the pose path")),
        Err(e) => log.say(format_args!("{e:#}")),
    }
    // Files first, for every camera: a bad calibration is one clear error at start.
    let mut setups = Vec::with_capacity(config.camera.len());
    for (i, c) in config.camera.iter().enumerate() {
        let loaded = c.load(i).with_context(|| format!("camera[{i}]"))?;
        setups.push((i, c.clone(), loaded));
    }
    let stop = Arc::new(AtomicBool::new(false));
    let mut workers = Vec::with_capacity(setups.len());
    for (i, c, loaded) in setups {
        let stop = stop.clone();
        let instance = config.instance.clone();
        let log = log.clone();
        let w = thread::Builder::new()
            .name(format!("camera{i}"))
            .spawn(move || detection_thread(i, &c, loaded, &instance, &stop, &log))
            .context("cannot start a camera thread")?;
        workers.push(w);
    }
    let mut died = false;
    while !signals.terminate_requested() {
        signals.wait(Duration::from_millis(500));
        if workers.iter().any(|w| w.is_finished()) {
            died = true;
            break;
        }
    }
    stop.store(true, Ordering::SeqCst);
    let mut error = None;
    for w in workers {
        match w.join() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                error.get_or_insert(e);
            }
            Err(_) => {
                error.get_or_insert(anyhow!("a camera thread panicked"));
            }
        }
    }
    match error {
        Some(e) => Err(e),
        None if died => Err(anyhow!("a camera thread ended unexpectedly")),
        None => Ok(()),
    }
}

/// Per-period figures for the log.
#[derive(Default)]
struct Period {
    started: Option<Instant>,
    processed: u64,
    latency_us: Vec<u64>,
    work_us: u64,
}

fn percentile(sorted: &[u64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i] as f64 / 1000.0
}

/// One camera's detection thread: sets up its iceoryx2 ports and the capture thread, then runs
/// [`Worker::step`] until stopped.
fn detection_thread(
    index: usize,
    cfg: &CameraConfig,
    loaded: Loaded,
    instance: &str,
    stop: &Arc<AtomicBool>,
    log: &Log,
) -> Result<()> {
    let name = loaded.name.clone();
    let pipeline = cfg.pipeline(index, &loaded)?;
    let opener = cfg.opener(instance, index, &loaded)?;
    let node = ipc::create_node(instance, &format!("camera-{index}"))?;
    let vision = ipc::publisher(&node, instance, &ipc::VISION)?;
    let records = ipc::publisher(&node, instance, &ipc::TAG_DETECTIONS)?;
    let wake_fusion = ipc::notifier(&node, instance, &ipc::FUSION_WAKE)?;
    let imu = ipc::subscriber(&node, instance, &ipc::IMU)?;
    let poses = ipc::subscriber(&node, instance, &ipc::POSE)?;
    let heading = GyroHeading::for_camera(&cfg.pose);

    // Capture → detection: a one-slot hand-over where the newest frame wins.
    let (tx, rx) = crossbeam_channel::bounded::<Frame>(1);
    let captured = Arc::new(AtomicU64::new(0));
    let dropped = Arc::new(AtomicU64::new(0));
    let capture = Capture {
        name: name.clone(),
        tx,
        evict: rx.clone(),
        captured: captured.clone(),
        dropped: dropped.clone(),
        stop: stop.clone(),
        log: log.clone(),
    }
    .spawn(index, opener)?;
    let mut worker = Worker {
        name,
        cfg,
        log,
        pipeline,
        vision,
        records,
        wake_fusion,
        imu,
        poses,
        heading,
        captured,
        dropped,
        period: Period::default(),
        errors: 0,
    };
    worker.say_ready(index);
    while !stop.load(Ordering::SeqCst) {
        worker.step(&rx);
    }
    worker.report(true);
    drop(rx);
    let bad = capture.join().unwrap_or(0);
    if bad > 0 {
        log.say(format_args!(
            "{}: {bad} unreadable frames skipped",
            worker.name
        ));
    }
    Ok(())
}

/// The capture thread's side of the hand-over.
struct Capture {
    name: String,
    tx: Sender<Frame>,
    /// The receiving end too, to take the waiting frame out when a newer one arrives.
    evict: Receiver<Frame>,
    captured: Arc<AtomicU64>,
    dropped: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    log: Log,
}

impl Capture {
    /// Starts the capture thread; it returns how many unreadable frames its source skipped.
    fn spawn(self, index: usize, opener: Opener) -> Result<thread::JoinHandle<u64>> {
        thread::Builder::new()
            .name(format!("capture{index}"))
            .spawn(move || self.run(opener))
            .context("cannot start a capture thread")
    }

    fn run(self, opener: Opener) -> u64 {
        let Capture {
            name,
            tx,
            evict,
            captured,
            dropped,
            stop,
            log,
        } = self;
        let mut source = CameraConfig::reopening(opener);
        while !stop.load(Ordering::SeqCst) {
            let r = source.next_frame(|e| match e {
                SourceEvent::Opened(d) => log.say(format_args!("{name}: opened {d}")),
                SourceEvent::OpenFailed(m) => {
                    log.say(format_args!("{name}: cannot open source: {m}"))
                }
                SourceEvent::Lost(m) => log.say(format_args!("{name}: {m}; re-opening")),
                // Counted; reported with the period figures.
                SourceEvent::BadFrame(_) => {}
            });
            match r {
                Ok(Some(f)) => {
                    captured.fetch_add(1, Ordering::Relaxed);
                    if let Err(TrySendError::Full(f)) = tx.try_send(f) {
                        let _ = evict.try_recv();
                        dropped.fetch_add(1, Ordering::Relaxed);
                        let _ = tx.try_send(f);
                    }
                }
                Ok(None) => {}
                Err(SourceError::Finished) => {
                    log.say(format_args!("{name}: source has no more frames"));
                    break;
                }
                Err(e) => log.say(format_args!("{name}: {e}")),
            }
        }
        source.bad_frames
    }
}

/// The camera worker: one camera's pipeline, its ports, the gyro heading and the period figures.
struct Worker<'a> {
    name: String,
    cfg: &'a CameraConfig,
    log: &'a Log,
    pipeline: Pipeline,
    vision: Publisher<Ipc, VisionFix, ()>,
    records: Publisher<Ipc, TagDetections, ()>,
    wake_fusion: Notifier<Ipc>,
    imu: Subscriber<Ipc, ImuSample, ()>,
    poses: Subscriber<Ipc, PoseEstimate, ()>,
    heading: GyroHeading,
    captured: Arc<AtomicU64>,
    dropped: Arc<AtomicU64>,
    period: Period,
    errors: u64,
}

impl Worker<'_> {
    fn say_ready(&self, index: usize) {
        let model = self.pipeline.model();
        self.log.say(format_args!(
            "{}: camera {index} ready ({} tags of field {:?}, {}x{}, fx {:.1} px)",
            self.name,
            self.pipeline.field().map_or(0, |f| f.tags.len()),
            self.cfg.field,
            model.width_px,
            model.height_px,
            model.fx_px
        ));
    }

    /// Waits up to 100 ms for a frame, reads the gyro and the fused pose, and processes the
    /// frame if one came: the fix to fusion, the frame's record for tools.
    fn step(&mut self, rx: &Receiver<Frame>) {
        let frame = match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(f) => Some(f),
            Err(RecvTimeoutError::Timeout) => None,
            // The source has no more frames (files played once): idle until stopped.
            Err(RecvTimeoutError::Disconnected) => {
                thread::sleep(Duration::from_millis(100));
                None
            }
        };
        // Gyro and fused pose first, so the heading covers this frame's exposure.
        while let Ok(Some(s)) = self.imu.receive() {
            self.heading.imu.push(&s);
        }
        while let Ok(Some(p)) = self.poses.receive() {
            self.heading.on_fused_pose(&p);
        }
        if let Some(frame) = frame
            && !self.process(&frame)
        {
            return;
        }
        self.report(false);
    }

    /// One frame through the pipeline and out; false if it was skipped (an error, logged).
    fn process(&mut self, frame: &Frame) -> bool {
        let heading = self.cfg.pose.use_gyro.then_some(&mut self.heading);
        let result = match self.pipeline.process(frame, heading) {
            Ok(r) => r,
            Err(e) => {
                self.errors += 1;
                self.log.say(format_args!(
                    "{}: frame {} skipped: {e:#}",
                    self.name, frame.seq
                ));
                return false;
            }
        };
        if let Some(fix) = &result.fix {
            self.errors += self.vision.send_copy(fix.vision).is_err() as u64;
            self.errors += self.wake_fusion.notify().is_err() as u64;
        }
        let now = monotonic_us();
        self.errors += self
            .records
            .send_copy(self.pipeline.message(frame, &result, now))
            .is_err() as u64;
        let p = &mut self.period;
        p.processed += 1;
        p.latency_us.push(now.saturating_sub(frame.exposure.t_us));
        p.work_us += result.detect_us + result.solve_us;
        true
    }

    /// Logs the period's figures once [`REPORT_PERIOD`] is over, or now if `last`.
    fn report(&mut self, last: bool) {
        let (name, p, pipeline, errors) =
            (&self.name, &mut self.period, &self.pipeline, self.errors);
        let (captured, dropped, log) = (&self.captured, &self.dropped, self.log);
        let started = *p.started.get_or_insert_with(Instant::now);
        let elapsed = started.elapsed();
        if elapsed < REPORT_PERIOD && !last {
            return;
        }
        let s = elapsed.as_secs_f64().max(1e-3);
        p.latency_us.sort_unstable();
        let c = &pipeline.counters;
        log.say(format_args!(
            "{name}: {:.1} fps captured, {:.1} processed ({} dropped in total), exposure→fix \
             latency p50 {:.1} ms p95 {:.1} ms max {:.1} ms, detect+solve {:.1} ms/frame; \
             totals: {} frames, {} with tags, {} fixes ({} multi-tag, {} gyro), tags rejected \
             {:?}, fixes rejected {:?}, {errors} iceoryx2 errors",
            captured.swap(0, Ordering::Relaxed) as f64 / s,
            p.processed as f64 / s,
            dropped.load(Ordering::Relaxed),
            percentile(&p.latency_us, 0.5),
            percentile(&p.latency_us, 0.95),
            percentile(&p.latency_us, 1.0),
            p.work_us as f64 / 1000.0 / p.processed.max(1) as f64,
            c.frames,
            c.frames_with_tags,
            c.fixes,
            c.multi_tag_fixes,
            c.gyro_fixes,
            c.tags_rejected,
            c.fixes_rejected,
        ));
        *p = Period {
            started: Some(Instant::now()),
            ..Default::default()
        };
    }
}
