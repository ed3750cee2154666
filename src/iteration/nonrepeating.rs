//! The trial-to-trial non-repeating level of a servo error, and where an
//! error grew: the statistics behind the divergence guard ([`crate::iteration::guard`]).
//!
//! ILC learns what repeats. What does not repeat from one trial to the next
//! (encoder noise, quantisation, disturbances) sets the level below which no
//! change of the error means anything. The guard needs that level from the
//! data of the run itself, not a fixed number: an axis with 0.6 um of
//! table-encoder noise converges to about 0.7 um RMS, an axis with 0.05 um
//! to 0.07 um, and a fixed floor is wrong for one of them.
//!
//! Three estimates of the standard deviation `sigma` per sample of the
//! non-repeating part, best first:
//!
//! - [`spread_sigma`]: repeated trials of one iteration (same feedforward):
//!   their spread about their mean is the non-repeating part itself, at every
//!   frequency (the unbiased sample variance, `n - 1` degrees of freedom).
//! - [`hf_floor_sigma`] of the difference of two consecutive trials: the
//!   repeating error cancels in the difference; what the update changed lies
//!   in the learning band (the closed loop's bandwidth, tens of Hz); above
//!   `fs/4` the difference is the two trials' noise, so its floor is
//!   `2 sigma^2`.
//! - [`hf_floor_sigma`] of one trial: an upper bound (repeating
//!   high-frequency error counts as noise), used only when nothing else is
//!   at hand.
//!
//! The floor is the median of the Hann-windowed periodogram over
//! `[fs/4, fs/2)`, divided by `ln 2`: for white noise every periodogram bin
//! is `sigma^2` times a unit exponential variable (chi-squared with 2
//! degrees of freedom over 2), whose median is `ln 2`. The median, not the
//! mean, so that a narrow peak (a resonance, a spindle line) does not raise
//! the floor (Welch 1967; Percival & Walden 1993, Sect. 6.6).

/// The floor is taken from this fraction of the sample rate up to Nyquist.
pub const HF_FLOOR_FROM: f64 = 0.25;

/// Fewest samples for a spectral estimate: below this the median of the
/// upper quarter of the spectrum has fewer than 16 bins.
pub const MIN_SAMPLES: usize = 128;

/// Share of the growth the located band and span hold.
pub const LOCATED_SHARE: f64 = 0.7;

/// A growth wholly below this frequency, Hz, is a slow drift (thermal, an
/// offset moving between trials), narrow whatever its relative width: no
/// `Q` cutoff lies below it, and it is averaged, not filtered.
pub const LOW_BAND_HZ: f64 = 5.0;

/// The largest length `<= n` whose only prime factors are 2, 3 and 5: a
/// trial's length may be prime (998 841 = 3 x 332 947), and an FFT of a
/// prime length runs through Bluestein's algorithm at several times the
/// cost. Spectral estimates use the first `fast_len(N)` samples; for
/// `N >= 128` that drops less than 10 % of them (the gaps between 5-smooth
/// numbers shrink relative to their size).
pub fn fast_len(n: usize) -> usize {
    let smooth = |mut m: usize| {
        for p in [2, 3, 5] {
            while m % p == 0 {
                m /= p;
            }
        }
        m == 1
    };
    (1..=n.max(1)).rev().find(|&m| smooth(m)).unwrap_or(1)
}

/// The Hann-windowed periodogram of `x`, bins `0..=n/2`, scaled so that
/// white noise of variance `sigma^2` has mean `sigma^2` in every bin
/// (divided by `sum w^2`): the level reads as a per-sample variance.
pub fn periodogram(x: &[f64]) -> Vec<f64> {
    let n = x.len();
    if n < 2 {
        return vec![0.0; n / 2 + 1];
    }
    let (mut buf, sw2) = windowed(x);
    let fft = crate::signal::forward_fft(n);
    let mut spec = fft.make_output_vec();
    fft.process(&mut buf, &mut spec)
        .expect("buffer lengths come from the plan");
    spec.iter().map(|c| c.norm_sqr() / sw2).collect()
}

