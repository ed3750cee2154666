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
//! # The robustness filter Q
//!
//! With `[learning] q_cutoff_hz`, the update is filtered by the zero-phase
//! low-pass `Q_f(w)` (real, between 0 and 1; [`q_filter_gain`]) as `learn`
//! applies it ([`Q_PLACEMENT`]); the map of `f` becomes `Q_f T_f` (filter
//! on `f_{j+1}`) or `I - Q_f (I - T_f)` (filter on the increment), and the
//! error map `G T_f^Q G^{-1}` as above.
//!
//! # The margin from the measurement
//!
//! The measured `P_x`, `P_z` carry a relative standard deviation per line.
//! The recommended cutoff must keep the factor below 1 for every plant
//! within [`MARGIN_SIGMAS`] standard deviations of the measurement: each of
//! `P_x`, `P_z` is moved by `k sigma |P|` in [`MARGIN_DIRECTIONS`] phase
//! directions (and not at all), and the worst factor counts.
//!
//! # What it does not promise
//!
//! The lines between measured lines are not checked (a mode narrower than
//! the line spacing can hide there); the ends of a finite trial are not
//! stationary (the large-N approximation holds away from them); and the
//! machine is assumed linear and time-invariant over the trials (friction,
//! backlash and a drifting disturbance are not in `G`).

pub mod plot;

use nalgebra::{Complex, DMatrix};
use serde::Serialize;

use crate::config::AxisConfig;
use crate::error::{Error, Result};
use crate::ident::frf_file::MeasuredFrf;
use crate::ilc::model::{LearningModel, Weights};
use crate::ilc::Method;
use crate::lti::filter::ZeroPhaseLowPass;

type C64 = Complex<f64>;
type CMat = DMatrix<C64>;

/// Standard deviations of the measurement the recommended cutoff allows for.
pub const MARGIN_SIGMAS: f64 = 2.0;
/// Phase directions in which each measured FRF is moved for the margin.
pub const MARGIN_DIRECTIONS: usize = 8;

/// Lines where `P_x` or `P_z` has a relative standard deviation above this
/// are too noisy to certify anything (the factor of MILC moves by about
/// the relative error of `P_z` there): they are left out and named.
pub const MAX_STD_REL: f64 = 0.2;

/// Largest growth `max_{k <= K} ||T^k||` of the weighted error map a
/// certified line may show within the trial budget (`milc tune`).
pub const GROWTH_LIMIT: f64 = 1.1;

/// Where the robustness filter acts in the update.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum QPlacement {
    /// `f_{j+1} = Q_f (L_u f_j + L_e e_j)` (Bristow et al. 2006).
    Feedforward,
    /// `f_{j+1} = f_j + Q_f (L_u f_j + L_e e_j - f_j)`.
    Increment,
}

/// Where `learn` applies the filter: on the increment (`ilc::qfilter`),
/// so that a feedforward that does not change comes out unchanged. The
/// filtered lines are then frozen rather than contracted: the factor there
/// tends to 1, and where the model's phase is wrong by more than 90 deg
/// (`Re lambda > 1`) it is `|1 + Q_f (lambda - 1)|`, just above 1 however
/// small `Q_f` is. The certificate therefore allows a growth of at most
/// [`GROWTH_ALLOWANCE`] per trial (10 % over [`TRIAL_BUDGET`] trials).
pub const Q_PLACEMENT: QPlacement = QPlacement::Increment;

/// Trials over which a filtered line may grow by at most 10 %.
pub const TRIAL_BUDGET: f64 = 100.0;

/// Largest accepted factor minus 1 with the filter on the increment:
/// `1.1^(1/TRIAL_BUDGET) - 1`.
pub fn growth_allowance() -> f64 {
    match Q_PLACEMENT {
        QPlacement::Feedforward => 0.0,
        QPlacement::Increment => 1.1f64.powf(1.0 / TRIAL_BUDGET) - 1.0,
    }
}

/// Magnitude of `learn`'s zero-phase robustness filter at `f_hz` for
/// cutoff `cutoff_hz` at sample period `ts` (`lti::filter`: real, >= 0).
pub fn q_filter_gain(f_hz: f64, cutoff_hz: f64, ts: f64) -> Result<f64> {
    Ok(ZeroPhaseLowPass::new(cutoff_hz, ts)?.gain(f_hz))
}

