//! The divergence guard (`[guard]` in the axis configuration).
//!
//! Norm-optimal ILC converges monotonically *for the model* (Theorem 2);
//! on the machine it converges only as far as the model is right. Where
//! the model's phase is wrong by more than 90 degrees (an unmodelled mode,
//! a delay) no weight makes the update contract, and every trial played on
//! the machine is worse than the last. Before each update `learn` therefore
//! compares this trial's measured RMS errors (`e_z`, and for MILC `e_c`)
//! with
//!
//! - the prediction the previous update made for it (the sidecar
//!   `ff_NN.json` beside `trial_NN.csv`, [`super::step::StepReport`]), and
//! - the measured RMS of the previous trial (`trial_{NN-1}.csv`; when that
//!   file is gone, the previous sidecar's `measured` figure).
//!
//! **Noise is not divergence.** Each comparison allows for what does not
//! repeat from trial to trial, estimated from the run's own data
//! ([`super::nonrepeating`]): write the measured error of trial `j` as its
//! repeating part plus non-repeating noise `n_j` (standard deviation
//! `sigma` per sample, independent between trials). For the exact model the
//! update's prediction of trial `j` is `e_{j-1} - H Delta_{j-1}` (eq. 9),
//! and the trial measures `e_{j-1} - H Delta_{j-1} + n_j - n_{j-1}`: the two
//! differ by both trials' noise, `sigma^2 (1/n_a + 1/n_b)` in mean square
//! (`n_a`, `n_b` trials averaged in each). The update also learned trial
//! `j-1`'s noise and the machine plays it back (its "echo", `-H L
//! n_{j-1}`): for the norm-optimal gain `L = (H'QH + R + S)^{-1} H'Q` the map
//! `H L` has Q-weighted norm <= 1 (its singular values are `s^2 / (s^2 +
//! r)`), so the echo in channel `c` has an RMS of at most `echo_c =
//! sqrt(sum_i q_i sigma_i^2 / q_c)` (MILC: table noise learned shows up in
//! `e_c` too). Two trials' echoes differ, and the machine plays an echo back
//! other than the model predicts (the echo is rich in high frequencies where
//! the model is least right): the guard allows `2 echo_c^2` for that. The
//! noise being independent of the repeating error, mean squares add: the
//! guard refuses only when the measured RMS exceeds `factor x sqrt(ref^2 +
//! allowance^2)`, `allowance^2 = sigma^2 (1/n_a + 1/n_b) + 2 echo_c^2`, with
//! `factor` (default 1.2) the model error it tolerates beyond that. On an
//! axis with 0.6 um of table-encoder noise the loop settles at RMS e_z
//! ~ 0.70 um while the model predicts 0.49 um: the allowance (~1.2 um) says
//! the miss is noise. On a clean axis (sigma ~ 0.07 um) a growth from 0.39
//! to 2.7 um is far beyond it.
//!
//! As before, missing the prediction trips only when the error also grew
//! over the previous trial (by more than that allowance: at convergence the
//! error wanders up and down by as much): the model's prediction is optimistic on any
//! real machine (friction, lead error), and a first learned trial measuring
//! 20x its prediction while improving 200x is healthy.
//!
//! **When it trips it says where** ([`super::nonrepeating::locate_growth`]):
//! the band of the spectrum of the error's increase and the time span where
//! it grew, and the remedy that fits: a growth within one octave is a band
//! where the model is wrong (a mode it lacks, a delay): no weight helps
//! there, a Q filter below the band does (`[learning] q_cutoff_hz`, Bristow,
//! Tharayil & Alleyne 2006, Sect. on Q-filters), and `milc certify` on a
//! measured FRF tells the cutoff. Only a broadband, slow growth (< 2x per
//! trial) is what raising `ws` (and `wr`) cures.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::model::Weights;
use super::nonrepeating;
use super::step::StepReport;
use crate::error::{Error, Result};

