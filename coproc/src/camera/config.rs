//! One `[[camera]]` entry of the service config, and turning it into a ready pipeline and source.

use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use phil_wire::Pose2d;
use serde::{Deserialize, Serialize};

use super::calib;
use super::detect::DetectorConfig;
use super::field::FieldLayout;
use super::geometry::Mount;
use super::model::CameraModel;
use super::pipeline::{Pipeline, PoseConfig};
use super::render::{Imaging, Renderer, Scene};
use super::sim_truth::TruthSubscriber;
use super::source::files::FilesSource;
use super::source::synthetic::{SyntheticSource, Truth};
use super::source::v4l2::{PixelFormat, V4l2Settings, V4l2Source};
use super::source::{FrameSource, Opener, Reopening};

/// Where a camera's frames come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceKind {
    /// A V4L2 device (`device` = its path).
    #[default]
    V4l2,
    /// Recorded PNG / PGM frames (`device` = a file or a directory).
    Files,
    /// The synthetic renderer (truth from `sim/truth`, or `synthetic.fixed_robot_pose`).
    Synthetic,
}

/// The synthetic camera's scene and sensor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SyntheticConfig {
    /// Render from this robot pose `[x_m, y_m, yaw_rad]` instead of the simulator's truth.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fixed_robot_pose: Option<[f64; 3]>,
    /// Horizontal field of view when no calibration file is given, degrees.
    pub hfov_deg: f64,
    pub blur_sigma_px: f64,
    pub read_noise_dn: f64,
    pub exposure_gain: f64,
    pub seed: u64,
    /// The tags the synthetic camera renders (a built-in field or a layout file): the world as
    /// it really is, which may differ from the map in `field` (a practice space being mapped, a
    /// built map with its errors). Empty: the camera's `field`.
    #[serde(skip_serializing_if = "String::is_empty")]
    pub world: String,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        Self {
            fixed_robot_pose: None,
            hfov_deg: 70.0,
            blur_sigma_px: 0.5,
            read_noise_dn: 2.0,
            exposure_gain: 1.0,
            seed: 1,
            world: String::new(),
        }
    }
}

/// One camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// For logs; defaults to `camera<index>`.
    pub name: String,
    pub source: SourceKind,
    /// v4l2: device path; files: a file or directory; synthetic: unused.
    pub device: String,
    pub width_px: u32,
    pub height_px: u32,
    /// Frames per second requested (v4l2), played (files; 0 = as fast as possible) or rendered.
    pub fps: f64,
    /// v4l2: `auto` (GREY, else YUYV, else MJPG), `GREY`, `YUYV` or `MJPG`.
    pub pixel_format: String,
    /// v4l2: fixed exposure time; absent = the camera's auto exposure.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub exposure_us: Option<u32>,
    /// v4l2: sensor gain in the driver's units; absent = unchanged.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gain: Option<i64>,
    /// files: start again after the last file.
    pub loop_files: bool,
    /// OpenCV YAML or PhotonVision JSON calibration; may be empty only for `synthetic` (an
    /// ideal lens of `synthetic.hfov_deg`). Scaled if calibrated at another resolution of the
    /// same aspect ratio.
    pub calibration: String,
    /// A built-in field (`2026-welded`, `2026-andymark`, `2025-welded`, `2025-andymark`, `2024`)
    /// or a WPILib field layout JSON file, or [`NO_MAP`]: a space without a map, where the
    /// camera lists every tag it sees with its corners (to record and build a map with
    /// `phil-map`) and sends no fixes.
    pub field: String,
    /// Black-square size of the field's tags.
    pub tag_size_m: f64,
    /// Camera position in the robot frame (x forward, y left, z up from the floor).
    pub mount_translation_m: [f64; 3],
    /// Camera orientation in the robot frame: WPILib `Rotation3d(roll, pitch, yaw)`; a camera
    /// tilted *up* has a negative pitch.
    pub mount_rotation_rad: [f64; 3],
    pub detector: DetectorConfig,
    pub pose: PoseConfig,
    pub synthetic: SyntheticConfig,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            name: String::new(),
            source: SourceKind::V4l2,
            device: "/dev/video0".into(),
            width_px: 640,
            height_px: 480,
            fps: 60.0,
            pixel_format: "auto".into(),
            exposure_us: None,
            gain: None,
            loop_files: false,
            calibration: String::new(),
            field: "2026-welded".into(),
            tag_size_m: 0.1651,
            mount_translation_m: [0.0, 0.0, 0.5],
            mount_rotation_rad: [0.0, 0.0, 0.0],
            detector: DetectorConfig::default(),
            pose: PoseConfig::default(),
            synthetic: SyntheticConfig::default(),
        }
    }
}

