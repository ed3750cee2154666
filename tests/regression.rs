//! The shipped axis against the independently computed vectors in
//! `tests/data/reference/axis_x/` (numpy / python-control, dense lifted).

use milc::io::{Feedforward, Reference, Trial};
use milc::law::{inverse::inverse_reference, LearningModel, Solver};
use milc::law::{Method, SolverKind as Kind};
use milc::lti::StateSpace;

use crate::common::*;

fn golden() -> serde_json::Value {
    let p = reference_dir().join("axis_x/golden.json");
    serde_json::from_str(&std::fs::read_to_string(&p).expect("golden.json")).unwrap()
}

fn markov_siso(sys: &StateSpace, n: usize) -> Vec<f64> {
    sys.markov(n).iter().map(|m| m[(0, 0)]).collect()
}

fn assert_markov(name: &str, ours: &[f64], theirs: &serde_json::Value, tol: f64) {
    let theirs: Vec<f64> = theirs
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let scale = theirs.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for (k, (a, b)) in ours.iter().zip(&theirs).enumerate() {
        assert!(
            (a - b).abs() <= tol * scale,
            "{name}: Markov parameter {k}: ours {a}, reference {b} (tol {tol} of {scale})"
        );
    }
}

#[test]
fn markov_parameters_match_reference() {
    let g = golden();
    let b = axis_x().blocks().unwrap();
    let mk = &g["markov"];
    assert_markov(
        "P_x",
        &markov_siso(&b.px, 64),
        &mk["P_x (force -> backward-difference motor velocity)"],
        1e-10,
    );
    assert_markov(
        "P_z",
        &markov_siso(&b.pz, 64),
        &mk["P_z (sampled motor -> table position)"],
        1e-10,
    );
    assert_markov(
        "P_M S",
        &markov_siso(&b.pm_s().unwrap(), 64),
        &mk["P_M S"],
        1e-10,
    );
    assert_markov(
        "S",
        &markov_siso(&b.sensitivity().unwrap(), 64),
        &mk["S"],
        1e-10,
    );
    let pzpms = b.pm_s().unwrap().series(&b.pz).unwrap();
    assert_markov(
        "P_z P_M S",
        &markov_siso(&pzpms, 64),
        &mk["P_z P_M S"],
        1e-10,
    );
}

fn parse_complex(s: &str) -> (f64, f64) {
    let s = s.trim_matches(|c| c == '(' || c == ')');
    if let Some(body) = s.strip_suffix('j') {
        // "a+bj" or "a-bj"
        let idx = body[1..].rfind(['+', '-']).map(|i| i + 1).unwrap();
        (body[..idx].parse().unwrap(), body[idx..].parse().unwrap())
    } else {
        (s.parse().unwrap(), 0.0)
    }
}

#[test]
fn pz_poles_zeros_and_bandwidth_match_reference() {
    let g = golden();
    let b = axis_x().blocks().unwrap();
    for (key, ours) in [("pz_poles", b.pz_tf.poles()), ("pz_zeros", b.pz_tf.zeros())] {
        let theirs: Vec<(f64, f64)> = g[key]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| parse_complex(v.as_str().unwrap()))
            .collect();
        assert_eq!(ours.len(), theirs.len(), "{key}");
        for (re, im) in theirs {
            let best = ours
                .iter()
                .map(|z| ((z.re - re).powi(2) + (z.im - im).powi(2)).sqrt())
                .fold(f64::INFINITY, f64::min);
            assert!(
                best < 1e-8 * (1.0 + re.abs()),
                "{key}: no match for {re}+{im}j in {ours:?}"
            );
        }
    }
    let bw = b.position_bandwidth_hz().unwrap();
    let want = g["position_loop_bw_hz"].as_f64().unwrap();
    // Ours is the exact -3 dB crossing (10^(-3/20)); the reference tool's
    // root finder lands 2e-4 relative away. Both say "about 42 Hz".
    assert!((bw - want).abs() < 1e-3 * want, "bandwidth {bw} vs {want}");
    // P_z is biproper with D_z about 2e-3 and DC gain exactly 1.
    assert!(
        (b.pz_tf.dcgain() - 1.0).abs() < 1e-9,
        "P_z DC gain {}",
        b.pz_tf.dcgain()
    );
}

#[test]
fn init_matches_reference_ff00() {
    let cfg = axis_x();
    let b = cfg.blocks().unwrap();
    let dir = reference_dir().join("axis_x");
    let reference = Reference::read(&dir.join("ref.csv"), Some(cfg.ts())).unwrap();
    let ff0 = Feedforward::read(&dir.join("ff_00.csv"), Some(cfg.ts())).unwrap();
    let r0 = inverse_reference(&b.pz, &reference.r_d).unwrap();
    let d = rel_diff(&r0, &ff0.r);
    eprintln!("r_0 vs reference: rel diff {d:e}");
    // P_z r_0 reproduces r_d to 1e-6 of the span (SPEC).
    let back = b.pz.forced_response(&[&r0]).remove(0);
    let span = reference.r_d.iter().cloned().fold(f64::MIN, f64::max)
        - reference.r_d.iter().cloned().fold(f64::MAX, f64::min);
    let err: Vec<f64> = back
        .iter()
        .zip(&reference.r_d)
        .map(|(a, b)| a - b)
        .collect();
    eprintln!("P_z r_0 - r_d: rms {:e} of span {span}", rms(&err));
    assert!(rms(&err) < 1e-6 * span);
    assert!(d < 1e-6, "r_0 differs from the reference by {d:e}");
}

