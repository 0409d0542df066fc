//! Every message phil sends, over UDP (postcard-encoded) or iceoryx2 (zero-copy, `#[repr(C)]`).
//!
//! Conventions, everywhere:
//! - SI units, named in the field: `_m`, `_rad`, `_mps`, `_rad_s`, `_m_s2`, `_us` (microseconds).
//! - Field frame as in WPILib: blue-alliance origin, x along the field, y to the left, yaw
//!   counter-clockwise positive. Robot frame: x forward, y left, z up.
//! - Each sample carries the time it was *measured*, not sent, together with the [`Clock`] it is on.

use serde::{Deserialize, Serialize};

#[cfg(feature = "iceoryx2")]
use iceoryx2::prelude::ZeroCopySend;

/// Which clock a timestamp is on. Both are monotonic microsecond clocks.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub enum Clock {
    /// The robot process's monotonic clock (what `rio-client` calls "robot time").
    #[default]
    Robot,
    /// The co-processor's `CLOCK_MONOTONIC`.
    Coproc,
}

/// A time on a named clock.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub struct Stamp {
    /// Microseconds on `clock`.
    pub t_us: u64,
    /// The clock `t_us` is on.
    pub clock: Clock,
}

impl Stamp {
    /// `t_us` on the robot clock.
    pub const fn robot(t_us: u64) -> Self {
        Self {
            t_us,
            clock: Clock::Robot,
        }
    }

    /// `t_us` on the co-processor clock.
    pub const fn coproc(t_us: u64) -> Self {
        Self {
            t_us,
            clock: Clock::Coproc,
        }
    }
}

/// A planar pose in the field frame (WPILib `Pose2d`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub struct Pose2d {
    /// Field x, metres (along the field, away from the blue-alliance origin).
    pub x_m: f64,
    /// Field y, metres (to the left of +x).
    pub y_m: f64,
    /// Heading, counter-clockwise from the field's +x, radians.
    pub yaw_rad: f64,
}

impl Pose2d {
    /// A pose from its field coordinates (metres) and heading (radians).
    pub const fn new(x_m: f64, y_m: f64, yaw_rad: f64) -> Self {
        Self { x_m, y_m, yaw_rad }
    }

    /// True when x, y and yaw are all finite (no NaN or infinity).
    pub fn is_finite(&self) -> bool {
        self.x_m.is_finite() && self.y_m.is_finite() && self.yaw_rad.is_finite()
    }
}

/// Bits of [`ImuSample::valid`]: which readings the IMU actually provided.
pub mod imu_valid {
    /// [`super::ImuSample::yaw_rad`] is present.
    pub const YAW: u8 = 1 << 0;
    /// [`super::ImuSample::rate_rad_s`] is present.
    pub const RATE: u8 = 1 << 1;
    /// [`super::ImuSample::accel_m_s2`] is present.
    pub const ACCEL: u8 = 1 << 2;
    /// [`super::ImuSample::temperature_c`] is present.
    pub const TEMPERATURE: u8 = 1 << 3;
}

/// One IMU reading. Fields whose bit is not set in `valid` are ignored (and should be 0).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub struct ImuSample {
    /// When the reading was measured.
    pub stamp: Stamp,
    /// Which fields are present: see [`imu_valid`].
    pub valid: u8,
    /// Continuous (unwrapped) gyro yaw, CCW positive, as the IMU reports it: its zero is wherever
    /// the IMU was zeroed, not necessarily the field's.
    pub yaw_rad: f64,
    /// Angular rate about robot x, y, z (z = yaw rate, CCW positive).
    pub rate_rad_s: [f64; 3],
    /// Specific force along robot x, y, z, including gravity (a still, level robot reads +9.81 z).
    pub accel_m_s2: [f64; 3],
    /// IMU temperature, °C.
    pub temperature_c: f64,
}