/// `x` times the Hann window of its length, and the window's sum of
/// squares. A long window is not stored but made as it is applied (one
/// buffer of `N` instead of two, issue 21); its values and the order of
/// the sum are those of [`hann`], so the bits are too.
fn windowed(x: &[f64]) -> (Vec<f64>, f64) {
    let n = x.len();
    if n <= HANN_KEPT_UP_TO {
        let (w, sw2) = &*hann(n);
        return (x.iter().zip(w).map(|(a, b)| a * b).collect(), *sw2);
    }
    let mut sw2 = 0.0;
    let buf = x
        .iter()
        .enumerate()
        .map(|(k, a)| {
            let w = hann_at(k, n);
            sw2 += w * w;
            a * w
        })
        .collect();
    (buf, sw2)
}

/// Sample `k` of the periodic Hann window of length `n`.
fn hann_at(k: usize, n: usize) -> f64 {
    0.5 - 0.5 * (2.0 * std::f64::consts::PI * k as f64 / n as f64).cos()
}

/// Windows up to this length are kept ([`hann`]).
const HANN_KEPT_UP_TO: usize = 1 << 16;

/// The Hann window of length `n` and its sum of squares, kept for the
/// last length asked on this thread when it is short: one `learn` takes
/// several periodograms of one length (issue 21: the window's `n` cosines,
/// made anew for each, were half of the periodograms' cost). A long window
/// is not kept (8 MB at N = 1e6 would stay resident through the update).
/// The same values either way.
fn hann(n: usize) -> std::rc::Rc<(Vec<f64>, f64)> {
    use std::cell::RefCell;
    use std::rc::Rc;
    thread_local! {
        static LAST: RefCell<Option<Rc<(Vec<f64>, f64)>>> = const { RefCell::new(None) };
    }
    let make = || {
        let w: Vec<f64> = (0..n).map(|k| hann_at(k, n)).collect();
        let mut sw2 = 0.0;
        for v in &w {
            sw2 += v * v;
        }
        Rc::new((w, sw2))
    };
    if n > HANN_KEPT_UP_TO {
        return make();
    }
    LAST.with(|last| {
        let mut last = last.borrow_mut();
        if let Some(w) = last.as_ref().filter(|w| w.0.len() == n) {
            return Rc::clone(w);
        }
        let w = make();
        *last = Some(Rc::clone(&w));
        w
    })
}

/// The white-noise standard deviation per sample that explains the floor
/// of `x`'s spectrum over `[fs/4, fs/2)` (median / ln 2, see the module
/// doc). `None` for fewer than [`MIN_SAMPLES`] samples.
pub fn hf_floor_sigma(x: &[f64]) -> Option<f64> {
    Spectrum::of(x)?.hf_floor_sigma()
}

/// The periodogram of a signal's first [`fast_len`] samples, taken once
/// for every statistic that reads it (the guard reads one signal's floor
/// and its octave bands from one FFT, issue 21).
pub struct Spectrum {
    /// The samples transformed.
    n: usize,
    /// Bins `0..=n/2` ([`periodogram`]).
    p: Vec<f64>,
}

impl Spectrum {
    /// `None` for fewer than [`MIN_SAMPLES`] samples.
    pub fn of(x: &[f64]) -> Option<Spectrum> {
        if x.len() < MIN_SAMPLES {
            return None;
        }
        let x = &x[..fast_len(x.len())];
        Some(Spectrum {
            n: x.len(),
            p: periodogram(x),
        })
    }

    /// See [`hf_floor_sigma`].
    pub fn hf_floor_sigma(&self) -> Option<f64> {
        let n = self.n;
        let lo = ((HF_FLOOR_FROM * n as f64).ceil() as usize).max(1);
        // Exclude the Nyquist bin (real-valued, chi-squared with 1 dof).
        let hi = n.div_ceil(2);
        let mut band: Vec<f64> = self.p[lo..hi].to_vec();
        if band.is_empty() {
            return None;
        }
        let mid = band.len() / 2;
        let (_, m, _) = band.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
        Some((*m / std::f64::consts::LN_2).sqrt())
    }

