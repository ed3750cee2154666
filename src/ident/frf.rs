//! Non-parametric frequency responses from an identification record.
//!
//! milc models two blocks (SPEC physics, paper Fig. 7):
//!
//! - `P_x`: force command `tau` -> the motor velocity the drive measures,
//!   the backward difference `v[k] = (y_m[k] - y_m[k-1]) / Ts`;
//! - `P_z`: sampled motor position `y_m` -> sampled table position `y_t`.
//!
//! Both are estimated as ratios of cross spectra with a *reference* signal
//! `r`: `P = S_{r,out} / S_{r,in}`. With the excitation `x` as the reference
//! (the instrument) the estimate is consistent in closed loop, because `x`
//! is uncorrelated with the noise and disturbances that the feedback of
//! eqs. (40)-(41) feeds back into `tau`. With `r = in` it is the direct H1
//! estimate `S_{u,y} / S_{u,u}`, which in closed loop is biased towards
//! `-1/C` wherever the disturbance rivals the excitation.
//!
//! `P_z` is formed from the differenced positions (`v_t / v_m`): for a
//! periodic signal the difference multiplies every line of both by the same
//! `(1 - e^{-j w Ts}) / Ts`, so the ratio is `Y_t / Y_m` exactly, while an
//! encoder's offset and linear drift fall into the DC line, which is never
//! used.
//!
//! Averaging: for a periodic excitation, whole periods (rectangular window,
//! no leakage), the first period dropped (start-up transient); otherwise
//! Welch segments (Hann window, 50 % overlap). Only the excited lines are
//! kept; each carries its coherence and a relative standard deviation
//! estimate `sqrt((1 - g^2) / (2 B g^2))` (Bendat & Piersol, `B` blocks),
//! which the parametric fit uses as weight.

use std::path::Path;
use std::sync::Arc;

use nalgebra::Complex;
use realfft::{RealFftPlanner, RealToComplex};

use crate::error::{Error, Result};
use crate::io::table::read_csv;

/// The fewest samples an identification record may hold.
const MIN_RECORD: usize = 64;

/// An identification record (SPEC "Files"): `t, tau, y_m, y_t`, optional `x`.
#[derive(Debug, Clone)]
pub struct Record {
    /// Sample period, s (from the record's `t`).
    pub ts: f64,
    /// Force (torque, current) command: the plant input.
    pub tau: Vec<f64>,
    /// Motor-side position.
    pub y_m: Vec<f64>,
    /// Table-side position.
    pub y_t: Vec<f64>,
    /// The excitation signal, when recorded (the instrument in closed loop).
    pub x: Option<Vec<f64>>,
}

impl Record {
    /// Read a record; the sample period comes from its `t` column.
    pub fn load(path: &Path) -> Result<Self> {
        let mut t = read_csv(path, &["t", "tau", "y_m", "y_t"], &["x"])?;
        let ts = t.check_time(None)?;
        let n = t.len();
        if n < MIN_RECORD {
            return Err(Error::input(
                path,
                t.line_of_row(0),
                0,
                format!("an identification record needs at least {MIN_RECORD} samples, found {n}"),
            ));
        }
        let rec = Record {
            ts,
            tau: t.take("tau").unwrap_or_default(),
            y_m: t.take("y_m").unwrap_or_default(),
            y_t: t.take("y_t").unwrap_or_default(),
            x: t.take("x"),
        };
        // A constant column carries no response: bad input, named (issue
        // 23: an all-zero y_t ended as a "numerical failure", exit 1).
        for (name, v) in [("tau", &rec.tau), ("y_m", &rec.y_m), ("y_t", &rec.y_t)] {
            if v.iter().all(|x| *x == v[0]) {
                return Err(Error::input(
                    path,
                    t.line_of_row(0),
                    0,
                    format!(
                        "({name}): every sample is {}: the column recorded nothing (an encoder not connected, a wrong column mapped); record it",
                        v[0]
                    ),
                ));
            }
        }
        Ok(rec)
    }

