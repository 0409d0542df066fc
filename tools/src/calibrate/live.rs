//! Views from a live V4L2 camera: every frame is searched for the board; a frame becomes a view
//! when the board is well seen and it adds coverage (corners in cells no view has reached) or a
//! new board pose. A progress line says how many views there are and what is still missing.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use phil_coproc::camera::source::FrameSource;
use phil_coproc::camera::source::files::write_pgm;
use phil_coproc::camera::source::v4l2::{V4l2Settings, V4l2Source};

use super::collect::BoardDetector;
use super::fit::View;
use super::report::{COVERAGE_COLS, coverage, missing_regions};

/// A frame whose corners moved less than this (mean, as a share of the image width) from every
/// view so far adds nothing.
const MIN_NOVELTY: f64 = 0.08;

/// What a live run collects.
pub struct Collected {
    pub views: Vec<View>,
    pub width_px: u32,
    pub height_px: u32,
}

/// Collects `target` views (or stops after `max_time`), saving each accepted frame as PGM into
/// `save_dir` when given, so the fit can be re-run from the folder.
pub fn collect(
    settings: &V4l2Settings,
    board: &mut BoardDetector,
    target: usize,
    max_time: Duration,
    save_dir: Option<&Path>,
) -> Result<Collected> {
    let mut cam =
        V4l2Source::open(settings).with_context(|| format!("opening {}", settings.device))?;
    for w in &cam.warnings {
        eprintln!("phil-calibrate-camera: {w}");
    }
    if let Some(d) = save_dir {
        std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    let start = Instant::now();
    let mut views: Vec<View> = Vec::new();
    let (mut width, mut height) = (settings.width_px, settings.height_px);
    let mut frames = 0u64;
    let mut err = std::io::stderr().lock();
    while views.len() < target && start.elapsed() < max_time {
        let Some(frame) = cam.next_frame().map_err(|e| anyhow::anyhow!("{e}"))? else {
            continue;
        };
        frames += 1;
        (width, height) = (frame.width, frame.height);
        let name = format!("view_{:03}.pgm", views.len());
        let seen = board.view(&name, frame.width, frame.height, &frame.data)?;
        let tags = seen.as_ref().map_or(0, |v| v.image_px.len() / 4);
        if let Some(v) = seen
            && novel(&v, &views, frame.width)
        {
            if let Some(d) = save_dir {
                write_pgm(&d.join(&name), frame.width, frame.height, &frame.data)?;
            }
            views.push(v);
        }
        let g = coverage(
            views.iter().flat_map(|v| v.image_px.iter().copied()),
            width,
            height,
        );
        let empty: usize = g.iter().flatten().filter(|n| **n == 0).count();
        let missing = missing_regions(&g);
        let _ = write!(
            err,
            "\r{:>5.1} s  frames {frames}  board tags in view {tags:>2}  views {}/{target}  empty cells {empty}/{}  missing: {:<60}",
            start.elapsed().as_secs_f64(),
            views.len(),
            COVERAGE_COLS * g.len(),
            if missing.is_empty() {
                "nothing".to_string()
            } else {
                missing.join(", ")
            }
        );
        let _ = err.flush();
    }
    let _ = writeln!(err);
    Ok(Collected {
        views,
        width_px: width,
        height_px: height,
    })
}

/// The view's corners differ enough from every earlier view's (matched by board point).
fn novel(v: &View, views: &[View], width: u32) -> bool {
    views.iter().all(|o| {
        let (mut sum, mut n) = (0.0, 0usize);
        for (b, p) in v.board_m.iter().zip(&v.image_px) {
            if let Some(k) = o.board_m.iter().position(|ob| ob == b) {
                sum += (p[0] - o.image_px[k][0]).hypot(p[1] - o.image_px[k][1]);
                n += 1;
            }
        }
        n == 0 || sum / n as f64 > MIN_NOVELTY * width as f64
    })
}

/// The default folder the live mode saves its views into.
pub fn default_save_dir() -> PathBuf {
    PathBuf::from("calibration-views")
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    fn view(shift_px: f64) -> View {
        View {
            name: String::new(),
            board_m: (0..8)
                .map(|i| Point3::new(i as f64 * 0.01, 0.0, 0.0))
                .collect(),
            image_px: (0..8)
                .map(|i| [100.0 + 10.0 * i as f64 + shift_px, 200.0])
                .collect(),
        }
    }

    #[test]
    fn only_a_moved_board_is_a_new_view() {
        let views = vec![view(0.0)];
        assert!(!novel(&view(5.0), &views, 640), "5 px is the same view");
        assert!(novel(&view(80.0), &views, 640), "80 px is a new one");
        assert!(novel(&view(0.0), &[], 640), "the first view is always new");
    }
}
