//! A convergence certificate from a measured FRF (`milc certify`): does the
//! learning iteration of the config (its loop, its model, its weights)
//! contract on the machine that was measured, line by line?
//!
//! # The iteration in the frequency domain
//!
//! The update of eqs. (7)-(8) is `f_{j+1} = L_u f_j + L_e e_j` with
//! `L_u = X^{-1} (H^T W_q H + W_r)`, `L_e = X^{-1} H^T W_q`,
//! `X = H^T W_q H + W_s + W_r`. For a long trial, away from its two ends,
//! the lifted (Toeplitz) `H` acts on a stationary sinusoid as its frequency
//! response `H(w) = H(e^{j w Ts})`, and `H^T` (the time-reversed, noncausal
//! adjoint) as `H(w)^*`; the diagonal weights act as the constant matrices
//! `Q = diag(q_i)`, `R = diag(r_i)`, `S = diag(s_i)`. So at each line
//!
//! ```text
//! X = H^* Q H + R + S,   L_u = X^{-1} (H^* Q H + R),   L_e = X^{-1} H^* Q.
//! ```
//!
//! The machine is `G(w)`, not `H(w)`: built with the same loop formulas
//! (eq. 27 for MILC, App. B for DILC) from the *measured* `P_x`, `P_z` and
//! the config's `C_p`, `C_v`, `G_i`. The trial error is `e_j = e_d - G f_j`
//! (`e_d`: the error with no feedforward, `[0; r_d]` for MILC plus the
//! repeating disturbance), the same every trial. Eliminating `e_j`:
//!
//! ```text
//! f_{j+1} = T_f f_j + L_e e_d,   T_f = L_u - L_e G = X^{-1} (R + H^* Q (H - G)),
//! ```
//!
//! the map of `f` (eq. 34 with `G` for `H_M`). With `G = H` it is
//! `X^{-1} R`, Theorem 2's contraction. For the error, with `G` square and
//! invertible (2x2 for MILC, scalar for DILC), `f_j = G^{-1} (e_d - e_j)`
//! and
//!
//! ```text
//! e_{j+1} - e_inf = T_e (e_j - e_inf),   T_e = G T_f G^{-1},
//! ```
//!
//! The cost of eq. (5) measures the error in `||e||_Q`, so the factor by
//! which one trial's error shrinks at a line, in the norm the update
//! itself minimises, is the largest singular value of the Q-weighted error
//! map, `||Q^{1/2} T_e Q^{-1/2}||_2` ([`LineFactor::contraction`]). Below
//! 1 at every line, the error decreases monotonically in `||.||_Q` from
//! trial to trial (in the large-N approximation).
//!
//! # Why not the singular value of the map of `f`
//!
//! `T_e` and `T_f` are similar, so they share their eigenvalues (the
//! spectral radius, [`LineFactor::spectral_radius`], which decides whether
//! the iteration converges at all), but not their singular values. For
//! MILC, `f = [u; r]` mixes a velocity offset (mm/s) with a position
//! (mm): `||T_f||_2` changes when `r` is rescaled (mm -> um), it has no
//! unit-free meaning. Worse, its value is dominated by the entry
//! `(T_f)_{ur}` (how much `u` moves per mm of `r`): writing `D = H - G`,
//! `T_f = X^{-1} R + X^{-1} H^* Q D`, and near the table mode `P_z`
//! changes fast with the stiffness, so a 5 % stiffness error makes `D`
//! large relative to `H`'s weakest direction while `X^{-1} H^* Q` (a
//! pseudo-inverse of `H` for `q |H|^2 >> r + s`) maps it to
//! `~ H^{-1} D`: a large `u`-per-`r` entry, although
//! `T_e = G T_f G^{-1} = I - G X^{-1} H^* Q (I + ...)`, seen in error
//! units, is close to `I - G H^{-1}`, small where `G ~ H`. The test
//! `certify_five_percent_stiffness_error` shows both: the raw `f`-map
//! gain ([`LineFactor::f_map_gain`]) far above 1 near the table mode, the
//! error map below 1 at every line, and the lifted iteration converging.
//!
//! # The iteration as built: Q, its form, the gain
//!
//! With `[learning] q_cutoff_hz` the update is filtered by the zero-phase
//! low pass `Q_f(w)` (real, between 0 and 1 per channel of `f`;
//! [`q_filter_gain`]), in the form `[learning] q_form` says, relaxed by the
//! gain `gamma = [learning] gain` (default 1, the largest the schedule
//! uses). With `D*_j = L_u f_j + L_e e_j - f_j` the increment of eq. (5):
//!
//! ```text
//! standard:   f_{j+1} = f_j + gamma (f_base + Q (f_j - f_base + D*_j) - f_j)
//!             T = (1 - gamma) I + gamma Q_f T_f
//! increment:  f_{j+1} = f_j + gamma Q D*_j
//!             T = I - gamma Q_f (I - T_f)
//! ```
//!
//! ([`iteration_map`]; without a filter `Q_f = I`). The eigenvalues of the
//! standard form's `T` are `1 - gamma + gamma mu_i` with `mu_i` those of
//! `Q_f T_f`: `rho(Q_f T_f) < 1` certifies every gain in (0, 1] and every
//! schedule of them (the maps commute).
//!
//! # What is certified per line
//!
//! With `M = W^{1/2} G T G^{-1} W^{-1/2}` the `W_q`-weighted error map of
//! one trial (`W = W_q`, the cost's error weight):
//!
//! - the one-step factor `||M||_2` (below 1: the error shrinks every trial,
//!   "monotone");
//! - the spectral radius `rho(M) = rho(T)` (below 1: it converges in the
//!   long run);
//! - the growth within the trial budget `K`, `G_K = max_{1 <= k <= K}
//!   ||M^k||_2` ([`growth`]): a non-normal `M` can make the error grow for a
//!   while before it decays, and a `rho` just above 1 grows only by
//!   `rho^K`. The allowance is [`GROWTH_ALLOWANCE`] (10 %).
//!
//! The verdict ([`Verdict`]): "monotone" (`||M|| <= 1`), "converges, not
//! monotone" (`rho < 1`, `G_K` within the allowance), "grows" (`rho < 1`,
//! but `G_K` above it: transient growth within `K` trials), "within the
//! budget" (`rho >= 1` yet `G_K` within the allowance: holds for `K`
//! trials, not beyond), "diverging" (`rho >= 1` and `G_K` above the
//! allowance). A line with `rho < 1` is never called diverging.
//!
//! # The margin from the measurement
//!
//! Each measured `P_x`, `P_z` lies within a 95 % confidence disc of the
//! true one ([`MARGIN_CONFIDENCE`]): radius `se sqrt(F)` from the complex
//! standard deviation `se` of the FRF file and the `F(2, 2 (P - 1))`
//! quantile ([`f_quantile_2`]; `ident::frf_file`), widened to the floor
//! where the encoder floor is the larger ([`floor_radius_rel`]). Each of
//! `P_x`, `P_z` is moved to [`MARGIN_DIRECTIONS`] points on its disc's rim
//! (and left at the centre), and the worst factor of those plants counts
//! (the worst over a disc is approximated by its rim's points). An FRF file
//! without `px_se` (written before issue 19) falls back to
//! [`MARGIN_SIGMAS`] times its coherence-formula `std`, which the output
//! says.
//!
//! # What is not certified
//!
//! A line whose disc reaches [`MAX_RADIUS_REL`] of `|P|` is too noisy, and
//! a line whose output is not above the encoder's floor
//! ([`FLOOR_MAX_REL`]: the file's `ym_amp`/`yt_amp` against
//! `ym_floor`/`yt_floor`) is no measurement of the plant: the table's
//! response at 600 Hz under a 0.25 um scale is the quantisation's, not the
//! table's. Both are "uncertified", never diverging; so are the bands below
//! the lowest and above the highest measured line (to Nyquist), which the
//! output names.
//!
//! # What it does not promise
//!
//! The lines between measured lines are not checked (a mode narrower than
//! the line spacing can hide there); the ends of a finite trial are not
//! stationary (the large-N approximation holds away from them); and the
//! machine is assumed linear and time-invariant over the trials (friction,
//! backlash and a drifting disturbance are not in `G`).

