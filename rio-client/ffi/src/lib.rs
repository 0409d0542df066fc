//! # phil-rio-ffi: phil's roboRIO library for C, C++, Java and Python
//!
//! `libphilrio.so` / `libphilrio.a` wrap [`phil_rio::Client`] behind a C ABI
//! (`include/phil_rio.h`, with the header-only C++ class in `include/phil_rio.hpp`), the JNI
//! exports of the Java class `org.philfrc.phil.Phil` (feature `jni`, on by default), and what the
//! ctypes binding `rio-client/python/phil_rio.py` loads.
//!
//! Rules every entry point keeps:
//! - nothing panics or unwinds across the boundary: each call runs under `catch_unwind` and a
//!   panic becomes [`PHIL_ERR_PANIC`];
//! - every failure is a negative code from the table below, with a message for
//!   `phil_last_error` (per thread); `PHIL_OK` is 0 and [`PHIL_QUEUE_FULL`] (1) is a warning;
//! - a handle has three states, new → started → closed. Calls before `start` return
//!   [`PHIL_ERR_NOT_STARTED`], a second `start` [`PHIL_ERR_ALREADY_STARTED`], calls after
//!   `close` [`PHIL_ERR_CLOSED`]; the handle's memory stays valid until `phil_client_free`;
//! - `feed` stays what the Rust `feed` is: no allocation, no syscall, no waiting (one uncontended
//!   read lock, and one short lock for the FPGA-clock variants).
//!
//! Timestamps: the `*_fpga` calls take and give WPILib's FPGA seconds (see [`fpga`]); the others
//! take and give the robot clock in µs ([`phil_rio::monotonic_us`]).

pub mod c_api;
pub mod fpga;
#[cfg(feature = "jni")]
mod jni_api;

use std::borrow::Cow;
use std::cell::RefCell;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::RwLock;
use std::time::Duration;

use phil_rio::{Client, Config, DriveReading, FeedOutcome, FusedPose, ImuReading, Pose2d};

use crate::fpga::{FpgaClock, fpga_s_to_us};

/// Bumped whenever a struct in `phil_rio.h` changes layout.
pub const ABI_VERSION: u32 = 2;

pub const PHIL_OK: i32 = 0;
/// Warning, not an error: queued, but the queue was full and the oldest samples were dropped.
pub const PHIL_QUEUE_FULL: i32 = 1;
pub const PHIL_ERR_NULL: i32 = -1;
pub const PHIL_ERR_BAD_TEAM: i32 = -2;
pub const PHIL_ERR_CONFIG: i32 = -3;
pub const PHIL_ERR_IO: i32 = -4;
pub const PHIL_ERR_ALREADY_STARTED: i32 = -5;
pub const PHIL_ERR_NOT_STARTED: i32 = -6;
pub const PHIL_ERR_CLOSED: i32 = -7;
pub const PHIL_ERR_REJECTED: i32 = -8;
pub const PHIL_ERR_NO_POSE: i32 = -9;
pub const PHIL_ERR_BAD_ARG: i32 = -10;
pub const PHIL_ERR_PANIC: i32 = -11;
pub const PHIL_ERR_ABI: i32 = -12;
/// Never returned by this library: the Java and Python wrappers and `phil_rio.hpp`'s runtime
/// loading (`PHIL_RIO_RUNTIME_LOAD`) return it when the library itself could not be loaded.
pub const PHIL_ERR_NO_LIBRARY: i32 = -13;

