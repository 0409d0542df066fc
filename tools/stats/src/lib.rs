//! # phil-stats
//!
//! Timing statistics of a recorded match: how regularly did each camera deliver frames, how
//! long were the gaps between tag detections and between *accepted pose fixes*, and what
//! fraction of the match had a global fix no older than the 2018 study's criterion (100 ms).
//!
//! The input is a plain list of [`Frame`]s ([`timing`]); [`eval_dataset`] makes one from a
//! phil-eval-v1 directory (its `tags.csv`), applying [`eval_dataset::Gate`] to decide which
//! detections are accepted fixes; [`recording`] from a phil recording, whose camera records
//! say which fixes the camera sent. [`plot`] draws the gap histogram and the fix age over time.

pub mod eval_dataset;
pub mod plot;
pub mod recording;
pub mod timing;

pub use timing::{Frame, FrameLog, GapStats, Report, StatsOptions, analyse};