/// `[guard]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GuardConfig {
    /// Largest allowed growth of an RMS error over the prediction and over
    /// the previous trial, each plus what noise can explain: the model
    /// error the guard tolerates.
    #[serde(default = "default_factor")]
    pub factor: f64,
    /// The least non-repeating level (standard deviation per sample, um)
    /// assumed when the data show less (e.g. a known encoder noise);
    /// default 0: the level comes from the data alone.
    #[serde(default = "default_floor_um")]
    pub floor_um: f64,
}

fn default_factor() -> f64 {
    1.2
}

fn default_floor_um() -> f64 {
    0.0
}

impl Default for GuardConfig {
    fn default() -> Self {
        GuardConfig {
            factor: default_factor(),
            floor_um: default_floor_um(),
        }
    }
}

impl GuardConfig {
    /// Parse and check the `[guard]` table; `path` is only used in messages.
    pub fn from_table(table: Option<&toml::Table>, path: &Path) -> Result<Self> {
        let Some(t) = table else {
            return Ok(GuardConfig::default());
        };
        let g: GuardConfig = toml::Value::Table(t.clone())
            .try_into()
            .map_err(|e: toml::de::Error| {
                Error::config(
                    path,
                    "guard",
                    format!(
                        "{}; the keys are factor (> 1, default 1.2) and floor_um (>= 0 um, default 0: from the data)",
                        e.message().trim()
                    ),
                )
            })?;
        if !(g.factor.is_finite() && g.factor >= 1.0) {
            return Err(Error::config(
                path,
                "guard.factor",
                format!(
                    "must be a finite number >= 1 (1.2 is the default), found {}",
                    g.factor
                ),
            ));
        }
        if !(g.floor_um.is_finite() && g.floor_um >= 0.0) {
            return Err(Error::config(
                path,
                "guard.floor_um",
                format!("must be a finite number >= 0, found {}", g.floor_um),
            ));
        }
        Ok(g)
    }
}

/// The errors of one trial, mm, as the guard reads them.
#[derive(Debug, Clone, Copy)]
pub struct TrialErrors<'a> {
    /// `e_c = r - y_m` (the feedback error).
    pub e_c: &'a [f64],
    /// `e_z = r_d - y_t` (the table's error).
    pub e_z: &'a [f64],
}

/// A figure the guard compares this trial with.
#[derive(Debug, Clone, Copy)]
pub struct Reference<'a> {
    /// The file it came from (a trial or a sidecar).
    pub file: &'a Path,
    /// RMS e_z, um.
    pub rms_e_z_um: f64,
    /// RMS e_c, um.
    pub rms_e_c_um: f64,
    /// How many repeated trials were averaged in it (1 for one trial).
    pub trials: usize,
    /// The previous trial's errors themselves, when its file is at hand
    /// (for the non-repeating level and to locate a growth).
    pub errors: Option<TrialErrors<'a>>,
}

/// What the guard looks at.
#[derive(Debug, Clone)]
pub struct GuardInput<'a> {
    /// Sample period, s.
    pub ts: f64,
    /// The error weights `W_q` per output channel (MILC `[e_c, e_z]`, DILC
    /// `[e_z]`): MILC's `e_c` is guarded too, and the echo allowance
    /// weighs the channels as the update does.
    pub q: &'a [f64],
    /// This trial's errors (the average when several were repeated).
    pub current: TrialErrors<'a>,
    /// The repeated trials of this iteration, when more than one was averaged.
    pub repeats: Vec<TrialErrors<'a>>,
    /// The previous trial.
    pub previous: Option<Reference<'a>>,
    /// The previous update's prediction of this trial (`trials` = how many
    /// trials that update averaged).
    pub prediction: Option<Reference<'a>>,
    /// With a Q filter: the band the update acts in. The measured RMS
    /// figures are then taken of the errors low-passed to it (above it the
    /// update leaves the feedforward as it is, so what the error does there
    /// is the machine's own variation, not the learning diverging); the
    /// non-repeating level is still estimated from the whole band. The
    /// previous trial's figures must then be given band-limited too.
    pub band: Option<&'a crate::lti::filter::ZeroPhaseLowPass>,
}

