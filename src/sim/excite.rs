//! Excitation signals for identification records (`milc simulate --excite`):
//! added to the force command in closed loop, so that `milc identify` can
//! estimate `P_x` (force -> motor velocity) and `P_z` (motor -> table) from
//! `t, tau, y_m, y_t, x`.
//!
//! All three are periodic with period `period_s` (an integer number of
//! samples), so that FRFs can be estimated by period averaging without
//! leakage, and scaled to a peak of `amplitude`:
//!
//! - [`multisine`]: every DFT bin of the period between `f_min_hz` and
//!   `f_max_hz`, equal amplitudes, Schroeder phases (low crest factor);
//! - [`prbs`]: a maximum-length binary sequence (Galois LFSR), one bit held
//!   for `round(fs / (2 f_max_hz))` samples so its power sits below `f_max_hz`;
//! - [`chirp`]: a logarithmic sweep `f_min_hz -> f_max_hz` over each period;
//! - [`odd_odd_multisine`]: random phases on the lines `k = 1 (mod 4)` only
//!   (Pintelon & Schoukens §4.2.4): the odd lines `k = 3 (mod 4)` and the
//!   even lines left out show odd and even nonlinear distortion.

use crate::error::{Error, Result};

/// Memory a recorded sample of an identification run takes while
/// `simulate` runs, bytes: the excitation and the recorded `tau`, `y_m`,
/// `y_t`, the time column (f64 each) and the CSV text of its row (five
/// numbers of up to 24 characters and their separators).
pub const RECORD_BYTES_PER_SAMPLE: f64 = 5.0 * 8.0 + 5.0 * 25.0;
/// The longest record, samples: 7 hours at 4 kHz, beyond any
/// identification experiment. `simulate` records about 1e5 samples/s on
/// one core (1e6 samples: 10 s, 167 MB), so this is a quarter of an hour
/// and some 16 GB while it runs; the memory bound usually binds first.
/// (4e8 let a random fuzz case run for minutes.)
pub const MAX_RECORD_SAMPLES: f64 = 1.0e8;
/// Most cosine terms one multisine period may take (lines x samples, one
/// `cos` each, ~1e8 per second): a minute and a half.
pub const MAX_MULTISINE_TERMS: f64 = 1.0e10;

/// Which excitation, with its band.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExcitationSpec {
    pub kind: ExcitationKind,
    /// Peak value, cmd (force-command units).
    pub amplitude: f64,
    pub f_min_hz: f64,
    pub f_max_hz: f64,
    /// Length of one period, s (rounded to whole samples).
    pub period_s: f64,
    /// Number of periods.
    pub periods: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExcitationKind {
    Multisine,
    Prbs,
    Chirp,
    OddOdd,
}

impl ExcitationSpec {
    /// Samples per period at `fs`.
    pub fn period_samples(&self, fs: f64) -> usize {
        (self.period_s * fs).round() as usize
    }

    /// Refuse, before anything is allocated, a record that would not fit
    /// in the memory this process may take, or a multisine whose period
    /// would take minutes to compute (issue 23: `--period-s 1e300`
    /// panicked with "capacity overflow", `--periods 100000000` aborted in
    /// the allocator, a long odd-odd period grew without bound).
    pub fn check_size(&self, fs: f64) -> Result<()> {
        if !(self.period_s.is_finite() && self.period_s > 0.0) {
            return Err(Error::Usage(format!(
                "--period-s {:?}: the excitation period must be a positive number of seconds",
                self.period_s
            )));
        }
        let np = (self.period_s * fs).round();
        let total = np * self.periods as f64;
        let bytes = total * RECORD_BYTES_PER_SAMPLE;
        let avail = crate::law::budget::available_memory();
        let share = crate::law::budget::MEMORY_SHARE;
        if !(bytes <= share * avail) || !(total <= MAX_RECORD_SAMPLES) {
            let gib = |b: f64| b / (1u64 << 30) as f64;
            return Err(Error::Usage(format!(
                "--period-s {:?} x --periods {} at {fs} Hz is {total:.3e} samples: the record would need about {:.3e} GiB, and this process has {:.1} GiB available (at most {MAX_RECORD_SAMPLES:.0e} samples); shorten --period-s or lower --periods",
                self.period_s,
                self.periods,
                gib(bytes),
                gib(avail)
            )));
        }
        let lines =
            ((self.f_max_hz.min(fs / 2.0) - self.f_min_hz.max(0.0)) * self.period_s).max(1.0);
        let terms = lines * np;
        if matches!(
            self.kind,
            ExcitationKind::Multisine | ExcitationKind::OddOdd
        ) && terms > MAX_MULTISINE_TERMS
        {
            return Err(Error::Usage(format!(
                "--period-s {:?}: a multisine of about {lines:.0} lines over {np:.0} samples per period is {terms:.1e} cosine terms (about {}); shorten --period-s or narrow --f-min..--f-max",
                self.period_s,
                crate::law::budget::human_seconds(terms / 1e8)
            )));
        }
        Ok(())
    }

