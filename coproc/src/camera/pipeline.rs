//! One camera's per-frame work: detect, filter, undistort, solve, sanity-check, and the messages.
//!
//! Decision rules, in order:
//! - two or more field tags: multi-tag PnP, unambiguous; its heading also teaches the gyro offset;
//!   with `floor_constraint` (the default) that solve is refined with the robot held level on the
//!   floor up to the mount's uncertainty (`floor_height_sigma_m`, `floor_level_sigma_rad`), and
//!   the fix is dropped when the floor does not fit (`max_floor_chi2`: a wrong mount);
//! - one tag with a gyro heading available: the gyro-constrained planar solve (robot level on the
//!   floor, yaw prior), which picks the right one of IPPE's two poses;
//! - one tag without gyro: the better IPPE pose, dropped when its ambiguity ratio is too high;
//! - any fix whose reprojection error, robot height, tilt or position is implausible is dropped.
//!
//! Every rejection is counted by reason.

use std::time::Instant;

use anyhow::Result;
use nalgebra::{Isometry3, Matrix3};
use phil_wire::{MAX_FRAME_TAGS, Pose2d, Stamp, TagDetections, VisionFix};
use serde::{Deserialize, Serialize};

use super::detect::{Detection, Detector, DetectorConfig, Rejections, TagFilter};
use super::field::{FieldLayout, MAX_TAG_ID};
use super::frame::Frame;
use super::geometry::{Mount, field_from_camera, isometry_from_pose2d, pose2d_from_isometry};
use super::model::CameraModel;
use super::pose::{self, CameraSolve, TagObservation, planar};
use super::yaw::GyroHeading;

/// Default σ of the camera height the mount gives, m: a rigid mount, measured.
pub const FLOOR_HEIGHT_SIGMA_M: f64 = 0.005;
/// Default σ of the camera roll / pitch the mount gives, rad (0.1°): a rigid mount whose angles
/// were calibrated (e.g. from a multi-tag view at rest); raise it for a robot that rocks.
pub const FLOOR_LEVEL_SIGMA_RAD: f64 = 0.0017;
/// Default floor-consistency gate: χ²(3) at 99.99 % is 21.1; corner noise is not Gaussian.
pub const MAX_FLOOR_CHI2: f64 = 30.0;

/// Pose-solve settings and sanity limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PoseConfig {
    /// Floor on the corner noise behind the covariance, px. The noise itself is estimated from
    /// the solve's residual; the floor keeps a lucky near-zero residual (one tag leaves only two
    /// degrees of freedom) from claiming more than the detector can deliver.
    pub min_corner_sigma_px: f64,
    /// Single tag without gyro: drop the fix when best/second-best reprojection error exceeds
    /// this (PhotonVision advises 0.2).
    pub max_ambiguity: f64,
    /// Drop fixes whose RMS reprojection error exceeds this, px.
    pub max_reprojection_error_px: f64,
    /// Drop 6-DoF fixes that put the robot's origin this far above or below the floor, m.
    pub max_height_error_m: f64,
    /// Drop 6-DoF fixes that tilt the robot more than this, rad.
    pub max_tilt_rad: f64,
    /// Drop fixes more than this outside the field, m.
    pub field_margin_m: f64,
    /// Use the gyro-constrained solve for single-tag frames when a heading is available.
    pub use_gyro: bool,
    /// σ added to the gyro heading (drift and timing over the offset window), rad.
    pub gyro_sigma_rad: f64,
    /// How long offset samples (fused pose, multi-tag fixes) are averaged, s.
    pub gyro_offset_window_s: f64,
    /// Multi-tag fixes teach the gyro offset only when their yaw σ is below this, rad.
    pub learn_offset_max_sigma_rad: f64,
    /// Multi-tag: the published fix comes from the solve with the robot held level on the floor
    /// (its height, roll and pitch known through the mount, up to the two σ below); off = the
    /// free 6-DoF solve.
    pub floor_constraint: bool,
    /// σ of the camera's height as the mount gives it (mount error, suspension), m.
    pub floor_height_sigma_m: f64,
    /// σ of the camera's roll and pitch as the mount gives them (mount error, robot rocking), rad.
    pub floor_level_sigma_rad: f64,
    /// Drop a floor-constrained fix when corners + floor fit worse than the free solve by more
    /// than this (in corner variances; about χ²(3) for a right mount): the mount is wrong.
    pub max_floor_chi2: f64,
}

