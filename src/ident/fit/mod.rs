//! Parametric models fitted to the measured `P_x` and `P_z`.
//!
//! - [`fit_two_mass`]: the six physical parameters of eq. (10), fitted to
//!   both FRFs at once by nonlinear least squares (Levenberg–Marquardt, the
//!   `levenberg-marquardt` crate) on the complex logarithm of the ratio
//!   model / measurement, whose real part is the log-magnitude error and
//!   whose imaginary part is the phase error. The logarithm makes a 1 %
//!   error at the antiresonance (where `|P_x|` is tiny) weigh the same as
//!   1 % at the resonance peak. The model is evaluated exactly as milc
//!   models the axis: [`TwoMassParams::discrete_blocks`] (ZOH, the
//!   backward-difference `P_x`, the sampled `P_z = G_t / G_m`), so the
//!   identified parameters reproduce the measured FRFs in `build-model`.
//!   Parameters are optimised as logarithms (they stay positive), from a
//!   start read off the FRF's own resonance and antiresonance (see
//!   [`initial_two_mass`]).
//! - [`fit_tf`]: a discrete transfer function of chosen orders by
//!   Sanathanan–Koerner iterations (linear least squares on `B - G A`
//!   divided by the previous `A`), for plants that are not two-mass.

mod lm;
pub use lm::*;

use nalgebra::{Complex, DMatrix, DVector, Dyn, Owned};

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};

use super::frf::Frf;
use crate::error::{Error, Result};
use crate::lti::TransferFunction;
use crate::plant::TwoMassParams;

/// Model values of `(P_x, P_z)` at a set of lines.
pub type FrfPair = (Vec<Complex<f64>>, Vec<Complex<f64>>);

const TWO_PI: f64 = 2.0 * std::f64::consts::PI;

/// Relative model-error floor added to each line's measured standard
/// deviation in the fit's weights: no line is trusted to better than 2 %,
/// so a few very clean lines cannot dominate the fit.
const MODEL_FLOOR: f64 = 0.02;

/// How well a model reproduces one measured FRF.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FitError {
    /// RMS over the lines of `|G_meas - G_model| / |G_model|`.
    pub rel_rms: f64,
    /// The same, each line weighted by its signal-to-noise ratio
    /// `g^2 / (1 - g^2)` (capped at 1000): what the "poor fit" warning
    /// uses, so that noisy lines, where any model misses the scattered
    /// dots, do not call a good fit poor.
    pub rel_rms_coh: f64,
    /// RMS log-magnitude error, dB.
    pub mag_rms_db: f64,
    /// RMS phase error, degrees.
    pub phase_rms_deg: f64,
}

impl FitError {
    /// Above [`super::POOR_FIT`]: the SNR-weighted error, or the plain one
    /// where no coherence was estimated (what the "poor fit" warning says).
    pub fn poor(&self) -> bool {
        let v = if self.rel_rms_coh.is_nan() {
            self.rel_rms
        } else {
            self.rel_rms_coh
        };
        v.is_nan() || v > super::POOR_FIT
    }

    /// Compare a measured FRF with model values at its lines.
    pub fn new(meas: &Frf, model: &[Complex<f64>]) -> Self {
        let n = meas.len().max(1) as f64;
        let (mut rel2, mut relc, mut wc, mut mag2, mut ph2) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for ((g, m), c) in meas.value.iter().zip(model).zip(&meas.coherence) {
            let r = ((g - m) / m).norm_sqr();
            rel2 += r;
            let snr = c / (1.0 - c).max(1e-3);
            relc += snr * r;
            wc += snr;
            let l = (g / m).ln();
            mag2 += (20.0 / std::f64::consts::LN_10 * l.re).powi(2);
            ph2 += l.im.to_degrees().powi(2);
        }
        FitError {
            rel_rms: (rel2 / n).sqrt(),
            rel_rms_coh: if wc > 0.0 {
                (relc / wc).sqrt()
            } else {
                f64::NAN
            },
            mag_rms_db: (mag2 / n).sqrt(),
            phase_rms_deg: (ph2 / n).sqrt(),
        }
    }
}

