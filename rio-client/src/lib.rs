//! # phil-rio
//!
//! The roboRIO side of phil: feed each loop's sensor reads, get the fused pose back.
//!
//! ```no_run
//! use phil_rio::{Client, Config, DriveReading, ImuReading};
//! let client = Client::start(Config::for_team(1234)?)?;
//! // In the robot loop:
//! let imu = ImuReading { yaw_rad: Some(0.1), ..ImuReading::default() };
//! let drive = DriveReading::ChassisSpeeds { vx_mps: 1.0, vy_mps: 0.0, omega_rad_s: 0.0 };
//! client.feed(None, Some(&imu), Some(&drive));
//! if let Some(p) = client.latest_pose() {
//!     println!("{:?}, {} µs old", p.pose, p.age_us);
//! }
//! # Ok::<(), phil_rio::Error>(())
//! ```
//!
//! [`Client::feed`] converts the reads, pushes them on a bounded lock-free queue and wakes the
//! sender thread: no allocation, no lock, no socket call. Waking costs an atomic swap, plus one
//! futex wake when the sender was asleep, which is a few µs, against tens for a `sendto` on the
//! robot loop's thread. When the queue is full the oldest sample is dropped and counted.
//! A missing, rebooting or slow co-processor can never stall the robot loop. Two threads do
//! the rest:
//!
//! - the sender packs the queue into `Samples` datagrams, each starting with the current
//!   [`phil_wire::ClockReport`], and sends them with non-blocking `sendto`s (`MSG_DONTWAIT`).
//!   UDP to an absent host returns at once, and a full socket buffer is a counted send error,
//!   not a wait. It also sends the time-sync requests (every 10 ms until synced while the
//!   co-processor answers, otherwise every [`Config::sync_interval`], two at a time so one finds
//!   the co-processor awake). Until the clock is synced (at start, and after the co-processor
//!   restarts) samples wait in the queue: the gateway could not put them on its clock and would
//!   drop them, a `set_pose` among them. It sleeps whenever the queue is empty or the clock is
//!   not synced;
//! - the receiver stamps each datagram's arrival, feeds sync replies to [`clock_sync::ClockSync`],
//!   and publishes poses and health for [`Client::latest_pose`] and [`Client::status`].
//!
//! Any number of robot threads may feed at once; their samples share datagrams.
//!
//! All robot-clock times are [`monotonic_us`].
//!
//! Portability (the roboRIO's 32-bit ARM, aarch64 co-processors and the SystemCore): what was
//! checked on each target, and how to repeat it, is in `rio-client/PORTABILITY.md`.

#![warn(missing_docs)]

pub mod clock_sync;
mod config;
mod io;
mod reading;

use std::io::Read;
use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::thread::{JoinHandle, Thread};

use socket2::{Domain, Protocol, Socket, Type};

pub use config::{Config, Error, MAX_QUEUE_CAPACITY};
pub use phil_wire::{DriveReading, Pose2d, RejectCounters, ServiceHealth, VisionFix};
pub use reading::ImuReading;

use crate::clock_sync::OffsetEstimate;
use crate::io::{Receiver, Sender, Shared};
use crate::reading::Sample;
use phil_wire::{RecordControl, Stamp};

/// The robot clock: `CLOCK_MONOTONIC` in µs. It is what every robot-side timestamp in phil is
/// on, the same for every `Client` in the process, and never steps. One definition for the robot
/// and the co-processor: [`phil_wire::clock::monotonic_us`].
pub use phil_wire::clock::monotonic_us;

/// What became of a [`Client::feed`] or [`Client::set_pose`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FeedOutcome {
    /// On the queue; the sender thread sends it at once, or once the clock is synced.
    Queued,
    /// Queued, but the queue was full, so the oldest samples were dropped (and counted): the
    /// feeds outpace the sender thread, or the clock has been unsynced long enough to fill it.
    QueueFullDroppedOldest,
    /// At least one reading was refused (non-finite values, a timestamp not on the robot clock,
    /// nothing to feed); it is counted in
    /// [`Status::samples_rejected`] and never sent. Valid readings of the same call are still
    /// queued, so one bad sensor does not blind the other.
    Rejected(&'static str),
}

