//! `phil-demo --practice-space`: a team's practice space, which nobody surveyed.
//!
//! The room is `phil_map::practice`'s (tags taped at random heights and yaws on four walls and
//! on carts); phil is not told where they are. The demo:
//!
//! 1. drives a 60 s **mapping lap** with the service's synthetic cameras rendering the room
//!    (`synthetic.world`) but localizing on no map (`field = "none"`: they list every tag's
//!    corners and send no fixes), **recording** everything;
//! 2. **builds the map** from that recording with `phil-map`'s code, in the gauge robot code
//!    gives it: its `SetPose` at the start;
//! 3. drives the **match** localizing on the built map, and the same match (same seed and
//!    course) on the true map, and reports the map's error and both matches' pose errors
//!    against truth;
//! 4. replays the true-map match's recording with its frames solved against each map
//!    ([`crate::paired`]): the **paired** comparison, where only the map differs (two live
//!    drives also differ in every frame's timing, which alone moves the RMSE by ±30 %).
//!
//! The robot faces the nearest wall (its front camera reads the wall's tags at 1–3 m) and a
//! rear camera looks into the room (carts, the far walls); both 640×480 with a 70° lens.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use phil_camera_model::field::{FieldLayout, FieldTag};
use phil_map::practice::{PracticeConfig, PracticeSpace};
use phil_map::{Gauge, MapOptions, MapResult, build_map, output};
use phil_tools_common::stats::{percentile, rms};
use phil_wire::Pose2d;
use serde_json::json;

use super::Results;
use crate::paired::Paired;
use crate::sim::{Course, SimConfig, Waypoint};

/// How long the mapping lap is.
pub const MAPPING_LAP_S: f64 = 60.0;

/// The room and where its files are.
pub struct Space {
    pub room: PracticeSpace,
    /// The true tag layout (what the synthetic cameras render), `room.json`.
    pub room_path: PathBuf,
    /// Scratch directory: the room, the recording, the built map and its plot.
    pub dir: PathBuf,
}