mod band;
mod prepared;
mod run;
pub use prepared::{prepare, Prepared};
pub use run::*;

pub mod plot;

pub use band::certify_band;

use nalgebra::{Complex, DMatrix, Matrix2};
use serde::Serialize;

use crate::config::AxisConfig;
use crate::error::{Error, Result};
use crate::ident::frf_file::MeasuredFrf;
use crate::law::model::{LearningModel, Weights};
use crate::law::settings::{LearningSection, QForm};
use crate::law::Method;
use crate::lti::filter::ZeroPhaseLowPass;

type C64 = Complex<f64>;
type CMat = DMatrix<C64>;
type M2 = Matrix2<C64>;

/// Confidence of the disc each measured FRF is moved within.
pub const MARGIN_CONFIDENCE: f64 = 0.95;
/// Old FRF files (no `px_se`): standard deviations of the coherence
/// formula's `std` allowed for instead.
pub const MARGIN_SIGMAS: f64 = 2.0;
/// Points on each disc's rim at which each measured FRF is placed.
pub const MARGIN_DIRECTIONS: usize = 8;
/// A line whose confidence disc reaches this share of `|P|` (for `P_x` or
/// `P_z`) is too noisy to certify anything: the factor of MILC moves by
/// about the relative error of `P_z` there. (0.5: the 95 % disc with 4
/// periods reaches it at a relative complex standard deviation of 0.22.)
pub const MAX_RADIUS_REL: f64 = 0.5;
/// A line whose encoder floor is above this share of its output amplitude
/// (`floor / amp` of `y_m` for `P_x`; of `y_m` and `y_t`, root-sum-square,
/// for `P_z`) is at the encoder floor: not a measurement.
pub const FLOOR_MAX_REL: f64 = 0.2;
/// The largest growth of the weighted error within the trial budget that
/// still counts as holding (10 %).
pub const GROWTH_ALLOWANCE: f64 = 1.1;
/// The trial budget `K` of `milc certify` unless `--trials` says otherwise.
pub const DEFAULT_TRIAL_BUDGET: usize = 1000;
/// `G_K` is not followed beyond this (the line diverges anyway; the value
/// reported is where the count stopped).
pub const GROWTH_CAP: f64 = 1e30;

