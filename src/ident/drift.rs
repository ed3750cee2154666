//! Drift and slow transients out of a periodic record before its FRF.
//!
//! An open-loop stage is held by nothing: a force offset, friction and the
//! start of the excitation make it wander tens of mm over a record. In
//! each period that wander is a slow, non-periodic motion; a rectangular
//! window over one period turns it into leakage on every line (a ramp of
//! velocity falls off only as `1/k`), which the period-to-period spread
//! then counts as noise and which biases the lowest lines.
//!
//! The field's answer for periodic data is to model the non-periodic part
//! and take it out before averaging (Pintelon & Schoukens, *System
//! Identification*, 2nd ed., §7.2; the local polynomial method, Pintelon
//! et al., MSSP 24, 2010, models it as a smooth function of frequency).
//! Here the same idea in the time domain: each signal over the periods
//! used is the sum of a periodic part (any signal of the period, no DC)
//! and a smooth trend, a polynomial of degree [`degree`] over the whole
//! span; the two are fitted jointly by least squares (backfitting: the
//! periodic part is the period-average of the signal less the trend, the
//! trend the polynomial fit of the signal less the periodic part), and the
//! trend is subtracted. A polynomial of degree `D` has at most `D` zeros
//! on the span, the slowest excited line (one cycle per period) `2 B` over
//! `B` periods, so with `D < B` the two parts hardly overlap and the
//! periodic part, which carries the FRF, is left as it was; what neither
//! explains (noise, a non-periodic disturbance) stays where it was, and is
//! noise.

use super::frf::Record;

/// The highest trend degree: with twenty periods, a trend with ten
/// wiggles over the record (a drift that reverses a few times, a
/// transient decaying over a few periods) is taken out; more would start
/// to follow the noise.
pub const MAX_DEGREE: usize = 10;

/// The trend's degree for `blocks` periods: `blocks - 1` (fewer zeros
/// than the slowest excited line has, see the module doc), at least 1 (a
/// straight line: offset and constant drift), at most [`MAX_DEGREE`].
pub fn degree(blocks: usize) -> usize {
    blocks.saturating_sub(1).clamp(1, MAX_DEGREE)
}

/// Backfitting sweeps: the error shrinks by the squared cosine of the
/// angle between the two subspaces each sweep, small for `D < B`.
const SWEEPS: usize = 12;

/// Legendre polynomials `P_0 .. P_deg` at `x` in [-1, 1] (the three-term
/// recurrence, stable on the whole interval).
fn legendre(x: f64, deg: usize, out: &mut [f64]) {
    out[0] = 1.0;
    if deg >= 1 {
        out[1] = x;
    }
    for n in 1..deg {
        let nf = n as f64;
        out[n + 1] = ((2.0 * nf + 1.0) * x * out[n] - nf * out[n - 1]) / (nf + 1.0);
    }
}

/// The smooth trend of `s[start..end]` beside its periodic part of
/// `period` samples (module doc), evaluated on `start..end`.
pub fn trend(s: &[f64], start: usize, end: usize, period: usize, deg: usize) -> Vec<f64> {
    let n = end - start;
    let x = |t: usize| 2.0 * (t as f64 + 0.5) / n as f64 - 1.0;
    // The basis on the span and its Gram matrix (the discrete Legendre
    // polynomials are nearly, not exactly, orthogonal on a grid).
    let mut basis = vec![0.0; n * (deg + 1)];
    for t in 0..n {
        legendre(x(t), deg, &mut basis[t * (deg + 1)..(t + 1) * (deg + 1)]);
    }
    let b = |t: usize| &basis[t * (deg + 1)..(t + 1) * (deg + 1)];
    let mut gram = nalgebra::DMatrix::<f64>::zeros(deg + 1, deg + 1);
    for t in 0..n {
        let r = b(t);
        for i in 0..=deg {
            for j in 0..=deg {
                gram[(i, j)] += r[i] * r[j];
            }
        }
    }
    let Some(chol) = gram.cholesky() else {
        return vec![0.0; n];
    };
    let mut tr = vec![0.0; n];
    let mut per = vec![0.0; period];
    for _ in 0..SWEEPS {
        // Periodic part: the phase average of the signal less the trend,
        // less its mean (the DC belongs to the trend).
        let mut sum = vec![0.0; period];
        let mut cnt = vec![0usize; period];
        for t in 0..n {
            let ph = (start + t) % period;
            sum[ph] += s[start + t] - tr[t];
            cnt[ph] += 1;
        }
        for ph in 0..period {
            per[ph] = sum[ph] / cnt[ph].max(1) as f64;
        }
        let m = per.iter().sum::<f64>() / period as f64;
        per.iter_mut().for_each(|v| *v -= m);
        // Trend: least squares of the signal less the periodic part.
        let mut rhs = nalgebra::DVector::<f64>::zeros(deg + 1);
        for t in 0..n {
            let y = s[start + t] - per[(start + t) % period];
            for (i, v) in b(t).iter().enumerate() {
                rhs[i] += v * y;
            }
        }
        let a = chol.solve(&rhs);
        for (t, v) in tr.iter_mut().enumerate() {
            *v = b(t).iter().zip(a.iter()).map(|(p, c)| p * c).sum();
        }
    }
    tr
}

/// The record with each signal's trend over the periods used taken out:
/// from the sample before the second period (the backward difference of
/// the first used sample needs it) to the end of the last whole period;
/// the samples before carry the trend's first value, those after its last
/// (neither is averaged). `x`, the excitation, is periodic by
/// construction and is left alone.
pub fn remove(rec: &Record, period: usize, blocks: usize) -> Record {
    let start = period - 1;
    let end = ((blocks + 1) * period).min(rec.len());
    if blocks < 2 || end <= start + 2 * period {
        return rec.clone();
    }
    let deg = degree(blocks);
    let clean = |s: &[f64]| -> Vec<f64> {
        let tr = trend(s, start, end, period, deg);
        s.iter()
            .enumerate()
            .map(|(k, v)| {
                let i = k.clamp(start, end - 1) - start;
                v - tr[i]
            })
            .collect()
    };
    Record {
        ts: rec.ts,
        tau: clean(&rec.tau),
        y_m: clean(&rec.y_m),
        y_t: clean(&rec.y_t),
        x: rec.x.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A periodic signal plus a polynomial drift: the trend found is the
    /// drift (less the periodic part's nil DC), to rounding, and the
    /// periodic part is untouched. Independent route: the construction.
    #[test]
    fn periodic_plus_cubic_drift_is_split() {
        let (p, b) = (200usize, 8usize);
        let n = (b + 1) * p;
        let per = |t: usize| {
            let w = 2.0 * std::f64::consts::PI * (t % p) as f64 / p as f64;
            (w).sin() + 0.3 * (5.0 * w + 1.0).cos()
        };
        let drift = |t: usize| {
            let u = t as f64 / n as f64;
            40.0 * u * u - 10.0 * u * u * u + 3.0
        };
        let s: Vec<f64> = (0..n).map(|t| per(t) + drift(t)).collect();
        let tr = trend(&s, p - 1, n, p, degree(b));
        for t in p - 1..n {
            // The drift, a cubic, is in the basis; rounding of 1e5 sums.
            assert!(
                (tr[t - (p - 1)] - drift(t)).abs() < 1e-8,
                "t {t}: trend {} drift {}",
                tr[t - (p - 1)],
                drift(t)
            );
        }
    }
}