/// Where the non-repeating level came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LevelSource {
    /// The spread of repeated trials of this iteration.
    RepeatedTrials,
    /// The high-frequency floor of the difference of this and the previous trial.
    ConsecutiveTrials,
    /// The high-frequency floor of this trial alone (an upper bound).
    HighFrequencyFloor,
    /// `[guard] floor_um`, larger than any estimate.
    Configured,
    /// Too short a trial to estimate anything.
    None,
}

/// The non-repeating level of one error signal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NonRepeating {
    /// `e_z` or `e_c`.
    pub signal: String,
    /// Standard deviation per sample of one trial's non-repeating part, um.
    pub sigma_um: f64,
    pub source: LevelSource,
}

/// One comparison the guard made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GuardCheck {
    /// `e_z` or `e_c`.
    pub signal: String,
    /// `prediction` (from the previous sidecar) or `previous_trial`.
    pub against: String,
    /// The file the reference figure came from.
    pub file: String,
    /// The reference RMS, um.
    pub reference_rms_um: f64,
    /// What noise can add to it (see the module doc), um.
    pub allowance_um: f64,
    /// `factor x sqrt(reference^2 + allowance^2)`, um.
    pub limit_um: f64,
    /// This trial's RMS, um.
    pub measured_rms_um: f64,
    /// `measured / reference`.
    pub ratio: f64,
    /// True when this comparison trips the guard.
    pub tripped: bool,
}

/// The remedy that fits where the error grew.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Remedy {
    /// Growth within one octave: the model is wrong there; filter the
    /// update below it (`[learning] q_cutoff_hz`) or run `milc certify`.
    QFilter { below_hz: f64 },
    /// Broadband and slow (< 2x per trial): a smaller learning gain, or `milc tune`.
    RaiseWeights,
    /// Broadband and fast: the model is far off (gain, units, sign);
    /// re-identify it, weights only slow the damage.
    CheckModel,
    /// No previous trial at hand to compare spectra: not located.
    NotLocated,
}

/// The verdict in words.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    #[default]
    Ok,
    Refused,
    /// Tripped, and `--override-guard` learned anyway.
    Overridden,
}

/// What the guard found.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct GuardReport {
    pub verdict: Verdict,
    pub factor: f64,
    pub floor_um: f64,
    /// Per guarded signal.
    pub nonrepeating: Vec<NonRepeating>,
    pub checks: Vec<GuardCheck>,
    /// Where the error grew, when the guard tripped and the previous trial was at hand.
    pub growth: Option<super::nonrepeating::GrowthLocation>,
    /// Which signal `growth` is of.
    pub growth_signal: Option<String>,
    pub remedy: Option<Remedy>,
    /// True when a check tripped but `--override-guard` overrode it.
    pub overridden: bool,
}

impl GuardReport {
    pub fn tripped(&self) -> bool {
        self.checks.iter().any(|c| c.tripped)
    }

    /// `--override-guard`: learn anyway, and say so in the sidecar.
    pub fn overridden(mut self) -> Self {
        if self.tripped() {
            self.overridden = true;
            self.verdict = Verdict::Overridden;
        }
        self
    }

    /// One line per check, "ok" or "refused" in words.
    pub fn lines(&self) -> Vec<String> {
        self.checks
            .iter()
            .map(|c| {
                let within = c.measured_rms_um <= c.limit_um;
                let word = if c.tripped { "refused" } else { "ok" };
                let why = if c.tripped {
                    format!("over the limit {}", short(c.limit_um))
                } else if within {
                    format!("within the limit {}", short(c.limit_um))
                } else {
                    format!(
                        "over the limit {}, but it fell since the previous trial",
                        short(c.limit_um)
                    )
                };
                format!(
                    "guard {word}: RMS {} {} um vs {} {} um with {} um for noise ({}): {why} = {} x sqrt({}^2 + {}^2) um",
                    c.signal,
                    short(c.measured_rms_um),
                    c.against.replace('_', " "),
                    short(c.reference_rms_um),
                    short(c.allowance_um),
                    c.file,
                    self.factor,
                    short(c.reference_rms_um),
                    short(c.allowance_um),
                )
            })
            .collect()
    }
}

