//! Linear time-invariant systems: [`StateSpace`] (with `series`,
//! `parallel`, `feedback`, `append`, stacking, `c2d` by zero-order hold,
//! Markov parameters and the lifted matrix of eq. 2, `forced_response`,
//! `frequency_response`) and [`TransferFunction`] (`tf2ss`, `ss2tf`), plus
//! the polynomial helpers they share.

pub mod eig;
pub mod ss;
pub mod tf;

pub use ss::StateSpace;
pub use tf::TransferFunction;

use nalgebra::{Complex, DMatrix};

/// Roots of a polynomial in descending powers (eigenvalues of its
/// companion matrix, bounded QR: [`eig::eigenvalues`]). Should the
/// iteration not converge, every root is NaN (a result no stability test
/// passes); [`try_roots`] says so as an error.
pub fn roots(p: &[f64]) -> Vec<Complex<f64>> {
    try_roots(p).unwrap_or_else(|_| vec![Complex::new(f64::NAN, f64::NAN); degree(p)])
}

/// Degree of a polynomial in descending powers (leading zeros dropped).
fn degree(p: &[f64]) -> usize {
    let k = p.iter().position(|&x| x != 0.0).unwrap_or(p.len());
    (p.len() - k).saturating_sub(1)
}

/// Roots of a polynomial in descending powers, or the eigenvalue
/// routine's non-convergence.
pub fn try_roots(p: &[f64]) -> crate::error::Result<Vec<Complex<f64>>> {
    let k = p.iter().position(|&x| x != 0.0).unwrap_or(p.len());
    let p = &p[k..];
    if p.len() < 2 {
        return Ok(vec![]);
    }
    let n = p.len() - 1;
    let mut c = DMatrix::zeros(n, n);
    for j in 0..n {
        c[(0, j)] = -p[j + 1] / p[0];
    }
    for i in 1..n {
        c[(i, i - 1)] = 1.0;
    }
    let mut r = eig::eigenvalues(&c)?;
    sort_roots(&mut r);
    Ok(r)
}

/// Monic polynomial (descending powers) with the given roots; conjugate
/// pairs give real coefficients (imaginary rounding is dropped).
pub fn poly_from_roots(r: &[Complex<f64>]) -> Vec<f64> {
    let mut p = vec![Complex::new(1.0, 0.0)];
    for &z in r {
        let mut q = vec![Complex::new(0.0, 0.0); p.len() + 1];
        for (i, &c) in p.iter().enumerate() {
            q[i] += c;
            q[i + 1] -= c * z;
        }
        p = q;
    }
    p.into_iter().map(|c| c.re).collect()
}

/// Horner evaluation of a real polynomial (descending powers) at a complex point.
pub fn polyval(p: &[f64], z: Complex<f64>) -> Complex<f64> {
    p.iter().fold(Complex::new(0.0, 0.0), |acc, &c| acc * z + c)
}

/// Product of two polynomials (descending powers).
pub fn polymul(a: &[f64], b: &[f64]) -> Vec<f64> {
    if a.is_empty() || b.is_empty() {
        return vec![];
    }
    let mut out = vec![0.0; a.len() + b.len() - 1];
    for (i, &x) in a.iter().enumerate() {
        for (j, &y) in b.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}

/// Sort roots by real part, then imaginary part, for stable printing.
pub fn sort_roots(r: &mut [Complex<f64>]) {
    r.sort_by(|a, b| {
        a.re.partial_cmp(&b.re)
            .unwrap_or(std::cmp::Ordering::Equal)
            .then(a.im.partial_cmp(&b.im).unwrap_or(std::cmp::Ordering::Equal))
    });
}

/// Backward difference `v[k] = (y[k] - y[k-1]) / ts`, `v[0] = 0`: the
/// drive's velocity from its sampled position (SPEC physics), with the axis
/// at rest before the first sample. The one difference milc takes (limits,
/// identification).
pub fn backward_difference(y: &[f64], ts: f64) -> Vec<f64> {
    let mut v = vec![0.0; y.len()];
    for k in 1..y.len() {
        v[k] = (y[k] - y[k - 1]) / ts;
    }
    v
}
