//! Norm-optimal iterative learning control: the learning models (`H_D`,
//! App. B; `H_M`, eq. 27 / Lemma 1), the weights of eq. (5), the exact
//! minimiser by two routes (dense [`lifted`], eqs. 7-8; O(N) [`riccati`]),
//! the update step on trial data ([`update`]) and the noncausal inverse
//! `r_0 = P_z^{-1} r_d` ([`inverse`]).
//!
//! The learning law as it is played on a machine: the norm-optimal update
//! of eq. (5) (the solver's `Delta*`), the robustness filter `Q` in the
//! standard form, and a learning gain that falls once the repeating error
//! is learned, so that the feedforward stops taking up each trial's noise.
//!
//! # The law
//!
//! With `f_b` the feedforward the loop plays without learning (`milc
//! init`'s `ff_00`: `u = 0` and, for MILC, the model's inverse
//! `r_0 = P_z^{-1} r_d`; `r_d` when learning from an older model file without
//! `P_z`) and `l_j = f_j - f_b` what has been learned,
//!
//! ```text
//! F_j     = f_b + Q (l_j + Delta*_j)          (standard form, the default)
//! F_j     = f_j + Q Delta*_j                  (q_form = "increment")
//! f_{j+1} = f_j + gamma_j (F_j - f_j)         (gain gamma_j in (0, 1])
//! ```
//!
//! `l_j + Delta*_j = L_u f_j + L_e e_j - f_b` is the paper's update
//! (eqs. 7-8) less the nominal feedforward, so with `gamma = 1` the
//! standard form is `f_{j+1} - f_b = Q (L_u f_j + L_e e_j - f_b)`, the
//! robust ILC law of Norrlöf & Gunnarsson ("Time and frequency domain
//! convergence properties in iterative learning control", Int. J. Control
//! 75(14), 2002) and Bristow, Tharayil & Alleyne ("A survey of iterative
//! learning control", IEEE CSM 26(3), 2006, eq. 12). `Q` is the zero-phase
//! low-pass of `law::qfilter` with the edges of
//! [`ZeroPhaseLowPass::apply_increment`]: zero before the start (the axis
//! at rest in the nominal loop), the last value held after the end (a
//! static correction passes at full gain).
//!
//! # Why the standard form
//!
//! At a frequency where the update alone has the factor `mu` (the
//! eigenvalue of `T_f = L_u - L_e G` for the true loop `G`; `mu = 0` where
//! the model is exact), the standard form has `q mu` and the increment form
//! `1 - q (1 - mu)`. Where the model's phase is off by more than 90 degrees
//! (a mode or a delay it lacks) `|mu| > 1`, and:
//!
//! - standard form: `|q mu| < 1` as soon as `q < 1/|mu|`: in the stop band
//!   the learned signal is forgotten and the iteration contracts,
//!   whatever the model's phase there;
//! - increment form: `|1 - q (1 - mu)| > 1` for every `q > 0` when
//!   `Re mu > 1`: `Q` slows the growth but never stops it.
//!
//! What the standard form gives up: its fixed point is
//! `l_inf = q L_e e_d / (1 - q + q lambda)` per frequency (`lambda = 1 -
//! mu`), so the converged error is `e_d (1 - q) / (1 - q + q lambda)`: in
//! the pass band (`q = 1`) zero as without `Q`, in the stop band (`q = 0`)
//! the error of the nominal feedforward `f_b` (the model's inverse: what
//! the axis plays before any learning), and between them a share of it.
//! With `f_b = r_d` instead, the stop band would also lose the inverse's
//! deflection compensation: on `configs/axis_x_flexible.toml` at an 86 Hz
//! cutoff RMS e_z(30) 0.18 um against 0.075 um. With the 4th-order Butterworth passed forward and
//! backward (`q = 1/(1 + (f/f_c)^8)`), `1 - q` is 0.4 % at half the cutoff
//! and 50 % at the cutoff: learn below the cutoff, not at it.
//!
//! # The gain, and noise
//!
//! A trial's error is the repeating error plus the trial's own noise `n_j`
//! (encoder noise and quantisation, vibration, drift). At `gamma = 1` the
//! update copies `n_j` into `f_{j+1}` (the model's inverse of it, in the
//! pass band), and the next trial's error carries `n_{j+1} - n_j`: sqrt 2
//! of the floor, and the feedforward's content at the noise's frequencies
//! grows. With `gamma`, the learned noise is an exponential average over
//! about `1/gamma` trials: in the pass band, where the model is right, the
//! error's non-repeating variance is `sigma^2 (1 + gamma / (2 - gamma))`.
//!
//! The gain is chosen per trial as the Wiener (shrinkage) weight of the
//! measured error, estimated from the run's last two trials. With
//! `e_j = d_j + n_j` (`d` the repeating error still to learn, `n` the
//! trial's noise), the optimal scalar weight of the measurement is
//! `|d|^2 / (|d|^2 + sigma^2)`; two trials give it without a noise level,
//! `<e_j, e_{j-1}> ~ |d|^2` and `<e_j, e_j> ~ |d|^2 + sigma^2`, so
//!
//! ```text
//! gamma_j = clamp(<e_j, e_{j-1}> / <e_j, e_j>,  1 / M,  gamma_0)
//! ```
//!
//! in Q's pass band (where the update acts), weighted by `W_q`, with
//! `M = averaging_trials`. While a repeating error is left (a loop still
//! converging, a drift, the lead error growing with wear, a changed load)
//! the two trials agree and the gain stays near `gamma_0`; once only noise
//! is left they do not (under noise alone, at gain `gamma`, `<e_j,
//! e_{j-1}> = -gamma sigma^2 / (2 - gamma)` in the pass band where the
//! model is right: slightly negative), and the gain falls to `1/M`: the
//! learned noise is then an average over about `M` trials. This is the
//! iteration-varying gain of stochastic approximation in ILC (Butcher,
//! Karimi & Longchamp, "A statistical analysis of certain iterative
//! learning control algorithms", Int. J. Control 81(1), 2008: a gain
//! decreasing to zero makes the learned input converge to the noise-free
//! optimum), with the gain taken from the data instead of a fixed `1/j`
//! schedule, which would stop following a repeating error that changes,
//! and instead of a configured noise level, which is easily off (measured
//! while the axis moves, where the encoder's quantisation is noise, and
//! used at rest, where it is not). Without the previous trial (a first
//! trial, a trial outside a run) the gain is `gamma_0`.
//!
//! Stability does not depend on the gains: the map of one trial is
//! `(1 - gamma) I + gamma T` (`T` the map at `gamma = 1`), whose
//! eigenvalues `1 - gamma + gamma mu` lie inside the unit circle for every
//! `gamma` in (0, 1] when those of `T` do, and all these maps commute, so
//! any sequence of gains converges where `T` does (`milc certify`).