impl ImuSample {
    /// True when `bit`, an [`imu_valid`] bit, is set in `valid`.
    pub fn has(&self, bit: u8) -> bool {
        self.valid & bit != 0
    }

    /// True when every reading the sample claims to have is a finite number.
    pub fn is_finite(&self) -> bool {
        (!self.has(imu_valid::YAW) || self.yaw_rad.is_finite())
            && (!self.has(imu_valid::RATE) || self.rate_rad_s.iter().all(|v| v.is_finite()))
            && (!self.has(imu_valid::ACCEL) || self.accel_m_s2.iter().all(|v| v.is_finite()))
            && (!self.has(imu_valid::TEMPERATURE) || self.temperature_c.is_finite())
    }
}

/// Most swerve / mecanum drivetrains have four modules.
pub const MAX_MODULES: usize = 4;

/// One swerve or mecanum module: distance driven (integrated, signed) and steering angle.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub struct ModuleState {
    /// Wheel distance driven since the encoder's zero, metres, signed (positive along
    /// `angle_rad`).
    pub distance_m: f64,
    /// Module angle, robot frame, CCW positive (mecanum: the roller's effective drive direction).
    pub angle_rad: f64,
    /// Wheel speed along `angle_rad`, m/s, signed.
    pub speed_mps: f64,
}

/// What the drivetrain measured, in whichever form the robot has.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub enum DriveReading {
    /// Differential ("tank") drive: integrated wheel distances and wheel velocities.
    Differential {
        /// Left wheels' distance driven since the encoder's zero, metres, forward positive.
        left_m: f64,
        /// Right wheels' distance driven since the encoder's zero, metres, forward positive.
        right_m: f64,
        /// Left wheels' speed, m/s, forward positive.
        left_mps: f64,
        /// Right wheels' speed, m/s, forward positive.
        right_mps: f64,
    },
    /// Swerve or mecanum module states; `count` of `modules` are used, in the order of the
    /// module positions in the co-processor's config.
    Modules {
        /// How many entries of `modules` are used (at most [`MAX_MODULES`]).
        count: u8,
        /// The module states; entries from `count` on are ignored.
        modules: [ModuleState; MAX_MODULES],
    },
    /// Robot-relative chassis speeds (WPILib `ChassisSpeeds`).
    ChassisSpeeds {
        /// Forward speed, robot frame, m/s.
        vx_mps: f64,
        /// Leftward speed, robot frame, m/s.
        vy_mps: f64,
        /// Yaw rate, CCW positive, rad/s.
        omega_rad_s: f64,
    },
}

impl Default for DriveReading {
    fn default() -> Self {
        DriveReading::ChassisSpeeds {
            vx_mps: 0.0,
            vy_mps: 0.0,
            omega_rad_s: 0.0,
        }
    }
}

/// One drivetrain reading.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub struct DriveSample {
    /// When the drivetrain was read.
    pub stamp: Stamp,
    /// What it read.
    pub reading: DriveReading,
}

impl DriveSample {
    /// True when every value in use is finite and a module reading has at most
    /// [`MAX_MODULES`] modules.
    pub fn is_finite(&self) -> bool {
        match self.reading {
            DriveReading::Differential {
                left_m,
                right_m,
                left_mps,
                right_mps,
            } => [left_m, right_m, left_mps, right_mps]
                .iter()
                .all(|v| v.is_finite()),
            DriveReading::Modules { count, modules } => {
                (count as usize) <= MAX_MODULES
                    && modules[..count as usize].iter().all(|m| {
                        m.distance_m.is_finite()
                            && m.angle_rad.is_finite()
                            && m.speed_mps.is_finite()
                    })
            }
            DriveReading::ChassisSpeeds {
                vx_mps,
                vy_mps,
                omega_rad_s,
            } => vx_mps.is_finite() && vy_mps.is_finite() && omega_rad_s.is_finite(),
        }
    }
}

