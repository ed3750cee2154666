//! `milc init --config C --reference ref.csv --out DIR`: start a run folder:
//! the first feedforward `DIR/ff_00.csv` (`u_0 = 0`; DILC `r_0 = r_d`; MILC
//! `r_0 = P_z^{-1} r_d`, noncausal, Section 4.1 Step 1), its sidecar
//! `DIR/ff_00.json` and a copy of the configuration, `DIR/axis.toml`, which
//! `learn`, `simulate` and `report` then use without `--config`.

use std::path::PathBuf;

use milc::io::WritePlan;
use milc::run::{check_run_config_slot, start, RUN_CONFIG};

use super::common::{print_out, wrote, MethodArg};

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  milc trajectory -c configs/axis_x.toml --out ref.csv\n  milc init -c configs/axis_x.toml --reference ref.csv --out runs/x   # ff_00.csv, ff_00.json, axis.toml"
)]
pub struct Args {
    /// Axis configuration (TOML); copied into the run folder as axis.toml.
    /// With --params it defaults to the axis.toml beside the parameters' sidecar.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Desired table trajectory: a CSV with columns t, r_d (mm).
    #[arg(long)]
    pub reference: PathBuf,
    /// Folder to write ff_00.csv, ff_00.json and axis.toml into (created if missing).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Override the config's [learning] method: the run's method from then on
    /// (recorded in ff_00.json, and the copied axis.toml says it).
    #[arg(long, value_enum)]
    pub method: Option<MethodArg>,
    /// Learned basis parameters (a sidecar ff_NN.json of a run learned with
    /// [learning.basis]): ff_00 is their feedforward for this reference, no trial.
    #[arg(long)]
    pub params: Option<PathBuf>,
    #[command(flatten)]
    pub overwrite: super::common::Overwrite,
}

pub fn run(mut a: Args) -> anyhow::Result<()> {
    let config = match (&a.config, &a.params) {
        (Some(c), _) => c.clone(),
        (None, Some(p)) => {
            let c = p.with_file_name(RUN_CONFIG);
            if !c.is_file() {
                return Err(milc::Error::Usage(format!(
                    "--params {}: no {RUN_CONFIG} beside it: give the axis with --config",
                    p.display()
                ))
                .into());
            }
            super::common::note!("milc: using the parameters' run configuration {}", c.display());
            c
        }
        (None, None) => {
            return Err(milc::Error::Usage(
                "--config is required (the axis configuration), unless --params names a sidecar in a run folder".into(),
            )
            .into())
        }
    };
    a.config = Some(config);
    let config = a.config.as_ref().expect("set above");
    if !a.out.exists() && a.out.extension().is_some_and(|e| e == "csv" || e == "json") {
        return Err(milc::Error::Usage(format!(
            "{}: --out names the run folder (init writes ff_00.csv, ff_00.json and axis.toml into it), not a file",
            a.out.display()
        ))
        .into());
    }
    if a.out.exists() && !a.out.is_dir() {
        return Err(milc::Error::Usage(format!(
            "{}: --out names the folder to write ff_00.csv into, and this is a file",
            a.out.display()
        ))
        .into());
    }
    let run = start(
        config,
        a.method.map(Into::into),
        &a.reference,
        a.params.as_deref(),
    )?;
    if run.no_limits {
        super::common::note!(
            "milc: warning: {}: no [limits]: nothing stops a feedforward far beyond what the machine takes \
             (an encoder offset, a unit slip); add e.g. [limits] max_u_mm_s = 500.0 and max_r_dev_mm = 5.0 (see docs/guide.md, Safety between trials)",
            config.display()
        );
    }
    for w in run.sidecar.basis.iter().flat_map(|b| &b.warnings) {
        super::common::note!("milc: warning: {w}");
    }
    check_run_config_slot(&a.out, &run.sidecar.config_digest, a.overwrite.get())?;
    let (out, side, cfg) = (
        a.out.join("ff_00.csv"),
        a.out.join("ff_00.json"),
        a.out.join(RUN_CONFIG),
    );
    // One plan: never over the config or the reference (by path or
    // identity), existing files only with --overwrite, all or none, the folder
    // created and locked (issue 15).
    let mut plan = WritePlan::new(a.overwrite.get());
    plan.input(config).input(&a.reference);
    if let Some(p) = &a.params {
        plan.input(p);
    }
    plan.folder(&a.out).output(&out).output(&side);
    // The same configuration already in the folder stays as it is (and a
    // config that *is* the folder's axis.toml is an input, never rewritten).
    let is_input = cfg
        .canonicalize()
        .ok()
        .is_some_and(|c| config.canonicalize().ok() == Some(c));
    let write_cfg = !cfg.exists() || (a.overwrite.get() && !is_input);
    if write_cfg {
        plan.output(&cfg);
    }
    plan.check()?;
    let ff = run.ff.checked_csv(&out)?;
    let json = run.sidecar_json();
    let s = &run.sidecar;
    // Printed before the commit: a full stdout writes nothing.
    print_out(&format!(
        "init -> {} ({} samples, {:.3} s), {} and {}; RMS(P_z r_0 - r_d) = {:.3e} um\n",
        out.display(),
        s.samples,
        // The last sample's time, as `trajectory`, `simulate` and the t
        // column say (N samples span (N - 1) Ts).
        s.samples.saturating_sub(1) as f64 * s.ts,
        side.display(),
        cfg.display(),
        s.inverse_rms_um
    ))?;
    let mut files: Vec<&[u8]> = vec![&ff, &json];
    if write_cfg {
        files.push(run.config_text.as_bytes());
    }
    plan.commit(&files)?;
    wrote(&out, "feedforward");
    wrote(&side, "sidecar");
    if write_cfg {
        wrote(&cfg, "the run's configuration");
    }
    Ok(())
}
