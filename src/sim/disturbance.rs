//! The trial-varying low-frequency table disturbance of `[simulation.noise]`
//! (`table_low`, `table_low_hz`, `table_low_band_hz`): what a real axis
//! measures that changes from trial to trial below the learning band's top
//! (floor vibration, a neighbour machine, thermal drift). It is added to the
//! table encoder's reading only; the loop closes on the motor encoder.

use super::rng::Gaussian;

/// A biquad section `b0 + b1 z^-1 + b2 z^-2 / (1 + a1 z^-1 + a2 z^-2)`
/// (transposed direct form II).
#[derive(Debug, Clone, Copy)]
struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
    s: [f64; 2],
}

impl Biquad {
    /// Second-order Butterworth low-pass (`high = false`) or high-pass at
    /// `fc` Hz by the bilinear transform, prewarped so the -3 dB point is
    /// at `fc` (e.g. Oppenheim & Schafer, Sect. 7.1).
    fn butterworth(fc: f64, ts: f64, high: bool) -> Self {
        let k = (std::f64::consts::PI * fc * ts).tan();
        let q = std::f64::consts::FRAC_1_SQRT_2;
        let norm = 1.0 / (1.0 + k / q + k * k);
        let a = [2.0 * (k * k - 1.0) * norm, (1.0 - k / q + k * k) * norm];
        let b = if high {
            [norm, -2.0 * norm, norm]
        } else {
            let b0 = k * k * norm;
            [b0, 2.0 * b0, b0]
        };
        Biquad { b, a, s: [0.0; 2] }
    }

    fn step(&mut self, x: f64) -> f64 {
        let y = self.b[0] * x + self.s[0];
        self.s[0] = self.b[1] * x - self.a[0] * y + self.s[1];
        self.s[1] = self.b[2] * x - self.a[1] * y;
        y
    }
}

/// `n` samples (mm) of the disturbance of RMS `rms` (mm), from `rng`.
///
/// - `band = None`: white noise through a first-order low-pass at
///   `corner_hz`, started stationary (flat from DC: drift and vibration).
/// - `band = Some([lo, hi])`: white noise through the cascade of a
///   second-order Butterworth high-pass at `lo` and low-pass at `hi`,
///   scaled by the cascade's white-noise gain `sqrt(sum h_k^2)` (its
///   impulse response summed until the tail is below 1e-12 of the sum) so
///   that its stationary RMS is `rms`, and started stationary by running
///   it through 20 time constants of the high-pass (`20 / (2 pi lo)` s)
///   before the trial's first sample.
pub fn table_low(
    rms: f64,
    corner_hz: f64,
    band: Option<[f64; 2]>,
    ts: f64,
    n: usize,
    rng: &mut Gaussian,
) -> Vec<f64> {
    match band {
        None => {
            let a = (-2.0 * std::f64::consts::PI * corner_hz * ts).exp();
            let mut low = rms * rng.normal();
            (0..n)
                .map(|_| {
                    let v = low;
                    low = a * low + (1.0 - a * a).sqrt() * rms * rng.normal();
                    v
                })
                .collect()
        }
        Some([lo, hi]) => {
            let fresh = || {
                [
                    Biquad::butterworth(lo, ts, true),
                    Biquad::butterworth(hi, ts, false),
                ]
            };
            let run = |f: &mut [Biquad; 2], x: f64| {
                let y = f[0].step(x);
                f[1].step(y)
            };
            let tau = (1.0 / (2.0 * std::f64::consts::PI * lo * ts)).ceil() as usize;
            let mut f = fresh();
            let (mut e, mut k) = (0.0, 0usize);
            loop {
                let h = run(&mut f, if k == 0 { 1.0 } else { 0.0 });
                e += h * h;
                k += 1;
                if k > 40 * tau && h * h < 1e-12 * e {
                    break;
                }
            }
            let scale = rms / e.sqrt();
            let mut f = fresh();
            for _ in 0..20 * tau {
                run(&mut f, rng.normal());
            }
            (0..n).map(|_| scale * run(&mut f, rng.normal())).collect()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The band-limited disturbance has the RMS asked for and its power in
    /// the band: the mean over many trials of its mean square is `rms^2`
    /// (to the 2 % a few hundred trials of ~40 independent 1-30 Hz bins
    /// each allow), and the share of the power below 0.5 Hz and above 60 Hz
    /// is small (Butterworth 2nd order: |H|^2 < 1/17 an octave outside).
    #[test]
    fn band_limited_disturbance_has_its_rms_and_band() {
        let (ts, n) = (2.5e-4, 16_000);
        let mut rng = Gaussian::new(7);
        let mut ms = 0.0;
        let (mut out, mut total) = (0.0, 0.0);
        let trials = 200;
        for _ in 0..trials {
            let x = table_low(1.0, 10.0, Some([1.0, 30.0]), ts, n, &mut rng);
            ms += x.iter().map(|v| v * v).sum::<f64>() / n as f64;
            let p = crate::iteration::nonrepeating::periodogram(&x);
            let df = 1.0 / (n as f64 * ts);
            for (k, v) in p.iter().enumerate() {
                let f = k as f64 * df;
                total += v;
                if !(0.5..=60.0).contains(&f) {
                    out += v;
                }
            }
        }
        let ms = ms / trials as f64;
        assert!((ms - 1.0).abs() < 0.03, "mean square {ms}");
        assert!(out / total < 0.1, "share outside 0.5-60 Hz {}", out / total);
    }
}
