//! The stationary solution of the gain pass's Riccati recursion (the
//! discrete algebraic Riccati equation, DARE), which the O(N) solver uses to
//! decide where its gains have stopped changing.
//!
//! The gain pass of [`crate::law::riccati`] iterates, backwards from `P_N = 0`,
//!
//! `P <- Q_x + A'PA - (N_x + A'PB) (R_u + B'PB)^{-1} (N_x' + B'PA)`.
//!
//! With `A~ = A - B R_u^{-1} N_x'` and `Q~ = Q_x - N_x R_u^{-1} N_x'` this
//! is, step for step, the standard recursion without cross term,
//! `P <- Q~ + A~'PA~ - A~'PB (R_u + B'PB)^{-1} B'PA~`. (`Q~ >= 0`: it is the
//! Schur complement of the stage-cost matrix `[[Q_x, N_x], [N_x', R_u]] >= 0`.)
//!
//! It is solved by the structure-preserving doubling algorithm (SDA; E. K.-W.
//! Chu, H.-Y. Fan, W.-W. Lin, "A structure-preserving doubling algorithm for
//! continuous-time algebraic Riccati equations", Linear Algebra Appl. 396,
//! 2005, and its discrete form): with `A_0 = A~`, `G_0 = B R_u^{-1} B'`,
//! `H_0 = Q~`,
//!
//! `W = I + G_k H_k`, `A_{k+1} = A_k W^{-1} A_k`,
//! `G_{k+1} = G_k + A_k W^{-1} G_k A_k'`, `H_{k+1} = H_k + A_k' H_k W^{-1} A_k`.
//!
//! `H_k` is exactly the recursion's iterate for a horizon of `2^k` steps
//! (from `P = 0`), so `k` doublings cover `2^k` samples, and the increments
//! shrink quadratically (`A_k` behaves like the closed loop's transition over
//! `2^k` steps). No eigen- or Schur decomposition is needed: only `n x n`
//! solves, a few per doubling.

use nalgebra::DMatrix;

/// Doublings tried before giving up: a horizon of `2^64` samples.
const MAX_DOUBLINGS: usize = 64;

/// The stationary `P` of the recursion above, or `None` if the doubling did
/// not converge (then there is no stationary shortcut: the caller keeps
/// every gain step).
///
/// `qx = C'QC`, `nxm = C'QD` (`n x m`), `ru = D'QD + R + S` (`m x m`, > 0).
pub fn stationary_riccati(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    qx: &DMatrix<f64>,
    nxm: &DMatrix<f64>,
    ru: &DMatrix<f64>,
) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    if n == 0 {
        return Some(DMatrix::zeros(0, 0));
    }
    let ru_chol = ru.clone().cholesky()?;
    // R_u^{-1} N_x' (m x n) and R_u^{-1} B' (m x n).
    let ri_nt = ru_chol.solve(&nxm.transpose());
    let ri_bt = ru_chol.solve(&b.transpose());
    let mut ak = a - b * &ri_nt;
    let sym = |m: DMatrix<f64>| (&m + m.transpose()) * 0.5;
    let mut hk = sym(qx - nxm * &ri_nt);
    let mut gk = sym(b * &ri_bt);
    let eye = DMatrix::<f64>::identity(n, n);
    for _ in 0..MAX_DOUBLINGS {
        let w = (&eye + &gk * &hk).lu();
        let wi_a = w.solve(&ak)?;
        let wi_g = w.solve(&gk)?;
        let dh = sym(ak.tr_mul(&(&hk * &wi_a)));
        let h_next = sym(&hk + &dh);
        gk = sym(&gk + &ak * &wi_g * ak.transpose());
        ak = &ak * &wi_a;
        let scale = h_next.amax();
        if !scale.is_finite() || h_next.iter().any(|v| !v.is_finite()) {
            return None;
        }
        hk = h_next;
        // The increment is the cost still added by doubling the horizon; the
        // next one is of the order of its square (relative), so an increment
        // at rounding level means the fixed point is reached.
        if dh.amax() <= 4.0 * f64::EPSILON * scale || scale == 0.0 {
            return Some(hk);
        }
    }
    None
}
