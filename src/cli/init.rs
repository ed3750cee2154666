//! `milc init --config C --reference ref.csv --out DIR`: the first
//! feedforward `DIR/ff_00.csv` (`u_0 = 0`; DILC `r_0 = r_d`; MILC
//! `r_0 = P_z^{-1} r_d`, noncausal, Section 4.1 Step 1).

use std::path::PathBuf;

use milc::io::{Feedforward, Reference, WritePlan};

use super::common::{load_config, print_out, MethodArg};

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
    let out = a.out.join("ff_00.csv");
    let mut plan = WritePlan::new(a.force);
    plan.input(&a.config)
        .input(&a.reference)
        .folder(&a.out)
        .output(&out);
    let cfg = load_config(&a.config, a.method, None)?;
    let reference = Reference::read(&a.reference, Some(cfg.ts()))?;
    let (blocks, _) = cfg.learning_model(&a.config, cfg.learning.method)?;
    // After the inputs' checks (a bad input is reported as such), before the work.
    plan.check()?;
    let ff = milc::ilc::inverse::initial_feedforward(cfg.learning.method, &blocks, &reference)?;
    let bytes = ff.checked_csv(&out)?;
    print_out(&summary(&ff, &out, &blocks))?;
    plan.commit(&[&bytes])?;
    Ok(())
}

fn summary(ff: &Feedforward, out: &std::path::Path, blocks: &milc::plant::Blocks) -> String {
    let back = blocks.pz.forced_response(&[&ff.r]).remove(0);
    let err: Vec<f64> = back.iter().zip(&ff.r_d).map(|(a, b)| a - b).collect();
    format!(
        "wrote {} ({} samples, {:.3} s); RMS(P_z r_0 - r_d) = {:.3e} um\n",
        out.display(),
        ff.len(),
        ff.len() as f64 * ff.ts,
        milc::metrics::rms(&err) * milc::metrics::UM_PER_MM
    )
}
