//! [`iterate`]: one iteration as the named steps of the module doc
//! ([`crate::iteration`]), each a function of its own: the checks of each
//! trial, the repeats combined, the guard, the update and the limits.

use std::path::{Path, PathBuf};

use super::align::Alignment;
use super::guard::{self, GuardReport};
use super::plausibility::Plausibility;
use super::{Outcome, Recorded, Settings};
use crate::actuator::{ActuatorFigures, ActuatorReport};
use crate::error::{Error, Result};
use crate::io::files::{average_trials, first_mismatch, Averaging};
use crate::io::naming::trial_index;
use crate::io::Trial;
use crate::iteration::History;
use crate::law::basis::BasisReport;
use crate::law::step::{learn_step_after, Step, StepReport};
use crate::law::update::Solver;
use crate::limits::constrained::ConstrainReport;
use crate::limits::{self, LimitReport};
use crate::lti::filter::ZeroPhaseLowPass;
use crate::metrics::{rms, UM_PER_MM};

/// A servo error pair `(e_c, e_z)`, mm.
type Errors = (Vec<f64>, Vec<f64>);

/// One iteration: see the module doc. `iteration` is the index of the
/// feedforward to be written (`NN+1`), when known.
pub fn iterate(
    s: &Settings,
    trials: Vec<Recorded>,
    history: &History,
    iteration: Option<u32>,
) -> Result<Outcome> {
    let (first, names) = check_names(&trials)?;
    let mut warnings = Vec::new();
    // 1-4, the update's gains prepared beside them.
    let (checked, combined, compared, solver) =
        checks_and_gains(s, trials, history, &first, &mut warnings)?;
    let Checked {
        alignments,
        plausibility,
        ..
    } = checked;
    // 5. The update (beside the guard on a long trial).
    let judged = Judged {
        combined: &combined,
        compared: &compared,
        alignments: &alignments,
        first: &first,
    };
    let (guard, played, learned) = guard_and_update(s, history, &judged, solver, &mut warnings)?;
    // 6. The limits.
    let (mut step, limits) = limit(s, learned.step, learned.constrained, &combined.trial)?;
    let mut basis = learned.basis;
    if let (Some(b), Some(before)) = (basis.as_mut(), &learned.unlimited) {
        b.note_limits(before, &step.ff);
    }
    step.report.iteration = iteration;
    step.report.trials = names;
    let actuator = Some(ActuatorReport {
        trial: played,
        next_ff: ActuatorFigures::of(&step.ff.u, None, combined.trial.ts, s.bandwidth_hz),
    });
    let overrides = overrides(s, &guard);
    Ok(Outcome {
        ff: step.ff,
        report: step.report,
        alignment: alignments,
        averaging: combined.averaging,
        guard,
        limits,
        config_digest: s.config_digest.clone(),
        origin_mm: learned.origin,
        plausibility,
        warnings,
        trace: Vec::new(),
        actuator,
        settings: s.settings.clone(),
        settings_changed: s.changes.clone(),
        settings_compared_with: s.compared_with.clone(),
        overrides,
        basis,
    })
}

/// Steps 1-4: what was played, alignment, units and signs (1-2); the
/// repeats averaged (3); what the guard compares with (4). The update's
/// gains depend on the model and the length only, so on a long trial they
/// are prepared beside these steps ([`crate::parallel::both`]); a finding
/// of the steps comes before an error of the gains.
#[allow(clippy::type_complexity)]
fn checks_and_gains<'h>(
    s: &Settings,
    trials: Vec<Recorded>,
    history: &'h History,
    first: &Path,
    warnings: &mut Vec<String>,
) -> Result<(Checked, Combined, Compared<'h>, Result<Solver>)> {
    let n = trials[0].trial.len();
    let (solver, checks) = crate::parallel::both(
        n,
        || Solver::new(s.solver, &s.model.h, &s.model.weights, n),
        || -> Result<_> {
            let mut checked = check_trials(s, trials, warnings)?;
            let aligned = std::mem::take(&mut checked.aligned);
            let combined = combine_repeats(aligned, warnings)?;
            let compared = compare_with_history(s, history, &combined.trial, first, warnings)?;
            Ok((checked, combined, compared))
        },
    );
    let (checked, combined, compared) = checks?;
    Ok((checked, combined, compared, solver))
}