    /// See [`band_mean_squares`].
    pub fn band_mean_squares(&self, ts: f64, bands: &[[f64; 2]]) -> Vec<f64> {
        let p = &self.p;
        let df = 1.0 / (self.n as f64 * ts);
        let half = self.n as f64 / 2.0;
        bands
            .iter()
            .map(|[lo, hi]| {
                p.iter()
                    .enumerate()
                    .filter(|(k, _)| {
                        let f = *k as f64 * df;
                        f >= *lo && (f < *hi || (*k == p.len() - 1 && f <= *hi))
                    })
                    .map(|(_, v)| v)
                    .sum::<f64>()
                    / half
            })
            .collect()
    }
}

/// The standard deviation per sample of repeated trials about their mean
/// (unbiased: `sum (x_i - mean)^2 / ((n - 1) N)`). `None` for fewer than
/// two trials or unequal lengths.
pub fn spread_sigma(repeats: &[&[f64]]) -> Option<f64> {
    let n = repeats.len();
    let len = repeats.first()?.len();
    if n < 2 || len == 0 || repeats.iter().any(|r| r.len() != len) {
        return None;
    }
    let mut ss = 0.0;
    for k in 0..len {
        let mean = repeats.iter().map(|r| r[k]).sum::<f64>() / n as f64;
        ss += repeats.iter().map(|r| (r[k] - mean).powi(2)).sum::<f64>();
    }
    Some((ss / ((n - 1) * len) as f64).sqrt())
}

/// Where an error grew from one trial to the next.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GrowthLocation {
    /// The narrowest band holding [`LOCATED_SHARE`] of the growth in
    /// error power above the noise, Hz.
    pub band_hz: [f64; 2],
    /// The frequency of the largest growth, Hz.
    pub peak_hz: f64,
    /// True when the band lies within one octave (`hi <= 2 lo`) or below
    /// [`LOW_BAND_HZ`]: one resonance, one badly modelled stretch of the
    /// spectrum, or a slow drift, not the whole learning band (0-2.3 Hz is
    /// narrow, not broadband).
    pub narrow: bool,
    /// The shortest time span holding [`LOCATED_SHARE`] of the growth in
    /// that band, s from the trial's start.
    pub time_s: [f64; 2],
}

/// Locate the growth of `now` over `before` (equal lengths, sample period
/// `ts`), given the non-repeating level `sigma` of the difference of their
/// periodograms per bin (see [`locate_growth`]'s body for the threshold).
/// `None` when no bin grew beyond the noise or the trials are too short.
pub fn locate_growth(now: &[f64], before: &[f64], ts: f64, sigma: f64) -> Option<GrowthLocation> {
    if now.len() < MIN_SAMPLES || before.len() != now.len() {
        return None;
    }
    let n = fast_len(now.len());
    let (now, before) = (&now[..n], &before[..n]);
    let df = 1.0 / (n as f64 * ts);
    let (pn, pb) = (periodogram(now), periodogram(before));
    // Growth per bin, smoothed over `w` bins. A noise-only bin of either
    // periodogram has mean sigma^2 and standard deviation sigma^2; their
    // difference sqrt(2) sigma^2; the Hann window correlates neighbours, so
    // `w` bins average about w/2 independent ones. Only growth beyond three
    // of those standard deviations counts.
    let w = 9usize.min(pn.len());
    let g: Vec<f64> = pn.iter().zip(&pb).map(|(a, b)| a - b).collect();
    let gs = moving_average(&g, w);
    let thr = 3.0 * std::f64::consts::SQRT_2 * sigma * sigma / ((w as f64) / 2.0).sqrt();
    let pos: Vec<f64> = gs.iter().map(|v| (v - thr).max(0.0)).collect();
    let (lo, hi) = shortest_span(&pos, LOCATED_SHARE)?;
    let peak = gs
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|(k, _)| k)?;
    let (flo, fhi) = (lo as f64 * df, (hi as f64 + 1.0) * df);
    // The time span: both trials band-limited to the band, the growth of
    // their instantaneous power smoothed over two periods of the band's
    // centre (at least N/200 samples), its shortest span with most of it.
    let keep = |x: &[f64]| band_limit(x, lo, hi + 1);
    let (bn, bb) = (keep(now), keep(before));
    let centre = 0.5 * (flo + fhi);
    let l = ((2.0 / (centre.max(df) * ts)).round() as usize)
        .max(n / 200)
        .clamp(1, n / 10);
    let inst: Vec<f64> = bn.iter().zip(&bb).map(|(a, b)| a * a - b * b).collect();
    let inst = moving_average(&inst, l);
    let inst: Vec<f64> = inst.iter().map(|v| v.max(0.0)).collect();
    let (t0, t1) = shortest_span(&inst, LOCATED_SHARE).unwrap_or((0, n - 1));
    Some(GrowthLocation {
        band_hz: [flo, fhi],
        peak_hz: peak as f64 * df,
        narrow: fhi <= LOW_BAND_HZ || (flo > 0.0 && fhi <= 2.0 * flo),
        time_s: [t0 as f64 * ts, (t1 + 1) as f64 * ts],
    })
}