    /// Read a record that is a drive's trace export, through `[trace]`,
    /// decimated to the controller period `ts` and used whole (no
    /// feedforward was played, so there is none to cut it by). `tau` must
    /// be mapped; `x` is taken when it is.
    pub fn load_trace(path: &Path, m: &crate::io::trace::TraceMapping, ts: f64) -> Result<Self> {
        let mut w = crate::io::trace::read_whole(
            path,
            m,
            ts,
            &["tau", "y_m", "y_t"],
            &["x"],
            "an identification record",
        )?;
        let n = w.sample_lines.len();
        if n < MIN_RECORD {
            return Err(Error::input(
                path,
                w.sample_lines[0],
                0,
                format!("an identification record needs at least {MIN_RECORD} samples at the controller's rate, found {n} (every {} trace sample kept)", w.decimation),
            ));
        }
        Ok(Record {
            ts,
            tau: w.take("tau").expect("required"),
            y_m: w.take("y_m").expect("required"),
            y_t: w.take("y_t").expect("required"),
            x: w.take("x"),
        })
    }

    pub fn len(&self) -> usize {
        self.tau.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tau.is_empty()
    }
}

/// A measured frequency response on the excited lines.
#[derive(Debug, Clone)]
pub struct Frf {
    /// Line frequencies, Hz.
    pub freq_hz: Vec<f64>,
    /// The estimate at each line.
    pub value: Vec<Complex<f64>>,
    /// Coherence `g^2` in [0, 1] (product of the reference's coherence with
    /// the input and with the output; 1 for a noise-free record). NaN (not
    /// estimated) with fewer than [`MIN_BLOCKS_FOR_SPREAD`] blocks.
    pub coherence: Vec<f64>,
    /// Estimated relative standard deviation of `value` (NaN like
    /// `coherence`) from the coherence, `sqrt((1 - g^2) / (2 B g^2))`: the
    /// fit's weight.
    pub std_rel: Vec<f64>,
    /// Complex standard deviation of `value` as an estimate of the true
    /// response, `sqrt(E |value - P|^2)`, absolute units, from the sample
    /// covariance of the per-block residuals with `B - 1` complex degrees
    /// of freedom (see `complex_std` in this module); NaN like `coherence`.
    pub se: Vec<f64>,
}

impl Frf {
    pub fn len(&self) -> usize {
        self.freq_hz.len()
    }

    pub fn is_empty(&self) -> bool {
        self.freq_hz.is_empty()
    }

    /// The lines where `keep(k)` holds.
    pub fn select(&self, keep: impl Fn(usize) -> bool) -> Frf {
        let idx: Vec<usize> = (0..self.len()).filter(|&k| keep(k)).collect();
        Frf {
            freq_hz: idx.iter().map(|&k| self.freq_hz[k]).collect(),
            value: idx.iter().map(|&k| self.value[k]).collect(),
            coherence: idx.iter().map(|&k| self.coherence[k]).collect(),
            std_rel: idx.iter().map(|&k| self.std_rel[k]).collect(),
            se: idx.iter().map(|&k| self.se[k]).collect(),
        }
    }

    /// Angular frequencies, rad/s.
    pub fn omega_rad_s(&self) -> Vec<f64> {
        self.freq_hz
            .iter()
            .map(|f| 2.0 * std::f64::consts::PI * f)
            .collect()
    }
}

/// How the spectra were averaged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Averaging {
    /// Whole periods of `period` samples; `blocks` periods used (the first dropped).
    Periodic { period: usize, blocks: usize },
    /// Welch: Hann segments of `segment` samples, 50 % overlap.
    Welch { segment: usize, blocks: usize },
}

/// Which signal the cross spectra are taken with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reference {
    /// The recorded excitation `x` (instrument: consistent in closed loop).
    Excitation,
    /// The block's own input (direct H1: biased in closed loop).
    Input,
}