    /// The whole signal at sample rate `fs`: `periods` repetitions of one period.
    pub fn generate(&self, fs: f64) -> Result<Vec<f64>> {
        self.check_size(fs)?;
        let np = self.period_samples(fs);
        if np < 4 {
            return Err(Error::Usage(format!(
                "excitation period {:?} s is shorter than 4 samples at {fs} Hz",
                self.period_s
            )));
        }
        if !(self.amplitude.is_finite() && self.amplitude > 0.0) {
            return Err(Error::Usage(format!(
                "excitation amplitude must be > 0, found {:?}",
                self.amplitude
            )));
        }
        if !(self.f_min_hz >= 0.0 && self.f_max_hz > self.f_min_hz && self.f_max_hz <= fs / 2.0) {
            return Err(Error::Usage(format!(
                "excitation band {:?}..{:?} Hz must satisfy 0 <= f_min < f_max <= fs/2 = {} Hz",
                self.f_min_hz,
                self.f_max_hz,
                fs / 2.0
            )));
        }
        if self.periods == 0 {
            return Err(Error::Usage("excitation needs at least one period".into()));
        }
        if self.kind == ExcitationKind::Prbs {
            // A bit held for half the period or more is a step, not a
            // broadband signal (and `--f-max 1e-300` once held one bit for
            // usize::MAX samples: the run never ended).
            let hold = fs / (2.0 * self.f_max_hz);
            if !(2.0 * hold.round().max(1.0) <= np as f64) {
                return Err(Error::Usage(format!(
                    "--f-max {:?} Hz: a PRBS bit would be held {hold:.3e} samples, at least half the period of {np} samples: \
                     the signal would be a step, not a broadband excitation; raise --f-max to at least {:.3e} Hz or lengthen --period-s",
                    self.f_max_hz,
                    fs / np as f64
                )));
            }
        }
        let one = match self.kind {
            ExcitationKind::Multisine => multisine(np, fs, self.f_min_hz, self.f_max_hz)?,
            ExcitationKind::Prbs => prbs(np, fs, self.f_max_hz),
            ExcitationKind::OddOdd => odd_odd_multisine(np, fs, self.f_min_hz, self.f_max_hz)?,
            ExcitationKind::Chirp => chirp(
                np,
                fs,
                self.f_min_hz.max(1.0 / self.period_s),
                self.f_max_hz,
            ),
        };
        let peak = one.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let scale = self.amplitude / peak.max(f64::MIN_POSITIVE);
        let mut out = Vec::with_capacity(np * self.periods);
        for _ in 0..self.periods {
            out.extend(one.iter().map(|v| v * scale));
        }
        Ok(out)
    }
}

/// One period (`n` samples at `fs`) of a Schroeder-phase multisine over the
/// DFT bins `k fs / n` in `[f_min, f_max]`, unit amplitude per line (not normalised).
pub fn multisine(n: usize, fs: f64, f_min_hz: f64, f_max_hz: f64) -> Result<Vec<f64>> {
    let df = fs / n as f64;
    let k0 = ((f_min_hz / df).ceil() as usize).max(1);
    let k1 = ((f_max_hz / df).floor() as usize).min((n - 1) / 2);
    if k1 < k0 {
        return Err(Error::Usage(format!(
            "no frequency line of a {} s period ({df} Hz spacing) lies in {f_min_hz}..{f_max_hz} Hz",
            n as f64 / fs
        )));
    }
    let lines: Vec<usize> = (k0..=k1).collect();
    let nl = lines.len() as f64;
    let mut x = vec![0.0; n];
    for (i, &k) in lines.iter().enumerate() {
        // Schroeder: phi_i = -pi i (i+1) / n_lines.
        let phi = -std::f64::consts::PI * (i as f64) * (i as f64 + 1.0) / nl;
        let w = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
        for (t, v) in x.iter_mut().enumerate() {
            *v += (w * t as f64 + phi).cos();
        }
    }
    Ok(x)
}

/// One period (`n` samples at `fs`) of a random-phase odd-odd multisine:
/// unit amplitude on the DFT bins `k = 1 (mod 4)` in `[f_min, f_max]`,
/// phases uniform in `[0, 2 pi)` from a fixed seed (the same signal on
/// every call).
pub fn odd_odd_multisine(n: usize, fs: f64, f_min_hz: f64, f_max_hz: f64) -> Result<Vec<f64>> {
    let df = fs / n as f64;
    let k0 = ((f_min_hz / df).ceil() as usize).max(1);
    let k1 = ((f_max_hz / df).floor() as usize).min((n - 1) / 2);
    let lines: Vec<usize> = (k0..=k1).filter(|k| k % 4 == 1).collect();
    if lines.len() < 2 {
        return Err(Error::Usage(format!(
            "fewer than 2 odd-odd lines (k = 1 mod 4, {df} Hz spacing) lie in {f_min_hz}..{f_max_hz} Hz"
        )));
    }
    let mut rng = super::rng::Gaussian::new(0x0dd0_0dd0);
    let mut x = vec![0.0; n];
    for &k in &lines {
        let phi = 2.0 * std::f64::consts::PI * rng.uniform();
        let w = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
        for (t, v) in x.iter_mut().enumerate() {
            *v += (w * t as f64 + phi).cos();
        }
    }
    Ok(x)
}

