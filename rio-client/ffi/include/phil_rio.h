/*
 * phil_rio.h — phil's roboRIO library for C and C++ (libphilrio.so / libphilrio.a).
 *
 * Feed each loop's sensor reads, read the fused field pose back. Hand-written to match
 * rio-client/ffi/src/c_api.rs field for field; phil_abi_check() confirms the library agrees.
 *
 *   phil_client *phil = phil_client_new();              // robotInit
 *   phil_config cfg;  phil_config_init(&cfg, 1234);     // co-processor at 10.12.34.11:5808
 *   if (phil_start(phil, &cfg) != PHIL_OK) { log phil_last_error(...) }
 *   phil_feed_fpga(phil, fpga_seconds, &imu, &drive);   // robotPeriodic, never blocks
 *   phil_pose p;  if (phil_latest_pose(phil, &p) == PHIL_OK) { use p.x_m, p.timestamp_fpga_s }
 *   phil_client_free(phil);                             // stops the threads, frees
 *
 * Rules:
 *  - Every function returns PHIL_OK (0), the warning PHIL_QUEUE_FULL (1) or a negative
 *    PHIL_ERR_* code; none aborts, throws or unwinds. phil_last_error() gives this thread's last
 *    message, phil_error_name() a code's name.
 *  - A client is new -> started -> closed. Calls before phil_start: PHIL_ERR_NOT_STARTED; a second
 *    phil_start: PHIL_ERR_ALREADY_STARTED; calls after phil_close: PHIL_ERR_CLOSED (the handle stays
 *    valid until phil_client_free; using it after that is undefined). NULL handles and NULL output
 *    pointers give PHIL_ERR_NULL. All functions may be called from any thread.
 *  - Units are SI and names say which. Field frame as in WPILib (blue origin, x along the field,
 *    y left, yaw counter-clockwise).
 *  - Two clocks. The robot clock is CLOCK_MONOTONIC in microseconds (phil_now_us(); t_us = 0 means
 *    "now"). The FPGA clock is WPILib's (HAL_GetFPGATime, Timer::GetFPGATimestamp(), seconds); the
 *    *_fpga calls take it, and the library learns the FPGA <-> robot offset from them (the smallest
 *    seen over the last 1-2 s, so pass an FPGA time read just before the call at least now and then)
 *    and reports pose times back as timestamp_fpga_s (NaN before any *_fpga call).
 */
#ifndef PHIL_RIO_H
#define PHIL_RIO_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define PHIL_ABI_VERSION 2u
#define PHIL_MAX_MODULES 4

/* Result codes. */
#define PHIL_OK 0
#define PHIL_QUEUE_FULL 1           /* warning: queued, the oldest queued samples were dropped */
#define PHIL_ERR_NULL (-1)          /* NULL handle or NULL required pointer */
#define PHIL_ERR_BAD_TEAM (-2)      /* team number outside 1..=25599 */
#define PHIL_ERR_CONFIG (-3)        /* bad address string or out-of-range config field */
#define PHIL_ERR_IO (-4)            /* socket bind or thread start failed */
#define PHIL_ERR_ALREADY_STARTED (-5)
#define PHIL_ERR_NOT_STARTED (-6)
#define PHIL_ERR_CLOSED (-7)
#define PHIL_ERR_REJECTED (-8)      /* reading not finite, or nothing to feed; counted, not sent */
#define PHIL_ERR_NO_POSE (-9)       /* no pose has arrived yet */
#define PHIL_ERR_BAD_ARG (-10)      /* unknown drive kind, module count, bad FPGA time, ... */
#define PHIL_ERR_PANIC (-11)        /* internal error caught at the boundary (please report) */
#define PHIL_ERR_ABI (-12)          /* header and library disagree (phil_abi_check) */
#define PHIL_ERR_NO_LIBRARY (-13)   /* never from the library: the wrappers (Java, Python, and
                                       phil_rio.hpp with PHIL_RIO_RUNTIME_LOAD) when it is absent */

/* phil_imu.valid bits: which readings the IMU provided. */
#define PHIL_IMU_YAW (1u << 0)
#define PHIL_IMU_RATE (1u << 1)
#define PHIL_IMU_ACCEL (1u << 2)
#define PHIL_IMU_TEMPERATURE (1u << 3)

/* phil_drive.kind */
#define PHIL_DRIVE_DIFFERENTIAL 1u
#define PHIL_DRIVE_MODULES 2u
#define PHIL_DRIVE_CHASSIS_SPEEDS 3u

typedef struct phil_client phil_client; /* opaque */

typedef struct phil_config {
    uint32_t team;               /* 1..=25599 */
    uint32_t queue_capacity;     /* samples; 0 = default 512 */
    uint32_t sync_interval_ms;   /* 0 = default 100 */
    uint32_t pose_timeout_ms;    /* "connected" window; 0 = default 500 */
    const char *coproc_addr;     /* "HOST[:PORT]"; NULL = 10.TE.AM.11:5808 */
    const char *bind_addr;       /* NULL = any local address */
    const char *team_key;        /* the co-processor's team_key passphrase; NULL = none */
} phil_config;

typedef struct phil_imu {
    uint32_t valid;              /* PHIL_IMU_* bits */
    double yaw_rad;              /* continuous (unwrapped) gyro yaw, CCW positive */
    double rate_rad_s[3];        /* about robot x, y, z */
    double accel_m_s2[3];        /* specific force incl. gravity, robot x, y, z */
    double temperature_c;
} phil_imu;

typedef struct phil_module {
    double distance_m;
    double angle_rad;            /* robot frame, CCW positive */
    double speed_mps;
} phil_module;