/// Options of the estimator.
#[derive(Debug, Clone, Default)]
pub struct FrfOptions {
    /// Period of the excitation in samples; `None`: detect it from `x` (or `tau`).
    pub period: Option<usize>,
    /// Force the direct estimate (`tau` as reference) even when `x` is present.
    pub direct: bool,
    /// Force Welch averaging (no period) with this segment length, samples.
    pub welch_segment: Option<usize>,
}

/// An excitation period given in seconds (`--period-s`, the unit
/// `simulate --period-s` writes it in) as the whole number of samples the
/// periodic averaging needs at the record's sample period `ts`. A period
/// that is not a whole number of samples (to 1e-6 of a sample, far below
/// the rounding of a typed decimal of a period of up to 1e5 samples) is
/// refused: the averaging would cut through the period and leak.
pub fn period_samples(period_s: f64, ts: f64) -> crate::error::Result<usize> {
    let n = period_s / ts;
    if !(n.is_finite() && n.round() >= 2.0 && (n - n.round()).abs() <= 1e-6 * n.max(1.0)) {
        return Err(crate::error::Error::Usage(format!(
            "--period-s {period_s}: {n:.4} samples at the record's {} Hz; the period must be a whole number of at least 2 samples",
            1.0 / ts
        )));
    }
    Ok(n.round() as usize)
}

/// `P_x` and `P_z` with how they were obtained.
#[derive(Debug, Clone)]
pub struct FrfSet {
    pub ts: f64,
    pub px: Frf,
    pub pz: Frf,
    pub averaging: Averaging,
    pub reference: Reference,
}

/// Remove the least-squares straight line (offset and drift) from a signal.
pub fn detrend(v: &[f64]) -> Vec<f64> {
    let n = v.len() as f64;
    if v.len() < 2 {
        return v.to_vec();
    }
    let tm = (n - 1.0) / 2.0;
    let ym = v.iter().sum::<f64>() / n;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (k, &y) in v.iter().enumerate() {
        let d = k as f64 - tm;
        sxy += d * (y - ym);
        sxx += d * d;
    }
    let slope = sxy / sxx;
    v.iter()
        .enumerate()
        .map(|(k, &y)| y - ym - slope * (k as f64 - tm))
        .collect()
}

pub use crate::lti::backward_difference;

/// The period of a periodic signal in samples, from its normalised
/// autocorrelation: the shortest lag (at least 8, at most a third of the
/// record, so that two periods remain after dropping the first) whose
/// correlation is a local maximum within 0.02 of the best one, provided the
/// best exceeds 0.8 and the correlation dipped below `rho(L) - 0.3` at a
/// shorter lag (a smooth, strongly coloured random signal has a high but
/// steadily falling correlation: no dip, no period). `None`: not periodic.
pub fn detect_period(signal: &[f64]) -> Option<usize> {
    let s = detrend(signal);
    let n = s.len();
    if n < 24 {
        return None;
    }
    let m = (2 * n).next_power_of_two();
    let mut planner = RealFftPlanner::<f64>::new();
    let fwd = planner.plan_fft_forward(m);
    let inv = planner.plan_fft_inverse(m);
    let mut buf = vec![0.0; m];
    buf[..n].copy_from_slice(&s);
    let mut spec = fwd.make_output_vec();
    fwd.process(&mut buf, &mut spec).ok()?;
    for c in spec.iter_mut() {
        *c = Complex::new(c.norm_sqr(), 0.0);
    }
    let mut ac = inv.make_output_vec();
    inv.process(&mut spec, &mut ac).ok()?;
    let r0 = ac[0];
    if r0.is_nan() || r0 <= 0.0 {
        return None;
    }
    let max_lag = n / 3;
    // Unbiased normalisation: the overlap at lag L is n - L samples.
    let rho: Vec<f64> = (0..=max_lag + 1)
        .map(|l| ac[l] / r0 * n as f64 / (n - l) as f64)
        .collect();
    let lo = 8;
    if max_lag <= lo {
        return None;
    }
    let best = rho[lo..=max_lag].iter().cloned().fold(f64::MIN, f64::max);
    if best < 0.8 {
        return None;
    }
    let mut dip = f64::INFINITY;
    for l in 1..=max_lag {
        dip = dip.min(rho[l]);
        if l >= lo
            && rho[l] >= best - 0.02
            && rho[l] >= rho[l - 1]
            && rho[l] >= rho[l + 1]
            && dip < rho[l] - 0.3
        {
            return Some(l);
        }
    }
    None
}

