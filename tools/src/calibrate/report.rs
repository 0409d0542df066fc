//! What the fit tells the user: RMS overall and per image, parameter uncertainties, where in the
//! image the corners fell (so the user knows which areas still need the board), and a plot of
//! the residuals.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Result, anyhow};
use phil_tools_common::plotters::coord::Shift;
use phil_tools_common::plotters::prelude::*;

use phil_coproc::camera::model::CameraModel;

use super::fit::Calibration;

/// Cells of the coverage map across and down.
pub const COVERAGE_COLS: usize = 8;
pub const COVERAGE_ROWS: usize = 6;

/// Corners per cell of a `COVERAGE_COLS` × `COVERAGE_ROWS` grid over the image.
pub fn coverage(
    points: impl IntoIterator<Item = [f64; 2]>,
    w: u32,
    h: u32,
) -> Vec<[usize; COVERAGE_COLS]> {
    let mut g = vec![[0usize; COVERAGE_COLS]; COVERAGE_ROWS];
    for p in points {
        if !(p[0].is_finite() && p[1].is_finite()) {
            continue;
        }
        let c = ((p[0] + 0.5) / w as f64 * COVERAGE_COLS as f64).floor();
        let r = ((p[1] + 0.5) / h as f64 * COVERAGE_ROWS as f64).floor();
        if (0.0..COVERAGE_COLS as f64).contains(&c) && (0.0..COVERAGE_ROWS as f64).contains(&r) {
            g[r as usize][c as usize] += 1;
        }
    }
    g
}

/// The image regions (of a 3 × 3 split) with no corners in some of their cells: where the
/// distortion is least constrained. Corners of the image matter most.
pub fn missing_regions(g: &[[usize; COVERAGE_COLS]]) -> Vec<&'static str> {
    const NAMES: [[&str; 3]; 3] = [
        ["top-left", "top", "top-right"],
        ["left", "centre", "right"],
        ["bottom-left", "bottom", "bottom-right"],
    ];
    let band = |i: usize, n: usize| (3 * i / n).min(2);
    let mut empty = [[0usize; 3]; 3];
    for (r, row) in g.iter().enumerate() {
        for (c, n) in row.iter().enumerate() {
            if *n == 0 {
                empty[band(r, g.len())][band(c, COVERAGE_COLS)] += 1;
            }
        }
    }
    let mut out = Vec::new();
    for (r, row) in empty.iter().enumerate() {
        for (c, e) in row.iter().enumerate() {
            if *e > 0 {
                out.push(NAMES[r][c]);
            }
        }
    }
    out
}

/// The coverage map as text rows: corners per cell, `.` for none.
pub fn coverage_text(g: &[[usize; COVERAGE_COLS]]) -> String {
    let mut s = String::new();
    for row in g {
        s.push_str("   ");
        for n in row {
            if *n == 0 {
                s.push_str("     .");
            } else {
                let _ = write!(s, "{n:>6}");
            }
        }
        s.push('\n');
    }
    s
}

/// The whole text report.
pub fn text(cal: &Calibration) -> String {
    let mut s = String::new();
    let kept = cal.views.iter().filter(|v| !v.rejected).count();
    let corners: usize = cal.residuals.iter().filter(|r| r.inlier).count();
    let rejected_corners = cal.residuals.len() - corners;
    let _ = writeln!(
        s,
        "calibration: {} views used ({} rejected), {corners} corners ({rejected_corners} rejected as outliers), OpenCV pinhole + {} distortion coefficients",
        kept,
        cal.views.len() - kept,
        cal.parameter_names().len() - 4
    );
    let _ = writeln!(s, "reprojection RMS {:.3} px", cal.rms_px);
    let _ = writeln!(s, "parameters (± one standard deviation):");
    for ((name, v), sd) in cal
        .parameter_names()
        .iter()
        .zip(cal.parameters())
        .zip(&cal.sigma)
    {
        let unit = if name.starts_with('f') || name.starts_with('c') {
            " px"
        } else {
            ""
        };
        let _ = writeln!(s, "   {name:<3} {v:>12.6} ± {sd:.6}{unit}");
    }
    let _ = writeln!(s, "per image:");
    for v in &cal.views {
        if v.rejected {
            let _ = writeln!(
                s,
                "   {:<32} rejected (its RMS was far beyond the other views')",
                v.name
            );
        } else {
            let _ = writeln!(
                s,
                "   {:<32} RMS {:.3} px, {} corners{}, board at {:.2} m",
                v.name,
                v.rms_px,
                v.corners - v.rejected_corners,
                if v.rejected_corners > 0 {
                    format!(" ({} rejected)", v.rejected_corners)
                } else {
                    String::new()
                },
                v.camera_from_board.translation.vector.norm()
            );
        }
    }
    let g = coverage(
        cal.residuals
            .iter()
            .filter(|r| r.inlier)
            .map(|r| r.image_px),
        cal.model.width_px,
        cal.model.height_px,
    );
    let _ = writeln!(
        s,
        "coverage (corners per cell, {COVERAGE_COLS}x{COVERAGE_ROWS} over the image):"
    );
    s.push_str(&coverage_text(&g));
    let missing = missing_regions(&g);
    if missing.is_empty() {
        let _ = writeln!(s, "every part of the image has corners");
    } else {
        let _ = writeln!(
            s,
            "no corners in parts of: {} — add views with the board there (the distortion there is extrapolated)",
            missing.join(", ")
        );
    }
    s
}