/// The certificate at one measured line.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct LineFactor {
    pub f_hz: f64,
    /// `||Q^{1/2} T_e Q^{-1/2}||_2` with the measured plant, no filter.
    pub contraction: f64,
    /// The same with the config's filter (`None`: the config has none).
    pub contraction_with_q: Option<f64>,
    /// The same with the recommended cutoff (`None`: none recommended).
    pub contraction_with_recommended_q: Option<f64>,
    /// The worst `contraction` over the plants within the margin.
    pub contraction_worst: f64,
    /// Spectral radius of `T_f` (= of `T_e`), no filter.
    pub spectral_radius: f64,
    /// `||T_f||_2` in raw units (mm/s and mm mixed for MILC): shown for
    /// comparison only; not a convergence factor (see the module doc).
    pub f_map_gain: f64,
}

/// What `milc certify` reports.
#[derive(Debug, Clone, Serialize)]
pub struct Certificate {
    pub method: Method,
    /// Largest `contraction` over the measured lines (no filter).
    pub contraction_max: f64,
    /// Frequency of that line, Hz.
    pub contraction_max_hz: f64,
    /// Largest `contraction_with_q` (`None`: the config has no filter).
    pub contraction_max_with_q: Option<f64>,
    /// Largest spectral radius of the map of `f` (no filter).
    pub spectral_radius_max: f64,
    /// Runs of measured lines where `contraction >= 1`, `[first, last]` Hz.
    pub diverging_bands_hz: Vec<[f64; 2]>,
    /// Highest cutoff keeping every line's worst-case factor below 1
    /// (`None`: no filter needed).
    pub recommended_q_cutoff_hz: Option<f64>,
    /// The config's `q_cutoff_hz` (one per channel of `f`), if any.
    pub q_cutoff_hz: Option<Vec<f64>>,
    pub q_placement: QPlacement,
    /// Standard deviations allowed for (0 when the FRF has none).
    pub margin_sigmas: f64,
    pub lines: Vec<LineFactor>,
    pub warnings: Vec<String>,
}

/// The loop's learning system from `P_x`, `P_z` and the controller at one
/// line: `H_D = S P_M P_z` (App. B) or
/// `H_M = [[P_M S, -S], [P_M P_z S, C_p P_M P_z S]]` (eq. 27), with
/// `P_M = C_v P_x / (1 + C_v P_x) G_i` (eq. 42), `S = 1 / (1 + C_p P_M)`.
pub fn loop_response(method: Method, px: C64, pz: C64, cp: C64, cv: C64, gi: C64) -> CMat {
    let one = C64::new(1.0, 0.0);
    let pm = cv * px / (one + cv * px) * gi;
    let s = one / (one + cp * pm);
    match method {
        Method::Dilc => CMat::from_element(1, 1, s * pm * pz),
        Method::Milc => CMat::from_row_slice(2, 2, &[pm * s, -s, pm * pz * s, cp * pm * pz * s]),
    }
}

fn diag(v: &[f64]) -> CMat {
    CMat::from_fn(v.len(), v.len(), |i, j| {
        C64::new(if i == j { v[i] } else { 0.0 }, 0.0)
    })
}

/// Largest singular value; closed form for 1x1 and 2x2 (the eigenvalues
/// of `M^* M` from its trace `||M||_F^2` and determinant `|det M|^2`).
pub fn sv_max(m: &CMat) -> f64 {
    match (m.nrows(), m.ncols()) {
        (1, 1) => m[(0, 0)].norm(),
        (2, 2) => {
            let fro: f64 = m.iter().map(|v| v.norm_sqr()).sum();
            let det = (m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)]).norm_sqr();
            let disc = (fro * fro - 4.0 * det).max(0.0).sqrt();
            (0.5 * (fro + disc)).sqrt()
        }
        _ => m
            .clone()
            .singular_values()
            .iter()
            .copied()
            .fold(0.0, f64::max),
    }
}

/// Spectral radius of a 1x1 or 2x2 complex matrix (closed form).
pub fn spectral_radius(m: &CMat) -> f64 {
    if m.nrows() == 1 {
        return m[(0, 0)].norm();
    }
    let tr = m[(0, 0)] + m[(1, 1)];
    let det = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)];
    let disc = (tr * tr - det * 4.0).sqrt();
    ((tr + disc) * 0.5).norm().max(((tr - disc) * 0.5).norm())
}