/// Read a sidecar `ff_NN.json` (errors name the file, line and column).
pub fn read_sidecar(path: &Path) -> Result<StepReport> {
    let text = crate::io::read::read_text(path)?;
    let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
    serde_json::from_str(text).map_err(|e| {
        Error::input(
            path,
            e.line(),
            e.column(),
            format!("{e}; this sidecar was written by `milc learn`: restore it, or move it away to learn without the divergence guard's prediction check"),
        )
    })
}

/// The previous update's report from a sidecar, or `None` for the sidecar
/// `milc init` writes beside `ff_00.csv` (`"kind": "init"`: no prediction).
pub fn read_sidecar_prediction(path: &Path) -> Result<Option<StepReport>> {
    let text = crate::io::read::read_text(path)?;
    let body = text.strip_prefix('\u{feff}').unwrap_or(&text);
    if let Ok(v) = serde_json::from_str::<serde_json::Value>(body) {
        if v.get("kind").and_then(|k| k.as_str()) == Some("init") {
            return Ok(None);
        }
    }
    read_sidecar(path).map(Some)
}

/// The non-repeating standard deviation per sample of one trial (mm) of
/// one signal, best estimate first (see [`super::nonrepeating`]):
/// repeated trials' spread and the consecutive trials' floor (the larger
/// of the two: neither may be fooled into a small value), else this
/// trial's own floor; never below `floor` (mm).
fn level(
    now: &[f64],
    n_now: usize,
    repeats: &[&[f64]],
    previous: Option<(&[f64], usize)>,
    floor: f64,
) -> (f64, LevelSource) {
    let mut found: Vec<(Option<f64>, LevelSource)> = vec![(
        nonrepeating::spread_sigma(repeats),
        LevelSource::RepeatedTrials,
    )];
    if let Some((prev, n_prev)) = previous.filter(|(p, _)| p.len() == now.len()) {
        let d: Vec<f64> = now.iter().zip(prev).map(|(a, b)| a - b).collect();
        // The difference holds sigma^2 (1/n_now + 1/n_prev).
        let scale = (1.0 / n_now as f64 + 1.0 / n_prev as f64).sqrt();
        found.push((
            nonrepeating::hf_floor_sigma(&d).map(|s| s / scale),
            LevelSource::ConsecutiveTrials,
        ));
    }
    let largest = |f: &[(Option<f64>, LevelSource)]| {
        f.iter()
            .filter_map(|(v, s)| v.filter(|v| v.is_finite()).map(|v| (v, *s)))
            .max_by(|a, b| a.0.total_cmp(&b.0))
    };
    let mut best = largest(&found);
    if best.is_none() {
        best = largest(&[(
            nonrepeating::hf_floor_sigma(now).map(|s| s * (n_now as f64).sqrt()),
            LevelSource::HighFrequencyFloor,
        )]);
    }
    match best {
        Some((v, s)) if v >= floor => (v, s),
        Some(_) => (floor, LevelSource::Configured),
        None if floor > 0.0 => (floor, LevelSource::Configured),
        None => (0.0, LevelSource::None),
    }
}