/// The model FRFs of a two-mass plant at angular frequencies, exactly as
/// milc's loop sees them: `P_x` from the discrete state space
/// (`freqresp_siso`), `P_z` from its transfer function at `z = e^{j w Ts}`.
pub fn two_mass_frf(p: &TwoMassParams, ts: f64, omega_rad_s: &[f64]) -> Result<FrfPair> {
    two_mass_frf_at(p, ts, omega_rad_s, omega_rad_s)
}

/// [`two_mass_frf`] with `P_x` and `P_z` at different lines.
pub fn two_mass_frf_at(
    p: &TwoMassParams,
    ts: f64,
    omega_px: &[f64],
    omega_pz: &[f64],
) -> Result<FrfPair> {
    let (px, pz) = p.discrete_blocks(ts)?;
    let a = px.freqresp_siso(omega_px);
    let b = omega_pz
        .iter()
        .map(|&w| pz.eval(Complex::from_polar(1.0, w * ts)))
        .collect();
    Ok((a, b))
}

/// The FRFs of a pair of transfer functions at angular frequencies.
pub fn tf_frf(tf: &TransferFunction, ts: f64, omega_rad_s: &[f64]) -> Vec<Complex<f64>> {
    omega_rad_s
        .iter()
        .map(|&w| tf.eval(Complex::from_polar(1.0, w * ts)))
        .collect()
}

/// Weights of a measured FRF's lines: `1 / sqrt(std_rel^2 + floor^2)`
/// (`1 / floor` where the spread was not estimated),
/// normalised so that the squares sum to 1 (each FRF counts the same in a
/// joint fit, whatever its number of lines).
fn line_weights(f: &Frf) -> Vec<f64> {
    let w: Vec<f64> = f
        .std_rel
        .iter()
        .map(|&s| {
            if s.is_finite() {
                1.0 / (s * s + MODEL_FLOOR * MODEL_FLOOR).sqrt()
            } else if s.is_nan() {
                // Not estimated (too few periods): every line the same weight.
                1.0 / MODEL_FLOOR
            } else {
                0.0
            }
        })
        .collect();
    let norm = w.iter().map(|v| v * v).sum::<f64>().sqrt();
    w.iter().map(|v| v / norm.max(f64::MIN_POSITIVE)).collect()
}

/// A resonance (pole pair) or antiresonance (zero pair): natural
/// frequency and damping ratio.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Mode {
    pub freq_hz: f64,
    pub damping: f64,
}

/// The modes of the identified `P_x` and `P_z`.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Modes {
    pub px_resonances: Vec<Mode>,
    pub px_antiresonances: Vec<Mode>,
    pub pz_resonances: Vec<Mode>,
}

fn mode_of_s(s: Complex<f64>) -> Mode {
    let wn = s.norm();
    Mode {
        freq_hz: wn / TWO_PI,
        damping: -s.re / wn,
    }
}

/// Modes of a two-mass plant in continuous time (eq. 10): the resonance is
/// the complex pole pair of the 4-state model; the motor-side
/// antiresonance (the zero pair of `P_x`) and the table mode of `P_z`
/// (its pole pair) are both the roots of `m_T s^2 + (c_T + c_s) s + k_s`
/// (the corrected eq. 12 denominator).
pub fn two_mass_modes(p: &TwoMassParams) -> Modes {
    let sys = p.continuous();
    let poles = sys.poles();
    // The rigid body's double pole at 0 (and the real friction pole near
    // it) can come out of the eigensolver as a pair `+-1e-9 j`: no
    // resonance, though it printed as one at "0.000 Hz" (issue 20).
    let scale = poles.iter().map(|l| l.norm()).fold(0.0, f64::max);
    let mut res: Vec<Mode> = poles
        .iter()
        .filter(|l| l.im > 1e-6 * scale)
        .map(|&l| mode_of_s(l))
        .collect();
    res.sort_by(|a, b| a.freq_hz.total_cmp(&b.freq_hz));
    let (a, b, c) = (p.m_table, p.c_table + p.c_s, p.k_s);
    let disc = b * b - 4.0 * a * c;
    let anti = if disc < 0.0 {
        vec![mode_of_s(Complex::new(
            -b / (2.0 * a),
            (-disc).sqrt() / (2.0 * a),
        ))]
    } else {
        vec![]
    };
    Modes {
        px_resonances: res,
        px_antiresonances: anti.clone(),
        pz_resonances: anti,
    }
}