/// The frequency-domain update at one line: `T_f` for model `h`, plant `g`.
pub fn f_map(h: &CMat, g: &CMat, w: &Weights) -> Result<CMat> {
    let q = diag(&w.q);
    let r = diag(&w.r);
    let s = diag(&w.s);
    let hq = h.adjoint() * &q;
    let x = &hq * h + &r + &s;
    let xi = x
        .try_inverse()
        .ok_or_else(|| Error::Numeric("H^* Q H + R + S is singular at a line".into()))?;
    Ok(xi * (r + hq * (h - g)))
}

/// The map of `f` with the filter gains `qf` (one per channel of `f`).
pub fn filtered_f_map(tf: &CMat, qf: &[f64], placement: QPlacement) -> CMat {
    let qd = diag(qf);
    match placement {
        QPlacement::Feedforward => qd * tf,
        QPlacement::Increment => {
            let id = CMat::identity(tf.nrows(), tf.ncols());
            &id - qd * (&id - tf)
        }
    }
}

/// `||Q^{1/2} G T_f G^{-1} Q^{-1/2}||_2`: the per-trial factor of the
/// Q-weighted error (module doc).
pub fn error_contraction(g: &CMat, tf: &CMat, w: &Weights) -> Result<f64> {
    let gi = g
        .clone()
        .try_inverse()
        .ok_or_else(|| Error::Numeric("the measured loop response is singular at a line".into()))?;
    let sq: Vec<f64> = w.q.iter().map(|v| v.sqrt()).collect();
    let isq: Vec<f64> = w.q.iter().map(|v| 1.0 / v.sqrt()).collect();
    Ok(sv_max(&(diag(&sq) * g * tf * gi * diag(&isq))))
}

/// One line's model, nominal plant and margin plants.
struct Line {
    f_hz: f64,
    h: CMat,
    /// The measured plant first, then the perturbed ones.
    g: Vec<CMat>,
}

/// The config's `q_cutoff_hz`, one value per channel of `f` of `method`.
fn config_q_cutoff(cfg: &AxisConfig, method: Method) -> Option<Vec<f64>> {
    let n = match method {
        Method::Milc => 2,
        Method::Dilc => 1,
    };
    cfg.learning
        .q_cutoff_hz
        .map(|w| (0..n).map(|i| w.channel(i)).collect())
}