/// Compare this trial with the previous update's prediction and the
/// previous trial, each with its noise allowance (module doc).
///
/// - Against the previous trial: growth beyond `factor x (previous +
///   allowance)` trips.
/// - Against the prediction: missing `factor x (prediction + allowance)`
///   trips only when the error also grew over the previous trial (without
///   a previous trial the prediction alone decides).
///
/// For MILC (`q` has two channels) `e_c` is checked the same way.
pub fn evaluate(cfg: &GuardConfig, input: &GuardInput) -> GuardReport {
    let um = crate::metrics::UM_PER_MM;
    let milc = input.q.len() == 2;
    let n_now = input.repeats.len().max(1);
    // Signals guarded: (name, weight index, accessor).
    type Pick = for<'a, 'b> fn(&'b TrialErrors<'a>) -> &'a [f64];
    let mut signals: Vec<(&str, usize, Pick)> = vec![("e_z", input.q.len() - 1, |t| t.e_z)];
    if milc {
        signals.push(("e_c", 0, |t| t.e_c));
    }
    let mut levels = Vec::new();
    let mut sigma_mm = vec![0.0; input.q.len()];
    for &(name, qi, pick) in &signals {
        let repeats: Vec<&[f64]> = input.repeats.iter().map(pick).collect();
        let prev = input
            .previous
            .as_ref()
            .and_then(|p| p.errors.as_ref().map(|e| (pick(e), p.trials.max(1))));
        let (s, source) = level(
            pick(&input.current),
            n_now,
            &repeats,
            prev,
            cfg.floor_um / um,
        );
        sigma_mm[qi] = s;
        levels.push(NonRepeating {
            signal: name.to_string(),
            sigma_um: s * um,
            source,
        });
    }
    let weighted: f64 = input.q.iter().zip(&sigma_mm).map(|(q, s)| q * s * s).sum();
    let mut checks = Vec::new();
    for &(name, qi, pick) in &signals {
        let m = match input.band {
            Some(f) => crate::metrics::rms(&f.apply(pick(&input.current))) * um,
            None => crate::metrics::rms(pick(&input.current)) * um,
        };
        let sigma = sigma_mm[qi] * um;
        let echo = if input.q[qi] > 0.0 {
            (weighted / input.q[qi]).sqrt() * um
        } else {
            0.0
        };
        let figure = |r: &Reference| {
            if name == "e_z" {
                r.rms_e_z_um
            } else {
                r.rms_e_c_um
            }
        };
        let allowance_of = |r: &Reference| {
            let noise2 = sigma * sigma * (1.0 / n_now as f64 + 1.0 / r.trials.max(1) as f64);
            (noise2 + 2.0 * echo * echo).sqrt()
        };
        // Grown over the previous trial by more than noise explains: at
        // convergence the error wanders up and down by that much, and a
        // prediction the machine cannot meet (friction, lead error) must
        // not turn every upward wander into a refusal.
        let grew = input
            .previous
            .as_ref()
            .is_none_or(|p| m > figure(p).hypot(allowance_of(p)));
        for (against, r) in [
            ("prediction", input.prediction.as_ref()),
            ("previous_trial", input.previous.as_ref()),
        ] {
            let Some(r) = r else { continue };
            let reference = figure(r);
            if !reference.is_finite() {
                continue;
            }
            let allowance = allowance_of(r);
            let limit = cfg.factor * reference.hypot(allowance);
            let tripped = m > limit && (against == "previous_trial" || grew);
            checks.push(GuardCheck {
                signal: name.to_string(),
                against: against.to_string(),
                file: r.file.display().to_string(),
                reference_rms_um: reference,
                allowance_um: allowance,
                limit_um: limit,
                measured_rms_um: m,
                ratio: m / reference.max(f64::MIN_POSITIVE),
                tripped,
            });
        }
    }
    let mut report = GuardReport {
        verdict: Verdict::Ok,
        factor: cfg.factor,
        floor_um: cfg.floor_um,
        nonrepeating: levels,
        checks,
        ..GuardReport::default()
    };
    if report.tripped() {
        report.verdict = Verdict::Refused;
        locate(&mut report, input, &sigma_mm);
    }
    report
}

