//! The C ABI, as declared in `include/phil_rio.h`. Every struct here is `#[repr(C)]` and laid
//! out field for field as in the header; `phil_abi_check` lets a program confirm it was compiled
//! against the same layout.

use std::ffi::{CStr, c_char};
use std::ptr;

use phil_rio::{DriveReading, ImuReading, Pose2d, VisionFix};
use phil_wire::{MAX_MODULES, ModuleState, Stamp};

use crate::*;

pub const PHIL_IMU_YAW: u32 = 1 << 0;
pub const PHIL_IMU_RATE: u32 = 1 << 1;
pub const PHIL_IMU_ACCEL: u32 = 1 << 2;
pub const PHIL_IMU_TEMPERATURE: u32 = 1 << 3;

pub const PHIL_DRIVE_DIFFERENTIAL: u32 = 1;
pub const PHIL_DRIVE_MODULES: u32 = 2;
pub const PHIL_DRIVE_CHASSIS_SPEEDS: u32 = 3;

/// `phil_client` in C: opaque.
pub type PhilClient = Handle;

#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct PhilConfig {
    pub team: u32,
    pub queue_capacity: u32,
    pub sync_interval_ms: u32,
    pub pose_timeout_ms: u32,
    pub coproc_addr: *const c_char,
    pub bind_addr: *const c_char,
    /// The team key's passphrase (the co-processor's `team_key`); null = none.
    pub team_key: *const c_char,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct PhilImu {
    pub valid: u32,
    pub yaw_rad: f64,
    pub rate_rad_s: [f64; 3],
    pub accel_m_s2: [f64; 3],
    pub temperature_c: f64,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct PhilModule {
    pub distance_m: f64,
    pub angle_rad: f64,
    pub speed_mps: f64,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct PhilDrive {
    pub kind: u32,
    pub module_count: u32,
    pub left_m: f64,
    pub right_m: f64,
    pub left_mps: f64,
    pub right_mps: f64,
    pub vx_mps: f64,
    pub vy_mps: f64,
    pub omega_rad_s: f64,
    pub modules: [PhilModule; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct PhilPose {
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
    pub covariance: [f64; 9],
    pub std_x_m: f64,
    pub std_y_m: f64,
    pub std_yaw_rad: f64,
    pub vx_mps: f64,
    pub vy_mps: f64,
    pub omega_rad_s: f64,
    pub timestamp_fpga_s: f64,
    pub t_robot_us: u64,
    pub age_us: u64,
    pub received_robot_us: u64,
    pub published_robot_us: u64,
    pub seq: u32,
    pub flags: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct PhilClientStatus {
    pub connected: i32,
    pub clock_synced: i32,
    pub offset_us: i64,
    pub offset_uncertainty_us: u32,
    pub rtt_us: u32,
    pub drift_ppm: f64,
    pub samples_queued: u64,
    pub samples_dropped: u64,
    pub samples_rejected: u64,
    pub datagrams_sent: u64,
    pub send_errors: u64,
    pub poses_received: u64,
    pub poses_lost: u64,
    pub clock_resets: u32,
    pub datagrams_rejected: u32,
    /// FPGA timestamps refused as wild (`phil_feed_fpga` and friends).
    pub fpga_stamps_rejected: u64,
    /// Fusion's counters from the newest health report (0 before one): see
    /// `phil_wire::FusionCounters`.
    pub fusion_inputs_rejected: u64,
    pub fusion_inputs_late: u64,
    pub fusion_vision_accepted: u64,
    pub fusion_vision_rejected: u64,
    pub fusion_rebaselines: u64,
    pub fusion_recoveries: u64,
    pub fusion_resumed: u32,
    pub _reserved: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct PhilVision {
    pub t_us: u64,
    pub camera_id: u32,
    pub tags_used: u32,
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
    pub covariance: [f64; 9],
    pub ambiguity: f64,
}

fn with_handle(c: *const PhilClient, f: impl FnOnce(&Handle) -> Result<i32, FfiError>) -> i32 {
    guard(|| {
        // SAFETY: a non-null pointer must come from `phil_client_new` and not be freed yet (the
        // header's contract); null is refused here.
        let h = unsafe { c.as_ref() }.ok_or_else(null_handle)?;
        f(h)
    })
}

fn null_handle() -> FfiError {
    FfiError::new(
        PHIL_ERR_NULL,
        "phil: client handle is NULL (phil_client_new returned NULL, or it was never created)",
    )
}

fn null_arg(what: &'static str) -> FfiError {
    FfiError::new(PHIL_ERR_NULL, what)
}

fn c_str(p: *const c_char, what: &'static str) -> Result<Option<&'static str>, FfiError> {
    if p.is_null() {
        return Ok(None);
    }
    // SAFETY: non-null strings must be NUL-terminated (header contract); only read here.
    let s = unsafe { CStr::from_ptr(p) };
    s.to_str()
        .map(Some)
        .map_err(|_| FfiError::new(PHIL_ERR_CONFIG, what))
}

fn imu_reading(i: &PhilImu) -> Result<ImuReading, FfiError> {
    if i.valid & !(PHIL_IMU_YAW | PHIL_IMU_RATE | PHIL_IMU_ACCEL | PHIL_IMU_TEMPERATURE) != 0 {
        return Err(FfiError::new(
            PHIL_ERR_BAD_ARG,
            "phil: phil_imu.valid has bits other than PHIL_IMU_YAW|RATE|ACCEL|TEMPERATURE",
        ));
    }
    let has = |bit| i.valid & bit != 0;
    Ok(ImuReading {
        yaw_rad: has(PHIL_IMU_YAW).then_some(i.yaw_rad),
        rate_rad_s: has(PHIL_IMU_RATE).then_some(i.rate_rad_s),
        accel_m_s2: has(PHIL_IMU_ACCEL).then_some(i.accel_m_s2),
        temperature_c: has(PHIL_IMU_TEMPERATURE).then_some(i.temperature_c),
    })
}

fn drive_reading(d: &PhilDrive) -> Result<DriveReading, FfiError> {
    match d.kind {
        PHIL_DRIVE_DIFFERENTIAL => Ok(DriveReading::Differential {
            left_m: d.left_m,
            right_m: d.right_m,
            left_mps: d.left_mps,
            right_mps: d.right_mps,
        }),
        PHIL_DRIVE_CHASSIS_SPEEDS => Ok(DriveReading::ChassisSpeeds {
            vx_mps: d.vx_mps,
            vy_mps: d.vy_mps,
            omega_rad_s: d.omega_rad_s,
        }),
        PHIL_DRIVE_MODULES => {
            let n = d.module_count as usize;
            if n == 0 || n > MAX_MODULES {
                return Err(FfiError::new(
                    PHIL_ERR_BAD_ARG,
                    "phil: phil_drive.module_count must be 1..=PHIL_MAX_MODULES (4)",
                ));
            }
            let mut modules = [ModuleState::default(); MAX_MODULES];
            for (m, src) in modules.iter_mut().zip(&d.modules).take(n) {
                *m = ModuleState {
                    distance_m: src.distance_m,
                    angle_rad: src.angle_rad,
                    speed_mps: src.speed_mps,
                };
            }
            Ok(DriveReading::Modules {
                count: n as u8,
                modules,
            })
        }
        _ => Err(FfiError::new(
            PHIL_ERR_BAD_ARG,
            "phil: phil_drive.kind must be PHIL_DRIVE_DIFFERENTIAL, _MODULES or _CHASSIS_SPEEDS",
        )),
    }
}

/// SAFETY (callers): `p` is null or points at a valid `T`.
unsafe fn opt_ref<'a, T>(p: *const T) -> Option<&'a T> {
    // SAFETY: per the function's contract.
    unsafe { p.as_ref() }
}

fn readings(
    imu: *const PhilImu,
    drive: *const PhilDrive,
) -> Result<(Option<ImuReading>, Option<DriveReading>), FfiError> {
    // SAFETY: the header says both are NULL or valid structs.
    let imu = unsafe { opt_ref(imu) }.map(imu_reading).transpose()?;
    // SAFETY: as above.
    let drive = unsafe { opt_ref(drive) }.map(drive_reading).transpose()?;
    Ok((imu, drive))
}

#[unsafe(no_mangle)]
pub extern "C" fn phil_abi_version() -> u32 {
    ABI_VERSION
}

#[unsafe(no_mangle)]
pub extern "C" fn phil_abi_check(
    version: u32,
    config_size: usize,
    imu_size: usize,
    drive_size: usize,
    pose_size: usize,
    status_size: usize,
    vision_size: usize,
) -> i32 {
    guard(|| {
        let ours = [
            size_of::<PhilConfig>(),
            size_of::<PhilImu>(),
            size_of::<PhilDrive>(),
            size_of::<PhilPose>(),
            size_of::<PhilClientStatus>(),
            size_of::<PhilVision>(),
        ];
        let theirs = [
            config_size,
            imu_size,
            drive_size,
            pose_size,
            status_size,
            vision_size,
        ];
        if version != ABI_VERSION || ours != theirs {
            return Err(FfiError::new(
                PHIL_ERR_ABI,
                format!(
                    "phil: header/library mismatch: header ABI {version} sizes {theirs:?}, \
                     library ABI {ABI_VERSION} sizes {ours:?}; use the phil_rio.h that came with \
                     this libphilrio"
                ),
            ));
        }
        Ok(PHIL_OK)
    })
}

#[unsafe(no_mangle)]
pub extern "C" fn phil_now_us() -> u64 {
    phil_rio::monotonic_us()
}

#[unsafe(no_mangle)]
pub extern "C" fn phil_client_new() -> *mut PhilClient {
    std::panic::catch_unwind(|| Box::into_raw(Box::new(Handle::new()))).unwrap_or(ptr::null_mut())
}

/// # Safety
/// `c` is null or from `phil_client_new`, not freed before, and no other thread uses it.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn phil_client_free(c: *mut PhilClient) {
    if c.is_null() {
        return;
    }
    let _ = std::panic::catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: per the function's contract, we own the box now.
        drop(unsafe { Box::from_raw(c) });
    }));
}

/// # Safety
/// `cfg` is null or a valid `phil_config`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn phil_config_init(cfg: *mut PhilConfig, team: u32) -> i32 {
    guard(|| {
        // SAFETY: null or valid, per the contract.
        let cfg = unsafe { cfg.as_mut() }.ok_or_else(|| null_arg("phil: cfg is NULL"))?;
        *cfg = PhilConfig {
            team,
            queue_capacity: 0,
            sync_interval_ms: 0,
            pose_timeout_ms: 0,
            coproc_addr: ptr::null(),
            bind_addr: ptr::null(),
            team_key: ptr::null(),
        };
        Ok(PHIL_OK)
    })
}

/// # Safety
/// `c` null or live; `cfg` null or a valid `phil_config` whose strings are null or
/// NUL-terminated.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn phil_start(c: *mut PhilClient, cfg: *const PhilConfig) -> i32 {
    with_handle(c, |h| {
        // SAFETY: null or valid, per the contract.
        let cfg = unsafe { cfg.as_ref() }.ok_or_else(|| null_arg("phil: cfg is NULL"))?;
        let coproc = c_str(cfg.coproc_addr, "phil: coproc_addr is not UTF-8")?;
        let bind = c_str(cfg.bind_addr, "phil: bind_addr is not UTF-8")?;
        let team_key = c_str(cfg.team_key, "phil: team_key is not UTF-8")?;
        let config = build_config(
            cfg.team,
            coproc,
            bind,
            cfg.queue_capacity,
            cfg.sync_interval_ms,
            cfg.pose_timeout_ms,
            team_key,
        )?;
        h.start(config)
    })
}

/// # Safety
/// `c` null or live; `imu`, `drive` null or valid.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn phil_feed(
    c: *mut PhilClient,
    t_us: u64,
    imu: *const PhilImu,
    drive: *const PhilDrive,
) -> i32 {
    with_handle(c, |h| {
        let (imu, drive) = readings(imu, drive)?;
        h.feed((t_us != 0).then_some(t_us), imu.as_ref(), drive.as_ref())
    })
}