/// "The robot is here now" (WPILib `resetPosition`): sets the fused pose at `stamp`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub struct SetPose {
    /// The instant the robot was at `pose`.
    pub stamp: Stamp,
    /// Where it was, field frame.
    pub pose: Pose2d,
}

/// An absolute pose fix of the robot, e.g. from a camera seeing field tags (WPILib
/// `addVisionMeasurement(pose, timestamp, stdDevs)`, with a full covariance).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub struct VisionFix {
    /// When the image was exposed (not when the fix was computed).
    pub stamp: Stamp,
    /// Which camera (config order); lets the filter gate and count per source.
    pub camera_id: u8,
    /// How many tags the solve used (1 = single-tag, which can be ambiguous).
    pub tags_used: u8,
    /// The robot's field pose.
    pub pose: Pose2d,
    /// Row-major 3×3 covariance of (x_m, y_m, yaw_rad).
    pub covariance: [f64; 9],
    /// Single-tag ambiguity ratio (best / second-best reprojection error; 0 when multi-tag).
    pub ambiguity: f64,
}

impl VisionFix {
    /// True when the pose, the covariance and the ambiguity are all finite.
    pub fn is_finite(&self) -> bool {
        self.pose.is_finite()
            && self.covariance.iter().all(|v| v.is_finite())
            && self.ambiguity.is_finite()
    }
}

/// The client's current estimate of its clock against the co-processor's, sent with each batch of
/// samples so the gateway can move sample times onto the co-processor clock:
/// `t_coproc_us = t_robot_us + offset_us`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub struct ClockReport {
    /// Co-processor clock minus robot clock, µs, at the time the report was made.
    pub offset_us: i64,
    /// About one standard deviation of `offset_us`, µs (`u32::MAX` with no estimate yet).
    pub uncertainty_us: u32,
    /// The co-processor session this estimate was made against (see [`TimeSyncReply`]).
    pub server_session: u32,
    /// The client has enough exchanges to trust `offset_us`; until then the gateway drops the
    /// samples the report comes with.
    pub synced: bool,
}

/// Time-sync request (Cristian / NTP style two-way exchange).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TimeSyncRequest {
    /// The requester's id for this exchange (the client counts +1 per request), echoed in the
    /// reply so the two can be matched.
    pub exchange: u32,
    /// Client send time, robot clock ("t1").
    pub t1_robot_us: u64,
}

/// Time-sync reply: the request's fields echoed, plus the server's receive and send times.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TimeSyncReply {
    /// [`TimeSyncRequest::exchange`], echoed.
    pub exchange: u32,
    /// [`TimeSyncRequest::t1_robot_us`], echoed (robot clock).
    pub t1_robot_us: u64,
    /// Server receive time, co-processor clock ("t2").
    pub t2_coproc_us: u64,
    /// Server send time, co-processor clock ("t3").
    pub t3_coproc_us: u64,
    /// Random id chosen when the server started: a new one means a restarted peer.
    pub server_session: u32,
}

/// Bits of [`PoseEstimate::flags`].
pub mod pose_flags {
    /// At least one absolute fix (camera) has been applied since start or the last reset.
    pub const ABSOLUTE: u8 = 1 << 0;
    /// The pose was explicitly set (SetPose) and has not moved since.
    pub const RESET: u8 = 1 << 1;
}

/// The fused pose.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub struct PoseEstimate {
    /// The instant the pose describes (the measurement time of the newest input it contains).
    pub stamp: Stamp,
    /// The fused field pose at `stamp`.
    pub pose: Pose2d,
    /// Row-major 3×3 covariance of (x_m, y_m, yaw_rad).
    pub covariance: [f64; 9],
    /// Field-frame velocity along x, m/s.
    pub vx_mps: f64,
    /// Field-frame velocity along y, m/s.
    pub vy_mps: f64,
    /// Yaw rate, CCW positive, rad/s.
    pub omega_rad_s: f64,
    /// When the fusion process published it, co-processor clock.
    pub published_coproc_us: u64,
    /// Counts poses since the fusion process started (gaps show drops).
    pub seq: u32,
    /// Which run of the fusion process made it: drawn at random (never 0) each time fusion
    /// starts. A restarted fusion counts `seq` from 0 again; a new epoch tells the client to
    /// take its poses at once rather than as stale reordered ones.
    pub fusion_epoch: u32,
    /// [`pose_flags`] bits.
    pub flags: u8,
}

