//! The floor under each excited line: what a periodic record holds at the
//! lines its excitation leaves out, read as the uncertainty of the FRF at
//! the excited lines next to them.
//!
//! The period-to-period spread ([`super::frf`]'s standard deviation) sees
//! only what does not repeat with the excitation. Encoder quantisation,
//! Coulomb friction and the lead error of the screw are deterministic
//! functions of a periodic motion: they repeat every period, so they are
//! not in that spread, yet they sit on the excited lines as well. With a
//! random-phase multisine their stochastic part has, at the excited lines,
//! the level it has at the non-excited ones (the best linear
//! approximation's "total variance", Pintelon & Schoukens, *System
//! Identification: A Frequency Domain Approach*, 2nd ed., §3.4 and §4.2);
//! quantisation error of a busy signal is white (Widrow & Kollár,
//! *Quantization Noise*, 2008, ch. 4), so it has that level too. The
//! non-excited lines used are those inside the band that an odd or
//! random-odd design leaves out and those outside the band (below its
//! lowest and above its highest line), whatever the design.
//!
//! For the FRF `G = Y / U` (with the excitation as instrument, `S_xy /
//! S_xu`: the same first-order error) a floor of power `F_y` under `Y` and
//! `F_u` under `U` gives the relative variance `F_y / |Y|² + F_u / |U|²`.
//! A line whose output is down at its floor (relative standard deviation
//! near 1: the table's response at 1 kHz under a 0.25 um encoder) shows
//! the floor, not the plant, however many periods are averaged.

use nalgebra::Complex;
use realfft::RealFftPlanner;

use super::frf::{backward_difference, block_spectra, detrend, Averaging, FrfSet, Record};
use crate::error::Result;

/// Non-excited lines nearest to an excited one whose mean power is its
/// floor: eight lines give the mean within about 1/sqrt(8) = 35 % (each
/// line's power roughly exponential), ample for a standard deviation that
/// weighs lines and sets a threshold, and local enough to follow a floor
/// that falls with frequency (friction harmonics).
pub const FLOOR_LINES: usize = 8;

/// The floor's relative standard deviation of `P_x` and `P_z` at each
/// excited line (aligned with `frfs.px.freq_hz`).
#[derive(Debug, Clone, PartialEq)]
pub struct Floor {
    pub px_rel: Vec<f64>,
    pub pz_rel: Vec<f64>,
}

/// Period-averaged spectrum of a signal at lines `0..=period/2`.
fn averaged(s: &[f64], starts: &[usize], period: usize) -> Result<Vec<Complex<f64>>> {
    let fft = RealFftPlanner::<f64>::new().plan_fft_forward(period);
    let b = block_spectra(s, starts, period, &vec![1.0; period], &fft)?;
    let p = b.spectra.len() as f64;
    Ok((0..b.spectra[0].len())
        .map(|k| b.spectra.iter().map(|sp| sp[k]).sum::<Complex<f64>>() / p)
        .collect())
}

/// The DFT line numbers of the excited lines (line spacing `df`).
pub(crate) fn excited_lines(frfs: &FrfSet, df: f64) -> Vec<usize> {
    frfs.px
        .freq_hz
        .iter()
        .map(|f| (f / df).round() as usize)
        .collect()
}

