//! Noise and nonlinear distortion read from a periodic record: what the
//! data say about themselves before any model is fitted (the best linear
//! approximation of Pintelon & Schoukens, *System Identification: A
//! Frequency Domain Approach*, 2nd ed., ch. 3-4).
//!
//! For `P` periods of a periodic excitation each signal's spectrum is
//! averaged over the periods (`X̄_k`), and its period-to-period spread
//! `σ²_k = Σ |X_{p,k} - X̄_k|² / (P - 1)` is the noise: whatever does not
//! repeat with the excitation. The noise of the *averaged* spectrum is
//! `σ²_k / P` (P&S §2.4): that is the level reported and drawn.
//!
//! Where the excitation leaves lines out, the averaged spectrum at those
//! lines is nonlinear distortion plus noise (a linear system puts nothing
//! there). In an odd design (all excited lines odd multiples of the base
//! line `g`, the gcd of the excited line numbers), odd-order nonlinearities
//! (a cubic spring, Coulomb friction) fall only on odd lines, even-order
//! ones only on even lines (P&S §4.2.4): the levels at the non-excited odd
//! and even lines tell them apart. A full design (every line excited)
//! leaves nothing to look at: the levels are `None`.
//!
//! All levels are relative to the *local* excited level of the same signal
//! (the mean power of the excited lines next to each line), so that a
//! position spectrum falling as `1/f²` does not make low lines look loud;
//! each figure is the power mean of those ratios over the lines of its
//! class, in dB.
//!
//! Whether a distortion level is above the noise is a test, not a look:
//! with no distortion `E|X̄_k|² = σ²_k / P` exactly, so the ratio of the
//! summed powers `S = Σ w_k |X̄_k|² / (σ²_k/P)`-weighted over `M` lines to
//! the summed noise estimate has mean 1 and a relative standard deviation
//! `sqrt((1 + 1/(P-1)) / M_eff)` (each `|X̄_k|²` exponential, each `σ̂²_k`
//! with `2(P-1)` degrees of freedom; `M_eff` the effective number of lines
//! of the weights). Distortion is called present when the ratio exceeds 1
//! by [`DETECT_SIGMAS`] of those standard deviations.

use nalgebra::Complex;
use realfft::RealFftPlanner;
use serde::Serialize;

use super::frf::{
    backward_difference, block_spectra, detrend, Averaging, FrfSet, Record, MIN_BLOCKS_FOR_SPREAD,
};
use crate::error::Result;

/// Standard deviations of the noise-only ratio a distortion level must
/// exceed to be called present: with 6 tests per record (3 signals, odd
/// and even), 4 sigma keeps the false-alarm rate near 1e-4 per record for
/// a Gaussian ratio; the exponential tail of a few-line ratio (`M_eff = 3`:
/// `P(Γ(3) > 9.9) = 3e-3`) is still rare.
pub const DETECT_SIGMAS: f64 = 4.0;

/// Which lines the excitation leaves out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Design {
    /// Every line of the band excited: no distortion lines.
    Full,
    /// All excited lines odd multiples of the base line: non-excited odd
    /// and even lines separate odd and even nonlinearities.
    Odd,
    /// Lines left out, but the excited ones are not all odd: the
    /// non-excited lines mix odd and even distortion (reported as `odd_db`).
    Other,
}

/// The level of one class of non-excited lines of one signal.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Level {
    /// Typical `|X̄_k|² / local excited power`, dB: the median over `ln 2`
    /// (a robust mean, see `robust_mean`; the detection test uses the sums).
    pub db: f64,
    /// The noise at the same lines, same measure, dB.
    pub noise_db: f64,
    /// Lines of the class.
    pub lines: usize,
    /// Above the noise by more than [`DETECT_SIGMAS`] (module doc).
    pub above_noise: bool,
}

/// Noise and distortion of one signal.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SignalLevels {
    /// Noise of the averaged spectrum relative to the local excited level,
    /// power mean over all lines of the band, dB.
    pub noise_db: f64,
    pub odd: Option<Level>,
    pub even: Option<Level>,
}

/// The noise and distortion evidence of a record.
#[derive(Debug, Clone, PartialEq)]
pub struct Evidence {
    pub design: Design,
    /// Periods averaged.
    pub periods: usize,
    pub tau: SignalLevels,
    pub y_m: SignalLevels,
    pub y_t: SignalLevels,
    /// Distortion of `P_x` and `P_z` in the FRF's own units at the
    /// non-excited lines, `(Hz, |out| / local |in|)`: drawn under the FRF.
    pub px_odd: Vec<(f64, f64)>,
    pub px_even: Vec<(f64, f64)>,
    pub pz_odd: Vec<(f64, f64)>,
    pub pz_even: Vec<(f64, f64)>,
}