/// An existing calibration against the new fit on the same views.
pub fn check_text(
    cal: &Calibration,
    old: &CameraModel,
    old_rms_px: f64,
    per_view: &[f64],
    name: &str,
) -> String {
    let mut s = String::new();
    let m = &cal.model;
    let _ = writeln!(
        s,
        "check of {name}: reprojection RMS {old_rms_px:.3} px on these views (this fit {:.3} px); worst view {:.3} px",
        cal.rms_px,
        per_view.iter().copied().fold(0.0, f64::max)
    );
    for (n, a, b, sd) in [
        ("fx", old.fx_px, m.fx_px, cal.sigma[0]),
        ("fy", old.fy_px, m.fy_px, cal.sigma[1]),
        ("cx", old.cx_px, m.cx_px, cal.sigma[2]),
        ("cy", old.cy_px, m.cy_px, cal.sigma[3]),
    ] {
        let _ = writeln!(
            s,
            "   {n}: {a:.2} px in the file, {b:.2} ± {sd:.2} px fitted ({:+.1} %, {:.0} σ)",
            100.0 * (a - b) / b,
            (a - b).abs() / sd.max(1e-12)
        );
    }
    // What a wrong focal length does to a tag's range: distance ∝ f.
    let _ = writeln!(
        s,
        "   with the file's focal length, tag ranges come out {:+.1} % and bearings' tangents {:+.1} %",
        100.0 * (old.fx_px / m.fx_px - 1.0),
        100.0 * (m.fx_px / old.fx_px - 1.0)
    );
    let verdict = if old_rms_px > (2.0 * cal.rms_px).max(cal.rms_px + 0.3) {
        "replace it with this calibration"
    } else {
        "it is consistent with these views"
    };
    let _ = writeln!(s, "   verdict: {verdict}");
    s
}

/// Residual plot: the residual vectors (inliers blue, outliers red) and their size against the
/// distance from the principal point.
pub fn plot(cal: &Calibration, path: &Path) -> Result<()> {
    phil_tools_common::plot_file::write(&Residuals(cal), path, (1200, 560))
}

struct Residuals<'a>(&'a Calibration);

impl phil_tools_common::plot_file::Figure for Residuals<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let cal = self.0;
        let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e:?}");
        root.fill(&WHITE).map_err(err)?;
        let (left, right) = root.split_horizontally(560);
        let lim = cal
            .residuals
            .iter()
            .map(|r| r.error_px[0].abs().max(r.error_px[1].abs()))
            .fold(0.5f64, f64::max)
            .min(5.0);
        let mut a = ChartBuilder::on(&left)
            .caption(
                format!("residuals (RMS {:.3} px)", cal.rms_px),
                ("sans-serif", 20),
            )
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(48)
            .build_cartesian_2d(-lim..lim, -lim..lim)
            .map_err(err)?;
        a.configure_mesh()
            .x_desc("x error, px")
            .y_desc("y error, px")
            .draw()
            .map_err(err)?;
        a.draw_series(cal.residuals.iter().map(|r| {
            let c = if r.inlier {
                BLUE.mix(0.35)
            } else {
                RED.mix(0.9)
            };
            Circle::new(
                (
                    r.error_px[0].clamp(-lim, lim),
                    r.error_px[1].clamp(-lim, lim),
                ),
                2,
                c.filled(),
            )
        }))
        .map_err(err)?;
        let m = &cal.model;
        let radius = |p: [f64; 2]| (p[0] - m.cx_px).hypot(p[1] - m.cy_px);
        let rmax = (m.cx_px.hypot(m.cy_px))
            .max((m.width_px as f64 - m.cx_px).hypot(m.height_px as f64 - m.cy_px));
        let emax = cal
            .residuals
            .iter()
            .map(|r| r.error_px[0].hypot(r.error_px[1]))
            .fold(0.5f64, f64::max)
            .min(5.0);
        let mut b = ChartBuilder::on(&right)
            .caption("residual size across the image", ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(48)
            .build_cartesian_2d(0.0..rmax, 0.0..emax)
            .map_err(err)?;
        b.configure_mesh()
            .x_desc("distance from the principal point, px")
            .y_desc("|error|, px")
            .draw()
            .map_err(err)?;
        b.draw_series(cal.residuals.iter().map(|r| {
            let c = if r.inlier {
                BLUE.mix(0.35)
            } else {
                RED.mix(0.9)
            };
            Circle::new(
                (
                    radius(r.image_px),
                    r.error_px[0].hypot(r.error_px[1]).min(emax),
                ),
                2,
                c.filled(),
            )
        }))
        .map_err(err)?;
        Ok(())
    }
}
