//! Shared test helpers: paths to the shipped files, the reference vectors
//! and the real record, all inside the repository.

use std::path::PathBuf;

/// The crate root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The independent reference vectors (`tests/data/reference/`, see its README).
pub fn reference_dir() -> PathBuf {
    root().join("tests/data/reference")
}

/// The real recorded data (`data/`, with its licence and attribution).
pub fn data_dir() -> PathBuf {
    root().join("data")
}

/// The shipped axis configuration.
pub fn axis_x() -> milc::config::AxisConfig {
    milc::config::AxisConfig::load(&root().join("configs/axis_x.toml"))
        .expect("configs/axis_x.toml")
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

use milc::config::AxisConfig;
use milc::io::{Feedforward, Reference, Trial};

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
    let b = cfg.blocks().unwrap();
    let h = milc::law::model::milc_model(&b).unwrap();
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
    let mut text = std::fs::read_to_string(root().join("configs/axis_x.toml")).unwrap();
    // An `extra` with its own [limits] replaces the shipped one (a TOML
    // table is defined once).
    if extra.contains("[limits]") {
        text = text.split("\n[limits]").next().unwrap().to_string() + "\n";
    }
    let text = text + extra;
    let cfg_path = dir.path().join("axis.toml");
    std::fs::write(&cfg_path, &text).unwrap();
    let cfg = AxisConfig::parse(&text, &cfg_path).unwrap();
    let reference = short_reference(&cfg, 400);
    let b = cfg.blocks().unwrap();
    let ff = milc::law::inverse::initial_feedforward(cfg.learning.method, &b, &reference).unwrap();
    let trial = play_linear(&cfg, &ff);
    std::fs::write(dir.path().join("ref.csv"), reference.to_csv()).unwrap();
    std::fs::write(dir.path().join("ff_00.csv"), ff.to_csv()).unwrap();
    std::fs::write(dir.path().join("trial_00.csv"), trial.to_csv()).unwrap();
    dir
}

/// What a finished command wrote to stderr.
pub fn stderr_of(a: &assert_cmd::assert::Assert) -> String {
    String::from_utf8_lossy(&a.get_output().stderr).into_owned()
}

/// `milc learn` in `dir` with relative paths (so outputs are byte-comparable across folders).
pub fn learn_in(dir: &Path, args: &[&str]) -> assert_cmd::assert::Assert {
    let mut c = milc_cmd();
    c.current_dir(dir).arg("learn").args(args);
    c.assert()
}

/// `milc simulate` arguments playing `ff` on the simulated axis of
/// `axis.toml` into the trial `out` (in the folder the command runs in).
pub fn play_args<'a>(ff: &'a str, out: &'a str) -> [&'a str; 7] {
    ["simulate", "-c", "axis.toml", "--ff", ff, "--out", out]
}

/// `milc init` arguments writing the run of `axis.toml` and `ref.csv` into `out`.
pub fn init_args(out: &str) -> [&str; 7] {
    [
        "init",
        "-c",
        "axis.toml",
        "--reference",
        "ref.csv",
        "--out",
        out,
    ]
}