/// One period (`n` samples) of a maximum-length sequence of +-1, each bit
/// held `max(1, round(fs / (2 f_max)))` samples, repeated/truncated to `n`.
pub fn prbs(n: usize, fs: f64, f_max_hz: f64) -> Vec<f64> {
    let hold = ((fs / (2.0 * f_max_hz)).round() as usize).max(1);
    let bits_needed = n.div_ceil(hold);
    // Smallest register whose sequence (2^m - 1 bits) covers the period.
    // Taps of maximal-length Galois LFSRs, m = 3..=20.
    const TAPS: [(u32, u32); 18] = [
        (3, 0x6),
        (4, 0xC),
        (5, 0x14),
        (6, 0x30),
        (7, 0x60),
        (8, 0xB8),
        (9, 0x110),
        (10, 0x240),
        (11, 0x500),
        (12, 0xE08),
        (13, 0x1C80),
        (14, 0x3802),
        (15, 0x6000),
        (16, 0xD008),
        (17, 0x12000),
        (18, 0x20400),
        (19, 0x72000),
        (20, 0x90000),
    ];
    let &(_, taps) = TAPS
        .iter()
        .find(|(m, _)| (1usize << m) > bits_needed)
        .unwrap_or(&TAPS[TAPS.len() - 1]);
    let mut reg: u32 = 1;
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let bit = reg & 1;
        reg >>= 1;
        if bit == 1 {
            reg ^= taps;
        }
        let v = if bit == 1 { 1.0 } else { -1.0 };
        let k = hold.min(n - out.len());
        out.extend(std::iter::repeat_n(v, k));
    }
    out
}

/// One period (`n` samples at `fs`) of a logarithmic sweep from `f0` to `f1`.
pub fn chirp(n: usize, fs: f64, f0_hz: f64, f1_hz: f64) -> Vec<f64> {
    let t_end = n as f64 / fs;
    let k = (f1_hz / f0_hz).ln() / t_end;
    (0..n)
        .map(|i| {
            let t = i as f64 / fs;
            // phase = 2 pi f0 (e^{k t} - 1) / k
            (2.0 * std::f64::consts::PI * f0_hz * ((k * t).exp() - 1.0) / k).sin()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The DFT power of the multisine sits on its lines and nowhere else.
    #[test]
    fn multisine_lines_are_in_band() {
        let (n, fs) = (400, 4000.0);
        let x = multisine(n, fs, 50.0, 200.0).unwrap();
        for k in 0..n / 2 {
            let (mut re, mut im) = (0.0, 0.0);
            for (t, v) in x.iter().enumerate() {
                let w = 2.0 * std::f64::consts::PI * (k * t) as f64 / n as f64;
                re += v * w.cos();
                im -= v * w.sin();
            }
            let mag = (re * re + im * im).sqrt() / (n as f64 / 2.0);
            let f = k as f64 * fs / n as f64;
            if (50.0..=200.0).contains(&f) {
                assert!((mag - 1.0).abs() < 1e-9, "line {f} Hz: {mag}");
            } else {
                assert!(mag < 1e-9, "{f} Hz out of band: {mag}");
            }
        }
    }

    /// A maximal-length sequence of 2^m - 1 bits: one more +1 than -1, and
    /// every nonzero m-bit window (read cyclically) appears exactly once.
    #[test]
    fn prbs_is_maximal_length() {
        for m in [5u32, 7, 10] {
            let len = (1usize << m) - 1;
            let x = prbs(len, 1000.0, 500.0);
            let sum: f64 = x.iter().sum();
            assert_eq!(sum, 1.0, "m = {m}");
            let mut seen = vec![false; len + 1];
            for start in 0..len {
                let w = (0..m as usize).fold(0usize, |acc, i| {
                    (acc << 1) | usize::from(x[(start + i) % len] > 0.0)
                });
                assert!(w != 0 && !seen[w], "m = {m}: window {w} at {start}");
                seen[w] = true;
            }
        }
    }

    #[test]
    fn generate_scales_to_peak() {
        let s = ExcitationSpec {
            kind: ExcitationKind::Chirp,
            amplitude: 0.3,
            f_min_hz: 5.0,
            f_max_hz: 500.0,
            period_s: 0.5,
            periods: 3,
        };
        let x = s.generate(4000.0).unwrap();
        assert_eq!(x.len(), 6000);
        let peak = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!((peak - 0.3).abs() < 1e-12);
        assert_eq!(&x[..2000], &x[2000..4000]);
    }
}
