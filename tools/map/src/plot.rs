//! The map from above: the robot's path, each tag with the way it faces and its position
//! uncertainty ellipse, and a reference layout if one is given. PNG or SVG by extension.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Result, anyhow};
use nalgebra::{Isometry3, Matrix2, Vector3};
use phil_tools_common::plotters::coord::Shift;
use phil_tools_common::plotters::prelude::*;

use super::solve::MapResult;

/// Ellipses are drawn at this many σ, so millimetre uncertainties show at room scale.
pub const ELLIPSE_SIGMAS: f64 = 10.0;

pub fn plot(
    result: &MapResult,
    reference: Option<&BTreeMap<u32, Isometry3<f64>>>,
    path: &Path,
) -> Result<()> {
    phil_tools_common::plot_file::write(&MapFigure { result, reference }, path, (1200, 1200))
}

struct MapFigure<'a> {
    result: &'a MapResult,
    reference: Option<&'a BTreeMap<u32, Isometry3<f64>>>,
}

impl phil_tools_common::plot_file::Figure for MapFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        draw(self, root)
    }
}

/// The xy ellipse of a 2×2 covariance at `k` σ, as a closed polyline.
fn ellipse(cx: f64, cy: f64, cov: &Matrix2<f64>, k: f64) -> Vec<(f64, f64)> {
    let eig = cov.symmetric_eigen();
    let (a, b) = (
        eig.eigenvalues[0].max(0.0).sqrt() * k,
        eig.eigenvalues[1].max(0.0).sqrt() * k,
    );
    let (u, v) = (eig.eigenvectors.column(0), eig.eigenvectors.column(1));
    (0..=48)
        .map(|i| {
            let t = std::f64::consts::TAU * i as f64 / 48.0;
            let (s, c) = t.sin_cos();
            (
                cx + a * c * u[0] + b * s * v[0],
                cy + a * c * u[1] + b * s * v[1],
            )
        })
        .collect()
}

fn draw<DB: DrawingBackend>(fig: &MapFigure<'_>, root: &DrawingArea<DB, Shift>) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e:?}");
    root.fill(&WHITE).map_err(err)?;
    let r = fig.result;
    let path: Vec<(f64, f64)> = r.trajectory.iter().map(|(_, p)| (p[0], p[1])).collect();
    let tags: Vec<(f64, f64)> = r
        .tags
        .iter()
        .map(|t| {
            (
                t.field_from_tag.translation.x,
                t.field_from_tag.translation.y,
            )
        })
        .collect();
    let refs: Vec<(f64, f64)> = fig
        .reference
        .map(|m| {
            m.values()
                .map(|p| (p.translation.x, p.translation.y))
                .collect()
        })
        .unwrap_or_default();
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in path.iter().chain(tags.iter()).chain(refs.iter()) {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (-1.0, 1.0, -1.0, 1.0);
    }
    let pad = 0.08 * (x1 - x0).max(y1 - y0).max(0.5);
    let side = (x1 - x0).max(y1 - y0) + 2.0 * pad;
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let arrow = 0.04 * side;
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!(
                "phil-map: {} tags, median σ {:.1} mm (ellipses {ELLIPSE_SIGMAS}σ)",
                r.tags.len(),
                r.median_sigma_m().unwrap_or(f64::NAN) * 1000.0
            ),
            ("sans-serif", 24),
        )
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(70)
        .build_cartesian_2d(
            cx - side / 2.0..cx + side / 2.0,
            cy - side / 2.0..cy + side / 2.0,
        )
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("field x (m)")
        .y_desc("field y (m)")
        .label_style(("sans-serif", 18))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(err)?;
    let grey = RGBColor(150, 150, 150);
    if !refs.is_empty() {
        chart
            .draw_series(
                refs.iter()
                    .map(|&(x, y)| Cross::new((x, y), 6, grey.stroke_width(2))),
            )
            .map_err(err)?
            .label("reference layout")
            .legend(move |(x, y)| Cross::new((x + 10, y), 5, grey.stroke_width(2)));
    }
    let blue = RGBColor(20, 90, 220);
    chart
        .draw_series(LineSeries::new(path, blue.stroke_width(2)))
        .map_err(err)?
        .label("robot path (solved)")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], blue.stroke_width(2)));
    let red = RGBColor(200, 30, 30);
    for t in &r.tags {
        let p = t.field_from_tag.translation;
        let f = t.field_from_tag.rotation * Vector3::x();
        let h = f.xy().norm().max(1e-9);
        let c = t.covariance.fixed_view::<2, 2>(3, 3).into_owned();
        let moved = matches!(t.deviation, Some((_, _, true)));
        let col = if moved { RGBColor(230, 120, 0) } else { red };
        chart
            .draw_series(std::iter::once(PathElement::new(
                ellipse(p.x, p.y, &c, ELLIPSE_SIGMAS),
                col.stroke_width(1),
            )))
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(p.x, p.y), (p.x + arrow * f.x / h, p.y + arrow * f.y / h)],
                col.stroke_width(2),
            )))
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(Circle::new((p.x, p.y), 3, col.filled())))
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(Text::new(
                format!("{}", t.id),
                (p.x, p.y),
                ("sans-serif", 14),
            )))
            .map_err(err)?;
    }
    chart
        .draw_series(std::iter::once(Circle::new((cx + side, cy + side), 0, red)))
        .map_err(err)?
        .label("tag: position, facing, uncertainty")
        .legend(move |(x, y)| Circle::new((x + 10, y), 4, red.filled()));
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
