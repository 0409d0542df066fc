//! The filter's sections of the service's config file — `[drive]`, `[fusion]`, `[ekf]` and `[imu]` — and
//! how they combine into the estimators' parameters. The one place this is decided: the service
//! (`phil-coproc`'s `Config`) and `phil-eval --config phil.toml` both apply a file through here.

use serde::{Deserialize, Serialize};

use crate::DeadReckoningParams;
use crate::ekf::EkfConfig;
use crate::imu_calibration::ImuCalibration;

/// Drivetrain geometry, robot frame (x forward, y left), metres.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriveConfig {
    /// Differential drive: distance between the left and right wheel contact lines.
    pub track_width_m: f64,
    /// Swerve / mecanum: each module's position `[x, y]`, in the order the robot reports them.
    pub module_positions_m: Vec<[f64; 2]>,
}

impl Default for DriveConfig {
    fn default() -> Self {
        // The EKF's default geometry (a 0.6 m square robot).
        let ekf = EkfConfig::default();
        Self {
            track_width_m: ekf.track_width_m,
            module_positions_m: ekf.module_positions_m,
        }
    }
}

impl DriveConfig {
    /// Semantic checks serde cannot do; each error names its key.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.track_width_m.is_finite() && self.track_width_m > 0.0) {
            return Err("key `drive.track_width_m`: must be a positive number of metres".into());
        }
        let n = self.module_positions_m.len();
        if !(2..=phil_wire::MAX_MODULES).contains(&n) {
            return Err(format!(
                "key `drive.module_positions_m`: {n} modules given, need 2..={}",
                phil_wire::MAX_MODULES
            ));
        }
        if self
            .module_positions_m
            .iter()
            .flatten()
            .any(|v| !v.is_finite())
        {
            return Err("key `drive.module_positions_m`: positions must be finite numbers".into());
        }
        Ok(())
    }
}

/// Which estimator runs, and dead reckoning's gyro handling and covariance growth model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FusionConfig {
    /// Which estimator the fusion process runs: `"ekf"` (the filter: wheels, gyro, accelerometer
    /// and camera fixes) or `"dead_reckoning"` (wheels + gyro only; a reference and fallback).
    pub estimator: EstimatorKind,
    /// A drive sample newer than the last IMU sample extrapolates the gyro yaw with the last
    /// yaw rate for at most this long.
    pub gyro_extrapolate_max_ms: u64,
    /// A gyro silent for longer than this is ignored and heading comes from the wheels.
    pub gyro_timeout_ms: u64,
    /// How many recent IMU samples are kept to interpolate the yaw at a drive sample's time.
    pub imu_history_len: usize,
    /// Chassis-speeds gaps longer than this are not integrated (the robot may have done
    /// anything meanwhile); the next sample only re-initialises.
    pub chassis_max_dt_ms: u64,
    /// Position noise: per step, σ_x² and σ_y² grow by `(pos_noise_per_m · |Δd|)²`.
    pub pos_noise_per_m: f64,
    /// Gyro heading noise: per step, σ_yaw² grows by `(yaw_noise_rad_per_s · dt)²`.
    pub yaw_noise_rad_per_s: f64,
    /// Wheel heading noise: per step, σ_yaw² grows by `(wheel_yaw_noise_per_rad · |Δθ|)²`.
    pub wheel_yaw_noise_per_rad: f64,
    /// σ of x and y right after a SetPose.
    pub set_pose_sigma_m: f64,
    /// σ of yaw right after a SetPose.
    pub set_pose_sigma_rad: f64,
}

/// See [`FusionConfig::estimator`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EstimatorKind {
    /// [`crate::EkfEstimator`]: wheels, gyro, accelerometer and camera fixes.
    #[default]
    Ekf,
    /// [`crate::DeadReckoning`]: wheels and gyro only.
    DeadReckoning,
}

impl Default for FusionConfig {
    /// The dead-reckoning defaults are [`DeadReckoningParams`]'s, in the config's units.
    fn default() -> Self {
        let d = DeadReckoningParams::default();
        Self {
            estimator: EstimatorKind::Ekf,
            gyro_extrapolate_max_ms: d.gyro_extrapolate_max_us / 1000,
            gyro_timeout_ms: d.gyro_timeout_us / 1000,
            imu_history_len: d.imu_history_len,
            chassis_max_dt_ms: d.chassis_max_dt_us / 1000,
            pos_noise_per_m: d.pos_noise_per_m,
            yaw_noise_rad_per_s: d.yaw_noise_rad_per_s,
            wheel_yaw_noise_per_rad: d.wheel_yaw_noise_per_rad,
            set_pose_sigma_m: d.set_pose_sigma_m,
            set_pose_sigma_rad: d.set_pose_sigma_rad,
        }
    }
}

