//! Alignment finds each encoder's delay on its own (issue 12 item 4): a
//! latency of the table scale alone, of the motor encoder alone, or of both
//! by different amounts; an encoder that leads the model (acausal) is
//! reported and refused by `--align`, never shifted. The trial is the
//! shipped axis's nominal linear response (`H_M`, eq. 27), so the clean
//! record is known exactly and every correction can be compared with it.

use milc::io::Trial;
use milc::iteration::align::{analyse, shift};
use milc::law::model::milc_model;
use milc::law::Method;

use crate::common::*;

fn clean() -> (Trial, milc::lti::StateSpace) {
    let cfg = axis_x();
    let b = cfg.blocks().unwrap();
    let reference = short_reference(&cfg, 800);
    let ff = milc::law::inverse::initial_feedforward(Method::Milc, &b, &reference).unwrap();
    (play_linear(&cfg, &ff), milc_model(&b).unwrap())
}

/// `recorded[k] = clean[k - d]`: the encoder's value arrives `d` samples late.
fn late(x: &[f64], d: i64) -> Vec<f64> {
    shift(x, -d)
}

/// The largest difference over all but the last `edge` samples (the
/// correction holds the last value there, as a recording cannot hold what
/// came after it).
fn max_diff(a: &[f64], b: &[f64], edge: usize) -> f64 {
    let n = a.len() - edge;
    max_abs(
        &a[..n]
            .iter()
            .zip(&b[..n])
            .map(|(x, y)| x - y)
            .collect::<Vec<_>>(),
    )
}

/// The corrected trial against the clean one: the delayed encoder is moved
/// back exactly (a pure shift of sampled data), the other one is left as
/// recorded (bit for bit). Before this fix the delay was found from `y_m`
/// only and applied to both: a table-only delay was never corrected, a
/// motor-only one shifted a clean `y_t`.
#[test]
fn each_encoder_is_realigned_on_its_own() {
    let (t, h) = clean();
    for (dm, dt) in [(0i64, 3i64), (3, 0), (2, 5)] {
        let mut rec = t.clone();
        rec.y_m = late(&t.y_m, dm);
        rec.y_t = late(&t.y_t, dt);
        let (_, fixed) = analyse(&rec, None, Some(&h));
        let e = (dm.max(dt)) as usize;
        let em = max_diff(&fixed.y_m, &t.y_m, e);
        let et = max_diff(&fixed.y_t, &t.y_t, e);
        // A shift by the right whole number of samples restores the samples
        // themselves: only rounding in the offset estimate (< 1e-12 mm) is left.
        assert!(em < 1e-9, "delays y_m {dm}, y_t {dt}: y_m off by {em:e} mm");
        assert!(et < 1e-9, "delays y_m {dm}, y_t {dt}: y_t off by {et:e} mm");
        if dm == 0 {
            assert_eq!(fixed.y_m, rec.y_m, "a clean motor encoder is not touched");
        }
        if dt == 0 {
            assert_eq!(fixed.y_t, rec.y_t, "a clean table encoder is not touched");
        }
    }
}

/// The figures the report gives, and the refusal of an acausal lag.
#[test]
fn delays_are_reported_per_encoder_and_a_lead_is_refused() {
    let (t, h) = clean();
    let mut rec = t.clone();
    rec.y_t = late(&t.y_t, 4);
    let (a, _) = analyse(&rec, None, Some(&h));
    assert_eq!(a.motor_encoder_delay_samples, Some(0), "{a:?}");
    assert_eq!(a.table_encoder_delay_samples, Some(4), "{a:?}");
    assert!(a.check_causal(std::path::Path::new("trial_00.csv")).is_ok());
    // The table encoder 3 samples *ahead* of the model: no delay does that.
    let mut lead = t.clone();
    lead.y_t = late(&t.y_t, -3);
    let (a, fixed) = analyse(&lead, None, Some(&h));
    assert_eq!(a.table_encoder_delay_samples, Some(-3), "{a:?}");
    assert_eq!(fixed.y_t, lead.y_t, "an acausal lag is never shifted away");
    let e = a
        .check_causal(std::path::Path::new("trial_00.csv"))
        .unwrap_err();
    assert_eq!(e.exit_code(), 2);
    let text = e.to_string();
    assert!(
        text.contains("trial_00.csv") && text.contains("leads the model's prediction by 3 samples"),
        "{text}"
    );
    // One sample of lead is within a model's sampling phase: reported, passed.
    let mut one = t.clone();
    one.y_m = late(&t.y_m, -1);
    let (a, _) = analyse(&one, None, Some(&h));
    assert!(a.motor_encoder_delay_samples.unwrap() >= -1, "{a:?}");
    assert!(a.check_causal(std::path::Path::new("trial_00.csv")).is_ok());
}

