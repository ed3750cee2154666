//! One learning iteration as a use case: the recorded trial(s), the
//! feedforward they played, the run's history and the settings in; the
//! next feedforward and every finding out, or a typed refusal
//! ([`crate::Error`], exit status 2 for a refusal of the inputs).
//!
//! The steps, in order (Section 4.1, Step 2 of the paper, with the checks a
//! real machine needs):
//!
//! 1. each trial against the feedforward it played (`ff_NN.csv` beside it):
//!    the same `r_d`, and `r`, `u` as played ([`crate::io::Trial::check_played`]);
//! 2. delays and encoder offsets detected ([`align`]), and corrected when
//!    asked;
//! 3. repeated trials of one iteration averaged;
//! 4. the divergence guard: the measured error against the previous
//!    update's prediction and the previous trial ([`guard`]);
//! 5. the update, eq. (29) (MILC) or eq. (4) (DILC) ([`step`]);
//! 6. the feedforward limits ([`limits`]).
//!
//! Reading the files is [`read_inputs`]; [`iterate`] itself touches no file,
//! so that it can be called and tested without a process (a daemon on the
//! machine, a binding, `certify`).

pub mod align;
pub mod guard;
pub mod nonrepeating;
pub mod plausibility;
pub mod recorded;
pub mod recording_delay;

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::actuator::ActuatorReport;
use crate::error::{Error, Result};
use crate::io::files::{average_trials, first_mismatch, Averaging};
use crate::io::naming::trial_index;
use crate::io::trace::{TraceMapping, TraceReport};
use crate::io::{Feedforward, Trial};
use crate::iteration::align::Alignment;
use crate::iteration::guard::{GuardConfig, GuardReport};
use crate::law::model::LearningModel;
use crate::law::step::{learn_step_after, StepReport};
use crate::law::update::Solver;
use crate::law::SolverKind;
use crate::limits::{self, LimitReport, Limits};
use crate::lti::StateSpace;
use crate::metrics::{rms, UM_PER_MM};

/// What the iteration learns with.
#[derive(Debug, Clone)]
pub struct Settings {
    pub model: LearningModel,
    pub solver: SolverKind,
    pub limits: Limits,
    pub guard: GuardConfig,
    /// `H_M`, with which alignment tells a delay from a model error.
    pub predictor: Option<StateSpace>,
    /// Correct detected delays and offsets before learning.
    pub align: bool,
    /// Learn even when the divergence guard trips (`--override-guard`).
    pub override_guard: bool,
    /// The model changed within the run and the user accepted it
    /// (`--accept-changed-model`): recorded in the sidecar.
    pub accepted_changed_model: bool,
    /// The file the settings came from (config or model), named in refusals.
    pub source: PathBuf,
    /// Its text, when it is a config: refusals then point at the line of their key.
    pub source_text: Option<String>,
    /// [`crate::config::AxisConfig::digest`] of the config, recorded in the sidecar.
    pub config_digest: Option<String>,
    /// `[trace]`: the trials are the machine's trace exports, read through this mapping.
    pub trace: Option<TraceMapping>,
    /// The position loop's -3 dB bandwidth, Hz: the band edge of the
    /// actuator figures ([`crate::actuator`]); unknown from a model file.
    pub bandwidth_hz: Option<f64>,
    /// The force command's model from the feedforward channels
    /// ([`crate::limits::constrained::tau_model`]), for `limits.max_tau_cmd`;
    /// unknown from a model file.
    pub tau_model: Option<StateSpace>,
    /// The configuration learned with, recorded in the sidecar
    /// ([`crate::run::settings_record`]); none from a model file.
    pub settings: Option<serde_json::Value>,
    /// The keys that changed since `compared_with` (the run's previous record).
    pub changes: Vec<crate::run::SettingChange>,
    pub compared_with: Option<PathBuf>,
    /// `[learning.basis]`: learn parameters of functions of `r_d` (`law::basis`).
    pub basis: Option<crate::law::basis::Basis>,
    /// The config's two-mass plant, for the basis's physical check.
    pub plant: Option<crate::plant::TwoMassParams>,
}