pub mod basis;
pub mod budget;
pub mod convergence;
pub mod dare;
pub mod inverse;
pub mod lifted;
pub mod model;
pub mod model_file;
pub mod qfilter;
pub mod riccati;
pub mod settings;
pub mod step;
pub mod update;
pub use model::{LearningModel, Weights};
pub use settings::{LearningSection, Method, QForm, Solver as SolverKind, Weight};
pub use update::{Solution, Solver};

use serde::{Deserialize, Serialize};

use crate::law::qfilter::QFilter;
use crate::law::settings::DEFAULT_AVERAGING_TRIALS;
use crate::law::update::cost;
use crate::lti::filter::ZeroPhaseLowPass;
use crate::lti::StateSpace;
use crate::metrics::UM_PER_MM;

/// The law's settings beside the model and its weights.
#[derive(Debug, Clone, PartialEq)]
pub struct Law {
    pub form: QForm,
    /// `gamma_0`, the largest gain.
    pub gain: f64,
    /// The smallest gain, `1 / averaging_trials`.
    pub min_gain: f64,
    /// The pass-band RMS of the non-repeating error per error channel of
    /// the model, mm (`milc tune`): reported beside the trial's pass-band
    /// error, so the sidecar says how far above its floor a trial is.
    pub noise_mm: Option<Vec<f64>>,
    /// Adapt the gain from the last two trials (module doc); false: `gamma_0` always.
    pub adaptive: bool,
}

impl Default for Law {
    /// The paper's law: full step, no noise model.
    fn default() -> Self {
        Law {
            form: QForm::Standard,
            gain: 1.0,
            min_gain: 1.0 / DEFAULT_AVERAGING_TRIALS,
            noise_mm: None,
            adaptive: false,
        }
    }
}

impl Law {
    /// From `[learning]`, for the error channels of `method` (MILC
    /// `[e_c, e_z]`, DILC `[e_z]`).
    pub fn new(method: Method, l: &LearningSection) -> Self {
        let noise_mm = l.noise_um.map(|n| match method {
            Method::Milc => vec![n.channel(0) / UM_PER_MM, n.channel(1) / UM_PER_MM],
            Method::Dilc => vec![n.channel(1) / UM_PER_MM],
        });
        Law {
            form: l.q_form,
            gain: l.gain.unwrap_or(1.0),
            min_gain: 1.0 / l.averaging_trials.unwrap_or(DEFAULT_AVERAGING_TRIALS),
            noise_mm,
            adaptive: l.averaging_trials.is_some_and(|m| m > 1.0),
        }
    }

