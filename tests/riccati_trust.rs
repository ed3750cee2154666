//! The O(N) Riccati route against the dense lifted solver where the gain
//! pass is hardest to get right: learning models of high relative degree
//! (pure delays on `P_z` or `P_x`, `D = 0`: the gains stay exactly 0 for the
//! first steps from the horizon's end) and models above 16 states (the
//! general data pass `pass_dyn`).

use milc::config::AxisConfig;
use milc::law::lifted::{normal_matrix, LiftedSolver};
use milc::law::riccati::RiccatiSolver;
use milc::law::Method;
use milc::law::{LearningModel, Weights};
use milc::lti::{StateSpace, TransferFunction};
use milc::plant::{PlantConfig, TfConfig};
use nalgebra::DMatrix;
use rand::Rng;

use crate::common::*;

/// The shipped axis with its blocks written as transfer functions, a pure
/// delay of `dz` samples on `P_z` (a table encoder with latency) and `dx`
/// samples on `P_x` (a delayed velocity measurement). A delay `z^-d` is the
/// denominator times `z^d`: `d` trailing zeros in descending powers.
pub fn delayed_axis(dx: usize, dz: usize) -> AxisConfig {
    let mut cfg = axis_x();
    let b = cfg.blocks().unwrap();
    let px = TransferFunction::from_ss(&b.px).unwrap();
    let delay = |den: &[f64], d: usize| {
        let mut v = den.to_vec();
        v.extend(std::iter::repeat_n(0.0, d));
        v
    };
    cfg.plant = PlantConfig::TransferFunctions {
        px: TfConfig {
            num: px.num.clone(),
            den: delay(&px.den, dx),
        },
        pz: TfConfig {
            num: b.pz_tf.num.clone(),
            den: delay(&b.pz_tf.den, dz),
        },
    };
    cfg
}

/// The worst relative difference (over channels, `||a - b|| / ||b||`) of the
/// Riccati and the lifted `f_{j+1}` for one trial of the axis.
fn riccati_vs_lifted(cfg: &AxisConfig, method: Method, n: usize) -> f64 {
    let b = cfg.blocks().unwrap();
    let model = LearningModel::new(method, &b, &cfg.learning).unwrap();
    let r_d = raised_cosine(n, 2.0);
    // The first trial of `init` without the inverse: u = 0, r = r_d; the
    // error is e = e_0 - H f with e_0 = [0; r_d] (MILC, eq. 28) or r_d.
    let (f, e0): (Vec<Vec<f64>>, Vec<Vec<f64>>) = match method {
        Method::Milc => (
            vec![vec![0.0; n], r_d.clone()],
            vec![vec![0.0; n], r_d.clone()],
        ),
        Method::Dilc => (vec![vec![0.0; n]], vec![r_d.clone()]),
    };
    let fr: Vec<&[f64]> = f.iter().map(|v| v.as_slice()).collect();
    let y = match method {
        Method::Milc => model.h.forced_response(&fr),
        Method::Dilc => {
            let t = b.position_loop().unwrap().series(&b.pz).unwrap();
            t.forced_response(&[&r_d])
        }
    };
    let e: Vec<Vec<f64>> = e0
        .iter()
        .zip(&y)
        .map(|(e, y)| e.iter().zip(y).map(|(a, b)| a - b).collect())
        .collect();
    let er: Vec<&[f64]> = e.iter().map(|v| v.as_slice()).collect();
    let w = &model.weights;
    let lifted = LiftedSolver::new(&model.h, w, n)
        .unwrap()
        .solve(&fr, &er)
        .unwrap();
    let ric = RiccatiSolver::new(&model.h, w, n)
        .unwrap()
        .solve(&fr, &er)
        .unwrap();
    let mut worst: f64 = 0.0;
    for (a, l) in ric.f_next.iter().zip(&lifted.f_next) {
        worst = worst.max(rel_diff(a, l));
    }
    worst
}

