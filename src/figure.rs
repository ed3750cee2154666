//! What every SVG figure of milc shares (`report --plot`, `identify
//! --plot`): integer ticks on an axis that counts iterations, and a legend
//! drawn in its own strip beside (or under) the plot, so that it never
//! covers data, whatever the data do (a legend inside the plot area hides
//! the curves of the corner it sits in, and which corner is empty depends
//! on the run).

use plotters::coord::ranged1d::{
    KeyPointHint, KeyPointWeight, NoDefaultFormatting, Ranged, ValueFormatter,
};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;

use crate::error::{Error, Result};

/// Ticks at whole iterations `lo..=hi`, every 1, 2, 5, 10, 20, ... so that
/// at most `max_labels` are shown: an iteration index is an integer, and
/// a tick between two (or the same integer printed twice, as rounding a
/// float axis's ticks gives) reads as a trial that does not exist.
pub fn integer_ticks(lo: u32, hi: u32, max_labels: usize) -> Vec<f64> {
    let span = hi.saturating_sub(lo) as u64;
    let max_labels = max_labels.max(2) as u64;
    let mut step = 1u64;
    let mut k = 0;
    while span / step + 1 > max_labels {
        step = [2, 5, 10][k % 3] * 10u64.pow(k as u32 / 3);
        k += 1;
    }
    let first = (lo as u64).div_ceil(step) * step;
    (first..=hi as u64)
        .step_by(step as usize)
        .map(|v| v as f64)
        .collect()
}

/// An iteration axis: linear over `range` (padded so that the first and
/// last points are not cut), with ticks and labels at the whole iterations
/// of [`integer_ticks`] only. (plotters' float axis puts its ticks at
/// fractions, and `WithKeyPoints` of a float axis has no label formatter.)
#[derive(Clone)]
pub struct IterationAxis {
    inner: RangedCoordf64,
    ticks: Vec<f64>,
}

impl IterationAxis {
    /// Iterations `lo..=hi`, padded by 0.2 of an iteration each side, at most `max_labels` ticks.
    pub fn new(lo: u32, hi: u32, max_labels: usize) -> Self {
        let hi = hi.max(lo + 1);
        IterationAxis {
            inner: (lo as f64 - 0.2..hi as f64 + 0.2).into(),
            ticks: integer_ticks(lo, hi, max_labels),
        }
    }
}

impl Ranged for IterationAxis {
    type FormatOption = NoDefaultFormatting;
    type ValueType = f64;
    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.inner.map(value, limit)
    }
    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        match hint.weight() {
            KeyPointWeight::Bold => self.ticks.clone(),
            // No light mesh lines between two iterations.
            KeyPointWeight::Any => vec![],
        }
    }
    fn range(&self) -> std::ops::Range<f64> {
        self.inner.range()
    }
}

impl ValueFormatter<f64> for IterationAxis {
    fn format(value: &f64) -> String {
        format!("{value:.0}")
    }
}

/// How a legend entry shows its series.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mark {
    /// A solid line.
    Line,
    /// A dashed line.
    Dashed,
    /// A filled dot (measured points).
    Dot,
    /// A cross (a level at single lines).
    Cross,
}

/// One entry of a legend.
#[derive(Debug, Clone, PartialEq)]
pub struct LegendEntry {
    pub label: String,
    pub color: RGBColor,
    pub mark: Mark,
    /// The line's width, px, and its opacity: the series' own (see [`overlay_stroke`]).
    pub width: u32,
    pub opacity: f64,
}

impl LegendEntry {
    pub fn new(label: impl Into<String>, color: RGBColor, mark: Mark) -> Self {
        LegendEntry {
            label: label.into(),
            color,
            mark,
            width: 2,
            opacity: 1.0,
        }
    }

    /// The entry drawn with the series' stroke `(width, opacity)`.
    pub fn with_stroke(mut self, (width, opacity): (u32, f64)) -> Self {
        self.width = width;
        self.opacity = opacity;
        self
    }
}

/// The stroke of series `i` of `n` drawn over each other on one time axis
/// (Figs. 8, 10, 11): `(width, opacity)`. Two quantised error traces of
/// about the same size (DILC's and MILC's e_z at the table encoder's 0.25
/// um steps) cover each other sample for sample when drawn alike: the last
/// drawn hides the first. So the first is drawn widest and translucent and
/// each later one narrower on top: where they coincide the first shows as
/// a halo around the second, where they differ each is seen.
pub fn overlay_stroke(i: usize, n: usize, base: u32) -> (u32, f64) {
    let later = n.saturating_sub(i + 1) as u32;
    (base + 2 * later, if later > 0 { 0.55 } else { 1.0 })
}