/// The `1 - alpha` quantile of `F(2, m)`: `(m / 2) (alpha^(-2/m) - 1)`
/// (closed form: `P(F > x) = (1 + 2x/m)^(-m/2)` for 2 numerator degrees of
/// freedom).
pub fn f_quantile_2(m: f64, alpha: f64) -> f64 {
    0.5 * m * (alpha.powf(-2.0 / m) - 1.0)
}

/// The 95 % radius of a circular complex Gaussian with `E |z|^2 = 1`:
/// `sqrt(ln(1 / alpha))` (`|z|^2` is exponential), the factor a floor (an
/// RMS amplitude) is widened by.
pub fn floor_radius_rel() -> f64 {
    (1.0 / (1.0 - MARGIN_CONFIDENCE)).ln().sqrt()
}

/// Magnitude of `learn`'s zero-phase robustness filter at `f_hz` for
/// cutoff `cutoff_hz` at sample period `ts` (`lti::filter`: real, >= 0).
pub fn q_filter_gain(f_hz: f64, cutoff_hz: f64, ts: f64) -> Result<f64> {
    Ok(ZeroPhaseLowPass::new(cutoff_hz, ts)?.gain(f_hz))
}

/// What a line is, for the iteration as built (module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// `||M|| <= 1`: the weighted error never grows.
    Monotone,
    /// `rho < 1` and `G_K` within the allowance.
    ConvergesNotMonotone,
    /// `rho < 1`, but `G_K` above the allowance within the budget.
    Grows,
    /// `rho >= 1`, `G_K` within the allowance: holds for the budget only.
    WithinBudget,
    /// `rho >= 1` and `G_K` above the allowance.
    Diverging,
    /// The confidence disc is too wide ([`MAX_RADIUS_REL`]).
    UncertifiedNoisy,
    /// The output is at the encoder floor ([`FLOOR_MAX_REL`]).
    UncertifiedFloor,
}