/// A refusal pointing at the config line of the key it names.
fn at_line(e: Error, s: &Settings) -> Error {
    match &s.source_text {
        Some(text) => crate::io::config::with_line(e, text),
        None => e,
    }
}

/// Trials averaged together must be repeats of one iteration, each once.
/// The first trial's path and every trial's name.
fn check_names(trials: &[Recorded]) -> Result<(PathBuf, Vec<String>)> {
    if trials.is_empty() {
        return Err(Error::Usage("no trial to learn from".into()));
    }
    let iteration_of = |p: &Path| trial_index(p).map(|(nn, _)| nn);
    let first = &trials[0].path;
    for r in &trials[1..] {
        if iteration_of(&r.path) != iteration_of(first) || iteration_of(&r.path).is_none() {
            return Err(Error::Usage(format!(
                "{} and {}: trials averaged together must be repeats of one iteration, named trial_NNa.csv, trial_NNb.csv, ...",
                first.display(),
                r.path.display()
            )));
        }
    }
    let names = trials.iter().map(|r| r.path.display().to_string());
    Ok((first.clone(), names.collect()))
}

/// Steps 1-2 for every trial.
struct Checked {
    aligned: Vec<(PathBuf, Trial)>,
    alignments: Vec<Alignment>,
    plausibility: Vec<Plausibility>,
}

fn check_trials(
    s: &Settings,
    trials: Vec<Recorded>,
    warnings: &mut Vec<String>,
) -> Result<Checked> {
    let mut c = Checked {
        aligned: Vec::with_capacity(trials.len()),
        alignments: Vec::with_capacity(trials.len()),
        plausibility: Vec::with_capacity(trials.len()),
    };
    for r in trials {
        let (path, trial, al, pl) = check_trial(s, r, warnings)?;
        c.aligned.push((path, trial));
        c.alignments.push(al);
        c.plausibility.push(pl);
    }
    Ok(c)
}

/// One trial against what it played (`r_d`, `r`, `u`), its delays and
/// offsets (corrected with `--align`), its units and signs.
fn check_trial(
    s: &Settings,
    r: Recorded,
    warnings: &mut Vec<String>,
) -> Result<(PathBuf, Trial, Alignment, Plausibility)> {
    let ff = r.played.as_ref().map(|(_, f)| f);
    let (mut al, shifted) = super::align::analyse_corrected(&r.trial, ff, s.predictor.as_ref());
    let t = if s.align {
        al.check_causal(&r.path)?;
        al.applied = true;
        shifted.unwrap_or(r.trial)
    } else {
        r.trial
    };
    match &r.played {
        None => warnings.push(format!(
            "{}: check skipped: no ff_NN.csv of the same index beside it, so whether it played that feedforward is not checked{}",
            r.path.display(),
            if trial_index(&r.path).is_none() { " (the name is not trial_NN.csv)" } else { "" }
        )),
        Some((fp, ff)) => t.check_played(&r.path, ff, fp).map_err(|e| {
            // One cause, one fix: a shift that explains it all is said as such.
            match al.recording_delay_samples.filter(|_| !s.align) {
                Some(d) if super::recording_delay::delay_explains(&t, ff, d) => {
                    super::recording_delay::refusal(&r.path, fp, &t, ff, d)
                }
                _ => e,
            }
        })?,
    }
    // An encoder offset is refused, not warned about: learned, it goes
    // straight into the feedforward (issue 22).
    if !s.align {
        al.check_offsets(&r.path, s.trace.as_ref())?;
    }
    // Units and signs before anything is learned from them.
    let pl = super::plausibility::check(&t, &r.path)?;
    if let Some(why) = &pl.skipped {
        warnings.push(format!(
            "{}: plausibility check skipped: {why}",
            r.path.display()
        ));
    }
    if al.found_something() && !s.align {
        warnings.push(format!(
            "{}: {}; pass --align to correct before learning",
            r.path.display(),
            al.describe()
        ));
    }
    Ok((r.path, t, al, pl))
}