/// Lightly damped complex roots of a discrete polynomial as modes
/// (`s = ln(z) / Ts`; upper half plane, damping below 0.7).
pub fn discrete_modes(roots: &[Complex<f64>], ts: f64) -> Vec<Mode> {
    let mut m: Vec<Mode> = roots
        .iter()
        .filter(|z| z.im > 1e-9 && z.norm() > 1e-6)
        .map(|z| mode_of_s(z.ln() / ts))
        .filter(|m| m.damping < 0.7 && m.damping > -1.0)
        .collect();
    m.sort_by(|a, b| a.freq_hz.total_cmp(&b.freq_hz));
    m
}

/// Modes of identified transfer functions.
pub fn tf_modes(px: &TransferFunction, pz: &TransferFunction, ts: f64) -> Modes {
    Modes {
        px_resonances: discrete_modes(&px.poles(), ts),
        px_antiresonances: discrete_modes(&px.zeros(), ts),
        pz_resonances: discrete_modes(&pz.poles(), ts),
    }
}

/// Index of the largest value, refined by a parabola through its
/// neighbours (in the index): returns the fractional index.
fn parabolic_peak(v: &[f64], i: usize) -> f64 {
    if i == 0 || i + 1 >= v.len() {
        return i as f64;
    }
    let (a, b, c) = (v[i - 1], v[i], v[i + 1]);
    let den = a - 2.0 * b + c;
    if den.abs() < 1e-300 {
        return i as f64;
    }
    (i as f64 + 0.5 * (a - c) / den).clamp(i as f64 - 1.0, i as f64 + 1.0)
}

fn interp(x: &[f64], fi: f64) -> f64 {
    let i = (fi.floor() as usize).min(x.len() - 1);
    let j = (i + 1).min(x.len() - 1);
    let t = fi - i as f64;
    x[i] * (1.0 - t) + x[j] * t
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    Some(v[v.len() / 2])
}

/// Resonance and antiresonance read off the measured `P_x`: the maximum
/// and the minimum below it of `|P_x| w` (the rigid-body `1/(M s)` taken
/// out), refined by a parabola in log magnitude. Hz.
pub fn frf_peaks(px: &Frf) -> Option<(f64, f64)> {
    let g: Vec<f64> = px
        .value
        .iter()
        .zip(&px.freq_hz)
        .map(|(v, f)| (v.norm() * f).ln())
        .collect();
    if g.len() < 5 {
        return None;
    }
    let ir = (1..g.len() - 1).max_by(|&a, &b| g[a].total_cmp(&g[b]))?;
    if ir < 2 {
        return None;
    }
    let neg: Vec<f64> = g.iter().map(|v| -v).collect();
    let ia = (1..ir).max_by(|&a, &b| neg[a].total_cmp(&neg[b]))?;
    let fr = interp(&px.freq_hz, parabolic_peak(&g, ir));
    let fa = interp(&px.freq_hz, parabolic_peak(&neg, ia));
    Some((fa, fr))
}

/// Peaks and dips the measured lines themselves show, before any model:
/// what `identify` reports when no two-mass fit explains them, and where
/// the fit's further starts come from.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LineGrid {
    /// Local maxima of `|P_x| w` (the rigid body's `1/(M s)` taken out),
    /// Hz, the most prominent first.
    pub px_peaks_hz: Vec<f64>,
    /// Local minima of `|P_x| w`, Hz, the most prominent first.
    pub px_dips_hz: Vec<f64>,
    /// Local maxima of `|P_z|`, Hz, the most prominent first.
    pub pz_peaks_hz: Vec<f64>,
}