impl Verdict {
    /// The words `milc certify` prints.
    pub fn words(&self) -> &'static str {
        match self {
            Verdict::Monotone => "monotone",
            Verdict::ConvergesNotMonotone => "converges, not monotone",
            Verdict::Grows => "grows",
            Verdict::WithinBudget => "within the trial budget (rho >= 1)",
            Verdict::Diverging => "diverging",
            Verdict::UncertifiedNoisy => "uncertified (too noisy)",
            Verdict::UncertifiedFloor => "uncertified (at the encoder floor)",
        }
    }

    pub fn is_certified(&self) -> bool {
        !matches!(self, Verdict::UncertifiedNoisy | Verdict::UncertifiedFloor)
    }

    /// Holds within the budget (the first three and "within the budget").
    pub fn holds(&self) -> bool {
        matches!(
            self,
            Verdict::Monotone | Verdict::ConvergesNotMonotone | Verdict::WithinBudget
        )
    }

    /// The verdict of a measured line from its numbers.
    pub fn of(g: &Growth) -> Verdict {
        if g.one_step <= 1.0 {
            Verdict::Monotone
        } else if g.rho < 1.0 {
            if g.growth <= GROWTH_ALLOWANCE {
                Verdict::ConvergesNotMonotone
            } else {
                Verdict::Grows
            }
        } else if g.growth <= GROWTH_ALLOWANCE {
            Verdict::WithinBudget
        } else {
            Verdict::Diverging
        }
    }
}

/// The numbers of one weighted error map `M` over a trial budget.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Growth {
    /// `||M||_2`.
    pub one_step: f64,
    /// `rho(M)`.
    pub rho: f64,
    /// `G_K = max_{1 <= k <= K} ||M^k||_2` (at most [`GROWTH_CAP`]).
    pub growth: f64,
    /// The `k` of that maximum (where the count stopped when capped or
    /// when `stop_above` was exceeded).
    pub growth_trial: usize,
}

/// Largest singular value of a 2x2 complex matrix: the largest
/// eigenvalue of the Hermitian `M^* M = [[p, q], [q^*, r]]`, `(p + r)/2 +
/// sqrt(((p - r)/2)^2 + |q|^2)` (no cancellation when the two singular
/// values are close, unlike the trace-determinant form).
fn sv2(m: &Matrix2<C64>) -> f64 {
    let (a, b, c, d) = (m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]);
    let p = a.norm_sqr() + c.norm_sqr();
    let r = b.norm_sqr() + d.norm_sqr();
    let q = a.conj() * b + c.conj() * d;
    let h = 0.5 * (p - r);
    (0.5 * (p + r) + (h * h + q.norm_sqr()).sqrt()).sqrt()
}

/// The two eigenvalues of a 2x2 complex matrix, `(a + d)/2 +- sqrt(((a -
/// d)/2)^2 + b c)` (the discriminant without the cancellation of `tr^2 -
/// 4 det` when the eigenvalues are close).
fn eig2(m: &Matrix2<C64>) -> (C64, C64) {
    let (a, b, c, d) = (m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]);
    let mid = (a + d) * 0.5;
    let h = (a - d) * 0.5;
    let disc = csqrt(h * h + b * c);
    (mid + disc, mid - disc)
}

/// `|z|` as `sqrt(x^2 + y^2)`, which `hypot` (`C64::norm`) is to within an
/// ulp at several times the cost (issue 21: a seventh of `certify`), where
/// the squares neither overflow nor underflow.
fn modulus(z: C64) -> f64 {
    let s = z.norm_sqr();
    if s.is_normal() && s < 1e300 {
        s.sqrt()
    } else {
        z.norm()
    }
}

/// A square root of `z` in the algebraic form `sqrt((|z| + |x|) / 2)`
/// and `y / (2 sqrt(...))` (no cancellation), without the polar form's
/// `atan2` and `sin`/`cos` (issue 21: they were a third of `tune`'s
/// time). Either root serves [`eig2`], which uses `+-` the root.
fn csqrt(z: C64) -> C64 {
    let r = modulus(z);
    if r == 0.0 || !r.is_finite() {
        return z.sqrt();
    }
    let a = (0.5 * (r + z.re.abs())).sqrt();
    if z.re >= 0.0 {
        C64::new(a, z.im / (2.0 * a))
    } else {
        C64::new(z.im.abs() / (2.0 * a), a.copysign(z.im))
    }
}