/// Fewer usable periods (or segments) than this: no coherence and no
/// standard deviation is claimed. With `B` blocks the spread estimate has
/// `2 (B - 1)` degrees of freedom; one block has none (its "coherence" is
/// 1 on every line whatever the noise), two give a variance uncertain by a
/// factor of ten either way.
pub const MIN_BLOCKS_FOR_SPREAD: usize = 3;

/// The spectra of one signal over all blocks, at lines `0..=len/2`.
pub(crate) struct Blocks {
    pub(crate) spectra: Vec<Vec<Complex<f64>>>,
}

pub(crate) fn block_spectra(
    sig: &[f64],
    starts: &[usize],
    len: usize,
    window: &[f64],
    fft: &Arc<dyn RealToComplex<f64>>,
) -> Result<Blocks> {
    let mut spectra = Vec::with_capacity(starts.len());
    let mut buf = vec![0.0; len];
    for &s in starts {
        let seg = &sig[s..s + len];
        let mean = seg.iter().sum::<f64>() / len as f64;
        for (i, b) in buf.iter_mut().enumerate() {
            *b = (seg[i] - mean) * window[i];
        }
        let mut out = fft.make_output_vec();
        fft.process(&mut buf, &mut out)
            .map_err(|e| Error::Numeric(format!("FFT failed: {e}")))?;
        spectra.push(out);
    }
    Ok(Blocks { spectra })
}

/// The complex standard deviation of `P = S_{r,out} / S_{r,in}` at line
/// `k` from the blocks' spectra (`r_p`, `i_p`, `o_p`): to first order
/// `P - P_true = sum_p conj(r_p) e_p / sum_p conj(r_p) i_p` with the
/// block residuals `e_p = o_p - P i_p`, whose variance is estimated by the
/// sample variance `s_e^2 = sum_p |e_p|^2 / (B - 1)` (the residuals obey
/// one complex constraint, `sum_p conj(r_p) e_p = 0`: `B - 1` complex
/// degrees of freedom). So `var P = s_e^2 sum_p |r_p|^2 / |sum_p conj(r_p)
/// i_p|^2`. For a periodic excitation as reference (the same `r` every
/// period) that is `s_e^2 / (B |mean i|^2)`: the sample variance of the
/// per-period estimates `o_p / i_p` about their mean, over `B` (Pintelon &
/// Schoukens, 2nd ed., §2.5), and `B |P - P_true|^2 / s^2` is then
/// F(2, 2 (B - 1)) distributed for circular Gaussian noise.
pub(crate) fn complex_std(r: &Blocks, i: &Blocks, o: &Blocks, k: usize, p: Complex<f64>) -> f64 {
    let nb = r.spectra.len();
    if nb < 2 {
        return f64::NAN;
    }
    let (mut see, mut srr, mut sri) = (0.0, 0.0, Complex::new(0.0, 0.0));
    for b in 0..nb {
        let (rb, ib, ob) = (r.spectra[b][k], i.spectra[b][k], o.spectra[b][k]);
        see += (ob - p * ib).norm_sqr();
        srr += rb.norm_sqr();
        sri += rb.conj() * ib;
    }
    let den = sri.norm_sqr();
    if den > 0.0 {
        (see / (nb as f64 - 1.0) * srr / den).sqrt()
    } else {
        f64::INFINITY
    }
}