/// The `field` value of a camera in a space without a map.
pub const NO_MAP: &str = "none";

/// Everything loaded from files for one camera: what the pipeline and the source need.
pub struct Loaded {
    pub name: String,
    pub model: CameraModel,
    /// `None` for [`NO_MAP`].
    pub field: Option<FieldLayout>,
    /// What a synthetic camera renders: `synthetic.world`, else the field.
    pub world: Option<FieldLayout>,
    pub mount: Mount,
}

impl CameraConfig {
    /// Checks that need no files; errors name the key relative to the entry.
    pub fn validate(&self) -> Result<()> {
        if !(self.fps.is_finite() && self.fps >= 0.0 && self.fps <= 1000.0) {
            bail!("fps must be 0..=1000");
        }
        if self.source != SourceKind::Files && self.fps == 0.0 {
            bail!("fps must be positive for a {:?} source", self.source);
        }
        super::frame::check_size(self.width_px, self.height_px).context("width_px / height_px")?;
        PixelFormat::parse(&self.pixel_format).context("pixel_format")?;
        if !(self.tag_size_m.is_finite() && self.tag_size_m > 0.0 && self.tag_size_m < 2.0) {
            bail!("tag_size_m must be a positive number of metres");
        }
        if self
            .mount_translation_m
            .iter()
            .chain(&self.mount_rotation_rad)
            .any(|v| !v.is_finite())
        {
            bail!("mount_translation_m / mount_rotation_rad must be finite numbers");
        }
        if self.source != SourceKind::Synthetic && self.calibration.is_empty() {
            bail!(
                "calibration: a calibration file is required for a {:?} camera",
                self.source
            );
        }
        if matches!(self.source, SourceKind::V4l2 | SourceKind::Files) && self.device.is_empty() {
            bail!("device must name a device or path");
        }
        let s = &self.synthetic;
        if !(s.hfov_deg.is_finite() && s.hfov_deg > 1.0 && s.hfov_deg < 170.0) {
            bail!("synthetic.hfov_deg must be 1..170");
        }
        for (k, v) in [
            ("blur_sigma_px", s.blur_sigma_px),
            ("read_noise_dn", s.read_noise_dn),
            ("exposure_gain", s.exposure_gain),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                bail!("synthetic.{k} must be a non-negative number");
            }
        }
        if self.source == SourceKind::Synthetic && self.field == NO_MAP && s.world.is_empty() {
            bail!(
                "synthetic.world: a synthetic camera with field = {NO_MAP:?} needs the layout it \
                 renders"
            );
        }
        if let Some(p) = s.fixed_robot_pose
            && p.iter().any(|v| !v.is_finite())
        {
            bail!("synthetic.fixed_robot_pose must be finite numbers");
        }
        self.detector.validate().context("detector")?;
        self.pose.validate().context("pose")?;
        Ok(())
    }

    /// Reads the calibration and field files and builds the mount.
    pub fn load(&self, index: usize) -> Result<Loaded> {
        let model = if self.calibration.is_empty() {
            CameraModel::ideal(
                self.width_px,
                self.height_px,
                self.synthetic.hfov_deg.to_radians(),
            )
        } else {
            calib::load(Path::new(&self.calibration))?
                .scaled_to(self.width_px, self.height_px)
                .with_context(|| format!("calibration {}", self.calibration))?
        };
        let field = if self.field == NO_MAP {
            None
        } else {
            Some(FieldLayout::resolve(&self.field).context("field")?)
        };
        let world = match (self.source, self.synthetic.world.as_str()) {
            (SourceKind::Synthetic, "") => field.clone(),
            (SourceKind::Synthetic, w) => Some(FieldLayout::resolve(w).context("synthetic.world")?),
            _ => None,
        };
        Ok(Loaded {
            name: if self.name.is_empty() {
                format!("camera{index}")
            } else {
                self.name.clone()
            },
            model,
            field,
            world,
            mount: Mount::new(self.mount_translation_m, self.mount_rotation_rad),
        })
    }

    /// The detection pipeline for this camera.
    pub fn pipeline(&self, index: usize, loaded: &Loaded) -> Result<Pipeline> {
        let camera_id = index.min(u8::MAX as usize) as u8;
        match &loaded.field {
            Some(field) => Pipeline::new(
                camera_id,
                &self.detector,
                loaded.model,
                field.clone(),
                loaded.mount,
                self.tag_size_m,
                self.pose.clone(),
            ),
            None => Pipeline::without_map(
                camera_id,
                &self.detector,
                loaded.model,
                loaded.mount,
                self.tag_size_m,
                self.pose.clone(),
            ),
        }
    }

    /// Opens this camera's source; called (again after each failure) on the capture thread, so
    /// iceoryx2 ports a source needs live there. Wrap it in [`Reopening`].
    pub fn opener(&self, instance: &str, index: usize, loaded: &Loaded) -> Result<Opener> {
        let cfg = self.clone();
        let instance = instance.to_string();
        let model = loaded.model;
        let world = loaded.world.clone();
        let mount = loaded.mount;
        let open: Opener = match self.source {
            SourceKind::V4l2 => {
                let settings = V4l2Settings {
                    device: cfg.device.clone(),
                    width_px: cfg.width_px,
                    height_px: cfg.height_px,
                    fps: cfg.fps,
                    format: PixelFormat::parse(&cfg.pixel_format)?,
                    exposure_us: cfg.exposure_us,
                    gain: cfg.gain,
                };
                Box::new(move || {
                    let s = V4l2Source::open(&settings)?;
                    Ok(Box::new(s) as Box<dyn FrameSource>)
                })
            }
            SourceKind::Files => Box::new(move || {
                let s = FilesSource::open(Path::new(&cfg.device), cfg.fps, cfg.loop_files)?;
                Ok(Box::new(s) as Box<dyn FrameSource>)
            }),
            SourceKind::Synthetic => Box::new(move || {
                let renderer = Renderer::new(model, cfg.synthetic.seed);
                let world = world
                    .as_ref()
                    .context("a synthetic camera needs a world to render (synthetic.world)")?;
                let scene = Scene::field(world, cfg.tag_size_m)?;
                let s = &cfg.synthetic;
                let imaging = Imaging {
                    blur_sigma_px: s.blur_sigma_px,
                    read_noise_dn: s.read_noise_dn,
                    exposure_gain: s.exposure_gain,
                    seed: s.seed,
                    ..Imaging::default()
                };
                let truth = match s.fixed_robot_pose {
                    Some([x, y, yaw]) => Truth::Fixed(Pose2d::new(x, y, yaw)),
                    None => Truth::Stream(TruthSubscriber::new(
                        &instance,
                        &format!("camera-{index}-truth"),
                    )?),
                };
                Ok(Box::new(SyntheticSource::new(
                    renderer, scene, mount, imaging, truth, cfg.fps,
                )) as Box<dyn FrameSource>)
            }),
        };
        Ok(open)
    }

    /// [`Self::opener`] wrapped to re-open after failures: 0.25 s, doubling to 5 s.
    pub fn reopening(opener: Opener) -> Reopening {
        Reopening::new(opener, Duration::from_millis(250), Duration::from_secs(5))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn synthetic(field: &str, world: &str) -> CameraConfig {
        let mut c = CameraConfig {
            source: SourceKind::Synthetic,
            field: field.into(),
            ..CameraConfig::default()
        };
        c.synthetic.world = world.into();
        c
    }

    #[test]
    fn a_space_without_a_map_renders_its_world_and_loads_no_field() {
        let err = synthetic(NO_MAP, "").validate().unwrap_err();
        assert!(format!("{err:#}").contains("synthetic.world"), "{err:#}");

        let c = synthetic(NO_MAP, "2024");
        c.validate().unwrap();
        let loaded = c.load(0).unwrap();
        assert!(loaded.field.is_none());
        assert_eq!(loaded.world.as_ref().unwrap().tags.len(), 16);
        assert!(c.pipeline(0, &loaded).unwrap().field().is_none());

        // By default a synthetic camera renders the map it localizes on.
        let loaded = synthetic("2024", "").load(0).unwrap();
        assert_eq!(loaded.field.as_ref().unwrap().tags.len(), 16);
        assert_eq!(loaded.world.unwrap().tags.len(), 16);

        let err = synthetic(NO_MAP, "/nonexistent/room.json")
            .load(0)
            .err()
            .unwrap();
        assert!(format!("{err:#}").contains("synthetic.world"), "{err:#}");
    }
}