impl LineGrid {
    /// One line of text: `P_x peaks .., dips ..; P_z peaks ..`.
    pub fn describe(&self) -> String {
        format!(
            "P_x peaks {}, dips {}; P_z peaks {}",
            hz_list(&self.px_peaks_hz),
            hz_list(&self.px_dips_hz),
            hz_list(&self.pz_peaks_hz)
        )
    }
}

/// Frequencies as `12.25, 1.95 Hz` (`none` for none).
pub fn hz_list(v: &[f64]) -> String {
    if v.is_empty() {
        return "none".to_string();
    }
    v.iter()
        .map(|f| format!("{f:.2}"))
        .collect::<Vec<_>>()
        .join(", ")
        + " Hz"
}

/// At most this many extrema of each kind are kept.
const GRID_EXTREMA: usize = 3;
/// An extremum counts when it stands out by this much (natural log of the
/// magnitude: 0.23 = 2 dB) from the lowest (highest) line between it and
/// the next more extreme line on either side (its topographic
/// prominence): a two-mass resonance of damping 0.1 stands out by ~14 dB,
/// the scatter of lines of coherence 0.5 over 3 periods by ~1 dB.
const GRID_PROMINENCE: f64 = 0.23;

/// The line frequencies of the most prominent local maxima of `g`.
fn prominent_maxima(freq: &[f64], g: &[f64]) -> Vec<f64> {
    let n = g.len();
    let mut found: Vec<(f64, f64)> = Vec::new();
    for i in 1..n.saturating_sub(1) {
        if !(g[i] > g[i - 1] && g[i] >= g[i + 1]) {
            continue;
        }
        // Walk out to the next higher line on each side; the base is the
        // higher of the two minima on the way (or the end of the band).
        let side = |it: &mut dyn Iterator<Item = usize>| {
            let mut lo = g[i];
            for j in it {
                if g[j] > g[i] {
                    return lo;
                }
                lo = lo.min(g[j]);
            }
            lo
        };
        let left = side(&mut (0..i).rev());
        let right = side(&mut (i + 1..n));
        let prom = g[i] - left.max(right);
        if prom >= GRID_PROMINENCE {
            let x = interp(freq, parabolic_peak(g, i));
            found.push((prom, x));
        }
    }
    found.sort_by(|a, b| b.0.total_cmp(&a.0));
    found.into_iter().take(GRID_EXTREMA).map(|p| p.1).collect()
}

/// The line grid's peaks and dips (see [`LineGrid`]).
pub fn line_grid(px: &Frf, pz: &Frf) -> LineGrid {
    let gx: Vec<f64> = px
        .value
        .iter()
        .zip(&px.freq_hz)
        .map(|(v, f)| (v.norm() * f).ln())
        .collect();
    let neg: Vec<f64> = gx.iter().map(|v| -v).collect();
    let gz: Vec<f64> = pz.value.iter().map(|v| v.norm().ln()).collect();
    LineGrid {
        px_peaks_hz: prominent_maxima(&px.freq_hz, &gx),
        px_dips_hz: prominent_maxima(&px.freq_hz, &neg),
        pz_peaks_hz: prominent_maxima(&pz.freq_hz, &gz),
    }
}

/// Further `(antiresonance, resonance)` pairs to start the two-mass fit
/// from, read off the line grid: `P_z`'s peak (the table mode, which is
/// `P_x`'s antiresonance) with the `P_x` peaks above it, then `P_x`'s
/// dips with the peaks above them. A friction-damped low band can put
/// the lowest `|P_x| w` below the antiresonance's dip, and a noisy line
/// can be the global maximum: the first start, from the global extrema,
/// then fails where these do not.
pub fn grid_pairs(grid: &LineGrid) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::new();
    for &fa in grid.pz_peaks_hz.iter().chain(&grid.px_dips_hz) {
        for &fr in &grid.px_peaks_hz {
            if fr > fa * 1.01
                && !out
                    .iter()
                    .any(|&(a, r)| (a / fa - 1.0).abs() < 0.01 && (r / fr - 1.0).abs() < 0.01)
            {
                out.push((fa, fr));
            }
        }
    }
    out
}

