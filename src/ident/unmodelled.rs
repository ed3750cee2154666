//! Modes the fitted model leaves out: resonances in the residual
//! `G_meas / G_model` of each FRF.
//!
//! A mode the model lacks multiplies the measured FRF by a pole-zero pair
//! (a mode of a chain of masses adds a pole pair to every transfer function
//! of the chain and a zero pair to most; Preumont, *Vibration Control of
//! Active Structures*, ch. 2). So the residual's complex logarithm
//! `r_k = ln(G_k / M_k)` is fitted by the log of the unit-DC-gain factor
//!
//! `F(s) = (w_p² / w_z²) (s² + 2 z_z w_z s + w_z²) / (s² + 2 z_p w_p s + w_p²)`
//!
//! (Levenberg–Marquardt on `ln w_p, ln z_p, ln w_z, ln z_z`, started where
//! the residual changes fastest from line to line).
//!
//! Each line is weighed by its relative standard deviation: the
//! period-to-period noise, the floor of the non-excited lines next to it
//! ([`super::floor`]: quantisation, friction and lead-error distortion,
//! which repeat with a periodic excitation and so are not in the noise)
//! and the fit's 2 % model floor. Lines at [`MAX_LINE_SD`] or worse are
//! left out: there the output is down at its floor, the measured FRF is
//! the floor's, not the plant's, and the log residual is biased upward
//! with a random phase. (On the shipped axis simulated with its 0.25 um
//! table encoder, the table's response above ~800 Hz is such a floor: the
//! log residual of `P_z` sat at +1 to +1.7 there, a factor 3-5, and was
//! read as a mode near 960 Hz before the floor was counted.) A candidate
//! is kept when
//!
//! - it explains the residual: the F-test of the nested least-squares
//!   problem, `((C0 - C1)/4) / s² > F_crit(4, 2N - 4)` at the level
//!   [`ALPHA`] shared (Bonferroni) among all candidates tried, with the
//!   error scale `s² = max(C1 / (2N - 4), 1)`: the residual's own scatter
//!   after the fit (so a model error spread evenly over the band is not
//!   taken for a mode), but not below the lines' own uncertainty (a
//!   scatter of 1 with weights `1 / sd`: a perfect fit's rounding residual
//!   is no mode however small its scatter);
//! - it is a resonance: a lightly damped pole pair (`z_p <= MAX_MODE_DAMPING`) inside
//!   the excited band, resolved by the lines (half-power band `2 z_p f_p`
//!   at least two line spacings of the design), else its four parameters
//!   fit one or two outlying lines and the F-test's premise fails;
//! - it is not one of the model's own modes: farther than ten half-power
//!   bandwidths (`10 z f`) and two line spacings from each. A wrong
//!   frequency or damping of a fitted mode leaves a residual that is itself
//!   a pole-zero pair, falling off as `z f / |f - f_0|`: within ten
//!   bandwidths (a tenth of its peak) it cannot be told from a missing mode.

use nalgebra::{Complex, DMatrix, DVector, Dyn, Owned};

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};

use super::fit::Mode;
use super::frf::Frf;

const TWO_PI: f64 = 2.0 * std::f64::consts::PI;

/// Family-wise false-alarm level of the unmodelled-mode search.
pub const ALPHA: f64 = 1e-3;

/// Largest damping ratio reported as an unmodelled *mode*. What makes
/// learning diverge is a lightly damped resonance, whose phase turns by
/// nearly 180 degrees within `+-z f` of it (a resonance peak of
/// `1/(2 z)` = 14 dB and more at `z = 0.1`). A broad bump of the residual
/// with more damping (friction at low velocity acting as a damper, a mild
/// misfit of the two-mass damping) is model error the fit error already
/// reports, not a mode: on simulated axes without an extra mode such bumps
/// came out at 3-11 Hz with `z` = 0.17-0.6.
pub const MAX_MODE_DAMPING: f64 = 0.1;
/// The fit's model floor (relative): the two-mass model is not exact to
/// better than this on a real drive, the fit's weights carry it too.
const MODEL_FLOOR: f64 = 0.02;
/// Lines whose relative standard deviation reaches this are left out of
/// the search: the log residual `ln(1 + e)` is a measurement of the FRF
/// only while the relative error `|e| < 1`; for a circular Gaussian `e` of
/// standard deviation `s`, `P(|e| > 1) = exp(-1/s²)`: 2 % at 0.5, 37 % at
/// 1 (a line down at its floor), where the log is biased upward and its
/// phase is uniform.
pub const MAX_LINE_SD: f64 = 0.5;
/// Candidates tried per FRF and round; rounds per FRF.
const CANDIDATES: usize = 5;
const ROUNDS: usize = 3;
/// Starts taken per class of non-excited lines: where they stand out most
/// from the lines around them ([`quiet_peaks`]).
const QUIET_SEEDS: usize = 2;

