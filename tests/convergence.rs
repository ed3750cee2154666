//! Item 5 of issue 12: what `build-model` claims about convergence is
//! checked, printed with the digits that are true, and its gain-settling
//! probe is bounded.

use milc::law::convergence::{contraction, gain_settling, Verdict, SETTLING_PROBE_MAX};
use milc::law::lifted::LiftedSolver;
use milc::law::riccati::Settling;
use milc::law::{LearningModel, Weights};
use milc::law::{Method, Weight};
use milc::lti::StateSpace;
use nalgebra::DMatrix;

use crate::common::*;

fn build_model_json(extra_sed: (&str, &str)) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(root().join("configs/axis_x.toml"))
        .unwrap()
        .replace(extra_sed.0, extra_sed.1);
    let cfg = dir.path().join("axis.toml");
    std::fs::write(&cfg, text).unwrap();
    json_of(
        milc_cmd()
            .args(["build-model", "--config"])
            .arg(&cfg)
            .args(["--format", "json"]),
    )
}

/// With scalar weights `X >= (w_r + w_s) I`, so the factor can never exceed
/// `w_r / (w_r + w_s)` (= 4.999975e-6 at the shipped weights). The old
/// eigenvalue route printed 5.000193e-6 (cond(X) ~ 6e11 costs it 4 digits).
#[test]
fn build_model_factor_respects_its_ceiling() {
    let v = build_model_json(("", ""));
    let f = v["contraction_factor"].as_f64().unwrap();
    let ceiling = 1e-4 / (1e-4 + 20.0);
    assert!(
        f <= ceiling * (1.0 + 1e-12),
        "factor {f:e} above the ceiling {ceiling:e}"
    );
    // H_M is nearly singular, so the factor sits at its ceiling.
    assert!(f >= ceiling * (1.0 - 1e-6), "factor {f:e}");
    assert_eq!(v["monotone_convergence"], true);
}

/// `w_s = 0` (allowed): MILC's lifted `H_M` is singular, the factor is 1 and
/// build-model must not claim monotone convergence.
#[test]
fn build_model_does_not_claim_convergence_at_ws_zero() {
    let v = build_model_json(("ws = 20.0", "ws = 0.0"));
    let f = v["contraction_factor"].as_f64().unwrap();
    assert!((f - 1.0).abs() < 1e-9, "factor {f}");
    assert_eq!(
        v["monotone_convergence"], false,
        "claims convergence at factor {f}"
    );
}

/// The closed form `w_r / (w_r + w_s + sigma_min^2)` against the 2-norm of
/// `L_u - L_e H` built from eqs. (7)-(8) (an independent route), on the
/// shipped axis with weights that keep X well conditioned (wq 1e4: cond
/// ~1e4, so the dense route is good to ~1e-11), and the error bound's
/// digits are not more than that agreement supports.
#[test]
fn contraction_closed_form_equals_learning_matrices() {
    let cfg = axis_x();
    let b = cfg.blocks().unwrap();
    let n = 150;
    for method in [Method::Milc, Method::Dilc] {
        let mut l = cfg.learning.clone();
        l.wq = Weight::Scalar(1e4);
        l.wr = Weight::Scalar(3.0);
        l.ws = Weight::Scalar(0.5);
        let model = LearningModel::new(method, &b, &l).unwrap();
        let c = contraction(&model.h, &model.weights, n).unwrap();
        let lifted = LiftedSolver::new(&model.h, &model.weights, n).unwrap();
        let (lu, le) = lifted.learning_matrices();
        let norm = (&lu - &le * lifted.h()).singular_values().max();
        let d = (c.factor - norm).abs() / norm;
        assert!(d < 1e-9, "{method:?}: {} vs {norm}: {d:.1e}", c.factor);
        assert!(c.factor <= c.ceiling.unwrap() * (1.0 + 1e-15));
        assert_eq!(c.verdict, Verdict::Monotone);
        assert!(
            c.true_digits() >= 9,
            "{method:?}: {} digits",
            c.true_digits()
        );
    }
}

/// A model whose gains never settle (a state with `a = 1 - 1e-9` and almost
/// no control authority: the Riccati matrix creeps for ~1e9 steps): the
/// probe stops at its bound, stores nothing, and says "not within".
#[test]
fn gain_settling_probe_is_bounded() {
    let sys = StateSpace::new(
        DMatrix::from_element(1, 1, 1.0 - 1e-9),
        DMatrix::from_element(1, 1, 1e-9),
        DMatrix::from_element(1, 1, 1.0),
        DMatrix::zeros(1, 1),
        Some(1e-3),
    )
    .unwrap();
    let w = Weights {
        q: vec![1.0],
        r: vec![1.0],
        s: vec![1.0],
    };
    let s = gain_settling(&sys, &w).unwrap();
    assert_eq!(s, Settling::NotWithin(SETTLING_PROBE_MAX));
}
