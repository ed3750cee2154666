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
//!   `ff_NN.json` beside `trial_NN.csv`, [`crate::law::step::StepReport`]), and
//! - the measured RMS of the previous trial (`trial_{NN-1}.csv`; when that
//!   file is gone, the previous sidecar's `measured` figure).
//!
//! **Noise is not divergence.** Each comparison allows for what does not
//! repeat from trial to trial, estimated from the run's own data
//! ([`crate::iteration::nonrepeating`]) in the band the comparison is made in: write
//! the measured error of trial `j` as its
//! repeating part plus non-repeating noise `n_j` (standard deviation
//! `sigma` per sample, independent between trials). For the exact model the
//! update's prediction of trial `j` is `e_{j-1} - H Delta_{j-1}` (eq. 9),
//! and the trial measures `e_{j-1} - H Delta_{j-1} + n_j - n_{j-1}`: the two
//! differ by both trials' noise, `sigma^2 (1/n_a + 1/n_b)` in mean square
//! (`n_a`, `n_b` trials averaged in each). That difference, the
//! *residual* ([`GuardInput::residual`]), is what the level is estimated
//! from when no repeated trials are given: it holds the noise at every
//! frequency (a 1-30 Hz disturbance as much as encoder noise), and not
//! what the update changed; its model error on a diverging mode is a few
//! lines of one octave, which the per-octave median
//! ([`nonrepeating::robust_sigma`]) does not see, and the level used is the
//! median of the last trials' residual levels ([`LEVEL_TRIALS`]), not this
//! trial's own. With a Q filter the level, the measured RMS and the
//! reference are all taken in Q's pass band (below twice the cutoff), and
//! the band above it is checked on its own the same way.
//!
//! The update also learned trial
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
//! `factor` (default 1.2) the model error it tolerates beyond that.
//!
//! **Slow growth** passes every comparison of one trial with the last (a
//! few per cent is within the noise): the trend test ([`trend`]) reads the
//! octave-band mean squares of the last `trend_trials` trials from their
//! sidecars and refuses a band that rose in (nearly) every one of them,
//! with a false-alarm probability per trial derived in its doc.
//!
//! As before, missing the prediction trips only when the error also grew
//! over the previous trial (by more than that allowance: at convergence the
//! error wanders up and down by as much): the model's prediction is optimistic on any
//! real machine (friction, lead error), and a first learned trial measuring
//! 20x its prediction while improving 200x is healthy.
//!
//! **When it trips it says where** ([`crate::iteration::nonrepeating::locate_growth`],
//! or the trend's band): the band of the error's increase and the remedy
//! that fits. The error doubled with its shape kept: the feedforward was
//! played with a sign or channel error. A growth within one octave is a
//! band where the model is wrong (a mode it lacks, a delay): no weight
//! helps there, a Q filter below the band does (`[learning] q_cutoff_hz`,
//! Bristow, Tharayil & Alleyne 2006, Sect. on Q-filters), and `milc
//! certify` on a measured FRF tells the cutoff. A narrow band from below
//! [`nonrepeating::LOW_BAND_HZ`] (0-2.3 Hz: a drift) and a broadband slow
//! growth (< 2x per trial) call for a smaller learning gain or averaging
//! (`[learning] gain`, `averaging_trials`, `law`); a broadband fast
//! one for the units and the model. `ws` is never the advice: it weighs
//! the size of `f_{j+1}` in eq. (5) and pulls the feedforward towards
//! zero.

mod evaluate;
mod history;
mod refusal;
#[cfg(test)]
mod tests;

pub use evaluate::*;
pub use history::*;
pub use refusal::*;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::iteration::nonrepeating;
use crate::law::model::Weights;
use crate::law::step::StepReport;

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
    /// The trend test's window, trials (this one and the ones before it).
    #[serde(default = "default_trend_trials")]
    pub trend_trials: usize,
    /// The trend test's false-alarm probability per trial on a stationary
    /// loop, over every band and signal (see [`trend`]).
    #[serde(default = "default_trend_false_alarm")]
    pub trend_false_alarm: f64,
    /// The least growth of a band's RMS per trial the trend test refuses
    /// (0.01: 1 % per trial).
    #[serde(default = "default_trend_min_growth")]
    pub trend_min_growth: f64,
    /// The least rise of a band's mean square over the window, as a share
    /// of the signal's whole mean square at the window's best trial, the
    /// trend test refuses (0.05: the band alone added 5 %).
    #[serde(default = "default_trend_min_share")]
    pub trend_min_share: f64,
}

fn default_trend_trials() -> usize {
    10
}

fn default_trend_false_alarm() -> f64 {
    1e-3
}

fn default_trend_min_growth() -> f64 {
    0.01
}

fn default_trend_min_share() -> f64 {
    0.05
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
            trend_trials: default_trend_trials(),
            trend_false_alarm: default_trend_false_alarm(),
            trend_min_growth: default_trend_min_growth(),
            trend_min_share: default_trend_min_share(),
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
                        "{}; the keys are factor (> 1, default 1.2), floor_um (>= 0 um, default 0: from the data), \
                         trend_trials (4 to 30, default 10), trend_false_alarm (in (0, 1), default 1e-3 per trial), \
                         trend_min_growth (>= 0, default 0.01 per trial) and trend_min_share (>= 0, default 0.05)",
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
        if !(4..=30).contains(&g.trend_trials) {
            return Err(Error::config(
                path,
                "guard.trend_trials",
                format!(
                    "must be between 4 and 30 trials (10 is the default), found {}",
                    g.trend_trials
                ),
            ));
        }
        if !(g.trend_false_alarm > 0.0 && g.trend_false_alarm < 1.0) {
            return Err(Error::config(
                path,
                "guard.trend_false_alarm",
                format!(
                    "must lie in (0, 1) (1e-3 per trial is the default), found {}",
                    g.trend_false_alarm
                ),
            ));
        }
        for (k, v) in [
            ("trend_min_growth", g.trend_min_growth),
            ("trend_min_share", g.trend_min_share),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::config(
                    path,
                    format!("guard.{k}"),
                    format!("must be a finite number >= 0, found {v}"),
                ));
            }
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
    /// This trial's errors less what the model predicted from the previous
    /// trial and the change of feedforward between them (`e_j - (e_{j-1} -
    /// H (f_j - f_{j-1}))`, eq. 9 with the feedforwards as played): the two
    /// trials' non-repeating parts and the model's error on the change.
    pub residual: Option<TrialErrors<'a>>,
    /// The guard reports of the trials before this one, newest first, as
    /// their sidecars hold them (consecutive trials of this run).
    pub history: &'a [GuardReport],
}

