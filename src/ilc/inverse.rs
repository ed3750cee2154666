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
    method: crate::ilc::Method,
    blocks: &crate::plant::Blocks,
    reference: &crate::io::Reference,
) -> Result<crate::io::Feedforward> {
    let r = match method {
        crate::ilc::Method::Dilc => reference.r_d.clone(),
        crate::ilc::Method::Milc => inverse_reference(&blocks.pz, &reference.r_d)?,
    };
    Ok(crate::io::Feedforward {
        ts: reference.ts,
        r_d: reference.r_d.clone(),
        u: vec![0.0; r.len()],
        r,
    })
}

/// `RMS(P_z r_0 - r_d)`, um: how well the first feedforward's `r_0`
/// inverts `P_z` (SPEC: at most 1e-6 of the move's span). For DILC
/// (`r_0 = r_d`) this is `P_z`'s own error on `r_d`.
pub fn inverse_residual_rms_um(blocks: &crate::plant::Blocks, ff: &crate::io::Feedforward) -> f64 {
    let back = blocks.pz.forced_response(&[&ff.r]).remove(0);
    let err: Vec<f64> = back.iter().zip(&ff.r_d).map(|(a, b)| a - b).collect();
    crate::metrics::rms(&err) * crate::metrics::UM_PER_MM
}
