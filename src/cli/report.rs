//! `milc report DIR... [--format F] [--plot out.svg|DIR]`: RMS and MAX of
//! `e_z`, `e_c` and RMS of `u_c` per iteration; with two or more runs, the
//! paper's Table 1 side by side; SVG figures (Figs. 8-11).

use std::io::Write;
use std::path::PathBuf;

use clap::ValueEnum;
use milc::config::AxisConfig;
use milc::report::export::Format;
use milc::report::plot::{write_figures, PlotData};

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
pub struct Args {
    /// Folders of trial_NN.csv files, one learning run each.
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = ReportFormat::Text)]
    pub format: ReportFormat,
    /// Write the figures: FILE.svg (four panels in one file) or a folder (one SVG per figure).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Axis configuration: its kpp gives u_c = kpp (r - y_m) for trials without a u_c column.
    /// Default: the first folder's axis.toml, when there is one.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    // Without --config, the first run folder's axis.toml (written by `milc init`).
    let run_cfg = a.dirs.first().map(|d| d.join(milc::run::RUN_CONFIG));
    let config = a.config.clone().or(run_cfg.filter(|p| p.is_file()));
    let kpp = match &config {
        Some(c) => {
            if a.config.is_none() {
                eprintln!("milc: using the run's configuration {}", c.display());
            }
            Some(AxisConfig::load(c)?.controller.kpp)
        }
        None => None,
    };
    let report = milc::report::report(&a.dirs, kpp)?;
    let format = match a.format {
        ReportFormat::Text => Format::Text,
        ReportFormat::Markdown => Format::Markdown,
        ReportFormat::Json => Format::Json,
        ReportFormat::Csv => Format::Csv,
    };
    let bytes = format.exporter().serialize(&report)?;
    if let Some(p) = &a.plot {
        let data = PlotData::read(&report, kpp)?;
        for f in write_figures(p, &report, &data)? {
            eprintln!("milc: wrote {}", f.display());
        }
    }
    let mut out = std::io::stdout().lock();
    out.write_all(&bytes)?;
    out.flush()?;
    Ok(())
}