/// The newest fused pose, with its time moved onto the robot clock.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FusedPose {
    /// The fused field pose at `t_robot_us`.
    pub pose: Pose2d,
    /// Row-major 3×3 covariance of (x_m, y_m, yaw_rad).
    pub covariance: [f64; 9],
    /// The instant the pose describes, robot clock (converted from the co-processor clock with
    /// the clock estimate current when it arrived; never later than `received_robot_us`).
    pub t_robot_us: u64,
    /// `now − t_robot_us` when [`Client::latest_pose`] returned it.
    pub age_us: u64,
    /// Field-frame velocity along x, m/s.
    pub vx_mps: f64,
    /// Field-frame velocity along y, m/s.
    pub vy_mps: f64,
    /// Yaw rate, CCW positive, rad/s.
    pub omega_rad_s: f64,
    /// The fusion process's pose counter.
    pub seq: u32,
    /// [`phil_wire::pose_flags`].
    pub flags: u8,
    /// When the datagram arrived, robot clock.
    pub received_robot_us: u64,
    /// When the fusion process published the pose, converted to the robot clock: splits the
    /// end-to-end latency into "to fusion" and "back to the robot".
    pub published_robot_us: u64,
}

/// Health and counters. Every count is cumulative since [`Client::start`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Status {
    /// A pose or sync reply arrived within [`Config::pose_timeout`].
    pub connected: bool,
    /// Enough time-sync exchanges since the last reset; the gateway drops samples until then.
    pub clock_synced: bool,
    /// Current clock offset, `t_coproc = t_robot + offset_us` (0 before any exchange).
    pub offset_us: i64,
    /// About one standard deviation of `offset_us` (`u32::MAX` before any exchange).
    pub offset_uncertainty_us: u32,
    /// Co-processor clock rate relative to the robot clock, parts per million (0 until
    /// fitted).
    pub drift_ppm: f64,
    /// Best round trip among recent sync exchanges.
    pub rtt_us: Option<u32>,
    /// Samples accepted into the queue (exact once the sender has caught up).
    pub samples_queued: u64,
    /// Samples dropped because the queue was full.
    pub samples_dropped: u64,
    /// Samples refused: non-finite readings, or timestamps more than 1 s ahead of or 10 s behind
    /// the robot clock (which usually means the wrong clock), at `feed` (which says so) or, for
    /// one that aged in the queue, at send time.
    pub samples_rejected: u64,
    /// Datagrams sent (samples and sync requests).
    pub datagrams_sent: u64,
    /// Failed sends (network unreachable, cable out, socket buffer full). An absent co-processor
    /// is not a send error for UDP: watch `connected`.
    pub send_errors: u64,
    /// Poses taken as the newest (reordered and duplicate ones excluded).
    pub poses_received: u64,
    /// Gaps in `PoseEstimate::seq`: poses the co-processor published that never arrived.
    pub poses_lost: u64,
    /// Clock-sync resets (co-processor restarts, clock steps).
    pub clock_resets: u32,
    /// Received datagrams rejected, by reason (kinds a client never receives count as
    /// `UnknownKind`).
    pub rejected: RejectCounters,
    /// The newest health report from the co-processor.
    pub health: Option<ServiceHealth>,
}

/// Refusal reasons, as [`FeedOutcome::Rejected`] reports them.
const REJECT_IMU: &str = "IMU reading is not finite (NaN or infinity)";
const REJECT_DRIVE: &str = "drive reading is not finite or has more than MAX_MODULES modules";
const REJECT_POSE: &str = "pose is not finite (NaN or infinity)";
const REJECT_VISION: &str = "vision fix is not finite (NaN or infinity)";
const REJECT_VISION_CLOCK: &str = "vision fix must be stamped on the robot clock (Stamp::robot)";
const REJECT_EMPTY: &str = "nothing to feed: both imu and drive are None";
const REJECT_STAMP: &str =
    "timestamp more than 1 s ahead of or 10 s behind the robot clock (stamp with monotonic_us)";

