//! The Bode figure of `milc identify --plot` (like the paper's Fig. 7):
//! for `P_x` (left) and `P_z` (right), magnitude in dB (re 1 (mm/s)/cmd
//! and 1 mm/mm with a configuration, else in the record's own units, see
//! [`RecordUnits`]), phase in degrees
//! and coherence, against frequency on a log axis; measured lines as dots,
//! the fitted model as a line on a dense grid (so that a mode the fit puts
//! between two lines shows), one legend under the panels. SVG only (plotters' svg backend: pure Rust, no
//! system fonts needed).

use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use super::{Frf, Identification, RecordUnits};
use crate::error::{Error, Result};
use crate::figure::{draw_row, split_bottom, LegendEntry, Mark};

const MEAS: RGBColor = RGBColor(31, 119, 180);
const MODEL: RGBColor = RGBColor(214, 39, 40);
const UNUSED: RGBColor = RGBColor(170, 170, 170);

fn perr<E: std::fmt::Debug>(e: E) -> Error {
    Error::Numeric(format!("plot: {e:?}"))
}

fn db(c: nalgebra::Complex<f64>) -> f64 {
    20.0 * c.norm().log10()
}

fn range_of(v: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (lo, hi) = v
        .filter(|x| x.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let span = (hi - lo).max(1e-9);
    (lo - pad * span, hi + pad * span)
}

/// Phase in degrees, unwrapped along the lines (continuous through modes).
fn unwrap_deg(v: &[nalgebra::Complex<f64>]) -> Vec<f64> {
    let mut out = Vec::with_capacity(v.len());
    let mut prev = 0.0;
    for (i, c) in v.iter().enumerate() {
        let mut p = c.arg().to_degrees();
        if i > 0 {
            while p - prev > 180.0 {
                p -= 360.0;
            }
            while p - prev < -180.0 {
                p += 360.0;
            }
        }
        out.push(p);
        prev = p;
    }
    out
}

/// One panel: dots for the measurement, a line for the model.
#[allow(clippy::too_many_arguments)]
fn panel<DB: DrawingBackend, X>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    ylabel: &str,
    x: X,
    y: (f64, f64),
    meas: &[(f64, f64)],
    used: &[bool],
    model: Option<&[(f64, f64)]>,
    levels: &[Levels],
) -> Result<()>
where
    X: AsRangedCoord<Value = f64>,
    X::CoordDescType: ValueFormatter<f64>,
{
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", crate::figure::CAPTION_FONT * 0.8))
        .margin(6)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(x, RangedCoordf64::from(y.0..y.1))
        .map_err(perr)?;
    chart
        .configure_mesh()
        .x_desc("frequency f [Hz]")
        .y_desc(ylabel)
        .label_style(("sans-serif", crate::figure::LABEL_FONT))
        .axis_desc_style(("sans-serif", crate::figure::LABEL_FONT))
        .draw()
        .map_err(perr)?;
    // Lines the fit left out (low coherence) in grey; points off the
    // axis range (noise, outside the fitted band) are not drawn.
    chart
        .draw_series(
            meas.iter()
                .zip(used)
                .filter(|(&(_, v), _)| v >= y.0 && v <= y.1)
                .map(|(&(f, v), &u)| {
                    Circle::new((f, v), 2, if u { MEAS } else { UNUSED }.filled())
                }),
        )
        .map_err(perr)?;
    // Noise and distortion levels under the FRF (noise/distortion module).
    for l in levels {
        let pts: Vec<(f64, f64)> = l
            .points
            .iter()
            .copied()
            .filter(|&(_, v)| v.is_finite() && v >= y.0 && v <= y.1)
            .collect();
        let c = l.color;
        if l.line {
            chart
                .draw_series(LineSeries::new(pts, c.stroke_width(1)))
                .map_err(perr)?;
        } else {
            chart
                .draw_series(pts.into_iter().map(|p| Cross::new(p, 3, c.stroke_width(1))))
                .map_err(perr)?;
        }
    }
    if let Some(m) = model {
        chart
            .draw_series(LineSeries::new(m.iter().copied(), MODEL.stroke_width(2)))
            .map_err(perr)?;
    }
    Ok(())
}

