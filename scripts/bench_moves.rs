//! The benches' reference (scripts/bench_scale.rs, bench_sparse_qp.rs).

/// 0.2 s raised-cosine moves of 4 mm out and back, repeated over `n` samples.
pub fn moves(n: usize, ts: f64) -> Vec<f64> {
    let period = (0.2 / ts) as usize;
    (0..n)
        .map(|k| {
            let ph = (k % period) as f64 / period as f64;
            2.0 * (1.0 - (2.0 * std::f64::consts::PI * ph).cos())
        })
        .collect()
}
