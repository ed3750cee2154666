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
    /// (export params) Every learned parameter: channel,name,value,unit,meaning.
    Generic,
    /// (export params) Kollmorgen AKD: VL.KVFF, IL.KACCFF, IL.FRICTION (--amps-per-cmd).
    Kollmorgen,
    /// (export params) LinuxCNC pid cascade: pid.p.FF1, pid.v.FF0..FF3 (setp lines).
    Linuxcnc,
    /// (export params) SINUMERIK 840D sl: MD32610 VELO_FFW_WEIGHT, MD32650 AX_INERTIA (--nm-per-cmd, --lead-mm).
    Sinumerik,
}

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Examples:\n  milc export run/ff_04.csv --to halstreamer --out ff_04.hal\n  milc export run/ff_04.csv --to table --counts r=1e-4,u=1e-3 --out ff_04.tab\n  milc export params run/ff_04.json --to linuxcnc        # learned [learning.basis] parameters"
)]
pub struct Args {
    /// The feedforward to export (t, r_d, r, u), e.g. ff_03.csv; or the word
    /// `params` followed by a sidecar with learned basis parameters.
    pub ff: PathBuf,
    /// With `params`: the sidecar (ff_NN.json) holding the learned parameters.
    pub sidecar: Option<PathBuf>,
    /// The form to write.
    #[arg(long, value_enum)]
    pub to: To,
    /// Where to write it (export params: standard output without it).
    #[arg(long, short)]
    pub out: Option<PathBuf>,
    /// export params, kollmorgen: Arms per cmd (1 when cmd is the current command in Arms).
    #[arg(long, default_value_t = 1.0)]
    pub amps_per_cmd: f64,
    /// export params, sinumerik: motor torque per cmd, N m.
    #[arg(long)]
    pub nm_per_cmd: Option<f64>,
    /// export params, sinumerik: screw lead, mm per motor revolution.
    #[arg(long)]
    pub lead_mm: Option<f64>,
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
    if let Some(side) = &a.sidecar {
        if a.ff.as_os_str() != "params" {
            return Err(Error::Usage(format!(
                "{}: one feedforward at a time (export FF --to ...), or `export params SIDECAR.json --to NAME`",
                side.display()
            ))
            .into());
        }
        return params(&a, side);
    }
    let Some(out) = a.out.clone() else {
        return Err(Error::Usage("--out is required: the file to write".into()).into());
    };
    let family = matches!(
        a.to,
        To::Generic | To::Kollmorgen | To::Linuxcnc | To::Sinumerik
    );
    if family {
        return Err(Error::Usage(format!(
            "--to {}: a controller's parameters come from learned basis parameters: milc export params SIDECAR.json --to ...",
            format!("{:?}", a.to).to_lowercase()
        ))
        .into());
    }
    let scale = parse_assignments(&a.scale, "--scale")?;
    let counts = parse_assignments(&a.counts, "--counts")?;
    let layout = match a.to {
        To::Halstreamer => Layout::halstreamer(scale, counts),
        _ => {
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
    plan.input(&a.ff).output(&out);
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
        FormatArg::Text => summary(&a, &out, &report),
    })?;
    plan.commit(&[&bytes])?;
    wrote(&out, "the controller's feedforward table");
    Ok(())
}

fn summary(a: &Args, out: &std::path::Path, report: &milc::export::ExportReport) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} -> {} ({:?}, {} samples at {} Hz, columns {})",
        a.ff.display(),
        out.display(),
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

/// `export params SIDECAR --to FAMILY`: the learned parameters in the
/// controller's names (`milc::controllers`).
fn params(a: &Args, side: &std::path::Path) -> anyhow::Result<()> {
    use milc::controllers::{rows, text, Family, Units};
    let family = match a.to {
        To::Generic => Family::Generic,
        To::Kollmorgen => Family::Kollmorgen,
        To::Linuxcnc => Family::Linuxcnc,
        To::Sinumerik => Family::Sinumerik,
        To::Halstreamer | To::Table => {
            return Err(Error::Usage(format!(
                "--to {}: writes a feedforward signal; export params takes generic, kollmorgen, linuxcnc or sinumerik",
                format!("{:?}", a.to).to_lowercase()
            ))
            .into())
        }
    };
    let (theta, _) = milc::law::basis::read_params(side)?;
    let units = Units {
        amps_per_cmd: a.amps_per_cmd,
        nm_per_cmd: a.nm_per_cmd,
        lead_mm: a.lead_mm,
    };
    let export = rows(&theta, family, &units)?;
    let body = text(&export);
    match &a.out {
        None => super::common::print_out(&body)?,
        Some(out) => {
            // The same plan as every output: never over the sidecar read.
            let mut plan = WritePlan::new(a.overwrite.get());
            plan.input(side).output(out);
            plan.check()?;
            if a.format == FormatArg::Json {
                print_out(&(serde_json::to_string_pretty(&export)? + "\n"))?;
            }
            plan.commit(&[body.as_bytes()])?;
            wrote(out, "the controller's feedforward parameters");
        }
    }
    Ok(())
}
