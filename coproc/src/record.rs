//! The record process (`[record] enabled`): everything on the service's iceoryx2 topics into
//! `.wpilog` files (`phil-recording`: format, schema, files).
//!
//! Its main thread only takes samples off iceoryx2 (every [`POLL`]) and hands them over; a
//! writer thread encodes them and stores them every `flush_interval_ms` (write + fdatasync). The
//! pose path never waits on either: iceoryx2 overwrites what a slow subscriber has not taken, and
//! a writer that falls behind or a full disk drops records, counted in [`RecordStatus`] and in the
//! log. It records fusion's feed ([`ipc::FUSION_FEED`]), so `phil-eval` replays a recording
//! exactly as live.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TrySendError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ZeroCopySend;

use crate::runtime::clock::monotonic_us;
use crate::runtime::config::Config;
use crate::runtime::ipc::{self, Ipc};
use crate::runtime::logging::Log;
use crate::runtime::signals::Signals;
use phil_recording::{Data, FileOptions, FileSink};
use phil_wire::RecordStatus;

/// How often the main thread takes what arrived: well inside every topic's buffer.
const POLL: Duration = Duration::from_millis(5);
/// How often the status goes out.
const STATUS_PERIOD: Duration = Duration::from_millis(500);
/// Batches queued for the writer; beyond it, records are dropped and counted.
const QUEUE_BATCHES: usize = 512;

/// Main thread → writer, in order on one queue: a start request must reach the writer before
/// the records that follow it.
enum Msg {
    Records(Vec<(u64, Data)>),
    Start(String),
    Stop,
    Quit,
}

/// Messages waiting for room in the writer's queue; record batches beyond [`QUEUE_BATCHES`] are
/// dropped (counted), requests never.
struct Outbox {
    tx: Sender<Msg>,
    waiting: std::collections::VecDeque<Msg>,
}

impl Outbox {
    fn push(&mut self, m: Msg, shared: &Shared) {
        self.waiting.push_back(m);
        self.send(shared);
    }

    /// Hands over what fits; drops the oldest record batches when too many wait.
    fn send(&mut self, shared: &Shared) {
        while let Some(m) = self.waiting.pop_front() {
            match self.tx.try_send(m) {
                Ok(()) => {}
                Err(TrySendError::Full(m)) => {
                    self.waiting.push_front(m);
                    break;
                }
                Err(TrySendError::Disconnected(_)) => {}
            }
        }
        let batches = self
            .waiting
            .iter()
            .filter(|m| matches!(m, Msg::Records(_)))
            .count();
        let mut excess = batches.saturating_sub(QUEUE_BATCHES);
        self.waiting.retain(|m| match m {
            Msg::Records(b) if excess > 0 => {
                excess -= 1;
                shared
                    .dropped_queue
                    .fetch_add(b.len() as u64, Ordering::Relaxed);
                false
            }
            _ => true,
        });
    }

    fn push_records(&mut self, batch: &mut Vec<(u64, Data)>, shared: &Shared) {
        if !batch.is_empty() {
            let b = std::mem::replace(batch, Vec::with_capacity(1024));
            self.push(Msg::Records(b), shared);
        }
    }
}

/// What the writer thread shares with the main thread.
#[derive(Default)]
struct Shared {
    status: std::sync::Mutex<RecordStatus>,
    dropped_queue: AtomicU64,
}

fn drain<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    sub: &Subscriber<Ipc, T, ()>,
    out: &mut Vec<(u64, Data)>,
    f: impl Fn(T) -> (u64, Data),
) -> Result<()> {
    while let Some(s) = sub.receive().context("receiving")? {
        out.push(f(*s));
    }
    Ok(())
}

/// The effective config as recorded: without the team key's passphrase.
fn recorded_config(config: &Config) -> String {
    let mut c = config.clone();
    c.team_key.clear();
    c.to_toml_string()
}