/// `P = S_{r,out} / S_{r,in}` per line, with coherence, relative std (from
/// the coherence) and complex std (`complex_std`).
fn ratio_estimate(
    r: &Blocks,
    i: &Blocks,
    o: &Blocks,
    lines: &[usize],
    same_ref_input: bool,
) -> (Vec<Complex<f64>>, Vec<f64>, Vec<f64>, Vec<f64>) {
    let nb = r.spectra.len() as f64;
    let mut val = Vec::with_capacity(lines.len());
    let mut coh = Vec::with_capacity(lines.len());
    let mut sd = Vec::with_capacity(lines.len());
    let mut se = Vec::with_capacity(lines.len());
    for &k in lines {
        let (mut sri, mut sro) = (Complex::new(0.0, 0.0), Complex::new(0.0, 0.0));
        let (mut srr, mut sii, mut soo) = (0.0, 0.0, 0.0);
        for b in 0..r.spectra.len() {
            let (rb, ib, ob) = (r.spectra[b][k], i.spectra[b][k], o.spectra[b][k]);
            sri += rb.conj() * ib;
            sro += rb.conj() * ob;
            srr += rb.norm_sqr();
            sii += ib.norm_sqr();
            soo += ob.norm_sqr();
        }
        val.push(sro / sri);
        let g_ro = if srr * soo > 0.0 {
            sro.norm_sqr() / (srr * soo)
        } else {
            0.0
        };
        let g_ri = if same_ref_input {
            1.0
        } else if srr * sii > 0.0 {
            sri.norm_sqr() / (srr * sii)
        } else {
            0.0
        };
        let g = (g_ro * g_ri).clamp(0.0, 1.0);
        if (nb as usize) < MIN_BLOCKS_FOR_SPREAD {
            coh.push(f64::NAN);
            sd.push(f64::NAN);
            se.push(f64::NAN);
            continue;
        }
        se.push(complex_std(r, i, o, k, sro / sri));
        coh.push(g);
        let s = if nb > 1.0 && g > 0.0 {
            ((1.0 - g).max(0.0) / (2.0 * nb * g)).sqrt()
        } else if g > 0.0 {
            0.0
        } else {
            f64::INFINITY
        };
        sd.push(s);
    }
    (val, coh, sd, se)
}

/// The period the averaging uses, samples: `opts.period` (checked against
/// the record), else detected from `x` (or `tau`); `None` for Welch.
pub fn resolve_period(rec: &Record, opts: &FrfOptions) -> Result<Option<usize>> {
    let n = rec.len();
    if opts.welch_segment.is_some() {
        return Ok(None);
    }
    Ok(match opts.period {
        Some(p) => {
            if p < 8 || 2 * p > n {
                return Err(Error::Usage(format!(
                    "--period {p}: need 8 <= period and at least two whole periods in the {n} samples"
                )));
            }
            Some(p)
        }
        None => detect_period(rec.x.as_deref().unwrap_or(&rec.tau)),
    })
}

