//! SVG figures in the paper's form (Section 5.2), with plotters' SVG backend
//! only (text is left to the browser's fonts: no system font is needed):
//!
//! - Figure 8: the desired trajectory `r_d` (mm over s);
//! - Figure 9: RMS of `e_z` and `e_c` per iteration, um, log scale;
//! - Figure 10: `e_z` of the last iteration of each run overlaid, um over s;
//! - Figure 11: the feedback effort `u_c` of the last iteration, mm/s over s.
//!
//! `--plot out.svg` writes the four as panels of one file; `--plot DIR`
//! (any path not ending in `.svg`) writes `DIR/fig08_reference.svg`,
//! `fig09_rms.svg`, `fig10_e_z.svg`, `fig11_u_c.svg`. Long signals are
//! reduced to a min/max envelope per horizontal pixel, so peaks survive and
//! files stay small.

use std::path::{Path, PathBuf};

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::{Reading, Report, TrialSignals};
use crate::error::{Error, Result};
use crate::figure::{
    caption_font, draw_column, log_tick, overlay_stroke, split_right, IterationAxis, LegendEntry,
    Mark, LABEL_FONT,
};
use crate::metrics::UM_PER_MM;

/// The signals the time-domain figures show: the last trial of each run.
#[derive(Debug, Clone)]
pub struct PlotData {
    /// `(dir, last iteration, its signals)` per run.
    pub last: Vec<(String, u32, TrialSignals)>,
}

impl PlotData {
    /// Read the last trial of every run of `report`.
    pub fn read(report: &Report, reading: &Reading) -> Result<Self> {
        let mut last = Vec::new();
        for run in &report.runs {
            if let Some(it) = run.iterations.last() {
                let group: Vec<std::path::PathBuf> = if it.repeats.is_empty() {
                    vec![Path::new(&it.file).to_path_buf()]
                } else {
                    it.repeats.iter().map(std::path::PathBuf::from).collect()
                };
                let s = TrialSignals::read_group(&group, reading)?;
                last.push((run.dir.clone(), it.iteration, s));
            }
        }
        Ok(PlotData { last })
    }
}

const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

fn color(i: usize) -> RGBColor {
    COLORS[i % COLORS.len()]
}

type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;

/// The legend's first row, px below the top of its strip: level with the
/// top of the plot area under the caption.
const LEGEND_TOP: i32 = 48;

fn perr(e: impl std::fmt::Display) -> Error {
    Error::Numeric(format!("plot: {e}"))
}

/// Min/max envelope of `y` (sampled at `ts`) in at most `buckets` buckets, as `(t, y)` points.
pub fn envelope(y: &[f64], ts: f64, buckets: usize) -> Vec<(f64, f64)> {
    let n = y.len();
    if n <= 2 * buckets {
        return y
            .iter()
            .enumerate()
            .map(|(k, &v)| (k as f64 * ts, v))
            .collect();
    }
    let size = n.div_ceil(buckets);
    let mut out = Vec::with_capacity(2 * buckets);
    for (b, chunk) in y.chunks(size).enumerate() {
        let base = b * size;
        let (mut imin, mut imax) = (0, 0);
        for (i, &v) in chunk.iter().enumerate() {
            if v < chunk[imin] {
                imin = i;
            }
            if v > chunk[imax] {
                imax = i;
            }
        }
        let (a, c) = if imin <= imax {
            (imin, imax)
        } else {
            (imax, imin)
        };
        out.push(((base + a) as f64 * ts, chunk[a]));
        if c != a {
            out.push(((base + c) as f64 * ts, chunk[c]));
        }
    }
    out
}

fn range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9 * hi.abs().max(1.0));
    (lo - pad, hi + pad)
}

/// A linear-axis tick: decimals for a tenth of the axis span, and no `-0.0`.
fn lin_tick(v: f64, span: f64) -> String {
    let step = (span / 10.0).max(f64::MIN_POSITIVE);
    let decimals = (-step.log10().floor()).clamp(0.0, 9.0) as usize;
    let v = if v.abs() < 1e-9 * span { 0.0 } else { v };
    format!("{v:.decimals$}")
}