    /// True for the paper's law with no filter: the solver's update as it is.
    pub fn is_plain(&self, q: Option<&QFilter>) -> bool {
        q.is_none() && self.gain == 1.0 && !self.adaptive
    }
}

/// What the law did in one step (in the sidecar, `law`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LawReport {
    /// `standard` or `increment`.
    pub q_form: QForm,
    /// The gain `gamma_j` this step used.
    pub gain: f64,
    /// `<e_j, e_{j-1}> / <e_j, e_j>` in Q's pass band (W_q-weighted), the
    /// adaptive gain's estimate of the repeating share of this trial's
    /// error, when the previous trial was at hand.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error_correlation: Option<f64>,
    /// This trial's error RMS in Q's pass band, um, per error channel
    /// (with `noise_um` only: empty otherwise).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub passband_rms_um: Vec<f64>,
    /// The configured noise floor (`noise_um`), per error channel, when set.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_um: Option<Vec<f64>>,
}

/// The step as written: the solver's norm-optimal `sol` for the
/// feedforward `f`, nominal feedforward `base` (per channel; `None`: zero)
/// and error `e`, through the
/// law (module doc), with the model `h`'s prediction of what the written
/// feedforward does, `e_{j+1} = e_j - h (f_{j+1} - f_j)` (eq. 9), and the
/// cost of eq. (5) for it.
#[allow(clippy::too_many_arguments)]
pub fn apply(
    law: &Law,
    q: Option<&QFilter>,
    h: &StateSpace,
    w: &Weights,
    base: &[Option<&[f64]>],
    f: &[&[f64]],
    e: &[&[f64]],
    sol: Solution,
    previous: Option<&Previous>,
) -> (Solution, LawReport) {
    // This trial's errors in the pass band, for the report against
    // `noise_um` and for the adaptive gain (`passband_errors`).
    let lp = passband_filter(q);
    let plain = q.is_none() && !law.adaptive && law.gain == 1.0;
    // In place, in the solver's own buffers: at N = 1e6 every copy of a
    // channel is 8 MB (`scripts/bench.sh`). Q's filtering does not read the
    // pass-band errors, so the two run side by side (`crate::parallel`).
    let Solution {
        mut f_next,
        mut delta,
        mut e_pred,
        cost: solved_cost,
    } = sol;
    let n = e.first().map_or(0, |v| v.len());
    let (band, ()) = crate::parallel::both(
        n,
        || passband_errors(law, lp.as_ref(), e, previous),
        || {
            if !plain {
                filter_by_q(law, q, base, f, &mut f_next, &mut delta);
            }
        },
    );
    let report = |gain: f64, c: Option<f64>| LawReport {
        q_form: law.form,
        gain,
        error_correlation: c,
        passband_rms_um: band
            .mean_squares
            .iter()
            .map(|m| m.sqrt() * UM_PER_MM)
            .collect(),
        noise_um: law
            .noise_mm
            .as_ref()
            .map(|s| s.iter().map(|v| v * UM_PER_MM).collect()),
    };
    if plain {
        let sol = Solution {
            f_next,
            delta,
            e_pred,
            cost: solved_cost,
        };
        return (sol, report(1.0, None));
    }
    let (gain, corr) = gain_for(law, w, &band, previous);
    for (i, (next, d)) in f_next.iter_mut().zip(delta.iter_mut()).enumerate() {
        for ((n, a), d) in next.iter_mut().zip(f[i].iter()).zip(d.iter_mut()) {
            *d = gain * (*n - a);
            *n = a + *d;
        }
    }
    let inputs: Vec<&[f64]> = delta.iter().map(|d| d.as_slice()).collect();
    let dy = h.forced_response(&inputs);
    for ((p, e), d) in e_pred.iter_mut().zip(e).zip(&dy) {
        for ((p, a), b) in p.iter_mut().zip(e.iter()).zip(d) {
            *p = a - b;
        }
    }
    let cost = cost(w, &e_pred, &delta, &f_next);
    (
        Solution {
            f_next,
            delta,
            e_pred,
            cost,
        },
        report(gain, corr),
    )
}

/// The run's previous trial (the same reference), for the adaptive gain.
#[derive(Debug, Clone)]
pub struct Previous {
    /// Its error channels (as `e`), mm.
    pub e: Vec<Vec<f64>>,
}