/// Bits of [`ServiceHealth::flags`].
pub mod health_flags {
    /// The robot's newest [`super::ClockReport`] says it is synced, so the gateway takes its
    /// samples.
    pub const CLIENT_CLOCK_SYNCED: u8 = 1 << 0;
    /// The gateway holds the co-processor's CPUs out of deep idle while the robot streams.
    pub const CPUS_HELD_AWAKE: u8 = 1 << 1;
}

/// Health of the co-processor service as the gateway sees it.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub struct ServiceHealth {
    /// When the gateway made the report, co-processor clock.
    pub stamp: Stamp,
    /// Milliseconds since the service (its supervisor) started, across child restarts.
    pub uptime_ms: u64,
    /// Datagrams the gateway received, accepted or not.
    pub datagrams_in: u64,
    /// Samples (IMU, drive, SetPose, vision) in accepted datagrams, whatever became of them.
    pub samples_in: u64,
    /// Datagrams rejected, per [`crate::Reject`] reason (indexed by `Reject as usize`).
    pub rejected: [u32; crate::Reject::COUNT],
    /// Samples rejected for non-finite values.
    pub samples_rejected: u32,
    /// Samples dropped because the client's clock was not yet synced.
    pub samples_unsynced: u32,
    /// Child processes the supervisor has restarted since the service started.
    pub process_restarts: u32,
    /// [`health_flags`] bits.
    pub flags: u8,
    /// Fusion's newest totals (all zero until fusion has published them).
    pub fusion: FusionCounters,
    /// The record process's newest status (all zero when `[record]` is off).
    pub record: RecordStatus,
}

/// Fusion's running totals since it (re)started: what it did with every input, so nothing the
/// robot sends is dropped without a count. Fusion publishes them (iceoryx2) after every batch
/// with a camera fix and periodically while inputs arrive; publish puts the newest into every
/// [`ServiceHealth`], so robot code sees them in its client status.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub struct FusionCounters {
    /// When published, co-processor clock.
    pub published_coproc_us: u64,
    /// Drive samples fusion took off iceoryx2.
    pub drive_received: u64,
    /// Camera fixes fusion took off iceoryx2 (the camera process's and the robot's).
    pub vision_received: u64,
    /// Camera fixes the filter applied.
    pub vision_accepted: u64,
    /// Camera fixes gated out (inconsistent with the estimate or the other cameras).
    pub vision_rejected: u64,
    /// Camera fixes older than the filter's history.
    pub vision_too_old: u64,
    /// Camera fixes that cannot be used at all: non-finite, unknown camera, a covariance that is
    /// not positive definite, a pose on no field.
    pub vision_invalid: u64,
    /// Drive samples beyond the physical limits (speed, distance, a jump that came back).
    pub drive_rejected: u64,
    /// IMU samples beyond the physical limits (rate, acceleration, yaw).
    pub imu_rejected: u64,
    /// SetPoses with a pose that is not finite or on no field.
    pub set_pose_rejected: u64,
    /// Inputs stamped before ones already fused (late, reordered, duplicated, or on a clock
    /// that went backwards): fused at their stamp when within the history, else dropped.
    pub inputs_late: u64,
    /// Of those, dropped: older than the history, or exact duplicates.
    pub inputs_dropped_late: u64,
    /// New wheel baselines (new client session, encoder reset or wrap) and gyro re-zeros:
    /// events, not motion.
    pub rebaselines: u64,
    /// Times the estimate became unusable and the last good one was restored, inflated.
    pub recoveries: u64,
    /// 1 when this fusion run resumed from the previous run's last pose (a supervisor restart).
    pub resumed: u64,
}