/// A running phil client. `Send + Sync`: share it (e.g. in an `Arc`) between robot threads.
/// Dropping it stops the I/O threads.
pub struct Client {
    shared: Arc<Shared>,
    /// The sender thread, to wake when samples are queued and at shutdown.
    sender: Thread,
    threads: [Option<JoinHandle<()>>; 2],
    local_addr: SocketAddr,
    /// Another handle on the socket, to wake the receiver at shutdown without waiting for its
    /// receive timeout.
    wake_sock: UdpSocket,
    config: Config,
}

impl Client {
    /// Binds the socket, preallocates the queue and buffers, and starts the I/O threads.
    pub fn start(config: Config) -> Result<Client, Error> {
        config.validate()?;
        let sock = bind(config.bind)?;
        let local_addr = sock.local_addr()?;
        let recv_sock = sock.try_clone()?;
        let wake_sock = sock.try_clone()?;
        let shared = Arc::new(Shared::new(
            config.team,
            random_session_id(),
            config.queue_capacity,
            sock,
            config.coproc,
            config.team_key.clone(),
        ));

        let sender = Sender::new(Arc::clone(&shared), config.sync_interval);
        let send_thread = std::thread::Builder::new()
            .name("phil-rio-send".into())
            .spawn(move || sender.run())?;
        let receiver = Receiver::new(Arc::clone(&shared), recv_sock);
        let recv_thread = match std::thread::Builder::new()
            .name("phil-rio-recv".into())
            .spawn(move || receiver.run())
        {
            Ok(t) => t,
            Err(e) => {
                shared.stop.store(true, Ordering::Release);
                send_thread.thread().unpark();
                let _ = send_thread.join();
                return Err(e.into());
            }
        };
        Ok(Client {
            shared,
            sender: send_thread.thread().clone(),
            threads: [Some(send_thread), Some(recv_thread)],
            local_addr,
            wake_sock,
            config,
        })
    }

    /// The robot clock ([`monotonic_us`]).
    pub fn now_us(&self) -> u64 {
        monotonic_us()
    }

    /// Send this loop's reads. `t_us`: when they were measured, robot clock (`None`: now).
    /// Never blocks or allocates: the sender thread sends them (see the crate docs).
    pub fn feed(
        &self,
        t_us: Option<u64>,
        imu: Option<&ImuReading>,
        drive: Option<&DriveReading>,
    ) -> FeedOutcome {
        if imu.is_none() && drive.is_none() {
            return FeedOutcome::Rejected(REJECT_EMPTY);
        }
        let t_us = t_us.unwrap_or_else(monotonic_us);
        let mut tally = Tally::default();
        if let Some(r) = imu {
            tally.offer(&self.shared, Sample::Imu(r.to_sample(t_us)), REJECT_IMU);
        }
        if let Some(d) = drive {
            tally.offer(&self.shared, Sample::drive(t_us, d), REJECT_DRIVE);
        }
        self.finish(tally)
    }

    /// "The robot is here now" (WPILib `resetPosition`), at `t_us` on the robot clock
    /// (`None`: now). Queued in order with the samples.
    pub fn set_pose(&self, pose: Pose2d, t_us: Option<u64>) -> FeedOutcome {
        let t_us = t_us.unwrap_or_else(monotonic_us);
        let mut tally = Tally::default();
        tally.offer(&self.shared, Sample::set_pose(t_us, pose), REJECT_POSE);
        self.finish(tally)
    }

    /// An absolute pose fix from a camera the robot runs itself (WPILib
    /// `addVisionMeasurement`). `fix.stamp` is the exposure time and must be on the robot clock.
    pub fn feed_vision(&self, fix: &VisionFix) -> FeedOutcome {
        let mut tally = Tally::default();
        if fix.stamp.clock == phil_wire::Clock::Robot {
            tally.offer(&self.shared, Sample::Vision(*fix), REJECT_VISION);
        } else {
            tally.rejected = 1;
            tally.reject_reason = Some(REJECT_VISION_CLOCK);
        }
        self.finish(tally)
    }