/// A recorded trial and the feedforward it played (when that is known).
#[derive(Debug, Clone)]
pub struct Recorded {
    pub path: PathBuf,
    pub trial: Trial,
    pub played: Option<(PathBuf, Feedforward)>,
}

/// What the run holds from before this trial.
#[derive(Debug, Clone, Default)]
pub struct History {
    /// The sidecar of the played feedforward: the previous update's prediction.
    pub previous_update: Option<(PathBuf, StepReport)>,
    /// The previous iteration's trial(s).
    pub previous_trials: Vec<(PathBuf, Trial)>,
    /// The guard reports of the trials before, newest first (their
    /// sidecars; [`guard::recent_reports`]).
    pub recent_guards: Vec<GuardReport>,
}

/// How many sidecars back the guard reads: the trend window and the
/// recent levels.
fn recent_guards(first: &Path, s_trend: usize, samples: usize) -> Vec<GuardReport> {
    guard::recent_reports(first, s_trend.max(guard::LEVEL_TRIALS), samples)
}

/// The sidecar `ff_{NN+1}.json`: the step's report (read back by the next
/// run's guard), then what the checks before and after the update found.
#[derive(Debug, Clone, Serialize)]
pub struct Sidecar<'a> {
    #[serde(flatten)]
    pub report: &'a StepReport,
    /// Digest of the axis configuration learned with (see `milc init`'s
    /// run folder), when learned from a config.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub config_digest: Option<&'a str>,
    /// `r_d(0)`, mm: learned in deviation from the axis at rest there,
    /// written in absolute coordinates.
    pub origin_mm: f64,
    /// Per trial: the units-and-signs checks (slopes of the encoders on their references).
    pub plausibility: &'a [crate::iteration::plausibility::Plausibility],
    /// Per trial: detected delays and offsets, and whether they were corrected.
    pub alignment: &'a [Alignment],
    /// With several trials: their non-repetitive part.
    pub averaging: Option<&'a Averaging>,
    /// Per trial read through `[trace]`: decimation and how far the start moved.
    #[serde(skip_serializing_if = "<[_]>::is_empty")]
    pub trace: &'a [TraceReport],
    /// The divergence guard's comparisons.
    pub guard: &'a GuardReport,
    /// The feedforward limits' findings.
    pub limits: &'a LimitReport,
    /// The configuration learned with (issue 22): `milc report` shows
    /// where it changed within a run.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub settings: Option<&'a serde_json::Value>,
    /// The keys that changed since the run's previous record, and which record.
    #[serde(skip_serializing_if = "<[_]>::is_empty")]
    pub settings_changed: &'a [crate::run::SettingChange],
    #[serde(skip_serializing_if = "Option::is_none")]
    pub settings_compared_with: Option<String>,
    /// The safety checks learned through on the user's word:
    /// `--override-guard`, `--accept-changed-model`.
    #[serde(skip_serializing_if = "<[_]>::is_empty")]
    pub overrides: &'a [String],
    /// `tau` and `u` of the trial, `u` of the next feedforward: RMS, MAX,
    /// RMS above the bandwidth and above 200 Hz ([`crate::actuator`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub actuator: Option<&'a ActuatorReport>,
    /// `[learning.basis]`: `theta` by name with units, the basis/residual
    /// split and the physical check (`law::basis`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub basis: Option<&'a crate::law::basis::BasisReport>,
}

