//! The one TOML config file of the co-processor service, with documented defaults.
//!
//! Every field has a default, so an empty file (or no file at all) is a working config; unknown
//! keys are errors, so a typo never silently falls back to a default. See `config/phil.toml`
//! for an annotated example that parses to exactly [`Config::default()`].

use std::net::SocketAddr;
use std::path::Path;

use anyhow::{Context, Result, bail};
use phil_fusion::DeadReckoningParams;
use phil_fusion::ekf::EkfConfig;
use serde::{Deserialize, Serialize};

mod nt;
/// The `[nt]` section (the publish process's NT4 client), NT4's port, and a team's roboRIO
/// address.
pub use nt::{NT4_PORT, NtConfig, roborio_address};
mod record;
/// The `[record]` section (the record process: `.wpilog` recordings).
pub use record::{FLUSH_INTERVAL_MS, RecordConfig};

/// The whole service config. Every process of one service instance reads the same file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Names this service instance: prefixes every iceoryx2 service and node name, so two
    /// instances on one machine never see each other. Letters, digits, `_`, `-` and `.`.
    pub instance: String,
    /// Accept datagrams of this FRC team only; 0 accepts any team.
    pub team: u16,
    /// The team key's passphrase (empty: none). With one, every datagram in and out carries a
    /// MAC, and unkeyed or wrongly keyed ones are counted and dropped.
    pub team_key: String,
    pub gateway: GatewayConfig,
    pub supervisor: SupervisorConfig,
    pub drive: DriveConfig,
    pub fusion: FusionConfig,
    /// The EKF's noise model (used when `fusion.estimator = "ekf"`). Its `track_width_m` and
    /// `module_positions_m` are taken from `[drive]`, whatever this section says.
    pub ekf: EkfConfig,
    /// The IMU's calibration file (`phil-calibrate-imu`), applied to every sample fusion takes.
    pub imu: ImuConfig,
    /// The cameras (`[[camera]]` entries, in camera-ID order); none by default. All run in one
    /// `camera` process.
    pub camera: Vec<crate::camera::config::CameraConfig>,
    /// NetworkTables 4: the pose and health for robot code and dashboards; published by the publish process.
    pub nt: NtConfig,
    /// Recording everything to `.wpilog` files (the record process); off by default.
    pub record: RecordConfig,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            instance: "default".into(),
            team: 0,
            team_key: String::new(),
            gateway: GatewayConfig::default(),
            supervisor: SupervisorConfig::default(),
            drive: DriveConfig::default(),
            fusion: FusionConfig::default(),
            ekf: EkfConfig::default(),
            imu: ImuConfig::default(),
            camera: Vec::new(),
            nt: NtConfig::default(),
            record: RecordConfig::default(),
        }
    }
}

/// The UDP side facing the robot.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GatewayConfig {
    /// Where the gateway listens for the robot's datagrams.
    pub bind: SocketAddr,
    /// Socket receive buffer: a burst after a network hiccup should queue, not drop.
    pub recv_buffer_bytes: usize,
    /// How often health and the client endpoint are re-published.
    pub health_period_ms: u64,
    /// While samples arrive, cap every CPU's wake-up latency at 0 µs ([`crate::runtime::wake_latency`]).
    pub keep_cpus_awake: bool,
}

impl Default for GatewayConfig {
    fn default() -> Self {
        Self {
            bind: SocketAddr::from(([0, 0, 0, 0], phil_wire::frc::DEFAULT_PORT)),
            recv_buffer_bytes: 1 << 20,
            health_period_ms: 1000,
            keep_cpus_awake: true,
        }
    }
}

/// How the supervisor restarts and stops its children.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupervisorConfig {
    /// Delay before the first restart of a crashed child; doubles on each further crash.
    pub restart_backoff_initial_ms: u64,
    /// Upper bound of the restart delay.
    pub restart_backoff_max_ms: u64,
    /// A child that ran at least this long before dying is restarted after the initial delay.
    pub restart_stable_after_ms: u64,
    /// On shutdown, children still running this long after SIGTERM get SIGKILL.
    pub stop_timeout_ms: u64,
    /// The core gateway, fusion and publish share; cameras run on the others. See
    /// [`crate::runtime::affinity`].
    pub pipeline_core: crate::runtime::affinity::PipelineCore,
    /// The cores the whole service may use (every process inherits it); empty: all this
    /// process may use. On a controller that also runs robot code, leave the robot's core out.
    pub cores: Vec<usize>,
    /// The nice value of every process (-20..=19; cameras run 10 below it, at most 19).
    pub nice: i32,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            restart_backoff_initial_ms: 100,
            restart_backoff_max_ms: 5000,
            restart_stable_after_ms: 10_000,
            stop_timeout_ms: 3000,
            pipeline_core: crate::runtime::affinity::PipelineCore::Auto,
            cores: Vec::new(),
            nice: 0,
        }
    }
}