/// The name of a code, as the header spells it.
pub fn error_name(code: i32) -> &'static str {
    match code {
        PHIL_OK => "PHIL_OK",
        PHIL_QUEUE_FULL => "PHIL_QUEUE_FULL",
        PHIL_ERR_NULL => "PHIL_ERR_NULL",
        PHIL_ERR_BAD_TEAM => "PHIL_ERR_BAD_TEAM",
        PHIL_ERR_CONFIG => "PHIL_ERR_CONFIG",
        PHIL_ERR_IO => "PHIL_ERR_IO",
        PHIL_ERR_ALREADY_STARTED => "PHIL_ERR_ALREADY_STARTED",
        PHIL_ERR_NOT_STARTED => "PHIL_ERR_NOT_STARTED",
        PHIL_ERR_CLOSED => "PHIL_ERR_CLOSED",
        PHIL_ERR_REJECTED => "PHIL_ERR_REJECTED",
        PHIL_ERR_NO_POSE => "PHIL_ERR_NO_POSE",
        PHIL_ERR_BAD_ARG => "PHIL_ERR_BAD_ARG",
        PHIL_ERR_PANIC => "PHIL_ERR_PANIC",
        PHIL_ERR_ABI => "PHIL_ERR_ABI",
        PHIL_ERR_NO_LIBRARY => "PHIL_ERR_NO_LIBRARY",
        _ => "PHIL_ERR_UNKNOWN",
    }
}

/// A failed call: its code and what to tell the user.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FfiError {
    pub code: i32,
    pub message: Cow<'static, str>,
}

impl FfiError {
    pub fn new(code: i32, message: impl Into<Cow<'static, str>>) -> Self {
        Self {
            code,
            message: message.into(),
        }
    }
}

impl From<phil_rio::Error> for FfiError {
    fn from(e: phil_rio::Error) -> Self {
        let code = match e {
            phil_rio::Error::BadTeam(_) => PHIL_ERR_BAD_TEAM,
            phil_rio::Error::Config(_) => PHIL_ERR_CONFIG,
            phil_rio::Error::Io(_) => PHIL_ERR_IO,
        };
        FfiError::new(code, e.to_string())
    }
}

thread_local! {
    static LAST_ERROR: RefCell<Cow<'static, str>> = const { RefCell::new(Cow::Borrowed("")) };
}

/// Remembers `message` for [`last_error`] on this thread.
pub fn set_last_error(message: Cow<'static, str>) {
    let _ = LAST_ERROR.try_with(|e| {
        if let Ok(mut e) = e.try_borrow_mut() {
            *e = message;
        }
    });
}

/// The message of the last failed call on this thread ("" if none failed yet).
pub fn last_error() -> String {
    LAST_ERROR
        .try_with(|e| e.try_borrow().map(|e| e.to_string()).unwrap_or_default())
        .unwrap_or_default()
}

/// Runs `f` so that nothing unwinds out: an error is recorded for `phil_last_error` and
/// returned as its code, a panic becomes [`PHIL_ERR_PANIC`].
pub fn guard(f: impl FnOnce() -> Result<i32, FfiError>) -> i32 {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(code)) => code,
        Ok(Err(e)) => {
            set_last_error(e.message);
            e.code
        }
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            set_last_error(
                format!("phil: internal error (panic caught at the boundary): {what}").into(),
            );
            PHIL_ERR_PANIC
        }
    }
}

/// Builds a client config. `coproc`: `"HOST:PORT"` or `"HOST"` (port 5808); `None` for the
/// team's `10.TE.AM.11:5808`. `bind`: `None` for any local address of `coproc`'s family. Zero
/// for any of the numbers keeps the default.
pub fn build_config(
    team: u32,
    coproc: Option<&str>,
    bind: Option<&str>,
    queue_capacity: u32,
    sync_interval_ms: u32,
    pose_timeout_ms: u32,
    team_key: Option<&str>,
) -> Result<Config, FfiError> {
    let mut config = Config::for_team(team)?;
    if let Some(key) = team_key.filter(|k| !k.is_empty()) {
        // The co-processor's config refuses a shorter `team_key`: say so here too.
        if key.chars().count() < phil_wire::TeamKey::MIN_PASSPHRASE_CHARS {
            return Err(FfiError::new(
                crate::PHIL_ERR_CONFIG,
                "phil: team_key must be at least 8 characters (the co-processor's team_key)",
            ));
        }
        config = config.with_team_key(key);
    }
    if let Some(addr) = coproc {
        config.coproc = parse_addr(addr, phil_wire::frc::DEFAULT_PORT, "coproc")?;
        if config.coproc.is_ipv6() {
            config.bind = SocketAddr::new(IpAddr::V6(Ipv6Addr::UNSPECIFIED), 0);
        } else {
            config.bind = SocketAddr::new(IpAddr::V4(Ipv4Addr::UNSPECIFIED), 0);
        }
    }
    if let Some(addr) = bind {
        config.bind = parse_addr(addr, 0, "bind")?;
    }
    if queue_capacity != 0 {
        config.queue_capacity = queue_capacity as usize;
    }
    if sync_interval_ms != 0 {
        config.sync_interval = Duration::from_millis(u64::from(sync_interval_ms));
    }
    if pose_timeout_ms != 0 {
        config.pose_timeout = Duration::from_millis(u64::from(pose_timeout_ms));
    }
    config.validate()?;
    Ok(config)
}

