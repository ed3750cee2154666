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

/// Read a sidecar `ff_NN.json` (errors name the file, line and column).
pub fn read_sidecar(path: &Path) -> Result<StepReport> {
    let text = crate::io::read::read_text(path)?;
    let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
    let rep: StepReport = serde_json::from_str(text).map_err(|e| {
        Error::input(
            path,
            e.line(),
            e.column(),
            format!("{e}; this sidecar was written by `milc learn`: restore it, or move it away to learn without the divergence guard's prediction check"),
        )
    })?;
    check_figures(path, &rep)?;
    Ok(rep)
}

/// The largest error figure a sidecar may hold, um: a kilometre, beyond
/// any feed drive's travel; above it the guard's squared limits lose all
/// meaning (1e308 squared is infinite and switched the check off).
pub const MAX_SIDECAR_UM: f64 = 1e9;

/// The sidecar's error figures are RMS and MAX values: finite, `>= 0` and
/// at most [`MAX_SIDECAR_UM`] (issue 23: `predicted.rms_e_z_um = -5` was
/// taken, its square making a limit).
fn check_figures(path: &Path, rep: &StepReport) -> Result<()> {
    for (part, f) in [("measured", &rep.measured), ("predicted", &rep.predicted)] {
        for (name, v) in [
            ("rms_e_z_um", f.rms_e_z_um),
            ("max_e_z_um", f.max_e_z_um),
            ("rms_e_c_um", f.rms_e_c_um),
            ("max_e_c_um", f.max_e_c_um),
        ] {
            if !(0.0..=MAX_SIDECAR_UM).contains(&v) {
                return Err(Error::input(
                    path,
                    0,
                    0,
                    format!("{part}.{name} = {v}: an RMS or MAX error is a number of um between 0 and {MAX_SIDECAR_UM:e}; this sidecar was not written so by `milc learn`: restore it, or move it away to learn without the divergence guard's prediction check"),
                ));
            }
        }
    }
    Ok(())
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

/// How many of the last trials' residual levels the guard takes the median
/// of ([`LevelSource::RecentTrials`]): robust to one trial whose residual
/// held a model error (the first learned trial's large step, friction).
pub const LEVEL_TRIALS: usize = 5;

/// A sign flip is said when the error grew by this factor range over the
/// previous trial with its shape kept (correlation at least
/// [`SIGN_CORRELATION`]): a feedforward played negated makes the error
/// `e_{j-1} + H Delta` instead of `e_{j-1} - H Delta`, which for an update
/// that would have cancelled the error (`H Delta ~ e_{j-1}`) is `2 e_{j-1}`.
pub const SIGN_RATIO: [f64; 2] = [1.6, 2.5];

/// See [`SIGN_RATIO`].
pub const SIGN_CORRELATION: f64 = 0.9;

/// Which part of the spectrum a check or level is of.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Band {
    /// The whole band (no Q filter).
    Full,
    /// Q's pass band: the errors low-passed by [`GuardInput::band`].
    Pass,
    /// Above it: the errors less their low-passed part.
    Above,
}

impl Band {
    fn name(self) -> &'static str {
        match self {
            Band::Full => "full",
            Band::Pass => "pass",
            Band::Above => "above",
        }
    }

    fn take(self, x: &[f64], f: Option<&crate::lti::filter::ZeroPhaseLowPass>) -> Vec<f64> {
        match (self, f) {
            (Band::Pass, Some(f)) => f.apply(x),
            (Band::Above, Some(f)) => x.iter().zip(f.apply(x)).map(|(a, b)| a - b).collect(),
            _ => x.to_vec(),
        }
    }

    /// The share of white noise's variance the band passes: `(2/fs) int
    /// |g(f)|^2 df` over `[0, fs/2]` with `g` the filter's closed-form
    /// response (or `1 - g` above), by the midpoint rule on 4000 points.
    fn white_share(self, f: Option<&crate::lti::filter::ZeroPhaseLowPass>) -> f64 {
        let Some(f) = f else { return 1.0 };
        let m = 4000;
        let nyquist = 0.5 / f.ts();
        (0..m)
            .map(|i| {
                let g = f.gain((i as f64 + 0.5) / m as f64 * nyquist);
                match self {
                    Band::Above => (1.0 - g).powi(2),
                    _ => g * g,
                }
            })
            .sum::<f64>()
            / m as f64
    }
}