/// Step 3: the trial learned from, and each repeat's errors (for the
/// guard's non-repeating level).
struct Combined {
    trial: Trial,
    averaging: Option<Averaging>,
    repeat_errors: Vec<Errors>,
}

fn combine_repeats(
    mut aligned: Vec<(PathBuf, Trial)>,
    warnings: &mut Vec<String>,
) -> Result<Combined> {
    if aligned.len() == 1 {
        let trial = aligned.pop().map(|x| x.1).expect("one trial");
        return Ok(Combined {
            trial,
            averaging: None,
            repeat_errors: vec![],
        });
    }
    let repeat_errors = aligned.iter().map(|(_, t)| (t.e_c(), t.e_z())).collect();
    let (trial, av) = average_trials(&aligned)?;
    warnings.extend(av.spread_warning());
    Ok(Combined {
        trial,
        averaging: Some(av),
        repeat_errors,
    })
}

/// What this trial is compared with: the previous update's prediction
/// (its sidecar), the previous trial of the same task, and the residual.
struct Compared<'h> {
    prediction: Option<(PathBuf, &'h StepReport)>,
    /// The previous trial's errors, and how many repeats were averaged.
    previous: Option<(PathBuf, Errors, usize)>,
    /// This trial less the model's prediction of it from the previous
    /// trial and the feedforwards as played (`guard::GuardInput::residual`).
    residual: Option<Errors>,
    /// The previous trial had this length and `r_d`.
    same_task: bool,
}

fn compare_with_history<'h>(
    s: &Settings,
    history: &'h History,
    trial: &Trial,
    first: &Path,
    warnings: &mut Vec<String>,
) -> Result<Compared<'h>> {
    warnings.extend(history.warnings.iter().cloned());
    let prediction = history.previous_update.as_ref().and_then(|(p, rep)| {
        warn_other_model(s, p, rep, warnings);
        // A prediction for another length is of another task.
        (rep.samples == trial.len()).then_some((p.clone(), rep))
    });
    // Only a previous trial of the same task (length, r_d) is comparable:
    // after a new `milc init` the error may well grow. Its repeats are
    // averaged as this trial's are.
    let prev = &history.previous_trials;
    let same_task = !prev.is_empty()
        && prev
            .iter()
            .all(|(_, t)| t.len() == trial.len() && first_mismatch(&t.r_d, &trial.r_d).is_none());
    let previous_trial: Option<(PathBuf, Trial, usize)> = if !same_task {
        None
    } else if prev.len() > 1 {
        Some((prev[0].0.clone(), average_trials(prev)?.0, prev.len()))
    } else {
        Some((prev[0].0.clone(), prev[0].1.clone(), 1))
    };
    let residual = previous_trial.as_ref().map(|(_, t, _)| {
        let (pc, pz) = limits::predicted_error_signals(&s.model, t, &trial.u, &trial.r);
        let d =
            |a: Vec<f64>, b: &[f64]| -> Vec<f64> { a.iter().zip(b).map(|(x, y)| x - y).collect() };
        (d(trial.e_c(), &pc), d(trial.e_z(), &pz))
    });
    let previous = previous_trial.map(|(p, t, n)| (p, (t.e_c(), t.e_z()), n));
    if trial_index(first).is_none() {
        warnings.push(format!(
            "{}: check skipped: the divergence guard needs a trial_NN.csv name to find the previous trial and sidecar",
            first.display()
        ));
    } else if prediction.is_none()
        && previous.is_none()
        && trial_index(first).is_some_and(|(nn, _)| nn > 0)
    {
        warnings.push(format!(
            "{}: check skipped: the divergence guard has neither the played feedforward's sidecar nor the previous trial to compare with",
            first.display()
        ));
    }
    Ok(Compared {
        prediction,
        previous,
        residual,
        same_task,
    })
}

