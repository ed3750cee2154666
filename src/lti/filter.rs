//! Zero-phase low-pass filtering of a finite record: a digital Butterworth
//! filter run forward and then backward over the record (Gustafsson's
//! forward-backward filtering, as `filtfilt` in MATLAB and scipy), with the
//! edges handled so that the record's start and end produce no transient.
//!
//! # The filter
//!
//! One pass is the Butterworth low-pass of order [`ZeroPhaseLowPass::ORDER`]
//! by the bilinear transform, prewarped so that its analogue prototype's
//! corner maps exactly onto the digital frequency: with `K = tan(w_c Ts / 2)`
//! its magnitude is `|B(e^{jwTs})|^2 = 1 / (1 + (tan(w Ts/2) / K)^{2n})`.
//! Forward then backward gives `Q(w) = |B(e^{jwTs})|^2`: real and
//! non-negative at every frequency, i.e. zero phase (no delay), and a
//! symmetric impulse response. The corner `K` is set so that `Q` is
//! `1/sqrt 2` (-3 dB) at the cutoff asked for: `K = tan(w_q Ts/2) /
//! (sqrt 2 - 1)^{1/(2n)}` (a plain forward-backward Butterworth is -6 dB at
//! its design corner).
//!
//! # The edges
//!
//! A filter started from rest on a record that does not start at 0 sees a
//! step, and rings; run backward, the same happens at the end. Both are
//! avoided as `filtfilt` does: the record is extended at each end by its
//! odd reflection about the end value (`2 x_0 - x_k`), which continues the
//! end value and slope smoothly, and each pass starts in the steady state
//! of a constant input equal to the first value it sees. The extension is
//! as long as the slowest pole of the filter takes to decay to 1e-12 (not
//! scipy's short default of 3 x order), so that what is left of the start
//! transient inside the record is at rounding level. A constant or a ramp
//! then passes unchanged, and a record that is at rest near its ends stays
//! at rest there.

use crate::error::{Error, Result};

/// One second-order section, direct form II transposed, unity DC gain.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Biquad {
    b: [f64; 3],
    /// `a_1`, `a_2` (`a_0 = 1`).
    a: [f64; 2],
}

impl Biquad {
    /// The state `[s1, s2]` of a constant input `c` in steady state (output `c`).
    fn rest_at(&self, c: f64) -> [f64; 2] {
        [(1.0 - self.b[0]) * c, (self.b[2] - self.a[1]) * c]
    }

    /// Filter `x` in place starting from state `s`; the state after it.
    fn run(&self, x: &mut [f64], s: [f64; 2]) -> [f64; 2] {
        self.run_over(x.iter_mut(), s)
    }

    /// The same, over `x` from its last sample to its first.
    fn run_rev(&self, x: &mut [f64], s: [f64; 2]) -> [f64; 2] {
        self.run_over(x.iter_mut().rev(), s)
    }

    fn run_over<'a>(&self, x: impl Iterator<Item = &'a mut f64>, mut s: [f64; 2]) -> [f64; 2] {
        let [b0, b1, b2] = self.b;
        let [a1, a2] = self.a;
        for v in x {
            let xin = *v;
            let y = b0 * xin + s[0];
            s[0] = b1 * xin - a1 * y + s[1];
            s[1] = b2 * xin - a2 * y;
            *v = y;
        }
        s
    }
}

/// A zero-phase Butterworth low-pass for records sampled at `ts`.
#[derive(Debug, Clone, PartialEq)]
pub struct ZeroPhaseLowPass {
    cutoff_hz: f64,
    ts: f64,
    /// `K = tan(w_c Ts / 2)` of the design corner.
    k: f64,
    sections: Vec<Biquad>,
    /// Samples of odd extension at each end.
    pad: usize,
}

impl ZeroPhaseLowPass {
    /// Butterworth order of one pass (the zero-phase filter has twice the
    /// roll-off: 48 dB per octave above the cutoff).
    pub const ORDER: usize = 4;

    /// The filter with `Q = -3 dB` at `cutoff_hz`, for sample period `ts`.
    /// The cutoff must lie strictly between 0 and the Nyquist frequency.
    pub fn new(cutoff_hz: f64, ts: f64) -> Result<Self> {
        let nyquist = 0.5 / ts;
        if !(cutoff_hz.is_finite() && cutoff_hz > 0.0 && cutoff_hz < nyquist) {
            return Err(Error::Usage(format!(
                "a low-pass cutoff must lie between 0 and the Nyquist frequency {nyquist} Hz, found {cutoff_hz}"
            )));
        }
        let n = Self::ORDER;
        let kq = (std::f64::consts::PI * cutoff_hz * ts).tan();
        let k = kq / (2f64.sqrt() - 1.0).powf(1.0 / (2 * n) as f64);
        let k2 = k * k;
        let mut sections = Vec::with_capacity(n / 2);
        let mut slowest: f64 = 0.0;
        for i in 0..n / 2 {
            // Analogue Butterworth pole pair s^2 + 2 zeta s + 1, zeta = sin((2i+1) pi / 2n).
            let zeta = (std::f64::consts::PI * (2 * i + 1) as f64 / (2 * n) as f64).sin();
            let a0 = 1.0 + 2.0 * zeta * k + k2;
            let sec = Biquad {
                b: [k2 / a0, 2.0 * k2 / a0, k2 / a0],
                a: [2.0 * (k2 - 1.0) / a0, (1.0 - 2.0 * zeta * k + k2) / a0],
            };
            // Pole radius of z^2 + a1 z + a2: sqrt(a2) for a complex pair,
            // else the larger real root.
            let (a1, a2) = (sec.a[0], sec.a[1]);
            let disc = a1 * a1 - 4.0 * a2;
            let r = if disc < 0.0 {
                a2.sqrt()
            } else {
                0.5 * (a1.abs() + disc.sqrt())
            };
            slowest = slowest.max(r);
            sections.push(sec);
        }
        let pad = if slowest > 0.0 && slowest < 1.0 {
            // Decay to 1e-12 of the slowest pole, times the number of
            // sections it passes (each adds a polynomial factor), plus margin.
            ((1e-12f64.ln() / slowest.ln()).ceil() as usize) * 2 + 8
        } else {
            8
        };
        Ok(ZeroPhaseLowPass {
            cutoff_hz,
            ts,
            k,
            sections,
            pad,
        })
    }

