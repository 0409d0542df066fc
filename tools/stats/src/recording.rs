//! A phil recording (`.wpilog`) as a [`FrameLog`].
//!
//! Every camera frame the camera process handled is one `/phil/camera/detections` record, on
//! the co-processor clock. A frame with tags is a [`Frame`]; its fix is *accepted* when the
//! camera solved one that passed the camera's own checks (`has_fix`: exactly the fixes it sent
//! fusion), so the counts here are the service's own. The match span is the robot's: its first
//! to its last drive sample.

use std::path::Path;

use anyhow::{Context, Result, bail};
use phil_recording::{Data, Recording};

use crate::{Frame, FrameLog};

/// What the recording held besides the frames with tags.
#[derive(Clone, Debug, Default)]
pub struct RecordingSummary {
    /// Frame records of every camera, with or without tags.
    pub frames: usize,
    /// Frames whose fix the camera sent to fusion.
    pub fixes: usize,
    /// Frames missing from the cameras' frame counters (`frame_seq` gaps): dropped before
    /// detection, or records the recorder lost.
    pub frame_seq_gaps: u64,
}

/// Reads a recording and builds its frame log.
pub fn load(path: &Path) -> Result<(FrameLog, RecordingSummary)> {
    let rec = Recording::open(path).with_context(|| format!("reading {}", path.display()))?;
    frames(&rec)
}

/// The frames of a read recording.
pub fn frames(rec: &Recording) -> Result<(FrameLog, RecordingSummary)> {
    let s = |t_us: u64| t_us as f64 * 1e-6;
    let mut summary = RecordingSummary::default();
    let mut frames = Vec::new();
    let (mut first_drive, mut last_drive) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut start_s = f64::INFINITY;
    let mut last_seq: std::collections::BTreeMap<u8, u32> = Default::default();
    for r in &rec.records {
        match &r.data {
            Data::Drive(d) => {
                first_drive = first_drive.min(s(d.stamp.t_us));
                last_drive = last_drive.max(s(d.stamp.t_us));
                start_s = start_s.min(s(d.stamp.t_us));
            }
            Data::Imu(m) => start_s = start_s.min(s(m.stamp.t_us)),
            Data::Detections(d) => {
                summary.frames += 1;
                summary.fixes += usize::from(d.has_fix);
                if let Some(prev) = last_seq.insert(d.camera_id, d.frame_seq)
                    && d.frame_seq > prev
                {
                    summary.frame_seq_gaps += u64::from(d.frame_seq - prev - 1);
                }
                let n = (d.count as usize).min(d.ids.len());
                if n == 0 {
                    continue;
                }
                let tags: Vec<u32> = d.ids[..n].iter().map(|&id| id as u32).collect();
                frames.push(Frame {
                    t_s: s(d.stamp.t_us),
                    camera: d.camera_id as u32,
                    accepted: if d.has_fix { tags.clone() } else { Vec::new() },
                    tags,
                });
            }
            _ => {}
        }
    }
    if !first_drive.is_finite() {
        bail!("the recording has no drive samples: there is no match span");
    }
    frames.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    Ok((
        FrameLog {
            frames,
            start_s,
            span_s: (first_drive, last_drive),
        },
        summary,
    ))
}