/// Certify the config's learning iteration against a measured FRF.
pub fn certify(cfg: &AxisConfig, frf: &MeasuredFrf) -> Result<Certificate> {
    let method = cfg.learning.method;
    let blocks = cfg.blocks()?;
    let model = LearningModel::new(method, &blocks, &cfg.learning)?;
    let w = &model.weights;
    let ts = blocks.ts;
    let nyq = 0.5 / ts;
    let f = frf.freq_hz();
    if let Some(k) = f.iter().position(|&v| v >= nyq) {
        return Err(Error::Usage(format!(
            "the FRF has a line at {} Hz, at or above the config's Nyquist frequency {nyq} Hz: was it measured at another sample rate?",
            f[k]
        )));
    }
    let noisy = |k: usize| frf.px.std_rel[k] > MAX_STD_REL || frf.pz.std_rel[k] > MAX_STD_REL;
    let keep: Vec<usize> = (0..f.len()).filter(|&k| !noisy(k)).collect();
    let mut warnings = Vec::new();
    if keep.len() < f.len() {
        let left: Vec<f64> = (0..f.len()).filter(|&k| noisy(k)).map(|k| f[k]).collect();
        warnings.push(format!(
            "{} of {} lines between {} and {} Hz have a relative standard deviation above {MAX_STD_REL} and are not certified: more periods or a larger excitation there",
            left.len(),
            f.len(),
            left[0],
            left[left.len() - 1]
        ));
    }
    if keep.is_empty() {
        return Err(Error::Usage(format!(
            "every line of the FRF has a relative standard deviation above {MAX_STD_REL}: nothing to certify"
        )));
    }
    let frf = &MeasuredFrf {
        px: frf.px.select(|k| !noisy(k)),
        pz: frf.pz.select(|k| !noisy(k)),
    };
    let f = frf.freq_hz();
    let omega: Vec<f64> = f.iter().map(|v| 2.0 * std::f64::consts::PI * v).collect();
    let hs = model.h.frequency_response(&omega);
    let cp = blocks.cp.freqresp_siso(&omega);
    let cv = blocks.cv.freqresp_siso(&omega);
    let gi = blocks.gi.freqresp_siso(&omega);
    let has_std = frf.has_std();
    let k_sig = if has_std { MARGIN_SIGMAS } else { 0.0 };
    if !has_std {
        warnings.push(
            "the FRF carries no standard deviation (fewer than 3 averaged periods): the recommended cutoff has no margin for measurement error; measure more periods".to_string(),
        );
    }
    let dirs: Vec<C64> = (0..MARGIN_DIRECTIONS)
        .map(|i| {
            C64::from_polar(
                1.0,
                2.0 * std::f64::consts::PI * i as f64 / MARGIN_DIRECTIONS as f64,
            )
        })
        .collect();
    let mut lines = Vec::with_capacity(f.len());
    for k in 0..f.len() {
        let (px, pz) = (frf.px.value[k], frf.pz.value[k]);
        let (sx, sz) = if has_std {
            (k_sig * frf.px.std_rel[k], k_sig * frf.pz.std_rel[k])
        } else {
            (0.0, 0.0)
        };
        let moved = |p: C64, sd: f64| -> Vec<C64> {
            let mut v = vec![p];
            if sd > 0.0 {
                v.extend(dirs.iter().map(|d| p * (C64::new(1.0, 0.0) + d * sd)));
            }
            v
        };
        let mut g = Vec::new();
        for pxp in moved(px, sx) {
            for &pzp in &moved(pz, sz) {
                g.push(loop_response(method, pxp, pzp, cp[k], cv[k], gi[k]));
            }
        }
        lines.push(Line {
            f_hz: f[k],
            h: hs[k].clone(),
            g,
        });
    }
    let n_in = model.input_names().len();
    let q_cfg = config_q_cutoff(cfg, method);
    let mut out = Vec::with_capacity(lines.len());
    // The plants (with their maps) whose factor is >= 1 without a filter:
    // only they can fail with one, since a zero-phase gain 0 <= Q_f <= 1
    // never raises a factor below 1 above 1 (`Q_f T_e`, or the convex
    // combination `(1 - Q_f) I + Q_f T_e`).
    let mut risky: Vec<(f64, CMat, CMat)> = Vec::new();
    for l in &lines {
        let mut contraction = f64::NAN;
        let mut worst = 0.0f64;
        let mut tf0 = None;
        for (i, g) in l.g.iter().enumerate() {
            let tf = f_map(&l.h, g, w)?;
            let c = error_contraction(g, &tf, w)?;
            worst = worst.max(c);
            if c >= 1.0 {
                risky.push((l.f_hz, g.clone(), tf.clone()));
            }
            if i == 0 {
                contraction = c;
                tf0 = Some(tf);
            }
        }
        let tf0 = tf0.expect("the measured plant is the first");
        let with_q = match &q_cfg {
            Some(fc) => {
                let qf: Vec<f64> = (0..n_in)
                    .map(|i| q_filter_gain(l.f_hz, fc[i.min(fc.len() - 1)], ts))
                    .collect::<Result<_>>()?;
                Some(error_contraction(
                    &l.g[0],
                    &filtered_f_map(&tf0, &qf, Q_PLACEMENT),
                    w,
                )?)
            }
            None => None,
        };
        out.push(LineFactor {
            f_hz: l.f_hz,
            contraction,
            contraction_with_q: with_q,
            contraction_with_recommended_q: None,
            contraction_worst: worst,
            spectral_radius: spectral_radius(&tf0),
            f_map_gain: sv_max(&tf0),
        });
    }
    let (imax, cmax) = out
        .iter()
        .enumerate()
        .map(|(i, l)| (i, l.contraction))
        .fold((0, f64::NEG_INFINITY), |a, b| if b.1 > a.1 { b } else { a });
    let diverging_bands_hz = bands(&out);
    // A filter is needed where the measured plant diverges; how far below
    // the band its cutoff must lie allows for the measurement's spread.
    let recommended_q_cutoff_hz = if diverging_bands_hz.is_empty() {
        None
    } else {
        Some(highest_cutoff(&risky, w, n_in, ts, f[0], f[f.len() - 1])?)
    };
    if let Some(fc) = recommended_q_cutoff_hz {
        for (l, gl) in out.iter_mut().zip(&lines) {
            let tf = f_map(&gl.h, &gl.g[0], w)?;
            let qf = vec![q_filter_gain(l.f_hz, fc, ts)?; n_in];
            l.contraction_with_recommended_q = Some(error_contraction(
                &gl.g[0],
                &filtered_f_map(&tf, &qf, Q_PLACEMENT),
                w,
            )?);
        }
    }
    if let Some(l) = out
        .iter()
        .filter(|l| l.contraction < 1.0 && l.contraction_worst >= 1.0)
        .max_by(|a, b| a.contraction_worst.total_cmp(&b.contraction_worst))
    {
        warnings.push(format!(
            "within {k_sig} standard deviations of the measured FRF the factor reaches {:.3} at {:.1} Hz (measured: {:.3}): the certificate is uncertain there; more periods or a larger excitation would narrow it",
            l.contraction_worst, l.f_hz, l.contraction
        ));
    }
    if let Some(fc) = recommended_q_cutoff_hz {
        if fc <= f[0] {
            warnings.push(format!(
                "the recommended cutoff {fc:.3} Hz lies at or below the lowest measured line ({} Hz): learning would barely act; check the FRF and the weights",
                f[0]
            ));
        }
    }
    Ok(Certificate {
        method,
        contraction_max: cmax,
        contraction_max_hz: out[imax].f_hz,
        contraction_max_with_q: out
            .iter()
            .filter_map(|l| l.contraction_with_q)
            .reduce(f64::max),
        spectral_radius_max: out.iter().map(|l| l.spectral_radius).fold(0.0, f64::max),
        diverging_bands_hz,
        recommended_q_cutoff_hz,
        q_cutoff_hz: q_cfg,
        q_placement: Q_PLACEMENT,
        margin_sigmas: k_sig,
        lines: out,
        warnings,
    })
}