pub fn run(config: &Config, signals: &Signals, log: &Log) -> Result<()> {
    let inst = config.instance.as_str();
    let node = ipc::create_node(inst, "record")?;
    let imu = ipc::subscriber(&node, inst, &ipc::IMU)?;
    let drive = ipc::subscriber(&node, inst, &ipc::DRIVE)?;
    let set_pose = ipc::subscriber(&node, inst, &ipc::SET_POSE)?;
    let vision = ipc::subscriber(&node, inst, &ipc::VISION)?;
    let detections = ipc::subscriber(&node, inst, &ipc::TAG_DETECTIONS)?;
    let poses = ipc::subscriber(&node, inst, &ipc::POSE)?;
    let health = ipc::subscriber(&node, inst, &ipc::HEALTH)?;
    let feed = ipc::subscriber(&node, inst, &ipc::FUSION_FEED)?;
    let truth = ipc::subscriber(&node, inst, &ipc::SIM_TRUTH)?;
    let control = ipc::subscriber(&node, inst, &ipc::RECORD_CONTROL)?;
    let status_pub = ipc::publisher(&node, inst, &ipc::RECORD_STATUS)?;

    let r = &config.record;
    let options = FileOptions {
        directory: r.directory.clone(),
        max_file_bytes: r.max_file_mb.saturating_mul(1 << 20),
        files_kept: r.files_kept,
        extra_header: format!("phil {} ({inst})", env!("CARGO_PKG_VERSION")),
        config_toml: recorded_config(config),
    };
    let flush = Duration::from_millis(r.flush_interval_ms);
    let shared = Arc::new(Shared::default());
    let (tx, rx) = crossbeam_channel::bounded::<Msg>(QUEUE_BATCHES);
    let writer = {
        let shared = shared.clone();
        let log = log.clone();
        thread::Builder::new()
            .name("record-writer".into())
            .spawn(move || write_loop(FileSink::new(options), rx, flush, &shared, &log))
            .context("cannot start the writer thread")?
    };
    let mut out = Outbox {
        tx,
        waiting: Default::default(),
    };
    if r.start_on_launch {
        out.push(Msg::Start("launch".into()), &shared);
    }
    log.say(format_args!(
        "ready: {} into {} (flush every {} ms, {} MB files, {} kept)",
        if r.start_on_launch {
            "recording"
        } else {
            "waiting for the robot to start a recording"
        },
        r.directory.display(),
        r.flush_interval_ms,
        r.max_file_mb,
        r.files_kept
    ));

    let mut next_status = Instant::now();
    let mut batch = Vec::with_capacity(1024);
    while !signals.terminate_requested() {
        while let Some(c) = control.receive().context("receiving record control")? {
            let c = *c;
            log.say(format_args!(
                "robot asks to {} recording{}",
                if c.start { "start" } else { "stop" },
                match c.label() {
                    "" => String::new(),
                    l => format!(" {l:?}"),
                }
            ));
            // The request itself goes into the file it starts (or the one it ends).
            if c.start {
                out.push_records(&mut batch, &shared);
                out.push(Msg::Start(c.label().to_string()), &shared);
                batch.push((c.stamp.t_us, Data::Control(c)));
            } else {
                batch.push((c.stamp.t_us, Data::Control(c)));
                out.push_records(&mut batch, &shared);
                out.push(Msg::Stop, &shared);
            }
        }
        drain(&feed, &mut batch, |f| (monotonic_us(), Data::Feed(f)))?;
        drain(&imu, &mut batch, |s| (s.stamp.t_us, Data::Imu(s)))?;
        drain(&drive, &mut batch, |s| (s.stamp.t_us, Data::Drive(s)))?;
        drain(&set_pose, &mut batch, |s| (s.stamp.t_us, Data::SetPose(s)))?;
        drain(&vision, &mut batch, |s| (s.stamp.t_us, Data::Vision(s)))?;
        drain(&detections, &mut batch, |s| {
            (s.stamp.t_us, Data::Detections(Box::new(s)))
        })?;
        drain(&poses, &mut batch, |s| (s.stamp.t_us, Data::Pose(s)))?;
        drain(&health, &mut batch, |s| (s.stamp.t_us, Data::Health(s)))?;
        drain(&truth, &mut batch, |s| (s.stamp.t_us, Data::Truth(s)))?;
        out.push_records(&mut batch, &shared);
        out.send(&shared);
        if Instant::now() >= next_status {
            next_status += STATUS_PERIOD;
            let mut s = *shared.status.lock().unwrap_or_else(|e| e.into_inner());
            s.records_dropped += shared.dropped_queue.load(Ordering::Relaxed);
            s.published_coproc_us = monotonic_us();
            let _ = status_pub.send_copy(s);
        }
        signals.wait(POLL);
    }
    out.push(Msg::Quit, &shared);
    // The writer is gone or takes the rest: hand it over in order (it is quitting anyway).
    for m in out.waiting.drain(..) {
        let _ = out.tx.send(m);
    }
    let _ = writer.join();
    let s = *shared.status.lock().unwrap_or_else(|e| e.into_inner());
    log.say(format_args!(
        "stopping: {} files, {} bytes written, {} write errors, {} records dropped",
        s.files_started,
        s.bytes_written,
        s.write_errors,
        s.records_dropped + shared.dropped_queue.load(Ordering::Relaxed)
    ));
    Ok(())
}