impl Evidence {
    /// The output signal's relative distortion amplitude (odd and even
    /// together), as a fraction: the share of the output the best linear
    /// approximation cannot explain, at the excited lines as well (P&S
    /// §3.4: for a random-phase multisine the stochastic distortion at
    /// the excited lines has the level of the non-excited ones).
    ///
    /// In an odd design only the odd lines count: the excited lines are
    /// odd, and an even nonlinearity puts its distortion on the even lines
    /// only (P&S §4.2.4), so the even lines' level is no error of the odd
    /// excited ones.
    pub fn distortion_rel(s: &SignalLevels, design: Design) -> Option<f64> {
        let even = if design == Design::Odd { None } else { s.even };
        let p: f64 = [s.odd, even]
            .iter()
            .flatten()
            .filter(|l| l.above_noise)
            .map(|l| 10f64.powf(l.db / 10.0))
            .fold(0.0, |a, b| a + b);
        if s.odd.is_none() && s.even.is_none() {
            None
        } else {
            Some(p.sqrt())
        }
    }
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// Period-averaged spectrum and the noise variance of that average, per line.
struct Averaged {
    mean: Vec<Complex<f64>>,
    noise: Vec<f64>,
}

fn averaged(spectra: &[Vec<Complex<f64>>]) -> Averaged {
    let p = spectra.len() as f64;
    let nl = spectra[0].len();
    let mut mean = vec![Complex::new(0.0, 0.0); nl];
    let mut noise = vec![0.0; nl];
    for k in 0..nl {
        let m: Complex<f64> = spectra.iter().map(|s| s[k]).sum::<Complex<f64>>() / p;
        let var = spectra.iter().map(|s| (s[k] - m).norm_sqr()).sum::<f64>() / (p - 1.0);
        mean[k] = m;
        noise[k] = var / p;
    }
    Averaged { mean, noise }
}

/// The lines of the band by class.
struct Classes {
    excited: Vec<usize>,
    odd: Vec<usize>,
    even: Vec<usize>,
    band: Vec<usize>,
}

/// Mean power of the excited lines next to `k` (below and above).
fn local_power(a: &Averaged, excited: &[usize], k: usize) -> f64 {
    let i = excited.partition_point(|&e| e < k);
    if i < excited.len() && excited[i] == k {
        return a.mean[k].norm_sqr();
    }
    let mut v = Vec::with_capacity(2);
    if i > 0 {
        v.push(a.mean[excited[i - 1]].norm_sqr());
    }
    if i < excited.len() {
        v.push(a.mean[excited[i]].norm_sqr());
    }
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Fewer lines than this: the level is their mean (a median of one or
/// two lines is no safer).
const MEDIAN_LINES: usize = 5;

/// The typical value of per-line power ratios: their median, over `ln 2`
/// when `exponential` (the median of exponentially distributed powers, a
/// noise-like or random-phase distortion line, is `ln 2` times their
/// mean), else the median itself (a noise variance estimate with many
/// degrees of freedom has its median near its mean); `mean` for fewer
/// than [`MEDIAN_LINES`] lines. A lightly damped mode that lifts a few
/// distortion lines by 20-30 dB raises a power mean by as much over a few
/// dozen lines; it does not move the median (issue 20: the bench's y_m).
fn robust_mean(mut v: Vec<f64>, mean: f64, exponential: bool) -> f64 {
    v.retain(|x| x.is_finite());
    if v.len() < MEDIAN_LINES {
        return mean;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    let med = if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    };
    if exponential {
        med / std::f64::consts::LN_2
    } else {
        med
    }
}

fn level(a: &Averaged, excited: &[usize], lines: &[usize], periods: usize) -> Option<Level> {
    if lines.is_empty() {
        return None;
    }
    let (mut s, mut n, mut w2) = (0.0, 0.0, 0.0);
    for &k in lines {
        let e = local_power(a, excited, k).max(f64::MIN_POSITIVE);
        s += a.mean[k].norm_sqr() / e;
        let w = a.noise[k] / e;
        n += w;
        w2 += w * w;
    }
    let m = lines.len() as f64;
    let m_eff = if w2 > 0.0 { n * n / w2 } else { m };
    let sd = ((1.0 + 1.0 / (periods as f64 - 1.0)) / m_eff).sqrt();
    let ratios = |f: &dyn Fn(usize) -> f64| -> Vec<f64> {
        lines
            .iter()
            .map(|&k| f(k) / local_power(a, excited, k).max(f64::MIN_POSITIVE))
            .collect()
    };
    Some(Level {
        db: 10.0 * robust_mean(ratios(&|k| a.mean[k].norm_sqr()), s / m, true).log10(),
        noise_db: 10.0 * robust_mean(ratios(&|k| a.noise[k]), n / m, false).log10(),
        lines: lines.len(),
        above_noise: s > n * (1.0 + DETECT_SIGMAS * sd),
    })
}

fn signal_levels(a: &Averaged, c: &Classes, periods: usize, design: Design) -> SignalLevels {
    let noise: f64 = c
        .band
        .iter()
        .map(|&k| a.noise[k] / local_power(a, &c.excited, k).max(f64::MIN_POSITIVE))
        .sum::<f64>()
        / c.band.len().max(1) as f64;
    let (odd, even) = match design {
        Design::Full => (None, None),
        Design::Odd => (
            level(a, &c.excited, &c.odd, periods),
            level(a, &c.excited, &c.even, periods),
        ),
        Design::Other => {
            let mut all: Vec<usize> = c.odd.iter().chain(&c.even).copied().collect();
            all.sort_unstable();
            (level(a, &c.excited, &all, periods), None)
        }
    };
    SignalLevels {
        noise_db: 10.0 * noise.log10(),
        odd,
        even,
    }
}

/// `|out| / sqrt(local power of in)` at the lines: an FRF-unit level.
fn frf_level(
    out: &Averaged,
    inp: &Averaged,
    excited: &[usize],
    lines: &[usize],
    df: f64,
) -> Vec<(f64, f64)> {
    lines
        .iter()
        .map(|&k| {
            (
                k as f64 * df,
                out.mean[k].norm() / local_power(inp, excited, k).sqrt().max(f64::MIN_POSITIVE),
            )
        })
        .collect()
}

/// The evidence of a record whose FRFs were estimated by period averaging
/// with at least [`MIN_BLOCKS_FOR_SPREAD`] periods; `None` otherwise
/// (Welch averaging has no period to compare, too few periods no spread).
pub fn evidence(rec: &Record, frfs: &FrfSet) -> Result<Option<Evidence>> {
    let (period, blocks) = match frfs.averaging {
        Averaging::Periodic { period, blocks } if blocks >= MIN_BLOCKS_FOR_SPREAD => {
            (period, blocks)
        }
        _ => return Ok(None),
    };
    let ts = frfs.ts;
    let df = 1.0 / (period as f64 * ts);
    let starts: Vec<usize> = (1..=blocks).map(|b| b * period).collect();
    let window = vec![1.0; period];
    let fft = RealFftPlanner::<f64>::new().plan_fft_forward(period);
    let v_m = backward_difference(&detrend(&rec.y_m), ts);
    let v_t = backward_difference(&detrend(&rec.y_t), ts);
    let av = |s: &[f64]| -> Result<Averaged> {
        Ok(averaged(
            &block_spectra(s, &starts, period, &window, &fft)?.spectra,
        ))
    };
    let (tau, ym, yt) = (av(&rec.tau)?, av(&v_m)?, av(&v_t)?);
    let excited = super::floor::excited_lines(frfs, df);
    let (k0, k1) = (excited[0], *excited.last().unwrap());
    let g = excited.iter().fold(0, |a, &k| gcd(a, k));
    let odd_design = excited.iter().all(|&k| (k / g) % 2 == 1);
    let left_out: Vec<usize> = (k0..=k1)
        .filter(|&k| k % g == 0 && excited.binary_search(&k).is_err())
        .collect();
    let design = if left_out.is_empty() {
        Design::Full
    } else if odd_design {
        Design::Odd
    } else {
        Design::Other
    };
    let (odd, even): (Vec<usize>, Vec<usize>) = if design == Design::Odd {
        left_out.iter().partition(|&&k| (k / g) % 2 == 1)
    } else {
        (left_out.clone(), vec![])
    };
    let c = Classes {
        band: (k0..=k1).filter(|k| k % g == 0).collect(),
        excited,
        odd,
        even,
    };
    Ok(Some(Evidence {
        design,
        periods: blocks,
        tau: signal_levels(&tau, &c, blocks, design),
        y_m: signal_levels(&ym, &c, blocks, design),
        y_t: signal_levels(&yt, &c, blocks, design),
        px_odd: frf_level(&ym, &tau, &c.excited, &c.odd, df),
        px_even: frf_level(&ym, &tau, &c.excited, &c.even, df),
        pz_odd: frf_level(&yt, &ym, &c.excited, &c.odd, df),
        pz_even: frf_level(&yt, &ym, &c.excited, &c.even, df),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distortion lines at one level, a few of them lifted 30 dB by a
    /// mode: the level reported is the common one (within 1 dB: the
    /// median of 40 values of which 4 are lifted sits among the others),
    /// where the power mean would read 20 dB higher.
    #[test]
    fn a_few_lifted_distortion_lines_do_not_raise_the_level() {
        let nl = 200;
        let mut mean = vec![Complex::new(0.0, 0.0); nl];
        let noise = vec![1e-12; nl];
        let excited: Vec<usize> = (1..nl).step_by(4).collect();
        let odd: Vec<usize> = (3..nl - 1).step_by(4).take(40).collect();
        for &k in &excited {
            mean[k] = Complex::new(1.0, 0.0);
        }
        for (i, &k) in odd.iter().enumerate() {
            // |X|^2 = 1e-4 * ln 2 (a median of exponential powers of mean 1e-4).
            let p: f64 = if i % 10 == 3 {
                1e-1
            } else {
                1e-4 * std::f64::consts::LN_2
            };
            mean[k] = Complex::new(p.sqrt(), 0.0);
        }
        let a = Averaged { mean, noise };
        let l = level(&a, &excited, &odd, 10).unwrap();
        assert!((l.db - -40.0).abs() < 1.0, "level {} dB", l.db);
        assert!(l.above_noise);
    }
}