const NOISE: RGBColor = RGBColor(120, 120, 120);
const ODD: RGBColor = RGBColor(44, 160, 44);
const EVEN: RGBColor = RGBColor(148, 103, 189);

/// A level drawn under the FRF: a line (noise) or crosses (distortion).
struct Levels {
    color: RGBColor,
    line: bool,
    points: Vec<(f64, f64)>,
}

/// The Bode figure as SVG text, its magnitude axes in `units`.
pub fn bode_svg(id: &Identification, units: RecordUnits) -> Result<String> {
    let fl = &id.frfs.px.freq_hz;
    let (f0, f1) = (fl[0], *fl.last().unwrap());
    // Dense log grid for the model lines.
    let ng = 1200;
    let grid: Vec<f64> = (0..ng)
        .map(|i| f0 * (f1 / f0).powf(i as f64 / (ng - 1) as f64))
        .collect();
    let omega: Vec<f64> = grid
        .iter()
        .map(|f| 2.0 * std::f64::consts::PI * f)
        .collect();
    let (mx, mz) = id.model_frf(&omega)?;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1200, 940)).into_drawing_area();
        root.fill(&WHITE).map_err(perr)?;
        // One legend for all six panels, in a row under them: it covers
        // no data (figure::split_bottom).
        let legend = legend_entries(id);
        let (plots, legend_row) = split_bottom(&root, &legend);
        let rows = plots.split_evenly((3, 2));
        // Labels at 1-2-5 steps per decade (plotters' log axis labels only decades otherwise).
        let keys = crate::figure::log_key_points(f0, f1);
        let xr = || (f0..f1).log_scale().with_key_points(keys.clone());
        for (col, (name, mag_unit, meas, model)) in [
            // tau in cmd and y_m in mm with a configuration (SPEC
            // "Files"), else as recorded.
            (
                "P_x: tau -> v_m",
                format!("|P_x| [dB re 1 {}]", units.px()),
                &id.frfs.px,
                &mx,
            ),
            (
                "P_z: y_m -> y_t",
                format!("|P_z| [dB re 1 {}]", units.pz()),
                &id.frfs.pz,
                &mz,
            ),
        ]
        .into_iter()
        .enumerate()
        {
            let m: &Frf = meas;
            let mag: Vec<(f64, f64)> = m
                .freq_hz
                .iter()
                .zip(&m.value)
                .map(|(f, v)| (*f, db(*v)))
                .collect();
            let mag_model: Vec<(f64, f64)> = grid
                .iter()
                .zip(model.iter())
                .map(|(f, v)| (*f, db(*v)))
                .collect();
            // The measured phase drawn on the model's branch line by line:
            // model phase + arg(measured / model), so a mismatch shows as
            // itself and never as a 360 deg jump.
            let ph_model = unwrap_deg(model);
            let at_lines = id.model_frf(&m.omega_rad_s())?;
            let model_lines = if col == 0 { &at_lines.0 } else { &at_lines.1 };
            let ph_lines = unwrap_deg(model_lines);
            let ph_meas: Vec<(f64, f64)> = m
                .freq_hz
                .iter()
                .zip(&m.value)
                .zip(model_lines.iter().zip(&ph_lines))
                .map(|((f, v), (mv, p))| (*f, p + (v / mv).arg().to_degrees()))
                .collect();
            let ph_mod: Vec<(f64, f64)> =
                grid.iter().zip(&ph_model).map(|(f, p)| (*f, *p)).collect();
            let coh: Vec<(f64, f64)> = m
                .freq_hz
                .iter()
                .zip(&m.coherence)
                .map(|(f, c)| (*f, *c))
                .collect();
            let used: Vec<bool> = m
                .coherence
                .iter()
                .map(|&c| c >= super::FIT_COHERENCE)
                .collect();
            let on = |v: &[(f64, f64)]| -> Vec<f64> {
                v.iter()
                    .zip(&used)
                    .filter(|(_, &u)| u)
                    .map(|(p, _)| p.1)
                    .collect()
            };
            let yr_mag = range_of(
                on(&mag).into_iter().chain(mag_model.iter().map(|p| p.1)),
                0.05,
            );
            let yr_ph = range_of(
                on(&ph_meas).into_iter().chain(ph_mod.iter().map(|p| p.1)),
                0.05,
            );
            let e = if col == 0 { &id.px_error } else { &id.pz_error };
            // The noise of the estimate, |G| std_rel, and the distortion at
            // the non-excited lines, in the FRF's units.
            let mut levels = vec![Levels {
                color: NOISE,
                line: true,
                points: m
                    .freq_hz
                    .iter()
                    .zip(&m.value)
                    .zip(&m.std_rel)
                    .filter(|(_, s)| s.is_finite() && **s > 0.0)
                    .map(|((f, v), s)| (*f, db(*v * *s)))
                    .collect(),
            }];
            if let Some(ev) = &id.evidence {
                let (odd, even) = if col == 0 {
                    (&ev.px_odd, &ev.px_even)
                } else {
                    (&ev.pz_odd, &ev.pz_even)
                };
                let to_db = |v: &[(f64, f64)]| -> Vec<(f64, f64)> {
                    v.iter().map(|&(f, a)| (f, 20.0 * a.log10())).collect()
                };
                // Named in legend_entries.
                for (color, pts) in [(ODD, to_db(odd)), (EVEN, to_db(even))] {
                    if !pts.is_empty() {
                        levels.push(Levels {
                            color,
                            line: false,
                            points: pts,
                        });
                    }
                }
            }
            let yr_mag = (
                levels
                    .iter()
                    .flat_map(|l| l.points.iter().map(|p| p.1))
                    .filter(|v| v.is_finite())
                    .fold(yr_mag.0, f64::min)
                    .max(yr_mag.0 - 60.0),
                yr_mag.1,
            );
            panel(
                &rows[col],
                &if e.rel_rms_coh.is_nan() {
                    format!(
                        "{name}  (relative RMS fit error {:.2} %)",
                        100.0 * e.rel_rms
                    )
                } else {
                    format!(
                        "{name}  (SNR-weighted fit error {:.2} %)",
                        100.0 * e.rel_rms_coh
                    )
                },
                &mag_unit,
                xr(),
                yr_mag,
                &mag,
                &used,
                Some(&mag_model),
                &levels,
            )?;
            panel(
                &rows[2 + col],
                "phase",
                "phase [deg]",
                xr(),
                yr_ph,
                &ph_meas,
                &used,
                Some(&ph_mod),
                &[],
            )?;
            panel(
                &rows[4 + col],
                "coherence",
                "coherence [-]",
                xr(),
                (0.0, 1.05),
                &coh,
                &used,
                None,
                &[],
            )?;
        }
        if let Some(l) = legend_row {
            draw_row(&l, &legend)?;
        }
        root.present().map_err(perr)?;
    }
    Ok(svg)
}

/// The legend of the Bode figure: what each mark of the panels is.
fn legend_entries(id: &Identification) -> Vec<LegendEntry> {
    let mut v = vec![
        LegendEntry::new("measured", MEAS, Mark::Dot),
        LegendEntry::new(
            format!(
                "measured, coherence < {} (not fitted)",
                super::FIT_COHERENCE
            ),
            UNUSED,
            Mark::Dot,
        ),
        LegendEntry::new("noise (std of the estimate)", NOISE, Mark::Line),
    ];
    if let Some(ev) = &id.evidence {
        if !(ev.px_odd.is_empty() && ev.pz_odd.is_empty()) {
            v.push(LegendEntry::new("odd non-excited lines", ODD, Mark::Cross));
        }
        if !(ev.px_even.is_empty() && ev.pz_even.is_empty()) {
            v.push(LegendEntry::new(
                "even non-excited lines",
                EVEN,
                Mark::Cross,
            ));
        }
    }
    v.push(LegendEntry::new("fitted model", MODEL, Mark::Line));
    v
}