/// The README's loop, 30 iterations on the simulated shipped axis (default
/// realism: friction, lead error, quantisation, noise) with the README's
/// `[limits]` example (refuse mode): no limit refuses (issue 14: the raw
/// second difference of `r` reached 6e4 mm/s^2 on noise; through the
/// position loop it stays under 8000), and alignment finds no encoder delay
/// (the simulator has none) and nothing `--align` would refuse.
#[test]
fn thirty_iterations_of_the_readme_loop_trip_no_limit_and_no_alignment() {
    use milc::law::step::learn_step;
    use milc::law::{LearningModel, Solver, SolverKind};
    use milc::limits::Limits;
    let mut cfg = axis_x();
    let limits: toml::Table = toml::from_str(
        "max_u_mm_s = 200.0\nmax_r_dev_mm = 0.5\nmax_r_vel_mm_s = 150.0\nmax_r_acc_mm_s2 = 8000.0\n",
    )
    .unwrap();
    cfg.limits = Some(limits);
    let path = std::path::Path::new("axis.toml");
    let lim = Limits::from_table(cfg.limits.as_ref(), path)
        .unwrap()
        .through_position_loop(cfg.controller.kpp);
    let sim = milc::sim::Simulator::new(
        &cfg,
        milc::sim::SimulationConfig::from_axis(&cfg, path).unwrap(),
        path,
    )
    .unwrap();
    let b = cfg.blocks().unwrap();
    let h = milc_model(&b).unwrap();
    let model = LearningModel::new(Method::Milc, &b, &cfg.learning).unwrap();
    // The README's reference: `milc trajectory` with its defaults.
    let r_d = milc::trajectory::SCurveOptions::default()
        .sample(cfg.ts())
        .unwrap();
    let reference = milc::io::Reference {
        ts: cfg.ts(),
        r_d: r_d.clone(),
    };
    let solver = Solver::new(SolverKind::Riccati, &model.h, &model.weights, r_d.len()).unwrap();
    let mut ff = milc::law::inverse::initial_feedforward(Method::Milc, &b, &reference).unwrap();
    let mut last_rms = f64::INFINITY;
    for j in 0..30u32 {
        let seed = milc::sim::trial_seed(1, Some(j));
        let rec = sim.run(&ff.r, &ff.u, None, seed, &mut |_| {}).unwrap();
        let trial = Trial {
            ts: cfg.ts(),
            r_d: r_d.clone(),
            r: ff.r.clone(),
            u: ff.u.clone(),
            y_m: rec.y_m,
            y_t: rec.y_t,
            u_c: Some(rec.u_c),
            tau: Some(rec.tau),
        };
        last_rms = rms(&trial.e_z());
        let (a, _) = analyse(&trial, Some(&ff), Some(&h));
        assert_eq!(a.recording_delay_samples, Some(0), "iteration {j}: {a:?}");
        assert_eq!(
            a.motor_encoder_delay_samples,
            Some(0),
            "iteration {j}: {a:?}"
        );
        assert_eq!(
            a.table_encoder_delay_samples,
            Some(0),
            "iteration {j}: {a:?}"
        );
        a.check_causal(std::path::Path::new("trial.csv")).unwrap();
        let mut next = learn_step(&model, SolverKind::Riccati, &solver, &trial)
            .unwrap()
            .ff;
        let rep = lim
            .enforce(&mut next, path)
            .unwrap_or_else(|e| panic!("iteration {j}: {e}"));
        assert!(!rep.clipped && rep.violations.is_empty());
        ff = next;
    }
    // And it learnt: from ~300 um at trial 0 to below 1 um (the README's
    // loop reaches ~0.08 um; friction and noise set that floor).
    assert!(last_rms < 1e-3, "RMS e_z of the last trial {last_rms:e} mm");
}
