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

// ---- CLI fixtures (tests/cli.rs, tests/bad_input.rs) ----

use std::collections::BTreeMap;
use std::path::Path;

use milc::io::{AxisConfig, Feedforward, Reference, Trial};
use milc::plant::Blocks;

/// The `milc` binary under test.
pub fn milc_cmd() -> assert_cmd::Command {
    assert_cmd::Command::cargo_bin("milc").expect("the milc binary")
}

/// Every file of a folder (name -> bytes), recursively: compared before and
/// after a command to show it created, changed or removed nothing.
pub fn snapshot(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    fn walk(base: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                let name = p.strip_prefix(base).unwrap().display().to_string();
                out.insert(name, std::fs::read(&p).unwrap());
            }
        }
    }
    walk(dir, dir, &mut out);
    out
}

/// Play `ff` on the nominal linear axis of `cfg`: `H_M` of eq. (27) maps
/// `[u; r]` to `[y_m - r; y_t]` from zero initial state.
pub fn play_linear(cfg: &AxisConfig, ff: &Feedforward) -> Trial {
    let b = Blocks::from_config(cfg).unwrap();
    let h = milc::ilc::model::milc_model(&b).unwrap();
    let y = h.forced_response(&[&ff.u, &ff.r]);
    let y_m: Vec<f64> = y[0].iter().zip(&ff.r).map(|(e, r)| e + r).collect();
    Trial {
        ts: ff.ts,
        r_d: ff.r_d.clone(),
        r: ff.r.clone(),
        u: ff.u.clone(),
        y_m,
        y_t: y[1].clone(),
        u_c: None,
        tau: None,
    }
}

/// A short reference at the config's rate: a raised-cosine move of 2 mm
/// out and back over `n` samples.
pub fn short_reference(cfg: &AxisConfig, n: usize) -> Reference {
    Reference {
        ts: cfg.ts(),
        r_d: raised_cosine(n, 2.0),
    }
}

/// A folder with `axis.toml` (the shipped axis plus `extra` TOML),
/// `ref.csv`, `ff_00.csv` (from `milc init`'s library route) and
/// `trial_00.csv` (ff_00 played on the nominal linear axis), N = 400.
pub fn fixture(extra: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(root().join("configs/axis_x.toml")).unwrap() + extra;
    let cfg_path = dir.path().join("axis.toml");
    std::fs::write(&cfg_path, &text).unwrap();
    let cfg = AxisConfig::parse(&text, &cfg_path).unwrap();
    let reference = short_reference(&cfg, 400);
    let b = Blocks::from_config(&cfg).unwrap();
    let ff = milc::ilc::inverse::initial_feedforward(cfg.learning.method, &b, &reference).unwrap();
    let trial = play_linear(&cfg, &ff);
    std::fs::write(dir.path().join("ref.csv"), reference.to_csv()).unwrap();
    std::fs::write(dir.path().join("ff_00.csv"), ff.to_csv()).unwrap();
    std::fs::write(dir.path().join("trial_00.csv"), trial.to_csv()).unwrap();
    dir
}

/// `milc learn` in `dir` with relative paths (so outputs are byte-comparable across folders).
pub fn learn_in(dir: &Path, args: &[&str]) -> assert_cmd::assert::Assert {
    let mut c = milc_cmd();
    c.current_dir(dir).arg("learn").args(args);
    c.assert()
}

/// No `.milc-*.tmp` left anywhere in `dir`.
pub fn assert_no_temp_files(dir: &Path) {
    for name in snapshot(dir).keys() {
        assert!(
            !name.contains(".milc-"),
            "temporary file left behind: {name}"
        );
    }
}