/// A [`fixture`] run folder with a played pair: `ff_01.csv` + `ff_01.json`
/// learned from `trial_00.csv`, and `trial_01.csv` recorded from `ff_01.csv`.
pub fn run_with_pair() -> tempfile::TempDir {
    let dir = fixture("");
    let d = dir.path();
    learn_in(d, &["trial_00.csv", "--config", "axis.toml"]).success();
    milc_cmd()
        .current_dir(d)
        .args(play_args("ff_01.csv", "trial_01.csv"))
        .assert()
        .success();
    dir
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

// ---------------------------------------------------------------------------
// Identification helpers (issue 4): excitation and closed-loop record
// generators. They live here, not in the product: they are the tests'
// independent route to records with known FRFs (the simulator proper is
// `milc simulate`).
// ---------------------------------------------------------------------------

use milc::plant::{ControllerSection, TwoMassParams};

/// A periodic multisine of `periods` periods of `period` samples, with
/// equal amplitudes on the lines `lines` (DFT bins of one period) and
/// Schroeder phases (low crest factor), scaled to an RMS of `rms`.
pub fn multisine(
    period: usize,
    periods: usize,
    lines: std::ops::RangeInclusive<usize>,
    rms: f64,
) -> Vec<f64> {
    let ks: Vec<usize> = lines.collect();
    let nl = ks.len() as f64;
    let one: Vec<f64> = (0..period)
        .map(|t| {
            ks.iter()
                .enumerate()
                .map(|(i, &k)| {
                    let ph = -std::f64::consts::PI * (i as f64) * (i as f64 + 1.0) / nl;
                    (2.0 * std::f64::consts::PI * k as f64 * t as f64 / period as f64 + ph).cos()
                })
                .sum::<f64>()
        })
        .collect();
    let r = rms_of(&one);
    (0..period * periods)
        .map(|t| one[t % period] * rms / r)
        .collect()
}

fn rms_of(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

/// Gaussian white noise of standard deviation `sd` (Box–Muller), seeded.
pub fn white_noise(n: usize, sd: f64, seed: u64) -> Vec<f64> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let u1: f64 = rng.random::<f64>().max(1e-300);
            let u2: f64 = rng.random::<f64>();
            sd * (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
        })
        .collect()
}

/// Round to the encoder's resolution `q` (0: no quantisation).
pub fn quantise(v: f64, q: f64) -> f64 {
    if q > 0.0 {
        (v / q).round() * q
    } else {
        v
    }
}

/// Measurement imperfections of a simulated record.
#[derive(Debug, Clone, Copy)]
pub struct Imperfections {
    /// Encoder resolutions (motor, table), mm.
    pub q_m: f64,
    pub q_t: f64,
    /// White position noise (motor, table), mm.
    pub n_m: f64,
    pub n_t: f64,
    /// White force disturbance at the plant input, cmd (fed back by the loop).
    pub d: f64,
    pub seed: u64,
}

impl Imperfections {
    pub const NONE: Imperfections = Imperfections {
        q_m: 0.0,
        q_t: 0.0,
        n_m: 0.0,
        n_t: 0.0,
        d: 0.0,
        seed: 0,
    };
}

/// A closed-loop identification record of a two-mass axis: the exact
/// discrete plant (ZOH of eq. 10, force -> `[y_m, y_t]`, via `c2d`), the
/// cascaded loop of eqs. (40)-(41) closed on the *measured* (quantised,
/// noisy) motor position with the backward-difference velocity, reference
/// 0, the excitation `x` added to the force command, a force disturbance
/// at the plant input. Columns as `milc identify` reads them (`tau` = the
/// force command including `x`).
pub fn two_mass_closed_loop_record(
    p: &TwoMassParams,
    ctl: &ControllerSection,
    ts: f64,
    x: &[f64],
    imp: Imperfections,
) -> milc::ident::Record {
    let plant = p.continuous().c2d(ts).expect("c2d");
    let n = x.len();
    let d = white_noise(n, imp.d, imp.seed);
    let nm = white_noise(n, imp.n_m, imp.seed + 1);
    let nt = white_noise(n, imp.n_t, imp.seed + 2);
    let mut s = nalgebra::DVector::<f64>::zeros(4);
    let (mut tau, mut ym, mut yt) = (
        Vec::with_capacity(n),
        Vec::with_capacity(n),
        Vec::with_capacity(n),
    );
    let mut integ = 0.0;
    let mut ym_prev = 0.0;
    for k in 0..n {
        let y = &plant.c * &s;
        let ymk = quantise(y[0] + nm[k], imp.q_m);
        let ytk = quantise(y[1] + nt[k], imp.q_t);
        let u_c = ctl.kpp * (0.0 - ymk);
        let v = (ymk - ym_prev) / ts;
        ym_prev = ymk;
        let e_v = u_c - v;
        integ += ts * e_v;
        let f = ctl.kvp * e_v + ctl.kvi * integ + x[k];
        tau.push(f);
        ym.push(ymk);
        yt.push(ytk);
        s = &plant.a * &s + &plant.b * (f + d[k]);
    }
    milc::ident::Record {
        ts,
        tau,
        y_m: ym,
        y_t: yt,
        x: Some(x.to_vec()),
    }
}