/// Font sizes, in plotters' units (its SVG writes `size / 1.24` px): the
/// smallest text of a figure (tick labels, legend) is then 12.9 px, legible
/// when a four-panel figure of 1600 px is shown at half its size.
pub const LABEL_FONT: f64 = 16.0;
/// A figure's or panel's caption.
pub const CAPTION_FONT: f64 = 22.0;

/// The caption's font size for `text` over `width` px: [`CAPTION_FONT`],
/// smaller when the caption would not fit (a panel of the four-panel
/// figure beside a wide legend strip), never below [`LABEL_FONT`]. Glyphs
/// taken as 0.65 em wide (a wide sans-serif averages 0.55-0.6 em).
pub fn caption_font(text: &str, width: u32) -> f64 {
    let chars = text.chars().count().max(1) as f64;
    // plotters writes `size / 1.24` px; 24 px of margin.
    let fit = (width as f64 - 24.0) * 1.24 / (chars * 0.65);
    fit.clamp(LABEL_FONT, CAPTION_FONT)
}

/// Key points for a log axis over `[lo, hi]`: 1, 2 and 5 of each decade
/// when they are few, else the decades; in either case at least one label
/// in every decade the axis touches (plotters' log axis labels only the
/// powers of ten, so an axis from 11 to 99 Hz had no label at all).
pub fn log_key_points(lo: f64, hi: f64) -> Vec<f64> {
    if !(lo > 0.0 && hi > lo) {
        return vec![];
    }
    let (e0, e1) = (lo.log10().floor() as i32, hi.log10().floor() as i32);
    let in_range = |v: f64| v >= lo * (1.0 - 1e-12) && v <= hi * (1.0 + 1e-12);
    let all: Vec<f64> = (e0..=e1)
        .flat_map(|e| [1.0, 2.0, 5.0].map(|m| m * 10f64.powi(e)))
        .filter(|&v| in_range(v))
        .collect();
    if all.len() <= 12 {
        return all;
    }
    // Many decades: the powers of ten, and the first 1-2-5 value of a
    // decade that holds no power of ten within the range (the lowest one).
    (e0..=e1)
        .filter_map(|e| {
            [1.0, 2.0, 5.0]
                .map(|m| m * 10f64.powi(e))
                .into_iter()
                .find(|&v| in_range(v))
        })
        .collect()
}

/// A log-axis tick label with as many decimals as its size needs (0.01,
/// 0.3, 20, 1e6 in e-notation beyond 1e5 or below 1e-4).
pub fn log_tick(v: f64) -> String {
    if v > 0.0 && !(1e-4..1e5).contains(&v) {
        return format!("{v:e}");
    }
    let decimals = if v > 0.0 {
        (-v.log10().floor()).max(0.0) as usize
    } else {
        0
    };
    format!("{v:.decimals$}")
}

/// The legend's font size.
const FONT: f64 = LABEL_FONT;
/// The width of one character of that font, px: plotters' SVG writes the
/// size as `FONT / 1.24`, and a glyph of a wide sans-serif (DejaVu Sans,
/// what browsers and rsvg fall back to) is about 0.65 of the size wide on
/// average; 0.7 so that labels are rather given too much room than cut.
const CHAR_W: f64 = 0.7 * FONT / 1.24;
/// The sample (line, dot) before each label, and the gap after it, px.
const SAMPLE_W: i32 = 28;

fn perr(e: impl std::fmt::Display) -> Error {
    Error::Numeric(format!("plot: {e}"))
}

fn text_width(s: &str) -> i32 {
    (s.chars().count() as f64 * CHAR_W).ceil() as i32
}

/// A label cut to `width` px, its start replaced by `...` (the end of a
/// run's path, its folder name, is what tells runs apart).
fn fit_label(s: &str, width: i32) -> String {
    let n = s.chars().count();
    let fits = ((width as f64) / CHAR_W).floor() as usize;
    if n <= fits || fits < 4 {
        return s.to_string();
    }
    let tail: String = s.chars().skip(n - (fits - 3)).collect();
    format!("...{tail}")
}

/// Split `area` into the plot (left) and a legend strip (right) as wide as
/// the longest label needs, at most 40 % of the width; `None` for the
/// strip when there is nothing to show.
pub fn split_right<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[LegendEntry],
) -> (DrawingArea<DB, Shift>, Option<DrawingArea<DB, Shift>>) {
    if entries.is_empty() {
        return (area.clone(), None);
    }
    let (w, _) = area.dim_in_pixel();
    let need = entries
        .iter()
        .map(|e| text_width(&e.label))
        .max()
        .unwrap_or(0)
        + SAMPLE_W
        + 16;
    let strip = need.clamp(80, (w as f64 * 0.4) as i32);
    let (plot, legend) = area.split_horizontally(w as i32 - strip);
    (plot, Some(legend))
}

