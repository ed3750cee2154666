//! Fuzz-style property tests of the readers (issue 6, item 7): ~110 000
//! random and mutated inputs in all, fed to `io::table::parse_csv`, the
//! trial and feedforward readers and `AxisConfig::parse`. None may panic;
//! whatever a reader accepts must satisfy its contract (finite values within
//! the bound, a uniform time base from 0, a config whose checks pass). The
//! readers work on bytes in memory, so no file is written. Runs in the normal
//! test suite (`[profile.test] opt-level = 2`), a few seconds on 2 cores;
//! `scripts/fuzz.sh` runs the same tests with more cases.

use std::path::Path;

use milc::config::AxisConfig;
use milc::io::table::{parse_csv, MAX_ABS_VALUE};
use milc::io::{Feedforward, Trial};
use proptest::prelude::*;

/// Cases per property, scaled by `MILC_FUZZ_SCALE` (scripts/fuzz.sh).
fn cases(n: u32) -> u32 {
    let scale: u32 = std::env::var("MILC_FUZZ_SCALE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    n * scale
}

fn config(n: u32) -> ProptestConfig {
    ProptestConfig {
        cases: cases(n),
        failure_persistence: None,
        max_shrink_iters: 200,
        ..ProptestConfig::default()
    }
}

/// A valid small trial at 4 kHz.
fn seed_trial() -> Vec<u8> {
    let mut s = String::from("t,r_d,r,u,y_m,y_t,tau\n");
    for k in 0..6 {
        let t = k as f64 * 0.00025;
        s.push_str(&format!(
            "{t},{},{},0.0,{},{},0.5\n",
            0.001 * k as f64,
            0.0011 * k as f64,
            0.001 * k as f64,
            0.0009 * k as f64
        ));
    }
    s.into_bytes()
}

fn seed_config() -> Vec<u8> {
    std::fs::read(crate::common::root().join("configs/axis_x.toml")).unwrap()
}

/// Tokens that matter to the readers, spliced in by the mutations.
const TOKENS: &[&[u8]] = &[
    b",",
    b"\n",
    b"\r\n",
    b"\r",
    b"\"",
    b"nan",
    b"NaN",
    b"inf",
    b"-inf",
    b"1e300",
    b"1e9",
    b"-1e10",
    b"-",
    b".",
    b"e",
    b"0",
    b"9",
    b" ",
    b"t",
    b"y_t",
    b"r_d",
    b"\xEF\xBB\xBF",
    b"\xff",
    b"\x00",
    b"=",
    b"[",
    b"]",
    b"{",
    b"}",
    b"#",
    b"'",
    b"[limits]\nmax_u_mm_s = ",
    b"[guard]\n",
    b"on_limit = \"clip\"",
    b"1.0",
    b"-0.0",
    b"true",
    b"[1.0, 2.0]",
    b"0x10",
];

/// Apply mutations `(kind, position, token)` to `seed`.
fn mutate(seed: &[u8], ops: &[(u8, usize, usize)]) -> Vec<u8> {
    let mut v = seed.to_vec();
    for &(kind, pos, tok) in ops {
        let at = if v.is_empty() { 0 } else { pos % (v.len() + 1) };
        let tok = TOKENS[tok % TOKENS.len()];
        match kind % 5 {
            0 => {
                v.splice(at..at, tok.iter().copied());
            }
            1 => {
                let end = (at + 1 + pos % 7).min(v.len());
                v.drain(at.min(v.len())..end);
            }
            2 => {
                let end = (at + tok.len()).min(v.len());
                v.splice(at.min(v.len())..end, tok.iter().copied());
            }
            3 => v.truncate(at),
            _ => {
                if at < v.len() {
                    v[at] = (pos >> 8) as u8;
                }
            }
        }
    }
    v
}

fn ops() -> impl Strategy<Value = Vec<(u8, usize, usize)>> {
    prop::collection::vec((any::<u8>(), any::<usize>(), any::<usize>()), 0..6)
}

/// The contract of an accepted trial.
fn check_trial(t: &Trial, ts: Option<f64>) {
    let n = t.len();
    assert!(n >= 2);
    for v in [&t.r_d, &t.r, &t.u, &t.y_m, &t.y_t] {
        assert_eq!(v.len(), n);
        assert!(v.iter().all(|x| x.is_finite() && x.abs() <= MAX_ABS_VALUE));
    }
    assert!(t.ts > 0.0 && t.ts.is_finite());
    if let Some(ts) = ts {
        assert_eq!(t.ts, ts);
    }
}

proptest! {
    #![proptest_config(config(40_000))]

    #[test]
    fn mutated_trials_never_panic(ops in ops(), with_ts in any::<bool>()) {
        let bytes = mutate(&seed_trial(), &ops);
        let ts = with_ts.then_some(0.00025);
        let p = Path::new("trial_00.csv");
        if let Ok(t) = Trial::parse(&bytes, p, ts) {
            check_trial(&t, ts);
        }
        if let Ok(ff) = Feedforward::parse(&bytes, p, ts) {
            prop_assert!(ff.r.iter().chain(&ff.u).all(|x| x.is_finite()));
        }
    }
}

proptest! {
    #![proptest_config(config(30_000))]

    #[test]
    fn random_bytes_never_panic_the_csv_reader(bytes in prop::collection::vec(any::<u8>(), 0..160)) {
        let p = Path::new("x.csv");
        if let Ok(t) = parse_csv(&bytes, p, &["t"], &["y_t"]) {
            prop_assert!(t.col("t").iter().all(|x| x.is_finite() && x.abs() <= MAX_ABS_VALUE));
            let _ = t.check_time(None);
        }
        let _ = parse_csv(&bytes, p, &[], &[]);
        let _ = Trial::parse(&bytes, p, None);
    }
}

proptest! {
    #![proptest_config(config(40_000))]

    #[test]
    fn mutated_configs_never_panic(ops in ops()) {
        let bytes = mutate(&seed_config(), &ops);
        let text = String::from_utf8_lossy(&bytes);
        let p = Path::new("axis.toml");
        if let Ok(cfg) = AxisConfig::parse(&text, p) {
            // Whatever parses passes its own checks and has a finite rate.
            prop_assert!(cfg.check(p).is_ok());
            prop_assert!(cfg.ts().is_finite() && cfg.ts() > 0.0);
        }
    }
}

#[test]
fn the_seeds_are_valid() {
    // Otherwise the mutations above would only explore broken inputs.
    let t = Trial::parse(&seed_trial(), Path::new("s.csv"), Some(0.00025)).unwrap();
    check_trial(&t, Some(0.00025));
    let text = String::from_utf8(seed_config()).unwrap();
    AxisConfig::parse(&text, Path::new("axis.toml")).unwrap();
}

/// A log-uniform value in `[10^lo, 10^hi]`.
fn log_uniform(lo: f64, hi: f64) -> impl Strategy<Value = f64> {
    (lo..hi).prop_map(|e: f64| 10f64.powf(e))
}

proptest! {
    #![proptest_config(config(300))]

    /// Any configuration the checks accept can be formed into a model (or
    /// refused with an error) and learned from without a panic or a hang:
    /// the range checks keep the numerics away from overflow.
    #[test]
    fn accepted_configs_form_models_without_panic(
        // Factors of up to 100 either way on the shipped axis's numbers.
        f in prop::collection::vec(log_uniform(-2.0, 2.0), 13),
        milc in any::<bool>(),
    ) {
        let x = [4000.0, 180.0, 0.216, 8.18, 1.0e-4, 1.5e-4, 21.32, 2.146e-3, 2.0e-4, 2.0e-4, 2.0e12, 1.0e-4, 20.0];
        let v: Vec<f64> = x.iter().zip(&f).map(|(a, b)| a * b).collect();
        let (rate, gains, phys, weights) = (v[0], &v[1..4], &v[4..10], &v[10..13]);
        let method = if milc { "milc" } else { "dilc" };
        let text = format!(
            "[axis]\nname = \"F\"\nsample_rate_hz = {rate:e}\n\
             [controller]\nkpp = {:e}\nkvp = {:e}\nkvi = {:e}\n\
             [plant]\nkind = \"two_mass\"\nm_motor = {:e}\nm_table = {:e}\nk_s = {:e}\nc_s = {:e}\nc_motor = {:e}\nc_table = {:e}\n\
             [learning]\nmethod = \"{method}\"\nwq = {:e}\nwr = {:e}\nws = {:e}\n",
            gains[0], gains[1], gains[2], phys[0], phys[1], phys[2], phys[3], phys[4], phys[5],
            weights[0], weights[1], weights[2]
        );
        let p = Path::new("axis.toml");
        let Ok(cfg) = AxisConfig::parse(&text, p) else { return Ok(()) };
        let Ok((_, model)) = cfg.learning_model(p, cfg.learning.method) else {
            return Ok(());
        };
        let n = 40;
        if let Ok(solver) = milc::law::Solver::new(cfg.learning.solver, &model.h, &model.weights, n) {
            let r_d: Vec<f64> = (0..n).map(|k| (k as f64 / n as f64).powi(2)).collect();
            let zero = vec![0.0; n];
            let (f, e): (Vec<&[f64]>, Vec<&[f64]>) = if model.h.n_inputs() == 2 {
                (vec![&zero, &r_d], vec![&zero, &r_d])
            } else {
                (vec![&zero], vec![&r_d])
            };
            if let Ok(sol) = solver.solve(&f, &e) {
                prop_assert!(sol.f_next.iter().flatten().all(|v| v.is_finite()));
            }
        }
    }
}