/// A start for the two-mass fit from the measured FRFs (eq. 10):
/// `w_a^2 = k_s / m_T`, `w_r^2 / w_a^2 = M / m_M` with `M = m_M + m_T`
/// the total mass, read from `|P_x|` away from the modes against the
/// undamped shape `(1 - w^2/w_a^2) / (M j w (1 - w^2/w_r^2))`; `c_s` from
/// the resonance's half-power width, `c_M + c_T` from the low-frequency
/// phase of `P_x` (`-90 deg - w Ts` for a pure mass under ZOH and the
/// backward difference, less `atan(c / (M w))` of viscous friction).
pub fn initial_two_mass(px: &Frf, ts: f64) -> Result<TwoMassParams> {
    let (fa, fr) = frf_peaks(px).ok_or_else(|| {
        Error::Numeric("P_x shows no resonance above an antiresonance in the excited band".into())
    })?;
    two_mass_start(px, ts, fa, fr)
}

/// [`initial_two_mass`] from a given antiresonance `fa` and resonance `fr`, Hz.
pub fn two_mass_start(px: &Frf, ts: f64, fa: f64, fr: f64) -> Result<TwoMassParams> {
    if !(fa > 0.0 && fr > fa) {
        return Err(Error::Numeric(format!(
            "P_x: antiresonance {fa:.1} Hz not below resonance {fr:.1} Hz: not a two-mass plant (try --model tf)"
        )));
    }
    let (wa, wr) = (TWO_PI * fa, TWO_PI * fr);
    let shape = |w: f64| ((1.0 - (w / wa).powi(2)) / (1.0 - (w / wr).powi(2))).abs();
    let m_est: Vec<f64> = px
        .value
        .iter()
        .zip(&px.freq_hz)
        .filter(|(_, &f)| (f - fa).abs() > 0.25 * fa && (f - fr).abs() > 0.25 * fr)
        .map(|(v, &f)| shape(TWO_PI * f) / (TWO_PI * f * v.norm()))
        .collect();
    let m_tot = median(m_est).ok_or_else(|| {
        Error::Numeric("P_x: no lines away from the modes to read the mass from".into())
    })?;
    let m_m = m_tot * (wa / wr).powi(2);
    let m_t = m_tot - m_m;
    let k = m_t * wa * wa;
    // Half-power width of |P_x| w around the resonance.
    let g: Vec<f64> = px
        .value
        .iter()
        .zip(&px.freq_hz)
        .map(|(v, f)| v.norm() * f)
        .collect();
    // The line nearest the resonance (the global maximum for the first start).
    let ir = (0..g.len())
        .min_by(|&a, &b| {
            (px.freq_hz[a] - fr)
                .abs()
                .total_cmp(&(px.freq_hz[b] - fr).abs())
        })
        .unwrap_or(0);
    let half = g[ir] / std::f64::consts::SQRT_2;
    let lo = (0..ir).rev().find(|&i| g[i] < half).map(|i| px.freq_hz[i]);
    let hi = (ir..g.len()).find(|&i| g[i] < half).map(|i| px.freq_hz[i]);
    let zeta = match (lo, hi) {
        (Some(l), Some(h)) => ((h - l) / (2.0 * fr)).clamp(0.002, 0.3),
        _ => 0.05,
    };
    let mu = m_m * m_t / m_tot;
    let c_s = 2.0 * zeta * (k * mu).sqrt();
    let c_est: Vec<f64> = px
        .value
        .iter()
        .zip(&px.freq_hz)
        .filter(|(_, &f)| f < 0.5 * fa)
        .map(|(v, &f)| {
            let w = TWO_PI * f;
            let phi = v.arg() + std::f64::consts::FRAC_PI_2 + w * ts;
            m_tot * w * phi.tan()
        })
        .collect();
    let floor = 1e-4 * m_tot * wa;
    let c_tot = median(c_est).unwrap_or(floor).max(floor);
    Ok(TwoMassParams {
        m_motor: m_m,
        m_table: m_t,
        k_s: k,
        c_s,
        c_motor: 0.5 * c_tot,
        c_table: 0.5 * c_tot,
        delay_samples: 0,
    })
}

