//! The synthetic camera: at the configured frame rate, renders what this camera (its lens, its
//! mount) would see from the robot's true pose — the simulator's, read from `sim/truth`, or a
//! fixed pose — with sensor noise and blur, and stamps the frame with the truth's time, so the
//! real detection and pose pipeline runs on it exactly as on a live camera.

use std::time::{Duration, Instant};

use phil_wire::{Pose2d, Stamp};

use super::{FrameSource, SourceError};
use crate::camera::frame::Frame;
use crate::camera::geometry::{Mount, isometry_from_pose2d};
use crate::camera::render::{Imaging, Renderer, Scene};
use crate::camera::sim_truth::TruthSubscriber;
use crate::runtime::clock::monotonic_us;

/// Where the robot is.
pub enum Truth {
    /// Always here; frames are stamped with the render time.
    Fixed(Pose2d),
    /// The simulator's truth stream; frames are stamped with the truth sample's time.
    Stream(TruthSubscriber),
}

/// Truth older than this is not rendered (the simulator paused or stopped).
const STALE_US: u64 = 250_000;

pub struct SyntheticSource {
    renderer: Renderer,
    scene: Scene,
    mount: Mount,
    imaging: Imaging,
    truth: Truth,
    period: Duration,
    next_due: Instant,
    seq: u64,
    last_truth_us: Option<u64>,
    describe: String,
}

impl SyntheticSource {
    pub fn new(
        renderer: Renderer,
        scene: Scene,
        mount: Mount,
        imaging: Imaging,
        truth: Truth,
        fps: f64,
    ) -> Self {
        let m = renderer.model();
        let describe = format!(
            "synthetic {}x{} at {fps:.0} fps, {} surfaces, truth {}",
            m.width_px,
            m.height_px,
            scene.surfaces.len(),
            match &truth {
                Truth::Fixed(p) => format!(
                    "fixed at ({:.2}, {:.2}, {:.2} rad)",
                    p.x_m, p.y_m, p.yaw_rad
                ),
                Truth::Stream(_) => "from sim/truth".to_string(),
            }
        );
        Self {
            renderer,
            scene,
            mount,
            imaging,
            truth,
            period: Duration::from_secs_f64(1.0 / fps.max(0.1)),
            next_due: Instant::now(),
            seq: 0,
            last_truth_us: None,
            describe,
        }
    }
}

impl FrameSource for SyntheticSource {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let now = Instant::now();
        if now < self.next_due {
            std::thread::sleep(self.next_due - now);
        }
        // A slow render does not make frames pile up: skip to the next slot instead.
        self.next_due = (self.next_due + self.period).max(Instant::now());
        let (t_us, pose) = match &mut self.truth {
            Truth::Fixed(p) => (monotonic_us(), *p),
            Truth::Stream(sub) => {
                let Some((t, p)) = sub.latest() else {
                    return Ok(None);
                };
                // Nothing new, or the simulator went quiet: no frame (a camera sees nothing new
                // either, but rendering the same instant twice would fake a second exposure).
                if self.last_truth_us == Some(t) || monotonic_us().saturating_sub(t) > STALE_US {
                    return Ok(None);
                }
                (t, p)
            }
        };
        self.last_truth_us = Some(t_us);
        let cam = self.mount.field_from_optical(&isometry_from_pose2d(&pose));
        let mut imaging = self.imaging.clone();
        imaging.seed = self.imaging.seed.wrapping_add(self.seq);
        let r = self.renderer.render(&self.scene, &cam, &imaging);
        let frame = Frame::new(r.width, r.height, r.luma, Stamp::coproc(t_us), self.seq)
            .map_err(|e| SourceError::BadFrame(format!("{e:#}")))?;
        self.seq += 1;
        Ok(Some(frame))
    }

    fn describe(&self) -> String {
        self.describe.clone()
    }
}
