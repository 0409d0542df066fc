//! Trajectory plot: truth, phil's estimate, the baseline, the tags. PNG or SVG by extension;
//! text uses an embedded DejaVu font, so no system fonts are needed.

use std::path::Path;

use anyhow::{Result, anyhow};
use phil_tools_common::plotters::coord::Shift;
use phil_tools_common::plotters::prelude::*;

use super::Report;

pub fn plot(report: &Report, path: &Path) -> Result<()> {
    phil_tools_common::plot_file::write(&TrajectoryFigure(report), path, (1100, 1400))
}

struct TrajectoryFigure<'a>(&'a Report);

impl phil_tools_common::plot_file::Figure for TrajectoryFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        draw(self.0, root)
    }
}

fn draw<DB: DrawingBackend>(report: &Report, root: &DrawingArea<DB, Shift>) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e:?}");
    root.fill(&WHITE).map_err(err)?;
    let (top, bottom) = root.split_vertically(1000);
    draw_paths(report, &top)?;
    draw_errors(report, &bottom)
}

/// Position error against time, phil vs baseline (the paths overlap at field scale).
fn draw_errors<DB: DrawingBackend>(report: &Report, area: &DrawingArea<DB, Shift>) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e:?}");
    let t0 = report.estimate.first().map(|e| e.0).unwrap_or(0.0);
    let est: Vec<(f64, f64)> = report
        .estimate
        .iter()
        .zip(report.truth_path.iter())
        .map(|((t, e), tr)| (t - t0, 100.0 * (e[0] - tr[0]).hypot(e[1] - tr[1])))
        .collect();
    let base: Vec<(f64, f64)> = report
        .baseline_path
        .iter()
        .zip(report.truth_path.iter())
        .zip(report.estimate.iter())
        .map(|((b, tr), (t, _))| (t - t0, 100.0 * (b[0] - tr[0]).hypot(b[1] - tr[1])))
        .collect();
    let t_max = est.last().map(|e| e.0).unwrap_or(1.0).max(1e-3);
    let e_max = est
        .iter()
        .chain(base.iter())
        .map(|e| e.1)
        .fold(1.0, f64::max)
        * 1.1;
    let mut chart = ChartBuilder::on(area)
        .caption("position error vs truth", ("sans-serif", 22))
        .margin(20)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_max, 0.0..e_max)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("time since start (s)")
        .y_desc("error (cm)")
        .label_style(("sans-serif", 18))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(err)?;
    let orange = RGBColor(230, 120, 0);
    let blue = RGBColor(20, 90, 220);
    chart
        .draw_series(LineSeries::new(base, orange.stroke_width(2)))
        .map_err(err)?
        .label("baseline")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], orange.stroke_width(2)));
    chart
        .draw_series(LineSeries::new(est, blue.stroke_width(2)))
        .map_err(err)?
        .label("phil EKF")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], blue.stroke_width(2)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 18))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(err)?;
    Ok(())
}

/// Equal scale on both axes: the square around `points` (the paths, and the tags if there are
/// any), with a margin, as (x0, x1, y0, y1).
fn square_frame<'a>(points: impl Iterator<Item = &'a (f64, f64)>) -> (f64, f64, f64, f64) {
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in points {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        (x0, x1, y0, y1) = (-1.0, 1.0, -1.0, 1.0);
    }
    let pad = 0.1 * (x1 - x0).max(y1 - y0).max(0.2);
    let (x0, x1, y0, y1) = (x0 - pad, x1 + pad, y0 - pad, y1 + pad);
    let side = (x1 - x0).max(y1 - y0);
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    (
        cx - side / 2.0,
        cx + side / 2.0,
        cy - side / 2.0,
        cy + side / 2.0,
    )
}

fn draw_paths<DB: DrawingBackend>(report: &Report, root: &DrawingArea<DB, Shift>) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e:?}");
    let truth: Vec<(f64, f64)> = report.truth_path.iter().map(|p| (p[0], p[1])).collect();
    let est: Vec<(f64, f64)> = report.estimate.iter().map(|(_, p)| (p[0], p[1])).collect();
    let base: Vec<(f64, f64)> = report.baseline_path.iter().map(|p| (p[0], p[1])).collect();
    let tags: Vec<(f64, f64)> = report
        .trial
        .field
        .values()
        .map(|t| (t.t_field_m[0], t.t_field_m[1]))
        .collect();

    let all = truth
        .iter()
        .chain(est.iter())
        .chain(base.iter())
        .chain(tags.iter());
    let (x0, x1, y0, y1) = square_frame(all);

    let f = &report.filter;
    let b = &report.baseline;
    let caption = format!(
        "{}: phil RMSE {:.1} cm (heading {:.2}°), baseline {:.1} cm",
        report.trial.meta.name,
        f.position_rmse_m * 100.0,
        f.heading_rmse_deg,
        b.position_rmse_m * 100.0
    );
    let mut chart = ChartBuilder::on(root)
        .caption(caption, ("sans-serif", 26))
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("field x (m)")
        .y_desc("field y (m)")
        .label_style(("sans-serif", 18))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(err)?;
    if !tags.is_empty() {
        chart
            .draw_series(tags.iter().map(|&(x, y)| {
                Rectangle::new(
                    [(x - 0.02, y - 0.02), (x + 0.02, y + 0.02)],
                    RGBColor(150, 150, 150).filled(),
                )
            }))
            .map_err(err)?
            .label("tags")
            .legend(|(x, y)| {
                Rectangle::new(
                    [(x + 5, y - 5), (x + 15, y + 5)],
                    RGBColor(150, 150, 150).filled(),
                )
            });
    }
    let orange = RGBColor(230, 120, 0);
    let blue = RGBColor(20, 90, 220);
    chart
        .draw_series(LineSeries::new(truth.clone(), BLACK.stroke_width(4)))
        .map_err(err)?
        .label("truth (motion capture)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(4)));
    chart
        .draw_series(LineSeries::new(base, orange.stroke_width(2)))
        .map_err(err)?
        .label(format!(
            "baseline: wheels + IMU yaw ({:.1} cm RMS)",
            b.position_rmse_m * 100.0
        ))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], orange.stroke_width(2)));
    chart
        .draw_series(LineSeries::new(est, blue.stroke_width(2)))
        .map_err(err)?
        .label(format!(
            "phil EKF ({:.1} cm RMS)",
            f.position_rmse_m * 100.0
        ))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], blue.stroke_width(2)));
    if let Some(&(x, y)) = truth.first() {
        chart
            .draw_series(std::iter::once(Circle::new((x, y), 7, GREEN.filled())))
            .map_err(err)?
            .label("start")
            .legend(|(x, y)| Circle::new((x + 10, y), 5, GREEN.filled()));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 18))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(err)?;
    Ok(())
}