/// The sidecar read is of another method or model: its prediction is not
/// this update's.
fn warn_other_model(s: &Settings, p: &Path, rep: &StepReport, warnings: &mut Vec<String>) {
    let digest = s.model.digest();
    if rep.method != s.model.method {
        warnings.push(format!(
            "{} was computed with {:?}, this update uses {:?}: \
             pass the same --method (or [learning] method) every iteration of a run",
            p.display(),
            rep.method,
            s.model.method
        ));
    } else if rep.model_digest != digest {
        warnings.push(format!(
            "{} was computed with another learning model (digest {}, this one {}): another axis, plant or weights mid-run; the guard's prediction is of that model",
            p.display(),
            rep.model_digest,
            digest
        ));
    }
}

/// With a Q filter the guard judges the band the update acts in: the
/// errors low-passed at twice the lowest cutoff (beyond it |Q| < 0.4 %:
/// the update cannot make the error grow there by more than that per
/// trial). See `guard::GuardInput::band`.
fn guard_band(s: &Settings) -> Result<Option<ZeroPhaseLowPass>> {
    let Some(q) = &s.model.q else {
        return Ok(None);
    };
    let fc = q.cutoffs_hz().into_iter().fold(f64::INFINITY, f64::min);
    let nyquist = 0.5 / s.model.ts();
    (2.0 * fc < 0.9 * nyquist)
        .then(|| ZeroPhaseLowPass::new(2.0 * fc, s.model.ts()))
        .transpose()
}

/// The previous update's record of a trial, when its file is not at hand:
/// what it predicted, or what it measured.
fn sidecar_reference<'a>(
    (p, rep): &'a (PathBuf, &StepReport),
    predicted: bool,
) -> guard::Reference<'a> {
    let figures = if predicted {
        &rep.predicted
    } else {
        &rep.measured
    };
    guard::Reference {
        file: p.as_path(),
        rms_e_z_um: figures.rms_e_z_um,
        rms_e_c_um: figures.rms_e_c_um,
        trials: rep.trials.len().max(1),
        errors: None,
    }
}

fn errors((c, z): &Errors) -> guard::TrialErrors<'_> {
    guard::TrialErrors { e_c: c, e_z: z }
}

/// Step 4: the guard's verdict, or its refusal.
fn guard_trial(
    s: &Settings,
    history: &History,
    combined: &Combined,
    compared: &Compared,
    alignments: &[Alignment],
    first: &Path,
    warnings: &mut Vec<String>,
) -> Result<GuardReport> {
    let band = guard_band(s)?;
    let band_rms = |v: &[f64]| match &band {
        Some(f) => rms(&f.apply(v)) * UM_PER_MM,
        None => rms(v) * UM_PER_MM,
    };
    let (cur_c, cur_z) = (combined.trial.e_c(), combined.trial.e_z());
    let input = guard::GuardInput {
        ts: s.model.ts(),
        band: band.as_ref(),
        q: &s.model.weights.q,
        current: guard::TrialErrors {
            e_c: &cur_c,
            e_z: &cur_z,
        },
        repeats: combined.repeat_errors.iter().map(errors).collect(),
        // Without the previous trial's file, the sidecar's record of it stands in.
        previous: match (&compared.previous, &compared.prediction) {
            (Some((p, e, n)), _) => Some(guard::Reference {
                file: p,
                rms_e_z_um: band_rms(&e.1),
                rms_e_c_um: band_rms(&e.0),
                trials: *n,
                errors: Some(errors(e)),
            }),
            (None, Some(pr)) => Some(sidecar_reference(pr, false)),
            (None, None) => None,
        },
        prediction: compared
            .prediction
            .as_ref()
            .map(|pr| sidecar_reference(pr, true)),
        residual: compared.residual.as_ref().map(errors),
        history: &history.recent_guards,
    };
    let report = guard::evaluate(&s.guard, &input);
    verdict(s, report, band.as_ref(), alignments, first, warnings)
}

