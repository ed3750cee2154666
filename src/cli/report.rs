//! `milc report DIR... [--format F] [--plot out.svg|DIR]`: RMS and MAX of
//! `e_z`, `e_c` and RMS of `u_c` per iteration; with two or more runs, the
//! paper's Table 1 side by side; SVG figures (Figs. 8-11).

use std::path::PathBuf;

use clap::ValueEnum;
use milc::config::AxisConfig;
use milc::io::WritePlan;
use milc::report::format::Format;
use milc::report::plot::{figure_files, render_figures, PlotData};
use milc::report::Reading;

use super::common::{note, print_out, wrote};

/// `--format` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ReportFormat {
    /// Aligned columns.
    Text,
    /// GitHub tables.
    Markdown,
    /// {"runs": [{"dir", "iterations": [...]}], "comparison": ...}.
    Json,
    /// One row per iteration of every run.
    Csv,
}

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Examples:\n  milc report runs/dilc runs/milc                # Table 1 side by side\n  milc report runs/milc --plot figures/           # one SVG per figure (or figures.svg)"
)]
pub struct Args {
    /// Folders of trial_NN.csv files, one learning run each (default: the current folder).
    #[arg(default_value = ".")]
    pub dirs: Vec<PathBuf>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = ReportFormat::Text)]
    pub format: ReportFormat,
    /// Write the figures: FILE.svg (four panels in one file) or a folder (one SVG per figure).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Axis configuration: its kpp gives u_c = kpp (r - y_m) for trials without a u_c column;
    /// with a [trace] section, the trials are trace exports read through it (as learn reads them).
    /// Default: the first folder's axis.toml, when there is one.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub overwrite: super::common::Overwrite,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    // Without --config, the first run folder's axis.toml (written by `milc init`).
    let run_cfg = a.dirs.first().map(|d| d.join(milc::run::RUN_CONFIG));
    let config = a.config.clone().or(run_cfg.filter(|p| p.is_file()));
    let reading = match &config {
        Some(c) => {
            if a.config.is_none() {
                note!("milc: using the run's configuration {}", c.display());
            }
            Reading::from_config(&AxisConfig::load(c)?)?
        }
        None => Reading::default(),
    };
    // The figures are planned and checked before any work: never over a
    // trial or another input, existing ones only with --overwrite, all four
    // or none.
    let mut plan = WritePlan::new(a.overwrite.get());
    if let Some(c) = &config {
        plan.input(c);
    }
    if let Some(p) = &a.plot {
        milc::io::naming::check_plot_path(p, true)?;
    }
    let figures = a.plot.as_deref().map(figure_files).unwrap_or_default();
    if let Some(p) = &a.plot {
        for d in &a.dirs {
            if let Ok(rd) = std::fs::read_dir(d) {
                for e in rd.flatten() {
                    plan.input(e.path());
                }
            }
        }
        if figures.len() > 1 {
            plan.folder(p);
        }
        for f in &figures {
            plan.output(f);
        }
    }
    let report = milc::report::report(&a.dirs, &reading)?;
    for w in &report.warnings {
        note!("milc: warning: {w}");
    }
    let format = match a.format {
        ReportFormat::Text => Format::Text,
        ReportFormat::Markdown => Format::Markdown,
        ReportFormat::Json => Format::Json,
        ReportFormat::Csv => Format::Csv,
    };
    let bytes = format.formatter().serialize(&report)?;
    let svgs = match &a.plot {
        Some(p) => {
            plan.check()?;
            let data = PlotData::read(&report, &reading)?;
            render_figures(p, &report, &data)?
        }
        None => vec![],
    };
    // Where each run's settings changed (issue 22), under the table in the
    // formats people read; JSON and CSV stay one table.
    let mut text = String::from_utf8_lossy(&bytes).into_owned();
    if matches!(format, Format::Text | Format::Markdown) {
        for d in &a.dirs {
            for (side, changes) in milc::run::settings_history(d) {
                for c in changes {
                    text.push_str(&format!(
                        "settings changed at {}: {}\n",
                        side.display(),
                        c.describe()
                    ));
                }
            }
        }
    }
    // Printed before the figures are committed: a full stdout writes nothing.
    print_out(&text)?;
    let contents: Vec<&[u8]> = svgs.iter().map(|s| s.as_bytes()).collect();
    plan.commit(&contents)?;
    for f in &figures {
        wrote(f, "figure");
    }
    Ok(())
}
