//! What phil's command-line tools share, kept apart so the light tools (`phil-eval`,
//! `phil-latency`, `phil-netem`) need nothing of the co-processor service:
//!
//! - [`plot_file`]: every tool's `--plot FILE`, PNG or SVG, in an embedded font;
//! - [`stats`]: percentiles and RMS.

pub mod plot_file;
pub mod stats;

/// The plotting crate the [`plot_file::Figure`]s draw with, so every tool uses the same version.
pub use plotters;