/// # Safety
/// As [`phil_feed`].
#[unsafe(no_mangle)]
pub unsafe extern "C" fn phil_feed_fpga(
    c: *mut PhilClient,
    fpga_s: f64,
    imu: *const PhilImu,
    drive: *const PhilDrive,
) -> i32 {
    with_handle(c, |h| {
        let (imu, drive) = readings(imu, drive)?;
        h.feed_fpga(fpga_s, imu.as_ref(), drive.as_ref())
    })
}

/// # Safety
/// `c` null or live.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn phil_observe_fpga_time(c: *mut PhilClient, fpga_now_s: f64) -> i32 {
    with_handle(c, |h| {
        h.with_client(|_| h.fpga_to_robot_us(fpga_now_s).map(|_| PHIL_OK))
    })
}

/// # Safety
/// `c` null or live.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn phil_set_pose(
    c: *mut PhilClient,
    t_us: u64,
    x_m: f64,
    y_m: f64,
    yaw_rad: f64,
) -> i32 {
    with_handle(c, |h| {
        h.set_pose((t_us != 0).then_some(t_us), Pose2d::new(x_m, y_m, yaw_rad))
    })
}

/// # Safety
/// `c` null or live.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn phil_set_pose_fpga(
    c: *mut PhilClient,
    fpga_s: f64,
    x_m: f64,
    y_m: f64,
    yaw_rad: f64,
) -> i32 {
    with_handle(c, |h| {
        h.set_pose_fpga(fpga_s, Pose2d::new(x_m, y_m, yaw_rad))
    })
}

