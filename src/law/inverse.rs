//! The MILC initial reference `r_0 = P_z^{-1} r_d` (Section 4.1, Step 1).
//!
//! The sampled `P_z` is non-minimum phase (a zero near z = -5.6 on the
//! shipped axis), so its causal inverse is unstable. milc computes the
//! inverse offline and noncausally as a norm-optimal inverse: the `r` that
//! minimises `||r_d - P_z r||^2 + eps ||r - r_d||^2` over the whole trial,
//! with the Riccati solver of the update (a SISO problem with `W_q = 1`,
//! `W_r = eps`, `W_s = 0`, started from `f_j = r_d`). `eps` is tiny relative
//! to `|P_z|^2`, so `P_z r_0` reproduces `r_d` to far better than the SPEC's
//! 1e-6 of the span.
//!
//! The regularisation weighs the departure from `r_d`, not the size of `r`:
//! the non-minimum-phase zero `z_0` (near -5.6) lets an input
//! `c z_0^(k - N)`, which grows towards the trial's end, pass `P_z` almost
//! unseen, so a weight on `||r||` would spend it to pull the last samples of
//! a move that ends away from its start towards 0 (a 16 mm burst in the last
//! four samples of a 0 -> 20 mm move, whatever its dwell). Near `r_d` there
//! is nothing to gain from it.

use crate::error::{Error, Result};
use crate::law::model::Weights;
use crate::law::riccati::RiccatiSolver;
use crate::lti::StateSpace;

/// Regularisation of the inverse, relative to `|P_z|^2` at DC (= 1).
pub const INVERSE_EPS: f64 = 1e-14;

/// `r_0` with `P_z r_0 ~= r_d` (noncausal, norm-optimal), `P_z` from a
/// zero state: the update of eq. (9) from `f_j = r_d`, whose error is
/// `e_j = r_d - P_z r_d`, with `W_r = eps` on `r_0 - r_d`.
pub fn inverse_reference(pz: &StateSpace, r_d: &[f64]) -> Result<Vec<f64>> {
    if pz.n_inputs() != 1 || pz.n_outputs() != 1 {
        return Err(Error::Model("P_z must be SISO".into()));
    }
    let w = Weights {
        q: vec![1.0],
        r: vec![INVERSE_EPS],
        s: vec![0.0],
    };
    let n = r_d.len();
    let lag = pz.forced_response(&[r_d]).remove(0);
    let e: Vec<f64> = r_d.iter().zip(&lag).map(|(a, b)| a - b).collect();
    let solver = RiccatiSolver::new(pz, &w, n)?;
    let sol = solver.solve(&[r_d], &[&e])?;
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
    method: crate::law::Method,
    blocks: &crate::plant::Blocks,
    reference: &crate::io::Reference,
) -> Result<crate::io::Feedforward> {
    let p0 = origin(&reference.r_d);
    let r = match method {
        crate::law::Method::Dilc => reference.r_d.clone(),
        crate::law::Method::Milc => {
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
/// the move itself (a safety net: with the regularisation on `r_0 - r_d`
/// none is known to reach it).
pub const MAX_INVERSE_EXCURSION: f64 = 0.05;

/// Largest last step of a reference, as a share of its largest step, that
/// counts as ending at rest. A reference cut during its motion ends at tens
/// of per cent; a sampled raised cosine whose last sample lies one step
/// before its rest (the SPEC's reference vectors, `tests/data/reference`)
/// at 1.2 %: 5 % separates them with room on both sides.
pub const END_REST_SHARE: f64 = 0.05;

/// Refuse a reference that does not start at rest, or does not end at
/// rest: the model's zero state is the axis at rest at `r_d(0)`, and after
/// the trial the drive holds the last `r` (a reference cut at full speed
/// would stop the axis in one sample). "At rest" is the first step within
/// 1 % of the largest step, the last within [`END_REST_SHARE`] (a smooth
/// start or end, such as a raised cosine's or an S-curve's, passes; a
/// reference cut in the middle of a motion does not). No dwell is
/// required: the inverse takes the move's end as it comes (see
/// [`inverse_reference`]).
pub fn check_reference_rest(r_d: &[f64], ts: f64, path: &std::path::Path) -> Result<()> {
    if r_d.len() < 2 {
        return Ok(());
    }
    let steps: Vec<f64> = r_d.windows(2).map(|w| (w[1] - w[0]).abs()).collect();
    let max = steps.iter().cloned().fold(0.0, f64::max);
    let last = steps[steps.len() - 1];
    if max > 0.0 && steps[0] > 0.01 * max {
        return Err(Error::Usage(format!(
            "{}: r_d moves at its first sample ({:.6} mm/s, {:.1} % of its top speed): the axis must start at rest \
             at r_d(0) (milc learns and inverts in deviation from that state); begin the reference with a lead-in \
             at rest (milc trajectory --lead-in)",
            path.display(),
            steps[0] / ts,
            100.0 * steps[0] / max
        )));
    }
    if max > 0.0 && last > END_REST_SHARE * max {
        return Err(Error::Usage(format!(
            "{}: r_d moves at its last sample ({:.6} mm/s, {:.1} % of its top speed): the axis must end at rest \
             (after the trial the drive holds the last r); end the reference with a rest (milc trajectory --tail)",
            path.display(),
            last / ts,
            100.0 * last / max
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
            "{}: the first feedforward would depart from r_d by {dev:.4} mm ({:.1} % of the {span:.4} mm move) at sample {k} of {}: \
             the noncausal inverse P_z^-1 has no room for its tails at the trial's edges. The reference needs {dwell} \
             (milc trajectory --lead-in and --tail)",
            path.display(),
            100.0 * dev / span,
            ff.len()
        )));
    }
    Ok(())
}

/// The SPEC's accuracy of the initial reference: `P_z r_0` reproduces `r_d`
/// with an RMS error below this fraction of the reference's span.
pub const INVERSE_TOLERANCE: f64 = 1e-6;

/// How well `P_z r_0` reproduces `r_d`, in deviation from the starting
/// state `p_0 = r_d(0)` as the inverse was taken:
/// `RMS(P_z (r_0 - p_0) - (r_d - p_0))` against the move's span.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct InverseAccuracy {
    /// RMS(P_z r_0 - r_d), mm.
    pub rms_error_mm: f64,
    /// max(r_d) - min(r_d), mm.
    pub span_mm: f64,
}

impl InverseAccuracy {
    pub fn of(blocks: &crate::plant::Blocks, ff: &crate::io::Feedforward) -> Self {
        let p0 = origin(&ff.r_d);
        let dev: Vec<f64> = ff.r.iter().map(|v| v - p0).collect();
        let back = blocks.pz.forced_response(&[&dev]).remove(0);
        let err: Vec<f64> = back.iter().zip(&ff.r_d).map(|(a, b)| a + p0 - b).collect();
        let (lo, hi) = ff
            .r_d
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
                (l.min(v), h.max(v))
            });
        InverseAccuracy {
            rms_error_mm: crate::metrics::rms(&err),
            span_mm: if ff.r_d.is_empty() { 0.0 } else { hi - lo },
        }
    }

    /// The RMS error as a fraction of the span (infinite for a reference
    /// that does not move but is not reproduced exactly).
    pub fn relative(&self) -> f64 {
        if self.rms_error_mm == 0.0 {
            0.0
        } else {
            self.rms_error_mm / self.span_mm
        }
    }

    /// The SPEC's criterion: RMS error <= 1e-6 of the span. A NaN fails.
    pub fn passes(&self) -> bool {
        self.relative() <= INVERSE_TOLERANCE
    }
}

