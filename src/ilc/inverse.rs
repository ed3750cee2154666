//! The MILC initial reference `r_0 = P_z^{-1} r_d` (Section 4.1, Step 1).
//!
//! The sampled `P_z` is non-minimum phase (a zero near z = -5.6 on the
//! shipped axis), so its causal inverse is unstable. milc computes the
//! inverse offline and noncausally as a norm-optimal inverse: the `r` that
//! minimises `||r_d - P_z r||^2 + eps ||r||^2` over the whole trial, with the
//! Riccati solver of the update (a SISO problem with `W_q = 1`, `W_r = 0`,
//! `W_s = eps`). `eps` is tiny relative to `|P_z|^2`, so `P_z r_0`
//! reproduces `r_d` to far better than the SPEC's 1e-6 of the span.

use super::model::Weights;
use super::riccati::RiccatiSolver;
use crate::error::{Error, Result};
use crate::lti::StateSpace;

/// Regularisation of the inverse, relative to `|P_z|^2` at DC (= 1).
pub const INVERSE_EPS: f64 = 1e-14;

/// `r_0` with `P_z r_0 ~= r_d` (noncausal, norm-optimal).
pub fn inverse_reference(pz: &StateSpace, r_d: &[f64]) -> Result<Vec<f64>> {
    if pz.n_inputs() != 1 || pz.n_outputs() != 1 {
        return Err(Error::Model("P_z must be SISO".into()));
    }
    let w = Weights {
        q: vec![1.0],
        r: vec![0.0],
        s: vec![INVERSE_EPS],
    };
    let n = r_d.len();
    let zero = vec![0.0; n];
    let solver = RiccatiSolver::new(pz, &w, n)?;
    let sol = solver.solve(&[&zero], &[r_d])?;
    Ok(sol.f_next.into_iter().next().unwrap_or_default())
}

/// The first feedforward `ff_00` for a reference: `u_0 = 0`, and
/// `r_0 = r_d` (DILC) or `r_0 = P_z^{-1} r_d` (MILC).
///
/// The model starts from a zero state; a machine starts at rest wherever it
/// stands, `r_d(0)`. The inverse is therefore taken in deviation from that
/// state, `r_0 = p_0 + P_z^{-1} (r_d - p_0)` with `p_0 = r_d(0)`, which is
/// exact because `P_z` has DC gain 1 (a table at rest sits on the motor).
/// Taken in absolute coordinates, a move from 100 to 120 mm would ask the
/// zero-state model for a 100 mm step at `t = 0` (`r` of 9 m in the first
/// samples).
pub fn initial_feedforward(
    method: crate::ilc::Method,
    blocks: &crate::plant::Blocks,
    reference: &crate::io::Reference,
) -> Result<crate::io::Feedforward> {
    let p0 = origin(&reference.r_d);
    let r = match method {
        crate::ilc::Method::Dilc => reference.r_d.clone(),
        crate::ilc::Method::Milc => {
            let dev: Vec<f64> = reference.r_d.iter().map(|v| v - p0).collect();
            let mut r = inverse_reference(&blocks.pz, &dev)?;
            r.iter_mut().for_each(|v| *v += p0);
            r
        }
    };
    Ok(crate::io::Feedforward {
        ts: reference.ts,
        r_d: reference.r_d.clone(),
        u: vec![0.0; r.len()],
        r,
    })
}

/// The starting state's position `p_0 = r_d(0)`: the axis is at rest there
/// before the trial, and milc learns and inverts in deviation from it.
pub fn origin(r_d: &[f64]) -> f64 {
    r_d.first().copied().unwrap_or(0.0)
}

/// Samples a reference must stay at rest before and after its motion so
/// that the noncausal inverse `P_z^{-1}` has room for its tails: the
/// inverse's impulse response decays as `|z|^k` for each zero `z` of `P_z`
/// inside the unit circle (after the motion) and as `|z|^{-k}` for each one
/// outside (before it, the non-minimum-phase part). The dwell is the number
/// of samples for the slowest tail to fall to 1e-9, well below the SPEC's
/// 1e-6-of-span accuracy. `None` when a zero lies on the unit circle (to
/// 1e-6): then no dwell is enough.
pub fn required_dwell(pz: &crate::lti::TransferFunction) -> Option<(usize, usize)> {
    let (mut pre, mut post) = (1usize, 1usize);
    for z in pz.zeros() {
        let m = z.norm();
        if (m - 1.0).abs() < 1e-6 {
            return None;
        }
        if m < 1e-12 {
            continue;
        }
        let k = (1e-9f64.ln() / m.min(1.0 / m).ln()).ceil() as usize + 1;
        if m < 1.0 {
            post = post.max(k);
        } else {
            pre = pre.max(k);
        }
    }
    Some((pre, post))
}

