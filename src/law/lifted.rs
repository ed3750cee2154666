//! The dense lifted update of eqs. (7)-(8): `H` as the `(pN) x (mN)`
//! block-Toeplitz matrix of eq. (2), `X = H^T W_q H + W_s + W_r`, Cholesky.
//! O(N^3) time and O(N^2) memory: for small `N` and for checking the
//! Riccati route.

use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

use crate::error::{Error, Result};
use crate::law::model::Weights;
use crate::law::update::{check_signals, cost, Solution};
use crate::lti::StateSpace;

/// The lifted solver: `H`, the weights and the factor of `X`.
#[derive(Debug, Clone)]
pub struct LiftedSolver {
    n: usize,
    m: usize,
    p: usize,
    h: DMatrix<f64>,
    w: Weights,
    chol: Cholesky<f64, Dyn>,
}

/// Per-sample diagonal of a weight: `blockdiag(w_i I_N)`.
fn diag(w: &[f64], n: usize) -> DVector<f64> {
    DVector::from_fn(w.len() * n, |i, _| w[i / n])
}

/// `X = H^T W_q H + W_s + W_r` (the normal matrix of eq. 5).
pub fn normal_matrix(h: &DMatrix<f64>, w: &Weights, n: usize) -> DMatrix<f64> {
    let q = diag(&w.q, n);
    let mut qh = h.clone();
    for (i, mut row) in qh.row_iter_mut().enumerate() {
        row *= q[i];
    }
    // `transpose * qh` goes through the blocked GEMM; `tr_mul` would not.
    let mut x = h.transpose() * &qh;
    let rs = diag(&w.r, n) + diag(&w.s, n);
    for i in 0..x.nrows() {
        x[(i, i)] += rs[i];
    }
    x
}

impl LiftedSolver {
    pub fn new(sys: &StateSpace, w: &Weights, n: usize) -> Result<Self> {
        crate::law::budget::check_lifted(
            sys.n_inputs(),
            sys.n_outputs(),
            n,
            "the lifted solver",
            "Use --solver riccati (the default): O(N) time and memory, the same minimiser of eq. (5).",
        )?;
        let h = sys.lifted(n);
        let x = normal_matrix(&h, w, n);
        let chol = Cholesky::new(x).ok_or_else(|| {
            Error::Numeric(
                "H^T W_q H + W_s + W_r is not positive definite (w_s or w_r must be positive)"
                    .into(),
            )
        })?;
        Ok(LiftedSolver {
            n,
            m: sys.n_inputs(),
            p: sys.n_outputs(),
            h,
            w: w.clone(),
            chol,
        })
    }

    pub fn horizon(&self) -> usize {
        self.n
    }

    /// `Delta = X^{-1} (H^T W_q e - W_s f)`, the minimiser of eq. (5) written
    /// for the change (same as eqs. 7-8, fewer cancellations).
    pub fn solve(&self, f: &[&[f64]], e: &[&[f64]]) -> Result<Solution> {
        let (n, m, p) = (self.n, self.m, self.p);
        check_signals(f, e, m, p, n)?;
        let fv = DVector::from_iterator(m * n, f.iter().flat_map(|s| s.iter().copied()));
        let ev = DVector::from_iterator(p * n, e.iter().flat_map(|s| s.iter().copied()));
        let qe = ev.component_mul(&diag(&self.w.q, n));
        let rhs = self.h.tr_mul(&qe) - fv.component_mul(&diag(&self.w.s, n));
        let mut dv = self.chol.solve(&rhs);
        // Two steps of iterative refinement: X is ill conditioned at the
        // paper's weights (cond ~ 1e12), and the residual, computed from H
        // (never from the factor), restores most of the lost digits.
        let rs = diag(&self.w.r, n) + diag(&self.w.s, n);
        let qd = diag(&self.w.q, n);
        for _ in 0..2 {
            let xd = self.h.tr_mul(&(&self.h * &dv).component_mul(&qd)) + dv.component_mul(&rs);
            dv += self.chol.solve(&(&rhs - xd));
        }
        let ep = &ev - &self.h * &dv;
        let split = |v: &DVector<f64>, k: usize| -> Vec<Vec<f64>> {
            (0..k)
                .map(|i| v.rows(i * n, n).iter().copied().collect())
                .collect()
        };
        let delta = split(&dv, m);
        let f_next = split(&(&fv + &dv), m);
        let e_pred = split(&ep, p);
        let j = cost(&self.w, &e_pred, &delta, &f_next);
        Ok(Solution {
            f_next,
            delta,
            e_pred,
            cost: j,
        })
    }

