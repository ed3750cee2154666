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
pub fn initial_feedforward(
    method: crate::io::config::Method,
    blocks: &crate::plant::Blocks,
    reference: &crate::io::Reference,
) -> Result<crate::io::Feedforward> {
    let r = match method {
        crate::io::config::Method::Dilc => reference.r_d.clone(),
        crate::io::config::Method::Milc => inverse_reference(&blocks.pz, &reference.r_d)?,
    };
    Ok(crate::io::Feedforward {
        ts: reference.ts,
        r_d: reference.r_d.clone(),
        u: vec![0.0; r.len()],
        r,
    })
}

/// The SPEC's accuracy of the initial reference: `P_z r_0` reproduces `r_d`
/// with an RMS error below this fraction of the reference's span.
pub const INVERSE_TOLERANCE: f64 = 1e-6;

/// How well `P_z r_0` reproduces `r_d` (the model's zero initial state, as
/// in the update).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct InverseAccuracy {
    /// RMS(P_z r_0 - r_d), mm.
    pub rms_error_mm: f64,
    /// max(r_d) - min(r_d), mm.
    pub span_mm: f64,
}

impl InverseAccuracy {
    /// The RMS error of `P_z r_0` against `r_d`.
    pub fn of(pz: &StateSpace, r_0: &[f64], r_d: &[f64]) -> Self {
        let back = pz.forced_response(&[r_0]).remove(0);
        let err: Vec<f64> = back.iter().zip(r_d).map(|(a, b)| a - b).collect();
        let (lo, hi) = r_d
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
                (l.min(v), h.max(v))
            });
        InverseAccuracy {
            rms_error_mm: crate::metrics::rms(&err),
            span_mm: if r_d.is_empty() { 0.0 } else { hi - lo },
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

/// [`initial_feedforward`], checked: for MILC, refuse (exit 2) an `r_0`
/// whose `P_z r_0` misses `r_d` by more than [`INVERSE_TOLERANCE`] of the
/// span, with the figure and the usual causes. The norm-optimal inverse
/// reproduces any `r_d` that the model can follow from its zero initial
/// state (to ~1e-10 um on the shipped axis); it misses when that state is
/// wrong: a reference that does not start at rest at 0 mm (a part program
/// in absolute coordinates), or that starts moving in its first samples.
/// (A motion that ends in the last sample is reproduced, at the price of a
/// large `r` at the end: the limits, not this check, catch that.)
/// DILC's `r_0 = r_d` has nothing to check (`None`).
pub fn checked_initial_feedforward(
    method: crate::io::config::Method,
    blocks: &crate::plant::Blocks,
    reference: &crate::io::Reference,
    reference_path: &std::path::Path,
) -> Result<(crate::io::Feedforward, Option<InverseAccuracy>)> {
    let ff = initial_feedforward(method, blocks, reference)?;
    if method == crate::io::config::Method::Dilc {
        return Ok((ff, None));
    }
    let acc = InverseAccuracy::of(&blocks.pz, &ff.r, &ff.r_d);
    if !acc.passes() {
        let um = crate::metrics::UM_PER_MM;
        return Err(Error::Usage(format!(
            "{}: the initial reference misses: RMS(P_z r_0 - r_d) = {:.3e} um is {:.1e} of the reference's span {:.6} mm (must be <= {:.0e}); nothing was written. \
             The model starts from rest at 0 mm: let r_d start at rest at 0 mm (shift a part program's absolute positions by their start), \
             with a lead-in before the motion (`milc trajectory` makes one)",
            reference_path.display(),
            acc.rms_error_mm * um,
            acc.relative(),
            acc.span_mm,
            INVERSE_TOLERANCE
        )));
    }
    Ok((ff, Some(acc)))
}
