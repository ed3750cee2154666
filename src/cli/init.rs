//! `milc init --config C --reference ref.csv --out DIR`: start a run folder:
//! the first feedforward `DIR/ff_00.csv` (`u_0 = 0`; DILC `r_0 = r_d`; MILC
//! `r_0 = P_z^{-1} r_d`, noncausal, Section 4.1 Step 1), its sidecar
//! `DIR/ff_00.json` and a copy of the configuration, `DIR/axis.toml`, which
//! `learn`, `simulate` and `report` then use without `--config`.

use std::path::PathBuf;

use milc::io::{write_all_atomic, Overwrite};
use milc::run::{check_run_config_slot, start, RUN_CONFIG};

use super::common::MethodArg;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Axis configuration (TOML); copied into the run folder as axis.toml.
    #[arg(long, short)]
    pub config: PathBuf,
    /// Desired table trajectory: a CSV with columns t, r_d (mm).
    #[arg(long)]
    pub reference: PathBuf,
    /// Folder to write ff_00.csv, ff_00.json and axis.toml into (created if missing).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Override the config's [learning] method.
    #[arg(long, value_enum)]
    pub method: Option<MethodArg>,
    /// Replace an existing ff_00.csv (and a different axis.toml).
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
    let run = start(&a.config, a.method.map(Into::into), &a.reference)?;
    check_run_config_slot(&a.out, &run.sidecar.config_digest, a.force)?;
    std::fs::create_dir_all(&a.out).map_err(|e| milc::Error::io(&a.out, e))?;
    let (out, side, cfg) = (
        a.out.join("ff_00.csv"),
        a.out.join("ff_00.json"),
        a.out.join(RUN_CONFIG),
    );
    let mode = if a.force {
        Overwrite::Allow
    } else {
        Overwrite::Refuse
    };
    let ff = run.ff.to_csv();
    let json = run.sidecar_json();
    let mut files: Vec<(&std::path::Path, &[u8])> = vec![(&out, &ff), (&side, &json)];
    // The same configuration already in the folder stays as it is.
    if !cfg.exists() || a.force {
        files.push((&cfg, run.config_text.as_bytes()));
    }
    write_all_atomic(&files, mode)?;
    let s = &run.sidecar;
    println!(
        "wrote {} ({} samples, {:.3} s), {} and {}; RMS(P_z r_0 - r_d) = {:.3e} um",
        out.display(),
        s.samples,
        s.samples as f64 * s.ts,
        side.display(),
        cfg.display(),
        s.inverse_rms_um
    );
    Ok(())
}