/// # Safety
/// `c` null or live; `label` null or a NUL-terminated string.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn phil_start_recording(
    c: *mut PhilClient,
    label: *const std::ffi::c_char,
) -> i32 {
    with_handle(c, |h| {
        let label = match label.is_null() {
            true => "",
            // SAFETY: NUL-terminated, per the contract.
            false => unsafe { std::ffi::CStr::from_ptr(label) }
                .to_str()
                .map_err(|_| FfiError::new(PHIL_ERR_BAD_ARG, "phil: label is not UTF-8"))?,
        };
        h.record(Some(label))
    })
}

/// # Safety
/// `c` null or live.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn phil_stop_recording(c: *mut PhilClient) -> i32 {
    with_handle(c, |h| h.record(None))
}

/// # Safety
/// `c` null or live; `v` null or valid.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn phil_feed_vision(c: *mut PhilClient, v: *const PhilVision) -> i32 {
    with_handle(c, |h| {
        // SAFETY: null or valid, per the contract.
        let v = unsafe { v.as_ref() }.ok_or_else(|| null_arg("phil: vision fix is NULL"))?;
        if v.camera_id > u32::from(u8::MAX) || v.tags_used > u32::from(u8::MAX) {
            return Err(FfiError::new(
                PHIL_ERR_BAD_ARG,
                "phil: camera_id and tags_used must be 0..=255",
            ));
        }
        h.with_client(|client| {
            let t = if v.t_us == 0 { client.now_us() } else { v.t_us };
            let fix = VisionFix {
                stamp: Stamp::robot(t),
                camera_id: v.camera_id as u8,
                tags_used: v.tags_used as u8,
                pose: Pose2d::new(v.x_m, v.y_m, v.yaw_rad),
                covariance: v.covariance,
                ambiguity: v.ambiguity,
            };
            crate::outcome(client.feed_vision(&fix))
        })
    })
}

