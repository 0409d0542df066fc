//! Every tunable of the EKF, with the reason for its default.
//!
//! The defaults are physical statements about FRC-class drivetrains, MEMS IMUs and tag cameras,
//! not values fitted to any recording. This struct is the `[ekf]` section of the service's TOML
//! (and what `phil-eval --config` reads from it): every field has a default (`#[serde(default)]`).

use serde::{Deserialize, Serialize};

/// EKF parameters. Units are in the names; `_psd` values are continuous-time power spectral
/// densities of white noise driving a random walk (variance grows by `psd · dt`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EkfConfig {
    // ---------------------------------------------------------------- geometry
    /// Differential drive: distance between the wheel contact lines (the service copies
    /// `[drive].track_width_m` here). The effective track is learned (state `k_track`).
    pub track_width_m: f64,
    /// Swerve / mecanum module positions `[x, y]` (robot frame) in the order the robot reports
    /// them (the service copies `[drive].module_positions_m`).
    pub module_positions_m: Vec<[f64; 2]>,

    // ---------------------------------------------------------------- history
    /// How far back a late measurement may be applied. Cameras deliver 20–150 ms late; WPILib
    /// keeps 1.5 s of pose history for the same reason. Older inputs are counted and dropped.
    pub history_s: f64,
    /// Longest single propagation step; long gaps are split so the mid-point heading stays
    /// accurate while turning.
    pub max_step_s: f64,

    // ---------------------------------------------------------------- process noise
    /// Body-frame acceleration noise driving the velocity random walk: a robot can change speed
    /// by several m/s within a second, so the velocity prior must not resist the wheels.
    pub accel_psd_m2_s3: f64,
    /// Angular-acceleration noise driving the yaw-rate random walk (rad²/s³).
    pub yaw_accel_psd_rad2_s3: f64,
    /// Gyro z-bias random walk: MEMS bias instability of ~1e-3 rad/s over a minute.
    pub gyro_bias_psd_rad2_s3: f64,
    /// Drift of the IMU's own fused yaw relative to the field (random walk of the yaw offset):
    /// about 1°/√min for MEMS yaw outputs such as the navX or Pigeon.
    pub imu_yaw_drift_psd_rad2_s: f64,
    /// Random walk of the IMU yaw's drift rate (state `YD`): as slow as a gyro's bias.
    pub yaw_drift_psd_rad2_s3: f64,
    /// Drift of the effective-track scale (tyre wear, carpet changes): very slow.
    pub track_scale_psd_1_s: f64,
    /// Drift of the wheel distance scale (tread wear, carpet changes): very slow.
    pub wheel_scale_psd_1_s: f64,

    // ---------------------------------------------------------------- initial / reset
    /// σ of x and y before any SetPose or vision fix: anywhere on an FRC field.
    pub initial_sigma_m: f64,
    /// σ of yaw before any SetPose or vision fix.
    pub initial_sigma_rad: f64,
    /// σ of x and y right after a SetPose ("the robot is here" is usually known to ~1 cm).
    pub set_pose_sigma_m: f64,
    /// σ of yaw right after a SetPose.
    pub set_pose_sigma_rad: f64,
    /// σ of the effective-track scale before it is learned: skid-steer drivetrains turn as if
    /// their track were 5–50 % wider than the geometric one.
    pub track_scale_sigma: f64,
    /// σ of the wheel distance scale before it is learned (state `KS`): wheel radius and tread
    /// wear are known to 1–2 %.
    pub wheel_scale_sigma: f64,
    /// σ of the gyro bias at start (the IMU's own calibration is usually good to this).
    pub gyro_bias_sigma_rad_s: f64,
    /// σ of the IMU yaw's drift rate at start: 0, because FRC IMUs calibrate their drift away
    /// when they start (navX, Pigeon 2, WPILib's ADXRS450 calibration); what drift develops
    /// after is the random walk `yaw_drift_psd_rad2_s3`, which cameras and standstills teach.
    /// A loose prior lets a mis-calibrated camera teach a false drift from the first fixes.
    pub yaw_drift_sigma_rad_s: f64,

    // ---------------------------------------------------------------- wheels
    /// Wheel-speed noise floor per odometry interval at a normal loop period (encoder
    /// quantisation, stamp jitter, vibration); shorter intervals add their readings' excess noise
    /// (`wheel_distance_sigma_m`, `wheel_time_sigma_s`).
    pub wheel_speed_sigma_mps: f64,
    /// Wheel-speed noise proportional to speed, independent between intervals (slip under load,
    /// uneven contact). The part of the error that persists, the wheel radius, is the state `KS`.
    pub wheel_speed_sigma_frac: f64,
    /// Differential drive: σ of the sideways speed (a tank drive does not slide sideways).
    pub wheel_lateral_sigma_mps: f64,
    /// Wheel yaw-rate noise floor (at a normal loop period, like `wheel_speed_sigma_mps`).
    pub wheel_yaw_rate_sigma_rad_s: f64,
    /// Wheel yaw-rate noise proportional to the rate (scrub, uneven contact).
    pub wheel_yaw_rate_sigma_frac: f64,
    /// Below this wheel speed (each wheel) the wheels count as standing still.
    pub wheel_still_mps: f64,
    /// σ of one wheel distance reading: encoder quantisation (an FRC integrated encoder counts
    /// 0.05–0.25 mm of tread; σ = count/√12) plus backlash. A speed over an interval is the
    /// difference of two readings divided by its length, so this noise grows as 1/dt: nothing
    /// for a 20 ms loop, metres per second for samples microseconds apart (a late robot loop
    /// catching up).
    pub wheel_distance_sigma_m: f64,
    /// σ of a drive reading's stamp against the instant its distances were measured (loop and
    /// conversion jitter): it moves each reading by speed × this, again ∝ 1/dt in the speeds.
    pub wheel_time_sigma_s: f64,

    // ---------------------------------------------------------------- IMU
    /// Gyro rate white noise per sample (MEMS gyros: ~0.005 rad/s at 50–200 Hz, plus vibration).
    pub gyro_rate_sigma_rad_s: f64,
    /// IMU fused-yaw noise per sample (quantisation and filter jitter).
    pub gyro_yaw_sigma_rad: f64,
    /// IMU stamp uncertainty: the yaw reading's error grows by `rate · σ_t`.
    pub imu_time_sigma_s: f64,
    /// Consecutive rejected yaw readings after which the yaw offset is re-learned (the robot
    /// code re-zeroed its gyro; being stuck rejecting a good gyro would be worse).
    pub yaw_reinit_after: u32,
    /// Local gravity magnitude (m/s²).
    pub gravity_m_s2: f64,

    // ---------------------------------------------------------------- static detector / ZUPT
    /// Window of the accelerometer (and gyro) variance of the static detector.
    pub static_window_s: f64,
    /// Length of the known-still interval (robot disabled before a match, wheels not moving)
    /// from which the detector learns its noise floor, the mounting tilt and the accel bias.
    pub static_learn_s: f64,
    /// Static threshold = this × the variance learned while known still (Tedaldi et al. 2014
    /// use a multiple of the initial static variance; 6 keeps 1 % false "moving" at χ² tails).
    pub static_threshold_factor: f64,
    /// Lower bound of the accelerometer-variance threshold (quantised sensors can read ~0).
    pub static_min_accel_var_m2_s4: f64,
    /// Lower bound of the gyro-variance threshold.
    pub static_min_gyro_var_rad2_s2: f64,
    /// A static robot's mean gyro rate (bias removed) must stay below this.
    pub static_max_rate_rad_s: f64,
    /// ...and its mean acceleration (bias and gravity removed) below this: more than a MEMS
    /// accelerometer's bias drifts between standstills (~0.1 m/s²), less than a steady push.
    pub static_max_accel_m_s2: f64,
    /// σ of the zero-velocity pseudo-measurement.
    pub zupt_sigma_mps: f64,
    /// σ of the zero-yaw-rate pseudo-measurement (what teaches the gyro bias).
    pub zupt_sigma_rad_s: f64,

    // ---------------------------------------------------------------- slip / collision
    /// Wheel and gyro yaw rates disagreeing by more than `abs + frac·|rate|` means slip.
    pub slip_yaw_rate_abs_rad_s: f64,
    pub slip_yaw_rate_frac: f64,
    /// Time constant of the accelerometer/wheel complementary velocity used for slip detection.
    pub slip_cf_tau_s: f64,
    /// Wheel velocity disagreeing with the accelerometer-propagated one by more than this means
    /// slip or a collision.
    pub slip_speed_mismatch_mps: f64,
    /// A slip flag lasts at least this long after the last disagreement.
    pub slip_hold_s: f64,
    /// Wheel-speed σ while slipping: of the order of the robot's speed, i.e. barely trusted.
    pub slip_wheel_sigma_mps: f64,
    /// Wheel yaw-rate σ while slipping.
    pub slip_wheel_yaw_rate_sigma_rad_s: f64,
    /// Longest slip the accelerometer alone keeps going (robots push each other for seconds;
    /// an accelerometer's bias, integrated for longer, is no better than the wheels).
    pub slip_max_s: f64,

    // ---------------------------------------------------------------- vision
    /// χ² gate of a 3-DOF fix (16.27 = 99.9 %): a fix this unlikely under the prediction and its
    /// own covariance is an outlier.
    pub vision_gate_chi2: f64,
    /// Exposure-stamp uncertainty: adds `σ_t² · v vᵀ` to the fix covariance.
    pub vision_time_sigma_s: f64,
    /// A camera's errors depend on the viewpoint (which tags, range, angle, which part of the
    /// lens), so its fixes are only independent once the robot has moved this far...
    pub vision_correlation_m: f64,
    /// ...or turned this much...
    pub vision_correlation_rad: f64,
    /// ...or, standing still, after this long. Fixes within one correlation interval share
    /// one fix's worth of information (their update covariance is scaled by their number).
    pub vision_correlation_max_s: f64,
    /// How long the systematic part of a camera's error (what it scatters beyond its claimed
    /// covariance: calibration, mount) persists: the whole match.
    pub vision_systematic_s: f64,
    /// Speed of the per-camera consistency estimate (running median of the NIS of accepted
    /// fixes; log-space step `1/n`). A camera whose fixes scatter more than their covariance
    /// says gets its covariance scaled up (covariance matching, Mehra 1972).
    pub vision_consistency_fixes: f64,
    /// Upper bound of that scale.
    pub vision_max_scale: f64,
    /// The scale of a camera not yet seen to agree with the filter (1 = its covariances are
    /// believed until shown wrong; raise it for cameras of unknown quality).
    pub vision_initial_scale: f64,
    /// Only cameras whose scale is at most this can relocalise the filter: a camera known to
    /// be inconsistent must not overrule it.
    pub reloc_max_camera_scale: f64,
    /// Relocalisation: this many consecutive gated-out fixes that agree with each other...
    pub reloc_min_fixes: u32,
    /// ...spanning at least this long...
    pub reloc_min_span_s: f64,
    /// ...and robot motion of at least this much, or this much turning (a mis-calibrated
    /// camera's error changes with the viewpoint; a wrong pose's correction does not), move the
    /// filter to them (the robot was picked up and put down elsewhere).
    pub reloc_min_motion_m: f64,
    pub reloc_min_turn_rad: f64,
    /// A relocalisation that also changes the heading needs the fixes to span this long.
    pub reloc_heading_min_span_s: f64,

    // ---------------------------------------------------------------- physical limits
    // Readings beyond these are rejected and counted, or start a new baseline (see
    // [`super::limits`]). FRC-class robots: top speed ~5–6 m/s, 720°/s spins, 12 m/s²
    // manoeuvres; the limits leave room for wheels spinning free, collisions and the sensors'
    // full ranges.
    /// Fastest wheel (module, chassis) speed a reading may report, and the most a wheel may
    /// travel per second between two readings: top speed ~6 m/s plus the margin of a free
    /// spinning wheel.
    pub max_wheel_speed_mps: f64,
    /// Distance a wheel may move between two readings beyond `max_wheel_speed_mps · dt` (stamp
    /// error, backlash): a larger jump is a glitch or an encoder reset, never motion.
    pub wheel_jump_margin_m: f64,
    /// Largest gyro rate (norm of the three axes): FRC gyros saturate at 2000°/s = 35 rad/s.
    pub max_yaw_rate_rad_s: f64,
    /// Largest accelerometer reading (norm, gravity included): a 16 g sensor's range.
    pub max_accel_m_s2: f64,
    /// A gyro yaw step between consecutive readings beyond what the gyro's rate explains by
    /// this much is a re-zero (navX `zeroYaw`, Pigeon `setYaw`): the IMU's zero is learned
    /// again.
    pub gyro_jump_rad: f64,
}