    /// Asks the co-processor to start recording (its `[record]` must be enabled) into a new
    /// file named after `label` (cut to 32 bytes; e.g. `"auto"` at `autonomousInit`). Queued in
    /// order with the samples; never blocks, never allocates.
    pub fn start_recording(&self, label: &str) -> FeedOutcome {
        self.record_control(true, label)
    }

    /// Asks the co-processor to stop recording (the file is flushed and closed).
    pub fn stop_recording(&self) -> FeedOutcome {
        self.record_control(false, "")
    }

    fn record_control(&self, start: bool, label: &str) -> FeedOutcome {
        let c = RecordControl::new(Stamp::robot(monotonic_us()), start, label);
        let mut tally = Tally::default();
        tally.offer(&self.shared, Sample::RecordControl(c), REJECT_STAMP);
        self.finish(tally)
    }

    fn finish(&self, tally: Tally) -> FeedOutcome {
        let feed = &self.shared.feed;
        if tally.queued {
            // A swap if the sender is awake; a futex wake if it sleeps. Never waits.
            self.sender.unpark();
        }
        if tally.dropped > 0 {
            feed.dropped.fetch_add(tally.dropped, Ordering::Relaxed);
        }
        if tally.rejected > 0 {
            feed.rejected.fetch_add(tally.rejected, Ordering::Relaxed);
        }
        match tally.reject_reason {
            Some(reason) => FeedOutcome::Rejected(reason),
            None if tally.dropped > 0 => FeedOutcome::QueueFullDroppedOldest,
            None => FeedOutcome::Queued,
        }
    }

    /// The newest fused pose, if any arrived. Lock-free; never waits on the I/O threads.
    pub fn latest_pose(&self) -> Option<FusedPose> {
        self.shared.pose.load().map(|mut p| {
            p.age_us = monotonic_us().saturating_sub(p.t_robot_us);
            p
        })
    }

    /// Connection, clock sync and counters now. Reads atomics only; never waits on the I/O
    /// threads.
    pub fn status(&self) -> Status {
        let now = monotonic_us();
        let s = &*self.shared;
        let clock = s.clock.load();
        let last_contact = s.io.last_contact_us.load(Ordering::Acquire);
        let timeout_us = u64::try_from(self.config.pose_timeout.as_micros()).unwrap_or(u64::MAX);
        let report = clock.report(now);
        let dropped = s.feed.dropped.load(Ordering::Relaxed);
        Status {
            connected: last_contact != 0 && now.saturating_sub(last_contact) <= timeout_us,
            clock_synced: clock.synced,
            offset_us: report.offset_us,
            offset_uncertainty_us: report.uncertainty_us,
            drift_ppm: clock.estimate.map_or(0.0, |e| e.drift_ppm),
            rtt_us: clock
                .estimate
                .map(|e| e.best_rtt_us.round().min(u32::MAX as f64) as u32),
            samples_queued: s.io.popped.load(Ordering::Relaxed) + s.queue.len() as u64 + dropped,
            samples_dropped: dropped,
            samples_rejected: s.feed.rejected.load(Ordering::Relaxed)
                + s.io.samples_rejected.load(Ordering::Relaxed),
            datagrams_sent: s.io.datagrams_sent.load(Ordering::Relaxed),
            send_errors: s.io.send_errors.load(Ordering::Relaxed),
            poses_received: s.io.poses_received.load(Ordering::Relaxed),
            poses_lost: s.io.poses_lost.load(Ordering::Relaxed),
            clock_resets: clock.resets,
            rejected: s.io.rejects(),
            health: s.health.load(),
        }
    }

    /// The current clock estimate (robot = local, co-processor = remote), for tools that need
    /// more than [`Status`].
    pub fn clock_estimate(&self) -> Option<OffsetEstimate> {
        self.shared.clock.load().estimate
    }

    /// Robot time → co-processor time with the current estimate (`None` before any exchange).
    pub fn robot_to_coproc_us(&self, t_robot_us: u64) -> Option<u64> {
        self.clock_estimate()?.local_to_remote(t_robot_us)
    }