/// The outcome of an iteration.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// The next feedforward, as it is to be written.
    pub ff: Feedforward,
    pub report: StepReport,
    pub alignment: Vec<Alignment>,
    pub averaging: Option<Averaging>,
    pub guard: GuardReport,
    pub limits: LimitReport,
    pub config_digest: Option<String>,
    /// `r_d(0)`, mm: the update is computed in deviation from the axis at
    /// rest there, and written back in absolute coordinates.
    pub origin_mm: f64,
    /// Per trial: the units-and-signs checks.
    pub plausibility: Vec<crate::iteration::plausibility::Plausibility>,
    /// Findings that do not stop the iteration, one line each.
    pub warnings: Vec<String>,
    /// How each trial was read from a trace (empty for milc's own CSV).
    pub trace: Vec<TraceReport>,
    /// What the trial and the next feedforward ask of the actuator.
    pub actuator: Option<ActuatorReport>,
    /// The settings record and changes (see [`Sidecar`]).
    pub settings: Option<serde_json::Value>,
    pub settings_changed: Vec<crate::run::SettingChange>,
    pub settings_compared_with: Option<PathBuf>,
    /// The checks learned through on the user's word (see [`Sidecar`]).
    pub overrides: Vec<String>,
    /// `[learning.basis]`: the learned parameters and the split.
    pub basis: Option<crate::law::basis::BasisReport>,
}

/// The feedforward `ff_NN.csv` played in `trial_NN[x].csv`, if it is beside it.
pub fn played_ff_path(trial: &Path) -> Option<PathBuf> {
    let (nn, width) = trial_index(trial)?;
    let p = trial.with_file_name(format!("ff_{nn:0width$}.csv"));
    p.is_file().then_some(p)
}

/// Read the trials, the feedforwards they played and the run's history
/// (the played feedforward's sidecar, the previous iteration's trials).
///
/// Each trial and its feedforward are read side by side (two cores; a
/// million-sample trial is ~90 MB of text, its ff ~60 MB).
pub fn read_inputs(paths: &[PathBuf], ts: f64) -> Result<(Vec<Recorded>, History)> {
    for (i, p) in paths.iter().enumerate() {
        if paths[..i]
            .iter()
            .any(|q| crate::io::naming::same_file(p, q))
        {
            return Err(Error::Usage(format!(
                "{}: given twice; each repeated trial counts once in the average",
                p.display()
            )));
        }
    }
    let mut recorded = Vec::with_capacity(paths.len());
    for p in paths {
        let ffp = played_ff_path(p);
        let (t, ff) = std::thread::scope(|sc| {
            let ffh = ffp
                .as_ref()
                .map(|fp| sc.spawn(move || Feedforward::read(fp, Some(ts))));
            let t = Trial::read(p, Some(ts));
            let ff = ffh.map(|h| h.join().expect("feedforward reader panicked"));
            (t, ff)
        });
        let trial = t?;
        let played = match (ffp, ff.transpose()?) {
            (Some(fp), Some(ff)) => Some((fp, ff)),
            _ => None,
        };
        recorded.push(Recorded {
            path: p.clone(),
            trial,
            played,
        });
    }
    let mut history = History::default();
    if let Some((nn, width)) = paths.first().and_then(|p| trial_index(p)) {
        let side = paths[0].with_file_name(format!("ff_{nn:0width$}.json"));
        if side.is_file() {
            // `milc init`'s sidecar of ff_00 holds no prediction.
            if let Some(rep) = guard::read_sidecar_prediction(&side)? {
                history.previous_update = Some((side, rep));
            }
        }
    }
    for p in guard::previous_trials(&paths[0]) {
        let t = Trial::read(&p, Some(ts))?;
        history.previous_trials.push((p, t));
    }
    history.recent_guards = recent_guards(
        &paths[0],
        GuardConfig::default().trend_trials,
        recorded[0].trial.len(),
    );
    Ok((recorded, history))
}

impl Outcome {
    /// The outcome with how its trials were read from traces (for the sidecar).
    pub fn with_trace(mut self, trace: Vec<TraceReport>) -> Self {
        self.trace = trace;
        self
    }
}