/// A discrete transfer function `B(z) / A(z)` (descending powers, `A`
/// monic, degrees `nb <= na`) fitted to a measured FRF by
/// Sanathanan–Koerner iterations: each solves the linear least-squares
/// problem `min sum |w_k (B(z_k) - G_k A(z_k)) / (G_k A_prev(z_k))|^2`
/// (relative error; `A_prev = 1` at first), which at convergence is the
/// weighted relative output error. Columns are scaled to unit norm before
/// the SVD solve (the powers of `z` near `z = 1` are nearly collinear).
pub fn fit_tf(
    frf: &Frf,
    ts: f64,
    nb: usize,
    na: usize,
    iterations: usize,
) -> Result<TransferFunction> {
    Ok(fit_tf_report(frf, ts, nb, na, iterations)?.tf)
}

/// A transfer-function fit with how it ended.
#[derive(Debug, Clone)]
pub struct TfFit {
    pub tf: TransferFunction,
    /// The Sanathanan–Koerner iterations settled: the denominator changed
    /// by less than [`SK_TOLERANCE`] (relative) in the last iteration.
    pub converged: bool,
    /// Iterations run.
    pub iterations: usize,
    /// The fitted pure delay, s (0 when not fitted).
    pub delay_s: f64,
}

/// Relative change of the denominator below which the SK iterations are
/// called converged: far above the SVD solve's rounding (1e-14 relative)
/// and far below any change that moves a mode visibly.
pub const SK_TOLERANCE: f64 = 1e-6;

/// Weighted log-ratio cost of a model against a measured FRF.
fn log_cost(frf: &Frf, model: &[Complex<f64>]) -> f64 {
    let w = line_weights(frf);
    frf.value
        .iter()
        .zip(model)
        .zip(&w)
        .map(|((g, m), w)| w * w * (m / g).ln().norm_sqr())
        .sum()
}

/// [`fit_tf_report`] with a pure delay of whole samples `z^{-d}` in front,
/// when `fit_delay`: the `d` in `0..=20` minimising the weighted log error.
/// Whole samples only, because the delay is then part of the transfer
/// function itself (`d` more powers of `z` in the denominator), so the
/// `[plant]` written carries it exactly; a fractional delay cannot be
/// written as a finite transfer function.
pub fn fit_tf_delay(frf: &Frf, ts: f64, nb: usize, na: usize, fit_delay: bool) -> Result<TfFit> {
    let mut best = fit_tf_report(frf, ts, nb, na, 20)?;
    if !fit_delay {
        return Ok(best);
    }
    let omega = frf.omega_rad_s();
    let mut best_cost = log_cost(frf, &tf_frf(&best.tf, ts, &omega));
    for d in 1..=DELAY_RANGE_SAMPLES.1 as usize {
        let mut g = frf.clone();
        delayed(&mut g.value, &omega, -(d as f64) * ts);
        let f = fit_tf_report(&g, ts, nb, na, 20)?;
        let mut den = f.tf.den.clone();
        den.extend(std::iter::repeat_n(0.0, d));
        let tf = TransferFunction::new(f.tf.num.clone(), den, Some(ts))?;
        let c = log_cost(frf, &tf_frf(&tf, ts, &omega));
        if c.is_finite() && c < best_cost {
            best_cost = c;
            best = TfFit {
                tf,
                delay_s: d as f64 * ts,
                ..f
            };
        }
    }
    Ok(best)
}