/// The non-excited lines (1 .. below Nyquist: DC holds the offset, Nyquist
/// is real-valued) whose distortion can fall on the excited lines. In an
/// odd design (every excited line an odd multiple of their gcd `g`) only
/// the odd multiples of `g`: an even nonlinearity puts its distortion on
/// the even lines only (Pintelon & Schoukens §4.2.4), so even-line
/// distortion is no uncertainty of the odd excited lines. Otherwise every
/// non-excited line.
pub(crate) fn same_class_quiet(excited: &[usize], period: usize) -> Vec<usize> {
    let top = period.div_ceil(2);
    let g = excited.iter().fold(0, |a, &k| gcd(a, k));
    let odd = g > 0 && excited.iter().all(|&k| (k / g) % 2 == 1);
    let left_out_inside = excited.windows(2).any(|w| w[1] - w[0] > g.max(1));
    (1..top)
        .filter(|k| excited.binary_search(k).is_err())
        .filter(|&k| !(odd && left_out_inside) || (k % g == 0 && (k / g) % 2 == 1))
        .collect()
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// Mean power of the [`FLOOR_LINES`] non-excited lines nearest to `k`, as
/// their median over ln 2 (the median of exponentially distributed line
/// powers is ln 2 times their mean): a lightly damped mode that lifts one
/// or two distortion lines near it does not lift the floor of the excited
/// lines around it, which would hide the mode's own misfit there.
fn robust_floor_at(spec: &[Complex<f64>], quiet: &[usize], k: usize) -> f64 {
    median_floor_at(spec, quiet, k) / std::f64::consts::LN_2
}

/// The median power of the [`FLOOR_LINES`] non-excited lines nearest to `k`.
fn median_floor_at(spec: &[Complex<f64>], quiet: &[usize], k: usize) -> f64 {
    let i = quiet.partition_point(|&q| q < k);
    let (mut lo, mut hi) = (i, i);
    let mut p = Vec::with_capacity(FLOOR_LINES);
    while p.len() < FLOOR_LINES && (lo > 0 || hi < quiet.len()) {
        let take_lo = hi >= quiet.len() || (lo > 0 && k - quiet[lo - 1] <= quiet[hi] - k);
        let q = if take_lo {
            lo -= 1;
            quiet[lo]
        } else {
            hi += 1;
            quiet[hi - 1]
        };
        p.push(spec[q].norm_sqr());
    }
    p.sort_by(|a, b| a.total_cmp(b));
    match p.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => p[n / 2],
        n => 0.5 * (p[n / 2 - 1] + p[n / 2]),
    }
}

/// The power of a signal at the excited line `excited[i]`: its own power
/// or, if smaller, the median of the excited lines around it (the
/// [`FLOOR_LINES`] on either side). A deterministic floor (quantisation)
/// repeats every period, so the coherence does not flag it; where the
/// output is down at its floor, the lines the fit keeps are the ones the
/// floor happens to lift (their coherence passed), and their own power
/// would call them clean. The local median does not pick.
fn signal_power(spec: &[Complex<f64>], excited: &[usize], i: usize) -> f64 {
    let lo = i.saturating_sub(FLOOR_LINES);
    let hi = (i + FLOOR_LINES + 1).min(excited.len());
    let mut p: Vec<f64> = excited[lo..hi]
        .iter()
        .map(|&k| spec[k].norm_sqr())
        .collect();
    p.sort_by(|a, b| a.total_cmp(b));
    p[p.len() / 2]
        .min(spec[excited[i]].norm_sqr())
        .max(f64::MIN_POSITIVE)
}

/// The floor of a record whose FRFs were estimated by period averaging
/// (any number of periods: the floor is read off the averaged spectrum,
/// not the spread); `None` for Welch averaging (a window smears every line
/// into its neighbours) or when every line up to Nyquist is excited.
pub fn floor(rec: &Record, frfs: &FrfSet) -> Result<Option<Floor>> {
    let Averaging::Periodic { period, blocks } = frfs.averaging else {
        return Ok(None);
    };
    let ts = frfs.ts;
    let df = 1.0 / (period as f64 * ts);
    let starts: Vec<usize> = (1..=blocks).map(|b| b * period).collect();
    let excited = excited_lines(frfs, df);
    let quiet = same_class_quiet(&excited, period);
    if quiet.is_empty() {
        return Ok(None);
    }
    let v_m = backward_difference(&detrend(&rec.y_m), ts);
    let v_t = backward_difference(&detrend(&rec.y_t), ts);
    let (tau, vm, vt) = (
        averaged(&rec.tau, &starts, period)?,
        averaged(&v_m, &starts, period)?,
        averaged(&v_t, &starts, period)?,
    );
    let rel = |out: &[Complex<f64>], inp: &[Complex<f64>]| -> Vec<f64> {
        (0..excited.len())
            .map(|i| {
                let k = excited[i];
                let a = robust_floor_at(out, &quiet, k) / signal_power(out, &excited, i);
                let b = robust_floor_at(inp, &quiet, k) / signal_power(inp, &excited, i);
                (a + b).sqrt()
            })
            .collect()
    };
    Ok(Some(Floor {
        px_rel: rel(&vm, &tau),
        pz_rel: rel(&vt, &vm),
    }))
}

/// The values `v` (at the lines `all_hz`) at the lines `sel_hz`, a subset
/// of them (as [`super::Frf::select`] keeps them).
pub fn at_lines(all_hz: &[f64], v: &[f64], sel_hz: &[f64]) -> Vec<f64> {
    sel_hz
        .iter()
        .map(|f| {
            let i = all_hz.partition_point(|a| a < f).min(v.len() - 1);
            v[i]
        })
        .collect()
}