impl FusionConfig {
    /// Semantic checks serde cannot do; each error names its key.
    pub fn validate(&self) -> Result<(), String> {
        if self.imu_history_len < 2 {
            return Err("key `fusion.imu_history_len`: must be at least 2".into());
        }
        for (key, v) in [
            ("pos_noise_per_m", self.pos_noise_per_m),
            ("yaw_noise_rad_per_s", self.yaw_noise_rad_per_s),
            ("wheel_yaw_noise_per_rad", self.wheel_yaw_noise_per_rad),
            ("set_pose_sigma_m", self.set_pose_sigma_m),
            ("set_pose_sigma_rad", self.set_pose_sigma_rad),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("key `fusion.{key}`: must be a non-negative number"));
            }
        }
        Ok(())
    }
}

/// The IMU's calibration: every accelerometer and gyro sample is corrected with it before any
/// estimator sees it (the fusion process and `phil-eval` alike).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImuConfig {
    /// A calibration file written by `phil-calibrate-imu` (TOML); a relative path is taken from
    /// the working directory. Empty: samples are used as they arrive.
    pub calibration: String,
}

impl ImuConfig {
    /// Reads and checks the calibration file, if one is named.
    pub fn load_calibration(&self) -> Result<Option<ImuCalibration>, String> {
        if self.calibration.is_empty() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&self.calibration).map_err(|e| {
            format!(
                "key `imu.calibration`: cannot read {}: {e}",
                self.calibration
            )
        })?;
        ImuCalibration::from_toml_str(&text)
            .map(Some)
            .map_err(|e| format!("key `imu.calibration`: {}: {e}", self.calibration))
    }
}

/// The EKF settings with the drivetrain geometry taken from `[drive]` (one source of truth:
/// whatever `[ekf]` says about the geometry is overridden).
pub fn effective_ekf(drive: &DriveConfig, ekf: &EkfConfig) -> EkfConfig {
    EkfConfig {
        track_width_m: drive.track_width_m,
        module_positions_m: drive.module_positions_m.clone(),
        ..ekf.clone()
    }
}

/// The dead-reckoning estimator's parameters: geometry from `[drive]`, gyro handling and noise
/// from `[fusion]`, reading limits from `[ekf]`.
pub fn dead_reckoning_params(
    drive: &DriveConfig,
    fusion: &FusionConfig,
    ekf: &EkfConfig,
) -> DeadReckoningParams {
    let f = fusion;
    DeadReckoningParams {
        track_width_m: drive.track_width_m,
        module_positions_m: drive.module_positions_m.clone(),
        imu_history_len: f.imu_history_len,
        gyro_extrapolate_max_us: f.gyro_extrapolate_max_ms.saturating_mul(1000),
        gyro_timeout_us: f.gyro_timeout_ms.saturating_mul(1000),
        chassis_max_dt_us: f.chassis_max_dt_ms.saturating_mul(1000),
        pos_noise_per_m: f.pos_noise_per_m,
        yaw_noise_rad_per_s: f.yaw_noise_rad_per_s,
        wheel_yaw_noise_per_rad: f.wheel_yaw_noise_per_rad,
        set_pose_sigma_m: f.set_pose_sigma_m,
        set_pose_sigma_rad: f.set_pose_sigma_rad,
        limits: effective_ekf(drive, ekf).limits(),
    }
}

/// Just the filter's sections of a service config file, the rest ignored: what `phil-eval`
/// reads from the service's `phil.toml`. (The service's own `Config` holds the same four
/// sections beside its others, and rejects unknown keys everywhere.)
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FilterSections {
    /// `[drive]`.
    pub drive: DriveConfig,
    /// `[fusion]`.
    pub fusion: FusionConfig,
    /// `[ekf]`.
    pub ekf: EkfConfig,
    /// `[imu]`.
    pub imu: ImuConfig,
}

impl FilterSections {
    /// Checks the sections as the service does (and reads the IMU calibration file, if one is
    /// named); each error names its key or section.
    pub fn validate(&self) -> Result<(), String> {
        self.drive.validate()?;
        self.fusion.validate()?;
        self.imu.load_calibration()?;
        self.effective_ekf()
            .validate()
            .map_err(|e| format!("section `[ekf]`: {e}"))
    }

    /// [`effective_ekf`] of these sections.
    pub fn effective_ekf(&self) -> EkfConfig {
        effective_ekf(&self.drive, &self.ekf)
    }

    /// [`dead_reckoning_params`] of these sections.
    pub fn dead_reckoning_params(&self) -> DeadReckoningParams {
        dead_reckoning_params(&self.drive, &self.fusion, &self.ekf)
    }
}