/// A mode found in the residual of one FRF.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct UnmodelledMode {
    /// The pole pair: frequency and damping.
    pub mode: Mode,
    /// The zero pair that comes with it in this FRF.
    pub zero: Mode,
    /// `P_x` or `P_z`.
    pub frf: &'static str,
    /// The F statistic (see the module doc) and its critical value.
    pub f_stat: f64,
    pub f_crit: f64,
}

/// `P(F > f)` for `F(4, d2)`: `I_x(d2/2, 2) = x^a (1 + a (1 - x))`, `x = d2 / (d2 + 4 f)`.
fn f4_survival(f: f64, d2: f64) -> f64 {
    let a = d2 / 2.0;
    let x = d2 / (d2 + 4.0 * f);
    x.powf(a) * (1.0 + a * (1.0 - x))
}

/// The `1 - alpha` quantile of `F(4, d2)`, by bisection.
pub fn f4_critical(alpha: f64, d2: f64) -> f64 {
    let (mut lo, mut hi) = (0.0, 1e8);
    for _ in 0..200 {
        let m = 0.5 * (lo + hi);
        if f4_survival(m, d2) > alpha {
            lo = m;
        } else {
            hi = m;
        }
    }
    0.5 * (lo + hi)
}

/// `ln F(j w)` of the mode factor (module doc) at parameters `theta`.
fn ln_factor(theta: &DVector<f64>, w: f64) -> Complex<f64> {
    let (wp, zp, wz, zz) = (
        theta[0].exp(),
        theta[1].exp(),
        theta[2].exp(),
        theta[3].exp(),
    );
    let s = Complex::new(0.0, w);
    let num = s * s + s * (2.0 * zz * wz) + wz * wz;
    let den = s * s + s * (2.0 * zp * wp) + wp * wp;
    (num / den * (wp * wp / (wz * wz))).ln()
}

struct Problem<'a> {
    r: &'a [Complex<f64>],
    w: &'a [f64],
    omega: &'a [f64],
    theta: DVector<f64>,
}

impl Problem<'_> {
    fn res(&self, t: &DVector<f64>) -> Option<DVector<f64>> {
        let mut out = DVector::zeros(2 * self.r.len());
        for k in 0..self.r.len() {
            let mut d = self.r[k] - ln_factor(t, self.omega[k]);
            // The phase residual modulo 2 pi: a pole pair turns it by up to pi.
            d.im = (d.im + std::f64::consts::PI).rem_euclid(TWO_PI) - std::f64::consts::PI;
            out[2 * k] = self.w[k] * d.re;
            out[2 * k + 1] = self.w[k] * d.im;
        }
        out.iter().all(|v| v.is_finite()).then_some(out)
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;
    fn set_params(&mut self, x: &DVector<f64>) {
        // Damping between 1e-4 and 10, frequencies within e^±3 of the start.
        let mut t = x.clone();
        t[1] = t[1].clamp(-9.2, 2.3);
        t[3] = t[3].clamp(-9.2, 2.3);
        self.theta = t;
    }
    fn params(&self) -> DVector<f64> {
        self.theta.clone()
    }
    fn residuals(&self) -> Option<DVector<f64>> {
        self.res(&self.theta)
    }
    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let h = 1e-6;
        let r0 = self.residuals()?;
        let mut j = DMatrix::zeros(r0.len(), 4);
        for i in 0..4 {
            let mut tp = self.theta.clone();
            tp[i] += h;
            let mut tm = self.theta.clone();
            tm[i] -= h;
            j.set_column(i, &((self.res(&tp)? - self.res(&tm)?) / (2.0 * h)));
        }
        Some(j)
    }
}

