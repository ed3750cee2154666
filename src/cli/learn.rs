//! `milc learn trial_NN.csv [trial_NNb.csv ...] [--config C | --model M]`:
//! one norm-optimal update (eq. 29 for MILC, eq. 4 for DILC), writing
//! `ff_{NN+1}.csv` and its sidecar `ff_{NN+1}.json` beside the trial, both
//! or neither. Without `--config` or `--model`, the run folder's
//! `axis.toml` (written by `milc init`) is the configuration.
//!
//! Before the update: every trial is checked against the feedforward that
//! was played (`ff_NN.csv` beside it, when present), delays and encoder
//! offsets are detected (and with `--align` corrected), repeated trials are
//! averaged, and the divergence guard compares the measured error with the
//! previous prediction and the previous trial. After the update the
//! feedforward limits are checked. Any refusal writes nothing.
//!
//! Refusals of a computed result (a feedforward beyond `[limits]`, a
//! tripped divergence guard) exit with status 2, like bad input: nothing
//! failed at run time, and the remedy is a change of the inputs (weights,
//! limits, `on_limit = "clip"`, `--align`, or `--override-guard` for the guard).
//! Status 1 stays reserved for failures of the machine running milc (I/O,
//! numerics), so a script can tell "fix your files or settings" (2) from
//! "something broke" (1).

use std::path::{Path, PathBuf};

use milc::iteration::{Outcome, Settings};
use milc::run::learn::{learn, LearnOutput, LearnRequest, Learned};

use super::common::{note, print_out, wrote, FormatArg, MethodArg, SolverArg};

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Examples:\n  milc learn runs/x/trial_03.csv                 # the run folder's axis.toml, writes runs/x/ff_04.csv\n  milc learn trial_03a.csv trial_03b.csv         # repeated trials, averaged\n  milc learn trial_03.csv --align --out next.csv"
)]
#[command(group(clap::ArgGroup::new("source").args(["config", "model"])))]
pub struct Args {
    /// The recorded trial (t, r_d, r, u, y_m, y_t), named trial_NN.csv; several
    /// repeated trials of one iteration (trial_03a.csv trial_03b.csv ...) are averaged.
    #[arg(required = true, num_args = 1..)]
    pub trial: Vec<PathBuf>,
    /// Axis configuration (TOML): the model is formed from it ([limits] and [guard] apply).
    /// Default: the run folder's axis.toml (written by `milc init`).
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// A model written by `milc build-model` (no [limits]; the guard uses its defaults).
    #[arg(long, short)]
    pub model: Option<PathBuf>,
    /// The method: a run keeps the one `milc init` started it with (ff_00.json);
    /// another is refused. Outside a run it overrides the config's.
    #[arg(long, value_enum)]
    pub method: Option<MethodArg>,
    /// Override the solver.
    #[arg(long, value_enum)]
    pub solver: Option<SolverArg>,
    /// Where to write the next feedforward (default: ff_{NN+1}.csv beside the trial).
    #[arg(long, short)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub overwrite: super::common::Overwrite,
    /// Learn even when the divergence guard refuses the trial (the sidecar records it).
    #[arg(long)]
    pub override_guard: bool,
    /// Learn although the run's [plant], [controller], [axis] or method changed
    /// since its last step (the sidecar records it).
    #[arg(long)]
    pub accept_changed_model: bool,
    /// Re-learn from this trial with the settings now: the run's later files
    /// (ff_{NN+1}.*, trial_{NN+1}.csv and after) are moved into a new
    /// aside_KK/ folder of the run (never deleted) and named.
    #[arg(long)]
    pub relearn: bool,
    /// Correct a detected recording delay, encoder delay and encoder offsets before learning.
    #[arg(long)]
    pub align: bool,
    /// Output format of the summary.
    #[arg(long, value_enum, default_value_t = FormatArg::Text)]
    pub format: FormatArg,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let req = LearnRequest {
        trials: a.trial,
        config: a.config,
        model: a.model,
        method: a.method.map(Into::into),
        solver: a.solver.map(Into::into),
        out: a.out,
        overwrite: a.overwrite.get(),
        override_guard: a.override_guard,
        accept_changed_model: a.accept_changed_model,
        relearn: a.relearn,
        align: a.align,
    };
    let mut term = Terminal {
        format: a.format,
        spinner: None,
    };
    if let Learned::Written { out, side, aside } = learn(&req, &mut term)? {
        for m in aside
            .iter()
            .flat_map(|(dir, moved)| moved.iter().map(move |m| (dir, m)))
        {
            let name =
                m.1.file_name()
                    .map(|n| n.to_string_lossy())
                    .unwrap_or_default();
            note!(
                "milc: moved {name} to {} (re-learned from {})",
                m.0.display(),
                req.trials[0].display()
            );
        }
        wrote(&out, "feedforward");
        wrote(&side, "sidecar");
    }
    Ok(())
}

/// Notes on stderr, the summary on stdout, a spinner for a lifted update.
struct Terminal {
    format: FormatArg,
    spinner: Option<indicatif::ProgressBar>,
}

impl LearnOutput for Terminal {
    fn note(&mut self, line: &str) {
        note!("{line}");
    }
    fn update_started(&mut self, settings: &Settings, samples: usize) {
        self.spinner = super::common::update_spinner(settings, samples);
    }
    fn update_finished(&mut self) {
        self.spinner.take().inspect(|s| s.finish_and_clear());
    }
    fn summary(&mut self, outcome: &Outcome, out: &Path, side: &Path) -> milc::Result<()> {
        print_out(&match self.format {
            FormatArg::Json => String::from_utf8_lossy(&outcome.sidecar_json()).into_owned(),
            FormatArg::Text => outcome.summary_text(out, side),
        })
    }
    fn print(&mut self, text: &str) -> milc::Result<()> {
        print_out(text)
    }
}
