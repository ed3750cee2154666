//! Issue 25: feedforward parameters in a basis of the reference.

use milc::config::AxisConfig;
use milc::ilc::basis::{self, Basis, BasisSection, Channel, Function};
use milc::ilc::{LearningModel, Method, Solver, SolverKind};
use milc::io::{Feedforward, Trial};
use milc::sim::{SimulationConfig, Simulator};
use milc::trajectory::SCurveOptions;
use std::path::Path;

use super::common::{rms, root};

/// A simulated axis with its learning model and basis.
struct Axis {
    cfg: AxisConfig,
    sim: Simulator,
    model: LearningModel,
    basis: Basis,
}

fn section() -> BasisSection {
    use Function::*;
    BasisSection {
        u: vec![V, Visc, A, J, S, SignV],
        r: vec![V, A],
        sign_scale_mm_s: None,
        residual: false,
    }
}

fn axis(file: &str) -> Axis {
    let path = root().join("configs").join(file);
    let cfg = AxisConfig::load(&path).unwrap();
    let sim = Simulator::new(&cfg, SimulationConfig::from_axis(&cfg, &path).unwrap(), &path).unwrap();
    let (blocks, model) = cfg.learning_model(&path, Method::Milc).unwrap();
    let basis = Basis::new(&section(), Method::Milc, &blocks.cv, cfg.ts(), 0, &path).unwrap();
    Axis { cfg, sim, model, basis }
}

/// Play `ff` on the simulated axis: the recorded trial.
fn play(a: &Axis, ff: &Feedforward, seed: u64) -> Trial {
    let rec = a.sim.run(&ff.r, &ff.u, None, seed, &mut |_| {}).unwrap();
    Trial {
        ts: ff.ts,
        r_d: ff.r_d.clone(),
        r: ff.r.clone(),
        u: ff.u.clone(),
        y_m: rec.y_m,
        y_t: rec.y_t,
        u_c: Some(rec.u_c),
        tau: Some(rec.tau),
    }
}

/// `trials` parameter updates from no feedforward on `r_d` (at rest at 0).
fn learn(a: &Axis, r_d: &[f64], trials: u32, seed: u64) -> (Vec<f64>, Trial, basis::BasisReport) {
    let ts = a.cfg.ts();
    let solver = Solver::new(SolverKind::Riccati, &a.model.h, &a.model.weights, r_d.len()).unwrap();
    let mut ff = Feedforward { ts, r_d: r_d.to_vec(), r: r_d.to_vec(), u: vec![0.0; r_d.len()] };
    let mut out = None;
    for j in 0..trials {
        let t = play(a, &ff, milc::sim::trial_seed(seed, Some(j)));
        let (step, rep) =
            basis::learn_step(&a.basis, &a.model, SolverKind::Riccati, &solver, &t, None).unwrap();
        ff = step.ff;
        out = Some((t, rep));
    }
    let (t, rep) = out.unwrap();
    let theta = rep.theta.iter().map(|p| p.value).collect();
    (theta, t, rep)
}

#[test]
fn explore() {
    for file in ["tmp_nolead.toml", "tmp_nofric.toml"] {
        let a = axis(file);
        let truth = *a.sim.truth();
        let m = truth.m_motor + truth.m_table;
        let d = truth.m_table / truth.k_s;
        let r_d = SCurveOptions::default().sample(a.cfg.ts()).unwrap();
        for trials in [1, 3, 6] {
            let (theta, t, rep) = learn(&a, &r_d, trials, 1);
            println!("{file} trials {trials}: mass {:.4} %, defl {:.4} % rms e_z {:.4} um theta {:?}", 100.0 * (theta[2] / m - 1.0), 100.0 * (theta[7] / d - 1.0), rms(&t.e_z()) * 1e3, theta.iter().map(|x| format!("{x:.3e}")).collect::<Vec<_>>());
            let p = rep.physical.unwrap();
            for e in &p.data { println!("   {} IV {:.3} % LS {:.3} %", e.name, 100.0*(e.instrumental/(if e.unit=="s^2" {d} else {m})-1.0), 100.0*(e.least_squares/(if e.unit=="s^2" {d} else {m})-1.0)); }
        }
    }
    let _ = (Channel::U, Path::new(""));
}

#[test]
fn explore_transfer() {
    for file in ["axis_x.toml", "axis_x_flexible.toml"] {
        let a = axis(file);
        let ts = a.cfg.ts();
        let train = SCurveOptions::default();
        let r_d = train.sample(ts).unwrap();
        let (theta, t, _) = learn(&a, &r_d, 4, 1);
        let tr = rms(&t.e_z()) * 1e3;
        println!("{file}: training rms e_z {tr:.4} um");
        let others = [
            SCurveOptions { step_mm: 5.0, steps: 2, v_max: 150.0, a_max: 8000.0, jerk: 8e5, ..train },
            SCurveOptions { step_mm: 20.0, steps: 1, v_max: 60.0, a_max: 2500.0, jerk: 2e5, ..train },
            SCurveOptions { v_max: 300.0, a_max: 45000.0, jerk: 1.35e7, dwell_s: 0.05, ..train },
            SCurveOptions { v_max: 300.0, a_max: 15000.0, jerk: 4.5e6, ..train },
            SCurveOptions { v_max: 300.0, ..train },
        ];
        for (i, o) in others.iter().enumerate() {
            let r = o.sample(ts).unwrap();
            let ff = a.basis.feedforward(&r, &theta);
            let e = rms(&play(&a, &ff, 77 + i as u64).e_z()) * 1e3;
            let f0 = Feedforward { ts, r_d: r.clone(), r: r.clone(), u: vec![0.0; r.len()] };
            let e0 = rms(&play(&a, &f0, 77 + i as u64).e_z()) * 1e3;
            println!("  ref {i}: rms e_z {e:.4} um ({:.3} x training), no ff {e0:.2} um ({:.1} x)", e / tr, e0 / e);
        }
    }
}