/// A 1x1 or 2x2 map as 2x2 (a scalar `m` as `diag(m, 0)`: the same norm,
/// spectral radius and powers).
fn as2(m: &CMat) -> Matrix2<C64> {
    pad(m, 0.0)
}

/// A 1x1 or 2x2 matrix as 2x2, a scalar `m` as `diag(m, fill)`.
fn pad(m: &CMat, fill: f64) -> M2 {
    let z = C64::new(0.0, 0.0);
    if m.nrows() == 1 {
        Matrix2::new(m[(0, 0)], z, z, C64::new(fill, 0.0))
    } else {
        Matrix2::new(m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)])
    }
}

/// The `n x n` (1 or 2) top-left corner of a padded map.
fn unpad(m: &M2, n: usize) -> CMat {
    CMat::from_fn(n, n, |i, j| m[(i, j)])
}

/// The weights of a map of one or two channels, as 2x2 diagonals. The
/// certificate's per-line algebra runs on stack 2x2 matrices (issue 21:
/// heap-allocated `DMatrix` products were most of `certify`'s time); a
/// DILC map (one channel) is padded so that every inverse exists and
/// every map is zero in the padding: `H = G = diag(x, 1)`, `q = 1`, `r =
/// s = 0` there give `X = diag(x, 1)`, `T_f = diag(t, 0)`, and with the
/// padded identity `diag(1, 0)` the iteration map and the weighted error
/// map are `diag(m, 0)`, what [`as2`] makes of the 1x1 ones.
#[derive(Debug, Clone, Copy)]
pub(super) struct W2 {
    q: [f64; 2],
    r: [f64; 2],
    s: [f64; 2],
    /// `W^{1/2}` and `W^{-1/2}` of the weighted error map.
    sq: M2,
    isq: M2,
    n: usize,
}

impl W2 {
    pub(super) fn of(w: &Weights) -> Self {
        let n = w.q.len();
        let at = |v: &[f64], i: usize, fill: f64| if i < v.len() { v[i] } else { fill };
        let q = [w.q[0], at(&w.q, 1, 1.0)];
        W2 {
            q,
            r: [w.r[0], at(&w.r, 1, 0.0)],
            s: [w.s[0], at(&w.s, 1, 0.0)],
            sq: diag2([q[0].sqrt(), q[1].sqrt()]),
            isq: diag2([1.0 / q[0].sqrt(), 1.0 / q[1].sqrt()]),
            n,
        }
    }
}

fn diag2(v: [f64; 2]) -> M2 {
    let z = C64::new(0.0, 0.0);
    Matrix2::new(C64::new(v[0], 0.0), z, z, C64::new(v[1], 0.0))
}

/// The identity on the map's channels (`diag(1, 0)` for one).
fn id2(n: usize) -> M2 {
    diag2([1.0, if n == 2 { 1.0 } else { 0.0 }])
}

/// The growth of `M` over `budget` trials (see [`Growth`]), with two
/// shortcuts that change no result: `||M^k|| <= ||M||^k`, so `||M|| <= 1`
/// gives `G_K = ||M||`; and for distinct eigenvalues `M^k = l1^k P1 + l2^k
/// P2` (spectral projectors), so once `rho < 1` and `rho^k (||P1|| +
/// ||P2||)` is at most the running maximum no later power can exceed it.
/// `stop_above`: stop as soon as the maximum exceeds it (the caller only
/// asks whether it does), or when `rho^K` already does.
pub fn growth_of(m: &Matrix2<C64>, budget: usize, stop_above: Option<f64>) -> Growth {
    growth_with(m, sv2(m), eig2(m), budget, stop_above)
}