#[test]
fn learn_matches_reference_ff01() {
    let cfg = axis_x();
    let b = cfg.blocks().unwrap();
    let dir = reference_dir().join("axis_x");
    let trial = Trial::read(&dir.join("trial_00.csv"), Some(cfg.ts())).unwrap();
    let ff1 = Feedforward::read(&dir.join("ff_01.csv"), Some(cfg.ts())).unwrap();
    let model = LearningModel::new(Method::Milc, &b, &cfg.learning).unwrap();
    let (e_c, e_z) = (trial.e_c(), trial.e_z());
    let g = golden();
    let pred = &g["predicted_next_trial"];
    let mut sols = vec![];
    for kind in [Kind::Riccati, Kind::Lifted] {
        let solver = Solver::new(kind, &model.h, &model.weights, trial.len()).unwrap();
        let sol = solver.solve(&[&trial.u, &trial.r], &[&e_c, &e_z]).unwrap();
        let du = rel_diff(&sol.f_next[0], &ff1.u);
        let dr = rel_diff(&sol.f_next[1], &ff1.r);
        eprintln!("{kind:?}: u rel {du:e}, r rel {dr:e}");
        let um = 1e3;
        for (key, v) in [
            ("pred_rms_ez_um", rms(&sol.e_pred[1]) * um),
            ("pred_max_ez_um", max_abs(&sol.e_pred[1]) * um),
            ("pred_rms_ec_um", rms(&sol.e_pred[0]) * um),
            ("pred_max_ec_um", max_abs(&sol.e_pred[0]) * um),
        ] {
            let want = pred[key].as_f64().unwrap();
            eprintln!("  {key}: {v:e} vs {want:e}");
            assert!(
                (v - want).abs() <= 1e-6 * want,
                "{kind:?} {key}: {v} vs {want}"
            );
        }
        assert!(du < 1e-6 && dr < 1e-6, "{kind:?}: u {du:e}, r {dr:e}");
        sols.push(sol);
    }
    // Riccati against lifted on the shipped axis (cond(X) ~ 6e11): the same
    // feedforward to 1e-6 and the same predicted figures to 1e-9.
    let (a, b) = (&sols[0], &sols[1]);
    for i in 0..2 {
        let d = rel_diff(&a.f_next[i], &b.f_next[i]);
        assert!(d < 1e-6, "f channel {i}: riccati vs lifted {d:e}");
        for (x, y) in [
            (rms(&a.e_pred[i]), rms(&b.e_pred[i])),
            (max_abs(&a.e_pred[i]), max_abs(&b.e_pred[i])),
        ] {
            assert!(
                (x - y).abs() <= 1e-9 * y,
                "predicted figure: riccati {x:e} vs lifted {y:e}"
            );
        }
    }
    assert!(
        (a.cost - b.cost).abs() <= 1e-9 * b.cost,
        "cost {} vs {}",
        a.cost,
        b.cost
    );
}

/// A table large enough to be formatted on two threads reads back bit for
/// bit, in order (the shortest round-trip float text, ryu).
#[test]
fn large_csv_round_trips_exactly() {
    use rand::Rng;
    let mut r = rng(99);
    let n = 150_001;
    let a: Vec<f64> = (0..n).map(|_| r.random_range(-1e3..1e3)).collect();
    let b: Vec<f64> = (0..n)
        .map(|k| {
            if k % 7 == 0 {
                0.0
            } else {
                r.random::<f64>() * 1e-9
            }
        })
        .collect();
    let bytes = milc::io::table::format_csv(&[("a", &a), ("b", &b)]);
    let t = milc::io::table::parse_csv(&bytes, std::path::Path::new("mem.csv"), &["a", "b"], &[])
        .unwrap();
    assert_eq!(t.len(), n);
    assert!(
        t.col("a")
            .iter()
            .zip(&a)
            .all(|(x, y)| x.to_bits() == y.to_bits()),
        "column a changed"
    );
    assert!(
        t.col("b")
            .iter()
            .zip(&b)
            .all(|(x, y)| x.to_bits() == y.to_bits()),
        "column b changed"
    );
    assert_eq!(bytes.iter().filter(|&&c| c == b'\n').count(), n + 1);
}

/// The repository stands alone: the reference vectors and the real record
/// live inside it. Where the team's copy (a folder `shared` next to the
/// checkout) happens to be there, the in-repository files must be
/// byte-identical to it; the test passes without it (CI clones the
/// repository alone).
#[test]
fn in_repository_data_is_byte_identical_to_shared_when_present() {
    let shared = root().join("..").join("shared");
    let pairs = [
        (
            "reference/axis_x/golden.json",
            reference_dir().join("axis_x/golden.json"),
        ),
        (
            "reference/axis_x/ref.csv",
            reference_dir().join("axis_x/ref.csv"),
        ),
        (
            "reference/axis_x/ff_00.csv",
            reference_dir().join("axis_x/ff_00.csv"),
        ),
        (
            "reference/axis_x/trial_00.csv",
            reference_dir().join("axis_x/trial_00.csv"),
        ),
        (
            "reference/axis_x/ff_01.csv",
            reference_dir().join("axis_x/ff_01.csv"),
        ),
        (
            "data/twomass_multisine_a.csv",
            data_dir().join("twomass_multisine_a.csv"),
        ),
    ];
    for (rel, ours) in pairs {
        let mine = std::fs::read(&ours).unwrap_or_else(|e| panic!("{}: {e}", ours.display()));
        assert!(!mine.is_empty(), "{} is empty", ours.display());
        let theirs = shared.join(rel);
        if let Ok(t) = std::fs::read(&theirs) {
            assert!(
                t == mine,
                "{} differs from {}",
                ours.display(),
                theirs.display()
            );
        }
    }
}
