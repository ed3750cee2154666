//! Whether learned parameters are played within the speeds they were
//! learned at (issue 25, `init --params`).
//!
//! With one cruise speed `v_0` the training separates the deflection per
//! velocity `r.v` from the friction's deflection `r.sign_v` (and `u.visc`
//! from `u.sign_v`) only in the accelerations: over a cruise both act as a
//! constant `r.v v_0 + r.sign_v`. That combination is the training's
//! weakest (`basis.excitation`), and any share of the error the basis does
//! not express (the spring damper's lag of the deflection, the force the
//! friction's deflection step takes, a delay the model lacks; measured, no
//! noise and no quantisation: `r.v` +6.9 %, `r.sign_v` -6.7 % on the
//! shipped axis) moves `theta` along it. At another speed `v` the error
//! left is then a cruise offset about `delta(r.v) (v - v_0)`: it grows with
//! the distance from the trained speeds. Measured on the shipped axis,
//! learned at 100 mm/s: 60 mm/s 0.98x, 150 mm/s 1.32x, 300 mm/s 2.07x the
//! training reference's RMS e_z; the plant's own parameters give 1.13x at
//! 300 mm/s. So `init --params` warns above [`SPEED_FACTOR`] x the fastest
//! trained move (150 mm/s stays quiet, 300 warns). Not below the slowest:
//! there the offset is `|delta(r.v) (v - v_0) + ...|`, the two parts
//! trading at `v_0`, so at most `|delta(r.v)| v_0`, what `2 v_0` already
//! shows; a slower move cannot leave more than a faster one inside the
//! factor does.

use serde::{Deserialize, Serialize};

use super::derivative;

/// How far outside the trained speeds (as a factor) a move may go before
/// `init --params` warns: measured 1.32x the training error at 1.5x the
/// speed, 2.07x at 3x (the bound is 1.5x).
pub const SPEED_FACTOR: f64 = 1.5;

/// Rounding slack on [`SPEED_FACTOR`]: a move planned at exactly 1.5x the
/// trained speed samples to a peak a few ulps to 1e-3 above it.
const SLACK: f64 = 1.01;

/// The speeds a basis was learned at (`basis.trained` in the sidecar).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trained {
    /// The slowest and the fastest move's peak speed, mm/s.
    pub move_speeds_mm_s: [f64; 2],
}

/// The peak speed of each move of `r_d` (a move: a run of samples moving
/// faster than 1e-3 of the reference's top speed), mm/s.
pub fn move_speeds(r_d: &[f64], ts: f64) -> Vec<f64> {
    let v = derivative(r_d, 1, ts);
    let top = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let mut out = vec![];
    let mut peak: Option<f64> = None;
    for x in &v {
        if top > 0.0 && x.abs() > 1e-3 * top {
            peak = Some(peak.unwrap_or(0.0).max(x.abs()));
        } else if let Some(p) = peak.take() {
            out.push(p);
        }
    }
    out.extend(peak);
    out
}

impl Trained {
    /// The trained range of a training reference; `None` if it never moves.
    pub fn of(r_d: &[f64], ts: f64) -> Option<Self> {
        let s = move_speeds(r_d, ts);
        let lo = s.iter().copied().reduce(f64::min)?;
        let hi = s.iter().copied().reduce(f64::max)?;
        Some(Trained {
            move_speeds_mm_s: [lo, hi],
        })
    }

    /// A warning when a move of `r_d` is faster than [`SPEED_FACTOR`] x the
    /// fastest trained move.
    pub fn check(&self, r_d: &[f64], ts: f64) -> Option<String> {
        let [lo, hi] = self.move_speeds_mm_s;
        let max = hi * SPEED_FACTOR * SLACK;
        let out: Vec<f64> = move_speeds(r_d, ts)
            .into_iter()
            .filter(|v| *v > max)
            .collect();
        let worst = out.iter().copied().reduce(f64::max)?;
        Some(format!(
            "{} of the reference's moves run faster than {:.4} mm/s ({SPEED_FACTOR} x the fastest of the {:.4}..{:.4} mm/s the parameters were learned at; the fastest {:.4} mm/s): \
             the split between r.v and r.sign_v (and u.visc and u.sign_v) is pinned by the training's accelerations only (basis.excitation's weakest combination), \
             so the error grows with the distance from the trained speeds (measured on the shipped axis: 2.07x the training RMS e_z at 3x the speed); \
             learn on a reference with the speeds to be played (e.g. moves at two speeds), or learn on this one",
            out.len(),
            max,
            lo,
            hi,
            worst
        ))
    }
}