/// [`read_inputs`] with the settings' `[trace]` mapping: each trial is read
/// through it (cut by its played feedforward, matched against the model's
/// motor position when `s.predictor` is known), and how is returned for the
/// sidecar. A trial whose `r_d`, `r`, `u` match the played feedforward
/// within the resolution it recorded them to (a trace in counts, a file
/// rounded to 0.1 um) takes the played values, which are exact; a rounded
/// one that does not is refused here, a full-precision one is left for
/// [`iterate`]'s check (after alignment).
pub fn read_inputs_for(
    paths: &[PathBuf],
    s: &Settings,
) -> Result<(Vec<Recorded>, History, Vec<TraceReport>)> {
    let ts = s.model.ts();
    let mut recorded = Vec::with_capacity(paths.len());
    let mut traces = Vec::new();
    let mut read_one = |p: &Path, previous: bool| -> Result<Recorded> {
        let ffp = played_ff_path(p);
        let mut rep = None;
        let (mut trial, res, ff) = match &s.trace {
            None if previous => (Trial::read(p, Some(ts))?, Default::default(), None),
            None => {
                // Side by side (two cores; a million-sample trial is ~90 MB of text, its ff ~60 MB).
                let (t, ff) = std::thread::scope(|sc| {
                    let ffh = ffp
                        .as_ref()
                        .map(|fp| sc.spawn(move || Feedforward::read(fp, Some(ts))));
                    let t = Trial::read_with_resolution(p, Some(ts));
                    (
                        t,
                        ffh.map(|h| h.join().expect("feedforward reader panicked")),
                    )
                });
                let (t, res) = t?;
                (t, res, ff.transpose()?)
            }
            Some(m) => {
                // A trace is cut by the feedforward it played.
                let tt = crate::iteration::recorded::read_traced(p, m, s.predictor.as_ref(), ts)?;
                rep = Some(tt.report);
                (tt.trial, tt.resolution, tt.played.map(|(_, f)| f))
            }
        };
        if let (Some(fp), Some(f)) = (&ffp, &ff) {
            crate::iteration::recorded::adopt_played(&mut trial, p, (fp, f), &res, rep.as_ref())?;
        }
        if !previous {
            traces.extend(rep);
        }
        Ok(Recorded {
            path: p.to_path_buf(),
            trial,
            played: ffp.zip(ff),
        })
    };
    for p in paths {
        recorded.push(read_one(p, false)?);
    }
    let mut history = History {
        previous_update: previous_update(paths)?,
        ..History::default()
    };
    for p in guard::previous_trials(&paths[0]) {
        let r = read_one(&p, true)?;
        history.previous_trials.push((p, r.trial));
    }
    history.recent_guards = recent_guards(&paths[0], s.guard.trend_trials, recorded[0].trial.len());
    Ok((recorded, history, traces))
}

/// The played feedforward's sidecar: the previous update's prediction.
fn previous_update(paths: &[PathBuf]) -> Result<Option<(PathBuf, StepReport)>> {
    if let Some((nn, width)) = paths.first().and_then(|p| trial_index(p)) {
        let side = paths[0].with_file_name(format!("ff_{nn:0width$}.json"));
        if side.is_file() {
            // `milc init`'s sidecar of ff_00 holds no prediction.
            if let Some(rep) = guard::read_sidecar_prediction(&side)? {
                return Ok(Some((side, rep)));
            }
        }
    }
    Ok(None)
}

/// A configuration error at the line of its key, when the config's text is at hand.
fn at_line(e: Error, s: &Settings) -> Error {
    match &s.source_text {
        Some(text) => crate::io::config::with_line(e, text),
        None => e,
    }
}

/// Trials averaged together must be repeats of one iteration, each once.
fn check_names(trials: &[Recorded]) -> Result<()> {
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
    Ok(())
}

