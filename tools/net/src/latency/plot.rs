//! `--plot FILE`: an RTT histogram and the offset over time, PNG or SVG by extension. Text uses
//! the embedded DejaVu font (as `phil-eval`'s plots), so no system fonts are needed.

use std::path::Path;

use anyhow::{Result, anyhow};
use phil_tools_common::plotters::coord::Shift;
use phil_tools_common::plotters::prelude::*;

use super::prober::Run;
use super::report::Summary;

/// Most points drawn in the offset panel; longer runs are thinned evenly.
const MAX_POINTS: usize = 20_000;

pub fn plot(run: &Run, summary: &Summary, path: &Path) -> Result<()> {
    phil_tools_common::plot_file::write(&LatencyFigure(run, summary), path, (1100, 900))
}

struct LatencyFigure<'a>(&'a Run, &'a Summary);

impl phil_tools_common::plot_file::Figure for LatencyFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        draw(self.0, self.1, root)
    }
}

fn draw<DB: DrawingBackend>(run: &Run, s: &Summary, root: &DrawingArea<DB, Shift>) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e:?}");
    root.fill(&WHITE).map_err(err)?;
    let (top, bottom) = root.split_vertically(420);
    histogram(run, s, &top)?;
    offsets(run, s, &bottom)
}

fn histogram<DB: DrawingBackend>(
    run: &Run,
    s: &Summary,
    area: &DrawingArea<DB, Shift>,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e:?}");
    let rtts: Vec<f64> = run.probes.iter().filter_map(|p| p.rtt_us()).collect();
    let Some(r) = s.rtt else {
        area.draw(&Text::new(
            "no replies: nothing to plot",
            (40, 40),
            ("sans-serif", 22),
        ))
        .map_err(err)?;
        return Ok(());
    };
    // Up to the p99 plus a margin, unless a thin tail would squash the bulk into one bar: the
    // long tail is in the table and the caption.
    let lo = r.min;
    let top_of_bulk = r.p99.min(3.0 * r.p90.max(r.p50));
    let hi = (top_of_bulk + (top_of_bulk - r.min) * 0.25).max(lo + 1.0);
    let bins = 60usize;
    let width = (hi - lo) / bins as f64;
    let mut counts = vec![0u32; bins];
    let mut beyond = 0u32;
    for v in &rtts {
        let b = ((v - lo) / width).floor();
        if b >= bins as f64 {
            beyond += 1;
        } else {
            counts[b.max(0.0) as usize] += 1;
        }
    }
    let top = counts.iter().copied().max().unwrap_or(1).max(1);
    let caption = format!(
        "round trip: p50 {:.0} µs, p99 {:.0} µs, {} beyond the axis (max {:.0} µs)",
        r.p50, r.p99, beyond, r.max
    );
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 20))
        .margin(18)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(lo..hi, 0u32..(top + top / 10 + 1))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("round trip (µs)")
        .y_desc("probes")
        .label_style(("sans-serif", 16))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(err)?;
    let blue = RGBColor(20, 90, 220);
    chart
        .draw_series(counts.iter().enumerate().map(|(i, &c)| {
            let x0 = lo + i as f64 * width;
            Rectangle::new([(x0, 0), (x0 + width, c)], blue.mix(0.7).filled())
        }))
        .map_err(err)?;
    Ok(())
}

fn offsets<DB: DrawingBackend>(run: &Run, s: &Summary, area: &DrawingArea<DB, Shift>) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e:?}");
    let Some(c) = s.clock else {
        return Ok(());
    };
    let f = c.fit;
    let t0 = run.started_local_us;
    let answered: Vec<_> = run
        .probes
        .iter()
        .filter(|p| {
            p.reply
                .is_some_and(|r| r.server_session == f.server_session)
        })
        .collect();
    let step = answered.len().div_ceil(MAX_POINTS).max(1);
    let mut raw = Vec::new();
    let mut online = Vec::new();
    for p in answered.iter().step_by(step) {
        let (Some(o), Some(r)) = (p.offset_us(), p.reply) else {
            continue;
        };
        let t_mid = p.t1_local_us / 2 + r.t4_local_us / 2;
        let t = t_mid.saturating_sub(t0) as f64 / 1e6;
        raw.push((t, o - f.offset_at(t_mid)));
        if let Some((on, _)) = p.online_offset_us {
            online.push((t, on - f.offset_at(r.t4_local_us)));
        }
    }
    // The band that matters: a few uncertainties either side, so single slow exchanges (whose
    // offsets are off by up to half their RTT) do not flatten the picture.
    let band = (4.0 * f.uncertainty_us).max(20.0);
    let t_max = raw.last().map_or(1.0, |p| p.0).max(1e-3);
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!(
                "clock offset minus the run's fit ({:+.1} µs ± {:.1} µs, drift {:+.2} ppm)",
                f.offset_us, f.uncertainty_us, f.drift_ppm
            ),
            ("sans-serif", 20),
        )
        .margin(18)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_max, -band..band)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("time since start (s)")
        .y_desc("µs")
        .label_style(("sans-serif", 16))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(err)?;
    let grey = RGBColor(120, 120, 120);
    let orange = RGBColor(230, 120, 0);
    let green = RGBColor(0, 150, 80);
    chart
        .draw_series(
            raw.iter()
                .filter(|p| p.1.abs() <= band)
                .map(|&p| Circle::new(p, 2, grey.mix(0.6).filled())),
        )
        .map_err(err)?
        .label("each exchange's own offset")
        .legend(move |(x, y)| Circle::new((x + 10, y), 3, grey.filled()));
    chart
        .draw_series(LineSeries::new(
            online.iter().map(|&(t, v)| (t, v.clamp(-band, band))),
            orange.stroke_width(2),
        ))
        .map_err(err)?
        .label("running estimate (what the rio-client would use)")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], orange.stroke_width(2)));
    for sign in [-1.0, 1.0] {
        chart
            .draw_series(LineSeries::new(
                [
                    (0.0, sign * f.uncertainty_us),
                    (t_max, sign * f.uncertainty_us),
                ],
                green.stroke_width(1),
            ))
            .map_err(err)?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(err)?;
    Ok(())
}