impl FusionCounters {
    /// Inputs refused as impossible: implausible drive, IMU and SetPose readings, unusable
    /// camera fixes.
    pub fn inputs_rejected(&self) -> u64 {
        self.drive_rejected + self.imu_rejected + self.set_pose_rejected + self.vision_invalid
    }

    /// Camera fixes not applied: gated out or too old (unusable ones are in
    /// [`Self::inputs_rejected`]).
    pub fn vision_not_applied(&self) -> u64 {
        self.vision_rejected + self.vision_too_old
    }
}

/// Where the robot is, for the publish process (co-processor internal, iceoryx2 only).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub struct ClientEndpoint {
    /// The team number in the client's datagrams.
    pub team: u16,
    /// The client's datagram session id ([`crate::Header::session_id`]).
    pub session_id: u32,
    /// IPv4 in the first 4 bytes when `is_ipv6` is false.
    pub ip: [u8; 16],
    /// `ip` holds all 16 bytes of an IPv6 address.
    pub is_ipv6: bool,
    /// UDP source port.
    pub port: u16,
    /// When the gateway last received a datagram that names this client (the robot's samples; a
    /// time-sync request only while no client is known), co-processor clock.
    pub last_seen: Stamp,
}

impl ClientEndpoint {
    /// The endpoint of `addr` (an IPv4-mapped IPv6 address is stored as IPv4).
    pub fn new(team: u16, session_id: u32, addr: core::net::SocketAddr, last_seen: Stamp) -> Self {
        use core::net::IpAddr;
        let mut ip = [0u8; 16];
        let is_ipv6 = match addr.ip() {
            IpAddr::V4(v4) => {
                ip[..4].copy_from_slice(&v4.octets());
                false
            }
            IpAddr::V6(v6) => match v6.to_ipv4_mapped() {
                Some(v4) => {
                    ip[..4].copy_from_slice(&v4.octets());
                    false
                }
                None => {
                    ip = v6.octets();
                    true
                }
            },
        };
        Self {
            team,
            session_id,
            ip,
            is_ipv6,
            port: addr.port(),
            last_seen,
        }
    }

    /// The socket address it describes.
    pub fn socket_addr(&self) -> core::net::SocketAddr {
        use core::net::IpAddr;
        let ip = if self.is_ipv6 {
            IpAddr::from(self.ip)
        } else {
            IpAddr::from([self.ip[0], self.ip[1], self.ip[2], self.ip[3]])
        };
        core::net::SocketAddr::new(ip, self.port)
    }
}

/// Longest label a [`RecordControl`] carries, bytes of UTF-8.
pub const RECORD_LABEL_BYTES: usize = 32;

/// Robot → co-processor: start or stop the service's recording (its `record` process, when
/// `[record]` is enabled). Starting while recording starts a new file with the new label.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub struct RecordControl {
    /// When robot code asked (robot clock on the wire; the gateway moves it to the co-processor
    /// clock).
    pub stamp: Stamp,
    /// True: start (or restart with a new label); false: stop.
    pub start: bool,
    /// How many bytes of `label` are used.
    pub label_len: u8,
    /// A name for the recording (e.g. "auto-q12"), UTF-8; it goes into the file name, with
    /// anything but letters, digits, `-` and `_` replaced by `_`.
    pub label: [u8; RECORD_LABEL_BYTES],
}

impl RecordControl {
    /// A start (`start` true) or stop request with `label` cut to [`RECORD_LABEL_BYTES`] (at a
    /// character boundary).
    pub fn new(stamp: Stamp, start: bool, label: &str) -> Self {
        let mut n = label.len().min(RECORD_LABEL_BYTES);
        while !label.is_char_boundary(n) {
            n -= 1;
        }
        let mut bytes = [0u8; RECORD_LABEL_BYTES];
        bytes[..n].copy_from_slice(&label.as_bytes()[..n]);
        Self {
            stamp,
            start,
            label_len: n as u8,
            label: bytes,
        }
    }