impl Space {
    /// The room of `seed`, written to a fresh scratch directory.
    pub fn new(seed: u64) -> Result<Self> {
        // Rendered, a tag taped over another hides it: no lap could map it, but a match would
        // glimpse it on the true map. Taped 1.5 tag sizes apart, as a team would.
        let tag_size_m = PracticeConfig::default().tag_size_m;
        let room = PracticeSpace::generate(&PracticeConfig {
            seed,
            min_tag_gap_m: 1.5 * tag_size_m,
            ..PracticeConfig::default()
        });
        let dir =
            std::env::temp_dir().join(format!("phil-practice-space-{}-{seed}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let tags = room
            .tags
            .iter()
            .map(|(&id, &field_from_tag)| FieldTag {
                id: id as u16,
                field_from_tag,
            })
            .collect();
        let layout = FieldLayout::new(room.config.length_m, room.config.width_m, tags)?;
        let room_path = dir.join("room.json");
        write_json(&room_path, &layout.to_json())?;
        Ok(Self {
            room,
            room_path,
            dir,
        })
    }

    fn size(&self) -> (f64, f64) {
        (self.room.config.length_m, self.room.config.width_m)
    }

    /// The simulated robot for the room: it keeps its front on the nearest wall (aim points far
    /// beyond each wall's middle), slower than on a match field.
    pub fn sim_config(&self, base: SimConfig) -> SimConfig {
        let (l, w) = self.size();
        let far = 50.0;
        SimConfig {
            aim_points_m: vec![
                [l / 2.0, -far],
                [l + far, w / 2.0],
                [l / 2.0, w + far],
                [-far, w / 2.0],
            ],
            max_speed_mps: base.max_speed_mps.min(1.5),
            ..base
        }
    }

    /// Around the room, ~1.4 m from the walls, pausing at the corners. It starts still for 3 s
    /// where robot code set its pose: the map's frame is that pose, and frames taken standing
    /// there tie the tags in view to it directly (what a team does: set the pose, wait, drive).
    pub fn mapping_lap(&self) -> Course {
        let (l, w) = self.size();
        let m = 1.4;
        let p = |x_m, y_m, dwell_s| Waypoint { x_m, y_m, dwell_s };
        Course {
            start: Pose2d::new(l / 2.0, m, -std::f64::consts::FRAC_PI_2),
            route: vec![
                p(l / 2.0, m, 3.0),
                p(l - m, m, 0.5),
                p(l - m, w - m, 0.5),
                p(m, w - m, 0.5),
                p(m, m, 0.5),
                p(l / 2.0, m, 0.0),
            ],
        }
    }

    /// A match-like route through the room: across, along, back.
    pub fn match_course(&self) -> Course {
        let (l, w) = self.size();
        let p = |x, y, dwell_s| Waypoint {
            x_m: x * l,
            y_m: y * w,
            dwell_s,
        };
        Course {
            start: Pose2d::new(0.2 * l, 0.3 * w, 0.0),
            route: vec![
                p(0.75, 0.25, 0.6),
                p(0.8, 0.7, 0.0),
                p(0.45, 0.8, 0.8),
                p(0.2, 0.65, 0.0),
                p(0.5, 0.45, 0.5),
                p(0.2, 0.3, 0.0),
            ],
        }
    }

    /// The two cameras' `[[camera]]` tables: localizing on `field` (`"none"`, or a layout
    /// file), rendering the true room.
    pub fn cameras_toml(&self, field: &str, fps: f64) -> String {
        let camera = |name: &str, translation: [f64; 3], rotation: [f64; 3], seed: u64| {
            format!(
                r#"
[[camera]]
name = "{name}"
source = "synthetic"
width_px = 640
height_px = 480
fps = {fps}
field = "{field}"
tag_size_m = {tag}
mount_translation_m = {translation:?}
mount_rotation_rad = {rotation:?}

[camera.synthetic]
hfov_deg = 70.0
blur_sigma_px = 0.5
read_noise_dn = 2.0
seed = {seed}
world = "{world}"
"#,
                tag = self.room.config.tag_size_m,
                world = self.room_path.display(),
            )
        };
        // Front: up 0.45 m, tilted up 10°; rear: looking back into the room, tilted up 10°.
        camera("front", [0.25, 0.0, 0.45], [0.0, -0.1745, 0.0], 1)
            + &camera(
                "rear",
                [-0.25, 0.0, 0.45],
                [0.0, -0.1745, std::f64::consts::PI],
                2,
            )
    }
}

/// What the practice space measured.
pub struct Report {
    pub tags_in_room: usize,
    pub map: MapResult,
    pub comparison: output::Comparison,
    pub built_map: PathBuf,
    pub plot: PathBuf,
    pub recording: PathBuf,
    pub mapping: Results,
    pub on_built_map: Results,
    pub on_true_map: Results,
    /// The true-map match's recording, replayed on each map.
    pub paired: Paired,
}

/// Runs the three drives. `drive(name, camera_toml, course, duration_s, record_dir)` runs one
/// against a fresh service and returns its results.
pub fn run(
    space: &Space,
    camera_fps: f64,
    match_s: f64,
    mut drive: impl FnMut(&str, String, Course, f64, Option<&Path>) -> Result<Results>,
) -> Result<Report> {
    let record_dir = space.dir.join("recording");
    let mapping = drive(
        "mapping lap (no map, recording)",
        space.cameras_toml("none", camera_fps),
        space.mapping_lap(),
        MAPPING_LAP_S,
        Some(&record_dir),
    )?;
    let recording = newest_recording(&record_dir)?;
    eprintln!("phil-demo: building the map from {}", recording.display());
    let rp = phil_map::recording::load(&recording)?;
    let Some((t_s, pose)) = rp.start else {
        bail!("the mapping lap's recording holds no SetPose: no gauge for the map");
    };
    let mut opts = MapOptions::new(Gauge::Start { t_s, pose });
    opts.progress = true;
    let map = build_map(&rp.problem, &opts)?;
    let (l, w) = space.size();
    let built_map = space.dir.join("built.json");
    write_json(&built_map, &output::layout_json(&map.tags, l, w)?)?;
    let plot = space.dir.join("map.png");
    phil_map::plot::plot(&map, Some(&space.room.tags), &plot)?;
    let comparison = output::compare(&map.tags, &space.room.tags);
    let field = built_map.display().to_string();
    let on_built_map = drive(
        "match on the built map",
        space.cameras_toml(&field, camera_fps),
        space.match_course(),
        match_s,
        None,
    )?;
    let field = space.room_path.display().to_string();
    let match_record_dir = space.dir.join("match-recording");
    let on_true_map = drive(
        "the same match on the true map (recording)",
        space.cameras_toml(&field, camera_fps),
        space.match_course(),
        match_s,
        Some(&match_record_dir),
    )?;
    let match_recording = newest_recording(&match_record_dir)?;
    eprintln!(
        "phil-demo: replaying {} on both maps",
        match_recording.display()
    );
    let paired = Paired::replay(&match_recording, &built_map, &space.room_path)?;
    Ok(Report {
        tags_in_room: space.room.tags.len(),
        map,
        comparison,
        built_map,
        plot,
        recording,
        mapping,
        on_built_map,
        on_true_map,
        paired,
    })
}

/// The `.wpilog` the mapping lap left (the newest, should there be several).
fn newest_recording(dir: &Path) -> Result<PathBuf> {
    let mut files: Vec<(std::time::SystemTime, PathBuf)> = std::fs::read_dir(dir)
        .with_context(|| {
            format!(
                "the mapping lap left no recording directory {}",
                dir.display()
            )
        })?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "wpilog"))
        .filter_map(|p| Some((std::fs::metadata(&p).ok()?.modified().ok()?, p)))
        .collect();
    files.sort();
    files
        .pop()
        .map(|(_, p)| p)
        .with_context(|| format!("the mapping lap left no .wpilog in {}", dir.display()))
}