/// The non-repeating standard deviation per sample of one trial (mm) of
/// one signal in one band, best estimate first (see
/// [`crate::iteration::nonrepeating`]): the largest of
///
/// - the spread of this iteration's repeated trials in the band;
/// - the median of the last trials' residual levels in the band
///   ([`LEVEL_TRIALS`]; the residual is the difference of consecutive
///   trials less the model's predicted change, so what the update changed
///   is not counted as noise, and a low-frequency disturbance that changes
///   from trial to trial is: the high-frequency floor alone cannot see it);
/// - the white part: the high-frequency floor of the difference of this
///   and the previous trial (`[fs/4, fs/2)`, where the repeating error
///   cancels and the update changes nothing), times the share of white
///   noise the band passes; without a previous trial, this trial's own
///   floor (an upper bound);
///
/// never below `floor` (mm). This trial's own residual is not used for
/// itself: a diverging trial would raise its own allowance.
fn level(
    now: &[f64],
    n_now: usize,
    repeats: &[Vec<f64>],
    previous: Option<(&[f64], usize)>,
    recent: &[f64],
    white_share: f64,
    floor: f64,
) -> (f64, LevelSource) {
    let reps: Vec<&[f64]> = repeats.iter().map(|r| r.as_slice()).collect();
    let mut found: Vec<(Option<f64>, LevelSource)> = vec![(
        nonrepeating::spread_sigma(&reps),
        LevelSource::RepeatedTrials,
    )];
    if !recent.is_empty() {
        let mut r = recent.to_vec();
        r.sort_by(|a, b| a.total_cmp(b));
        let m = r.len() / 2;
        let med = if r.len() % 2 == 1 {
            r[m]
        } else {
            0.5 * (r[m - 1] + r[m])
        };
        found.push((Some(med), LevelSource::RecentTrials));
    }
    if let Some((prev, n_prev)) = previous.filter(|(p, _)| p.len() == now.len()) {
        let d: Vec<f64> = now.iter().zip(prev).map(|(a, b)| a - b).collect();
        // The difference holds sigma^2 (1/n_now + 1/n_prev).
        let scale = (1.0 / n_now as f64 + 1.0 / n_prev as f64).sqrt();
        found.push((
            nonrepeating::hf_floor_sigma(&d).map(|s| s / scale * white_share.sqrt()),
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
            nonrepeating::hf_floor_sigma(now).map(|s| s * (n_now as f64 * white_share).sqrt()),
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
/// previous trial, each with its noise allowance (module doc), band by
/// band; test the last trials for a trend ([`trend`]) and the previous
/// trial's shape for a sign flip.
///
/// - Against the previous trial: growth beyond `factor x (previous +
///   allowance)` trips, unless the previous update predicted it (the
///   measured error within its prediction check's limit).
/// - Against the prediction: missing `factor x (prediction + allowance)`
///   trips only when the error also grew over the previous trial (without
///   a previous trial the prediction alone decides). In the pass band (or
///   the full band) only: the prediction is of that.
/// - With a Q filter the band above it is checked against the previous
///   trial with its own level: the update leaves the feedforward as `f_b`
///   there, so a growth there is the machine's, or a learning that leaks.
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
    let bands: &[Band] = if input.band.is_some() {
        &[Band::Pass, Band::Above]
    } else {
        &[Band::Full]
    };
    let f = input.band;
    let n_prev = input.previous.as_ref().map_or(1, |p| p.trials.max(1));
    let scale = (1.0 / n_now as f64 + 1.0 / n_prev as f64).sqrt();
    let mut levels = Vec::new();
    // sigma (mm) per band, per weight index.
    let mut sigma_mm = vec![vec![0.0; input.q.len()]; bands.len()];
    for (bi, &band) in bands.iter().enumerate() {
        let share = band.white_share(f);
        for &(name, qi, pick) in &signals {
            let repeats: Vec<Vec<f64>> = input
                .repeats
                .iter()
                .map(|r| band.take(pick(r), f))
                .collect();
            let prev = input
                .previous
                .as_ref()
                .and_then(|p| p.errors.as_ref().map(|e| (pick(e), p.trials.max(1))));
            let recent: Vec<f64> = input
                .history
                .iter()
                .take(LEVEL_TRIALS)
                .flat_map(|r| &r.nonrepeating)
                .filter(|l| l.signal == name && l.band == band.name())
                .filter_map(|l| l.residual_um.map(|v| v / um))
                .collect();
            let (s, source) = level(
                pick(&input.current),
                n_now,
                &repeats,
                prev,
                &recent,
                share,
                cfg.floor_um / um,
            );
            let residual_um = input
                .residual
                .as_ref()
                .and_then(|r| nonrepeating::robust_sigma(&band.take(pick(r), f), input.ts))
                .map(|v| v / scale * um);
            sigma_mm[bi][qi] = s;
            levels.push(NonRepeating {
                signal: name.to_string(),
                sigma_um: s * um,
                source,
                band: band.name().to_string(),
                residual_um,
            });
        }
    }
    let mut checks = Vec::new();
    for (bi, &band) in bands.iter().enumerate() {
        let weighted: f64 = input
            .q
            .iter()
            .zip(&sigma_mm[bi])
            .map(|(q, s)| q * s * s)
            .sum();
        for &(name, qi, pick) in &signals {
            let now = band.take(pick(&input.current), f);
            let m = crate::metrics::rms(&now) * um;
            let sigma = sigma_mm[bi][qi] * um;
            let echo = if input.q[qi] > 0.0 {
                (weighted / input.q[qi]).sqrt() * um
            } else {
                0.0
            };
            let prev_band = input
                .previous
                .as_ref()
                .and_then(|p| p.errors.as_ref())
                .map(|e| band.take(pick(e), f));
            // The reference figure in this band: from the errors when at
            // hand, else the figure given (of the pass band: `band`'s doc).
            let figure = |r: &Reference, errors_band: Option<&Vec<f64>>| -> Option<f64> {
                match (errors_band, band) {
                    (Some(e), _) => Some(crate::metrics::rms(e) * um),
                    (None, Band::Above) => None,
                    (None, _) => Some(if name == "e_z" {
                        r.rms_e_z_um
                    } else {
                        r.rms_e_c_um
                    }),
                }
            };
            let allowance_of = |r: &Reference| {
                let noise2 = sigma * sigma * (1.0 / n_now as f64 + 1.0 / r.trials.max(1) as f64);
                (noise2 + 2.0 * echo * echo).sqrt()
            };
            let prev_fig = input
                .previous
                .as_ref()
                .and_then(|p| figure(p, prev_band.as_ref()).map(|v| (p, v)));
            // Grown over the previous trial by more than noise explains: at
            // convergence the error wanders up and down by that much, and a
            // prediction the machine cannot meet (friction, lead error) must
            // not turn every upward wander into a refusal.
            let grew = prev_fig.is_none_or(|(p, v)| m > v.hypot(allowance_of(p)));
            let pred = input
                .prediction
                .as_ref()
                .filter(|_| band != Band::Above)
                .and_then(|p| figure(p, None).map(|v| (p, v)));
            // Beyond what the update itself predicted (or no prediction): a
            // growth over the previous trial that the model predicted is the
            // law's own trade (e.g. error moved within the trial), not a
            // model that fails; the machine then did what the model said.
            let unpredicted = pred
                .is_none_or(|(p, v)| !v.is_finite() || m > cfg.factor * v.hypot(allowance_of(p)));
            for (against, r) in [("prediction", pred), ("previous_trial", prev_fig)] {
                let Some((r, reference)) = r else { continue };
                if !reference.is_finite() {
                    continue;
                }
                let allowance = allowance_of(r);
                let limit = cfg.factor * reference.hypot(allowance);
                let tripped = m > limit
                    && if against == "previous_trial" {
                        unpredicted
                    } else {
                        grew
                    };
                checks.push(GuardCheck {
                    signal: name.to_string(),
                    against: against.to_string(),
                    band: band.name().to_string(),
                    file: r.file.display().to_string(),
                    reference_rms_um: reference,
                    allowance_um: allowance,
                    limit_um: limit,
                    measured_rms_um: m,
                    ratio: m / reference.max(f64::MIN_POSITIVE),
                    tripped,
                });
            }
            // The shape: doubled and the same (a feedforward played negated).
            if let (Some(pb), Some((r, reference)), Band::Full | Band::Pass) =
                (prev_band.as_ref(), prev_fig, band)
            {
                let c = correlation(&now, pb);
                let ratio = m / reference.max(f64::MIN_POSITIVE);
                let expected_less = pred.is_none_or(|(_, p)| p < 0.8 * reference);
                if c >= SIGN_CORRELATION
                    && (SIGN_RATIO[0]..=SIGN_RATIO[1]).contains(&ratio)
                    && expected_less
                    && m > reference.hypot(allowance_of(r))
                {
                    checks.push(GuardCheck {
                        signal: name.to_string(),
                        against: "sign".to_string(),
                        band: band.name().to_string(),
                        file: r.file.display().to_string(),
                        reference_rms_um: reference,
                        allowance_um: allowance_of(r),
                        limit_um: SIGN_RATIO[0] * reference,
                        measured_rms_um: m,
                        ratio: c,
                        tripped: true,
                    });
                }
            }
        }
    }
    // The octave bands of this trial, for the trend test now and later.
    let octaves = nonrepeating::octave_bands(input.ts);
    let mut figures = Vec::new();
    for &(name, _, pick) in &signals {
        let ms = nonrepeating::band_mean_squares(pick(&input.current), input.ts, &octaves);
        figures.extend(octaves.iter().zip(ms).map(|(b, v)| BandFigure {
            signal: name.to_string(),
            band_hz: *b,
            ms_um2: v * um * um,
        }));
    }
    let found = trend(cfg, &figures, input.history);
    if let Some(t) = &found {
        checks.push(GuardCheck {
            signal: t.signal.clone(),
            against: "trend".to_string(),
            band: format!("{:.1}-{:.1} Hz", t.band_hz[0], t.band_hz[1]),
            file: format!("the last {} trials", t.trials),
            reference_rms_um: t.from_um,
            allowance_um: 0.0,
            limit_um: t.from_um,
            measured_rms_um: t.to_um,
            ratio: t.to_um / t.from_um.max(f64::MIN_POSITIVE),
            tripped: true,
        });
    }
    let mut report = GuardReport {
        verdict: Verdict::Ok,
        factor: cfg.factor,
        floor_um: cfg.floor_um,
        nonrepeating: levels,
        checks,
        bands: figures,
        trend: found,
        ..GuardReport::default()
    };
    if report.tripped() {
        report.verdict = Verdict::Refused;
        let sigma_full: Vec<f64> = (0..input.q.len())
            .map(|qi| sigma_mm.iter().map(|s| s[qi] * s[qi]).sum::<f64>().sqrt())
            .collect();
        locate(&mut report, input, &sigma_full);
    }
    report
}

/// The normalised correlation `<a, b> / (|a| |b|)` (0 for a zero signal).
fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let ab: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let (aa, bb): (f64, f64) = (a.iter().map(|x| x * x).sum(), b.iter().map(|x| x * x).sum());
    if aa > 0.0 && bb > 0.0 {
        ab / (aa * bb).sqrt()
    } else {
        0.0
    }
}

/// The trend test: did an octave band's error grow over the last
/// `cfg.trend_trials` trials (this one and the ones in `history`, newest
/// first)?
///
/// For each signal and octave band ([`nonrepeating::octave_bands`]) the
/// band's mean squares `y_1..y_K` of the window's trials are tested with
/// the Mann-Kendall statistic `S = sum_{i<j} sign(y_j - y_i)`
/// ([`nonrepeating::mann_kendall_s`]). A band trends when
///
/// 1. `S >= s*`, the least threshold with `P(S >= s* | H0) <= alpha`,
///    `alpha = cfg.trend_false_alarm / (bands x signals)`;
/// 2. its RMS grew by at least `cfg.trend_min_growth` per trial (Theil-Sen
///    slope of `ln y`, at least `2 ln(1 + g)`);
/// 3. its mean square rose over the window by at least `cfg.trend_min_share`
///    of the signal's whole mean square at the window's best trial (a growth
///    the RMS figure does not feel yet is not refused yet).
///
/// **False alarms.** `H0`: the loop is stationary, its trials' errors are
/// the same repeating error plus independent, identically distributed
/// non-repeating parts, so the `y_i` of a band are i.i.d. and every one of
/// the `K!` orders of them is equally likely; `S = K(K-1)/2 - 2 I` with
/// `I` the number of inversions of the order, so `P(S >= s)` is the exact
/// Mahonian tail [`nonrepeating::mann_kendall_tail`] (no normal
/// approximation: for `K = 10` it is 5.8e-5 at `S >= 39`). Conditions 2 and
/// 3 only remove alarms, and by the union bound over the `bands x signals`
/// tests of a trial, `P(false alarm per trial) <= cfg.trend_false_alarm`
/// (default 1e-3: one per thousand trials of a stationary loop, at most).
/// The bound is for i.i.d. trials; a learning loop's consecutive errors
/// share the learned noise (`e_j` holds `-gamma n_{j-1}`), which correlates
/// the `y_i` positively (for gain 1 by `rho^2 = 1/4` between neighbours)
/// and makes runs likelier; condition 3 and the `K = 10` window keep that
/// small (tests/guard_production.rs measures the false alarms of i.i.d.
/// sequences against the bound, and of stationary learning loops).
///
/// **Detection.** A component growing at a rate `g` per trial multiplies
/// its band's mean square by `(1 + g)^2` each trial; once it dominates its
/// band the `y_i` rise monotonically and `S = K(K-1)/2`, the largest value
/// (a strictly rising run of `K` trials: about `K` trials after the onset).
pub fn trend(cfg: &GuardConfig, now: &[BandFigure], history: &[GuardReport]) -> Option<Trend> {
    let k = cfg.trend_trials;
    if history.len() + 1 < k {
        return None;
    }
    let window: Vec<&[BandFigure]> = std::iter::once(now)
        .chain(history.iter().take(k - 1).map(|r| r.bands.as_slice()))
        .collect();
    // The trials must hold the same bands (same sample rate).
    if window.iter().any(|w| {
        w.len() != now.len()
            || w.iter()
                .zip(now)
                .any(|(a, b)| a.signal != b.signal || a.band_hz != b.band_hz)
    }) {
        return None;
    }
    let tests = now.len().max(1);
    let alpha = cfg.trend_false_alarm / tests as f64;
    let threshold = nonrepeating::mann_kendall_threshold(k, alpha)?;
    let p_band = nonrepeating::mann_kendall_tail(k, threshold);
    // Oldest first.
    let series = |i: usize| -> Vec<f64> { window.iter().rev().map(|w| w[i].ms_um2).collect() };
    let total = |sig: &str| -> f64 {
        window
            .iter()
            .map(|w| {
                w.iter()
                    .filter(|b| b.signal == sig)
                    .map(|b| b.ms_um2)
                    .sum::<f64>()
            })
            .fold(f64::INFINITY, f64::min)
    };
    let mut hits: Vec<(usize, f64, i64, f64)> = vec![];
    for (i, b) in now.iter().enumerate() {
        let y = series(i);
        if y.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            continue;
        }
        let s = nonrepeating::mann_kendall_s(&y);
        if s < threshold {
            continue;
        }
        let ln: Vec<f64> = y.iter().map(|v| v.ln()).collect();
        let slope = nonrepeating::theil_sen_slope(&ln);
        let rise = y[k - 1] - y[0];
        if slope >= 2.0 * (1.0 + cfg.trend_min_growth).ln()
            && rise >= cfg.trend_min_share * total(&b.signal)
        {
            hits.push((i, rise, s, slope));
        }
    }
    // Where it grew: the signal's shortest run of adjacent octaves holding
    // [`nonrepeating::LOCATED_SHARE`] of the rise of all its octaves over the
    // window (each octave's rise its Theil-Sen slope times the window, 0 when
    // falling), as `locate_growth` does within one trial: one octave is a
    // narrow band, more a broadband growth.
    let &(best, _, s, slope) = hits.iter().max_by(|a, b| a.1.total_cmp(&b.1))?;
    let sig = &now[best].signal;
    let idx: Vec<usize> = (0..now.len()).filter(|&i| &now[i].signal == sig).collect();
    let rises: Vec<f64> = idx
        .iter()
        .map(|&i| (nonrepeating::theil_sen_slope(&series(i)) * (k - 1) as f64).max(0.0))
        .collect();
    let (lo, hi) = nonrepeating::shortest_span(&rises, nonrepeating::LOCATED_SHARE)
        .map(|(a, b)| (idx[a], idx[b]))
        .unwrap_or((best, best));
    let y: Vec<f64> = (lo..=hi).map(series).fold(vec![0.0; k], |acc, v| {
        acc.iter().zip(v).map(|(a, b)| a + b).collect()
    });
    // The located span must itself have grown over the window: a band that
    // rose while the error around it fell (a converging loop whose octaves
    // trade places; its trials are correlated by the learned noise, beyond
    // the i.i.d. bound above) is no divergence. Seen on the flexible axis's
    // tuned DILC loop: one octave's run of rises while RMS e_z fell from
    // 0.103 to 0.073 um over the window.
    if y[k - 1] <= y[0] {
        return None;
    }
    Some(Trend {
        signal: sig.clone(),
        band_hz: [now[lo].band_hz[0], now[hi].band_hz[1]],
        trials: k,
        s,
        threshold,
        false_alarm_per_band: p_band,
        growth_per_trial: (0.5 * slope).exp() - 1.0,
        from_um: y[0].sqrt(),
        to_um: y[k - 1].sqrt(),
    })
}

/// The remedy for a trend located in `band_hz`: narrow (one octave, or all
/// of it below [`nonrepeating::LOW_BAND_HZ`], the rule `locate_growth` uses
/// within one trial) from below `LOW_BAND_HZ` is a drift being learned;
/// narrow above it, a band the model gets wrong (a cutoff below it); wider,
/// a broadband slow growth (the gain). A span from 0 Hz up to 1 kHz starts
/// in the low band but is broadband: it gets the gain, not "a narrow band".
fn trend_remedy(band_hz: [f64; 2]) -> Remedy {
    let [lo, hi] = band_hz;
    let narrow = hi <= nonrepeating::LOW_BAND_HZ || (lo > 0.0 && hi <= 2.0 * lo);
    match narrow {
        true if lo < nonrepeating::LOW_BAND_HZ => Remedy::LowBand { band_hz },
        true => Remedy::QFilter { below_hz: lo },
        false => Remedy::LowerGain,
    }
}

/// Where the tripped signal grew and what to do about it.
fn locate(report: &mut GuardReport, input: &GuardInput, sigma_mm: &[f64]) {
    // A sign flip explains everything else.
    if let Some(c) = report
        .checks
        .iter()
        .find(|c| c.tripped && c.against == "sign")
    {
        report.remedy = Some(Remedy::SignFlip {
            correlation: c.ratio,
            ratio: c.measured_rms_um / c.reference_rms_um.max(f64::MIN_POSITIVE),
        });
        report.growth_signal = Some(c.signal.clone());
        return;
    }
    // The trend test names its band.
    if let Some(t) = report.trend.clone() {
        report.remedy = Some(trend_remedy(t.band_hz));
        report.growth_signal = Some(t.signal.clone());
        return;
    }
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
        Some(g) if g.narrow && g.band_hz[0] < nonrepeating::LOW_BAND_HZ => {
            Remedy::LowBand { band_hz: g.band_hz }
        }
        Some(g) if g.narrow => Remedy::QFilter {
            below_hz: g.band_hz[0],
        },
        Some(_) if per_trial < 2.0 => Remedy::LowerGain,
        Some(_) => Remedy::CheckModel,
        None => Remedy::LowerGain,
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
            let band = match c.band.as_str() {
                "full" => String::new(),
                "pass" => " in Q's pass band (below twice its cutoff)".to_string(),
                "above" => " above Q's pass band (twice its cutoff)".to_string(),
                b => format!(" in {b}"),
            };
            match c.against.as_str() {
                "trend" => {
                    let t = report.trend.as_ref();
                    format!(
                        "RMS {}{band} rose over the last {} trials, {} -> {} um ({:.1} % per trial; Mann-Kendall S = {} >= {}, which a stationary loop reaches with probability {:.1e} per band)",
                        c.signal,
                        t.map_or(0, |t| t.trials),
                        short(c.reference_rms_um),
                        short(c.measured_rms_um),
                        100.0 * t.map_or(0.0, |t| t.growth_per_trial),
                        t.map_or(0, |t| t.s),
                        t.map_or(0, |t| t.threshold),
                        t.map_or(0.0, |t| t.false_alarm_per_band),
                    )
                }
                "sign" => format!(
                    "RMS {}{band} = {} um is {:.2}x the previous trial's {} um with the same shape (correlation {:.3}) ({})",
                    c.signal,
                    short(c.measured_rms_um),
                    c.measured_rms_um / c.reference_rms_um.max(f64::MIN_POSITIVE),
                    short(c.reference_rms_um),
                    c.ratio,
                    c.file
                ),
                _ => format!(
                    "RMS {}{band} = {} um is over {} x sqrt(({} um {})^2 + ({} um that noise can explain)^2) = {} um ({})",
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
                ),
            }
        })
        .collect();
    // Not "raise w_s": in eq. (5) w_s weighs the size of f_{j+1}, so it
    // pulls r towards the start and u towards 0 (the update's own
    // prediction gets worse); a smaller gain takes a smaller share of the
    // same update and converges wherever gain 1 does (`law`).
    let _ = weights;
    let lower = "lower [learning] gain (e.g. 0.5: each trial then takes that share of the update; \
         any gain in (0, 1] converges where gain 1 does) or set [learning] averaging_trials, or measure the FRF \
         (`milc identify RECORD --frf FRF.csv`) and run `milc tune --config C --frf FRF.csv --out TUNED.toml` \
         for a certified filter and gain"
        .to_string();
    let where_ = match (&report.growth, &report.growth_signal, &report.trend) {
        (_, Some(sig), Some(t)) => {
            format!(" {sig} grew in {:.0}-{:.0} Hz.", t.band_hz[0], t.band_hz[1])
        }
        (Some(g), Some(sig), None) => format!(
            " {sig} grew in {:.1}-{:.1} Hz (most at {:.1} Hz), between t = {:.3} and {:.3} s.",
            g.band_hz[0], g.band_hz[1], g.peak_hz, g.time_s[0], g.time_s[1]
        ),
        _ => String::new(),
    };
    let (key, advice) = match &report.remedy {
        Some(Remedy::SignFlip { correlation, ratio }) => {
            return Error::Usage(format!(
                "{}: refused: {}; nothing was written. The error is {ratio:.2}x the previous trial's with its shape \
                 unchanged (correlation {correlation:.3}): the feedforward was played with a sign or channel error \
                 (u or r negated, the channels swapped, or scaled): check how the controller plays ff_NN.csv \
                 (the sign of the velocity-command offset u and of r, their units) before learning again; \
                 no setting of [learning] cures this. Pass --override-guard to learn anyway",
                trial.display(),
                what.join("; "),
            ));
        }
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
        Some(Remedy::LowBand { band_hz }) => (
            "learning.gain",
            format!(
                "That is a narrow band at {:.1}-{:.1} Hz, where no Q cutoff can lie below it: a slow disturbance that changes from trial to \
                 trial (thermal drift, an offset, floor vibration) being learned: average it instead: {lower}",
                band_hz[0], band_hz[1]
            ),
        ),
        Some(Remedy::CheckModel) => (
            "learning",
            "The growth is broadband and fast: the model is far off (its gain, the units of a signal, a delay); \
             check the recording (units and signs of y_m, y_t, u against the config) and re-identify \
             the model (`milc identify`); do not learn until then"
                .to_string(),
        ),
        Some(Remedy::NotLocated) => (
            "learning.gain",
            format!(
                "Without the previous trial's file the growth is not located: if it grows in a narrow band, \
                 filter the update below it ([learning] q_cutoff_hz, see `milc certify`); if broadband, {lower}"
            ),
        ),
        Some(Remedy::LowerGain) | None => (
            "learning.gain",
            format!("The growth is broadband and slow: {lower}"),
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
pub(crate) fn short(v: f64) -> String {
    if v != 0.0 && !(1e-3..1e5).contains(&v.abs()) {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
}

/// The guard reports of the trials before `trial_NN*.csv`, newest first,
/// from the sidecars `ff_NN.json` (trial `NN-1`), `ff_{NN-1}.json`, ...:
/// at most `k`, stopping at the first that is missing, unreadable, `milc
/// init`'s, or of another length of trial (another task). For the trend
/// test and the recent residual levels; a sidecar written before those
/// existed holds no bands and no residual levels, and counts as none.
pub fn recent_reports(trial: &Path, k: usize, samples: usize) -> Vec<GuardReport> {
    let Some((nn, width)) = crate::io::naming::trial_index(trial) else {
        return vec![];
    };
    let dir = crate::io::naming::folder_of(trial);
    let mut out = vec![];
    for i in (1..=nn).rev().take(k) {
        let side = dir.join(format!("ff_{i:0width$}.json"));
        let Ok(text) = std::fs::read_to_string(&side) else {
            break;
        };
        let Ok(v) = serde_json::from_str::<serde_json::Value>(text.trim_start_matches('\u{feff}'))
        else {
            break;
        };
        if v.get("samples").and_then(|n| n.as_u64()) != Some(samples as u64) {
            break;
        }
        let Some(Ok(g)) = v
            .get("guard")
            .map(|g| serde_json::from_value::<GuardReport>(g.clone()))
        else {
            break;
        };
        out.push(g);
    }
    out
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

    /// A trend's remedy follows its located span's width, not only where it
    /// starts: the span from 0 Hz to 1 kHz (the flexible axis's tuned DILC
    /// loop's octaves) was called "a narrow band" and told to average.
    /// The limit's formula is printed beside the limit, before a clause
    /// that qualifies the verdict (issue 22: it was attached to "the
    /// previous trial"); and the formula is the limit's value.
    #[test]
    fn guard_line_keeps_the_formula_beside_the_limit() {
        let (reference, allowance, factor) = (0.30_f64, 0.40_f64, 1.2);
        let limit = factor * (reference * reference + allowance * allowance).sqrt();
        let check = GuardCheck {
            signal: "e_z".into(),
            against: "prediction".into(),
            band: "full".into(),
            file: "ff_02.json".into(),
            reference_rms_um: reference,
            allowance_um: allowance,
            limit_um: limit,
            measured_rms_um: 1.1 * limit,
            ratio: 1.1 * limit / reference,
            tripped: false,
        };
        let report = GuardReport {
            factor,
            checks: vec![check],
            ..Default::default()
        };
        let line = &report.lines()[0];
        let expected = format!(
            "over the limit {} = 1.2 x sqrt(0.3000^2 + 0.4000^2) um, but it fell since the previous trial",
            short(limit)
        );
        assert!(line.ends_with(&expected), "{line}");
        assert_eq!(short(limit), "0.6000");
    }

    #[test]
    fn trend_remedy_follows_the_span() {
        assert_eq!(trend_remedy([0.0, 1024.0]), Remedy::LowerGain);
        assert_eq!(trend_remedy([2.0, 256.0]), Remedy::LowerGain);
        assert_eq!(
            trend_remedy([0.0, 2.0]),
            Remedy::LowBand {
                band_hz: [0.0, 2.0]
            }
        );
        assert_eq!(
            trend_remedy([2.0, 4.0]),
            Remedy::LowBand {
                band_hz: [2.0, 4.0]
            }
        );
        assert_eq!(
            trend_remedy([256.0, 512.0]),
            Remedy::QFilter { below_hz: 256.0 }
        );
    }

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
            residual: None,
            history: &[],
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