/// [`growth_of`] with `||M||` and the eigenvalues of `M` known.
fn growth_with(
    m: &M2,
    one: f64,
    (l1, l2): (C64, C64),
    budget: usize,
    stop_above: Option<f64>,
) -> Growth {
    let rho = modulus(l1).max(modulus(l2));
    let mut g = Growth {
        one_step: one,
        rho,
        growth: one,
        growth_trial: 1,
    };
    if one <= 1.0 || budget <= 1 {
        return g;
    }
    if let Some(lim) = stop_above {
        if one > lim || (rho > 1.0 && (budget as f64) * rho.ln() > lim.ln()) {
            g.growth = g.growth.max(rho.powf(budget as f64)).min(GROWTH_CAP);
            g.growth_trial = budget;
            return g;
        }
    }
    let id = Matrix2::<C64>::identity();
    let gap = (l1 - l2).norm();
    let c = if gap > 1e-9 * rho.max(f64::MIN_POSITIVE) {
        (sv2(&(m - id * l2)) + sv2(&(m - id * l1))) / gap
    } else {
        f64::INFINITY
    };
    let mut p = *m;
    let mut rk = rho;
    for k in 2..=budget {
        p *= m;
        rk *= rho;
        let v = sv2(&p);
        if v > g.growth {
            g.growth = v;
            g.growth_trial = k;
        }
        if g.growth >= GROWTH_CAP {
            g.growth = GROWTH_CAP;
            break;
        }
        if stop_above.is_some_and(|lim| g.growth > lim) {
            break;
        }
        if rho < 1.0 && c * rk <= g.growth {
            break;
        }
    }
    g
}

/// [`growth_of`] for a 1x1 or 2x2 map, the whole budget.
pub fn growth(m: &CMat, budget: usize) -> Growth {
    growth_of(&as2(m), budget, None)
}

/// The certificate at one measured line.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct LineFactor {
    pub f_hz: f64,
    /// For the iteration as built, on the measured plant (module doc).
    pub verdict: Verdict,
    /// `||M||_2` as built (config's filter, form and gain), measured plant.
    pub one_step: f64,
    /// `rho(T)` as built, measured plant.
    pub rho: f64,
    /// `G_K` as built, measured plant.
    pub growth: f64,
    /// The trial `k <= K` at which that maximum is reached.
    pub growth_trial: usize,
    /// The largest `rho` as built over the plants within the margin.
    pub rho_worst: f64,
    /// The largest `G_K` as built over the plants within the margin.
    pub growth_worst: f64,
    /// `||Q^{1/2} T_e Q^{-1/2}||_2` with the measured plant, the plain
    /// update (no filter, gain 1).
    pub contraction: f64,
    /// The one-step factor as built when the config has a filter.
    pub contraction_with_q: Option<f64>,
    /// The one-step factor with the recommended cutoff (`None`: none recommended).
    pub contraction_with_recommended_q: Option<f64>,
    /// `G_K` with the recommended cutoff, measured plant.
    pub growth_with_recommended_q: Option<f64>,
    /// The worst `contraction` over the plants within the margin.
    pub contraction_worst: f64,
    /// Spectral radius of `T_f` (= of `T_e`), the plain update.
    pub spectral_radius: f64,
    /// `||T_f||_2` in raw units (mm/s and mm mixed for MILC): shown for
    /// comparison only; not a convergence factor (see the module doc).
    pub f_map_gain: f64,
    /// Radius of the disc `P_x` / `P_z` was moved within, in their units.
    pub px_radius: f64,
    pub pz_radius: f64,
    /// The encoder floor relative to the output (`None`: not in the file).
    pub floor_rel: Option<f64>,
}

/// Why a band is not certified.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Uncertified {
    /// No measured line there (below the lowest, above the highest, up to Nyquist).
    NotMeasured,
    /// [`Verdict::UncertifiedNoisy`].
    Noisy,
    /// [`Verdict::UncertifiedFloor`] (on at least one line of the run; the
    /// others too noisy).
    EncoderFloor,
}

/// A band the certificate says nothing about.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct UncertifiedBand {
    pub lo_hz: f64,
    pub hi_hz: f64,
    pub reason: Uncertified,
}

/// How the margin was formed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MarginKind {
    /// The F(2, 2(P-1)) disc of the complex standard deviation.
    FQuantile,
    /// The complex standard deviation without a period count (Welch
    /// averaging): the Gaussian disc `se sqrt(ln(1/alpha))`.
    Gaussian,
    /// An old file: [`MARGIN_SIGMAS`] times the coherence formula's `std`.
    CoherenceStd,
    /// No standard deviation at all: no margin.
    None,
}

