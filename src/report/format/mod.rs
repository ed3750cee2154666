//! One formatter per `--format` (as hyperfine does it): each turns a
//! [`Report`] into bytes, and nothing else.

mod csv;
mod json;
mod markdown;
mod text;

use super::Report;
use crate::actuator::ActuatorFigures;
use crate::error::Result;

pub use self::csv::CsvFormatter;
pub use json::JsonFormatter;
pub use markdown::MarkdownFormatter;
pub use text::TextFormatter;

/// A report output format.
pub trait Formatter {
    /// The report as this format's bytes.
    fn serialize(&self, report: &Report) -> Result<Vec<u8>>;
}

/// The formats `--format` offers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Text,
    Markdown,
    Json,
    Csv,
}

impl Format {
    /// The formatter of this format.
    pub fn formatter(self) -> Box<dyn Formatter> {
        match self {
            Format::Text => Box::new(TextFormatter),
            Format::Markdown => Box::new(MarkdownFormatter),
            Format::Json => Box::new(JsonFormatter),
            Format::Csv => Box::new(CsvFormatter),
        }
    }
}

/// A figure at fixed precision for the tables (three decimals in um, as the
/// encoders resolve 0.083 um and 0.25 um; `-` when unknown).
pub(crate) fn fmt_fig(v: Option<f64>) -> String {
    match v {
        Some(v) if v.abs() >= 1e4 => format!("{v:.1}"),
        Some(v) => format!("{v:.3}"),
        None => "-".to_string(),
    }
}

/// The Table-1 header cells, in [`super::Comparison::columns`] order.
pub(crate) const TABLE1_HEADERS: [&str; 6] = [
    "RMS e_z(0) um",
    "RMS e_c(0) um",
    "RMS e_z(J) um",
    "RMS e_c(J) um",
    "MAX e_z(J) um",
    "RMS u_c(J) mm/s",
];

/// The per-iteration header cells.
pub(crate) const ITERATION_HEADERS: [&str; 6] = [
    "iteration",
    "RMS e_z um",
    "MAX e_z um",
    "RMS e_c um",
    "MAX e_c um",
    "RMS u_c mm/s",
];

/// The actuator columns ([`crate::actuator`]): header cell, CSV key and
/// accessor. `f_b` is the position loop's bandwidth.
#[allow(clippy::type_complexity)]
pub(crate) const ACTUATOR_COLUMNS: [(&str, &str, fn(&ActuatorFigures) -> Option<f64>); 5] = [
    ("RMS tau cmd", "rms_tau", |a| a.rms_tau),
    ("MAX tau cmd", "max_tau", |a| a.max_tau),
    ("tau>f_b cmd", "tau_rms_above_bw", |a| a.tau_rms_above_bw),
    ("tau>200Hz cmd", "tau_rms_above_200hz", |a| {
        a.tau_rms_above_200hz
    }),
    ("u>f_b mm/s", "u_rms_above_bw", |a| a.u_rms_above_bw),
];

/// The actuator columns a run's table shows: those with a value in some
/// iteration (the `tau` ones when `tau` is recorded, the `f_b` ones when
/// the bandwidth is known).
fn actuator_shown(run: &super::RunReport) -> Vec<usize> {
    (0..ACTUATOR_COLUMNS.len())
        .filter(|&i| {
            run.iterations.iter().any(|it| {
                it.actuator
                    .as_ref()
                    .and_then(ACTUATOR_COLUMNS[i].2)
                    .is_some()
            })
        })
        .collect()
}

/// The per-iteration header cells of a run's table.
pub(crate) fn iteration_header(run: &super::RunReport) -> Vec<String> {
    let mut h: Vec<String> = ITERATION_HEADERS.iter().map(|s| s.to_string()).collect();
    h.extend(
        actuator_shown(run)
            .into_iter()
            .map(|i| ACTUATOR_COLUMNS[i].0.to_string()),
    );
    h
}

/// The line under a run's table that says what `f_b` is, when it is shown.
pub(crate) fn band_note(run: &super::RunReport) -> Option<String> {
    let f = run
        .iterations
        .iter()
        .find_map(|it| it.actuator.as_ref().and_then(|a| a.bandwidth_hz))?;
    Some(format!(
        "tau>f_b, u>f_b: RMS above f_b = {f:.2} Hz, the position loop's -3 dB bandwidth; tau>200Hz: RMS above 200 Hz (tau in cmd, u in mm/s)"
    ))
}

/// The rows of the per-iteration table of a run, as cells.
pub(crate) fn iteration_cells(run: &super::RunReport) -> Vec<Vec<String>> {
    let shown = actuator_shown(run);
    run.iterations
        .iter()
        .map(|it| {
            let mut cells = vec![
                it.iteration.to_string(),
                fmt_fig(Some(it.rms_e_z_um)),
                fmt_fig(Some(it.max_e_z_um)),
                fmt_fig(Some(it.rms_e_c_um)),
                fmt_fig(Some(it.max_e_c_um)),
                fmt_fig(it.rms_u_c),
            ];
            cells.extend(
                shown
                    .iter()
                    .map(|&i| fmt_fig(it.actuator.as_ref().and_then(ACTUATOR_COLUMNS[i].2))),
            );
            cells
        })
        .collect()
}

/// The Table-1 header cells: `run`, the reference group when the runs
/// follow several ([`super::reference`]), the columns.
pub(crate) fn comparison_header(c: &super::Comparison) -> Vec<String> {
    let mut h = vec!["run".to_string()];
    if c.several_references() {
        h.push("ref".to_string());
    }
    h.extend(TABLE1_HEADERS.iter().map(|s| s.to_string()));
    h
}

/// The title of the Table-1 form: what `*` marks.
pub(crate) fn comparison_title(c: &super::Comparison) -> &'static str {
    if c.several_references() {
        "Table 1 form (* best among runs of the same reference)"
    } else {
        "Table 1 form (* best)"
    }
}

/// The rows of the Table-1 comparison as cells (`dir (J = ..)` first), best marked `*`.
pub(crate) fn comparison_cells(c: &super::Comparison) -> Vec<Vec<String>> {
    c.rows
        .iter()
        .enumerate()
        .map(|(i, row)| {
            let mut cells = vec![format!("{} (J = {})", row.dir, row.last_iteration)];
            if c.several_references() {
                cells.push(super::reference::group_name(row.reference_group));
            }
            for (key, f) in super::Comparison::columns() {
                let mut s = fmt_fig(f(row));
                if c.is_best(key, i) {
                    s.push_str(" *");
                }
                cells.push(s);
            }
            cells
        })
        .collect()
}