    /// The learning matrices `L_u`, `L_e` of eqs. (7)-(8).
    pub fn learning_matrices(&self) -> (DMatrix<f64>, DMatrix<f64>) {
        let n = self.n;
        let q = diag(&self.w.q, n);
        let mut qh = self.h.clone();
        for (i, mut row) in qh.row_iter_mut().enumerate() {
            row *= q[i];
        }
        let hqh = self.h.tr_mul(&qh);
        let mut lu_rhs = hqh;
        let r = diag(&self.w.r, n);
        for i in 0..lu_rhs.nrows() {
            lu_rhs[(i, i)] += r[i];
        }
        let lu = self.chol.solve(&lu_rhs);
        let le = self.chol.solve(&qh.transpose());
        (lu, le)
    }

    /// The lifted `H`.
    pub fn h(&self) -> &DMatrix<f64> {
        &self.h
    }
}

/// Refuse a dense contraction factor for `n` samples that would not fit in
/// memory ([`crate::law::budget::check_lifted`]), before anything is allocated.
pub fn check_contraction_size(sys: &StateSpace, n: usize) -> Result<()> {
    crate::law::budget::check_lifted(
        sys.n_inputs(),
        sys.n_outputs(),
        n,
        "the contraction factor of Theorem 2 (dense)",
        "Check it on fewer samples (build-model --samples 400: the factor hardly depends on N).",
    )
    .map(|_| ())
}

/// Theorem 2's contraction factor `||L_u - L_e H||_2 = ||X^{-1} W_r||_2`
/// (eq. 36) for `n` samples. For `W_r = w_r I` it is `w_r / lambda_min(X)`
/// (eq. 37); for per-channel `w_r` it is computed (largest singular value).
///
/// The computation is dense, O((m N)^3) time and O((p N)(m N)) memory, so
/// its cost is checked against the machine's memory *before* anything is
/// allocated ([`crate::law::budget`]; `--samples 18446744073709551615` overflowed
/// the allocator, issue 15).
pub fn contraction_factor(sys: &StateSpace, w: &Weights, n: usize) -> Result<f64> {
    check_contraction_size(sys, n)?;
    let h = sys.lifted(n);
    let x = normal_matrix(&h, w, n);
    let r0 = w.r[0];
    if w.r.iter().all(|&r| r == r0) {
        // Symmetric QR with a bounded iteration count (LAPACK's 30 per eigenvalue).
        let dim = x.nrows();
        let eig = nalgebra::SymmetricEigen::try_new(x, f64::EPSILON, 30 * dim.max(10))
            .ok_or_else(|| {
                Error::Numeric(format!(
                    "the eigenvalues of X ({dim}x{dim}) did not converge"
                ))
            })?
            .eigenvalues;
        let lmin = eig.iter().copied().fold(f64::INFINITY, f64::min);
        if !(lmin > 0.0) {
            return Err(Error::Numeric("X is not positive definite".into()));
        }
        Ok(r0 / lmin)
    } else {
        let chol =
            Cholesky::new(x).ok_or_else(|| Error::Numeric("X is not positive definite".into()))?;
        let rd = DMatrix::from_diagonal(&diag(&w.r, n));
        let m = chol.solve(&rd);
        let sv = m.singular_values();
        Ok(sv.iter().copied().fold(0.0, f64::max))
    }
}
