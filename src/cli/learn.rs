//! `milc learn trial_NN.csv (--config C | --model M)`: one norm-optimal
//! update (eq. 29 for MILC, eq. 4 for DILC), writing `ff_{NN+1}.csv` and its
//! sidecar `ff_{NN+1}.json` beside the trial, both or neither.

use std::path::PathBuf;

use milc::ilc::step::learn_step;
use milc::ilc::Solver;
use milc::io::model_file::ModelFile;
use milc::io::naming::{is_trial_name, next_ff_path, sidecar_path, trial_index};
use milc::io::{write_all_atomic, Overwrite, Trial};
use milc::Error;

use super::common::{load_config, FormatArg, MethodArg, SolverArg};

#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["config", "model"])))]
pub struct Args {
    /// The recorded trial (t, r_d, r, u, y_m, y_t), named trial_NN.csv.
    #[arg(required = true)]
    pub trial: PathBuf,
    /// Axis configuration (TOML): the model is formed from it.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// A model written by `milc build-model`.
    #[arg(long, short)]
    pub model: Option<PathBuf>,
    /// Override the config's [learning] method (with --config).
    #[arg(long, value_enum)]
    pub method: Option<MethodArg>,
    /// Override the solver.
    #[arg(long, value_enum)]
    pub solver: Option<SolverArg>,
    /// Where to write the next feedforward (default: ff_{NN+1}.csv beside the trial).
    #[arg(long, short)]
    pub out: Option<PathBuf>,
    /// Replace an existing feedforward file.
    #[arg(long)]
    pub force: bool,
    /// Output format of the summary.
    #[arg(long, value_enum, default_value_t = FormatArg::Text)]
    pub format: FormatArg,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let (model, kind) = match (&a.config, &a.model) {
        (Some(c), _) => {
            let cfg = load_config(c, a.method, a.solver)?;
            let (_, model) = milc::ilc::model::from_config(&cfg, c, cfg.learning.method)?;
            (model, cfg.learning.solver)
        }
        (None, Some(m)) => {
            if a.method.is_some() {
                return Err(Error::Usage(
                    "--method goes with --config; a model file has its method".into(),
                )
                .into());
            }
            let (model, solver) = ModelFile::load(m)?;
            (model, a.solver.map(Into::into).unwrap_or(solver))
        }
        (None, None) => unreachable!("clap requires --config or --model"),
    };
    let (out, iteration) = match (&a.out, next_ff_path(&a.trial)) {
        (Some(o), _) => (o.clone(), trial_index(&a.trial).map(|(nn, _)| nn + 1)),
        (None, Some((p, nn))) => (p, Some(nn)),
        (None, None) => {
            return Err(Error::Usage(format!(
                "{}: cannot name the output: the trial is not called trial_NN.csv; pass --out",
                a.trial.display()
            ))
            .into())
        }
    };
    if is_trial_name(&out) {
        return Err(Error::Usage(format!(
            "{}: refusing to write a feedforward over a trial_*.csv name (recorded trials are never written)",
            out.display()
        ))
        .into());
    }
    let trial = Trial::read(&a.trial, Some(model.ts()))?;
    let solver = Solver::new(kind, &model.h, &model.weights, trial.len())?;
    let mut step = learn_step(&model, kind, &solver, &trial)?;
    step.report.iteration = iteration;
    step.report.trials = vec![a.trial.display().to_string()];
    let json = {
        let mut v = serde_json::to_vec_pretty(&step.report)?;
        v.push(b'\n');
        v
    };
    let side = sidecar_path(&out);
    let mode = if a.force {
        Overwrite::Allow
    } else {
        Overwrite::Refuse
    };
    write_all_atomic(&[(&out, &step.ff.to_csv()), (&side, &json)], mode)?;
    match a.format {
        FormatArg::Json => print!("{}", String::from_utf8_lossy(&json)),
        FormatArg::Text => {
            let (m, p) = (&step.report.measured, &step.report.predicted);
            println!(
                "{} ({:?}, {:?}, N = {}): wrote {} and {}",
                a.trial.display(),
                model.method,
                kind,
                trial.len(),
                out.display(),
                side.display()
            );
            println!("                 RMS e_z    MAX e_z    RMS e_c    MAX e_c   (um)");
            println!(
                "this trial   {:>10.4} {:>10.4} {:>10.4} {:>10.4}",
                m.rms_e_z_um, m.max_e_z_um, m.rms_e_c_um, m.max_e_c_um
            );
            println!(
                "predicted    {:>10.4} {:>10.4} {:>10.4} {:>10.4}",
                p.rms_e_z_um, p.max_e_z_um, p.rms_e_c_um, p.max_e_c_um
            );
        }
    }
    Ok(())
}