/// Where the tripped signal grew and what to do about it.
fn locate(report: &mut GuardReport, input: &GuardInput, sigma_mm: &[f64]) {
    // The tripped signal that grew most over its reference.
    let Some(worst) = report
        .checks
        .iter()
        .filter(|c| c.tripped)
        .max_by(|a, b| a.ratio.total_cmp(&b.ratio))
        .cloned()
    else {
        return;
    };
    let qi = if worst.signal == "e_c" {
        0
    } else {
        input.q.len() - 1
    };
    let pick = |t: &TrialErrors<'_>| -> Vec<f64> {
        if worst.signal == "e_c" {
            t.e_c.to_vec()
        } else {
            t.e_z.to_vec()
        }
    };
    // Growth per trial over the previous one (the prediction check trips
    // first, while the growth over the previous trial is still small).
    let per_trial = report
        .checks
        .iter()
        .filter(|c| c.signal == worst.signal && c.against == "previous_trial")
        .map(|c| c.ratio)
        .next()
        .unwrap_or(worst.ratio);
    let Some(prev) = input
        .previous
        .as_ref()
        .and_then(|p| p.errors.map(|e| (p, e)))
    else {
        report.remedy = Some(Remedy::NotLocated);
        return;
    };
    let n_min = input.repeats.len().max(1).min(prev.0.trials.max(1));
    let sigma = sigma_mm[qi] / (n_min as f64).sqrt();
    let g = nonrepeating::locate_growth(&pick(&input.current), &pick(&prev.1), input.ts, sigma);
    report.remedy = Some(match &g {
        Some(g) if g.narrow => Remedy::QFilter {
            below_hz: g.band_hz[0],
        },
        Some(_) if per_trial < 2.0 => Remedy::RaiseWeights,
        Some(_) => Remedy::CheckModel,
        None => Remedy::RaiseWeights,
    });
    report.growth = g;
    report.growth_signal = Some(worst.signal.clone());
}