    /// The label, or "" when it is not UTF-8.
    pub fn label(&self) -> &str {
        let n = (self.label_len as usize).min(RECORD_LABEL_BYTES);
        core::str::from_utf8(&self.label[..n]).unwrap_or("")
    }
}

/// What the `record` process is doing, for health and tools (co-processor internal).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub struct RecordStatus {
    /// When published, co-processor clock.
    pub published_coproc_us: u64,
    /// A recording file is open.
    pub recording: bool,
    /// Files started since the record process started.
    pub files_started: u32,
    /// Bytes written to disk since the record process started.
    pub bytes_written: u64,
    /// Writes or flushes that failed (disk full, I/O error); the records of a failed write are
    /// lost, the pose path never waits.
    pub write_errors: u64,
    /// Records not written because the writer fell behind or the disk failed.
    pub records_dropped: u64,
    /// Older files removed to keep the directory within `[record] files_kept`.
    pub files_rotated_out: u32,
}

/// One event of a fusion round, as fusion fed it (co-processor internal): what a recording
/// needs to replay the filter exactly as live. Per round: the new client sessions seen, then the
/// inputs taken into the batch, then [`FeedEvent::EndBatch`] when the batch was fed.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub enum FeedEvent {
    /// A fusion process started with a fresh estimator (its epoch is the feed's).
    #[default]
    Start,
    /// A restarted fusion resumed from this pose (`Estimator::on_resume`).
    Resume(PoseEstimate),
    /// A new robot client session (`Estimator::on_new_session`), applied before the round's batch.
    NewSession {
        /// The client's session id.
        session_id: u32,
    },
    /// An input taken into the round's batch.
    Imu(ImuSample),
    /// An input taken into the round's batch.
    SetPose(SetPose),
    /// An input taken into the round's batch.
    Vision(VisionFix),
    /// An input taken into the round's batch.
    Drive(DriveSample),
    /// The batch of the preceding inputs was fed (ordered by `phil_fusion::Feeder`).
    EndBatch {
        /// Inputs in the batch (a check for the reader).
        inputs: u32,
    },
}

/// One [`FeedEvent`] of a fusion run.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub struct FusionFeed {
    /// The fusion run ([`PoseEstimate::fusion_epoch`]).
    pub fusion_epoch: u32,
    /// Counts events since the fusion run started (gaps show events the recorder lost).
    pub seq: u64,
    /// What happened.
    pub event: FeedEvent,
}

/// One message inside a datagram. A datagram batches several of them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Message {
    /// Robot → co-processor, in [`Kind::Samples`].
    Imu(ImuSample),
    /// Robot → co-processor, in [`Kind::Samples`].
    Drive(DriveSample),
    /// Robot → co-processor, in [`Kind::Samples`].
    SetPose(SetPose),
    /// Robot → co-processor, in [`Kind::Samples`]: a fix from a camera the robot runs itself.
    Vision(VisionFix),
    /// Robot → co-processor, first in every [`Kind::Samples`] datagram.
    Clock(ClockReport),
    /// Robot → co-processor.
    TimeSyncRequest(TimeSyncRequest),
    /// Co-processor → robot.
    TimeSyncReply(TimeSyncReply),
    /// Co-processor → robot.
    Pose(PoseEstimate),
    /// Co-processor → robot.
    Health(ServiceHealth),
    /// Robot → co-processor, in [`Kind::Samples`]: start or stop recording.
    RecordControl(RecordControl),
}

impl Message {
    /// The datagram kind this message travels in.
    pub fn kind(&self) -> Kind {
        match self {
            Message::Imu(_)
            | Message::Drive(_)
            | Message::SetPose(_)
            | Message::Vision(_)
            | Message::Clock(_)
            | Message::RecordControl(_) => Kind::Samples,
            Message::TimeSyncRequest(_) => Kind::TimeSyncRequest,
            Message::TimeSyncReply(_) => Kind::TimeSyncReply,
            Message::Pose(_) => Kind::Pose,
            Message::Health(_) => Kind::Health,
        }
    }
}