/// [`fit_tf`] that also says whether the iterations converged.
pub fn fit_tf_report(frf: &Frf, ts: f64, nb: usize, na: usize, iterations: usize) -> Result<TfFit> {
    if nb > na {
        return Err(Error::Usage(format!(
            "transfer function order {nb}/{na}: the numerator degree must not exceed the denominator's"
        )));
    }
    let nu = nb + 1 + na;
    if 2 * frf.len() < nu + 1 {
        return Err(Error::Usage(format!(
            "transfer function order {nb}/{na} needs more than {} excited lines, found {}",
            nu / 2,
            frf.len()
        )));
    }
    let w = line_weights(frf);
    let z: Vec<Complex<f64>> = frf
        .omega_rad_s()
        .iter()
        .map(|&om| Complex::from_polar(1.0, om * ts))
        .collect();
    let mut a_prev: Vec<f64> = {
        let mut v = vec![0.0; na + 1];
        v[0] = 1.0;
        v
    };
    let mut best: Option<TransferFunction> = None;
    let (mut converged, mut ran) = (false, 0);
    for _ in 0..iterations.max(1) {
        ran += 1;
        let m = frf.len();
        let mut mat = DMatrix::zeros(2 * m, nu);
        let mut rhs = DVector::zeros(2 * m);
        for k in 0..m {
            let g = frf.value[k];
            let scale = w[k] / (g * crate::lti::polyval(&a_prev, z[k]));
            let mut row = Vec::with_capacity(nu);
            for i in 0..=nb {
                row.push(z[k].powi((nb - i) as i32) * scale);
            }
            for i in 1..=na {
                row.push(-g * z[k].powi((na - i) as i32) * scale);
            }
            for (c, v) in row.iter().enumerate() {
                mat[(2 * k, c)] = v.re;
                mat[(2 * k + 1, c)] = v.im;
            }
            let r = g * z[k].powi(na as i32) * scale;
            rhs[2 * k] = r.re;
            rhs[2 * k + 1] = r.im;
        }
        let norms: Vec<f64> = (0..nu)
            .map(|c| mat.column(c).norm().max(f64::MIN_POSITIVE))
            .collect();
        for (c, n) in norms.iter().enumerate() {
            let mut col = mat.column_mut(c);
            col /= *n;
        }
        let sol = mat
            .svd(true, true)
            .solve(&rhs, 1e-14)
            .map_err(|e| Error::Numeric(format!("transfer-function fit: {e}")))?;
        let x: Vec<f64> = (0..nu).map(|c| sol[c] / norms[c]).collect();
        let num = x[..=nb].to_vec();
        let mut den = vec![1.0];
        den.extend_from_slice(&x[nb + 1..]);
        let change = den
            .iter()
            .zip(&a_prev)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max)
            / den.iter().map(|v| v.abs()).fold(1.0, f64::max);
        a_prev = den.clone();
        best = Some(TransferFunction::new(num, den, Some(ts))?);
        if ran > 1 && change < SK_TOLERANCE {
            converged = true;
            break;
        }
    }
    let tf = best.ok_or_else(|| Error::Numeric("transfer-function fit did not run".into()))?;
    Ok(TfFit {
        tf,
        converged,
        iterations: ran,
        delay_s: 0.0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A two-mass plant has one resonance, whatever its dampings: with
    /// none at all (the rigid body a double pole at 0) or at the
    /// optimiser's lower bound (1e-16), no "0.000 Hz" pair. The
    /// resonance is eq. (10)'s `sqrt(k_s / mu)`, `mu = m_M m_T / M`,
    /// to rounding when undamped.
    #[test]
    fn one_resonance_and_none_at_zero() {
        for (cs, cm, ct) in [(0.0, 0.0, 0.0), (1e-16, 1e-16, 1e-16), (1e-3, 1e-16, 2e-4)] {
            let p = TwoMassParams {
                m_motor: 1e-4,
                m_table: 1.5e-4,
                k_s: 21.32,
                c_s: cs,
                c_motor: cm,
                c_table: ct,
                delay_samples: 0,
            };
            let m = two_mass_modes(&p);
            assert_eq!(
                m.px_resonances.len(),
                1,
                "{cs} {cm} {ct}: {:?}",
                m.px_resonances
            );
            let mu = p.m_motor * p.m_table / (p.m_motor + p.m_table);
            let f = (p.k_s / mu).sqrt() / TWO_PI;
            assert!(
                (m.px_resonances[0].freq_hz / f - 1.0).abs() < 1e-3,
                "{:?} vs {f}",
                m.px_resonances
            );
        }
    }
}
