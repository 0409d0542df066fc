//! JNI exports for `org.philfrc.phil.Phil` (rio-client/java). Only primitives and primitive
//! arrays cross: the Java class allocates its result arrays once, so the robot loop allocates
//! nothing. Every export runs under [`guard`]; no Java exception is ever thrown from here (the
//! Java class turns `start` errors into a `PhilException` itself).

use std::panic::{AssertUnwindSafe, catch_unwind};

use jni::JNIEnv;
use jni::objects::{JClass, JDoubleArray, JLongArray, JString};
use jni::sys::{jdouble, jint, jlong, jstring};
use phil_rio::{DriveReading, Pose2d};
use phil_wire::{MAX_MODULES, ModuleState};

use crate::*;

/// Length of the array `nativeLatestPose` fills (see `Phil.java`).
const POSE_LEN: usize = 13;
/// Length of the array `nativeStatus` fills.
const STATUS_LEN: usize = 18;

fn handle<'a>(h: jlong) -> Result<&'a Handle, FfiError> {
    // SAFETY: a non-zero value is a pointer from `nativeNew` that `Phil` frees only once it is
    // unreachable (its Cleaner), so no call can race the free.
    unsafe { (h as *const Handle).as_ref() }.ok_or_else(|| {
        FfiError::new(
            PHIL_ERR_NULL,
            "phil: native handle is 0 (Phil was not created)",
        )
    })
}

fn jni_err(e: jni::errors::Error) -> FfiError {
    FfiError::new(PHIL_ERR_BAD_ARG, format!("phil: JNI call failed: {e}"))
}

#[unsafe(no_mangle)]
pub extern "system" fn Java_org_philfrc_phil_Phil_nativeNew(_env: JNIEnv, _c: JClass) -> jlong {
    catch_unwind(|| Box::into_raw(Box::new(Handle::new())) as jlong).unwrap_or(0)
}

#[unsafe(no_mangle)]
pub extern "system" fn Java_org_philfrc_phil_Phil_nativeFree(_env: JNIEnv, _c: JClass, h: jlong) {
    if h != 0 {
        let _ = catch_unwind(AssertUnwindSafe(|| {
            // SAFETY: from `nativeNew`, freed once (Phil's Cleaner runs once).
            drop(unsafe { Box::from_raw(h as *mut Handle) });
        }));
    }
}

#[unsafe(no_mangle)]
pub extern "system" fn Java_org_philfrc_phil_Phil_nativeNowUs(_env: JNIEnv, _c: JClass) -> jlong {
    phil_rio::monotonic_us() as jlong
}

#[unsafe(no_mangle)]
pub extern "system" fn Java_org_philfrc_phil_Phil_nativeStart(
    mut env: JNIEnv,
    _c: JClass,
    h: jlong,
    team: jint,
    coproc: JString,
    team_key: JString,
) -> jint {
    guard(|| {
        let h = handle(h)?;
        let coproc: Option<String> = if coproc.is_null() {
            None
        } else {
            Some(env.get_string(&coproc).map_err(jni_err)?.into())
        };
        let team_key: Option<String> = if team_key.is_null() {
            None
        } else {
            Some(env.get_string(&team_key).map_err(jni_err)?.into())
        };
        let team = u32::try_from(team).map_err(|_| {
            FfiError::new(
                PHIL_ERR_BAD_TEAM,
                format!("phil: team number {team} is not valid: FRC team numbers are 1..=25599"),
            )
        })?;
        let config = build_config(team, coproc.as_deref(), None, 0, 0, 0, team_key.as_deref())?;
        h.start(config)
    })
}

#[unsafe(no_mangle)]
pub extern "system" fn Java_org_philfrc_phil_Phil_nativeClose(
    _env: JNIEnv,
    _c: JClass,
    h: jlong,
) -> jint {
    guard(|| handle(h)?.close())
}