/// The octave bands the guard watches, Hz: `[0, 2)`, `[2, 4)`, ... up to
/// the Nyquist frequency `fs/2` (the last band ends there). Octaves because
/// a mode or a delay the model lacks makes the error grow within about one
/// (the remedy is a cutoff below it), while a gain too high makes it grow
/// in all of them.
pub fn octave_bands(ts: f64) -> Vec<[f64; 2]> {
    let nyquist = 0.5 / ts;
    let mut bands = vec![];
    let (mut lo, mut hi) = (0.0, 2.0);
    while hi < nyquist {
        bands.push([lo, hi]);
        (lo, hi) = (hi, 2.0 * hi);
    }
    bands.push([lo, nyquist]);
    bands
}

/// The mean square of `x` in each of `bands` (Hz, sample period `ts`),
/// from the Hann-windowed periodogram: white noise of variance `sigma^2`
/// has mean `sigma^2` in every bin, so a band holding the share `m / (N/2)`
/// of the bins holds that share of the variance. Zero for fewer than
/// [`MIN_SAMPLES`] samples.
pub fn band_mean_squares(x: &[f64], ts: f64, bands: &[[f64; 2]]) -> Vec<f64> {
    match Spectrum::of(x) {
        Some(s) => s.band_mean_squares(ts, bands),
        None => vec![0.0; bands.len()],
    }
}

/// The standard deviation per sample of the non-repeating part of `x`
/// (a residual of consecutive trials, [`crate::iteration::guard::GuardInput::residual`]),
/// robust to narrow lines in it: per octave band ([`octave_bands`]) the
/// median of its periodogram bins over `ln 2` (each bin of a noise whose
/// spectrum is smooth across the band is its level times a unit
/// exponential, median `ln 2`: the module doc), times the band's share of
/// the bins, summed. A mode the model lacks grows in a few bins of one
/// octave (a line 15 Hz wide among 380 bins of 0.67 Hz): the median does
/// not see it, so a diverging mode does not raise its own allowance; a
/// coloured disturbance (1-30 Hz vibration) fills its octaves and is
/// counted. `None` for fewer than [`MIN_SAMPLES`] samples.
pub fn robust_sigma(x: &[f64], ts: f64) -> Option<f64> {
    if x.len() < MIN_SAMPLES {
        return None;
    }
    let x = &x[..fast_len(x.len())];
    let n = x.len();
    let p = periodogram(x);
    let df = 1.0 / (n as f64 * ts);
    let mut var = 0.0;
    for [lo, hi] in octave_bands(ts) {
        let mut bins: Vec<f64> = p
            .iter()
            .enumerate()
            .filter(|(k, _)| {
                let f = *k as f64 * df;
                *k > 0 && f >= lo && f < hi
            })
            .map(|(_, v)| *v)
            .collect();
        if bins.is_empty() {
            continue;
        }
        let m = bins.len() / 2;
        let (_, med, _) = bins.select_nth_unstable_by(m, |a, b| a.total_cmp(b));
        var += *med / std::f64::consts::LN_2 * bins.len() as f64;
    }
    Some((var / (n as f64 / 2.0)).sqrt())
}