/// The answer to "is this iteration certified up to `K` trials?".
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Every certified line holds (`G_K` within the allowance) for every
    /// plant within the margin.
    pub certified: bool,
    /// The largest `rho` as built over the certified lines and the margin.
    pub worst_rho: f64,
    pub worst_rho_hz: f64,
    /// The largest `G_K` as built over the certified lines and the margin.
    pub worst_growth: f64,
    pub worst_growth_hz: f64,
    /// Where nothing is certified, with the reason.
    pub uncertified_bands: Vec<UncertifiedBand>,
}

/// What `milc certify` reports.
#[derive(Debug, Clone, Serialize)]
pub struct Certificate {
    pub method: Method,
    /// The form and the gain certified.
    pub q_form: QForm,
    pub gain: f64,
    /// The config's `q_cutoff_hz` (one per channel of `f`), if any.
    pub q_cutoff_hz: Option<Vec<f64>>,
    /// `K`, the trials over which the growth is counted.
    pub trial_budget: usize,
    /// The largest growth that still holds ([`GROWTH_ALLOWANCE`]).
    pub growth_allowance: f64,
    /// The iteration as built, up to `trial_budget` trials.
    pub summary: Summary,
    /// Runs of certified lines that are diverging / growing (as built,
    /// measured plant), `[first, last]` Hz.
    pub diverging_bands_hz: Vec<[f64; 2]>,
    pub growing_bands_hz: Vec<[f64; 2]>,
    /// Largest `contraction` (plain update) over the certified lines.
    pub contraction_max: f64,
    pub contraction_max_hz: f64,
    /// Largest one-step factor as built with the config's filter (`None`: none).
    pub contraction_max_with_q: Option<f64>,
    /// Largest spectral radius of the plain update's map of `f`.
    pub spectral_radius_max: f64,
    /// Highest cutoff (3 significant digits) at which the iteration in the
    /// config's form and gain holds for every plant within the margin at
    /// every certified line (`None`: no filter needed).
    pub recommended_q_cutoff_hz: Option<f64>,
    /// With it: the largest `G_K` over the certified lines and the margin.
    pub recommended_growth_worst: Option<f64>,
    pub margin: MarginKind,
    /// Confidence of the margin's discs (0 with no margin).
    pub margin_confidence: f64,
    /// Periods the FRF was averaged over (`None`: not in the file).
    pub blocks: Option<usize>,
    pub lines: Vec<LineFactor>,
    pub warnings: Vec<String>,
}

/// The loop's learning system from `P_x`, `P_z` and the controller at one
/// line: `H_D = S P_M P_z` (App. B) or
/// `H_M = [[P_M S, -S], [P_M P_z S, C_p P_M P_z S]]` (eq. 27), with
/// `P_M = C_v P_x / (1 + C_v P_x) G_i` (eq. 42), `S = 1 / (1 + C_p P_M)`.
pub fn loop_response(method: Method, px: C64, pz: C64, cp: C64, cv: C64, gi: C64) -> CMat {
    let n = match method {
        Method::Dilc => 1,
        Method::Milc => 2,
    };
    unpad(&loop_response2(method, px, pz, cp, cv, gi), n)
}

/// [`loop_response`] padded to 2x2 ([`W2`]: DILC's as `diag(H_D, 1)`).
fn loop_response2(method: Method, px: C64, pz: C64, cp: C64, cv: C64, gi: C64) -> M2 {
    let one = C64::new(1.0, 0.0);
    let pm = cv * px / (one + cv * px) * gi;
    let s = one / (one + cp * pm);
    match method {
        Method::Dilc => Matrix2::new(s * pm * pz, C64::new(0.0, 0.0), C64::new(0.0, 0.0), one),
        Method::Milc => Matrix2::new(pm * s, -s, pm * pz * s, cp * pm * pz * s),
    }
}

/// The frequency-domain update at one line: `T_f` for model `h`, plant `g`.
pub fn f_map(h: &CMat, g: &CMat, w: &Weights) -> Result<CMat> {
    Ok(unpad(
        &f_map2(&pad(h, 1.0), &pad(g, 1.0), &W2::of(w))?,
        h.nrows(),
    ))
}