impl Default for PoseConfig {
    fn default() -> Self {
        Self {
            min_corner_sigma_px: 0.2,
            max_ambiguity: 0.2,
            max_reprojection_error_px: 2.5,
            max_height_error_m: 0.5,
            max_tilt_rad: 0.35,
            field_margin_m: 1.0,
            use_gyro: true,
            gyro_sigma_rad: 0.02,
            gyro_offset_window_s: 30.0,
            learn_offset_max_sigma_rad: 0.02,
            floor_constraint: true,
            floor_height_sigma_m: FLOOR_HEIGHT_SIGMA_M,
            floor_level_sigma_rad: FLOOR_LEVEL_SIGMA_RAD,
            max_floor_chi2: MAX_FLOOR_CHI2,
        }
    }
}

impl PoseConfig {
    pub fn validate(&self) -> Result<()> {
        for (k, v) in [
            ("min_corner_sigma_px", self.min_corner_sigma_px),
            ("max_ambiguity", self.max_ambiguity),
            ("max_reprojection_error_px", self.max_reprojection_error_px),
            ("max_height_error_m", self.max_height_error_m),
            ("max_tilt_rad", self.max_tilt_rad),
            ("field_margin_m", self.field_margin_m),
            ("gyro_sigma_rad", self.gyro_sigma_rad),
            ("gyro_offset_window_s", self.gyro_offset_window_s),
            (
                "learn_offset_max_sigma_rad",
                self.learn_offset_max_sigma_rad,
            ),
            ("floor_height_sigma_m", self.floor_height_sigma_m),
            ("floor_level_sigma_rad", self.floor_level_sigma_rad),
            ("max_floor_chi2", self.max_floor_chi2),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                anyhow::bail!("{k} must be a non-negative number");
            }
        }
        if self.gyro_sigma_rad <= 0.0 {
            anyhow::bail!("gyro_sigma_rad must be positive");
        }
        if self.floor_height_sigma_m <= 0.0 || self.floor_level_sigma_rad <= 0.0 {
            anyhow::bail!("floor_height_sigma_m and floor_level_sigma_rad must be positive");
        }
        Ok(())
    }
}

/// Frames with tags that gave no fix, by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FixRejections {
    /// A corner could not be undistorted (outside the calibrated lens model).
    pub undistort: u64,
    /// The solver found no usable pose (degenerate geometry).
    pub solve: u64,
    /// Single tag, no gyro, ambiguity above the limit.
    pub ambiguous: u64,
    pub reprojection: u64,
    /// Robot off the floor, tilted, or off the field.
    pub implausible: u64,
    /// Multi-tag corners do not fit a level robot at the mount's height: the mount is wrong.
    pub floor: u64,
}

/// Why one frame with tags gave no fix.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reject {
    Undistort,
    Solve,
    Ambiguous,
    Reprojection,
    Implausible,
    Floor,
}

impl FixRejections {
    pub fn count(&mut self, r: Reject) {
        match r {
            Reject::Undistort => self.undistort += 1,
            Reject::Solve => self.solve += 1,
            Reject::Ambiguous => self.ambiguous += 1,
            Reject::Reprojection => self.reprojection += 1,
            Reject::Implausible => self.implausible += 1,
            Reject::Floor => self.floor += 1,
        }
    }

    pub fn total(&self) -> u64 {
        self.undistort
            + self.solve
            + self.ambiguous
            + self.reprojection
            + self.implausible
            + self.floor
    }
}

/// Running totals of one camera.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    pub frames: u64,
    pub frames_with_tags: u64,
    pub tags_accepted: u64,
    pub tags_rejected: Rejections,
    pub fixes: u64,
    pub multi_tag_fixes: u64,
    pub gyro_fixes: u64,
    pub fixes_rejected: FixRejections,
}

