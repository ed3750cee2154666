//! `--format markdown`: GitHub tables, for READMEs and reports.

use super::{
    band_note, comparison_cells, comparison_header, comparison_title, iteration_cells,
    iteration_header, Formatter,
};
use crate::error::Result;
use crate::report::Report;

pub struct MarkdownFormatter;

fn table(header: &[String], rows: &[Vec<String>]) -> String {
    let mut out = format!("| {} |\n", header.join(" | "));
    out.push_str(&format!(
        "|{}\n",
        header
            .iter()
            .enumerate()
            .map(|(i, _)| if i == 0 { " --- |" } else { " ---: |" })
            .collect::<String>()
    ));
    for r in rows {
        // `*` would start emphasis: escape it.
        let cells: Vec<String> = r
            .iter()
            .map(|c| c.replace('*', "\\*").replace('|', "\\|"))
            .collect();
        out.push_str(&format!("| {} |\n", cells.join(" | ")));
    }
    out
}

impl Formatter for MarkdownFormatter {
    fn serialize(&self, report: &Report) -> Result<Vec<u8>> {
        let mut out = String::new();
        for run in &report.runs {
            out.push_str(&format!("### {}\n\n", run.dir.replace('|', "\\|")));
            out.push_str(&table(&iteration_header(run), &iteration_cells(run)));
            if let Some(n) = band_note(run) {
                out.push_str(&format!("\n{}\n", n.replace('*', "\\*")));
            }
            out.push('\n');
        }
        if let Some(c) = &report.comparison {
            out.push_str(&format!(
                "### {}\n\n",
                comparison_title(c).replace('*', "\\*")
            ));
            out.push_str(&table(&comparison_header(c), &comparison_cells(c)));
            if let Some(n) = &c.note {
                out.push_str(&format!("\nNote: {n}\n"));
            }
        }
        Ok(out.into_bytes())
    }
}