/// The refusal for a tripped guard: which figure grew, by how much, where
/// (band, time span), and the remedy that fits. `config` names the file
/// holding the weights (the config or the model file).
pub fn refusal(report: &GuardReport, trial: &Path, weights: &Weights, config: &Path) -> Error {
    let what: Vec<String> = report
        .checks
        .iter()
        .filter(|c| c.tripped)
        .map(|c| {
            format!(
                "RMS {} = {} um is over {} x sqrt(({} um {})^2 + ({} um that noise can explain)^2) = {} um ({})",
                c.signal,
                short(c.measured_rms_um),
                report.factor,
                short(c.reference_rms_um),
                if c.against == "prediction" {
                    "predicted by the previous update"
                } else {
                    "of the previous trial"
                },
                short(c.allowance_um),
                short(c.limit_um),
                c.file,
            )
        })
        .collect();
    let fmt = |w: &[f64]| {
        w.iter()
            .map(|v| format!("{v}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    // Not "raise w_s": in eq. (5) w_s weighs the size of f_{j+1}, so it
    // pulls r towards the start and u towards 0 (the update's own
    // prediction gets worse); a smaller gain takes a smaller share of the
    // same update and converges wherever gain 1 does (`ilc::law`).
    let _ = (fmt(&weights.s), fmt(&weights.r));
    let raise = "lower [learning] gain (e.g. 0.5: each trial then takes that share of the update; \
         any gain in (0, 1] converges where gain 1 does), or measure the FRF \
         (`milc identify RECORD --frf FRF.csv`) and run `milc tune --config C --frf FRF.csv --out TUNED.toml` \
         for a certified filter and gain"
        .to_string();
    let where_ = match (&report.growth, &report.growth_signal) {
        (Some(g), Some(sig)) => format!(
            " {sig} grew in {:.1}-{:.1} Hz (most at {:.1} Hz), between t = {:.3} and {:.3} s.",
            g.band_hz[0], g.band_hz[1], g.peak_hz, g.time_s[0], g.time_s[1]
        ),
        _ => String::new(),
    };
    let (key, advice) = match &report.remedy {
        Some(Remedy::QFilter { below_hz }) => (
            "learning",
            format!(
                "That is a narrow band: the model is wrong there (a mode or a delay it lacks), and where its phase \
                 is off by more than 90 degrees no weight makes the update contract. Do not learn there: set \
                 [learning] q_cutoff_hz below {:.0} Hz (e.g. {:.0}), or measure the FRF (`milc identify RECORD --frf FRF.csv`) \
                 and run `milc certify --config C --frf FRF.csv` for the cutoff it supports; a smaller gain only slows the growth there",
                below_hz,
                0.7 * below_hz
            ),
        ),
        Some(Remedy::CheckModel) => (
            "learning",
            "The growth is broadband and fast: the model is far off (gain, units or sign of a signal); \
             check the recording (units and signs of y_m, y_t, u against the config) and re-identify \
             the model (`milc identify`); do not learn until then"
                .to_string(),
        ),
        Some(Remedy::NotLocated) => (
            "learning.gain",
            format!(
                "Without the previous trial's file the growth is not located: if it grows in a narrow band, \
                 filter the update below it ([learning] q_cutoff_hz, see `milc certify`); if broadband, {raise}"
            ),
        ),
        Some(Remedy::RaiseWeights) | None => (
            "learning.gain",
            format!("The growth is broadband and slow: {raise}"),
        ),
    };
    Error::config(
        config,
        key,
        format!(
            "{}: refused: the loop is diverging: {}; nothing was written.{where_} {advice}; \
             then re-learn from the last good trial. Pass --override-guard to learn anyway (the sidecar records it)",
            trial.display(),
            what.join("; "),
        ),
    )
}

/// A figure for a message: 4 decimals, or e-notation when that would hide it.
fn short(v: f64) -> String {
    if v != 0.0 && !(1e-3..1e5).contains(&v.abs()) {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
}

/// `trial_{NN-1}*.csv` beside `trial_NN*.csv`: the exact name first, then
/// repeated trials of that iteration (`trial_02a.csv`, ...), sorted.
pub fn previous_trials(trial: &Path) -> Vec<PathBuf> {
    let Some((nn, width)) = crate::io::naming::trial_index(trial) else {
        return vec![];
    };
    if nn == 0 {
        return vec![];
    }
    let dir = crate::io::naming::folder_of(trial);
    let stem = format!("trial_{:0width$}", nn - 1);
    let exact = dir.join(format!("{stem}.csv"));
    if exact.is_file() {
        return vec![exact];
    }
    let mut found: Vec<PathBuf> = std::fs::read_dir(&dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.extension().is_some_and(|e| e == "csv")
                && p.file_stem()
                    .and_then(|s| s.to_str())
                    .and_then(|s| s.strip_prefix(&stem))
                    .is_some_and(|rest| {
                        !rest.is_empty() && rest.chars().all(|c| c.is_ascii_lowercase())
                    })
        })
        .collect();
    found.sort();
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    const TS: f64 = 2.5e-4;

    /// A smooth repeating error (two low-frequency sines, nothing above
    /// 10 Hz) of RMS `rms_um`, plus white noise of `noise_um` (seeded), mm.
    fn signal(n: usize, rms_um: f64, noise_um: f64, seed: u64) -> Vec<f64> {
        let mut g = crate::sim::rng::Gaussian::new(seed);
        let base: Vec<f64> = (0..n)
            .map(|k| {
                let t = k as f64 * TS;
                (2.0 * std::f64::consts::PI * 3.0 * t).sin()
                    + 0.5 * (2.0 * std::f64::consts::PI * 7.0 * t).cos()
            })
            .collect();
        let r = crate::metrics::rms(&base);
        base.iter()
            .map(|b| (b / r * rms_um + noise_um * g.normal()) * 1e-3)
            .collect()
    }

    fn errors(e: &[f64]) -> TrialErrors<'_> {
        TrialErrors { e_c: e, e_z: e }
    }

    /// DILC-like input (e_z only) from signals; a prediction by its figure.
    fn check(now: &[f64], prev: Option<&[f64]>, pred_um: Option<f64>) -> GuardReport {
        let pf = Path::new("ff_03.json");
        let tf = Path::new("trial_02.csv");
        let rms = |v: &[f64]| crate::metrics::rms(v) * 1e3;
        let input = GuardInput {
            band: None,
            ts: TS,
            q: &[1.0],
            current: errors(now),
            repeats: vec![],
            previous: prev.map(|p| Reference {
                file: tf,
                rms_e_z_um: rms(p),
                rms_e_c_um: rms(p),
                trials: 1,
                errors: Some(errors(p)),
            }),
            prediction: pred_um.map(|v| Reference {
                file: pf,
                rms_e_z_um: v,
                rms_e_c_um: v,
                trials: 1,
                errors: None,
            }),
        };
        evaluate(&GuardConfig::default(), &input)
    }

    #[test]
    fn trips_on_growth_not_on_noise() {
        let n = 4000;
        let s = |rms, noise, seed| signal(n, rms, noise, seed);
        // Growth over the previous trial (no noise: the allowance is ~0).
        let r = check(&s(5.0, 0.0, 1), Some(&s(1.0, 0.0, 2)), None);
        assert!(r.tripped() && r.verdict == Verdict::Refused, "{r:?}");
        assert!(!check(&s(1.1, 0.0, 1), Some(&s(1.0, 0.0, 2)), None).tripped());
        // Noise is not growth: 0.5 um of white noise over a 0.1 um
        // repeating error measures ~0.51 um where the model predicted 0.1.
        let r = check(&s(0.1, 0.5, 1), Some(&s(0.1, 0.5, 2)), Some(0.1));
        assert!(!r.tripped(), "{:?}", r.lines());
        assert_eq!(r.verdict, Verdict::Ok);
        // A missed prediction while improving on the previous trial is healthy...
        assert!(!check(&s(1.4, 0.0, 1), Some(&s(300.0, 0.0, 2)), Some(0.07)).tripped());
        // ...while missing it and growing is not.
        assert!(check(&s(9.2, 0.0, 1), Some(&s(8.4, 0.0, 2)), Some(0.02)).tripped());
        // Without a previous trial the prediction decides.
        assert!(check(&s(3.0, 0.0, 1), None, Some(2.0)).tripped());
        assert!(!check(&s(2.3, 0.0, 1), None, Some(2.0)).tripped());
    }

    #[test]
    fn the_issues_noisy_loop_passes() {
        // Issue 10: table-encoder noise 0.6 um, RMS e_z 0.6982 -> 0.7064 um
        // while the prediction said 0.49: a converged noisy loop. Repeating
        // part sqrt(0.70^2 - 0.6^2) = 0.36 um, N = 5922 (the demo's trial).
        let n = 5922;
        let prev = signal(n, 0.36, 0.6, 11);
        let now = signal(n, 0.36, 0.6, 12);
        let r = check(&now, Some(&prev), Some(0.49));
        assert!(!r.tripped(), "{:?}", r.lines());
        assert!(r.lines().iter().all(|l| l.starts_with("guard ok:")));
        // The level it found is the noise's (the floor of the difference,
        // ~ 740 bins: a few per cent).
        let s = r.nonrepeating[0].sigma_um;
        assert!((s - 0.6).abs() < 0.1 * 0.6, "{s}");
        assert_eq!(r.nonrepeating[0].source, LevelSource::ConsecutiveTrials);
    }

    #[test]
    fn an_unmet_prediction_at_convergence_is_not_divergence() {
        // A converged clean loop (0.05 um noise) whose error settles at
        // 0.40 um of repeating error the model does not describe (friction)
        // while it keeps predicting ~0: the error wanders up by 1 %. That
        // is no growth beyond the noise, so the missed prediction is no
        // refusal (a plain "grew" would refuse it: limit ~0.12 um).
        let n = 5922;
        let prev = signal(n, 0.400, 0.05, 21);
        let now = signal(n, 0.404, 0.05, 22);
        let r = check(&now, Some(&prev), Some(1e-4));
        assert!(!r.tripped(), "{:?}", r.lines());
        // The same trial after an error that was 5x smaller is refused.
        let small = signal(n, 0.08, 0.05, 23);
        assert!(check(&now, Some(&small), Some(1e-4)).tripped());
    }
}
