//! `--format text`: aligned columns for a terminal.

use super::{
    band_note, comparison_cells, comparison_header, comparison_title, iteration_cells,
    iteration_header, Formatter,
};
use crate::error::Result;
use crate::report::Report;

pub struct TextFormatter;

/// Right-aligned columns (the first left-aligned), two spaces apart.
pub(crate) fn aligned(header: &[String], rows: &[Vec<String>]) -> String {
    let n = header.len();
    let mut w = vec![0; n];
    for r in std::iter::once(header).chain(rows.iter().map(|r| r.as_slice())) {
        for (i, c) in r.iter().enumerate() {
            w[i] = w[i].max(c.chars().count());
        }
    }
    let line = |r: &[String]| {
        let mut s = String::new();
        for (i, c) in r.iter().enumerate() {
            if i > 0 {
                s.push_str("  ");
            }
            if i == 0 {
                s.push_str(&format!("{c:<width$}", width = w[i]));
            } else {
                s.push_str(&format!("{c:>width$}", width = w[i]));
            }
        }
        s.trim_end().to_string() + "\n"
    };
    let mut out = line(header);
    out.push_str(&line(&w.iter().map(|&k| "-".repeat(k)).collect::<Vec<_>>()));
    for r in rows {
        out.push_str(&line(r));
    }
    out
}

impl Formatter for TextFormatter {
    fn serialize(&self, report: &Report) -> Result<Vec<u8>> {
        let mut out = String::new();
        for run in &report.runs {
            out.push_str(&format!("{}\n", run.dir));
            out.push_str(&aligned(&iteration_header(run), &iteration_cells(run)));
            if let Some(n) = band_note(run) {
                out.push_str(&format!("{n}\n"));
            }
            out.push('\n');
        }
        if let Some(c) = &report.comparison {
            out.push_str(comparison_title(c));
            out.push('\n');
            out.push_str(&aligned(&comparison_header(c), &comparison_cells(c)));
            if let Some(n) = &c.note {
                out.push_str(&format!("note: {n}\n"));
            }
        }
        Ok(out.into_bytes())
    }
}
