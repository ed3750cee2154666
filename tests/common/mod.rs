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