impl Default for EkfConfig {
    fn default() -> Self {
        Self {
            track_width_m: 0.6,
            module_positions_m: vec![[0.3, 0.3], [0.3, -0.3], [-0.3, 0.3], [-0.3, -0.3]],
            history_s: 1.5,
            max_step_s: 0.01,
            accel_psd_m2_s3: 4.0,
            yaw_accel_psd_rad2_s3: 20.0,
            gyro_bias_psd_rad2_s3: 1e-8,
            imu_yaw_drift_psd_rad2_s: 5e-6,
            yaw_drift_psd_rad2_s3: 1e-8,
            track_scale_psd_1_s: 1e-6,
            wheel_scale_psd_1_s: 1e-6,
            initial_sigma_m: 10.0,
            initial_sigma_rad: std::f64::consts::PI,
            set_pose_sigma_m: 0.01,
            set_pose_sigma_rad: 0.01,
            track_scale_sigma: 0.2,
            wheel_scale_sigma: 0.02,
            gyro_bias_sigma_rad_s: 0.01,
            yaw_drift_sigma_rad_s: 0.0,
            wheel_speed_sigma_mps: 0.01,
            wheel_speed_sigma_frac: 0.02,
            wheel_lateral_sigma_mps: 0.02,
            wheel_yaw_rate_sigma_rad_s: 0.02,
            wheel_yaw_rate_sigma_frac: 0.1,
            wheel_still_mps: 0.005,
            wheel_distance_sigma_m: 5e-5,
            wheel_time_sigma_s: 1e-5,
            gyro_rate_sigma_rad_s: 0.01,
            gyro_yaw_sigma_rad: 0.002,
            imu_time_sigma_s: 0.01,
            yaw_reinit_after: 10,
            gravity_m_s2: 9.80665,
            static_window_s: 0.25,
            static_learn_s: 1.0,
            static_threshold_factor: 6.0,
            static_min_accel_var_m2_s4: 1e-4,
            static_min_gyro_var_rad2_s2: 1e-7,
            static_max_rate_rad_s: 0.01,
            static_max_accel_m_s2: 0.5,
            zupt_sigma_mps: 0.005,
            zupt_sigma_rad_s: 0.002,
            slip_yaw_rate_abs_rad_s: 0.3,
            slip_yaw_rate_frac: 0.3,
            slip_cf_tau_s: 0.5,
            slip_speed_mismatch_mps: 0.4,
            slip_hold_s: 0.3,
            slip_wheel_sigma_mps: 1.0,
            slip_wheel_yaw_rate_sigma_rad_s: 1.0,
            slip_max_s: 5.0,
            vision_gate_chi2: 16.27,
            vision_time_sigma_s: 0.02,
            vision_correlation_m: 0.5,
            vision_correlation_rad: 0.5,
            vision_correlation_max_s: 2.0,
            vision_systematic_s: 30.0,
            vision_consistency_fixes: 50.0,
            vision_max_scale: 100.0,
            vision_initial_scale: 1.0,
            reloc_max_camera_scale: 2.0,
            reloc_min_fixes: 8,
            reloc_min_span_s: 0.5,
            reloc_heading_min_span_s: 1.0,
            reloc_min_motion_m: 0.3,
            reloc_min_turn_rad: 0.35,
            max_wheel_speed_mps: 10.0,
            wheel_jump_margin_m: 0.05,
            max_yaw_rate_rad_s: 35.0,
            max_accel_m_s2: 160.0,
            gyro_jump_rad: 0.1,
        }
    }
}