/// What the guard judges (step 4).
struct Judged<'a, 'h> {
    combined: &'a Combined,
    compared: &'a Compared<'h>,
    alignments: &'a [Alignment],
    first: &'a Path,
}

/// Steps 4 and 5, with the actuator figures of the trial played. The
/// update does not read the guard's verdict, so on a long trial it is
/// computed speculatively on a second thread while the guard judges
/// ([`crate::parallel::both`]; the guard's periodograms and filters and the
/// actuator's FFT cost about half as much as the update) and discarded
/// when the guard refuses. Either way the same calls on the same inputs:
/// the same feedforward, report and refusal, bit for bit; the guard's
/// refusal comes before any error of the update, as it would one after the
/// other. With `on_limit = "constrain"` the update includes the constrained
/// solve, so the guard judges first and a refusal is said without it.
fn guard_and_update(
    s: &Settings,
    history: &History,
    j: &Judged,
    solver: Result<Solver>,
    warnings: &mut Vec<String>,
) -> Result<(GuardReport, ActuatorFigures, Learned)> {
    let trial = &j.combined.trial;
    let judge = |warnings: &mut Vec<String>| {
        let guard = guard_trial(
            s,
            history,
            j.combined,
            j.compared,
            j.alignments,
            j.first,
            warnings,
        );
        (guard, ActuatorFigures::of_trial(trial, s.bandwidth_hz))
    };
    if s.limits.constrains() {
        // The constrained solve costs 10-20x the update (about 19 s at N =
        // 1e6): a refused trial must not wait for it, so the guard goes first.
        let (guard, played) = judge(warnings);
        let guard = guard?;
        return Ok((
            guard,
            played,
            update(s, history, trial, j.compared.same_task, solver?)?,
        ));
    }
    let (learned, (guard, played)) = crate::parallel::both(
        trial.len(),
        || update(s, history, trial, j.compared.same_task, solver?),
        || judge(warnings),
    );
    Ok((guard?, played, learned?))
}

/// A tripped guard refuses, unless overridden; said when it matters (a
/// refusal or an override), not every trial.
fn verdict(
    s: &Settings,
    report: GuardReport,
    band: Option<&ZeroPhaseLowPass>,
    alignments: &[Alignment],
    first: &Path,
    warnings: &mut Vec<String>,
) -> Result<GuardReport> {
    if !report.tripped() {
        return Ok(report);
    }
    if let Some(f) = band {
        warnings.push(format!(
            "with q_cutoff_hz the divergence guard compares the errors below {:.1} Hz, where the update acts",
            f.cutoff_hz()
        ));
    }
    if s.override_guard {
        warnings.push(
            "the divergence guard refused this trial; learning anyway (--override-guard, recorded in the sidecar)"
                .into(),
        );
        return Ok(report.overridden());
    }
    let e = at_line(
        guard::refusal(&report, first, &s.model.weights, &s.source),
        s,
    );
    // An uncorrected delay or offset also makes the error "grow": say so
    // before the weights are blamed.
    if !s.align && alignments.iter().any(|al| al.found_something()) {
        return Err(e.with_context(
            "a recording delay, encoder delay or encoder offset was detected and not corrected: \
             try --align first; change [learning] only if the guard still trips",
        ));
    }
    Err(e)
}

/// Step 5's result, in absolute coordinates.
struct Learned {
    step: Step,
    basis: Option<BasisReport>,
    /// With a basis: the feedforward before the limits.
    unlimited: Option<crate::io::Feedforward>,
    constrained: Option<ConstrainReport>,
    /// `r_d(0)`, mm.
    origin: f64,
}