/// Where the non-repeating level came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LevelSource {
    /// The spread of repeated trials of this iteration.
    RepeatedTrials,
    /// The high-frequency floor of the difference of this and the previous
    /// trial (its white part, scaled to the band).
    ConsecutiveTrials,
    /// The median of the residual levels of the last trials (their errors
    /// less the model's predicted change, [`GuardInput::residual`]).
    RecentTrials,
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
    /// The band: `full`, or with a Q filter `pass` (below twice its
    /// cutoff) and `above`.
    #[serde(default = "full_band")]
    pub band: String,
    /// This trial's residual level in that band (the band's residual's
    /// level robust to narrow lines, [`nonrepeating::robust_sigma`], over
    /// `sqrt(1/n_now + 1/n_prev)`), um: not used for this
    /// trial (a diverging trial would raise its own allowance), but by the
    /// next ones ([`LevelSource::RecentTrials`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_um: Option<f64>,
}

fn full_band() -> String {
    "full".to_string()
}

/// The mean square of a signal in one octave band (the trend test's record).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BandFigure {
    /// `e_z` or `e_c`.
    pub signal: String,
    pub band_hz: [f64; 2],
    /// um^2.
    pub ms_um2: f64,
}

/// A band whose error grew trial after trial ([`trend`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trend {
    pub signal: String,
    /// The band (the union of adjacent octaves that grew), Hz.
    pub band_hz: [f64; 2],
    /// Trials in the window.
    pub trials: usize,
    /// The Mann-Kendall statistic of the band's mean squares, and the
    /// threshold it reached.
    pub s: i64,
    pub threshold: i64,
    /// The probability of `S >= threshold` on a stationary loop, per band.
    pub false_alarm_per_band: f64,
    /// The band's RMS growth per trial (Theil-Sen), e.g. 0.03 = 3 %.
    pub growth_per_trial: f64,
    /// The band's RMS at the window's first trial and now, um.
    pub from_um: f64,
    pub to_um: f64,
}

/// One comparison the guard made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GuardCheck {
    /// `e_z` or `e_c`.
    pub signal: String,
    /// `prediction` (from the previous sidecar), `previous_trial`,
    /// `trend` (the last trials) or `sign` (the previous trial's shape).
    pub against: String,
    /// `full`, `pass` or `above` (see [`NonRepeating::band`]).
    #[serde(default = "full_band")]
    pub band: String,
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
    /// Narrow growth from below [`nonrepeating::LOW_BAND_HZ`]: a drift that changes
    /// from trial to trial; average it (a lower gain, `averaging_trials`).
    LowBand { band_hz: [f64; 2] },
    /// Broadband and slow (< 2x per trial): a smaller learning gain, or `milc tune`.
    #[serde(alias = "raise_weights")]
    LowerGain,
    /// Broadband and fast: the model is far off (gain, units);
    /// re-identify it, a smaller gain only slows the damage.
    CheckModel,
    /// The error about doubled with its shape unchanged: the feedforward
    /// was played with a sign or channel error.
    SignFlip { correlation: f64, ratio: f64 },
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
    pub growth: Option<crate::iteration::nonrepeating::GrowthLocation>,
    /// Which signal `growth` is of.
    pub growth_signal: Option<String>,
    pub remedy: Option<Remedy>,
    /// True when a check tripped but `--override-guard` overrode it.
    pub overridden: bool,
    /// This trial's mean square per octave band, per signal (read back by
    /// the next trials' trend test).
    #[serde(default)]
    pub bands: Vec<BandFigure>,
    /// The band that grew over the last trials, when the trend test tripped.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trend: Option<Trend>,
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
                if c.against == "trend" || c.against == "sign" {
                    return format!(
                        "guard refused: RMS {} {} {} um vs {} um ({})",
                        c.signal,
                        c.band,
                        short(c.measured_rms_um),
                        short(c.reference_rms_um),
                        c.against
                    );
                }
                // The formula stays beside the limit it defines, also when
                // a clause follows ("but it fell ...").
                let limit = format!(
                    "the limit {} = {} x sqrt({}^2 + {}^2) um",
                    short(c.limit_um),
                    self.factor,
                    short(c.reference_rms_um),
                    short(c.allowance_um),
                );
                let why = if c.tripped {
                    format!("over {limit}")
                } else if within {
                    format!("within {limit}")
                } else {
                    format!("over {limit}, but it fell since the previous trial")
                };
                format!(
                    "guard {word}: RMS {}{} {} um vs {} {} um with {} um for noise ({}): {why}",
                    c.signal,
                    match c.band.as_str() {
                        "full" => "",
                        "pass" => " (below Q)",
                        _ => " (above Q)",
                    },
                    short(c.measured_rms_um),
                    c.against.replace('_', " "),
                    short(c.reference_rms_um),
                    short(c.allowance_um),
                    c.file,
                )
            })
            .collect()
    }
}