/// The Wiener gain from two trials (module doc): the W_q-weighted
/// correlation of this trial's pass-band error with the previous trial's,
/// over this trial's pass-band power, clamped to `[1/M, gamma_0]`; and the
/// correlation it was judged by.
fn gain_for(
    law: &Law,
    w: &Weights,
    band: &Passband,
    previous: Option<&Previous>,
) -> (f64, Option<f64>) {
    let Some(p) = previous.filter(|_| law.adaptive) else {
        return (law.gain, None);
    };
    let (mut cross, mut power) = (0.0, 0.0);
    for (((a, before), b), wq) in band.now.iter().zip(&p.e).zip(&band.before).zip(&w.q) {
        if a.len() != before.len() {
            return (law.gain, None);
        }
        cross += wq * a.iter().zip(b.iter()).map(|(x, y)| x * y).sum::<f64>();
        power += wq * a.iter().map(|x| x * x).sum::<f64>();
    }
    if power.is_nan() || power <= 0.0 {
        return (law.gain, None);
    }
    let c = cross / power;
    (c.clamp(law.min_gain.min(law.gain), law.gain), Some(c))
}

/// `x` in the pass band: through `lp` with the learned signal's edges
/// (`ZeroPhaseLowPass::apply_increment_in_place`, one copy and no
/// reversal: at N = 1e6 this is most of what measuring the band costs).
/// The errors in the pass band, each filtered once (two filter passes per
/// error channel: `scripts/bench.sh`).
struct Passband {
    /// This trial's and the previous trial's, per error channel: only when
    /// the adaptive gain reads them (8 MB a channel at N = 1e6).
    now: Vec<Vec<f64>>,
    before: Vec<Vec<f64>>,
    /// This trial's mean squares, with `noise_um` only.
    mean_squares: Vec<f64>,
}

fn passband_errors(
    law: &Law,
    lp: Option<&ZeroPhaseLowPass>,
    e: &[&[f64]],
    previous: Option<&Previous>,
) -> Passband {
    let keep = law.adaptive && previous.is_some();
    let (now, before) = match previous.filter(|_| keep) {
        Some(p) => (
            e.iter().map(|v| in_band(lp, v)).collect(),
            p.e.iter().map(|v| in_band(lp, v)).collect(),
        ),
        None => (vec![], vec![]),
    };
    let mean_squares: Vec<f64> = match (&law.noise_mm, keep) {
        (None, _) => vec![],
        (Some(_), true) => now.iter().map(|v| mean_square(v)).collect(),
        (Some(_), false) => e.iter().map(|v| mean_square(&in_band(lp, v))).collect(),
    };
    Passband {
        now,
        before,
        mean_squares,
    }
}

/// `F_j` per channel into `f_next` (Q in its form); `delta` holds the
/// solver's change and, with Q on the increment, is filtered in place.
fn filter_by_q(
    law: &Law,
    q: Option<&QFilter>,
    base: &[Option<&[f64]>],
    f: &[&[f64]],
    f_next: &mut [Vec<f64>],
    delta: &mut [Vec<f64>],
) {
    let Some(q) = q else { return };
    for (i, (next, d)) in f_next.iter_mut().zip(delta.iter_mut()).enumerate() {
        let qi = q.channel(i);
        match law.form {
            QForm::Standard => {
                // next = f + Delta*: Q acts on next - base (`None`: 0).
                let b = base.get(i).copied().flatten();
                if let Some(b) = b {
                    next.iter_mut().zip(b).for_each(|(n, b)| *n -= b);
                }
                qi.apply_increment_in_place(next);
                if let Some(b) = b {
                    next.iter_mut().zip(b).for_each(|(n, b)| *n += b);
                }
            }
            QForm::Increment => {
                qi.apply_increment_in_place(d);
                for ((n, a), b) in next.iter_mut().zip(f[i].iter()).zip(d.iter()) {
                    *n = a + b;
                }
            }
        }
    }
}

fn in_band(lp: Option<&ZeroPhaseLowPass>, x: &[f64]) -> Vec<f64> {
    let mut y = x.to_vec();
    if let Some(lp) = lp {
        lp.apply_increment_in_place(&mut y);
    }
    y
}

/// The zero-phase low-pass at Q's lowest cutoff (the band the update acts
/// in); `None` without Q (the whole band).
fn passband_filter(q: Option<&QFilter>) -> Option<ZeroPhaseLowPass> {
    q.and_then(|q| {
        let fc = q.cutoffs_hz().into_iter().fold(f64::INFINITY, f64::min);
        ZeroPhaseLowPass::new(fc, q.ts()).ok()
    })
}

fn mean_square(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64
}