/// Step 5: the update, in deviation from the starting state (the model's
/// zero state is the axis at rest at `r_d(0)`; the size weight `W_s` then
/// weighs the feedforward's deviation, not the machine's coordinates),
/// written back in absolute coordinates. `constrain` replaces the law's
/// step by the best one within the limits, in the update's coordinates
/// (`limits::constrained`).
fn update(
    s: &Settings,
    history: &History,
    trial: &Trial,
    same_task: bool,
    solver: Solver,
) -> Result<Learned> {
    let origin = crate::law::inverse::origin(&trial.r_d);
    // Prepared for the first trial's length; the combined trial has it
    // (repeats of one length are averaged, `--align` shifts in place).
    let solver = if solver.horizon() == trial.len() {
        solver
    } else {
        Solver::new(s.solver, &s.model.h, &s.model.weights, trial.len())?
    };
    let local = trial.shifted_view(-origin);
    // The adaptive gain (`law`) reads the previous trial.
    let prev_trial = same_task
        .then(|| history.previous_trials[0].1.shifted_view(-origin))
        .filter(|t| t.len() == trial.len());
    let (mut step, basis) = match &s.basis {
        Some(b) => {
            let (st, rep) = crate::law::basis::learn_step(
                b,
                &s.model,
                s.solver,
                &solver,
                &local,
                origin,
                s.plant.as_ref(),
                prev_trial.as_deref(),
            )?;
            (st, Some(rep))
        }
        None => {
            let st = learn_step_after(&s.model, s.solver, &solver, &local, prev_trial.as_deref())?;
            (st, None)
        }
    };
    // The basis's feedforward before the limits, to say in the sidecar
    // whether they changed it (then it is not `f_0 + Psi theta`).
    let unlimited = basis.is_some().then(|| step.ff.clone().shifted(origin));
    let constrained = constrain(s, history, &local, &mut step)?;
    drop(local);
    step.ff = step.ff.shifted(origin);
    Ok(Learned {
        step,
        basis,
        unlimited,
        constrained,
        origin,
    })
}

/// With `on_limit = "constrain"` and a limit set: the law's step replaced
/// by the best one within the limits, in the update's coordinates
/// (`limits::constrained`), and the prediction and cost of that step.
fn constrain(
    s: &Settings,
    history: &History,
    local: &Trial,
    step: &mut Step,
) -> Result<Option<ConstrainReport>> {
    if !s.limits.constrains() {
        return Ok(None);
    }
    let rep = crate::limits::constrained::apply(
        &s.model,
        s.tau_model.as_ref(),
        &s.limits,
        local,
        &mut step.ff,
        &s.source,
        // The played feedforward's own constrained solve starts this one.
        history.previous_constrained.as_ref(),
    )
    .map_err(|e| at_line(e, s))?;
    if !rep.unconstrained_feasible {
        step.report.predicted = limits::predicted_errors(&s.model, local, &step.ff);
        step.report.cost = rep.cost;
    }
    Ok(Some(rep))
}

/// Step 6: the limits on the written feedforward: checked after
/// `constrain`, enforced (`clip`) or refused otherwise.
fn limit(
    s: &Settings,
    mut step: Step,
    constrained: Option<ConstrainReport>,
    trial: &Trial,
) -> Result<(Step, LimitReport)> {
    let report = match constrained {
        Some(c) => LimitReport {
            on_limit: limits::OnLimit::Constrain,
            violations: s.limits.violations(&step.ff),
            clipped: false,
            position_loop_gain_per_s: s.limits.position_loop_gain_per_s,
            moved: None,
            constrained: Some(c),
        },
        None => s
            .limits
            .enforce(&mut step.ff, &s.source)
            .map_err(|e| at_line(e, s))?,
    };
    if report.clipped {
        step.report.predicted = limits::predicted_errors(&s.model, trial, &step.ff);
    }
    Ok((step, report))
}

/// The safety checks this step went through on the user's word.
fn overrides(s: &Settings, guard: &GuardReport) -> Vec<String> {
    let mut v = Vec::new();
    if guard.overridden {
        v.push("--override-guard: the divergence guard refused this trial".to_string());
    }
    if s.accepted_changed_model {
        v.push("--accept-changed-model: the model changed within the run".to_string());
    }
    v
}