/// `kind`: 0 no drive reading, 1 differential (a, b, c, d = left m, right m, left m/s, right
/// m/s), 3 chassis speeds (a, b, c = vx m/s, vy m/s, ω rad/s). NaN yaw / rate / any
/// accelerometer axis (robot x, y, z, m/s², gravity included): not provided.
#[unsafe(no_mangle)]
#[allow(clippy::too_many_arguments)]
pub extern "system" fn Java_org_philfrc_phil_Phil_nativeFeed(
    _env: JNIEnv,
    _c: JClass,
    h: jlong,
    fpga_s: jdouble,
    yaw_rad: jdouble,
    yaw_rate_rad_s: jdouble,
    ax: jdouble,
    ay: jdouble,
    az: jdouble,
    kind: jint,
    a: jdouble,
    b: jdouble,
    c: jdouble,
    d: jdouble,
) -> jint {
    guard(|| {
        let h = handle(h)?;
        let drive = match kind {
            0 => None,
            1 => Some(DriveReading::Differential {
                left_m: a,
                right_m: b,
                left_mps: c,
                right_mps: d,
            }),
            3 => Some(DriveReading::ChassisSpeeds {
                vx_mps: a,
                vy_mps: b,
                omega_rad_s: c,
            }),
            _ => {
                return Err(FfiError::new(PHIL_ERR_BAD_ARG, "phil: unknown drive kind"));
            }
        };
        let imu = imu_from_parts(yaw_rad, yaw_rate_rad_s, [ax, ay, az]);
        h.feed_fpga(fpga_s, imu.as_ref(), drive.as_ref())
    })
}

/// Swerve / mecanum: `modules` holds (distance m, angle rad, speed m/s) per module.
#[unsafe(no_mangle)]
#[allow(clippy::too_many_arguments)]
pub extern "system" fn Java_org_philfrc_phil_Phil_nativeFeedModules(
    env: JNIEnv,
    _c: JClass,
    h: jlong,
    fpga_s: jdouble,
    yaw_rad: jdouble,
    yaw_rate_rad_s: jdouble,
    ax: jdouble,
    ay: jdouble,
    az: jdouble,
    modules: JDoubleArray,
) -> jint {
    guard(|| {
        let h = handle(h)?;
        if modules.is_null() {
            return Err(FfiError::new(PHIL_ERR_NULL, "phil: modules array is null"));
        }
        let len = env.get_array_length(&modules).map_err(jni_err)? as usize;
        if len == 0 || !len.is_multiple_of(3) || len / 3 > MAX_MODULES {
            return Err(FfiError::new(
                PHIL_ERR_BAD_ARG,
                "phil: modules must hold 3 numbers (distance m, angle rad, speed m/s) for 1 to 4 \
                 modules",
            ));
        }
        let mut buf = [0.0; 3 * MAX_MODULES];
        env.get_double_array_region(&modules, 0, &mut buf[..len])
            .map_err(jni_err)?;
        let mut states = [ModuleState::default(); MAX_MODULES];
        for (m, v) in states.iter_mut().zip(buf[..len].chunks_exact(3)) {
            *m = ModuleState {
                distance_m: v[0],
                angle_rad: v[1],
                speed_mps: v[2],
            };
        }
        let drive = DriveReading::Modules {
            count: (len / 3) as u8,
            modules: states,
        };
        let imu = imu_from_parts(yaw_rad, yaw_rate_rad_s, [ax, ay, az]);
        h.feed_fpga(fpga_s, imu.as_ref(), Some(&drive))
    })
}

#[unsafe(no_mangle)]
pub extern "system" fn Java_org_philfrc_phil_Phil_nativeSetPose(
    _env: JNIEnv,
    _c: JClass,
    h: jlong,
    fpga_s: jdouble,
    x_m: jdouble,
    y_m: jdouble,
    yaw_rad: jdouble,
) -> jint {
    guard(|| handle(h)?.set_pose_fpga(fpga_s, Pose2d::new(x_m, y_m, yaw_rad)))
}