/// What a datagram carries; written in its header so receivers can route before decoding.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// Robot → co-processor: sensor samples, pose resets and the clock report.
    Samples = 1,
    /// Robot (or `phil-latency`) → co-processor: [`TimeSyncRequest`]s, one per datagram from
    /// the client; each is answered with its own reply datagram.
    TimeSyncRequest = 2,
    /// Co-processor → robot: one [`TimeSyncReply`] per datagram.
    TimeSyncReply = 3,
    /// Co-processor → robot: fused poses.
    Pose = 4,
    /// Co-processor → robot: service health.
    Health = 5,
}

impl Kind {
    /// The kind whose header byte is `v` (the MAC bit already cleared), if any.
    pub fn from_u8(v: u8) -> Option<Kind> {
        Some(match v {
            1 => Kind::Samples,
            2 => Kind::TimeSyncRequest,
            3 => Kind::TimeSyncReply,
            4 => Kind::Pose,
            5 => Kind::Health,
            _ => return None,
        })
    }
}

/// Most tags one [`TagDetections`] message carries. An FRC camera rarely sees more than ~8 field
/// tags at once; extra accepted tags still feed the pose fix, they are only not listed.
pub const MAX_FRAME_TAGS: usize = 16;

/// One camera frame's accepted field-tag detections and the pose fix solved from them
/// (co-processor internal, iceoryx2 only). The fix alone also goes to fusion as a [`VisionFix`];
/// this message is the full record, for logging, tuning and tools. Arrays are parallel: entry `i`
/// of `ids`, `hamming`, `margin` and `corners_px` is one tag, for `i < count`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
pub struct TagDetections {
    /// Start of the frame's exposure (co-processor clock).
    pub stamp: Stamp,
    /// When the camera process published this message, co-processor clock:
    /// `published_coproc_us - stamp.t_us` is the exposure-to-fix latency.
    pub published_coproc_us: u64,
    /// Frames this camera has processed since its process started (gaps show dropped frames).
    pub frame_seq: u32,
    /// Which camera (config order), as in [`VisionFix::camera_id`].
    pub camera_id: u8,
    /// Valid entries in the arrays below.
    pub count: u8,
    /// Accepted tags beyond [`MAX_FRAME_TAGS`], not listed.
    pub overflow: u8,
    /// Detections the filters rejected in this frame (hamming, margin, unknown or duplicate ID).
    pub rejected: u8,
    /// Field tag IDs (AprilTag 36h11).
    pub ids: [u16; MAX_FRAME_TAGS],
    /// Bit errors the decoder corrected.
    pub hamming: [u8; MAX_FRAME_TAGS],
    /// AprilTag decision margin: higher is a more confident decode.
    pub margin: [f32; MAX_FRAME_TAGS],
    /// Tag corners in the raw (distorted) image, pixels, pixel centres at integer coordinates
    /// (OpenCV's convention), in the order bottom-left, bottom-right, top-right, top-left of the
    /// tag seen from its front (counter-clockwise on screen for an upright tag).
    pub corners_px: [[[f64; 2]; 4]; MAX_FRAME_TAGS],
    /// True when `fix` (and the camera pose below) hold a solved pose.
    pub has_fix: bool,
    /// The robot pose fix, exactly as published to fusion.
    pub fix: VisionFix,
    /// The camera's field position (its optical centre).
    pub camera_position_m: [f64; 3],
    /// The camera's field orientation as a unit quaternion (w, x, y, z), WPILib camera axes:
    /// x along the optical axis, y left, z up in the image.
    pub camera_quaternion: [f64; 4],
    /// RMS reprojection error of the solve over all corners used.
    pub reprojection_error_px: f64,
}