/// The writer thread: records into the sink, stored every `flush`.
fn write_loop(mut sink: FileSink, rx: Receiver<Msg>, flush: Duration, shared: &Shared, log: &Log) {
    let mut next_flush = Instant::now() + flush;
    let mut reported_errors = 0;
    let mut last_report: Option<Instant> = None;
    loop {
        let mut quit = false;
        match rx.recv_timeout(next_flush.saturating_duration_since(Instant::now())) {
            Ok(Msg::Records(batch)) => {
                for (t_us, d) in &batch {
                    sink.write(*t_us, d);
                }
            }
            Ok(Msg::Start(label)) => {
                sink.start(&label, monotonic_us());
                if let Some(p) = sink.current_path() {
                    log.say(format_args!("recording to {}", p.display()));
                }
            }
            Ok(Msg::Stop) => {
                if let Some(p) = sink.current_path() {
                    log.say(format_args!("recording stopped: {}", p.display()));
                }
                sink.stop(monotonic_us());
            }
            Ok(Msg::Quit) | Err(RecvTimeoutError::Disconnected) => quit = true,
            Err(RecvTimeoutError::Timeout) => {}
        }
        if quit {
            while let Ok(Msg::Records(batch)) = rx.try_recv() {
                for (t_us, d) in &batch {
                    sink.write(*t_us, d);
                }
            }
            sink.stop(monotonic_us());
        } else if Instant::now() >= next_flush {
            sink.flush();
            next_flush = Instant::now() + flush;
        } else {
            // The status is updated at each flush.
            continue;
        }
        let st = sink.stats();
        {
            let mut s = shared.status.lock().unwrap_or_else(|e| e.into_inner());
            *s = RecordStatus {
                published_coproc_us: 0,
                recording: sink.is_recording(),
                files_started: st.files_started,
                bytes_written: st.bytes_written,
                write_errors: st.write_errors,
                records_dropped: st.records_dropped,
                files_rotated_out: st.files_rotated_out,
            };
        }
        if let Some(e) = sink.take_error() {
            // A full disk fails every flush: the first error at once, then at most every 10 s.
            if st.write_errors > reported_errors
                && last_report.is_none_or(|t| t.elapsed() >= Duration::from_secs(10))
            {
                last_report = Some(Instant::now());
                log.say(format_args!(
                    "{e} ({} write errors, {} records dropped so far)",
                    st.write_errors, st.records_dropped
                ));
                reported_errors = st.write_errors;
            }
        }
        if quit {
            return;
        }
    }
}