fn write_json(path: &Path, value: &serde_json::Value) -> Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(value)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))
}

/// Position RMSE and p95 of a drive (m).
fn errors(r: &Results) -> (f64, f64) {
    (
        rms(&r.pos_err_m).unwrap_or(f64::NAN),
        percentile(&mut r.pos_err_m.clone(), 95.0).unwrap_or(f64::NAN),
    )
}

impl Report {
    fn pct(list: &[(u32, f64, f64)], p: f64, angle: bool) -> f64 {
        let mut v: Vec<f64> = list
            .iter()
            .map(|e| if angle { e.2.to_degrees() } else { e.1 })
            .collect();
        percentile(&mut v, p).unwrap_or(f64::NAN)
    }

    /// The built map's RMSE over the true map's (the requirement is ≤ 1.5).
    pub fn rmse_ratio(&self) -> f64 {
        errors(&self.on_built_map).0 / errors(&self.on_true_map).0
    }

    /// Prints the text report on stderr and, with `json`, one JSON line on stdout.
    pub fn print(&self, json_line: bool) {
        let c = &self.comparison;
        let (built, built95) = errors(&self.on_built_map);
        let (truth, truth95) = errors(&self.on_true_map);
        let dr = rms(&self.on_built_map.baseline_pos_err_m).unwrap_or(f64::NAN);
        eprintln!(
            "phil-demo: practice space ({} tags, unknown to phil)",
            self.tags_in_room
        );
        eprintln!(
            "  map: {} of {} tags placed ({} seen but not placed, {} never seen) in {:.1} s, from {}",
            self.map.tags.len(),
            self.tags_in_room,
            self.map.unplaced.len(),
            self.tags_in_room - self.map.tags.len() - self.map.unplaced.len(),
            self.map.seconds,
            self.recording.display()
        );
        for u in &self.map.unplaced {
            eprintln!("    tag {}: not placed: {}", u.id, u.reason);
        }
        eprintln!(
            "  map error vs truth: position median {:.1} mm, p90 {:.1} mm; orientation median \
             {:.2}°, p90 {:.2}°",
            1e3 * Self::pct(&c.per_tag, 50.0, false),
            1e3 * Self::pct(&c.per_tag, 90.0, false),
            Self::pct(&c.per_tag, 50.0, true),
            Self::pct(&c.per_tag, 90.0, true),
        );
        eprintln!(
            "  match pose error: on the built map RMSE {:.1} mm (p95 {:.1}), on the true map \
             {:.1} mm (p95 {:.1}): ratio {:.2}; wheels + gyro alone {:.1} mm",
            1e3 * built,
            1e3 * built95,
            1e3 * truth,
            1e3 * truth95,
            self.rmse_ratio(),
            1e3 * dr
        );
        let pr = &self.paired;
        eprintln!(
            "  paired replay of the true-map match, frames solved against each map: built map \
             RMSE {:.1} mm, true map {:.1} mm: ratio {:.2} ({} and {} fixes, {} and {} dropped; \
             {} of the true map's {} bit-identical to live)",
            1e3 * pr.built.rmse_m(),
            1e3 * pr.truth.rmse_m(),
            pr.rmse_ratio(),
            pr.built.fixes,
            pr.truth.fixes,
            pr.built.dropped,
            pr.truth.dropped,
            pr.truth.identical,
            pr.truth.fixes,
        );
        eprintln!(
            "  files: {} (map), {} (plot)",
            self.built_map.display(),
            self.plot.display()
        );
        if json_line {
            println!(
                "{}",
                json!({
                    "practice_space": {
                        "tags": self.tags_in_room,
                        "placed": self.map.tags.len(),
                        "unplaced": self.map.unplaced.iter().map(|u| json!({"id": u.id, "reason": u.reason})).collect::<Vec<_>>(),
                        "map_seconds": self.map.seconds,
                        "map_median_m": Self::pct(&c.per_tag, 50.0, false),
                        "map_p90_m": Self::pct(&c.per_tag, 90.0, false),
                        "map_median_deg": Self::pct(&c.per_tag, 50.0, true),
                        "map_p90_deg": Self::pct(&c.per_tag, 90.0, true),
                        "built_map_rmse_m": built,
                        "true_map_rmse_m": truth,
                        "rmse_ratio": self.rmse_ratio(),
                        "paired_built_map_rmse_m": pr.built.rmse_m(),
                        "paired_true_map_rmse_m": pr.truth.rmse_m(),
                        "paired_rmse_ratio": pr.rmse_ratio(),
                        "paired_fixes": [pr.built.fixes, pr.truth.fixes],
                        "paired_dropped": [pr.built.dropped, pr.truth.dropped],
                        "paired_identical_fixes": pr.truth.identical,
                        "dead_reckoning_rmse_m": dr,
                        "mapping_frames": self.mapping.camera.frames,
                        "built_map": self.built_map,
                        "recording": self.recording,
                    }
                })
            );
        }
    }
}
