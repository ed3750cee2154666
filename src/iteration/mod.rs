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
mod iterate;
pub mod nonrepeating;
pub mod plausibility;
pub mod recorded;
pub mod recording_delay;

use std::path::{Path, PathBuf};

use serde::Serialize;

pub use iterate::iterate;

use crate::actuator::ActuatorReport;
use crate::error::{Error, Result};
use crate::io::files::Averaging;
use crate::io::naming::trial_index;
use crate::io::trace::{TraceMapping, TraceReport};
use crate::io::{Feedforward, Trial};
use crate::iteration::align::Alignment;
use crate::iteration::guard::{GuardConfig, GuardReport, PlayedSidecar};
use crate::law::model::LearningModel;
use crate::law::step::StepReport;
use crate::law::SolverKind;
use crate::limits::{LimitReport, Limits};
use crate::lti::StateSpace;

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
    /// That sidecar's constrained solve (`limits.constrained`), which
    /// warm-starts this one (`limits::constrain`).
    pub previous_constrained: Option<crate::limits::constrained::ConstrainReport>,
    /// The previous iteration's trial(s).
    pub previous_trials: Vec<(PathBuf, Trial)>,
    /// The guard reports of the trials before, newest first (their
    /// sidecars; [`guard::recent_reports`]).
    pub recent_guards: Vec<GuardReport>,
    /// What reading them found that does not stop the iteration.
    pub warnings: Vec<String>,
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
    let mut history = played_history(
        paths,
        GuardConfig::default().trend_trials,
        recorded[0].trial.len(),
    )?;
    for p in guard::previous_trials(&paths[0]) {
        let t = Trial::read(&p, Some(ts))?;
        history.previous_trials.push((p, t));
    }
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
    let mut history = played_history(paths, s.guard.trend_trials, recorded[0].trial.len())?;
    for p in guard::previous_trials(&paths[0]) {
        let r = read_one(&p, true)?;
        history.previous_trials.push((p, r.trial));
    }
    Ok((recorded, history, traces))
}

/// The history the played feedforward's sidecar `ff_NN.json` gives, read
/// once ([`guard::read_played_sidecar`]): the previous update's
/// prediction, its constrained solve and the guard reports before this
/// trial (`trend_trials` of them at least, [`guard::LEVEL_TRIALS`] for the
/// recent levels).
fn played_history(paths: &[PathBuf], trend_trials: usize, samples: usize) -> Result<History> {
    let mut history = History::default();
    let side = paths.first().and_then(|p| {
        let (nn, width) = trial_index(p)?;
        let side = p.with_file_name(format!("ff_{nn:0width$}.json"));
        side.is_file().then_some(side)
    });
    let played = side.map(|p| guard::read_played_sidecar(&p)).transpose()?;
    if let Some(PlayedSidecar {
        path,
        json,
        report: Some(rep),
    }) = &played
    {
        history.previous_update = Some((path.clone(), rep.clone()));
        history.previous_constrained = previous_constrained(path, json, &mut history.warnings);
    }
    history.recent_guards = guard::recent_reports(
        &paths[0],
        trend_trials.max(guard::LEVEL_TRIALS),
        samples,
        played.as_ref().map(|p| &p.json),
    );
    Ok(history)
}

/// The `limits.constrained` record of the played feedforward's sidecar,
/// which warm-starts this solve: `None` when it has none; one that does not
/// parse is named in a warning, and the solve then starts cold.
fn previous_constrained(
    side: &Path,
    json: &serde_json::Value,
    warnings: &mut Vec<String>,
) -> Option<crate::limits::constrained::ConstrainReport> {
    let record = json.get("limits")?.get("constrained")?;
    serde_json::from_value(record.clone())
        .map_err(|e| {
            warnings.push(format!(
                "{}: limits.constrained is not the record `milc learn` writes ({e}): a constrained update starts cold",
                side.display()
            ))
        })
        .ok()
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
