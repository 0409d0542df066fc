//! Frame rates, gaps and the fix-age criterion, from frame timestamps.

use std::collections::BTreeSet;

use phil_tools_common::stats::percentile;

/// One camera frame that produced at least one detection.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Capture time, seconds on the log's clock.
    pub t_s: f64,
    pub camera: u32,
    /// IDs of the tags detected in it.
    pub tags: Vec<u32>,
    /// IDs of the detections whose pose fix was accepted (a subset of `tags`).
    pub accepted: Vec<u32>,
}

/// A match's frames, and the span the statistics cover (the match).
#[derive(Clone, Debug)]
pub struct FrameLog {
    pub frames: Vec<Frame>,
    /// Start of the recording (every stream's earliest time), seconds.
    pub start_s: f64,
    /// The span the fix criterion is measured over, seconds.
    pub span_s: (f64, f64),
}

/// What to compute.
#[derive(Clone, Debug)]
pub struct StatsOptions {
    /// A fix at least this often is the criterion (the study's 100 ms), seconds.
    pub criterion_s: f64,
    /// Use only these tag IDs (a sparser placement); `None`: all.
    pub tags: Option<BTreeSet<u32>>,
    /// Use only these cameras; `None`: all.
    pub cameras: Option<BTreeSet<u32>>,
}

impl Default for StatsOptions {
    fn default() -> Self {
        Self {
            criterion_s: 0.1,
            tags: None,
            cameras: None,
        }
    }
}

/// Summary of a list of gaps (seconds).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GapStats {
    pub count: usize,
    pub worst_s: f64,
    pub p95_s: f64,
    pub mean_s: f64,
    pub median_s: f64,
}

impl GapStats {
    pub fn of(gaps: &[f64]) -> GapStats {
        if gaps.is_empty() {
            return GapStats::default();
        }
        let mut v = gaps.to_vec();
        GapStats {
            count: v.len(),
            worst_s: v.iter().copied().fold(0.0, f64::max),
            p95_s: percentile(&mut v, 95.0).unwrap_or(0.0),
            mean_s: gaps.iter().sum::<f64>() / gaps.len() as f64,
            median_s: percentile(&mut v, 50.0).unwrap_or(0.0),
        }
    }
}

/// One camera's frame timing. Only frames with a detection are in a tags log, so a frame that
/// saw no tag and a dropped frame look the same: `dropped_frames` counts both.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraStats {
    pub camera: u32,
    pub frames: usize,
    /// 1 / median frame interval.
    pub median_fps: f64,
    /// Frames per second over the first to last frame.
    pub mean_fps: f64,
    /// 1 / the longest interval.
    pub min_fps: f64,
    /// 1 / the shortest interval.
    pub max_fps: f64,
    /// First frame − recording start, seconds.
    pub startup_lag_s: f64,
    /// Frames missing from intervals longer than 1.5 × the median (`round(gap / median) − 1`).
    pub dropped_frames: usize,
}

/// Everything [`analyse`] found.
#[derive(Clone, Debug)]
pub struct Report {
    pub cameras: Vec<CameraStats>,
    /// Frames (any camera) with a detection of the selected tags.
    pub detection_frames: usize,
    pub detection_gaps: GapStats,
    /// Frames with an accepted fix of the selected tags.
    pub fix_frames: usize,
    pub fix_gaps: GapStats,
    /// Every gap between accepted fixes, seconds (the histogram).
    pub fix_gap_list_s: Vec<f64>,
    /// (time since span start, seconds; gap that ended there, seconds) per fix.
    pub fix_gap_series: Vec<(f64, f64)>,
    /// Share of the span with a fix no older than the criterion.
    pub within_criterion: f64,
    pub criterion_s: f64,
    pub span_s: (f64, f64),
}

