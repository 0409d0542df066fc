//! The static detector over the signal: the accelerometer magnitude with the static intervals
//! shaded (top), the detector's windowed variance against the chosen threshold (bottom).

use std::path::Path;

use anyhow::{Result, anyhow};
use nalgebra::Vector3;
use phil_tools_common::plotters::coord::Shift;
use phil_tools_common::plotters::prelude::*;

use crate::{Calibration, Sample};

/// Writes the plot (`.png` or `.svg`).
pub fn write(cal: &Calibration, samples: &[Sample], path: &Path) -> Result<()> {
    phil_tools_common::plot_file::write(&DetectorFigure { cal, samples }, path, (1400, 900))
}

struct DetectorFigure<'a> {
    cal: &'a Calibration,
    samples: &'a [Sample],
}

impl phil_tools_common::plot_file::Figure for DetectorFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e:?}");
        root.fill(&WHITE).map_err(err)?;
        let (top, bottom) = root.split_vertically(480);
        let (cal, samples) = (self.cal, self.samples);
        let t0 = samples.first().map(|s| s.t_s).unwrap_or(0.0);
        let t_max = samples.last().map(|s| s.t_s - t0).unwrap_or(1.0).max(1e-3);
        // Every 2nd sample is plenty at plot width.
        let step = (samples.len() / 4000).max(1);
        let mag: Vec<(f64, f64)> = samples
            .iter()
            .step_by(step)
            .map(|s| (s.t_s - t0, Vector3::from(s.accel_g).norm()))
            .collect();
        let (lo, hi) = mag
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                (a.min(p.1), b.max(p.1))
            });
        let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 2.0) };
        let mut chart = ChartBuilder::on(&top)
            .caption(
                format!(
                    "static detector: {} intervals (multiplier {}), accelerometer magnitude",
                    cal.intervals.len(),
                    cal.multiplier
                ),
                ("sans-serif", 22),
            )
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..t_max, lo - 0.05..hi + 0.05)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc("|a| (g)")
            .label_style(("sans-serif", 16))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(err)?;
        let green = RGBColor(60, 170, 80);
        chart
            .draw_series(cal.intervals.iter().map(|r| {
                let (a, b) = (samples[r.start].t_s - t0, samples[r.end - 1].t_s - t0);
                Rectangle::new([(a, lo - 0.05), (b, hi + 0.05)], green.mix(0.25).filled())
            }))
            .map_err(err)?;
        chart
            .draw_series(LineSeries::new(mag, RGBColor(20, 90, 220).stroke_width(1)))
            .map_err(err)?;

        let var: Vec<(f64, f64)> = samples
            .iter()
            .zip(&cal.window_variance_g2)
            .step_by(step)
            .map(|(s, v)| (s.t_s - t0, v.max(1e-12)))
            .collect();
        let v_max = var
            .iter()
            .map(|p| p.1)
            .fold(cal.threshold_g2 * 10.0, f64::max);
        let v_min = var
            .iter()
            .map(|p| p.1)
            .fold(cal.threshold_g2 / 10.0, f64::min);
        let mut chart = ChartBuilder::on(&bottom)
            .caption("windowed variance norm vs threshold", ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..t_max, (v_min..v_max).log_scale())
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc("ς (g²)")
            .label_style(("sans-serif", 16))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(err)?;
        chart
            .draw_series(LineSeries::new(var, RGBColor(90, 90, 90).stroke_width(1)))
            .map_err(err)?;
        let red = RGBColor(220, 40, 40);
        chart
            .draw_series(LineSeries::new(
                [(0.0, cal.threshold_g2), (t_max, cal.threshold_g2)],
                red.stroke_width(2),
            ))
            .map_err(err)?;
        Ok(())
    }
}