/// What one encoder signal holds at the excited lines, in its own unit
/// (mm of position), for `certify` (is the output above its floor?) and
/// `tune` (the non-repeating noise the learning loop will see).
#[derive(Debug, Clone, PartialEq)]
pub struct SignalLines {
    /// Amplitude of the period-averaged signal at the line, `2 |X̄_k| / N`, mm.
    pub amp: Vec<f64>,
    /// RMS amplitude the floor leaves at the line, mm, on the same scale
    /// as `amp`: from the [`FLOOR_LINES`] nearest non-excited lines of the
    /// averaged spectrum when the record has any, `2 sqrt(median |X̄_q|^2
    /// / ln 2) / N` (the median, over `ln 2`, is the mean power of
    /// exponentially distributed line powers, and one loud line, the
    /// 1 Hz line below a band that holds the slow drift, does not move
    /// it), else from the encoder step `q` as white quantisation error
    /// `2 q / sqrt(12 N)`, else NaN (unknown).
    pub floor: Vec<f64>,
    /// One-sided amplitude spectral density of the non-repeating part,
    /// mm/sqrt(Hz): `sqrt(2 Ts s_k^2 / N)` with `s_k^2 = sum_p |X_{p,k} -
    /// X̄_k|^2 / (P - 1)`, so that for white noise of variance `sigma^2`
    /// the integral of `asd^2` from 0 to Nyquist is `sigma^2`. NaN with
    /// fewer than [`super::frf::MIN_BLOCKS_FOR_SPREAD`] periods.
    pub noise_asd: Vec<f64>,
}

/// [`SignalLines`] of `y_m` and `y_t` at the excited lines of `frfs`.
#[derive(Debug, Clone, PartialEq)]
pub struct EncoderLines {
    pub y_m: SignalLines,
    pub y_t: SignalLines,
}

/// The encoder signals' levels at the excited lines of a record whose FRFs
/// were estimated by period averaging; `None` for Welch averaging (no
/// period, no line that is the excitation's alone). `step`: the encoder
/// steps `[motor, table]`, mm, when known (the floor of a record whose
/// every line up to Nyquist is excited).
pub fn encoder_lines(
    rec: &Record,
    frfs: &FrfSet,
    step: Option<[f64; 2]>,
) -> Result<Option<EncoderLines>> {
    let Averaging::Periodic { period, blocks } = frfs.averaging else {
        return Ok(None);
    };
    let ts = frfs.ts;
    let n = period as f64;
    let df = 1.0 / (n * ts);
    let starts: Vec<usize> = (1..=blocks).map(|b| b * period).collect();
    let excited = excited_lines(frfs, df);
    let top = period.div_ceil(2);
    let quiet: Vec<usize> = (1..top)
        .filter(|k| excited.binary_search(k).is_err())
        .collect();
    let fft = RealFftPlanner::<f64>::new().plan_fft_forward(period);
    let one = |s: &[f64], q: Option<f64>| -> Result<SignalLines> {
        let b = block_spectra(&detrend(s), &starts, period, &vec![1.0; period], &fft)?;
        let p = b.spectra.len() as f64;
        let mean: Vec<Complex<f64>> = (0..b.spectra[0].len())
            .map(|k| b.spectra.iter().map(|sp| sp[k]).sum::<Complex<f64>>() / p)
            .collect();
        let amp = excited.iter().map(|&k| 2.0 * mean[k].norm() / n).collect();
        let floor = excited
            .iter()
            .map(|&k| {
                if !quiet.is_empty() {
                    2.0 * (median_floor_at(&mean, &quiet, k) / std::f64::consts::LN_2).sqrt() / n
                } else {
                    match q {
                        Some(q) if q > 0.0 => 2.0 * q / (12.0 * n).sqrt(),
                        _ => f64::NAN,
                    }
                }
            })
            .collect();
        let noise_asd = excited
            .iter()
            .map(|&k| {
                if blocks < super::frf::MIN_BLOCKS_FOR_SPREAD {
                    return f64::NAN;
                }
                let s2 = b
                    .spectra
                    .iter()
                    .map(|sp| (sp[k] - mean[k]).norm_sqr())
                    .sum::<f64>()
                    / (p - 1.0);
                (2.0 * ts * s2 / n).sqrt()
            })
            .collect();
        Ok(SignalLines {
            amp,
            floor,
            noise_asd,
        })
    };
    Ok(Some(EncoderLines {
        y_m: one(&rec.y_m, step.map(|s| s[0]))?,
        y_t: one(&rec.y_t, step.map(|s| s[1]))?,
    }))
}