/// [`f_map`] on padded 2x2 matrices ([`W2`]).
fn f_map2(h: &M2, g: &M2, w: &W2) -> Result<M2> {
    let hq = h.adjoint() * diag2(w.q);
    let x = hq * h + diag2(w.r) + diag2(w.s);
    let xi = x
        .try_inverse()
        .ok_or_else(|| Error::Numeric("H^* Q H + R + S is singular at a line".into()))?;
    Ok(xi * (diag2(w.r) + hq * (h - g)))
}

/// The map of `f` of the iteration as built (module doc) from the plain
/// update's `T_f`, the filter gains `qf` (one per channel of `f`; all 1
/// for no filter), the form and the gain `gamma`.
pub fn iteration_map(tf: &CMat, qf: &[f64], form: QForm, gamma: f64) -> CMat {
    let n = tf.nrows();
    let q = [qf[0], if n == 2 { qf[1] } else { 0.0 }];
    unpad(&iteration_map2(&pad(tf, 0.0), q, form, gamma, n), n)
}

/// [`iteration_map`] on a padded 2x2 `T_f` ([`W2`]).
fn iteration_map2(tf: &M2, qf: [f64; 2], form: QForm, gamma: f64, n: usize) -> M2 {
    let qd = diag2(qf);
    let id = id2(n);
    match form {
        QForm::Standard => id * C64::new(1.0 - gamma, 0.0) + qd * tf * C64::new(gamma, 0.0),
        QForm::Increment => id - qd * (id - tf) * C64::new(gamma, 0.0),
    }
}

/// `W^{1/2} G T G^{-1} W^{-1/2}`: the weighted error map of one trial for
/// the map `t` of `f` (module doc).
pub fn weighted_error_map(g: &CMat, t: &CMat, w: &Weights) -> Result<CMat> {
    Ok(unpad(
        &weighted2(&pad(g, 1.0), &pad(t, 0.0), &W2::of(w))?,
        g.nrows(),
    ))
}

/// [`weighted_error_map`] on padded 2x2 matrices ([`W2`]).
fn weighted2(g: &M2, t: &M2, w: &W2) -> Result<M2> {
    Ok(Sandwich::new(g, w)?.of(t, w))
}

/// The constant factors of the weighted error map of one plant, `W^{1/2}
/// G` and `G^{-1}`, formed once for the many maps `T` (filters, forms,
/// gains) a plant is judged with; the product is taken in the order of
/// [`weighted_error_map`], so the numbers are the same to the last bit.
#[derive(Debug, Clone, Copy)]
pub(super) struct Sandwich {
    wg: M2,
    gi: M2,
}

impl Sandwich {
    pub(super) fn new(g: &M2, w: &W2) -> Result<Self> {
        let gi = g.try_inverse().ok_or_else(|| {
            Error::Numeric("the measured loop response is singular at a line".into())
        })?;
        Ok(Sandwich { wg: w.sq * g, gi })
    }

    /// `W^{1/2} G T G^{-1} W^{-1/2}`.
    pub(super) fn of(&self, t: &M2, w: &W2) -> M2 {
        self.wg * t * self.gi * w.isq
    }
}

/// `||W^{1/2} G T G^{-1} W^{-1/2}||_2`: the one-step factor of the
/// weighted error (module doc).
pub fn error_contraction(g: &CMat, t: &CMat, w: &Weights) -> Result<f64> {
    Ok(sv2(&as2(&weighted_error_map(g, t, w)?)))
}

/// The cutoff of channel `i` of `f` of `method`.
fn cutoffs(l: &LearningSection, method: Method) -> Option<Vec<f64>> {
    let n = match method {
        Method::Milc => 2,
        Method::Dilc => 1,
    };
    l.q_cutoff_hz
        .map(|w| (0..n).map(|i| w.channel(i)).collect())
}

/// Runs of consecutive lines where `pick` holds, `[first, last]` Hz, from
/// `(f_hz, pick)` in line order.
fn runs(lines: impl IntoIterator<Item = (f64, bool)>) -> Vec<[f64; 2]> {
    let mut out: Vec<[f64; 2]> = Vec::new();
    let mut open = false;
    for (f_hz, pick) in lines {
        if pick {
            if open {
                out.last_mut().expect("an open band")[1] = f_hz;
            } else {
                out.push([f_hz, f_hz]);
                open = true;
            }
        } else {
            open = false;
        }
    }
    out
}