/// A chart over time `[0, t_end]` s with a linear y axis `lo..hi` and its mesh drawn.
fn time_chart<'a, 'b>(
    area: &'a Area<'b>,
    caption: &str,
    y_desc: &str,
    t_end: f64,
    (lo, hi): (f64, f64),
) -> Result<ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>> {
    let mut chart = ChartBuilder::on(area)
        .caption(
            caption,
            ("sans-serif", caption_font(caption, area.dim_in_pixel().0)),
        )
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(72)
        .build_cartesian_2d(0.0..t_end, lo..hi)
        .map_err(perr)?;
    chart
        .configure_mesh()
        .x_desc("time t [s]")
        .y_desc(y_desc)
        .label_style(("sans-serif", LABEL_FONT))
        .axis_desc_style(("sans-serif", LABEL_FONT))
        .y_label_formatter(&|v| lin_tick(*v, hi - lo))
        .draw()
        .map_err(perr)?;
    Ok(chart)
}

/// Figure 8: the reference of every run, one series per distinct `r_d`
/// (runs that follow the same reference share one, named by all of them),
/// so that runs of different trajectories are seen to be different.
/// One legend entry per curve, in the curves' colours and strokes
/// ([`overlay_stroke`] of `base` px).
fn curve_entries(series: &[(String, Vec<(f64, f64)>)], base: u32) -> Vec<LegendEntry> {
    let n = series.len();
    series
        .iter()
        .enumerate()
        .map(|(i, (l, _))| {
            LegendEntry::new(l.clone(), color(i), Mark::Line)
                .with_stroke(overlay_stroke(i, n, base))
        })
        .collect()
}

/// A time chart's curves, one colour and stroke each (the legend's
/// `entries`: the first widest and translucent, so that curves that
/// coincide are all seen), and their legend in its strip.
fn draw_curves(
    chart: &mut ChartContext<'_, SVGBackend<'_>, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    series: Vec<(String, Vec<(f64, f64)>)>,
    legend: Option<Area>,
    entries: &[LegendEntry],
) -> Result<()> {
    for ((_, pts), e) in series.into_iter().zip(entries) {
        chart
            .draw_series(LineSeries::new(
                pts,
                e.color.mix(e.opacity).stroke_width(e.width),
            ))
            .map_err(perr)?;
    }
    if let Some(l) = legend {
        draw_column(&l, entries, LEGEND_TOP)?;
    }
    Ok(())
}

fn fig_reference(area: &Area, data: &PlotData) -> Result<()> {
    let mut refs: Vec<(Vec<String>, &TrialSignals)> = Vec::new();
    for (dir, _, s) in &data.last {
        match refs
            .iter_mut()
            .find(|(_, r)| r.ts == s.ts && r.r_d == s.r_d)
        {
            Some((dirs, _)) => dirs.push(dir.clone()),
            None => refs.push((vec![dir.clone()], s)),
        }
    }
    if refs.is_empty() {
        return Ok(());
    }
    let series: Vec<(String, Vec<(f64, f64)>)> = refs
        .iter()
        .map(|(dirs, s)| (dirs.join(", "), envelope(&s.r_d, s.ts, 1500)))
        .collect();
    let t_end = refs
        .iter()
        .map(|(_, s)| (s.r_d.len().max(2) - 1) as f64 * s.ts)
        .fold(0.0, f64::max)
        .max(1e-9);
    let (lo, hi) = range(series.iter().flat_map(|(_, p)| p.iter().map(|q| q.1)));
    let entries = curve_entries(&series, 2);
    let (plot, legend) = split_right(area, &entries);
    let mut chart = time_chart(
        &plot,
        "Desired trajectory r_d (Fig. 8)",
        "position r_d [mm]",
        t_end,
        (lo, hi),
    )?;
    draw_curves(&mut chart, series, legend, &entries)
}