impl EkfConfig {
    /// The physical limits of the readings ([`super::limits`]).
    pub fn limits(&self) -> super::limits::Limits {
        super::limits::Limits {
            max_wheel_speed_mps: self.max_wheel_speed_mps,
            wheel_jump_margin_m: self.wheel_jump_margin_m,
            max_yaw_rate_rad_s: self.max_yaw_rate_rad_s,
            max_accel_m_s2: self.max_accel_m_s2,
            gyro_jump_rad: self.gyro_jump_rad,
        }
    }

    /// Checks what serde cannot; the error names the key.
    ///
    /// Long on purpose: one check per key, in the struct's order.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("track_width_m", self.track_width_m),
            ("history_s", self.history_s),
            ("max_step_s", self.max_step_s),
            ("initial_sigma_m", self.initial_sigma_m),
            ("initial_sigma_rad", self.initial_sigma_rad),
            ("set_pose_sigma_m", self.set_pose_sigma_m),
            ("set_pose_sigma_rad", self.set_pose_sigma_rad),
            ("wheel_speed_sigma_mps", self.wheel_speed_sigma_mps),
            ("wheel_lateral_sigma_mps", self.wheel_lateral_sigma_mps),
            (
                "wheel_yaw_rate_sigma_rad_s",
                self.wheel_yaw_rate_sigma_rad_s,
            ),
            ("gyro_rate_sigma_rad_s", self.gyro_rate_sigma_rad_s),
            ("gyro_yaw_sigma_rad", self.gyro_yaw_sigma_rad),
            ("gravity_m_s2", self.gravity_m_s2),
            ("static_window_s", self.static_window_s),
            ("static_learn_s", self.static_learn_s),
            ("static_threshold_factor", self.static_threshold_factor),
            ("zupt_sigma_mps", self.zupt_sigma_mps),
            ("zupt_sigma_rad_s", self.zupt_sigma_rad_s),
            ("slip_cf_tau_s", self.slip_cf_tau_s),
            ("slip_max_s", self.slip_max_s),
            ("slip_wheel_sigma_mps", self.slip_wheel_sigma_mps),
            (
                "slip_wheel_yaw_rate_sigma_rad_s",
                self.slip_wheel_yaw_rate_sigma_rad_s,
            ),
            ("vision_gate_chi2", self.vision_gate_chi2),
            ("vision_consistency_fixes", self.vision_consistency_fixes),
            ("vision_max_scale", self.vision_max_scale),
            ("vision_systematic_s", self.vision_systematic_s),
            ("vision_initial_scale", self.vision_initial_scale),
            ("max_wheel_speed_mps", self.max_wheel_speed_mps),
            ("wheel_jump_margin_m", self.wheel_jump_margin_m),
            ("max_yaw_rate_rad_s", self.max_yaw_rate_rad_s),
            ("max_accel_m_s2", self.max_accel_m_s2),
            ("gyro_jump_rad", self.gyro_jump_rad),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("ekf.{key}: must be a positive number, got {v}"));
            }
        }
        let non_negative = [
            ("accel_psd_m2_s3", self.accel_psd_m2_s3),
            ("yaw_accel_psd_rad2_s3", self.yaw_accel_psd_rad2_s3),
            ("gyro_bias_psd_rad2_s3", self.gyro_bias_psd_rad2_s3),
            ("imu_yaw_drift_psd_rad2_s", self.imu_yaw_drift_psd_rad2_s),
            ("yaw_drift_psd_rad2_s3", self.yaw_drift_psd_rad2_s3),
            ("yaw_drift_sigma_rad_s", self.yaw_drift_sigma_rad_s),
            ("track_scale_psd_1_s", self.track_scale_psd_1_s),
            ("track_scale_sigma", self.track_scale_sigma),
            ("wheel_scale_psd_1_s", self.wheel_scale_psd_1_s),
            ("wheel_scale_sigma", self.wheel_scale_sigma),
            ("gyro_bias_sigma_rad_s", self.gyro_bias_sigma_rad_s),
            ("wheel_speed_sigma_frac", self.wheel_speed_sigma_frac),
            ("wheel_yaw_rate_sigma_frac", self.wheel_yaw_rate_sigma_frac),
            ("wheel_still_mps", self.wheel_still_mps),
            ("wheel_distance_sigma_m", self.wheel_distance_sigma_m),
            ("wheel_time_sigma_s", self.wheel_time_sigma_s),
            ("imu_time_sigma_s", self.imu_time_sigma_s),
            (
                "static_min_accel_var_m2_s4",
                self.static_min_accel_var_m2_s4,
            ),
            (
                "static_min_gyro_var_rad2_s2",
                self.static_min_gyro_var_rad2_s2,
            ),
            ("static_max_rate_rad_s", self.static_max_rate_rad_s),
            ("static_max_accel_m_s2", self.static_max_accel_m_s2),
            ("slip_yaw_rate_abs_rad_s", self.slip_yaw_rate_abs_rad_s),
            ("slip_yaw_rate_frac", self.slip_yaw_rate_frac),
            ("slip_speed_mismatch_mps", self.slip_speed_mismatch_mps),
            ("slip_hold_s", self.slip_hold_s),
            ("vision_time_sigma_s", self.vision_time_sigma_s),
            ("vision_correlation_m", self.vision_correlation_m),
            ("vision_correlation_rad", self.vision_correlation_rad),
            ("vision_correlation_max_s", self.vision_correlation_max_s),
            ("reloc_max_camera_scale", self.reloc_max_camera_scale),
            ("reloc_min_span_s", self.reloc_min_span_s),
            ("reloc_heading_min_span_s", self.reloc_heading_min_span_s),
            ("reloc_min_motion_m", self.reloc_min_motion_m),
            ("reloc_min_turn_rad", self.reloc_min_turn_rad),
        ];
        for (key, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("ekf.{key}: must be a non-negative number, got {v}"));
            }
        }
        if self.history_s > 10.0 {
            return Err("ekf.history_s: at most 10 s (memory and replay cost)".into());
        }
        if self.reloc_min_fixes < 2 || self.reloc_min_fixes as usize > super::vision::RELOC_CAPACITY
        {
            return Err(format!(
                "ekf.reloc_min_fixes: must be in 2..={}",
                super::vision::RELOC_CAPACITY
            ));
        }
        let n = self.module_positions_m.len();
        if n > phil_wire::MAX_MODULES {
            return Err(format!(
                "ekf.module_positions_m: {n} modules, at most {}",
                phil_wire::MAX_MODULES
            ));
        }
        if self
            .module_positions_m
            .iter()
            .flatten()
            .any(|v| !v.is_finite())
        {
            return Err("ekf.module_positions_m: positions must be finite".into());
        }
        Ok(())
    }
}
