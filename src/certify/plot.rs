//! The figure of `milc certify --plot`: against frequency, both on log
//! axes, with the line 1 above which the error grows: the plain update's
//! one-step factor on the measured plant, the growth `G_K` over the trial
//! budget of the iteration as built (measured plant, and the worst plant
//! within the margin), and `G_K` with the recommended cutoff. Uncertified
//! lines are left out of the last three.

use plotters::prelude::*;

use super::Certificate;
use crate::error::{Error, Result};
use crate::figure::{
    draw_column, log_key_points, log_tick, split_right, LegendEntry, Mark, CAPTION_FONT, LABEL_FONT,
};

fn perr<E: std::fmt::Debug>(e: E) -> Error {
    Error::Numeric(format!("plot: {e:?}"))
}

/// The figure as SVG text.
pub fn certificate_svg(c: &Certificate) -> Result<String> {
    let f: Vec<f64> = c.lines.iter().map(|l| l.f_hz).collect();
    let (f0, f1) = (f[0], f[f.len() - 1].max(f[0] * 1.01));
    let series: Vec<(&str, RGBColor, Vec<(f64, f64)>)> = [
        (
            "plain update (no filter), one trial, measured plant",
            RGBColor(31, 119, 180),
            c.lines
                .iter()
                .map(|l| Some(l.contraction))
                .collect::<Vec<_>>(),
        ),
        (
            "as built: growth G_K, worst within the margin",
            RGBColor(170, 170, 170),
            c.lines
                .iter()
                .map(|l| l.verdict.is_certified().then_some(l.growth_worst))
                .collect(),
        ),
        (
            "as built: growth G_K, measured plant",
            RGBColor(44, 160, 44),
            c.lines
                .iter()
                .map(|l| l.verdict.is_certified().then_some(l.growth))
                .collect(),
        ),
        (
            "with the recommended filter: G_K",
            RGBColor(214, 39, 40),
            c.lines
                .iter()
                .map(|l| {
                    l.growth_with_recommended_q
                        .filter(|_| l.verdict.is_certified())
                })
                .collect(),
        ),
    ]
    .into_iter()
    .filter_map(|(name, col, v)| {
        let pts: Vec<(f64, f64)> = f
            .iter()
            .zip(v)
            .filter_map(|(&x, y)| y.map(|y| (x, y.clamp(1e-9, 1e12))))
            .collect();
        (!pts.is_empty()).then_some((name, col, pts))
    })
    .collect();
    let ymax = series
        .iter()
        .flat_map(|s| s.2.iter().map(|p| p.1))
        .fold(2.0f64, f64::max)
        * 1.5;
    let ymin = series
        .iter()
        .flat_map(|s| s.2.iter().map(|p| p.1))
        .fold(0.5f64, f64::min)
        .max(1e-8)
        / 1.5;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 600)).into_drawing_area();
        root.fill(&WHITE).map_err(perr)?;
        // The legend in a strip of its own: it covers no line.
        let mut entries = vec![LegendEntry::new(
            "1: the error grows above",
            BLACK,
            Mark::Line,
        )];
        entries.extend(
            series
                .iter()
                .map(|(n, c, _)| LegendEntry::new(*n, *c, Mark::Line)),
        );
        let (plot, legend) = split_right(&root, &entries);
        let mut chart = ChartBuilder::on(&plot)
            .caption(
                format!(
                    "{:?}: growth of the Q-weighted error over {} trials",
                    c.method, c.trial_budget
                ),
                ("sans-serif", CAPTION_FONT),
            )
            .margin(10)
            .x_label_area_size(44)
            .y_label_area_size(80)
            .build_cartesian_2d(
                // A label in every decade of the band (plotters' own log
                // axis labels only powers of ten: none below 100 Hz for a
                // band from 11 Hz).
                (f0..f1).log_scale().with_key_points(log_key_points(f0, f1)),
                (ymin..ymax).log_scale(),
            )
            .map_err(perr)?;
        chart
            .configure_mesh()
            .x_desc("frequency f [Hz]")
            .y_desc("factor [-]")
            .label_style(("sans-serif", LABEL_FONT))
            .axis_desc_style(("sans-serif", LABEL_FONT))
            .x_label_formatter(&|v| log_tick(*v))
            .draw()
            .map_err(perr)?;
        chart
            .draw_series(LineSeries::new(
                [(f0, 1.0), (f1, 1.0)],
                BLACK.stroke_width(1),
            ))
            .map_err(perr)?;
        for (_, col, pts) in series {
            chart
                .draw_series(LineSeries::new(pts, col.stroke_width(2)))
                .map_err(perr)?;
        }
        if let Some(l) = legend {
            draw_column(&l, &entries, 40)?;
        }
        root.present().map_err(perr)?;
    }
    Ok(svg)
}
