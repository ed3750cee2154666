//! What `build-model` can claim about a learning model, checked rather
//! than asserted: Theorem 2's contraction factor with the digits that are
//! true and the verdict it supports, and how far from the horizon's end the
//! Riccati gains settle, with a bounded probe.

use nalgebra::DMatrix;

use crate::error::{Error, Result};
use crate::law::lifted::{contraction_factor, normal_matrix};
use crate::law::model::Weights;
use crate::law::riccati::{gain_pass, Settling};
use crate::lti::StateSpace;

/// The longest gain pass the settling probe runs (no gains are stored:
/// O(n^2) memory, O(n^3) time per step). Beyond it the answer is "not
/// within", and a trial that long keeps every gain step.
pub const SETTLING_PROBE_MAX: usize = 1_000_000;

/// What Theorem 2's factor `||L_u - L_e H||_2 = ||X^{-1} W_r||_2` (eq. 36)
/// says about `f_j` for the computed `N`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The factor is below 1 by more than its error: `f_j` converges
    /// monotonically to its fixed point (eq. 34).
    Monotone,
    /// The factor is 1 to the accuracy of the computation (e.g. `w_s = 0`
    /// with a rank-deficient lifted `H`, as MILC's `H_M`): no contraction is
    /// guaranteed. (With `W_s = 0`, `||e_j||_Wq` still never increases.)
    NotGuaranteed,
}

/// Theorem 2's contraction factor, checked.
#[derive(Debug, Clone, PartialEq)]
pub struct Contraction {
    /// `||X^{-1} W_r||_2` for `samples` samples.
    pub factor: f64,
    /// Bound on its relative rounding error (see [`contraction`]).
    pub relative_error: f64,
    /// The provable ceiling `w_r / (w_r + min w_s)` when `W_r = w_r I`
    /// (from `X >= W_r + W_s`); `None` for per-channel `w_r`.
    pub ceiling: Option<f64>,
    pub verdict: Verdict,
    pub samples: usize,
}

impl Contraction {
    /// Significant decimal digits of `factor` that the error bound supports
    /// (1 to 15).
    pub fn true_digits(&self) -> usize {
        let d = -(self.relative_error.max(f64::EPSILON)).log10();
        (d.floor() as i64).clamp(1, 15) as usize
    }
}

/// Theorem 2's factor, computed where possible in a way whose error is
/// known.
///
/// - `W_r = w_r I` and `W_s = w_s I` (scalar weights, the usual case):
///   `X = H'W_qH + (w_r + w_s) I`, so exactly
///   `factor = w_r / (w_r + w_s + sigma_min(W_q^{1/2} H)^2)`. A backward
///   stable SVD gets `sigma_min` to an absolute `~ n eps sigma_max`, and the
///   sum of positive terms keeps it: the relative error of the factor is
///   `2 n eps sigma_min sigma_max / (w_r + w_s + sigma_min^2)` — far better
///   than `w_r / lambda_min(X)` from an eigensolver, whose error is
///   `n eps cond(X)` (1e-4 at the paper's weights, cond ~ 6e11).
/// - Otherwise: eq. (37) or the largest singular value of `X^{-1} W_r`
///   ([`contraction_factor`]), with the relative error `n eps cond(X)`.
///
/// The verdict is [`Verdict::Monotone`] only if `factor (1 + error) < 1`.
pub fn contraction(sys: &StateSpace, w: &Weights, n: usize) -> Result<Contraction> {
    // Dense like the lifted solver: refuse before allocating (issue 15).
    crate::law::lifted::check_contraction_size(sys, n)?;
    // An unstable model's lifted matrix overflows, and an SVD of
    // non-finite numbers does not return (issue 23): refused by name.
    let radius = sys.spectral_radius();
    if !(radius < 1.0) {
        return Err(Error::Usage(format!(
            "the learning model is unstable (largest pole |p| = {radius:.6} >= 1): Theorem 2's contraction factor does not exist for it"
        )));
    }
    let uniform = |v: &[f64]| v.iter().all(|&x| x == v[0]);
    let dim = (sys.n_inputs() * n) as f64;
    let eps = f64::EPSILON;
    let (factor, relative_error) = if uniform(&w.r) && uniform(&w.s) {
        let (r, s) = (w.r[0], w.s[0]);
        let mut qh = sys.lifted(n);
        for (i, mut row) in qh.row_iter_mut().enumerate() {
            row *= w.q[i / n].sqrt();
        }
        let sv = qh.singular_values();
        let (smin, smax) = (sv.min(), sv.max());
        let den = r + s + smin * smin;
        if !(den > 0.0) {
            return Err(Error::Numeric("X is not positive definite".into()));
        }
        (
            r / den,
            2.0 * dim * eps * smin.max(eps * smax) * smax / den + eps,
        )
    } else {
        let x: DMatrix<f64> = normal_matrix(&sys.lifted(n), w, n);
        let eig = x.symmetric_eigenvalues();
        let cond = eig.max() / eig.min().max(f64::MIN_POSITIVE);
        (contraction_factor(sys, w, n)?, dim * eps * cond)
    };
    let ceiling = if uniform(&w.r) {
        let smin = w.s.iter().copied().fold(f64::INFINITY, f64::min);
        Some(w.r[0] / (w.r[0] + smin))
    } else {
        None
    };
    let verdict = if factor * (1.0 + relative_error) < 1.0 {
        Verdict::Monotone
    } else {
        Verdict::NotGuaranteed
    };
    Ok(Contraction {
        factor,
        relative_error,
        ceiling,
        verdict,
        samples: n,
    })
}

/// How many steps from the horizon's end the Riccati gains need before they
/// are stationary (what the O(N) solver stores), probing at most
/// [`SETTLING_PROBE_MAX`] steps without storing any.
pub fn gain_settling(sys: &StateSpace, w: &Weights) -> Result<Settling> {
    gain_pass(
        sys,
        w,
        SETTLING_PROBE_MAX,
        crate::law::riccati::STATIONARY_TOL,
        |_, _| {},
    )
}