/// `label` null: stop; else start a recording named after it.
#[unsafe(no_mangle)]
pub extern "system" fn Java_org_philfrc_phil_Phil_nativeRecord(
    mut env: JNIEnv,
    _c: JClass,
    h: jlong,
    label: JString,
) -> jint {
    guard(|| {
        let h = handle(h)?;
        if label.is_null() {
            return h.record(None);
        }
        let label: String = env.get_string(&label).map_err(jni_err)?.into();
        h.record(Some(&label))
    })
}

/// Fills `out` with x m, y m, yaw rad, timestamp FPGA s, std x m, std y m, std yaw rad,
/// vx m/s, vy m/s, ω rad/s (field frame), age s, seq, flags.
#[unsafe(no_mangle)]
pub extern "system" fn Java_org_philfrc_phil_Phil_nativeLatestPose(
    env: JNIEnv,
    _c: JClass,
    h: jlong,
    out: JDoubleArray,
) -> jint {
    guard(|| {
        let h = handle(h)?;
        if out.is_null() || env.get_array_length(&out).map_err(jni_err)? as usize != POSE_LEN {
            return Err(FfiError::new(
                PHIL_ERR_BAD_ARG,
                "phil: pose array must hold 13 doubles",
            ));
        }
        let p = h.latest_pose()?;
        let f = &p.fused;
        let v: [f64; POSE_LEN] = [
            f.pose.x_m,
            f.pose.y_m,
            f.pose.yaw_rad,
            p.timestamp_fpga_s,
            p.std_devs[0],
            p.std_devs[1],
            p.std_devs[2],
            f.vx_mps,
            f.vy_mps,
            f.omega_rad_s,
            f.age_us as f64 / 1e6,
            f64::from(f.seq),
            f64::from(f.flags),
        ];
        env.set_double_array_region(&out, 0, &v).map_err(jni_err)?;
        Ok(PHIL_OK)
    })
}

/// Fills `out` with connected (0/1), clock synced (0/1), offset µs, offset uncertainty µs,
/// round trip µs (-1: none), poses received, poses lost, samples dropped, samples rejected,
/// datagrams rejected.
#[unsafe(no_mangle)]
pub extern "system" fn Java_org_philfrc_phil_Phil_nativeStatus(
    env: JNIEnv,
    _c: JClass,
    h: jlong,
    out: JLongArray,
) -> jint {
    guard(|| {
        let h = handle(h)?;
        if out.is_null() || env.get_array_length(&out).map_err(jni_err)? as usize != STATUS_LEN {
            return Err(FfiError::new(
                PHIL_ERR_BAD_ARG,
                "phil: status array must hold 18 longs",
            ));
        }
        let s = h.with_client(|c| Ok(c.status()))?;
        let f = s.health.map(|h| h.fusion).unwrap_or_default();
        let sat = |v: u64| i64::try_from(v).unwrap_or(i64::MAX);
        let v: [i64; STATUS_LEN] = [
            i64::from(s.connected),
            i64::from(s.clock_synced),
            s.offset_us,
            i64::from(s.offset_uncertainty_us),
            s.rtt_us.map_or(-1, i64::from),
            sat(s.poses_received),
            sat(s.poses_lost),
            sat(s.samples_dropped),
            sat(s.samples_rejected),
            sat(s.rejected.total()),
            sat(h.fpga_clock().rejected()),
            sat(f.inputs_rejected()),
            sat(f.inputs_late),
            sat(f.vision_accepted),
            sat(f.vision_not_applied()),
            sat(f.rebaselines),
            sat(f.recoveries),
            i64::from(f.resumed > 0),
        ];
        env.set_long_array_region(&out, 0, &v).map_err(jni_err)?;
        Ok(PHIL_OK)
    })
}

/// This thread's last error message.
#[unsafe(no_mangle)]
pub extern "system" fn Java_org_philfrc_phil_Phil_nativeLastError(
    env: JNIEnv,
    _c: JClass,
) -> jstring {
    catch_unwind(AssertUnwindSafe(|| {
        env.new_string(last_error())
            .map(|s| s.into_raw())
            .unwrap_or(std::ptr::null_mut())
    }))
    .unwrap_or(std::ptr::null_mut())
}