/// Runs of consecutive lines with `contraction >= 1`.
fn bands(lines: &[LineFactor]) -> Vec<[f64; 2]> {
    let mut out: Vec<[f64; 2]> = Vec::new();
    let mut open = false;
    for l in lines {
        if l.contraction >= 1.0 {
            if open {
                out.last_mut().expect("an open band")[1] = l.f_hz;
            } else {
                out.push([l.f_hz, l.f_hz]);
                open = true;
            }
        } else {
            open = false;
        }
    }
    out
}

/// The highest cutoff (3 significant digits, rounded down) at which every
/// line's worst-case filtered factor is below 1. The factor grows with the
/// cutoff at every line (`Q_f` does), so bisection on a log scale finds it.
fn highest_cutoff(
    risky: &[(f64, CMat, CMat)],
    w: &Weights,
    n_in: usize,
    ts: f64,
    f_lo: f64,
    f_hi: f64,
) -> Result<f64> {
    let limit = 1.0 + growth_allowance();
    let ok = |fc: f64| -> Result<bool> {
        let q = ZeroPhaseLowPass::new(fc, ts)?;
        for (f_hz, g, tf) in risky {
            let qf = vec![q.gain(*f_hz); n_in];
            if error_contraction(g, &filtered_f_map(tf, &qf, Q_PLACEMENT), w)? >= limit {
                return Ok(false);
            }
        }
        Ok(true)
    };
    let mut lo = (f_lo / 100.0).max(1e-3);
    if !ok(lo)? {
        return Err(Error::Numeric(format!(
            "no robustness filter cutoff down to {lo:.3} Hz makes the iteration contract on the measured plant: the model is wrong even at low frequency; identify the plant again"
        )));
    }
    let mut hi = f_hi.min(0.49 / ts);
    for _ in 0..60 {
        let mid = (lo * hi).sqrt();
        if ok(mid)? {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi / lo < 1.0 + 1e-6 {
            break;
        }
    }
    // Round down to 3 significant digits: a cutoff a user can type.
    let e = lo.log10().floor() as i32 - 2;
    let digits = (-e).max(0) as usize;
    let down = (lo / 10f64.powi(e)).floor();
    // Through text so that the value prints as typed (86.1, not 86.10000000000001).
    Ok(format!("{:.*}", digits, down * 10f64.powi(e))
        .parse()
        .unwrap_or(lo))
}