/// Item 1 of issue 12: DILC with a delay on `P_z` made the gain pass stop
/// after 9 steps (K = 0, G constant: "no change") and wrote `u` ~1e8 times
/// the lifted solution. Riccati must equal lifted for delays 0-20 on `P_z`,
/// DILC (SISO) and MILC (2x2).
///
/// Tolerance: the two routes agree to ~5e-9 on the shipped axis at cond(X)
/// ~ 6e11 (NOTES-riccati); the lifted solution itself is good to about
/// `cond(X) eps` before refinement. 1e-6 is the contract the learn command
/// is held to; a wrong stationary shortcut gives O(1) or worse.
#[test]
fn riccati_equals_lifted_with_delays_on_pz() {
    let n = 300;
    for dz in 0..=20 {
        let cfg = delayed_axis(0, dz);
        for method in [Method::Dilc, Method::Milc] {
            let d = riccati_vs_lifted(&cfg, method, n);
            eprintln!("P_z delay {dz:2}, {method:?}: rel diff {d:.2e}");
            assert!(
                d <= 1e-6,
                "P_z delay {dz}, {method:?}: Riccati vs lifted {d:.2e}"
            );
        }
    }
}

/// The same with delays on `P_x` (inside the velocity loop), which raises
/// the relative degree of DILC's `H_D` and of MILC's `u` channel: on the
/// shipped controller (stable up to 1 sample) and on a softer one (kpp 30,
/// kvp 0.03, kvi 0.3: stable up to 8 samples), each up to the last delay
/// with a stable loop, and with delays on both encoders' paths.
#[test]
fn riccati_equals_lifted_with_delays_on_px() {
    let n = 300;
    let mut tried = 0;
    for soft in [false, true] {
        for (dx, dz) in (0..=20).map(|d| (d, 0)).chain([(1, 20), (3, 10), (8, 20)]) {
            let mut cfg = delayed_axis(dx, dz);
            if soft {
                cfg.controller.kpp = 30.0;
                cfg.controller.kvp = 0.03;
                cfg.controller.kvi = 0.3;
            }
            let b = cfg.blocks().unwrap();
            if !b.position_loop().unwrap().is_stable() {
                continue;
            }
            tried += 1;
            for method in [Method::Dilc, Method::Milc] {
                let d = riccati_vs_lifted(&cfg, method, n);
                eprintln!(
                    "soft {soft}: P_x delay {dx:2}, P_z delay {dz:2}, {method:?}: rel diff {d:.2e}"
                );
                assert!(
                    d <= 1e-6,
                    "soft {soft}: P_x delay {dx}, P_z delay {dz}, {method:?}: {d:.2e}"
                );
            }
        }
    }
    // 0-1 on the shipped controller, 0-8 on the soft one, plus the pairs.
    assert!(tried >= 14, "only {tried} stable delayed loops");
}

/// The stationary shortcut on the delayed axes: a trial longer than the
/// settling length gives the same update with the shortcut as with all N
/// gain steps kept (`tol = 0`), so the shortcut starts where `P` has
/// converged, not where `K` has not yet moved. Agreement to 1e-9 (the
/// solver's stated accuracy): the shortcut's gains lie within 1e-12 of the
/// stationary ones, and the update is linear in them.
#[test]
fn stationary_shortcut_on_delayed_axes_equals_full_recursion() {
    let n = 7000;
    for (dx, dz) in [(0, 10), (0, 20), (1, 20)] {
        let cfg = delayed_axis(dx, dz);
        let b = cfg.blocks().unwrap();
        for method in [Method::Dilc, Method::Milc] {
            let model = LearningModel::new(method, &b, &cfg.learning).unwrap();
            let w = &model.weights;
            let short = RiccatiSolver::new(&model.h, w, n).unwrap();
            let full = RiccatiSolver::with_tolerance(&model.h, w, n, 0.0).unwrap();
            let l = short.settling_length();
            // The gains are 0 (K) and R_u^{-1} (G^{-1}) for the first
            // relative-degree steps (up to 22 here) and then take hundreds
            // of steps to reach the stationary ones: a shortcut taken while
            // K had not started would stop at the relative degree plus the
            // confirmation run of 32 steps.
            assert!(
                l > 100 + dx + dz && l < n,
                "{method:?} dx {dx} dz {dz}: settling {l}"
            );
            let r_d: Vec<f64> = (0..n)
                .map(|k| 2.0 * (1.0 - (k as f64 * 0.003).cos()))
                .collect();
            let m = model.h.n_inputs();
            let f = vec![vec![0.0; n]; m];
            let e = vec![r_d.clone(); model.h.n_outputs()];
            let fr: Vec<&[f64]> = f.iter().map(|v| v.as_slice()).collect();
            let er: Vec<&[f64]> = e.iter().map(|v| v.as_slice()).collect();
            let a = short.solve(&fr, &er).unwrap();
            let c = full.solve(&fr, &er).unwrap();
            for i in 0..m {
                let d = rel_diff(&a.f_next[i], &c.f_next[i]);
                assert!(
                    d < 1e-9,
                    "{method:?} dx {dx} dz {dz}, input {i}: {d:.2e} (settling {l})"
                );
            }
        }
    }
}
/// `d` samples of pure delay on each of `m` channels (`d m` states, `D = 0`).
fn delay_line(d: usize, m: usize) -> StateSpace {
    let nx = d * m;
    let mut a = DMatrix::zeros(nx, nx);
    let mut b = DMatrix::zeros(nx, m);
    let mut c = DMatrix::zeros(m, nx);
    for ch in 0..m {
        let o = ch * d;
        b[(o, ch)] = 1.0;
        for i in 1..d {
            a[(o + i, o + i - 1)] = 1.0;
        }
        c[(ch, o + d - 1)] = 1.0;
    }
    StateSpace::new(a, b, c, DMatrix::zeros(m, m), Some(1e-3)).unwrap()
}