/// One iteration: see the module doc. `iteration` is the index of the
/// feedforward to be written (`NN+1`), when known.
pub fn iterate(
    s: &Settings,
    trials: Vec<Recorded>,
    history: &History,
    iteration: Option<u32>,
) -> Result<Outcome> {
    if trials.is_empty() {
        return Err(Error::Usage("no trial to learn from".into()));
    }
    check_names(&trials)?;
    let names: Vec<String> = trials
        .iter()
        .map(|r| r.path.display().to_string())
        .collect();
    let first = trials[0].path.clone();
    let mut warnings = Vec::new();

    // 1-2. What was played, and alignment.
    let mut aligned = Vec::with_capacity(trials.len());
    let mut alignments: Vec<Alignment> = Vec::new();
    let mut plausibility = Vec::new();
    for r in trials {
        let ff = r.played.as_ref().map(|(_, f)| f);
        let (mut al, shifted) = align::analyse_corrected(&r.trial, ff, s.predictor.as_ref());
        let t = if s.align {
            al.check_causal(&r.path)?;
            al.applied = true;
            shifted.unwrap_or(r.trial)
        } else {
            r.trial
        };
        if r.played.is_none() {
            warnings.push(format!(
                "{}: check skipped: no ff_NN.csv of the same index beside it, so whether it played that feedforward is not checked{}",
                r.path.display(),
                if trial_index(&r.path).is_none() { " (the name is not trial_NN.csv)" } else { "" }
            ));
        }
        if let Some((fp, ff)) = &r.played {
            t.check_played(&r.path, ff, fp).map_err(|e| {
                // One cause, one fix: a shift that explains it all is said as such.
                match al.recording_delay_samples.filter(|_| !s.align) {
                    Some(d) if crate::iteration::recording_delay::delay_explains(&t, ff, d) => {
                        crate::iteration::recording_delay::refusal(&r.path, fp, &t, ff, d)
                    }
                    _ => e,
                }
            })?;
        }
        // An encoder offset is refused, not warned about: learned, it
        // goes straight into the feedforward (issue 22).
        if !s.align {
            al.check_offsets(&r.path, s.trace.as_ref())?;
        }
        // Units and signs before anything is learned from them.
        let pl = crate::iteration::plausibility::check(&t, &r.path)?;
        if let Some(why) = &pl.skipped {
            warnings.push(format!(
                "{}: plausibility check skipped: {why}",
                r.path.display()
            ));
        }
        plausibility.push(pl);
        if al.found_something() && !s.align {
            warnings.push(format!(
                "{}: {}; pass --align to correct before learning",
                r.path.display(),
                al.describe()
            ));
        }
        alignments.push(al);
        aligned.push((r.path, t));
    }

    // 3. Repeated trials (each repeat's errors kept for the guard's
    // non-repeating level).
    let repeat_errors: Vec<(Vec<f64>, Vec<f64>)> = if aligned.len() > 1 {
        aligned.iter().map(|(_, t)| (t.e_c(), t.e_z())).collect()
    } else {
        vec![]
    };
    let (trial, averaging) = if aligned.len() > 1 {
        let (t, av) = average_trials(&aligned)?;
        warnings.extend(av.spread_warning());
        (t, Some(av))
    } else {
        (aligned.pop().map(|x| x.1).expect("one trial"), None)
    };

    // 4. The divergence guard.
    let digest = s.model.digest();
    let prediction = history.previous_update.as_ref().and_then(|(p, rep)| {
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
        let (t, _) = average_trials(prev)?;
        Some((prev[0].0.clone(), t, prev.len()))
    } else {
        Some((prev[0].0.clone(), prev[0].1.clone(), 1))
    };
    let previous: Option<(PathBuf, (Vec<f64>, Vec<f64>), usize)> = previous_trial
        .as_ref()
        .map(|(p, t, n)| (p.clone(), (t.e_c(), t.e_z()), *n));
    // The residual: this trial less the model's prediction of it from the
    // previous trial and the feedforwards as played (`guard::GuardInput::residual`).
    let residual: Option<(Vec<f64>, Vec<f64>)> = previous_trial.as_ref().map(|(_, t, _)| {
        let (pc, pz) = limits::predicted_error_signals(&s.model, t, &trial.u, &trial.r);
        let d =
            |a: Vec<f64>, b: &[f64]| -> Vec<f64> { a.iter().zip(b).map(|(x, y)| x - y).collect() };
        (d(trial.e_c(), &pc), d(trial.e_z(), &pz))
    });
    if prediction.is_none()
        && previous.is_none()
        && trial_index(&first).is_some_and(|(nn, _)| nn > 0)
    {
        warnings.push(format!(
            "{}: check skipped: the divergence guard has neither the played feedforward's sidecar nor the previous trial to compare with",
            first.display()
        ));
    } else if trial_index(&first).is_none() {
        warnings.push(format!(
            "{}: check skipped: the divergence guard needs a trial_NN.csv name to find the previous trial and sidecar",
            first.display()
        ));
    }
    let (cur_c, cur_z) = (trial.e_c(), trial.e_z());
    // With a Q filter the guard judges the band the update acts in: the
    // errors low-passed at twice the lowest cutoff (beyond it |Q| < 0.4 %:
    // the update cannot make the error grow there by more than that per
    // trial). See `guard::GuardInput::band`.
    let guard_band = match &s.model.q {
        Some(q) => {
            let fc = q.cutoffs_hz().into_iter().fold(f64::INFINITY, f64::min);
            let nyquist = 0.5 / s.model.ts();
            (2.0 * fc < 0.9 * nyquist)
                .then(|| crate::lti::filter::ZeroPhaseLowPass::new(2.0 * fc, s.model.ts()))
                .transpose()?
        }
        None => None,
    };
    let band_rms = |v: &[f64]| match &guard_band {
        Some(f) => rms(&f.apply(v)) * UM_PER_MM,
        None => rms(v) * UM_PER_MM,
    };
    fn errors((c, z): &(Vec<f64>, Vec<f64>)) -> guard::TrialErrors<'_> {
        guard::TrialErrors { e_c: c, e_z: z }
    }
    let guard_input = guard::GuardInput {
        ts: s.model.ts(),
        band: guard_band.as_ref(),
        q: &s.model.weights.q,
        current: guard::TrialErrors {
            e_c: &cur_c,
            e_z: &cur_z,
        },
        repeats: repeat_errors.iter().map(errors).collect(),
        previous: match (&previous, &prediction) {
            (Some((p, e, n)), _) => Some(guard::Reference {
                file: p,
                rms_e_z_um: band_rms(&e.1),
                rms_e_c_um: band_rms(&e.0),
                trials: *n,
                errors: Some(errors(e)),
            }),
            // Without the previous trial's file, the sidecar's record of it stands in.
            (None, Some((p, rep))) => Some(guard::Reference {
                file: p,
                rms_e_z_um: rep.measured.rms_e_z_um,
                rms_e_c_um: rep.measured.rms_e_c_um,
                trials: rep.trials.len().max(1),
                errors: None,
            }),
            (None, None) => None,
        },
        prediction: prediction.as_ref().map(|(p, rep)| guard::Reference {
            file: p,
            rms_e_z_um: rep.predicted.rms_e_z_um,
            rms_e_c_um: rep.predicted.rms_e_c_um,
            trials: rep.trials.len().max(1),
            errors: None,
        }),
        residual: residual.as_ref().map(errors),
        history: &history.recent_guards,
    };
    let mut guard_report = guard::evaluate(&s.guard, &guard_input);
    // Said when it matters (a refusal or an override), not every trial.
    if let Some(f) = guard_band.as_ref().filter(|_| guard_report.tripped()) {
        warnings.push(format!(
            "with q_cutoff_hz the divergence guard compares the errors below {:.1} Hz, where the update acts",
            f.cutoff_hz()
        ));
    }
    if guard_report.tripped() {
        if s.override_guard {
            guard_report = guard_report.overridden();
            warnings.push(
                "the divergence guard refused this trial; learning anyway (--override-guard, recorded in the sidecar)"
                    .into(),
            );
        } else {
            let e = at_line(
                guard::refusal(&guard_report, &first, &s.model.weights, &s.source),
                s,
            );
            // An uncorrected delay or offset also makes the error "grow":
            // say so before the weights are blamed.
            if !s.align && alignments.iter().any(|al| al.found_something()) {
                return Err(e.with_context(
                    "a recording delay, encoder delay or encoder offset was detected and not corrected: \
                     try --align first; change [learning] only if the guard still trips",
                ));
            }
            return Err(e);
        }
    }

    // 5-6. The update, in deviation from the starting state (the model's
    // zero state is the axis at rest at r_d(0); the size weight W_s then
    // weighs the feedforward's deviation, not the machine's coordinates),
    // written back in absolute coordinates; then the limits.
    let origin = crate::law::inverse::origin(&trial.r_d);
    let solver = Solver::new(s.solver, &s.model.h, &s.model.weights, trial.len())?;
    // The adaptive gain (`law`) reads the previous trial.
    let prev_trial = same_task
        .then(|| history.previous_trials[0].1.clone().shifted(-origin))
        .filter(|t| t.len() == trial.len());
    let local = trial.clone().shifted(-origin);
    let (mut step, basis_report) = match &s.basis {
        Some(b) => {
            let (st, rep) = crate::law::basis::learn_step(
                b,
                &s.model,
                s.solver,
                &solver,
                &local,
                origin,
                s.plant.as_ref(),
            )?;
            (st, Some(rep))
        }
        None => (
            learn_step_after(&s.model, s.solver, &solver, &local, prev_trial.as_ref())?,
            None,
        ),
    };
    // `constrain` replaces the law's step by the best one within the
    // limits, in the update's coordinates (`limits::constrained`).
    let constrained = if s.limits.on_limit == limits::OnLimit::Constrain && !s.limits.is_empty() {
        let rep = crate::limits::constrained::apply(
            &s.model,
            s.tau_model.as_ref(),
            &s.limits,
            &local,
            &mut step.ff,
            &s.source,
        )
        .map_err(|e| at_line(e, s))?;
        if !rep.unconstrained_feasible {
            step.report.predicted = limits::predicted_errors(&s.model, &local, &step.ff);
            step.report.cost = rep.cost;
        }
        Some(rep)
    } else {
        None
    };
    drop(local);
    step.ff = step.ff.shifted(origin);
    step.report.iteration = iteration;
    step.report.trials = names;
    let limit_report = match constrained {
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
    if limit_report.clipped {
        step.report.predicted = limits::predicted_errors(&s.model, &trial, &step.ff);
    }
    let actuator = Some(ActuatorReport::new(&trial, &step.ff.u, s.bandwidth_hz));
    let overrides = overrides(s, &guard_report);
    Ok(Outcome {
        ff: step.ff,
        report: step.report,
        alignment: alignments,
        averaging,
        guard: guard_report,
        limits: limit_report,
        config_digest: s.config_digest.clone(),
        origin_mm: origin,
        plausibility,
        warnings,
        trace: Vec::new(),
        actuator,
        settings: s.settings.clone(),
        settings_changed: s.changes.clone(),
        settings_compared_with: s.compared_with.clone(),
        overrides,
        basis: basis_report,
    })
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

impl Outcome {
    /// The sidecar's JSON text (pretty, with a final newline).
    pub fn sidecar_json(&self) -> Vec<u8> {
        let sidecar = Sidecar {
            report: &self.report,
            config_digest: self.config_digest.as_deref(),
            origin_mm: self.origin_mm,
            plausibility: &self.plausibility,
            alignment: &self.alignment,
            trace: &self.trace,
            averaging: self.averaging.as_ref(),
            guard: &self.guard,
            limits: &self.limits,
            actuator: self.actuator.as_ref(),
            settings: self.settings.as_ref(),
            settings_changed: &self.settings_changed,
            settings_compared_with: self
                .settings_compared_with
                .as_ref()
                .map(|p| p.display().to_string()),
            overrides: &self.overrides,
            basis: self.basis.as_ref(),
        };
        let mut v = serde_json::to_vec_pretty(&sidecar).expect("the sidecar serialises");
        v.push(b'\n');
        v
    }

    /// The text summary `milc learn` prints before it commits `out` and
    /// `side` (so it does not say "wrote": the `milc: wrote` lines on stderr
    /// follow the commit, issue 23).
    pub fn summary_text(&self, out: &Path, side: &Path) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let r = &self.report;
        let _ = writeln!(
            s,
            "{} ({:?}, {:?}, N = {}) -> {} and {}",
            r.trials.join(" + "),
            r.method,
            r.solver,
            r.samples,
            out.display(),
            side.display()
        );
        if let Some(av) = &self.averaging {
            let _ = writeln!(
                s,
                "averaged {} trials: non-repetitive RMS e_z {:.4} um, e_c {:.4} um (about {:.4} um left in the average)",
                av.trials.len(),
                av.nonrepetitive_rms_e_z_um,
                av.nonrepetitive_rms_e_c_um,
                av.averaged_rms_e_z_um
            );
        }
        for (p, al) in r.trials.iter().zip(&self.alignment) {
            if al.found_something() || al.applied {
                let _ = writeln!(
                    s,
                    "alignment of {p}: {}{}",
                    al.describe(),
                    if al.applied { " (corrected)" } else { "" }
                );
            }
        }
        for t in &self.trace {
            let _ = writeln!(
                s,
                "trace {}: {} Hz, every {} sample(s) kept; start moved by {} trace samples ({:.6} s, {}), {} cut after the motion",
                t.file,
                t.trace_rate_hz,
                t.decimation,
                t.start_shift_samples,
                t.start_shift_s,
                match &t.matched_on {
                    Some(on) => format!("matching {on}"),
                    None => "by the time column".to_string(),
                },
                t.cut_after_samples
            );
        }
        for line in self.guard.lines() {
            let _ = writeln!(s, "{line}");
        }
        if self.limits.clipped {
            for v in &self.limits.violations {
                let _ = writeln!(
                    s,
                    "clipped {} sample(s) to {} = {} (indices {}..={}, worst {:.6e} at index {}, t = {:.6} s)",
                    v.samples, v.key, v.limit, v.first_index, v.last_index, v.worst_value, v.worst_index, v.worst_time_s
                );
            }
            if let Some(m) = &self.limits.moved {
                let _ = writeln!(s, "{}", m.describe());
            }
        }
        if let Some(c) = &self.limits.constrained {
            let _ = writeln!(s, "{}", c.describe());
        }
        let (m, p) = (&r.measured, &r.predicted);
        let _ = writeln!(
            s,
            "                 RMS e_z    MAX e_z    RMS e_c    MAX e_c   (um)"
        );
        let _ = writeln!(
            s,
            "this trial   {:>10.4} {:>10.4} {:>10.4} {:>10.4}",
            m.rms_e_z_um, m.max_e_z_um, m.rms_e_c_um, m.max_e_c_um
        );
        // Not a forecast of the next measurement: what the model predicts
        // for a noise-free machine that is the model (the update's floor);
        // on early trials the measured error is far above it. Small figures
        // in e-notation, so that a floor of 1e-4 um does not print "0.0000".
        let f = |v: f64| guard::short(v);
        let _ = writeln!(
            s,
            "model floor  {:>10} {:>10} {:>10} {:>10}",
            f(p.rms_e_z_um),
            f(p.max_e_z_um),
            f(p.rms_e_c_um),
            f(p.max_e_c_um)
        );
        let _ = writeln!(
            s,
            "model floor: the next trial's error if the machine were the model and had no noise (not a forecast)"
        );
        s.extend(self.actuator.as_ref().map(ActuatorReport::text));
        for line in self.basis.iter().flat_map(|b| b.lines()) {
            let _ = writeln!(s, "{line}");
        }
        s
    }
}

impl Settings {
    /// The settings from a model written by `milc build-model`: it has no
    /// `[limits]` or `[guard]` (no limits are checked, the guard uses its
    /// defaults); a MILC model is its own alignment predictor.
    pub fn from_model(
        model: LearningModel,
        solver: SolverKind,
        path: &Path,
        align: bool,
        override_guard: bool,
    ) -> Self {
        let predictor = (model.method == crate::law::Method::Milc).then(|| model.h.clone());
        Settings {
            model,
            solver,
            limits: Limits::default(),
            guard: GuardConfig::default(),
            predictor,
            align,
            override_guard,
            accepted_changed_model: false,
            source: path.to_path_buf(),
            source_text: None,
            config_digest: None,
            trace: None,
            bandwidth_hz: None,
            tau_model: None,
            settings: None,
            changes: Vec::new(),
            compared_with: None,
            basis: None,
            plant: None,
        }
    }
}