fn parse_addr(s: &str, default_port: u16, what: &str) -> Result<SocketAddr, FfiError> {
    let s = s.trim();
    if let Ok(a) = s.parse::<SocketAddr>() {
        return Ok(a);
    }
    if let Ok(ip) = s
        .trim_start_matches('[')
        .trim_end_matches(']')
        .parse::<IpAddr>()
    {
        return Ok(SocketAddr::new(ip, default_port));
    }
    Err(FfiError::new(
        PHIL_ERR_CONFIG,
        format!(
            "phil: invalid config: {what} address {s:?} is not an IP address with an optional \
             port (e.g. \"10.12.34.11:5808\" or \"127.0.0.1\")"
        ),
    ))
}

enum State {
    New,
    Running(Box<Client>),
    Closed,
}

/// What a C `phil_client*` or a Java `Phil` points at.
pub struct Handle {
    state: RwLock<State>,
    fpga: FpgaClock,
}

impl Default for Handle {
    fn default() -> Self {
        Self::new()
    }
}

/// A pose read back, with what every binding shows.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseOut {
    pub fused: FusedPose,
    /// `fused.t_robot_us` on the FPGA clock (NaN before any FPGA-stamped call).
    pub timestamp_fpga_s: f64,
    /// Square roots of the covariance's diagonal: x, y (m), yaw (rad).
    pub std_devs: [f64; 3],
}

impl Handle {
    pub fn new() -> Self {
        Self {
            state: RwLock::new(State::New),
            fpga: FpgaClock::new(),
        }
    }

    pub fn start(&self, config: Config) -> Result<i32, FfiError> {
        let mut state = self.state.write().unwrap_or_else(|e| e.into_inner());
        match *state {
            State::New => {
                *state = State::Running(Box::new(Client::start(config)?));
                Ok(PHIL_OK)
            }
            State::Running(_) => Err(FfiError::new(
                PHIL_ERR_ALREADY_STARTED,
                "phil: start called on a client that is already running (start once, in robotInit)",
            )),
            State::Closed => Err(closed()),
        }
    }

    /// Stops the client's threads. Closing a closed (or never started) client is fine.
    pub fn close(&self) -> Result<i32, FfiError> {
        let mut state = self.state.write().unwrap_or_else(|e| e.into_inner());
        let old = std::mem::replace(&mut *state, State::Closed);
        drop(state);
        // Dropping the client stops and joins its threads (outside the lock).
        drop(old);
        Ok(PHIL_OK)
    }

    pub fn with_client<R>(
        &self,
        f: impl FnOnce(&Client) -> Result<R, FfiError>,
    ) -> Result<R, FfiError> {
        let state = self.state.read().unwrap_or_else(|e| e.into_inner());
        match &*state {
            State::Running(c) => f(c),
            State::New => Err(FfiError::new(
                PHIL_ERR_NOT_STARTED,
                "phil: client not started (call start first)",
            )),
            State::Closed => Err(closed()),
        }
    }