/// Write a record as CSV (`t, x, tau, y_m, y_t`) for the CLI.
pub fn write_record(path: &std::path::Path, rec: &milc::ident::Record) {
    let t = milc::io::table::time_column(rec.len(), rec.ts);
    let x = rec.x.clone().unwrap_or_else(|| vec![0.0; rec.len()]);
    let mut cols: Vec<(&str, &[f64])> = vec![
        ("t", &t),
        ("tau", &rec.tau),
        ("y_m", &rec.y_m),
        ("y_t", &rec.y_t),
    ];
    if rec.x.is_some() {
        cols.push(("x", &x));
    }
    std::fs::write(path, milc::io::table::format_csv(&cols)).expect("write record");
}

/// Response of a SISO discrete system from zero state (input 0 -> output 0).
pub fn siso_response(sys: &StateSpace, u: &[f64]) -> Vec<f64> {
    sys.forced_response(&[u]).remove(0)
}

/// One trial on the linear two-mass axis of [`two_mass_closed_loop_record`]
/// playing the feedforward `(r, u)`: `u_c = K_pp (r - y_m) + u` (eq. 40,
/// `u` is a velocity-command offset), the PI velocity loop on the
/// backward-difference velocity (eq. 41), the measured (quantised, noisy)
/// encoders. Returns `(y_m, y_t)` as recorded.
pub fn two_mass_trial(
    p: &TwoMassParams,
    ctl: &ControllerSection,
    ts: f64,
    r: &[f64],
    u: &[f64],
    imp: Imperfections,
) -> (Vec<f64>, Vec<f64>) {
    let plant = p.continuous().c2d(ts).expect("c2d");
    let n = r.len();
    let d = white_noise(n, imp.d, imp.seed);
    let nm = white_noise(n, imp.n_m, imp.seed + 1);
    let nt = white_noise(n, imp.n_t, imp.seed + 2);
    let mut s = nalgebra::DVector::<f64>::zeros(4);
    let (mut ym, mut yt) = (Vec::with_capacity(n), Vec::with_capacity(n));
    let (mut integ, mut ym_prev) = (0.0, 0.0);
    for k in 0..n {
        let y = &plant.c * &s;
        let ymk = quantise(y[0] + nm[k], imp.q_m);
        let ytk = quantise(y[1] + nt[k], imp.q_t);
        let u_c = ctl.kpp * (r[k] - ymk) + u[k];
        let e_v = u_c - (ymk - ym_prev) / ts;
        ym_prev = ymk;
        integ += ts * e_v;
        let f = ctl.kvp * e_v + ctl.kvi * integ;
        ym.push(ymk);
        yt.push(ytk);
        s = &plant.a * &s + &plant.b * (f + d[k]);
    }
    (ym, yt)
}

/// `channels` signals of `n` samples, uniform in [-1, 1): the random
/// feedforwards and errors of the solver cross-checks.
pub fn random_signals(r: &mut impl rand::Rng, channels: usize, n: usize) -> Vec<Vec<f64>> {
    (0..channels)
        .map(|_| (0..n).map(|_| r.random_range(-1.0..1.0)).collect())
        .collect()
}

/// A milc command's stdout as JSON, the command having succeeded.
pub fn json_of(cmd: &mut assert_cmd::Command) -> serde_json::Value {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}
