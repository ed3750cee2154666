//! Eigenvalues with a bounded amount of work.
//!
//! nalgebra's `complex_eigenvalues()` runs the Francis double-shift QR
//! iteration with no iteration limit, and that iteration is known to stall
//! on matrices whose spectrum is symmetric about the origin: the companion
//! matrix of `z^6 - 0.5` (six roots evenly spaced on a circle) never
//! deflates and milc hung at 100 % CPU (issue 15). The standard remedy
//! (Golub & Van Loan, *Matrix Computations*, 4th ed., Sec. 7.5.7,
//! "exceptional shifts") is to break the symmetry; here it is done from the
//! outside, by a bounded retry on `A + sigma I` whose eigenvalues are those
//! of `A` moved by `sigma`, after Parlett-Reinsch balancing (Sec. 7.5.7 too)
//! which improves the accuracy of the computed eigenvalues. Every attempt is
//! capped (`MAX_SWEEPS_PER_ORDER * n` QR steps), so the total work is
//! bounded; when no attempt converges the caller gets an error, not a hang.

use nalgebra::{Complex, DMatrix};

use crate::error::{Error, Result};

/// QR iterations allowed per eigenvalue and attempt: LAPACK's `dhseqr`
/// allows 30 per eigenvalue (`ITMAX = 30 * max(10, n)`); we keep its figure.
const MAX_SWEEPS_PER_ORDER: usize = 30;

/// Shifts tried after the plain attempt, as fractions of the matrix's size
/// `||A||_inf`: irrational-looking values, so that no shifted spectrum is
/// symmetric again by accident.
const SHIFTS: [f64; 4] = [
    0.3141592653589793,
    -0.2718281828459045,
    0.5772156649,
    -0.6180339887,
];

/// The eigenvalues of a square matrix (not sorted), with a bounded number
/// of QR iterations; an error when none of the attempts converged.
pub fn eigenvalues(a: &DMatrix<f64>) -> Result<Vec<Complex<f64>>> {
    let n = a.nrows();
    if n != a.ncols() {
        return Err(Error::Numeric(format!(
            "eigenvalues of a {}x{} matrix: it must be square",
            n,
            a.ncols()
        )));
    }
    if n == 0 {
        return Ok(vec![]);
    }
    if a.iter().any(|x| !x.is_finite()) {
        return Err(Error::Numeric(
            "eigenvalues: the matrix has a non-finite entry".into(),
        ));
    }
    let mut b = a.clone();
    // Balancing is a diagonal similarity: the eigenvalues are unchanged.
    nalgebra::linalg::balancing::balance_parlett_reinsch(&mut b);
    let size = b
        .iter()
        .fold(0.0f64, |m, x| m.max(x.abs()))
        .max(f64::MIN_POSITIVE);
    let max_iter = MAX_SWEEPS_PER_ORDER * n.max(10);
    for sigma in std::iter::once(0.0).chain(SHIFTS.iter().map(|s| s * size)) {
        let mut m = b.clone();
        for i in 0..n {
            m[(i, i)] += sigma;
        }
        if let Some(schur) = nalgebra::Schur::try_new(m, f64::EPSILON, max_iter) {
            let ev: Vec<Complex<f64>> = schur
                .complex_eigenvalues()
                .iter()
                .map(|z| z - sigma)
                .collect();
            if ev.iter().all(|z| z.re.is_finite() && z.im.is_finite()) {
                return Ok(ev);
            }
        }
    }
    Err(Error::Numeric(format!(
        "the QR iteration for the eigenvalues of a {n}x{n} matrix did not converge within {} attempts of {max_iter} iterations",
        SHIFTS.len() + 1
    )))
}