/// The pose part of a frame's result.
#[derive(Clone, Copy, Debug)]
pub struct Fix {
    pub vision: VisionFix,
    /// Optical-frame camera pose in the field.
    pub field_from_optical: Isometry3<f64>,
    pub reprojection_error_px: f64,
    /// The single-tag ambiguity was settled by the gyro-constrained solve.
    pub used_gyro: bool,
}

/// Everything one frame produced.
#[derive(Clone, Debug, Default)]
pub struct FrameResult {
    pub accepted: Vec<Detection>,
    pub rejected: Rejections,
    pub fix: Option<Fix>,
    /// The 6-DoF solve, when one ran (also for frames whose fix was then rejected).
    pub solve: Option<CameraSolve>,
    pub detect_us: u64,
    pub solve_us: u64,
}

/// A robot pose one solve strategy produced, before [`Pipeline::check`] and before it becomes a
/// [`Fix`].
struct Candidate {
    pose: Pose2d,
    covariance: Matrix3<f64>,
    optical: Optical,
    rms_px: f64,
    used_gyro: bool,
    /// The 6-DoF robot pose, whose height and tilt are checked (the free solve only).
    field_from_robot: Option<Isometry3<f64>>,
    /// Floor-constrained: how much worse corners + floor fit than the free solve.
    floor_chi2_increase: Option<f64>,
}

/// Where a candidate's optical-frame camera pose comes from.
enum Optical {
    /// The solve gave it.
    Solved(Isometry3<f64>),
    /// Through the mount from the planar robot pose (the gyro-constrained solve).
    FromRobotPose,
}

/// Static description of one camera for the pipeline.
pub struct Pipeline {
    pub camera_id: u8,
    detector: Detector,
    filter: TagFilter,
    model: CameraModel,
    /// The tag map the fixes are solved against; `None` maps a space: every 36h11 tag is
    /// listed with its corners (for a recording and `phil-map`), and no fix is solved.
    field: Option<FieldLayout>,
    mount: Mount,
    tag_size_m: f64,
    cfg: PoseConfig,
    pub counters: Counters,
}