/// The Mann-Kendall statistic `S = sum_{i<j} sign(y_j - y_i)` of a series
/// (Kendall 1975, "Rank correlation methods"): `+K(K-1)/2` for a strictly
/// rising one.
pub fn mann_kendall_s(y: &[f64]) -> i64 {
    let mut s = 0i64;
    for i in 0..y.len() {
        for j in i + 1..y.len() {
            s += match y[j].partial_cmp(&y[i]) {
                Some(std::cmp::Ordering::Greater) => 1,
                Some(std::cmp::Ordering::Less) => -1,
                _ => 0,
            };
        }
    }
    s
}

/// The exact probability that `S >= s` for `k` independent, identically
/// distributed (continuous) values: every one of the `k!` orders is then
/// equally likely, and `S = k(k-1)/2 - 2 I` with `I` the order's number of
/// inversions, whose count over the permutations of `k` is the Mahonian
/// number `M(k, I)` (generating function `prod_{m=1}^{k} (1 + x + ... +
/// x^{m-1})`, built here by convolution). So `P(S >= s) = sum_{I <= (k(k-1)/2
/// - s)/2} M(k, I) / k!`. No normal approximation: exact for every `k`
/// (k <= 30 here; f64 carries the counts' ratios).
pub fn mann_kendall_tail(k: usize, s: i64) -> f64 {
    let pairs = (k * k.saturating_sub(1) / 2) as i64;
    if s > pairs {
        return 0.0;
    }
    if s <= -pairs {
        return 1.0;
    }
    // Probabilities of I = 0..=pairs, normalised at each step (each factor
    // is uniform on 0..m-1), so no count overflows.
    let mut p = vec![1.0f64];
    for m in 1..=k {
        let mut q = vec![0.0; p.len() + m - 1];
        for (i, v) in p.iter().enumerate() {
            for d in 0..m {
                q[i + d] += v / m as f64;
            }
        }
        p = q;
    }
    let imax = (pairs - s).div_euclid(2);
    p.iter().take((imax + 1) as usize).sum()
}

/// The least `s` with `P(S >= s) <= alpha` for `k` i.i.d. values (see
/// [`mann_kendall_tail`]); `None` when even a strictly rising series is
/// more likely than `alpha` (`1/k! > alpha`: too few trials).
pub fn mann_kendall_threshold(k: usize, alpha: f64) -> Option<i64> {
    let pairs = (k * k.saturating_sub(1) / 2) as i64;
    (-pairs..=pairs).find(|&s| mann_kendall_tail(k, s) <= alpha)
}