/// Estimate `P_x` and `P_z` from a record (see the module doc).
pub fn estimate(rec: &Record, opts: &FrfOptions) -> Result<FrfSet> {
    let n = rec.len();
    let ts = rec.ts;
    let all = [&rec.tau, &rec.y_m, &rec.y_t];
    if all.iter().any(|s| s.len() != n) || rec.x.as_ref().is_some_and(|x| x.len() != n) {
        return Err(Error::Usage("record columns differ in length".into()));
    }
    if all.iter().any(|s| s.iter().any(|v| !v.is_finite()))
        || rec.x.iter().flatten().any(|v| !v.is_finite())
    {
        return Err(Error::Numeric("record holds non-finite values".into()));
    }
    let v_m = backward_difference(&detrend(&rec.y_m), ts);
    let v_t = backward_difference(&detrend(&rec.y_t), ts);
    let (reference, r_sig): (Reference, &[f64]) = match (&rec.x, opts.direct) {
        (Some(x), false) => (Reference::Excitation, x),
        _ => (Reference::Input, &rec.tau),
    };
    let period = resolve_period(rec, opts)?;
    let mut planner = RealFftPlanner::<f64>::new();
    let (len, starts, window, averaging) = match period {
        Some(p) => {
            // Drop the first period (transient); whole periods only.
            let blocks = n / p - 1;
            let starts: Vec<usize> = (1..=blocks).map(|b| b * p).collect();
            (
                p,
                starts,
                vec![1.0; p],
                Averaging::Periodic { period: p, blocks },
            )
        }
        None => {
            // Sample 0 has no backward difference: segments start at 1.
            let avail = n - 1;
            let seg = opts
                .welch_segment
                .unwrap_or_else(|| prev_pow2(avail / 8).clamp(64, 8192));
            if seg < 16 || seg > avail {
                return Err(Error::Usage(format!(
                    "Welch segment of {seg} samples does not fit the record ({avail} usable samples)"
                )));
            }
            let hop = seg / 2;
            let starts: Vec<usize> = (0..)
                .map(|b| 1 + b * hop)
                .take_while(|s| s + seg <= n)
                .collect();
            let w: Vec<f64> = (0..seg)
                .map(|i| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / seg as f64).cos())
                .collect();
            let blocks = starts.len();
            (
                seg,
                starts,
                w,
                Averaging::Welch {
                    segment: seg,
                    blocks,
                },
            )
        }
    };
    let fft = planner.plan_fft_forward(len);
    let bs = |s: &[f64]| block_spectra(s, &starts, len, &window, &fft);
    let r_b = bs(r_sig)?;
    let u_b = bs(&rec.tau)?;
    let vm_b = bs(&v_m)?;
    let vt_b = bs(&v_t)?;
    // Excited lines: the reference's averaged power above 1e-4 of its
    // largest (amplitude above 1 %), DC excluded; for Welch also the two
    // lowest lines, where the Hann window smears the DC offset.
    let nl = len / 2 + 1;
    let kmin = if matches!(averaging, Averaging::Welch { .. }) {
        3
    } else {
        1
    };
    let power: Vec<f64> = match averaging {
        Averaging::Periodic { .. } => (0..nl)
            .map(|k| {
                let s: Complex<f64> = r_b.spectra.iter().map(|sp| sp[k]).sum();
                s.norm_sqr()
            })
            .collect(),
        Averaging::Welch { .. } => (0..nl)
            .map(|k| r_b.spectra.iter().map(|sp| sp[k].norm_sqr()).sum())
            .collect(),
    };
    // Lines at or next to Nyquist are left out: the real FFT's last line is real-valued.
    let top = if len % 2 == 0 { nl - 1 } else { nl };
    let pmax = (kmin..top).map(|k| power[k]).fold(0.0, f64::max);
    if pmax.is_nan() || pmax <= 0.0 {
        return Err(Error::Usage(
            "the excitation has no power: nothing to identify".into(),
        ));
    }
    let lines: Vec<usize> = (kmin..top).filter(|&k| power[k] > 1e-4 * pmax).collect();
    if lines.len() < 4 {
        return Err(Error::Usage(format!(
            "only {} excited lines found; need at least 4 to identify anything",
            lines.len()
        )));
    }
    let freq_hz: Vec<f64> = lines
        .iter()
        .map(|&k| k as f64 / (len as f64 * ts))
        .collect();
    let direct = reference == Reference::Input;
    let (px_v, px_c, px_s, px_e) = ratio_estimate(&r_b, &u_b, &vm_b, &lines, direct);
    let (pz_v, pz_c, pz_s, pz_e) = if direct {
        // Direct: y_m is the reference of P_z.
        ratio_estimate(&vm_b, &vm_b, &vt_b, &lines, true)
    } else {
        ratio_estimate(&r_b, &vm_b, &vt_b, &lines, false)
    };
    Ok(FrfSet {
        ts,
        px: Frf {
            freq_hz: freq_hz.clone(),
            value: px_v,
            coherence: px_c,
            std_rel: px_s,
            se: px_e,
        },
        pz: Frf {
            freq_hz,
            value: pz_v,
            coherence: pz_c,
            std_rel: pz_s,
            se: pz_e,
        },
        averaging,
        reference,
    })
}

fn prev_pow2(n: usize) -> usize {
    if n == 0 {
        return 0;
    }
    1usize << (usize::BITS - 1 - n.leading_zeros())
}