/// Item 2 of issue 12: the general data pass (`pass_dyn`, above 16 states)
/// against the lifted solver, on random stable systems of 17-40 states,
/// SISO and 2x2, some with `D = 0` and a delay of 10-12 samples in
/// front (high relative degree, where the gain pass starts with `K = 0`).
/// Short-memory systems (spectral radius 0.3-0.8) so that a trial of 240
/// samples is longer than the settling length and the shortcut is used.
///
/// Tolerance 1e-9 on `f_{j+1}` where cond(X) <= 1e6, `100 cond eps` above
/// (both routes lose about `cond eps`); the weights span 6 decades.
#[test]
fn riccati_equals_lifted_above_16_states() {
    let mut r = rng(20261214);
    let n = 240;
    let mut used_shortcut = 0;
    for case in 0..10usize {
        let (m, p) = if case % 2 == 0 { (1, 1) } else { (2, 2) };
        let delayed = case % 4 >= 2;
        let rho = r.random_range(0.3..0.8);
        // 17 .. 40 states over the cases.
        let target = 17 + 23 * case / 9;
        let sys = if delayed {
            let d = 9 + case / 2;
            let core = target.saturating_sub(d * m).max(2);
            let mut s = random_stable(&mut r, core, m, p, rho);
            s.d.fill(0.0);
            delay_line(d, m).series(&s).unwrap()
        } else {
            random_stable(&mut r, target, m, p, rho)
        };
        let nx = sys.n_states();
        assert!((17..=40).contains(&nx), "case {case}: {nx} states");
        let mut dec = |lo: f64, hi: f64| 10f64.powf(r.random_range(lo..hi));
        let w = Weights {
            q: (0..p).map(|_| dec(0.0, 4.0)).collect(),
            r: (0..m).map(|_| dec(-3.0, 1.0)).collect(),
            s: (0..m).map(|_| dec(-2.0, 1.0)).collect(),
        };
        let f = random_signals(&mut r, m, n);
        let e = random_signals(&mut r, p, n);
        let fr: Vec<&[f64]> = f.iter().map(|v| v.as_slice()).collect();
        let er: Vec<&[f64]> = e.iter().map(|v| v.as_slice()).collect();
        let lifted = LiftedSolver::new(&sys, &w, n)
            .unwrap()
            .solve(&fr, &er)
            .unwrap();
        let solver = RiccatiSolver::new(&sys, &w, n).unwrap();
        if solver.settling_length() < n {
            used_shortcut += 1;
        }
        let ric = solver.solve(&fr, &er).unwrap();
        let x = normal_matrix(&sys.lifted(n), &w, n);
        let eig = x.symmetric_eigenvalues();
        let cond = eig.max() / eig.min();
        let tol = 1e-9f64.max(100.0 * cond * f64::EPSILON);
        for i in 0..m {
            let d = rel_diff(&ric.f_next[i], &lifted.f_next[i]);
            eprintln!("case {case}: {m}x{p} nx {nx} delayed {delayed} cond {cond:.1e} settle {}: df {d:.1e}", solver.settling_length());
            assert!(
                d <= tol,
                "case {case} ({m}x{p}, {nx} states, delayed {delayed}): {d:.2e} > {tol:.1e}"
            );
        }
        let dj = (ric.cost - lifted.cost).abs() / lifted.cost;
        assert!(dj <= 1e-9, "case {case}: cost {dj:.2e}");
    }
    assert!(
        used_shortcut >= 3,
        "the shortcut was used in only {used_shortcut} cases"
    );
}