/// The Theil-Sen slope of `y` against its index: the median of the
/// pairwise slopes (Sen 1968), robust to a single outlying trial.
pub fn theil_sen_slope(y: &[f64]) -> f64 {
    let mut v = vec![];
    for i in 0..y.len() {
        for j in i + 1..y.len() {
            v.push((y[j] - y[i]) / (j - i) as f64);
        }
    }
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

/// Centred moving average over `w` samples (shorter at the ends).
fn moving_average(x: &[f64], w: usize) -> Vec<f64> {
    let n = x.len();
    let h = w / 2;
    let mut c = vec![0.0; n + 1];
    for (k, v) in x.iter().enumerate() {
        c[k + 1] = c[k] + v;
    }
    (0..n)
        .map(|k| {
            let (a, b) = (k.saturating_sub(h), (k + h + 1).min(n));
            (c[b] - c[a]) / (b - a) as f64
        })
        .collect()
}

/// The shortest index range `[lo, hi]` of non-negative `x` whose sum is at
/// least `share` of the total (two pointers, O(n)); `None` when the total is 0.
pub fn shortest_span(x: &[f64], share: f64) -> Option<(usize, usize)> {
    let total: f64 = x.iter().sum();
    if total <= 0.0 || !total.is_finite() {
        return None;
    }
    let target = share * total;
    let mut best: Option<(usize, usize)> = None;
    let (mut lo, mut sum) = (0usize, 0.0);
    for hi in 0..x.len() {
        sum += x[hi];
        while lo < hi && sum - x[lo] >= target {
            sum -= x[lo];
            lo += 1;
        }
        if sum >= target && best.is_none_or(|(a, b)| hi - lo < b - a) {
            best = Some((lo, hi));
        }
    }
    best
}

/// `x` with only the DFT bins `lo..hi` kept (a brick-wall band-pass; zero
/// phase, so the time span it gives is not shifted).
fn band_limit(x: &[f64], lo: usize, hi: usize) -> Vec<f64> {
    let n = x.len();
    let fwd = crate::signal::forward_fft(n);
    let inv = crate::signal::inverse_fft(n);
    let mut buf = x.to_vec();
    let mut spec = fwd.make_output_vec();
    fwd.process(&mut buf, &mut spec)
        .expect("buffer lengths come from the plan");
    for (k, c) in spec.iter_mut().enumerate() {
        if k < lo || k >= hi {
            *c = realfft::num_complex::Complex::new(0.0, 0.0);
        }
    }
    // The DC and Nyquist bins must be real for the inverse.
    spec[0].im = 0.0;
    if n % 2 == 0 {
        let last = spec.len() - 1;
        spec[last].im = 0.0;
    }
    let mut out = inv.make_output_vec();
    inv.process(&mut spec, &mut out)
        .expect("buffer lengths come from the plan");
    out.iter().map(|v| v / n as f64).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shortest_span_finds_the_concentrated_part() {
        let mut x = vec![0.1; 100];
        for v in &mut x[40..50] {
            *v = 10.0;
        }
        let (lo, hi) = shortest_span(&x, 0.7).unwrap();
        assert!(lo >= 40 && hi < 50, "{lo}..{hi}");
        assert_eq!(shortest_span(&[0.0; 5], 0.7), None);
    }

    #[test]
    fn mann_kendall_tail_is_exact_for_small_k() {
        // k = 3: S in {3, 1, 1, -1, -1, -3} over the 6 orders.
        assert!((mann_kendall_tail(3, 3) - 1.0 / 6.0).abs() < 1e-15);
        assert!((mann_kendall_tail(3, 1) - 0.5).abs() < 1e-15);
        assert!((mann_kendall_tail(3, 2) - 1.0 / 6.0).abs() < 1e-15);
        // k = 4 by enumerating the 24 orders.
        let mut count = [0usize; 13];
        let mut perm = [0.0, 1.0, 2.0, 3.0];
        fn heap(k: usize, a: &mut [f64; 4], c: &mut [usize; 13]) {
            if k == 1 {
                c[(mann_kendall_s(a) + 6) as usize] += 1;
                return;
            }
            for i in 0..k {
                heap(k - 1, a, c);
                if k % 2 == 0 {
                    a.swap(i, k - 1)
                } else {
                    a.swap(0, k - 1)
                }
            }
        }
        heap(4, &mut perm, &mut count);
        for s in -6..=6i64 {
            let want: usize = count[(s + 6) as usize..].iter().sum();
            assert!(
                (mann_kendall_tail(4, s) - want as f64 / 24.0).abs() < 1e-12,
                "{s}"
            );
        }
        // S has the parity of k(k-1)/2: S >= 5 is S = 6.
        assert_eq!(mann_kendall_threshold(4, 1.0 / 24.0), Some(5));
        assert_eq!(mann_kendall_threshold(4, 0.01), None);
    }

    #[test]
    fn octave_bands_cover_to_nyquist() {
        let b = octave_bands(2.5e-4);
        assert_eq!(b[0], [0.0, 2.0]);
        assert_eq!(*b.last().unwrap(), [1024.0, 2000.0]);
        assert!(b.windows(2).all(|w| w[0][1] == w[1][0]));
    }

    #[test]
    fn fast_len_is_5_smooth_and_close() {
        assert_eq!(fast_len(998_841), 995_328); // 2^12 3^5
        assert_eq!(fast_len(5922), 5832);
        assert_eq!(fast_len(4096), 4096);
        for n in 128..5000 {
            let m = fast_len(n);
            assert!(m <= n && m as f64 >= 0.9 * n as f64, "{n} -> {m}");
        }
    }
}
