//! The `[learning]` section: method, solver and the weights of eq. (5),
//! with the checks that keep the update well posed.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{num, Error, Result};

/// Largest weight (`wq` = 2e12 per mm^2 on the shipped axis).
pub const WEIGHT_MAX: f64 = 1e30;
/// Largest `wq / (wr + ws)` (per channel pair).
pub const MAX_WEIGHT_RATIO: f64 = 1e24;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    Milc,
    Dilc,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Solver {
    #[default]
    Riccati,
    Lifted,
}

/// A weight: one value for every channel, or one per channel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Weight {
    Scalar(f64),
    Pair([f64; 2]),
}

impl Weight {
    /// The weight of channel `i` of two (a scalar applies to both).
    pub fn channel(&self, i: usize) -> f64 {
        match self {
            Weight::Scalar(w) => *w,
            Weight::Pair(p) => p[i],
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearningSection {
    pub method: Method,
    #[serde(default)]
    pub solver: Solver,
    /// Error weight: scalar or `[w_motor, w_table]` (on `[e_c, e_z]`).
    pub wq: Weight,
    /// Change weight: scalar or `[w_u, w_r]` (on `f_{j+1} - f_j`).
    pub wr: Weight,
    /// Size weight: scalar or `[w_u, w_r]` (on `f_{j+1}`).
    pub ws: Weight,
    /// The robustness filter's cutoff, Hz: scalar or `[u, r]`; absent = no
    /// filter (see `law::qfilter`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_cutoff_hz: Option<Weight>,
    /// Where `Q` acts (`law`): on the whole learned signal (the
    /// standard form, the default) or on the increment only.
    #[serde(default, skip_serializing_if = "QForm::is_standard")]
    pub q_form: QForm,
    /// The learning gain `gamma_0` in (0, 1]: each trial moves the
    /// feedforward this share of the way to the update (`law`).
    /// Absent: 1 (the paper's full step).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gain: Option<f64>,
    /// The non-repeating error's RMS in Q's pass band, um, `[e_c, e_z]`
    /// (or one value for both), as `milc tune` measures it: the floor the
    /// sidecar compares each trial's pass-band error with.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_um: Option<Weight>,
    /// The noise-averaging horizon, trials: with it the gain adapts from
    /// the run's last two trials (a Wiener weight, `law`) between `gain` and
    /// `1 / averaging_trials`, so that the feedforward stops taking up each
    /// trial's noise once the repeating error is learned. Absent: the gain
    /// stays `gain`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub averaging_trials: Option<f64>,
    /// `[learning.basis]`: learn the feedforward as parameters of named
    /// functions of `r_d` (`law::basis`, issue 25).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub basis: Option<crate::law::basis::BasisSection>,
}

/// Default noise-averaging horizon: the converged pass-band error is then
/// `sqrt(1 + 1/(2M - 1)) = 1.013` times the floor (`law`), and a
/// change of the repeating error is followed within about `M` trials.
pub const DEFAULT_AVERAGING_TRIALS: f64 = 20.0;

/// Where the robustness filter `Q` acts (`law`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum QForm {
    /// `f_{j+1} = Q (L_u f_j + L_e e_j)` on the learned signal (Norrlof &
    /// Gunnarsson 2002; Bristow, Tharayil & Alleyne 2006): contracts in
    /// Q's stop band whatever the model's phase there.
    #[default]
    Standard,
    /// `f_{j+1} = f_j + Q Delta*`: learning stops in the stop band instead
    /// of forgetting; a wrongly modelled band grows slowly.
    Increment,
}

impl QForm {
    pub fn is_standard(&self) -> bool {
        *self == QForm::Standard
    }
}

impl LearningSection {
    /// `q_cutoff_hz` strictly between 0 and the Nyquist frequency on every channel.
    pub fn check_q_cutoff(&self, path: &Path, sample_rate_hz: f64) -> Result<()> {
        let Some(q) = self.q_cutoff_hz else {
            return Ok(());
        };
        let nyquist = sample_rate_hz / 2.0;
        for i in 0..2 {
            let v = q.channel(i);
            if !(v.is_finite() && v > 0.0 && v < nyquist) {
                return Err(Error::config(
                    path,
                    "learning.q_cutoff_hz",
                    format!(
                        "must lie between 0 and the Nyquist frequency {nyquist} Hz, found {}; \
                         leave it out for no filter",
                        num(v)
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Weights in range, and `D'QD + R + S` positive definite per channel,
    /// numerically so: beyond `wq / (wr + ws) = MAX_WEIGHT_RATIO` the normal
    /// matrix is singular in double precision.
    pub fn check(&self, path: &Path) -> Result<()> {
        let l = self;
        if let Some(g) = l.gain {
            if !(g.is_finite() && g > 0.0 && g <= 1.0) {
                return Err(Error::config(
                    path,
                    "learning.gain",
                    format!(
                        "must lie in (0, 1] (the share of the update taken per trial), found {}",
                        num(g)
                    ),
                ));
            }
        }
        if let Some(n) = l.noise_um {
            for i in 0..2 {
                let v = n.channel(i);
                if !(v.is_finite() && v >= 0.0 && v < 1e6) {
                    return Err(Error::config(
                        path,
                        "learning.noise_um",
                        format!(
                            "must be a finite RMS in um, >= 0, found {}; `milc tune` measures it",
                            num(v)
                        ),
                    ));
                }
            }
        }
        if let Some(m) = l.averaging_trials {
            if !(m.is_finite() && (1.0..=1e6).contains(&m)) {
                return Err(Error::config(
                    path,
                    "learning.averaging_trials",
                    format!(
                        "must be a number of trials between 1 and 1e6, found {}",
                        num(m)
                    ),
                ));
            }
        }
        for (name, w) in [("wq", l.wq), ("wr", l.wr), ("ws", l.ws)] {
            for i in 0..2 {
                let v = w.channel(i);
                let key = format!("learning.{name}");
                let ok = if name == "wq" {
                    v.is_finite() && v > 0.0 && v <= WEIGHT_MAX
                } else {
                    (0.0..=WEIGHT_MAX).contains(&v)
                };
                if !ok {
                    let sign = if name == "wq" { "> 0" } else { ">= 0" };
                    return Err(Error::config(
                        path,
                        key,
                        format!(
                            "must be a finite number {sign} and <= {WEIGHT_MAX:e}, found {}",
                            num(v)
                        ),
                    ));
                }
            }
        }
        // The update needs `D'QD + R + S` positive definite per channel, and
        // numerically so: beyond wq / (wr + ws) = MAX_WEIGHT_RATIO the normal
        // matrix is singular in double precision.
        for i in 0..2 {
            let damp = l.wr.channel(i) + l.ws.channel(i);
            if damp <= 0.0 {
                return Err(Error::config(
                    path,
                    "learning.wr",
                    "wr + ws must be > 0 on every channel (the update is not unique otherwise)",
                ));
            }
            for j in 0..2 {
                let ratio = l.wq.channel(j) / damp;
                if ratio.is_nan() || ratio > MAX_WEIGHT_RATIO {
                    return Err(Error::config(
                        path,
                        "learning.wr",
                        format!(
                            "wq / (wr + ws) = {ratio:e} exceeds {MAX_WEIGHT_RATIO:e}: the update is numerically singular; raise wr or ws (the shipped axis has 1e11)"
                        ),
                    ));
                }
            }
        }
        Ok(())
    }
}
