//! `milc export ff_NN.csv --to halstreamer|table --out FILE`: the
//! feedforward in the form the controller plays (the layout, rounding and
//! resampling are in `milc::export`). Written atomically; an existing
//! file is replaced only with `--overwrite`.

use std::path::PathBuf;

use clap::ValueEnum;
use milc::export::{export, ExportSpec};
use milc::io::export::{parse_assignments, Column, Layout, Target};
use milc::io::{Feedforward, WritePlan};
use milc::Error;

use super::common::{print_out, wrote, FormatArg};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum To {
    /// LinuxCNC halstreamer: one line per servo period, `r u`, blank-separated.
    Halstreamer,
    /// A table: --columns, --delimiter, header or --no-header, --counts for fixed point.
    Table,
}

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Examples:\n  milc export run/ff_04.csv --to halstreamer --out ff_04.hal\n  milc export run/ff_04.csv --to table --counts r=1e-4,u=1e-3 --out ff_04.tab"
)]
pub struct Args {
    /// The feedforward to export (t, r_d, r, u), e.g. ff_03.csv.
    pub ff: PathBuf,
    /// The form to write.
    #[arg(long, value_enum)]
    pub to: To,
    /// Where to write it.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Units of the file: NAME=S means file value * S = mm (r_d, r), mm/s (u), s (t); e.g. r=1e-3 writes um.
    #[arg(long, default_value = "")]
    pub scale: String,
    /// Fixed point: NAME=Q rounds to integers of Q mm (mm/s), e.g. r=1e-4,u=1e-3; the largest rounding error is reported.
    #[arg(long, default_value = "")]
    pub counts: String,
    /// Columns of a table, in order: t, k (sample number), r_d, r, u.
    #[arg(long, default_value = "t,r,u")]
    pub columns: String,
    /// Delimiter of a table: a character, or tab / space.
    #[arg(long, default_value = ",")]
    pub delimiter: String,
    /// Write a table without its header row.
    #[arg(long)]
    pub no_header: bool,
    /// Resample to this cycle rate, Hz (cubic; refused where it would alias what the feedforward holds).
    #[arg(long)]
    pub rate: Option<f64>,
    #[command(flatten)]
    pub overwrite: super::common::Overwrite,
    /// Output format of the summary.
    #[arg(long, value_enum, default_value_t = FormatArg::Text)]
    pub format: FormatArg,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let scale = parse_assignments(&a.scale, "--scale")?;
    let counts = parse_assignments(&a.counts, "--counts")?;
    let layout = match a.to {
        To::Halstreamer => Layout::halstreamer(scale, counts),
        To::Table => {
            let columns = a
                .columns
                .split(',')
                .map(|c| {
                    Column::parse(c).ok_or_else(|| {
                        Error::Usage(format!(
                            "--columns {:?}: {c:?} is none of t, k, r_d, r, u",
                            a.columns
                        ))
                    })
                })
                .collect::<Result<Vec<_>, _>>()?;
            let delimiter = match a.delimiter.as_str() {
                "tab" | "\\t" => "\t".to_string(),
                "space" => " ".to_string(),
                d => d.to_string(),
            };
            Layout {
                target: Target::Table,
                columns,
                delimiter,
                header: !a.no_header,
                scale,
                counts,
            }
        }
    };
    // One write plan, as learn's (issue 23): never over the feedforward it
    // exports (by path or identity: `./x/../x/ff.csv`, a hard link), an
    // existing file only with --overwrite, the folder locked and a torn pair
    // beside the input repaired before the input is read.
    let mut plan = WritePlan::new(a.overwrite.get());
    plan.input(&a.ff).output(&a.out);
    plan.check()?;
    let ff = Feedforward::read(&a.ff, None)?;
    let (bytes, report) = export(
        &ff,
        &a.ff,
        &ExportSpec {
            layout,
            rate_hz: a.rate,
        },
    )?;
    // Printed before the commit: a full stdout writes nothing.
    print_out(&match a.format {
        FormatArg::Json => serde_json::to_string_pretty(&report)? + "\n",
        FormatArg::Text => summary(&a, &report),
    })?;
    plan.commit(&[&bytes])?;
    wrote(&a.out, "the controller's feedforward table");
    Ok(())
}

fn summary(a: &Args, report: &milc::export::ExportReport) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} -> {} ({:?}, {} samples at {} Hz, columns {})",
        a.ff.display(),
        a.out.display(),
        report.target,
        report.samples,
        report.rate_hz,
        report
            .columns
            .iter()
            .map(|c| c.name())
            .collect::<Vec<_>>()
            .join(" ")
    );
    if let Some(r) = &report.resampled {
        let _ = writeln!(
            s,
            "resampled from {} Hz ({} samples): {}",
            r.from_hz, r.samples_before, r.method
        );
    }
    let ro = &report.rounding;
    for (name, v, unit) in [
        ("r_d", ro.r_d_um, "um"),
        ("r", ro.r_um, "um"),
        ("u", ro.u_mm_s, "mm/s"),
    ] {
        if let Some(v) = v {
            let _ = writeln!(s, "largest rounding error of {name}: {v:.6e} {unit}");
        }
    }
    s
}
