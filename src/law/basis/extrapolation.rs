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
//! 300 mm/s. So `init --params` warns when a move is farther from the
//! trained speeds than half the fastest (the [`MARGIN`]): above 1.5x a
//! single trained speed `v_0`, 150 mm/s stays quiet and 300 warns; below
//! `v_0 / 2`, where the offset `delta(r.v) (v_0 - v)` (the two parts no
//! longer cancelling) reaches what 1.5x leaves (60 mm/s stays quiet). With
//! a slow and a fast trained move the split is pinned by both cruises
//! (`tests/basis_transfer.rs`), and nothing slower than the fastest warns.

use serde::{Deserialize, Serialize};

use super::derivative;

/// How far outside the trained speeds a move may go before `init
/// --params` warns, as a share of the fastest trained move: measured 1.32x
/// the training error at 1.5x the speed, 2.07x at 3x (the bound is
/// 1.5x).
pub const MARGIN: f64 = 0.5;

/// Rounding slack on [`MARGIN`], mm/s per mm/s of the fastest trained move:
/// a move planned at exactly 1.5x the trained speed samples to a peak a few
/// ulps to 1e-3 above it.
const SLACK: f64 = 0.01;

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

    /// A warning when a move of `r_d` is farther from the trained speeds
    /// than [`MARGIN`] x the fastest trained move.
    pub fn check(&self, r_d: &[f64], ts: f64) -> Option<String> {
        let [lo, hi] = self.move_speeds_mm_s;
        let m = (MARGIN + SLACK) * hi;
        let out: Vec<f64> = move_speeds(r_d, ts)
            .into_iter()
            .filter(|v| *v > hi + m || *v < lo - m)
            .collect();
        let worst = out
            .iter()
            .copied()
            .max_by(|a, b| (a - hi).max(lo - a).total_cmp(&(b - hi).max(lo - b)))?;
        Some(format!(
            "{} of the reference's moves run at speeds outside {:.4}..{:.4} mm/s (the {:.4}..{:.4} mm/s the parameters were learned at, widened by {MARGIN} x the fastest; the farthest {:.4} mm/s): \
             the split between r.v and r.sign_v (and u.visc and u.sign_v) is pinned by the training's accelerations only (basis.excitation's weakest combination), \
             so the error grows with the distance from the trained speeds (measured on the shipped axis: 2.07x the training RMS e_z at 3x the speed); \
             learn on a reference with the speeds to be played (e.g. moves at two speeds), or learn on this one",
            out.len(),
            (lo - m).max(0.0),
            hi + m,
            lo,
            hi,
            worst
        ))
    }
}