/// Refuse (exit 2) a MILC `r_0` whose `P_z r_0` misses `r_d` by more than
/// [`INVERSE_TOLERANCE`] of the span (SPEC), with the figure and the usual
/// causes. The norm-optimal inverse reproduces any `r_d` that `P_z` can
/// follow from rest (to ~1e-10 um on the shipped axis); it misses where it
/// cannot: a zero near the unit circle leaves tails longer than the
/// trial's rests, or the regularisation `eps` outweighs a `|P_z|^2` that is
/// tiny in the band where `r_d` has its content (a deep anti-resonance).
/// Call it on the inverse itself, before `[limits]` move `r_0`.
pub fn check_inverse_accuracy(
    blocks: &crate::plant::Blocks,
    ff: &crate::io::Feedforward,
    path: &std::path::Path,
) -> Result<InverseAccuracy> {
    let acc = InverseAccuracy::of(blocks, ff);
    if !acc.passes() {
        let um = crate::metrics::UM_PER_MM;
        return Err(Error::Usage(format!(
            "{}: the initial reference misses: RMS(P_z r_0 - r_d) = {:.3e} um is {:.1e} of the move's span {:.6} mm (SPEC: <= {:.0e}); nothing was written. \
             P_z cannot reproduce this r_d from rest: give the reference a longer lead-in at rest before the motion and a longer dwell after it \
             (milc trajectory --lead-in, --tail), check that r_d has no content where P_z's gain vanishes (an anti-resonance), \
             or start with DILC (r_0 = r_d)",
            path.display(),
            acc.rms_error_mm * um,
            acc.relative(),
            acc.span_mm,
            INVERSE_TOLERANCE
        )));
    }
    Ok(acc)
}

/// `RMS(P_z (r_0 - p_0) - (r_d - p_0))`, um: how well the first feedforward's `r_0`
/// inverts `P_z` (SPEC: at most 1e-6 of the move's span). For DILC
/// (`r_0 = r_d`) this is `P_z`'s own error on `r_d`.
pub fn inverse_residual_rms_um(blocks: &crate::plant::Blocks, ff: &crate::io::Feedforward) -> f64 {
    InverseAccuracy::of(blocks, ff).rms_error_mm * crate::metrics::UM_PER_MM
}
