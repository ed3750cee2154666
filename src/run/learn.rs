//! `milc learn` as one library call ([`learn`]): the settings from a
//! config or a model file, the write plan (every input registered, the run
//! folder locked before the first input is read, issues 15 and 23), the
//! iteration ([`crate::iteration::iterate`]), what to do when the step was
//! already taken, and the commit of the pair `ff_{NN+1}.csv` /
//! `ff_{NN+1}.json`, both or neither.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::io::naming::{learn_outputs, run_history, sidecar_path, trial_index};
use crate::io::WritePlan;
use crate::iteration::{iterate, read_inputs_for, Outcome, Recorded, Settings};
use crate::law::model_file::ModelFile;
use crate::law::{Method, SolverKind};

use super::{folder_of, resolve_upto, ConfigSource, RUN_CONFIG};

/// What the command line asks of one learning step.
#[derive(Debug, Clone, Default)]
pub struct LearnRequest {
    pub trials: Vec<PathBuf>,
    pub config: Option<PathBuf>,
    pub model: Option<PathBuf>,
    pub method: Option<Method>,
    pub solver: Option<SolverKind>,
    pub out: Option<PathBuf>,
    pub overwrite: bool,
    pub override_guard: bool,
    pub accept_changed_model: bool,
    pub relearn: bool,
    pub align: bool,
}

/// How a step talks while it works. The summary is printed before the
/// commit: a full stdout then writes nothing, so a retry is not refused for
/// files that exist.
pub trait LearnOutput {
    /// One line for stderr ("milc: note: ...", a warning).
    fn note(&mut self, line: &str);
    /// The update starts (`samples` long) and ends: a spinner's place.
    fn update_started(&mut self, settings: &Settings, samples: usize);
    fn update_finished(&mut self);
    /// The step's summary (stdout).
    fn summary(&mut self, outcome: &Outcome, out: &Path, side: &Path) -> Result<()>;
    /// A line for stdout when nothing is to be written.
    fn print(&mut self, text: &str) -> Result<()>;
}

/// What a step did.
#[derive(Debug, Clone)]
pub enum Learned {
    /// The pair beside the trial already holds this step with these
    /// settings; nothing written.
    Already,
    /// The pair was written; with `--relearn`, the run's later files were
    /// moved into this folder first.
    Written {
        out: PathBuf,
        side: PathBuf,
        aside: Option<(PathBuf, Vec<PathBuf>)>,
    },
}

/// One learning step from files to files (`milc learn`).
pub fn learn(req: &LearnRequest, io: &mut dyn LearnOutput) -> Result<Learned> {
    let first = req.trials[0].clone();
    let trials: Vec<&Path> = req.trials.iter().map(|p| p.as_path()).collect();
    // Unnamed outputs (a trial not called trial_NN.csv, no --out) are
    // reported after the inputs are read, so that a bad file is reported
    // at its line; nothing is written then, and no folder is locked.
    let named = learn_outputs(&first, req.out.as_deref(), &trials, req.overwrite);
    // A step already taken (ff_{NN+1} beside the trial) is recognised,
    // re-learned with --relearn, or replaced with --overwrite; decided
    // once the step is computed.
    let existing = |out: &Path, side: &Path| {
        req.out.is_none() && !req.overwrite && (out.exists() || side.exists())
    };
    let maybe_taken = named.as_ref().is_ok_and(|(o, s, _)| existing(o, s));
    // The pair is one write plan: never over an input (by path or file
    // identity: the trials, the run's feedforwards and sidecars, the
    // config), both or neither, and the folder locked from before the
    // first input is read until the commit, so that a concurrent run
    // (`init --overwrite` into this folder) cannot change the inputs under
    // this step (issues 15, 23).
    let mut plan = WritePlan::new(req.overwrite || maybe_taken);
    for p in &trials {
        plan.input(p);
    }
    if let Ok((out, side, _)) = &named {
        plan.output(out).output(side);
        plan.lock()?;
    }
    let settings = settings(req, &first, io)?;
    // Read first: a bad input file is reported at its line, whatever else is wrong.
    let (recorded, history, traces) = read_inputs_for(&req.trials, &settings)?;
    let (out, side, iteration) = named?;
    for p in inputs(req, &first, &recorded, &settings) {
        plan.input(&p);
    }
    plan.check()?;
    // After the check: it undoes a dead run's torn pair.
    let taken = maybe_taken && existing(&out, &side);
    io.update_started(&settings, recorded[0].trial.len());
    // A finding at sample k of a trace export names the trace's own line.
    let outcome = iterate(&settings, recorded, &history, iteration)
        .map_err(|e| crate::io::trace::relocate(e, &traces))?
        .with_trace(traces);
    io.update_finished();
    for w in &outcome.warnings {
        io.note(&format!("milc: warning: {w}"));
    }
    let json = outcome.sidecar_json();
    let ff = outcome.ff.checked_csv(&out)?;
    let mut aside = None;
    if taken {
        let later = iteration
            .map(|n| super::later_files(folder_of(&first), n.saturating_sub(1)))
            .unwrap_or_default();
        if super::already_learned(&out, &side, &ff, outcome.settings.as_ref()) {
            io.print(&format!(
                "{}: already learned: {} and {} hold this step with these settings; nothing written\n",
                first.display(),
                out.display(),
                side.display()
            ))?;
            return Ok(Learned::Already);
        }
        if !req.relearn {
            let s = outcome.settings.as_ref();
            return Err(super::relearn_refusal(&first, &out, &side, &later, s));
        }
        aside = Some(super::move_aside(folder_of(&first), &later)?);
    }
    io.summary(&outcome, &out, &side)?;
    // The summary above said "wrote"; a failed commit must take it back.
    plan.commit(&[&ff, &json]).map_err(|e| {
        e.with_context(
            "not written after all (the summary above was printed first): nothing changed",
        )
    })?;
    Ok(Learned::Written { out, side, aside })
}