const FIG9_CAPTION: &str = "RMS of the tracking errors per iteration (Fig. 9)";

/// Figure 9: RMS per iteration, log scale.
fn fig_rms(area: &Area, report: &Report) -> Result<()> {
    let j_max = report
        .runs
        .iter()
        .flat_map(|r| r.iterations.iter().map(|i| i.iteration))
        .max()
        .unwrap_or(1)
        .max(1) as f64;
    let vals = report
        .runs
        .iter()
        .flat_map(|r| {
            r.iterations
                .iter()
                .flat_map(|i| [i.rms_e_z_um, i.rms_e_c_um])
        })
        .filter(|v| *v > 0.0);
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for v in vals {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        (lo, hi) = (1e-3, 1.0);
    }
    let j_lo = report
        .runs
        .iter()
        .flat_map(|r| r.iterations.iter().map(|i| i.iteration))
        .min()
        .unwrap_or(0);
    let mut entries = Vec::new();
    for (i, run) in report.runs.iter().enumerate() {
        entries.push(LegendEntry::new(
            format!("{} RMS e_z", run.dir),
            color(i),
            Mark::Line,
        ));
        entries.push(LegendEntry::new(
            format!("{} RMS e_c", run.dir),
            color(i),
            Mark::Dashed,
        ));
    }
    let (plot, legend) = split_right(area, &entries);
    let mut chart = ChartBuilder::on(&plot)
        .caption(
            FIG9_CAPTION,
            (
                "sans-serif",
                caption_font(FIG9_CAPTION, plot.dim_in_pixel().0),
            ),
        )
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(72)
        .build_cartesian_2d(
            // Whole iterations only.
            IterationAxis::new(j_lo, j_max as u32, 12),
            (lo / 2.0..hi * 2.0).log_scale(),
        )
        .map_err(perr)?;
    chart
        .configure_mesh()
        .x_desc("iteration j")
        .y_desc("RMS error [um]")
        .label_style(("sans-serif", LABEL_FONT))
        .axis_desc_style(("sans-serif", LABEL_FONT))
        .y_label_formatter(&|v| log_tick(*v))
        .draw()
        .map_err(perr)?;
    for (i, run) in report.runs.iter().enumerate() {
        let c = color(i);
        for (dashed, f) in [
            (
                false,
                (|it: &super::IterationFigures| it.rms_e_z_um)
                    as fn(&super::IterationFigures) -> f64,
            ),
            (true, |it| it.rms_e_c_um),
        ] {
            let pts: Vec<(f64, f64)> = run
                .iterations
                .iter()
                .map(|it| (it.iteration as f64, f(it).max(lo / 2.0)))
                .collect();
            if dashed {
                chart
                    .draw_series(DashedLineSeries::new(pts.clone(), 6, 4, c.stroke_width(2)))
                    .map_err(perr)?;
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 3, c.filled())))
                    .map_err(perr)?;
            } else {
                chart
                    .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))
                    .map_err(perr)?;
                chart
                    .draw_series(pts.iter().map(|&p| Cross::new(p, 4, c.stroke_width(2))))
                    .map_err(perr)?;
            }
        }
    }
    if let Some(l) = legend {
        draw_column(&l, &entries, LEGEND_TOP)?;
    }
    Ok(())
}