/// Split `area` into the plot (top) and a legend row (bottom), entries
/// side by side, wrapped into as many rows as the width needs.
pub fn split_bottom<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[LegendEntry],
) -> (DrawingArea<DB, Shift>, Option<DrawingArea<DB, Shift>>) {
    if entries.is_empty() {
        return (area.clone(), None);
    }
    let (w, h) = area.dim_in_pixel();
    let rows = flow(entries, w as i32).last().map_or(1, |p| p.1 + 1);
    let (plot, legend) = area.split_vertically(h as i32 - (rows * ROW_H + 12));
    (plot, Some(legend))
}

/// The row height of a legend, px.
const ROW_H: i32 = 20;

/// `(x, row)` of each entry laid out left to right in `width` px.
fn flow(entries: &[LegendEntry], width: i32) -> Vec<(i32, i32)> {
    let (mut x, mut row) = (10, 0);
    let mut out = Vec::new();
    for e in entries {
        let w = SAMPLE_W + text_width(&e.label) + 24;
        if x > 10 && x + w > width {
            x = 10;
            row += 1;
        }
        out.push((x, row));
        x += w;
    }
    out
}

fn draw_entry<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    e: &LegendEntry,
    (x, y): (i32, i32),
    label: &str,
) -> Result<()> {
    let c = e.color;
    let style = c.mix(e.opacity).stroke_width(e.width);
    match e.mark {
        Mark::Line => area
            .draw(&PathElement::new(vec![(x, y), (x + 20, y)], style))
            .map_err(perr)?,
        Mark::Dashed => area
            .draw(&DashedPathElement::new(
                vec![(x, y), (x + 20, y)],
                5,
                3,
                style,
            ))
            .map_err(perr)?,
        Mark::Dot => area
            .draw(&Circle::new((x + 10, y), 3, c.filled()))
            .map_err(perr)?,
        Mark::Cross => area
            .draw(&Cross::new((x + 10, y), 3, c.stroke_width(1)))
            .map_err(perr)?,
    }
    let font =
        ("sans-serif", FONT)
            .into_font()
            .color(&BLACK)
            .pos(plotters::style::text_anchor::Pos::new(
                plotters::style::text_anchor::HPos::Left,
                plotters::style::text_anchor::VPos::Center,
            ));
    area.draw(&Text::new(label.to_string(), (x + SAMPLE_W, y), font))
        .map_err(perr)?;
    Ok(())
}

/// Draw the entries one under the other from the top of `area` (the strip
/// of [`split_right`]), `top` px down (to line up with the plot area under
/// a caption).
pub fn draw_column<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[LegendEntry],
    top: i32,
) -> Result<()> {
    let (w, _) = area.dim_in_pixel();
    for (i, e) in entries.iter().enumerate() {
        let label = fit_label(&e.label, w as i32 - SAMPLE_W - 8);
        draw_entry(area, e, (4, top + i as i32 * ROW_H), &label)?;
    }
    Ok(())
}

/// Draw the entries side by side in `area` (the row of [`split_bottom`]).
pub fn draw_row<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[LegendEntry],
) -> Result<()> {
    let (w, _) = area.dim_in_pixel();
    for (e, (x, row)) in entries.iter().zip(flow(entries, w as i32)) {
        draw_entry(area, e, (x, 8 + ROW_H / 2 + row * ROW_H), &e.label)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integer_ticks_are_whole_and_few() {
        assert_eq!(integer_ticks(0, 5, 12), vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!(
            integer_ticks(0, 30, 12),
            (0..=30).step_by(5).map(f64::from).collect::<Vec<_>>()
        );
        assert_eq!(integer_ticks(3, 3, 12), vec![3.0]);
        assert_eq!(integer_ticks(0, 1000, 12).len(), 11);
    }

    #[test]
    fn log_keys_label_every_decade() {
        // 11..250 Hz (the bench record): 20 and 50 below 100 Hz, then 100, 200.
        assert_eq!(log_key_points(11.0, 250.0), vec![20.0, 50.0, 100.0, 200.0]);
        // Nine decades: one label per decade, none left empty.
        let k = log_key_points(0.03, 2.0e7);
        for e in -2..=7 {
            let d = 10f64.powi(e);
            assert!(
                k.iter().any(|&v| v >= d * 0.999 && v < 10.0 * d * 0.999),
                "decade {d}: {k:?}"
            );
        }
        assert_eq!(log_tick(0.02), "0.02");
        assert_eq!(log_tick(200.0), "200");
    }
}