fn cost(r: &[Complex<f64>], w: &[f64]) -> f64 {
    r.iter().zip(w).map(|(d, w)| w * w * d.norm_sqr()).sum()
}

fn mode_of(wn: f64, z: f64) -> Mode {
    Mode {
        freq_hz: wn / TWO_PI,
        damping: z,
    }
}

/// A mode's peak in the non-excited lines, relative to the lines around
/// it, at least this (power ratio, 6 dB) confirms a candidate too narrow
/// for the excited lines (see [`confirmed_by_quiet_lines`]). A fixture
/// mode at 250 Hz (damping 0.011, lines 1 Hz apart) lifted its two
/// nearest odd lines 8 dB.
pub const QUIET_PEAK: f64 = 4.0;

/// The non-excited lines of one class (odd or even) of an FRF's output,
/// in the FRF's units over the model's magnitude at each line: `(Hz,
/// |Y_q| / |U_local| / |G_model(f_q)|)`. Nonlinear distortion and noise
/// that enter before the plant pass its dynamics like the excitation does;
/// divided by the model, they are flat where the model is right and
/// show a mode the model lacks as a peak.
pub type QuietLines = Vec<(f64, f64)>;

/// Whether the non-excited lines show a resonance at `fp` (Hz) with
/// half-power half-width `hw = z fp`: in one class, the mean power of the
/// lines within `max(hw, df0)` of `fp` is at least [`QUIET_PEAK`] times
/// the mean power of the lines 3 to 15 half-widths away (estimated from
/// their median over ln 2, the median of exponentially distributed line
/// powers, so that another peak in the ring does not lift it). Without a
/// mode the near lines' mean power reaches 4 times the ring's with
/// probability `P(Gamma(2) >= 8)` = 3e-3 for two lines (less for more):
/// this is no test on its own but tells a peak the non-excited lines
/// show from one or two outlying excited lines; the candidate must pass
/// the F-test besides.
pub fn confirmed_by_quiet_lines(quiet: &[QuietLines], fp: f64, hw: f64, df0: f64) -> bool {
    quiet.iter().any(|lines| {
        let near: Vec<f64> = lines
            .iter()
            .filter(|(f, _)| (f - fp).abs() <= hw.max(df0))
            .map(|(_, r)| r * r)
            .collect();
        let mut ring: Vec<f64> = lines
            .iter()
            .filter(|(f, _)| {
                let d = (f - fp).abs();
                d >= 3.0 * hw && d <= 15.0 * hw.max(df0)
            })
            .map(|(_, r)| r * r)
            .collect();
        if near.len() < 2 || ring.len() < 6 {
            return false;
        }
        ring.sort_by(|a, b| a.total_cmp(b));
        let base = ring[ring.len() / 2] / std::f64::consts::LN_2;
        let peak = near.iter().sum::<f64>() / near.len() as f64;
        base > 0.0 && peak >= QUIET_PEAK * base
    })
}

/// Frequencies where the non-excited lines of a class stand out most from
/// their neighbours (power over the median of the 15 lines on either
/// side), [`QUIET_SEEDS`] per class: a mode among the distortion lines,
/// narrower than the excited lines' spacing, lifts them there while the
/// slope of the excited lines' residual, which picks the other starts,
/// may not point at it.
fn quiet_peaks(quiet: &[QuietLines]) -> Vec<f64> {
    let mut out = Vec::new();
    for lines in quiet {
        let p: Vec<f64> = lines.iter().map(|(_, r)| r * r).collect();
        let mut score: Vec<(f64, f64)> = (0..p.len())
            .filter_map(|i| {
                let lo = i.saturating_sub(15);
                let hi = (i + 16).min(p.len());
                let mut around: Vec<f64> = (lo..hi).filter(|&j| j != i).map(|j| p[j]).collect();
                if around.len() < 10 {
                    return None;
                }
                around.sort_by(|a, b| a.total_cmp(b));
                let m = around[around.len() / 2];
                (m > 0.0).then(|| (p[i] / m, lines[i].0))
            })
            .collect();
        score.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut taken: Vec<f64> = Vec::new();
        for (_, f) in score {
            if taken.len() == QUIET_SEEDS {
                break;
            }
            if taken.iter().all(|t| (t - f).abs() > 10.0) {
                taken.push(f);
            }
        }
        out.extend(taken);
    }
    out
}