/// # Safety
/// `c` null or live; `out` null or valid for writes.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn phil_latest_pose(c: *mut PhilClient, out: *mut PhilPose) -> i32 {
    with_handle(c, |h| {
        // SAFETY: null or valid, per the contract.
        let out = unsafe { out.as_mut() }.ok_or_else(|| null_arg("phil: out pose is NULL"))?;
        let p = h.latest_pose()?;
        let f = &p.fused;
        *out = PhilPose {
            x_m: f.pose.x_m,
            y_m: f.pose.y_m,
            yaw_rad: f.pose.yaw_rad,
            covariance: f.covariance,
            std_x_m: p.std_devs[0],
            std_y_m: p.std_devs[1],
            std_yaw_rad: p.std_devs[2],
            vx_mps: f.vx_mps,
            vy_mps: f.vy_mps,
            omega_rad_s: f.omega_rad_s,
            timestamp_fpga_s: p.timestamp_fpga_s,
            t_robot_us: f.t_robot_us,
            age_us: f.age_us,
            received_robot_us: f.received_robot_us,
            published_robot_us: f.published_robot_us,
            seq: f.seq,
            flags: u32::from(f.flags),
        };
        Ok(PHIL_OK)
    })
}

/// # Safety
/// `c` null or live; `out` null or valid for writes.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn phil_status(c: *mut PhilClient, out: *mut PhilClientStatus) -> i32 {
    with_handle(c, |h| {
        // SAFETY: null or valid, per the contract.
        let out = unsafe { out.as_mut() }.ok_or_else(|| null_arg("phil: out status is NULL"))?;
        let s = h.with_client(|client| Ok(client.status()))?;
        let f = s.health.map(|h| h.fusion).unwrap_or_default();
        *out = PhilClientStatus {
            connected: i32::from(s.connected),
            clock_synced: i32::from(s.clock_synced),
            offset_us: s.offset_us,
            offset_uncertainty_us: s.offset_uncertainty_us,
            rtt_us: s.rtt_us.unwrap_or(u32::MAX),
            drift_ppm: s.drift_ppm,
            samples_queued: s.samples_queued,
            samples_dropped: s.samples_dropped,
            samples_rejected: s.samples_rejected,
            datagrams_sent: s.datagrams_sent,
            send_errors: s.send_errors,
            poses_received: s.poses_received,
            poses_lost: s.poses_lost,
            clock_resets: s.clock_resets,
            datagrams_rejected: s.rejected.total().min(u64::from(u32::MAX)) as u32,
            fpga_stamps_rejected: h.fpga_clock().rejected(),
            fusion_inputs_rejected: f.inputs_rejected(),
            fusion_inputs_late: f.inputs_late,
            fusion_vision_accepted: f.vision_accepted,
            fusion_vision_rejected: f.vision_not_applied(),
            fusion_rebaselines: f.rebaselines,
            fusion_recoveries: f.recoveries,
            fusion_resumed: u32::from(f.resumed > 0),
            _reserved: 0,
        };
        Ok(PHIL_OK)
    })
}