    /// Feed with a robot-clock time (`None`: now).
    pub fn feed(
        &self,
        t_us: Option<u64>,
        imu: Option<&ImuReading>,
        drive: Option<&DriveReading>,
    ) -> Result<i32, FfiError> {
        self.with_client(|c| outcome(c.feed(t_us, imu, drive)))
    }

    /// FPGA seconds → robot µs, learning the offset from this call.
    pub fn fpga_to_robot_us(&self, fpga_s: f64) -> Result<u64, FfiError> {
        let Some(fpga_us) = fpga_s_to_us(fpga_s) else {
            return Err(FfiError::new(
                PHIL_ERR_BAD_ARG,
                "phil: FPGA timestamp must be finite seconds ≥ 0 (Timer.getFPGATimestamp())",
            ));
        };
        let d = self.fpga.observe(fpga_us, phil_rio::monotonic_us()).map_err(|w| {
            FfiError::new(
                PHIL_ERR_REJECTED,
                format!(
                    "phil: FPGA timestamp {fpga_s:.6} s is {:.3} s {} what the FPGA clock reads                      now; not fed (counted; pass Timer.getFPGATimestamp() read just before the call)",
                    (w.ahead_us.abs() as f64) / 1e6,
                    if w.ahead_us > 0 { "ahead of" } else { "behind" }
                ),
            )
        })?;
        Ok(u64::try_from(fpga_us + d).unwrap_or(0))
    }

    pub fn feed_fpga(
        &self,
        fpga_s: f64,
        imu: Option<&ImuReading>,
        drive: Option<&DriveReading>,
    ) -> Result<i32, FfiError> {
        self.with_client(|c| {
            let t = self.fpga_to_robot_us(fpga_s)?;
            outcome(c.feed(Some(t), imu, drive))
        })
    }

    pub fn set_pose(&self, t_us: Option<u64>, pose: Pose2d) -> Result<i32, FfiError> {
        self.with_client(|c| outcome(c.set_pose(pose, t_us)))
    }

    pub fn set_pose_fpga(&self, fpga_s: f64, pose: Pose2d) -> Result<i32, FfiError> {
        self.with_client(|c| {
            let t = self.fpga_to_robot_us(fpga_s)?;
            outcome(c.set_pose(pose, Some(t)))
        })
    }

    /// Asks the co-processor to start (`Some(label)`) or stop (`None`) recording.
    pub fn record(&self, label: Option<&str>) -> Result<i32, FfiError> {
        self.with_client(|c| {
            outcome(match label {
                Some(l) => c.start_recording(l),
                None => c.stop_recording(),
            })
        })
    }

    pub fn latest_pose(&self) -> Result<PoseOut, FfiError> {
        self.with_client(|c| {
            let fused = c.latest_pose().ok_or_else(|| {
                FfiError::new(
                    PHIL_ERR_NO_POSE,
                    "phil: no pose yet (co-processor not reached, or nothing fed since start)",
                )
            })?;
            let cov = fused.covariance;
            Ok(PoseOut {
                fused,
                timestamp_fpga_s: self.fpga.robot_us_to_fpga_s(fused.t_robot_us),
                std_devs: [cov[0], cov[4], cov[8]].map(|v| v.max(0.0).sqrt()),
            })
        })
    }

    /// The FPGA clock offset tracker (for tests and diagnostics).
    pub fn fpga_clock(&self) -> &FpgaClock {
        &self.fpga
    }
}

fn closed() -> FfiError {
    FfiError::new(
        PHIL_ERR_CLOSED,
        "phil: client is closed (create a new one to start again)",
    )
}

fn outcome(o: FeedOutcome) -> Result<i32, FfiError> {
    match o {
        FeedOutcome::Queued => Ok(PHIL_OK),
        FeedOutcome::QueueFullDroppedOldest => Ok(PHIL_QUEUE_FULL),
        FeedOutcome::Rejected(reason) => Err(FfiError::new(PHIL_ERR_REJECTED, reason)),
    }
}