/// Resonances in the residual of `meas` against `model` (values at the
/// lines of `meas`) that are not near `known` modes (module doc). `quiet`:
/// the output's non-excited lines by class ([`QuietLines`]), which
/// resolve a mode narrower than the excited lines' spacing (an odd-odd
/// design excites every fourth line): such a candidate is kept when its
/// half-power band spans two lines of the record's own grid and the
/// non-excited lines show its peak ([`confirmed_by_quiet_lines`]).
pub fn find(
    name: &'static str,
    meas: &Frf,
    model: &[Complex<f64>],
    floor_rel: Option<&[f64]>,
    known: &[Mode],
    quiet: &[QuietLines],
) -> Vec<UnmodelledMode> {
    let n = meas.len();
    if n < 12 {
        return vec![];
    }
    // Each line's relative standard deviation: the period-to-period noise
    // and the floor of the non-excited lines (quantisation, friction and
    // lead-error distortion, which repeat with the excitation and so are
    // not in the noise; see [`super::floor`]), with the fit's 2 % model
    // floor. Unknown noise (fewer than 3 periods) counts as zero.
    let sd: Vec<f64> = (0..n)
        .map(|k| {
            let s = meas.std_rel[k];
            let s = if s.is_nan() { 0.0 } else { s };
            let fl = floor_rel.map_or(0.0, |f| f[k]);
            (s * s + fl * fl + MODEL_FLOOR * MODEL_FLOOR).sqrt()
        })
        .collect();
    // The design's line spacing: the median step between the lines (the
    // mean would count the lines the coherence left out as spacing).
    let df = {
        let mut d: Vec<f64> = meas.freq_hz.windows(2).map(|p| p[1] - p[0]).collect();
        d.sort_by(|a, b| a.total_cmp(b));
        d[d.len() / 2]
    };
    // Only lines whose log residual is a measurement (module doc).
    let keep: Vec<usize> = (0..n).filter(|&k| sd[k] < MAX_LINE_SD).collect();
    if keep.len() < 12 {
        return vec![];
    }
    let meas = &meas.select(|k| sd[k] < MAX_LINE_SD);
    let model: Vec<Complex<f64>> = keep.iter().map(|&k| model[k]).collect();
    let sd: Vec<f64> = keep.iter().map(|&k| sd[k]).collect();
    let n = keep.len();
    let omega = meas.omega_rad_s();
    let w: Vec<f64> = sd.iter().map(|s| 1.0 / s).collect();
    let mut r: Vec<Complex<f64>> = meas
        .value
        .iter()
        .zip(&model)
        .map(|(g, m)| (g / m).ln())
        .collect();
    let (f_lo, f_hi) = (meas.freq_hz[0], meas.freq_hz[n - 1]);
    // The record's own line spacing: the finest step between any two of
    // its lines, excited or not.
    let df0 = {
        let mut all: Vec<f64> = meas.freq_hz.clone();
        all.extend(quiet.iter().flatten().map(|(f, _)| *f));
        all.sort_by(|a, b| a.total_cmp(b));
        all.windows(2)
            .map(|p| p[1] - p[0])
            .filter(|d| *d > 1e-9)
            .fold(df, f64::min)
    };
    let d2 = (2 * n - 4) as f64;
    let f_crit = f4_critical(
        ALPHA / (2 * (CANDIDATES + 2 * QUIET_SEEDS) * ROUNDS) as f64,
        d2,
    );
    let near_known = |f: f64, list: &[Mode]| {
        list.iter()
            .any(|m| (f - m.freq_hz).abs() < (10.0 * m.damping.abs() * m.freq_hz).max(2.0 * df))
    };
    let mut found = Vec::new();
    for _ in 0..ROUNDS {
        let c0 = cost(&r, &w);
        // Where the residual changes fastest, away from the known modes.
        let mut slope: Vec<(f64, usize)> = (1..n - 1)
            .map(|k| ((w[k] * (r[k + 1] - r[k - 1])).norm(), k))
            .filter(|&(_, k)| !near_known(meas.freq_hz[k], known))
            .collect();
        slope.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut picked: Vec<usize> = Vec::new();
        for &(_, k) in &slope {
            if picked
                .iter()
                .all(|&p| (meas.freq_hz[p] - meas.freq_hz[k]).abs() > 3.0 * df)
            {
                picked.push(k);
            }
            if picked.len() == CANDIDATES {
                break;
            }
        }
        let mut starts: Vec<f64> = picked.iter().map(|&k| omega[k]).collect();
        starts.extend(
            quiet_peaks(quiet)
                .into_iter()
                .filter(|&f| f >= f_lo && f <= f_hi && !near_known(f, known))
                .filter(|&f| {
                    found
                        .iter()
                        .all(|m: &UnmodelledMode| (m.mode.freq_hz - f).abs() > 3.0 * df)
                })
                .map(|f| TWO_PI * f),
        );
        let mut best: Option<(f64, DVector<f64>)> = None;
        for &wp in &starts {
            for ratio in [0.95, 1.05] {
                let t0 =
                    DVector::from_vec(vec![wp.ln(), 0.02f64.ln(), (wp * ratio).ln(), 0.02f64.ln()]);
                let p = Problem {
                    r: &r,
                    w: &w,
                    omega: &omega,
                    theta: t0,
                };
                let (p, rep) = LevenbergMarquardt::new().with_patience(100).minimize(p);
                let c1 = 2.0 * rep.objective_function;
                let t = p.theta;
                let fp = t[0].exp() / TWO_PI;
                // A resonance (a peak: z < 1/sqrt 2) inside the band, not a known mode.
                // Resolved: its half-power band 2 z f spans at least two line
                // spacings (three lines), else its four parameters fit one or
                // two outlying lines and the F-test's premise fails.
                let hw = t[1].exp() * fp;
                let resolved =
                    hw >= df || (hw >= df0 && confirmed_by_quiet_lines(quiet, fp, hw, df0));
                let valid = t[1].exp() <= MAX_MODE_DAMPING
                    && resolved
                    && fp >= f_lo
                    && fp <= f_hi
                    && !near_known(fp, known);
                if valid && c1.is_finite() && best.as_ref().is_none_or(|b| c1 < b.0) {
                    best = Some((c1, t));
                }
            }
        }
        let Some((c1, t)) = best else { break };
        // The error scale: the residual's own scatter after the fit, but not
        // below what the lines' standard deviations allow (the weights are
        // 1 / sd, so a scatter of 1 is what the data's uncertainty
        // explains): where the lines are better than the model floor, a
        // scale-free test takes rounding for a mode.
        let f_stat = ((c0 - c1) / 4.0) / (c1 / d2).max(1.0);
        let (wp, zp, wz, zz) = (t[0].exp(), t[1].exp(), t[2].exp(), t[3].exp());
        let mode = mode_of(wp, zp);
        if f_stat <= f_crit {
            break;
        }
        found.push(UnmodelledMode {
            mode,
            zero: mode_of(wz, zz),
            frf: name,
            f_stat,
            f_crit,
        });
        for (rk, &om) in r.iter_mut().zip(&omega) {
            *rk -= ln_factor(&t, om);
        }
    }
    found
}

/// The modes of both FRFs as one list: a mode seen in both (within 3 %,
/// the spread of two independent fits of the same lightly damped mode on
/// a 1 Hz grid) counted once, from the FRF where it is clearer (larger F).
pub fn merge(mut all: Vec<UnmodelledMode>) -> Vec<UnmodelledMode> {
    all.sort_by(|a, b| b.f_stat.total_cmp(&a.f_stat));
    let mut out: Vec<UnmodelledMode> = Vec::new();
    for m in all {
        if out
            .iter()
            .all(|o| (o.mode.freq_hz - m.mode.freq_hz).abs() > 0.03 * o.mode.freq_hz)
        {
            out.push(m);
        }
    }
    out.sort_by(|a, b| a.mode.freq_hz.total_cmp(&b.mode.freq_hz));
    out
}
