//! Shared test helpers: paths to the shipped files and `../shared/`.

use std::path::PathBuf;

/// The crate root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `../shared/` beside the checkout (CI lays a copy there).
pub fn shared() -> PathBuf {
    root().join("..").join("shared")
}

/// The shipped axis configuration.
pub fn axis_x() -> milc::io::AxisConfig {
    milc::io::AxisConfig::load(&root().join("configs/axis_x.toml")).expect("configs/axis_x.toml")
}

/// Relative difference `||a - b|| / ||b||` of two signals.
pub fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let num: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt();
    let den: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    num / den.max(f64::MIN_POSITIVE)
}

pub fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

pub fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

use milc::lti::StateSpace;
use nalgebra::DMatrix;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// A seeded random number generator for repeatable tests.
pub fn rng(seed: u64) -> StdRng {
    StdRng::seed_from_u64(seed)
}

/// A random stable discrete system: `A` scaled to spectral radius `rho`,
/// `B`, `C`, `D` uniform in [-1, 1] (so `D != 0`).
pub fn random_stable(rng: &mut StdRng, n: usize, m: usize, p: usize, rho: f64) -> StateSpace {
    let mut u = |r: usize, c: usize| DMatrix::from_fn(r, c, |_, _| rng.random_range(-1.0..1.0));
    let mut a = u(n, n);
    let sr = a
        .complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max);
    a *= rho / sr;
    let (b, c, d) = (u(n, m), u(p, n), u(p, m));
    StateSpace::new(a, b, c, d, Some(1e-3)).unwrap()
}

/// A raised-cosine move out and back over `n` samples, amplitude `amp` mm.
pub fn raised_cosine(n: usize, amp: f64) -> Vec<f64> {
    (0..n)
        .map(|k| 0.5 * amp * (1.0 - (2.0 * std::f64::consts::PI * k as f64 / n as f64).cos()))
        .collect()
}