/// The iteration's settings: from a model file (no `[limits]`, the guard's
/// defaults), or from the config (the given one, else the run folder's
/// `axis.toml`), with what changed within the run said.
fn settings(req: &LearnRequest, first: &Path, io: &mut dyn LearnOutput) -> Result<Settings> {
    if let Some(m) = &req.model {
        if req.method.is_some() {
            return Err(Error::Usage(
                "--method goes with --config; a model file has its method".into(),
            ));
        }
        let (model, solver) = ModelFile::load(m)?;
        io.note(&format!(
            "milc: note: {}: a model file has no [limits] or [guard] section: no feedforward limits are checked, the guard uses its defaults; learn with --config to check them",
            m.display()
        ));
        let solver = req.solver.unwrap_or(solver);
        return Ok(Settings::from_model(
            model,
            solver,
            m,
            req.align,
            req.override_guard,
        ));
    }
    let upto = trial_index(first).map(|(nn, _)| nn);
    let rc = resolve_upto(
        req.config.as_deref(),
        folder_of(first),
        upto,
        req.accept_changed_model,
    )?;
    if rc.source == ConfigSource::RunFolder {
        io.note(&format!(
            "milc: using the run's configuration {}",
            rc.path.display()
        ));
    }
    if let Some(p) = &rc.compared_with {
        for c in &rc.changes {
            io.note(&format!(
                "milc: changed since {}: {}",
                p.display(),
                c.describe()
            ));
        }
    }
    if rc.changed_within_run {
        io.note(&format!(
            "milc: warning: {}: not the model this run learned with so far (the configuration this run started with differs){}",
            rc.path.display(),
            if req.accept_changed_model { " (--accept-changed-model)" } else { "" }
        ));
    }
    let settings = rc.learning_settings(req.method, req.solver, req.align, req.override_guard)?;
    if let Some((method, p, _)) = &rc.run_method {
        io.note(&format!(
            "milc: the run's method: {} ({})",
            super::method_name(*method),
            p.display()
        ));
    }
    Ok(settings)
}

/// Every file the step read or depends on, which its outputs must not
/// replace: the trials, the feedforwards they played and their sidecars,
/// the run's history, the config and the run folder's copy.
fn inputs(req: &LearnRequest, first: &Path, recorded: &[Recorded], s: &Settings) -> Vec<PathBuf> {
    let mut inputs: Vec<PathBuf> = req.trials.clone();
    for (p, _) in recorded.iter().filter_map(|r| r.played.as_ref()) {
        inputs.push(p.clone());
        inputs.push(sidecar_path(p));
    }
    inputs.extend(run_history(first));
    inputs.push(s.source.clone());
    inputs.push(folder_of(first).join(RUN_CONFIG));
    inputs
}