impl Pipeline {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        camera_id: u8,
        detector: &DetectorConfig,
        model: CameraModel,
        field: FieldLayout,
        mount: Mount,
        tag_size_m: f64,
        cfg: PoseConfig,
    ) -> Result<Self> {
        Self::build(
            camera_id,
            detector,
            model,
            Some(field),
            mount,
            tag_size_m,
            cfg,
        )
    }

    /// A pipeline without a tag map (mapping a practice space): it detects and lists every
    /// AprilTag 36h11 tag, and solves no fix.
    pub fn without_map(
        camera_id: u8,
        detector: &DetectorConfig,
        model: CameraModel,
        mount: Mount,
        tag_size_m: f64,
        cfg: PoseConfig,
    ) -> Result<Self> {
        Self::build(camera_id, detector, model, None, mount, tag_size_m, cfg)
    }

    #[allow(clippy::too_many_arguments)]
    fn build(
        camera_id: u8,
        detector: &DetectorConfig,
        model: CameraModel,
        field: Option<FieldLayout>,
        mount: Mount,
        tag_size_m: f64,
        cfg: PoseConfig,
    ) -> Result<Self> {
        model.validate()?;
        cfg.validate()?;
        if !(tag_size_m.is_finite() && tag_size_m > 0.0) {
            anyhow::bail!("tag_size_m must be a positive number of metres");
        }
        let filter = match &field {
            Some(f) => TagFilter::new(detector, f.tags.iter().map(|t| t.id)),
            None => TagFilter::new(detector, 0..=MAX_TAG_ID),
        };
        let mut tag_detector = Detector::new(detector)?;
        tag_detector.set_lens(Some(model));
        Ok(Self {
            camera_id,
            detector: tag_detector,
            filter,
            model,
            field,
            mount,
            tag_size_m,
            cfg,
            counters: Counters::default(),
        })
    }

    pub fn model(&self) -> &CameraModel {
        &self.model
    }

    /// The tag map, or `None` when mapping.
    pub fn field(&self) -> Option<&FieldLayout> {
        self.field.as_ref()
    }

    pub fn mount(&self) -> &Mount {
        &self.mount
    }

    pub fn pose_config(&self) -> &PoseConfig {
        &self.cfg
    }

    /// Detects and solves one frame. `heading` (the gyro) is used for single-tag frames and
    /// learns its offset from multi-tag ones.
    pub fn process(
        &mut self,
        frame: &Frame,
        heading: Option<&mut GyroHeading>,
    ) -> Result<FrameResult> {
        let t0 = Instant::now();
        let raw = self
            .detector
            .detect(frame.width, frame.height, &frame.data)?;
        let mut out = FrameResult::default();
        out.accepted = self.filter.apply(&raw, &mut out.rejected);
        out.detect_us = t0.elapsed().as_micros() as u64;
        self.counters.frames += 1;
        self.counters.tags_rejected.add(&out.rejected);
        self.counters.tags_accepted += out.accepted.len() as u64;
        if out.accepted.is_empty() {
            return Ok(out);
        }
        self.counters.frames_with_tags += 1;
        if self.field.is_none() {
            // Mapping: the corners are the product; there is nothing to solve against.
            return Ok(out);
        }
        let t1 = Instant::now();
        let (solve, result) = self.solve_accepted(frame.exposure, &out.accepted, heading);
        out.solve_us = t1.elapsed().as_micros() as u64;
        out.solve = solve;
        out.fix = result.ok();
        Ok(out)
    }

    /// The solve of a frame's accepted detections (exposed at `exposure`), counted, and a
    /// multi-tag fix taught to `heading`: [`Pipeline::process`] after detection. Public so a
    /// replay can solve recorded detections against another map exactly as live.
    pub fn solve_accepted(
        &mut self,
        exposure: Stamp,
        accepted: &[Detection],
        mut heading: Option<&mut GyroHeading>,
    ) -> (Option<CameraSolve>, Result<Fix, Reject>) {
        let (solve, result) = self.solve(exposure, accepted, heading.as_deref_mut());
        match &result {
            Ok(fix) => {
                self.counters.fixes += 1;
                self.counters.multi_tag_fixes += (fix.vision.tags_used >= 2) as u64;
                self.counters.gyro_fixes += fix.used_gyro as u64;
                if fix.vision.tags_used >= 2
                    && let Some(h) = heading
                {
                    let yaw_sigma = fix.vision.covariance[8].sqrt();
                    if yaw_sigma <= self.cfg.learn_offset_max_sigma_rad {
                        h.on_fix(exposure.t_us, fix.vision.pose.yaw_rad, yaw_sigma);
                    }
                }
            }
            Err(reason) => self.counters.fixes_rejected.count(*reason),
        }
        (solve, result)
    }

    /// The 6-DoF solve (when one ran) and the fix, or why there is none: one of three strategies
    /// (the module's decision rules), then one plausibility check ([`Pipeline::check`]).
    fn solve(
        &self,
        stamp: Stamp,
        accepted: &[Detection],
        heading: Option<&mut GyroHeading>,
    ) -> (Option<CameraSolve>, Result<Fix, Reject>) {
        let obs = match self.observations(accepted) {
            Ok(obs) => obs,
            Err(reason) => return (None, Err(reason)),
        };
        let Some(solve) = pose::solve(
            &obs,
            self.tag_size_m,
            self.focal(),
            self.cfg.min_corner_sigma_px,
        ) else {
            return (None, Err(Reject::Solve));
        };
        let gyro = match heading {
            Some(h) if solve.tags_used == 1 && self.cfg.use_gyro => h.field_yaw_at(stamp.t_us),
            _ => None,
        };
        let candidate = match gyro {
            // Single tag with a gyro heading: the constrained solve settles the ambiguity.
            Some((yaw_rad, sigma_rad)) => {
                let prior = planar::YawPrior { yaw_rad, sigma_rad };
                self.single_tag_with_gyro(&obs, &solve, prior)
                    .and_then(|c| self.check(c))
            }
            None => self
                .free(&solve)
                .and_then(|c| self.check(c))
                .and_then(|free| {
                    if self.cfg.floor_constraint && solve.tags_used >= 2 {
                        self.multi_tag_on_floor(&obs, &solve)
                            .and_then(|c| self.check(c))
                    } else {
                        Ok(free)
                    }
                }),
        };
        let fix = candidate.map(|c| self.fix(stamp, &solve, c));
        (Some(solve), fix)
    }

    /// The accepted field tags' corners, undistorted to normalized image coordinates.
    fn observations(&self, accepted: &[Detection]) -> Result<Vec<TagObservation>, Reject> {
        let mut obs = Vec::with_capacity(accepted.len());
        for d in accepted {
            let Some(tag) = self.field.as_ref().and_then(|f| f.tag(d.id)) else {
                continue;
            };
            let mut corners = [[0.0; 2]; 4];
            let mut ok = true;
            for (c, px) in corners.iter_mut().zip(&d.corners_px) {
                match self.model.undistort(*px) {
                    Some(n) => *c = n,
                    None => ok = false,
                }
            }
            if !ok {
                return Err(Reject::Undistort);
            }
            obs.push(TagObservation {
                id: d.id,
                corners_norm: corners,
                field_from_tag: tag.field_from_tag,
            });
        }
        Ok(obs)
    }

    fn focal(&self) -> [f64; 2] {
        [self.model.fx_px, self.model.fy_px]
    }

    /// One tag and a gyro heading: the planar solve (robot level on the floor, yaw prior), from
    /// both of IPPE's poses.
    fn single_tag_with_gyro(
        &self,
        obs: &[TagObservation],
        solve: &CameraSolve,
        prior: planar::YawPrior,
    ) -> Result<Candidate, Reject> {
        let (points, norm) = pose::flatten(obs, self.tag_size_m);
        let mut starts = vec![self.robot_pose2d(&solve.optical_from_field)];
        if let Some(alt) = &solve.alternative {
            starts.push(self.robot_pose2d(alt));
        }
        let p = planar::solve(
            &points,
            &norm,
            self.focal(),
            &self.mount,
            prior,
            &starts,
            self.cfg.min_corner_sigma_px,
        )
        .ok_or(Reject::Solve)?;
        Ok(Candidate {
            pose: p.pose,
            covariance: p.covariance,
            optical: Optical::FromRobotPose,
            rms_px: p.rms_px,
            used_gyro: true,
            field_from_robot: None,
            floor_chi2_increase: None,
        })
    }

    /// The free 6-DoF solve: IPPE's better pose for one tag (dropped when ambiguous), multi-tag
    /// PnP for more.
    fn free(&self, solve: &CameraSolve) -> Result<Candidate, Reject> {
        if solve.tags_used == 1 && solve.ambiguity > self.cfg.max_ambiguity {
            return Err(Reject::Ambiguous);
        }
        let field_from_optical = solve.field_from_optical();
        let (pose, covariance) =
            pose::robot_pose(&solve.optical_from_field, &solve.covariance, &self.mount);
        Ok(Candidate {
            pose,
            covariance,
            optical: Optical::Solved(field_from_optical),
            rms_px: solve.rms_px,
            used_gyro: false,
            field_from_robot: Some(self.mount.field_from_robot(&field_from_optical)),
            floor_chi2_increase: None,
        })
    }

    /// Two or more tags, refined with the robot held level on the floor up to the mount's
    /// uncertainty.
    fn multi_tag_on_floor(
        &self,
        obs: &[TagObservation],
        solve: &CameraSolve,
    ) -> Result<Candidate, Reject> {
        let sigmas = pose::FloorSigmas {
            height_m: self.cfg.floor_height_sigma_m,
            level_rad: self.cfg.floor_level_sigma_rad,
        };
        let floor = pose::solve_on_floor(
            obs,
            self.tag_size_m,
            self.focal(),
            solve,
            &self.mount,
            sigmas,
        )
        .ok_or(Reject::Solve)?;
        let (pose, covariance) =
            pose::robot_pose(&floor.optical_from_field, &floor.covariance, &self.mount);
        Ok(Candidate {
            pose,
            covariance,
            optical: Optical::Solved(floor.optical_from_field.inverse()),
            rms_px: floor.rms_px,
            used_gyro: false,
            field_from_robot: None,
            floor_chi2_increase: Some(floor.chi2_increase),
        })
    }

    /// The one plausibility check every strategy's pose goes through, in this order:
    /// reprojection error, the floor's fit (floor-constrained only), the robot's height and tilt
    /// (6-DoF only), then on the field with finite numbers.
    fn check(&self, c: Candidate) -> Result<Candidate, Reject> {
        if c.rms_px > self.cfg.max_reprojection_error_px {
            return Err(Reject::Reprojection);
        }
        if c.floor_chi2_increase
            .is_some_and(|chi2| chi2 > self.cfg.max_floor_chi2)
        {
            return Err(Reject::Floor);
        }
        if let Some(robot) = &c.field_from_robot {
            let up = robot.rotation * nalgebra::Vector3::z();
            let tilt = up.z.clamp(-1.0, 1.0).acos();
            if robot.translation.z.abs() > self.cfg.max_height_error_m
                || tilt > self.cfg.max_tilt_rad
            {
                return Err(Reject::Implausible);
            }
        }
        if !self
            .field
            .as_ref()
            .is_some_and(|f| f.on_field(c.pose.x_m, c.pose.y_m, self.cfg.field_margin_m))
            || !c.pose.is_finite()
            || !c.covariance.iter().all(|v| v.is_finite())
        {
            return Err(Reject::Implausible);
        }
        Ok(c)
    }

    /// A checked candidate as the fix fusion gets.
    fn fix(&self, stamp: Stamp, solve: &CameraSolve, c: Candidate) -> Fix {
        let mut covariance = [0.0; 9];
        for r in 0..3 {
            for col in 0..3 {
                covariance[3 * r + col] = c.covariance[(r, col)];
            }
        }
        let field_from_optical = match c.optical {
            Optical::Solved(field_from_optical) => field_from_optical,
            Optical::FromRobotPose => self
                .mount
                .field_from_optical(&isometry_from_pose2d(&c.pose)),
        };
        Fix {
            vision: VisionFix {
                stamp,
                camera_id: self.camera_id,
                tags_used: solve.tags_used.min(u8::MAX as usize) as u8,
                pose: c.pose,
                covariance,
                ambiguity: solve.ambiguity,
            },
            field_from_optical,
            reprojection_error_px: c.rms_px,
            used_gyro: c.used_gyro,
        }
    }

    fn robot_pose2d(&self, optical_from_field: &Isometry3<f64>) -> Pose2d {
        pose2d_from_isometry(&self.mount.field_from_robot(&optical_from_field.inverse()))
    }

    /// The per-frame record for iceoryx2.
    /// The accepted detections a [`Pipeline::message`] lists (its inverse, for replays).
    pub fn detections_of(m: &TagDetections) -> Vec<Detection> {
        (0..(m.count as usize).min(MAX_FRAME_TAGS))
            .map(|i| Detection {
                id: m.ids[i],
                hamming: m.hamming[i],
                decision_margin: m.margin[i],
                corners_px: m.corners_px[i],
            })
            .collect()
    }

    pub fn message(
        &self,
        frame: &Frame,
        r: &FrameResult,
        published_coproc_us: u64,
    ) -> TagDetections {
        let mut m = TagDetections {
            stamp: frame.exposure,
            published_coproc_us,
            frame_seq: frame.seq as u32,
            camera_id: self.camera_id,
            count: r.accepted.len().min(MAX_FRAME_TAGS) as u8,
            overflow: r.accepted.len().saturating_sub(MAX_FRAME_TAGS).min(255) as u8,
            rejected: r.rejected.total().min(255) as u8,
            ..Default::default()
        };
        for (i, d) in r.accepted.iter().take(MAX_FRAME_TAGS).enumerate() {
            m.ids[i] = d.id;
            m.hamming[i] = d.hamming;
            m.margin[i] = d.decision_margin;
            m.corners_px[i] = d.corners_px;
        }
        if let Some(f) = &r.fix {
            m.has_fix = true;
            m.fix = f.vision;
            let cam = field_from_camera(&f.field_from_optical);
            let t = cam.translation.vector;
            let q = cam.rotation;
            m.camera_position_m = [t.x, t.y, t.z];
            m.camera_quaternion = [q.w, q.i, q.j, q.k];
            m.reprojection_error_px = f.reprojection_error_px;
        }
        m
    }
}