fn camera_stats(camera: u32, times: &[f64], start_s: f64) -> CameraStats {
    let dt: Vec<f64> = times
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 0.0)
        .collect();
    let median = percentile(&mut dt.clone(), 50.0).unwrap_or(0.0);
    let inv = |d: f64| if d > 0.0 { 1.0 / d } else { 0.0 };
    let longest = dt.iter().copied().fold(0.0, f64::max);
    let shortest = dt.iter().copied().fold(f64::INFINITY, f64::min);
    let span = times.last().unwrap_or(&0.0) - times.first().unwrap_or(&0.0);
    CameraStats {
        camera,
        frames: times.len(),
        median_fps: inv(median),
        mean_fps: if span > 0.0 {
            (times.len() - 1) as f64 / span
        } else {
            0.0
        },
        min_fps: inv(longest),
        max_fps: if shortest.is_finite() {
            inv(shortest)
        } else {
            0.0
        },
        startup_lag_s: times.first().map(|t| t - start_s).unwrap_or(0.0),
        dropped_frames: dt
            .iter()
            .filter(|d| median > 0.0 && **d > 1.5 * median)
            .map(|d| ((d / median).round() as usize).saturating_sub(1))
            .sum(),
    }
}

/// Gaps between consecutive distinct times, with the span's ends: the wait from the span's
/// start to the first event and from the last event to the span's end count as gaps too (a
/// match that starts blind is blind).
fn gaps(times: &[f64], span: (f64, f64)) -> Vec<f64> {
    let inside: Vec<f64> = times
        .iter()
        .copied()
        .filter(|t| *t >= span.0 && *t <= span.1)
        .collect();
    if inside.is_empty() {
        return vec![span.1 - span.0];
    }
    let mut out = vec![inside[0] - span.0];
    out.extend(inside.windows(2).map(|w| w[1] - w[0]).filter(|d| *d > 0.0));
    out.push(span.1 - inside[inside.len() - 1]);
    out.retain(|d| *d > 0.0);
    out
}

