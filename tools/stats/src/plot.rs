//! The fix-gap histogram, and the gap ending at each fix over the match (with the criterion).

use std::path::Path;

use anyhow::{Result, anyhow};
use phil_tools_common::plotters::coord::Shift;
use phil_tools_common::plotters::prelude::*;

use crate::Report;

/// Histogram of the gaps between accepted fixes (`.png` or `.svg`).
pub fn histogram(report: &Report, path: &Path) -> Result<()> {
    phil_tools_common::plot_file::write(&Histogram(report), path, (1100, 650))
}

/// The gap that ended at each fix, over the match (`.png` or `.svg`).
pub fn gaps_over_time(report: &Report, path: &Path) -> Result<()> {
    phil_tools_common::plot_file::write(&GapsOverTime(report), path, (1400, 650))
}

struct Histogram<'a>(&'a Report);
struct GapsOverTime<'a>(&'a Report);

const BINS_PER_DECADE: f64 = 8.0;

impl phil_tools_common::plot_file::Figure for Histogram<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e:?}");
        let r = self.0;
        root.fill(&WHITE).map_err(err)?;
        // Log-spaced bins from 1 ms to 100 s, both axes logarithmic: the rare long gaps are
        // what matters, next to thousands of short ones.
        let edge = |k: usize| 10f64.powf(k as f64 / BINS_PER_DECADE);
        let n_bins = (5.0 * BINS_PER_DECADE) as usize;
        let mut bins = vec![0usize; n_bins];
        for g in &r.fix_gap_list_s {
            let k = ((g * 1e3).max(1.0).log10() * BINS_PER_DECADE).floor() as usize;
            bins[k.min(n_bins - 1)] += 1;
        }
        let top = bins.iter().copied().max().unwrap_or(1).max(1) as f64 * 2.0;
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!(
                    "gaps between accepted fixes ({} gaps)",
                    r.fix_gap_list_s.len()
                ),
                ("sans-serif", 22),
            )
            .margin(20)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d((1.0..edge(n_bins)).log_scale(), (0.8..top).log_scale())
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("gap (ms)")
            .y_desc("count")
            .label_style(("sans-serif", 16))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(err)?;
        let blue = RGBColor(20, 90, 220);
        chart
            .draw_series(
                bins.iter()
                    .enumerate()
                    .filter(|(_, c)| **c > 0)
                    .map(|(k, &c)| {
                        Rectangle::new(
                            [(edge(k), 0.8), (edge(k + 1) * 0.97, c as f64)],
                            blue.filled(),
                        )
                    }),
            )
            .map_err(err)?;
        let red = RGBColor(220, 40, 40);
        let crit = r.criterion_s * 1e3;
        chart
            .draw_series(LineSeries::new(
                [(crit, 0.8), (crit, top)],
                red.stroke_width(2),
            ))
            .map_err(err)?;
        Ok(())
    }
}

impl phil_tools_common::plot_file::Figure for GapsOverTime<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e:?}");
        let r = self.0;
        root.fill(&WHITE).map_err(err)?;
        let t_max = (r.span_s.1 - r.span_s.0).max(1e-3);
        let g_max = r
            .fix_gap_series
            .iter()
            .map(|p| p.1 * 1e3)
            .fold(r.criterion_s * 2e3, f64::max)
            * 1.05;
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!(
                    "gap ending at each accepted fix; {:.1} % of the match within {:.0} ms",
                    100.0 * r.within_criterion,
                    r.criterion_s * 1e3
                ),
                ("sans-serif", 22),
            )
            .margin(20)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..t_max, (1.0..g_max).log_scale())
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("time since the match's start (s)")
            .y_desc("gap (ms)")
            .label_style(("sans-serif", 16))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(err)?;
        let blue = RGBColor(20, 90, 220);
        chart
            .draw_series(
                r.fix_gap_series
                    .iter()
                    .map(|&(t, g)| Circle::new((t, (g * 1e3).max(1.0)), 2, blue.filled())),
            )
            .map_err(err)?;
        let red = RGBColor(220, 40, 40);
        let crit = r.criterion_s * 1e3;
        chart
            .draw_series(LineSeries::new(
                [(0.0, crit), (t_max, crit)],
                red.stroke_width(2),
            ))
            .map_err(err)?;
        Ok(())
    }
}
