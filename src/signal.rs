//! Sampled signals: moving a feedforward to another controller cycle
//! (`milc export --rate`), and the check that the new cycle can hold it.
//!
//! Resampling is cubic Hermite interpolation with Catmull-Rom tangents
//! (Keys 1981, "Cubic convolution interpolation for digital image
//! processing", a = -1/2): it passes through every original sample, keeps
//! the velocity continuous (a reference whose slope jumped would kick the
//! velocity loop at every sample), is local (four samples per value, so the
//! ends of a trial at rest stay at rest), and is third-order accurate: for a
//! component of angular frequency `w` the error is of order `(w Ts)^3` of
//! its amplitude. Up-sampling adds nothing above the old Nyquist frequency
//! but the interpolation's small images. Down-sampling below what the
//! feedforward holds would alias, so [`content_above`] measures it first.

use std::cell::RefCell;
use std::sync::Arc;

use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};

thread_local! {
    /// One planner per thread: it keeps every plan it made, so a length is
    /// planned once (its twiddles computed once) however many signals of
    /// that length a step transforms. A trial of awkward length runs
    /// through Bluestein's algorithm, whose plan costs about as much as a
    /// transform; `learn` takes several spectra of one length (the
    /// actuator's figures, the guard's levels).
    static PLANNER: RefCell<RealFftPlanner<f64>> = RefCell::new(RealFftPlanner::new());
}

/// The forward real FFT of length `n`, from this thread's planner.
pub fn forward_fft(n: usize) -> Arc<dyn RealToComplex<f64>> {
    PLANNER.with(|p| p.borrow_mut().plan_fft_forward(n))
}

/// The inverse real FFT of length `n`, from this thread's planner.
pub fn inverse_fft(n: usize) -> Arc<dyn ComplexToReal<f64>> {
    PLANNER.with(|p| p.borrow_mut().plan_fft_inverse(n))
}

/// `x` (period `ts`) at the instants `j ts_new`, `j = 0 .. n_new`
/// (Catmull-Rom cubic; beyond the ends the signal is continued linearly).
pub fn resample_cubic(x: &[f64], ts: f64, ts_new: f64, n_new: usize) -> Vec<f64> {
    let n = x.len();
    let at = |k: isize| -> f64 {
        if n == 1 {
            return x[0];
        }
        if k < 0 {
            x[0] + k as f64 * (x[1] - x[0])
        } else if k as usize >= n {
            let e = k as usize - (n - 1);
            x[n - 1] + e as f64 * (x[n - 1] - x[n - 2])
        } else {
            x[k as usize]
        }
    };
    (0..n_new)
        .map(|j| {
            let u = j as f64 * ts_new / ts;
            // A new instant on an old one (within rounding) is that sample exactly.
            let k = u.round();
            if (u - k).abs() < 1e-9 && (k as usize) < n {
                return x[k as usize];
            }
            let k = u.floor() as isize;
            let f = u - k as f64;
            let (p0, p1, p2, p3) = (at(k - 1), at(k), at(k + 1), at(k + 2));
            0.5 * (2.0 * p1
                + (p2 - p0) * f
                + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * f * f
                + (3.0 * (p1 - p2) + p3 - p0) * f * f * f)
        })
        .collect()
}

/// Number of samples at period `ts_new` within the span `(n - 1) ts` of
/// `n` samples at `ts` (the last new sample is at or before the last old one).
pub fn resampled_len(n: usize, ts: f64, ts_new: f64) -> usize {
    if n == 0 {
        return 0;
    }
    ((n - 1) as f64 * ts / ts_new + 1e-9).floor() as usize + 1
}

/// The RMS of what `x` (period `ts`) holds above `f_hz`, and the RMS of
/// all of it, both after removing the line through its first and last
/// samples: a trial's reference goes from one rest position to another,
/// and the DFT's periodic continuation would turn that step into content
/// at every frequency that the signal does not have.
pub fn content_above(x: &[f64], ts: f64, f_hz: f64) -> (f64, f64) {
    let n = x.len();
    if n < 3 {
        return (0.0, 0.0);
    }
    let (a, b) = (x[0], x[n - 1]);
    let mut d: Vec<f64> = x
        .iter()
        .enumerate()
        .map(|(k, v)| v - (a + (b - a) * k as f64 / (n - 1) as f64))
        .collect();
    let fft = forward_fft(n);
    let mut spec = fft.make_output_vec();
    fft.process(&mut d, &mut spec).expect("fft sizes");
    // Parseval: sum |x|^2 = (1/n) sum over all n bins |X|^2; the real
    // transform holds bins 0..=n/2, the others are their mirror images.
    let mut above = 0.0;
    let mut total = 0.0;
    for (k, c) in spec.iter().enumerate() {
        let mirrored = k != 0 && !(n.is_multiple_of(2) && k == n / 2);
        let e = c.norm_sqr() * if mirrored { 2.0 } else { 1.0 };
        total += e;
        if k as f64 / (n as f64 * ts) > f_hz {
            above += e;
        }
    }
    let norm = 1.0 / (n as f64 * n as f64);
    ((above * norm).sqrt(), (total * norm).sqrt())
}
