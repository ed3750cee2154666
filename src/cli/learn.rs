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

use milc::io::naming::learn_outputs;
use milc::io::WritePlan;
use milc::iteration::{iterate, read_inputs_for, Settings};
use milc::law::model_file::ModelFile;
use milc::run::{folder_of, resolve_upto, ConfigSource};
use milc::Error;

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
    let first = a.trial[0].clone();
    let trials: Vec<&Path> = a.trial.iter().map(|p| p.as_path()).collect();
    // Unnamed outputs (a trial not called trial_NN.csv, no --out) are
    // reported after the inputs are read, so that a bad file is reported
    // at its line; nothing is written then, and no folder is locked.
    let named = learn_outputs(&first, a.out.as_deref(), &trials, a.overwrite.get());
    // A step already taken (ff_{NN+1} beside the trial) is recognised,
    // re-learned with --relearn, or replaced with --overwrite; decided
    // once the step is computed.
    let existing = |(out, side): (&Path, &Path)| {
        a.out.is_none() && !a.overwrite.get() && (out.exists() || side.exists())
    };
    let maybe_taken = named
        .as_ref()
        .is_ok_and(|(o, s, _)| existing((o.as_path(), s.as_path())));
    // The pair is one write plan: never over an input (by path or file
    // identity: the trials, the run's feedforwards and sidecars, the
    // config), both or neither, and the folder locked from before the
    // first input is read until the commit, so that a concurrent run
    // (`init --overwrite` into this folder) cannot change the inputs under
    // this step (issues 15, 23).
    let mut plan = WritePlan::new(a.overwrite.get() || maybe_taken);
    for p in &trials {
        plan.input(p);
    }
    if let Ok((out, side, _)) = &named {
        plan.output(out).output(side);
        plan.lock()?;
    }
    let settings = match &a.model {
        Some(m) => {
            if a.method.is_some() {
                return Err(Error::Usage(
                    "--method goes with --config; a model file has its method".into(),
                )
                .into());
            }
            let (model, solver) = ModelFile::load(m)?;
            note!(
                "milc: note: {}: a model file has no [limits] or [guard] section: no feedforward limits are checked, the guard uses its defaults; learn with --config to check them",
                m.display()
            );
            Settings::from_model(
                model,
                a.solver.map(Into::into).unwrap_or(solver),
                m,
                a.align,
                a.override_guard,
            )
        }
        None => {
            let folder = folder_of(&first);
            let upto = milc::io::naming::trial_index(&first).map(|(nn, _)| nn);
            let rc = resolve_upto(a.config.as_deref(), folder, upto, a.accept_changed_model)?;
            if rc.source == ConfigSource::RunFolder {
                note!("milc: using the run's configuration {}", rc.path.display());
            }
            if let Some(p) = &rc.compared_with {
                for c in &rc.changes {
                    note!("milc: changed since {}: {}", p.display(), c.describe());
                }
            }
            if rc.changed_within_run {
                note!(
                    "milc: warning: {}: not the model this run learned with so far (the configuration this run started with differs){}",
                    rc.path.display(),
                    if a.accept_changed_model { " (--accept-changed-model)" } else { "" }
                );
            }
            let (m, s) = (a.method.map(Into::into), a.solver.map(Into::into));
            let settings = rc.learning_settings(m, s, a.align, a.override_guard)?;
            if let Some((method, p, _)) = &rc.run_method {
                note!(
                    "milc: the run's method: {} ({})",
                    milc::run::method_name(*method),
                    p.display()
                );
            }
            settings
        }
    };
    // Read first: a bad input file is reported at its line, whatever else is wrong.
    let (recorded, history, traces) = read_inputs_for(&a.trial, &settings)?;
    let (out, side, iteration) = named?;
    let history_files = milc::io::naming::run_history(&first);
    let mut inputs: Vec<PathBuf> = a.trial.clone();
    for r in &recorded {
        if let Some((p, _)) = &r.played {
            inputs.push(p.clone());
            inputs.push(milc::io::naming::sidecar_path(p));
        }
    }
    inputs.extend(history_files);
    inputs.push(settings.source.clone());
    inputs.push(folder_of(&first).join(milc::run::RUN_CONFIG));
    for p in &inputs {
        plan.input(p);
    }
    plan.check()?;
    // After the check: it undoes a dead run's torn pair.
    let taken = maybe_taken && existing((&out, &side));
    let spin = super::common::update_spinner(&settings, recorded[0].trial.len());
    // A finding at sample k of a trace export names the trace's own line.
    let outcome = iterate(&settings, recorded, &history, iteration)
        .map_err(|e| milc::io::trace::relocate(e, &traces))?
        .with_trace(traces);
    spin.inspect(|s| s.finish_and_clear());
    for w in &outcome.warnings {
        note!("milc: warning: {w}");
    }
    let json = outcome.sidecar_json();
    let ff = outcome.ff.checked_csv(&out)?;
    let mut aside = None;
    if taken {
        let nn = iteration.map(|n| n.saturating_sub(1));
        let later = nn
            .map(|nn| milc::run::later_files(folder_of(&first), nn))
            .unwrap_or_default();
        if milc::run::already_learned(&out, &side, &ff, outcome.settings.as_ref()) {
            print_out(&format!(
                "{}: already learned: {} and {} hold this step with these settings; nothing written\n",
                first.display(),
                out.display(),
                side.display()
            ))?;
            return Ok(());
        }
        if !a.relearn {
            return Err(milc::run::relearn_refusal(
                &first,
                &out,
                &side,
                &later,
                outcome.settings.as_ref(),
            )
            .into());
        }
        aside = Some(milc::run::move_aside(folder_of(&first), &later)?);
    }
    // Printed before the commit: a full stdout writes nothing, so a retry
    // is not refused for files that exist.
    print_out(&match a.format {
        FormatArg::Json => String::from_utf8_lossy(&json).into_owned(),
        FormatArg::Text => outcome.summary_text(&out, &side),
    })?;
    // The summary above said "wrote"; a failed commit must take it back.
    plan.commit(&[&ff, &json]).map_err(|e| {
        e.with_context(
            "not written after all (the summary above was printed first): nothing changed",
        )
    })?;
    if let Some((dir, moved)) = &aside {
        for m in moved {
            note!(
                "milc: moved {} to {} (re-learned from {})",
                m.file_name()
                    .map(|n| n.to_string_lossy())
                    .unwrap_or_default(),
                dir.display(),
                first.display()
            );
        }
    }
    wrote(&out, "feedforward");
    wrote(&side, "sidecar");
    Ok(())
}