// The filter's sections are the fusion crate's, so `phil-eval` applies a config file exactly as
// the service does without linking the service.
pub use phil_fusion::settings::{DriveConfig, EstimatorKind, FusionConfig, ImuConfig};

impl Config {
    /// Reads, parses and validates a config file. Errors name the file and the offending key.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Config> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read config file {}", path.display()))?;
        Self::from_toml_str(&text).with_context(|| format!("config file {}", path.display()))
    }

    /// Parses and validates config text; errors name the offending key.
    pub fn from_toml_str(text: &str) -> Result<Config> {
        let de = match toml::Deserializer::parse(text) {
            Ok(de) => de,
            Err(e) => bail!("{}", describe_toml_error(text, &e)),
        };
        let config: Config = match serde_path_to_error::deserialize(de) {
            Ok(c) => c,
            Err(e) => {
                let key = e.path().to_string();
                let inner = describe_toml_error(text, e.inner());
                if key.is_empty() || key == "." {
                    bail!("{inner}");
                }
                bail!("key `{key}`: {inner}");
            }
        };
        config.validate()?;
        Ok(config)
    }

    /// The config as TOML, e.g. to hand the effective config to child processes.
    pub fn to_toml_string(&self) -> String {
        // Serialising plain structs of numbers, strings and arrays cannot fail.
        toml::to_string(self).unwrap_or_default()
    }

    /// Semantic checks serde cannot do; each error names its key.
    pub fn validate(&self) -> Result<()> {
        check_instance(&self.instance)?;
        let min = phil_wire::TeamKey::MIN_PASSPHRASE_CHARS;
        if !self.team_key.is_empty() && self.team_key.chars().count() < min {
            bail!("key `team_key`: at least {min} characters, or empty for no key");
        }
        if self.team != 0 && phil_wire::frc::check_team(self.team as u32).is_err() {
            bail!(
                "key `team`: {} is not a team number (1..={}, or 0 for any team)",
                self.team,
                phil_wire::frc::MAX_TEAM
            );
        }
        let s = &self.supervisor;
        crate::runtime::affinity::validate_cores(&s.cores)?;
        crate::runtime::affinity::validate(s.pipeline_core)?;
        if let crate::runtime::affinity::PipelineCore::Core(c) = s.pipeline_core
            && !s.cores.is_empty()
            && !s.cores.contains(&c)
        {
            bail!(
                "key `supervisor.pipeline_core`: core {c} is not one of `supervisor.cores` {:?}",
                s.cores
            );
        }
        if !(-20..=19).contains(&s.nice) {
            bail!(
                "key `supervisor.nice`: {} is outside -20..=19 (0 is normal, higher yields more)",
                s.nice
            );
        }
        if s.restart_backoff_initial_ms == 0 {
            bail!("key `supervisor.restart_backoff_initial_ms`: must be at least 1");
        }
        if s.restart_backoff_max_ms < s.restart_backoff_initial_ms {
            bail!(
                "key `supervisor.restart_backoff_max_ms`: {} is less than restart_backoff_initial_ms ({})",
                s.restart_backoff_max_ms,
                s.restart_backoff_initial_ms
            );
        }
        if self.gateway.health_period_ms == 0 {
            bail!("key `gateway.health_period_ms`: must be at least 1");
        }
        self.drive.validate().map_err(anyhow::Error::msg)?;
        self.fusion.validate().map_err(anyhow::Error::msg)?;
        if let Err(e) = self.effective_ekf().validate() {
            bail!("section `[ekf]`: {e}");
        }
        self.imu.load_calibration().map_err(anyhow::Error::msg)?;
        if self.camera.len() > u8::MAX as usize {
            bail!("key `camera`: at most {} cameras", u8::MAX);
        }
        self.nt.validate()?;
        self.record.validate()?;
        for (i, c) in self.camera.iter().enumerate() {
            if let Err(e) = c.validate() {
                bail!("key `camera[{i}]`: {e:#}");
            }
        }
        Ok(())
    }

    /// The team key, when one is configured.
    pub fn team_key(&self) -> Option<phil_wire::TeamKey> {
        (!self.team_key.is_empty()).then(|| phil_wire::TeamKey::from_passphrase(&self.team_key))
    }

    /// The EKF settings with the drivetrain geometry taken from `[drive]`
    /// ([`phil_fusion::settings::effective_ekf`]).
    pub fn effective_ekf(&self) -> EkfConfig {
        phil_fusion::settings::effective_ekf(&self.drive, &self.ekf)
    }

    /// The dead-reckoning estimator's parameters
    /// ([`phil_fusion::settings::dead_reckoning_params`]).
    pub fn dead_reckoning_params(&self) -> DeadReckoningParams {
        phil_fusion::settings::dead_reckoning_params(&self.drive, &self.fusion, &self.ekf)
    }
}