/// An IMU reading from the bindings' flat form: NaN means "not provided".
pub fn imu_from_yaw_rate(yaw_rad: f64, yaw_rate_rad_s: f64) -> Option<ImuReading> {
    imu_from_parts(yaw_rad, yaw_rate_rad_s, [f64::NAN; 3])
}

/// As [`imu_from_yaw_rate`], plus the accelerometer (robot x, y, z, m/s², gravity included);
/// any NaN axis: no accelerometer reading. `None` if nothing is provided.
pub fn imu_from_parts(
    yaw_rad: f64,
    yaw_rate_rad_s: f64,
    accel_m_s2: [f64; 3],
) -> Option<ImuReading> {
    let yaw = (!yaw_rad.is_nan()).then_some(yaw_rad);
    let rate = (!yaw_rate_rad_s.is_nan()).then_some([0.0, 0.0, yaw_rate_rad_s]);
    let accel = (!accel_m_s2.iter().any(|a| a.is_nan())).then_some(accel_m_s2);
    (yaw.is_some() || rate.is_some() || accel.is_some()).then_some(ImuReading {
        yaw_rad: yaw,
        rate_rad_s: rate,
        accel_m_s2: accel,
        ..ImuReading::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_defaults_and_addresses() {
        let c = build_config(1234, None, None, 0, 0, 0, None).unwrap();
        assert_eq!(c.coproc, "10.12.34.11:5808".parse().unwrap());
        let c = build_config(1, Some("127.0.0.1"), None, 8, 20, 100, None).unwrap();
        assert_eq!(c.coproc, "127.0.0.1:5808".parse().unwrap());
        assert_eq!(c.queue_capacity, 8);
        let c = build_config(1, Some("[::1]:6000"), None, 0, 0, 0, None).unwrap();
        assert!(c.bind.is_ipv6());
        let e = build_config(0, None, None, 0, 0, 0, None).unwrap_err();
        assert_eq!(e.code, PHIL_ERR_BAD_TEAM);
        assert!(e.message.contains("1..=25599"), "{}", e.message);
        let e = build_config(1, Some("roborio"), None, 0, 0, 0, None).unwrap_err();
        assert_eq!(e.code, PHIL_ERR_CONFIG);
        let e = build_config(1, None, None, 1 << 20, 0, 0, None).unwrap_err();
        assert_eq!(e.code, PHIL_ERR_CONFIG);
    }

    #[test]
    fn lifecycle_errors() {
        let h = Handle::new();
        assert_eq!(
            h.feed(None, None, None).unwrap_err().code,
            PHIL_ERR_NOT_STARTED
        );
        let cfg = build_config(
            9999,
            Some("127.0.0.1:9"),
            Some("127.0.0.1:0"),
            0,
            0,
            0,
            None,
        )
        .unwrap();
        assert_eq!(h.start(cfg.clone()), Ok(PHIL_OK));
        assert_eq!(
            h.start(cfg.clone()).unwrap_err().code,
            PHIL_ERR_ALREADY_STARTED
        );
        let drive = DriveReading::default();
        assert_eq!(h.feed(None, None, Some(&drive)), Ok(PHIL_OK));
        assert_eq!(
            h.feed(None, None, None).unwrap_err().code,
            PHIL_ERR_REJECTED
        );
        assert_eq!(h.latest_pose().unwrap_err().code, PHIL_ERR_NO_POSE);
        assert_eq!(
            h.feed_fpga(f64::NAN, None, Some(&drive)).unwrap_err().code,
            PHIL_ERR_BAD_ARG
        );
        assert_eq!(h.close(), Ok(PHIL_OK));
        assert_eq!(h.close(), Ok(PHIL_OK));
        assert_eq!(
            h.feed(None, None, Some(&drive)).unwrap_err().code,
            PHIL_ERR_CLOSED
        );
        assert_eq!(h.start(cfg).unwrap_err().code, PHIL_ERR_CLOSED);
    }

    #[test]
    fn panics_become_codes() {
        let code = guard(|| panic!("boom"));
        assert_eq!(code, PHIL_ERR_PANIC);
        assert!(last_error().contains("boom"));
    }
}