typedef struct phil_drive {
    uint32_t kind;               /* PHIL_DRIVE_* */
    uint32_t module_count;       /* PHIL_DRIVE_MODULES: 1..=PHIL_MAX_MODULES */
    double left_m, right_m, left_mps, right_mps;   /* PHIL_DRIVE_DIFFERENTIAL */
    double vx_mps, vy_mps, omega_rad_s;            /* PHIL_DRIVE_CHASSIS_SPEEDS, robot-relative */
    phil_module modules[PHIL_MAX_MODULES];         /* PHIL_DRIVE_MODULES, config order */
} phil_drive;

typedef struct phil_pose {
    double x_m, y_m, yaw_rad;
    double covariance[9];        /* row-major 3x3 of (x_m, y_m, yaw_rad) */
    double std_x_m, std_y_m, std_yaw_rad;          /* sqrt of the diagonal */
    double vx_mps, vy_mps, omega_rad_s;            /* field frame */
    double timestamp_fpga_s;     /* the pose's instant, FPGA clock; NaN before any *_fpga call */
    uint64_t t_robot_us;         /* the pose's instant, robot clock */
    uint64_t age_us;             /* now - t_robot_us */
    uint64_t received_robot_us;
    uint64_t published_robot_us;
    uint32_t seq;
    uint32_t flags;              /* bit 0: a camera fix applied; bit 1: just set, not moved */
} phil_pose;

typedef struct phil_client_status {
    int32_t connected;           /* a pose or sync reply within pose_timeout */
    int32_t clock_synced;
    int64_t offset_us;           /* t_coproc = t_robot + offset_us */
    uint32_t offset_uncertainty_us;
    uint32_t rtt_us;             /* UINT32_MAX: no exchange yet */
    double drift_ppm;
    uint64_t samples_queued, samples_dropped, samples_rejected;
    uint64_t datagrams_sent, send_errors;
    uint64_t poses_received, poses_lost;
    uint32_t clock_resets;
    uint32_t datagrams_rejected;
    uint64_t fpga_stamps_rejected;   /* FPGA stamps refused as wild (phil_feed_fpga) */
    /* Fusion's counters from the newest health report (0 before one): */
    uint64_t fusion_inputs_rejected; /* implausible drive/IMU/set_pose, unusable camera fixes */
    uint64_t fusion_inputs_late;     /* stamped before inputs already fused: fused at their stamp */
    uint64_t fusion_vision_accepted;
    uint64_t fusion_vision_rejected; /* gated out or too old */
    uint64_t fusion_rebaselines;     /* new session, encoder reset/wrap, gyro re-zero: not motion */
    uint64_t fusion_recoveries;      /* estimate restored after becoming unusable */
    uint32_t fusion_resumed;         /* 1: fusion was restarted and resumed from its last pose */
    uint32_t reserved_;
} phil_client_status;

typedef struct phil_vision {
    uint64_t t_us;               /* exposure time, robot clock; 0 = now */
    uint32_t camera_id;          /* 0..=255 */
    uint32_t tags_used;          /* 0..=255 */
    double x_m, y_m, yaw_rad;
    double covariance[9];
    double ambiguity;
} phil_vision;

uint32_t phil_abi_version(void);
/* PHIL_OK if the library was built with this header's layout (use PHIL_ABI_CHECK()). */
int32_t phil_abi_check(uint32_t version, size_t config_size, size_t imu_size, size_t drive_size,
                       size_t pose_size, size_t status_size, size_t vision_size);
#define PHIL_ABI_CHECK()                                                                      \
    phil_abi_check(PHIL_ABI_VERSION, sizeof(phil_config), sizeof(phil_imu), sizeof(phil_drive), \
                   sizeof(phil_pose), sizeof(phil_client_status), sizeof(phil_vision))

uint64_t phil_now_us(void);

phil_client *phil_client_new(void);          /* NULL only if out of memory */
void phil_client_free(phil_client *c);       /* closes if needed; NULL is fine */
int32_t phil_config_init(phil_config *cfg, uint32_t team);
int32_t phil_start(phil_client *c, const phil_config *cfg);
int32_t phil_close(phil_client *c);          /* idempotent */

/* imu or drive may be NULL (not both). */
int32_t phil_feed(phil_client *c, uint64_t t_us, const phil_imu *imu, const phil_drive *drive);
int32_t phil_feed_fpga(phil_client *c, double fpga_s, const phil_imu *imu, const phil_drive *drive);
int32_t phil_observe_fpga_time(phil_client *c, double fpga_now_s);
int32_t phil_set_pose(phil_client *c, uint64_t t_us, double x_m, double y_m, double yaw_rad);
int32_t phil_set_pose_fpga(phil_client *c, double fpga_s, double x_m, double y_m, double yaw_rad);
int32_t phil_feed_vision(phil_client *c, const phil_vision *fix);
/* Asks the co-processor to start recording (its [record] must be enabled) into a new .wpilog
 * named after label (UTF-8, NUL-terminated, cut to 32 bytes; NULL = none), or to stop. Queued in
 * order with the samples; never blocks. */
int32_t phil_start_recording(phil_client *c, const char *label);
int32_t phil_stop_recording(phil_client *c);

int32_t phil_latest_pose(phil_client *c, phil_pose *out);
int32_t phil_status(phil_client *c, phil_client_status *out);

const char *phil_error_name(int32_t code);   /* static string */
/* Copies this thread's last error message (NUL-terminated, truncated to len); returns its full
 * length. buf may be NULL to ask the length. */
size_t phil_last_error(char *buf, size_t len);

#ifdef __cplusplus
}
#endif

#endif /* PHIL_RIO_H */