/// Instance names end up in iceoryx2 service names, node names and file names.
fn check_instance(name: &str) -> Result<()> {
    let ok_char = |c: char| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.');
    if name.is_empty() || name.len() > 64 || !name.chars().all(ok_char) || name.starts_with('.') {
        bail!(
            "key `instance`: {name:?} is not a valid instance name (1..=64 letters, digits, '_', '-', '.', not starting with '.')"
        );
    }
    Ok(())
}

/// toml's message plus the line it points at.
fn describe_toml_error(text: &str, e: &toml::de::Error) -> String {
    let msg = e.message().trim();
    match e.span() {
        Some(span) => {
            let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
            format!("line {line}: {msg}")
        }
        None => msg.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = include_str!("../../config/phil.toml");

    #[test]
    fn example_file_parses_to_defaults() {
        assert_eq!(Config::from_toml_str(EXAMPLE).unwrap(), Config::default());
    }

    #[test]
    fn imu_calibration_file_is_read_and_checked() {
        use phil_fusion::imu_calibration::ImuCalibration;
        let dir = std::env::temp_dir().join(format!("phil-config-imu-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("imu.toml");
        let mut cal = ImuCalibration::identity();
        cal.gyro.scale = [1.01, 0.99, 1.02];
        std::fs::write(&good, cal.to_toml_string()).unwrap();
        let text = format!("[imu]\ncalibration = {:?}\n", good.display().to_string());
        let config = Config::from_toml_str(&text).unwrap();
        assert_eq!(config.imu.load_calibration().unwrap(), Some(cal.clone()));
        let missing = format!("[imu]\ncalibration = {:?}\n", dir.join("none.toml"));
        let e = format!("{:#}", Config::from_toml_str(&missing).unwrap_err());
        assert!(
            e.contains("imu.calibration") && e.contains("cannot read"),
            "{e}"
        );
        let bad = dir.join("bad.toml");
        std::fs::write(&bad, cal.to_toml_string().replace("1.02", "7.0")).unwrap();
        let e = format!(
            "{:#}",
            Config::from_toml_str(&format!("[imu]\ncalibration = {:?}\n", bad)).unwrap_err()
        );
        assert!(
            e.contains("imu.calibration") && e.contains("gyro.scale"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn empty_file_is_defaults() {
        assert_eq!(Config::from_toml_str("").unwrap(), Config::default());
    }

    #[test]
    fn round_trips_through_toml() {
        let mut c = Config {
            instance: "t-1".into(),
            team: 254,
            ..Default::default()
        };
        c.gateway.bind = "127.0.0.1:6000".parse().unwrap();
        c.drive.track_width_m = 0.55;
        assert_eq!(Config::from_toml_str(&c.to_toml_string()).unwrap(), c);
    }

    #[test]
    fn unknown_key_is_named() {
        let e = Config::from_toml_str("[drive]\ntrack_widht_m = 0.5\n").unwrap_err();
        let s = format!("{e:#}");
        assert!(s.contains("track_widht_m"), "{s}");
    }

    #[test]
    fn bad_value_names_key_and_line() {
        let e = Config::from_toml_str("team = 1\n[gateway]\nbind = \"nope\"\n").unwrap_err();
        let s = format!("{e:#}");
        assert!(s.contains("gateway.bind"), "{s}");
        assert!(s.contains("line 3"), "{s}");
    }

    #[test]
    fn semantic_errors_name_key() {
        let e = Config::from_toml_str("[drive]\ntrack_width_m = -1.0\n").unwrap_err();
        assert!(format!("{e:#}").contains("drive.track_width_m"));
        let e = Config::from_toml_str("instance = \"a/b\"\n").unwrap_err();
        assert!(format!("{e:#}").contains("instance"));
        let e = Config::from_toml_str("team = 30000\n").unwrap_err();
        assert!(format!("{e:#}").contains("team"));
    }

    #[test]
    fn record_errors_name_key() {
        let e = Config::from_toml_str("[record]\nflush_interval_ms = 0\n").unwrap_err();
        assert!(
            format!("{e:#}").contains("record.flush_interval_ms"),
            "{e:#}"
        );
        let e = Config::from_toml_str("[record]\nfiles_kept = 0\n").unwrap_err();
        assert!(format!("{e:#}").contains("record.files_kept"), "{e:#}");
        let e = Config::from_toml_str("[record]\nenabled = true\ndirectory = \"\"\n").unwrap_err();
        assert!(format!("{e:#}").contains("record.directory"), "{e:#}");
    }

    #[test]
    fn missing_file_names_file() {
        let e = Config::from_file("/nonexistent/phil.toml").unwrap_err();
        assert!(format!("{e:#}").contains("/nonexistent/phil.toml"));
    }
}