    /// The sample period, s.
    pub fn ts(&self) -> f64 {
        self.ts
    }

    /// The -3 dB frequency of the zero-phase filter, Hz.
    pub fn cutoff_hz(&self) -> f64 {
        self.cutoff_hz
    }

    /// The zero-phase filter's frequency response at `f_hz`, in closed
    /// form: `1 / (1 + (tan(pi f Ts) / K)^{2n})`, real (zero phase), 1 at
    /// DC, `1/sqrt 2` at the cutoff, 0 at Nyquist. This is what the filter
    /// does to a sinusoid far from the record's ends.
    pub fn gain(&self, f_hz: f64) -> f64 {
        let x = (std::f64::consts::PI * f_hz * self.ts).tan() / self.k;
        1.0 / (1.0 + x.powi(2 * Self::ORDER as i32))
    }

    /// Samples of odd extension used at each end (the filter's memory).
    pub fn edge_samples(&self) -> usize {
        self.pad
    }

    /// Filter a record forward and backward, with the edges extended (see
    /// the module doc). Records of fewer than 2 samples are returned as
    /// they are (there is no slope to continue).
    pub fn apply(&self, x: &[f64]) -> Vec<f64> {
        let n = x.len();
        if n < 2 {
            return x.to_vec();
        }
        let pad = self.pad.min(n - 1);
        let mut ext = Vec::with_capacity(n + 2 * pad);
        let (x0, xn) = (x[0], x[n - 1]);
        ext.extend((1..=pad).rev().map(|k| 2.0 * x0 - x[k]));
        ext.extend_from_slice(x);
        ext.extend((1..=pad).map(|k| 2.0 * xn - x[n - 1 - k]));
        self.forward_backward(ext, pad, n)
    }

    /// Filter the increment of a feedforward (`law::qfilter`): zero before
    /// the record, its end level held after it.
    ///
    /// - Before the trial the axis is at rest in the model's zero state and
    ///   the increment is 0: zeros extend the start, filtered forward and
    ///   backward from rest. A one-sample spike at the start is then
    ///   filtered like one inside, where the odd extension of
    ///   [`Self::apply`] would carry it into the extension's level and pass
    ///   it.
    /// - After the trial the drive holds its last feedforward, and a trial
    ///   ends at rest, where the increment is a static correction (the lead
    ///   error at the end position, a friction offset): it must pass at
    ///   full gain up to the last sample. The end is extended by the
    ///   increment's last value, so a level passes exactly. Extended by
    ///   zeros instead, the end becomes a step that `Q` turns into a taper
    ///   over the last `1/f_c`, and learning there stops converging: on
    ///   `configs/axis_x_flexible.toml` (the demo's short move, certified
    ///   cutoff 86 Hz) the change of MILC's `u` over the last 15 ms grew to
    ///   2.4 mm/s by trial 29 and the table error of the last samples to
    ///   1.25 um; with the held end it stays below 0.01 mm/s and 0.4 um
    ///   (`tests/robust_q.rs`). A mean over the last period of the cutoff
    ///   as the held level did no better there (1 um).
    pub fn apply_increment(&self, x: &[f64]) -> Vec<f64> {
        let mut y = x.to_vec();
        self.apply_increment_in_place(&mut y);
        y
    }

    /// [`Self::apply_increment`] in place, with a buffer of only the end's
    /// extension: the zeros before the start leave every section at rest,
    /// so the forward pass starts at the record from the zero state, and
    /// the backward pass is run from the end's extension over the record
    /// from its last sample to its first. The same operations in the same
    /// order as on the extended record, so the same numbers, without two
    /// copies of a record of a million samples (`scripts/bench.sh`, Q).
    pub fn apply_increment_in_place(&self, x: &mut [f64]) {
        let Some(&last) = x.last() else { return };
        let mut tail = vec![last; self.pad];
        for s in &self.sections {
            let state = s.run(x, [0.0; 2]);
            s.run(&mut tail, state);
        }
        for s in &self.sections {
            let first = tail.last().copied().unwrap_or(x[x.len() - 1]);
            let state = s.run_rev(&mut tail, s.rest_at(first));
            s.run_rev(x, state);
        }
    }

    /// The zero-phase core: a record extended by `pad` samples at each
    /// end, filtered forward then backward, cut back to its `n` samples.
    fn forward_backward(&self, mut ext: Vec<f64>, pad: usize, n: usize) -> Vec<f64> {
        self.pass(&mut ext);
        ext.reverse();
        self.pass(&mut ext);
        ext.reverse();
        ext.drain(..pad);
        ext.truncate(n);
        ext
    }

    /// One causal pass over `x`, each section starting at rest at the first value it sees.
    fn pass(&self, x: &mut [f64]) {
        for s in &self.sections {
            let first = x[0];
            s.run(x, s.rest_at(first));
        }
    }
}