/// # Safety
/// `c` null or live.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn phil_close(c: *mut PhilClient) -> i32 {
    with_handle(c, |h| h.close())
}

#[unsafe(no_mangle)]
pub extern "C" fn phil_error_name(code: i32) -> *const c_char {
    // Static, NUL-terminated copies of the names.
    macro_rules! names {
        ($($c:ident),*) => {
            match code { $(crate::$c => concat!(stringify!($c), "\0"),)* _ => "PHIL_ERR_UNKNOWN\0" }
        };
    }
    let s: &'static str = names!(
        PHIL_OK,
        PHIL_QUEUE_FULL,
        PHIL_ERR_NULL,
        PHIL_ERR_BAD_TEAM,
        PHIL_ERR_CONFIG,
        PHIL_ERR_IO,
        PHIL_ERR_ALREADY_STARTED,
        PHIL_ERR_NOT_STARTED,
        PHIL_ERR_CLOSED,
        PHIL_ERR_REJECTED,
        PHIL_ERR_NO_POSE,
        PHIL_ERR_BAD_ARG,
        PHIL_ERR_PANIC,
        PHIL_ERR_ABI
    );
    s.as_ptr().cast()
}

/// Copies this thread's last error message into `buf` (NUL-terminated, truncated to `len`) and
/// returns its full length in bytes (without the NUL); `buf` may be NULL to ask the length.
///
/// # Safety
/// `buf` null or valid for `len` bytes of writes.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn phil_last_error(buf: *mut c_char, len: usize) -> usize {
    std::panic::catch_unwind(|| {
        let msg = last_error();
        if !buf.is_null() && len > 0 {
            let n = msg.len().min(len - 1);
            // SAFETY: `buf` has room for `len` ≥ n + 1 bytes, per the contract.
            unsafe {
                ptr::copy_nonoverlapping(msg.as_ptr(), buf.cast::<u8>(), n);
                *buf.add(n) = 0;
            }
        }
        msg.len()
    })
    .unwrap_or(0)
}
