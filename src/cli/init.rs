//! `milc init --config C --reference ref.csv --out DIR`: the first
//! feedforward `DIR/ff_00.csv` (`u_0 = 0`; DILC `r_0 = r_d`; MILC
//! `r_0 = P_z^{-1} r_d`, noncausal, Section 4.1 Step 1).

use std::path::PathBuf;

use anyhow::Context;
use milc::io::{write_atomic, Feedforward, Overwrite, Reference};

use super::common::{load_config, MethodArg};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Axis configuration (TOML).
    #[arg(long, short)]
    pub config: PathBuf,
    /// Desired table trajectory: a CSV with columns t, r_d (mm).
    #[arg(long)]
    pub reference: PathBuf,
    /// Folder to write ff_00.csv into (created if missing).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Override the config's [learning] method.
    #[arg(long, value_enum)]
    pub method: Option<MethodArg>,
    /// Replace an existing ff_00.csv.
    #[arg(long)]
    pub force: bool,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    if a.out.exists() && !a.out.is_dir() {
        return Err(milc::Error::Usage(format!(
            "{}: --out names the folder to write ff_00.csv into, and this is a file",
            a.out.display()
        ))
        .into());
    }
    let cfg = load_config(&a.config, a.method, None)?;
    let reference = Reference::read(&a.reference, Some(cfg.ts()))?;
    let (blocks, _) = milc::ilc::model::from_config(&cfg, &a.config, cfg.learning.method)?;
    let (ff, accuracy) = milc::ilc::inverse::checked_initial_feedforward(
        cfg.learning.method,
        &blocks,
        &reference,
        &a.reference,
    )?;
    std::fs::create_dir_all(&a.out).map_err(|e| milc::Error::io(&a.out, e))?;
    let out = a.out.join("ff_00.csv");
    let mode = if a.force {
        Overwrite::Allow
    } else {
        Overwrite::Refuse
    };
    write_atomic(&out, &ff.to_csv(), mode).with_context(|| format!("writing {}", out.display()))?;
    print_summary(&ff, &out, accuracy.as_ref());
    Ok(())
}

fn print_summary(
    ff: &Feedforward,
    out: &std::path::Path,
    accuracy: Option<&milc::ilc::inverse::InverseAccuracy>,
) {
    print!(
        "wrote {} ({} samples, {:.3} s)",
        out.display(),
        ff.len(),
        ff.len() as f64 * ff.ts
    );
    match accuracy {
        Some(acc) => println!(
            "; RMS(P_z r_0 - r_d) = {:.3e} um ({:.1e} of the span, limit {:.0e}: ok)",
            acc.rms_error_mm * milc::metrics::UM_PER_MM,
            acc.relative(),
            milc::ilc::inverse::INVERSE_TOLERANCE
        ),
        None => println!("; r_0 = r_d (DILC)"),
    }
}