/// Figures 10 and 11: a signal of the last iteration, overlaid per run.
fn fig_overlay(
    area: &Area,
    data: &PlotData,
    caption: &str,
    y_desc: &str,
    pick: fn(&TrialSignals) -> Option<Vec<f64>>,
    missing: &str,
) -> Result<()> {
    let series: Vec<(String, Vec<(f64, f64)>)> = data
        .last
        .iter()
        .filter_map(|(dir, j, s)| {
            pick(s).map(|v| (format!("{dir} (j = {j})"), envelope(&v, s.ts, 1500)))
        })
        .collect();
    let t_end = data
        .last
        .iter()
        .map(|(_, _, s)| (s.e_z.len().max(2) - 1) as f64 * s.ts)
        .fold(0.0, f64::max)
        .max(1e-9);
    let range_y = range(series.iter().flat_map(|(_, p)| p.iter().map(|q| q.1)));
    let entries = curve_entries(&series, 1);
    let (plot, legend) = split_right(area, &entries);
    let mut chart = time_chart(&plot, caption, y_desc, t_end, range_y)?;
    if series.is_empty() {
        // An empty frame would read as a signal at zero. The note centred,
        // broken at its "; " into lines, so that it stays inside the panel.
        let (w, h) = plot.dim_in_pixel();
        let style = ("sans-serif", LABEL_FONT).into_font().color(&BLACK).pos(
            plotters::style::text_anchor::Pos::new(
                plotters::style::text_anchor::HPos::Center,
                plotters::style::text_anchor::VPos::Center,
            ),
        );
        for (k, line) in missing.split("; ").enumerate() {
            plot.draw(&Text::new(
                line.to_string(),
                (w as i32 / 2, h as i32 / 2 + 22 * k as i32),
                style.clone(),
            ))
            .map_err(perr)?;
        }
    }
    draw_curves(&mut chart, series, legend, &entries)
}

fn fig_e_z(area: &Area, data: &PlotData) -> Result<()> {
    fig_overlay(
        area,
        data,
        "Table error e_z = r_d - y_t, last iteration (Fig. 10)",
        "e_z [um]",
        |s| Some(s.e_z.iter().map(|v| v * UM_PER_MM).collect()),
        "",
    )
}

fn fig_u_c(area: &Area, data: &PlotData) -> Result<()> {
    fig_overlay(
        area,
        data,
        "Feedback effort u_c = K_pp (r - y_m), last iteration (Fig. 11)",
        "u_c [mm/s]",
        |s| s.u_c.clone(),
        "not known: the trials have no u_c column; pass --config for u_c = kpp (r - y_m)",
    )
}

type Figure = fn(&Area, &Report, &PlotData) -> Result<()>;

const FIGURES: [(&str, Figure); 4] = [
    ("fig08_reference.svg", |a, _, d| fig_reference(a, d)),
    ("fig09_rms.svg", |a, r, _| fig_rms(a, r)),
    ("fig10_e_z.svg", |a, _, d| fig_e_z(a, d)),
    ("fig11_u_c.svg", |a, _, d| fig_u_c(a, d)),
];

/// Where the figures go: `path` itself if it ends in `.svg` (one SVG of
/// four panels), else the four files of the folder `path`. Known before
/// anything is drawn, so that a command can plan and check its outputs
/// (`io::output::WritePlan`) before the work.
pub fn figure_files(path: &Path) -> Vec<PathBuf> {
    if is_single_file(path) {
        vec![path.to_path_buf()]
    } else {
        FIGURES.iter().map(|(name, _)| path.join(name)).collect()
    }
}

fn is_single_file(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("svg"))
}

/// Draw the figures: the SVG text of each file of [`figure_files`], in its
/// order. Nothing is written here: the caller commits them all or none.
pub fn render_figures(path: &Path, report: &Report, data: &PlotData) -> Result<Vec<String>> {
    if is_single_file(path) {
        let mut buf = String::new();
        {
            let root = SVGBackend::with_string(&mut buf, (1600, 1100)).into_drawing_area();
            root.fill(&WHITE).map_err(perr)?;
            let panels = root.split_evenly((2, 2));
            for (area, (_, f)) in panels.iter().zip(FIGURES.iter()) {
                f(area, report, data)?;
            }
            root.present().map_err(perr)?;
        }
        Ok(vec![buf])
    } else {
        let mut out = Vec::new();
        for (_, f) in FIGURES.iter() {
            let mut buf = String::new();
            {
                let root = SVGBackend::with_string(&mut buf, (1000, 600)).into_drawing_area();
                root.fill(&WHITE).map_err(perr)?;
                f(&root, report, data)?;
                root.present().map_err(perr)?;
            }
            out.push(buf);
        }
        Ok(out)
    }
}