    /// Co-processor time → robot time with the current estimate (`None` before any exchange).
    pub fn coproc_to_robot_us(&self, t_coproc_us: u64) -> Option<u64> {
        self.clock_estimate()?.remote_to_local(t_coproc_us)
    }

    /// The address the socket is bound to (what the co-processor sees as the source).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// This client's random datagram session id.
    pub fn session_id(&self) -> u32 {
        self.shared.session_id
    }

    /// The configuration the client was started with.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Stops and joins the I/O threads (also done on drop): well under a millisecond normally,
    /// at most about the receive timeout (20 ms).
    pub fn close(self) {}

    fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        self.sender.unpark();
        // An empty datagram to ourselves ends the receiver's recv now; if it is lost, the
        // receive timeout still does.
        let mut me = self.local_addr;
        if me.ip().is_unspecified() {
            me.set_ip(match me {
                SocketAddr::V4(_) => std::net::Ipv4Addr::LOCALHOST.into(),
                SocketAddr::V6(_) => std::net::Ipv6Addr::LOCALHOST.into(),
            });
        }
        let _ = self.wake_sock.send_to(&[], me);
        for t in self.threads.iter_mut().filter_map(Option::take) {
            let _ = t.join();
        }
    }
}

impl Drop for Client {
    fn drop(&mut self) {
        self.shutdown();
    }
}

impl std::fmt::Debug for Client {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Client")
            .field("local_addr", &self.local_addr)
            .field("coproc", &self.config.coproc)
            .field("team", &self.config.team)
            .field("session_id", &self.shared.session_id)
            .finish()
    }
}

/// Counts of one feed call, published with one atomic add each.
#[derive(Default)]
struct Tally {
    queued: bool,
    dropped: u64,
    rejected: u64,
    reject_reason: Option<&'static str>,
}

impl Tally {
    fn offer(&mut self, shared: &Shared, sample: Sample, reason: &'static str) {
        if !sample.is_finite() {
            self.rejected += 1;
            self.reject_reason.get_or_insert(reason);
            return;
        }
        if !io::stamp_plausible(sample.t_robot_us(), monotonic_us()) {
            self.rejected += 1;
            self.reject_reason.get_or_insert(REJECT_STAMP);
            return;
        }
        self.queued = true;
        if shared.queue.force_push(sample).is_some() {
            self.dropped += 1;
        }
    }
}

fn bind(addr: SocketAddr) -> Result<UdpSocket, Error> {
    let context = |e: std::io::Error| {
        Error::Io(std::io::Error::new(
            e.kind(),
            format!("binding UDP socket to {addr}: {e}"),
        ))
    };
    let sock = Socket::new(Domain::for_address(addr), Type::DGRAM, Some(Protocol::UDP))
        .map_err(context)?;
    sock.bind(&addr.into()).map_err(context)?;
    // The receiver blocks with a timeout, to check for shutdown; sends use MSG_DONTWAIT.
    sock.set_read_timeout(Some(io::RECV_TIMEOUT))?;
    Ok(sock.into())
}

/// A random session id, so the gateway can tell a restarted client from a late datagram.
fn random_session_id() -> u32 {
    let mut b = [0u8; 4];
    let random = std::fs::File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut b));
    let id = match random {
        Ok(()) => u32::from_le_bytes(b),
        Err(_) => {
            // Fallback: mix the clock and the pid, good enough to differ between restarts.
            let t = monotonic_us()
                ^ std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_nanos() as u64);
            let x = (t ^ u64::from(std::process::id()) << 32).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            (x >> 32) as u32
        }
    };
    id.max(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_send_sync<T: Send + Sync>() {}

    #[test]
    fn client_is_send_and_sync() {
        assert_send_sync::<Client>();
    }

    #[test]
    fn monotonic_clock_moves_forward() {
        let a = monotonic_us();
        std::thread::sleep(std::time::Duration::from_millis(2));
        let b = monotonic_us();
        assert!(b >= a + 2_000 && b < a + 1_000_000, "{a} {b}");
    }

    #[test]
    fn session_ids_differ() {
        assert_ne!(random_session_id(), random_session_id());
    }
}