/// Largest `|r_0 - r_d|` that [`check_initial_feedforward`] lets pass, as
/// a share of the move's span. On a reference with rest before and after
/// its motion, `r_0 - r_d` is the table's lag corrected by the inverse (um
/// on the shipped axis, well under 1 % of any move); a truncated tail of
/// the noncausal inverse at a trial's edge shows as a burst of the order of
/// the move itself (a 16 mm step on a 20 mm move without a dwell).
pub const MAX_INVERSE_EXCURSION: f64 = 0.05;

/// Refuse a reference that does not start at rest: the model's zero state
/// is the axis at rest at `r_d(0)`. "At rest" is the first step
/// `|r_d(1) - r_d(0)|` within 1 % of the largest step (a smooth start, such
/// as a raised cosine's or an S-curve's, passes; a reference cut in the
/// middle of a motion does not).
pub fn check_reference_rest(r_d: &[f64], ts: f64, path: &std::path::Path) -> Result<()> {
    if r_d.len() < 2 {
        return Ok(());
    }
    let steps: Vec<f64> = r_d.windows(2).map(|w| (w[1] - w[0]).abs()).collect();
    let max = steps.iter().cloned().fold(0.0, f64::max);
    if max > 0.0 && steps[0] > 0.01 * max {
        return Err(Error::Usage(format!(
            "{}: r_d moves at its first sample ({:.6} mm/s, {:.1} % of its top speed): the axis must start at rest              at r_d(0) (milc learns and inverts in deviation from that state); begin the reference with a lead-in              at rest (milc trajectory --lead-in)",
            path.display(),
            steps[0] / ts,
            100.0 * steps[0] / max
        )));
    }
    Ok(())
}

/// Refuse a first feedforward whose `r_0` departs from `r_d` by more than
/// [`MAX_INVERSE_EXCURSION`] of the move: the inverse had no room for its
/// tails (the reference moves up to its first or last samples). The
/// message gives the dwell [`required_dwell`] asks for.
pub fn check_initial_feedforward(
    pz: &crate::lti::TransferFunction,
    ff: &crate::io::Feedforward,
    path: &std::path::Path,
) -> Result<()> {
    let (lo, hi) = ff
        .r_d
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let span = hi - lo;
    let Some((k, dev)) =
        ff.r.iter()
            .zip(&ff.r_d)
            .map(|(r, d)| (r - d).abs())
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(&b.1))
    else {
        return Ok(());
    };
    if span > 0.0 && dev > MAX_INVERSE_EXCURSION * span {
        let dwell = match required_dwell(pz) {
            Some((pre, post)) => format!(
                "at least {pre} samples ({:.3} ms) at rest before the motion and {post} ({:.3} ms) after it",
                pre as f64 * ff.ts * 1e3,
                post as f64 * ff.ts * 1e3
            ),
            None => "a P_z without zeros on the unit circle".into(),
        };
        return Err(Error::Usage(format!(
            "{}: the first feedforward would depart from r_d by {dev:.4} mm ({:.1} % of the {span:.4} mm move) at sample {k} of {}:              the noncausal inverse P_z^-1 has no room for its tails at the trial's edges. The reference needs {dwell}              (milc trajectory --lead-in and --tail)",
            path.display(),
            100.0 * dev / span,
            ff.len()
        )));
    }
    Ok(())
}

/// `RMS(P_z (r_0 - p_0) - (r_d - p_0))`, um: how well the first feedforward's `r_0`
/// inverts `P_z` (SPEC: at most 1e-6 of the move's span). For DILC
/// (`r_0 = r_d`) this is `P_z`'s own error on `r_d`.
pub fn inverse_residual_rms_um(blocks: &crate::plant::Blocks, ff: &crate::io::Feedforward) -> f64 {
    // In deviation from the starting state, as the inverse was taken.
    let p0 = origin(&ff.r_d);
    let dev: Vec<f64> = ff.r.iter().map(|v| v - p0).collect();
    let back = blocks.pz.forced_response(&[&dev]).remove(0);
    let err: Vec<f64> = back.iter().zip(&ff.r_d).map(|(a, b)| a + p0 - b).collect();
    crate::metrics::rms(&err) * crate::metrics::UM_PER_MM
}