/// Frame rates per camera, detection and fix gaps, and the criterion share.
pub fn analyse(log: &FrameLog, opts: &StatsOptions) -> Report {
    let keep_cam = |c: u32| opts.cameras.as_ref().is_none_or(|s| s.contains(&c));
    let keep_tag = |id: &u32| opts.tags.as_ref().is_none_or(|s| s.contains(id));
    let mut frames: Vec<&Frame> = log.frames.iter().filter(|f| keep_cam(f.camera)).collect();
    frames.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));

    let cams: BTreeSet<u32> = frames.iter().map(|f| f.camera).collect();
    let cameras = cams
        .iter()
        .map(|&c| {
            let mut t: Vec<f64> = frames
                .iter()
                .filter(|f| f.camera == c)
                .map(|f| f.t_s)
                .collect();
            t.dedup();
            camera_stats(c, &t, log.start_s)
        })
        .collect();

    let mut det_t: Vec<f64> = frames
        .iter()
        .filter(|f| f.tags.iter().any(keep_tag))
        .map(|f| f.t_s)
        .collect();
    det_t.dedup();
    let mut fix_t: Vec<f64> = frames
        .iter()
        .filter(|f| f.accepted.iter().any(keep_tag))
        .map(|f| f.t_s)
        .collect();
    fix_t.dedup();
    let span = log.span_s;
    let fix_gap_list_s = gaps(&fix_t, span);
    // The gap that ends at each fix (and at the span's end), over time.
    let mut fix_gap_series = Vec::new();
    let mut last = span.0;
    for &t in fix_t.iter().filter(|t| **t >= span.0 && **t <= span.1) {
        if t > last {
            fix_gap_series.push((t - span.0, t - last));
        }
        last = t;
    }
    fix_gap_series.push((span.1 - span.0, span.1 - last));
    // Covered: from each fix until the next one (or the span's end) or the criterion,
    // whichever is first.
    let inside: Vec<f64> = fix_t
        .iter()
        .copied()
        .filter(|t| *t >= span.0 && *t <= span.1)
        .collect();
    let covered: f64 = inside
        .iter()
        .enumerate()
        .map(|(k, t)| (inside.get(k + 1).unwrap_or(&span.1) - t).min(opts.criterion_s))
        .sum();
    let length = span.1 - span.0;
    Report {
        cameras,
        detection_frames: det_t.len(),
        detection_gaps: GapStats::of(&gaps(&det_t, span)),
        fix_frames: fix_t.len(),
        fix_gaps: GapStats::of(&fix_gap_list_s),
        within_criterion: if length > 0.0 && !fix_t.is_empty() {
            (covered / length).clamp(0.0, 1.0)
        } else {
            0.0
        },
        fix_gap_list_s,
        fix_gap_series,
        criterion_s: opts.criterion_s,
        span_s: span,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(t_s: f64, camera: u32, tags: &[u32], accepted: &[u32]) -> Frame {
        Frame {
            t_s,
            camera,
            tags: tags.to_vec(),
            accepted: accepted.to_vec(),
        }
    }

    /// 10 s at 20 fps, tag 1 every frame but fixes only every other frame, tag 2 only in the
    /// first second, one 1 s blackout at 5–6 s.
    fn log() -> FrameLog {
        let mut frames = Vec::new();
        for k in 0..200 {
            let t = 0.5 + k as f64 * 0.05;
            if (5.0..6.0).contains(&t) || t > 10.0 {
                continue;
            }
            let mut tags = vec![1];
            let mut accepted = if k % 2 == 0 { vec![1] } else { vec![] };
            if t < 1.5 {
                tags.push(2);
                accepted.push(2);
            }
            frames.push(frame(t, 7, &tags, &accepted));
        }
        FrameLog {
            frames,
            start_s: 0.0,
            span_s: (0.5, 10.0),
        }
    }

    #[test]
    fn exact_figures_of_a_known_log() {
        let r = analyse(&log(), &StatsOptions::default());
        let c = &r.cameras[0];
        assert_eq!(c.camera, 7);
        assert!((c.median_fps - 20.0).abs() < 1e-6);
        assert!((c.startup_lag_s - 0.5).abs() < 1e-9);
        assert!((c.min_fps - 1.0 / 1.05).abs() < 1e-6, "{}", c.min_fps);
        // 1.05 s / 0.05 s = 21 intervals: 20 missing frames.
        assert_eq!(c.dropped_frames, 20);
        assert!((r.detection_gaps.worst_s - 1.05).abs() < 1e-9);
        assert!((r.detection_gaps.median_s - 0.05).abs() < 1e-9);
        // Fixes every 0.1 s, but every frame in the first second (tag 2).
        assert!((r.fix_gaps.median_s - 0.1).abs() < 1e-9);
        assert!((r.fix_gaps.worst_s - 1.1).abs() < 1e-9, "{:?}", r.fix_gaps);
        // Blind from 0.1 s after the fix at 4.9 s to 6.0 s: 1.0 s of 9.5 s.
        assert!(
            (r.within_criterion - (1.0 - 1.0 / 9.5)).abs() < 1e-6,
            "{}",
            r.within_criterion
        );
    }

    #[test]
    fn a_sparser_placement_has_longer_gaps() {
        let only2 = StatsOptions {
            tags: Some([2].into()),
            ..StatsOptions::default()
        };
        let r = analyse(&log(), &only2);
        // Tag 2 is seen until 1.45 s: the rest of the match is one 8.55 s gap.
        assert!((r.fix_gaps.worst_s - 8.55).abs() < 1e-9, "{:?}", r.fix_gaps);
        assert!(
            (r.within_criterion - 1.05 / 9.5).abs() < 1e-6,
            "{}",
            r.within_criterion
        );
        let none = StatsOptions {
            cameras: Some([3].into()),
            ..StatsOptions::default()
        };
        let r = analyse(&log(), &none);
        assert_eq!(r.fix_frames, 0);
        assert_eq!(r.within_criterion, 0.0);
        assert!((r.fix_gaps.worst_s - 9.5).abs() < 1e-9);
    }
}
