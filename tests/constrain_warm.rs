//! Issue 24's warm start of `on_limit = "constrain"`: the second trial's
//! solve from the first's report (what `learn` reads from the played
//! feedforward's sidecar).

use milc::config::AxisConfig;
use milc::io::{Feedforward, Trial};
use milc::law::step::learn_step;
use milc::law::{LearningModel, Method, Solver, SolverKind};
use milc::limits::constrained::{self, ConstrainReport};
use milc::limits::Limits;

use crate::common::*;
use crate::constrain::{first_trial, milc_limits, predicted_tau, N};

/// The unconstrained step of `trial` and its `constrain`ed version
/// (`warm`: the played feedforward's report), in the update's coordinates.
fn constrained_step(
    cfg: &AxisConfig,
    lim: &Limits,
    trial: &Trial,
    warm: Option<&ConstrainReport>,
) -> (Feedforward, ConstrainReport) {
    let b = cfg.blocks().unwrap();
    let model = LearningModel::new(Method::Milc, &b, &cfg.learning).unwrap();
    let solver = Solver::new(SolverKind::Riccati, &model.h, &model.weights, trial.len()).unwrap();
    let step = learn_step(&model, SolverKind::Riccati, &solver, trial).unwrap();
    let tm = constrained::tau_model(Method::Milc, &b).unwrap();
    let mut next = step.ff.clone();
    let rep = constrained::apply(
        &model,
        Some(&tm),
        lim,
        trial,
        &mut next,
        std::path::Path::new("c.toml"),
        warm,
    )
    .unwrap();
    (next, rep)
}

/// Issue 24's warm start: the second trial's constrained solve, started
/// from the first's report (the played feedforward's sidecar: where each
/// limit bound and its multipliers), needs fewer O(N) solves (active-set
/// rounds plus conjugate-gradient steps) than the same solve started cold from the
/// unconstrained step's violations, and ends at the same minimiser (the
/// QP is strictly convex, X = H'W_qH + W_r + W_s > 0: the two runs can
/// only differ by their tolerances; 1e-6 relative per channel and 1e-9
/// on the cost are the tolerances at which the dense oracle tests call two
/// solutions the same).
#[test]
fn warm_start_from_the_previous_sidecar_is_faster_and_the_same() {
    let cfg = axis_x();
    let trial1 = first_trial(&cfg, Method::Milc, N);
    // The dense oracle tests' MILC limits (u, r - r_d, tau below the
    // unconstrained step's peaks), set on trial 1 and kept.
    let (free, _) = constrained_step(&cfg, &Limits::default(), &trial1, None);
    let b = cfg.blocks().unwrap();
    let tm = constrained::tau_model(Method::Milc, &b).unwrap();
    let tau = predicted_tau(&tm, Method::Milc, &free, &trial1);
    let lim = milc_limits(&free, &tau);
    let (next1, rep1) = constrained_step(&cfg, &lim, &trial1, None);
    assert!(!rep1.unconstrained_feasible, "the limit binds on trial 1");
    // Trial 2: the constrained feedforward played on the linear axis.
    let mut trial2 = play_linear(&cfg, &next1);
    trial2.tau = Some(tm.forced_response(&[&next1.u, &next1.r]).remove(0));
    let (cold_ff, cold) = constrained_step(&cfg, &lim, &trial2, None);
    // Through the sidecar's JSON, as learn reads it.
    let side: ConstrainReport =
        serde_json::from_str(&serde_json::to_string(&rep1).unwrap()).unwrap();
    let (warm_ff, warm) = constrained_step(&cfg, &lim, &trial2, Some(&side));
    eprintln!(
        "cold: {} {} rounds {} CG; warm: {} {} rounds {} CG (warm_started {})",
        cold.method,
        cold.iterations,
        cold.cg_steps,
        warm.method,
        warm.iterations,
        warm.cg_steps,
        warm.warm_started
    );
    assert!(!cold.unconstrained_feasible, "the limit binds on trial 2");
    assert!(warm.warm_started && !cold.warm_started);
    assert_eq!(
        (cold.method.as_str(), warm.method.as_str()),
        ("active_set", "active_set")
    );
    // The work in O(N) solves: one per round plus its CG steps (the one
    // Riccati factor is the same for both).
    assert!(
        warm.iterations + warm.cg_steps < cold.iterations + cold.cg_steps,
        "warm {} rounds {} CG vs cold {} rounds {} CG",
        warm.iterations,
        warm.cg_steps,
        cold.iterations,
        cold.cg_steps
    );
    for (a, b) in [(&warm_ff.u, &cold_ff.u), (&warm_ff.r, &cold_ff.r)] {
        let d = rel_diff(a, b);
        assert!(d < 1e-6, "warm and cold differ by {d:.3e} relative");
    }
    assert!(
        ((warm.cost - cold.cost) / cold.cost).abs() < 1e-9,
        "{} vs {}",
        warm.cost,
        cold.cost
    );
    for k in [warm.kkt, cold.kkt] {
        assert!(
            k.stationarity < 1e-8 && k.primal_feasibility < 1e-8,
            "{k:?}"
        );
        assert!(k.dual_feasibility < 1e-12, "{k:?}");
    }
}
