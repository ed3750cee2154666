//! The learning core: Riccati == lifted, the learning models against the
//! lifted products of their blocks, Theorem 2, and the fixed points of
//! Proposition 1 / Remark 3, with the model itself as the plant.

use nalgebra::{DMatrix, DVector};
use rand::Rng;

use milc::law::lifted::{contraction_factor, normal_matrix, LiftedSolver};
use milc::law::model::{dilc_model, milc_model};
use milc::law::riccati::RiccatiSolver;
use milc::law::{LearningModel, Weights};
use milc::law::{Method, Weight};
use milc::lti::TransferFunction;
use milc::plant::Blocks;
use milc::plant::{PlantConfig, TfConfig};

use crate::common::*;

fn flat(v: &[Vec<f64>]) -> Vec<f64> {
    v.iter().flatten().copied().collect()
}

/// Riccati and lifted give the same minimiser on random stable systems:
/// SISO and 2x2, up to 10 states, N up to 400, weights over 8 decades,
/// nonzero D. `f_{j+1}` to 1e-9 where cond(X) <= 1e6 and to
/// `100 cond(X) eps` beyond; predicted error and cost to 1e-9 always.
#[test]
fn riccati_equals_lifted_on_random_systems() {
    let mut r = rng(20261212);
    let mut worst_cond: f64 = 0.0;
    for case in 0..14 {
        let (m, p) = if case % 2 == 0 { (1, 1) } else { (2, 2) };
        let nx = 1 + case % 10;
        let n = [40, 150, 400][case % 3];
        let rho = r.random_range(0.3..0.97);
        let sys = random_stable(&mut r, nx, m, p, rho);
        let mut dec = |lo: f64, hi: f64| 10f64.powf(r.random_range(lo..hi));
        let w = Weights {
            q: (0..p).map(|_| dec(-2.0, 6.0)).collect(),
            r: (0..m).map(|_| dec(-4.0, 4.0)).collect(),
            s: (0..m).map(|_| dec(-4.0, 4.0)).collect(),
        };
        let f = random_signals(&mut r, m, n);
        let e = random_signals(&mut r, p, n);
        let fr: Vec<&[f64]> = f.iter().map(|v| v.as_slice()).collect();
        let er: Vec<&[f64]> = e.iter().map(|v| v.as_slice()).collect();
        let lifted = LiftedSolver::new(&sys, &w, n)
            .unwrap()
            .solve(&fr, &er)
            .unwrap();
        let ric = RiccatiSolver::new(&sys, &w, n)
            .unwrap()
            .solve(&fr, &er)
            .unwrap();
        let x = normal_matrix(&sys.lifted(n), &w, n);
        let eig = x.symmetric_eigenvalues();
        let cond = eig.max() / eig.min();
        worst_cond = worst_cond.max(cond);
        let df = rel_diff(&flat(&ric.f_next), &flat(&lifted.f_next));
        let de = rel_diff(&flat(&ric.e_pred), &flat(&lifted.e_pred));
        let dj = (ric.cost - lifted.cost).abs() / lifted.cost;
        let tol_f = if cond <= 1e6 {
            1e-9
        } else {
            1e-9f64.max(100.0 * cond * f64::EPSILON)
        };
        eprintln!("case {case}: {m}x{p} nx {nx} N {n} cond {cond:.1e}: df {df:.1e} de {de:.1e} dJ {dj:.1e}");
        assert!(df <= tol_f, "case {case} ({m}x{p}, {nx} states, N {n}, cond {cond:.1e}): f rel diff {df:.2e} > {tol_f:.1e}");
        assert!(
            de <= 1e-9,
            "case {case}: predicted error rel diff {de:.2e} (cond {cond:.1e})"
        );
        assert!(
            dj <= 1e-9,
            "case {case}: cost rel diff {dj:.2e} (cond {cond:.1e})"
        );
    }
    // The spread of weights must have produced ill-conditioned cases too.
    assert!(
        worst_cond > 1e6,
        "no ill-conditioned case was drawn (worst {worst_cond:.1e})"
    );
}

/// The learning model's lifted matrix equals the products of the blocks'
/// lifted matrices in eq. (27) (MILC) and App. B (DILC), to 1e-10.
#[test]
fn learning_models_match_lifted_block_products() {
    let cfg = axis_x();
    let b = cfg.blocks().unwrap();
    let n = 150;
    let i = DMatrix::<f64>::identity(n, n);
    let pm = b.pm.lifted(n);
    let pz = b.pz.lifted(n);
    let kpp = cfg.controller.kpp;
    let s = (&i + &pm * kpp).try_inverse().unwrap();
    let pms = &pm * &s;
    let mut want = DMatrix::zeros(2 * n, 2 * n);
    want.view_mut((0, 0), (n, n)).copy_from(&pms);
    want.view_mut((0, n), (n, n)).copy_from(&(-&s));
    want.view_mut((n, 0), (n, n)).copy_from(&(&pz * &pms));
    want.view_mut((n, n), (n, n)).copy_from(&(&pz * &pms * kpp));
    let hm = milc_model(&b).unwrap().lifted(n);
    let scale = want.amax();
    assert!(
        (&hm - &want).amax() <= 1e-10 * scale,
        "H_M: {:.2e} of {scale:.2e}",
        (&hm - &want).amax()
    );
    let hd = dilc_model(&b).unwrap().lifted(n);
    let want_d = &s * &pm * &pz;
    assert!(
        (&hd - &want_d).amax() <= 1e-10 * want_d.amax(),
        "H_D differs"
    );
    // D of H_M is [[0, -1], [0, 0]] even though P_z is biproper (Lemma 1 with D_z carried into C).
    let h = milc_model(&b).unwrap();
    assert!(
        (h.d[(0, 1)] + 1.0).abs() < 1e-15
            && h.d[(0, 0)] == 0.0
            && h.d[(1, 0)].abs() < 1e-15
            && h.d[(1, 1)].abs() < 1e-15
    );
    assert!(
        b.pz.d[(0, 0)] > 1e-3 && b.pz.d[(0, 0)] < 3e-3,
        "D_z = {}",
        b.pz.d[(0, 0)]
    );
}

/// The joint two-output realisation (force -> [y_m, y_t] in the loop,
/// stepped sample by sample as the controller runs) and Lemma 1's
/// composition give the same response, for both plant forms.
#[test]
fn joint_loop_realisation_equals_lemma1_composition() {
    let cfg = axis_x();
    let PlantConfig::TwoMass(p) = cfg.plant.clone() else {
        panic!()
    };
    let ts = cfg.ts();
    let c = &cfg.controller;
    let plant = p.continuous().c2d(ts).unwrap();
    let n = 600;
    let mut r = rng(7);
    let u: Vec<f64> = (0..n)
        .map(|k| {
            if k > 50 {
                r.random_range(-5.0..5.0)
            } else {
                0.0
            }
        })
        .collect();
    let rr = raised_cosine(n, 3.0);
    // The discrete loop, written out: measure, position P, velocity PI, hold.
    let mut x = DVector::<f64>::zeros(4);
    let (mut xi, mut ym_prev) = (0.0, 0.0);
    let (mut ym_out, mut yt_out) = (vec![], vec![]);
    for k in 0..n {
        let y = &plant.c * &x;
        let (ym, yt) = (y[0], y[1]);
        let v = (ym - ym_prev) / ts;
        let ev = c.kpp * (rr[k] - ym) + u[k] - v;
        let force = c.kvp * ev + c.kvi * (xi + ts * ev);
        xi += ts * ev;
        ym_prev = ym;
        ym_out.push(ym - rr[k]);
        yt_out.push(yt);
        x = &plant.a * &x + &plant.b * force;
    }
    let b = cfg.blocks().unwrap();
    let y = milc_model(&b).unwrap().forced_response(&[&u, &rr]);
    assert!(
        rel_diff(&y[0], &ym_out) < 1e-9,
        "y_m - r: {:.2e}",
        rel_diff(&y[0], &ym_out)
    );
    assert!(
        rel_diff(&y[1], &yt_out) < 1e-9,
        "y_t: {:.2e}",
        rel_diff(&y[1], &yt_out)
    );
    // The same blocks given as transfer functions (kind = "transfer_functions").
    let px_tf = TransferFunction::from_ss(&b.px).unwrap();
    let mut cfg_tf = cfg.clone();
    cfg_tf.plant = PlantConfig::TransferFunctions {
        px: TfConfig {
            num: px_tf.num.clone(),
            den: px_tf.den.clone(),
        },
        pz: TfConfig {
            num: b.pz_tf.num.clone(),
            den: b.pz_tf.den.clone(),
        },
    };
    let b2 = cfg_tf.blocks().unwrap();
    let y2 = milc_model(&b2).unwrap().forced_response(&[&u, &rr]);
    assert!(
        rel_diff(&y2[1], &yt_out) < 1e-7,
        "transfer-function form: {:.2e}",
        rel_diff(&y2[1], &yt_out)
    );
}

/// Model-as-plant trial loop: `e_j = e_0 - H f_j` exactly.
struct LinearLoop {
    model: LearningModel,
    e0: Vec<Vec<f64>>,
}

impl LinearLoop {
    fn new(method: Method, b: &Blocks, learning: &milc::law::LearningSection, r_d: &[f64]) -> Self {
        let model = LearningModel::new(method, b, learning).unwrap();
        let e0 = match method {
            // e = [0; r_d] - H_M [u; r] (eq. 28)
            Method::Milc => vec![vec![0.0; r_d.len()], r_d.to_vec()],
            // e_z with u = 0 and r = r_d: r_d - P_z T r_d (eq. 14)
            Method::Dilc => {
                let t = b.position_loop().unwrap().series(&b.pz).unwrap();
                let yt = t.forced_response(&[r_d]).remove(0);
                vec![r_d.iter().zip(&yt).map(|(a, b)| a - b).collect()]
            }
        };
        LinearLoop { model, e0 }
    }
    fn error(&self, f: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let fr: Vec<&[f64]> = f.iter().map(|v| v.as_slice()).collect();
        let y = self.model.h.forced_response(&fr);
        self.e0
            .iter()
            .zip(&y)
            .map(|(e, y)| e.iter().zip(y).map(|(a, b)| a - b).collect())
            .collect()
    }
}

fn weighted_norm2(w: &[f64], e: &[Vec<f64>]) -> f64 {
    e.iter()
        .zip(w)
        .map(|(v, w)| w * v.iter().map(|x| x * x).sum::<f64>())
        .sum()
}

/// Theorem 2: with `W_s > 0` the contraction factor is < 1, equals the
/// 2-norm of `L_u - L_e H` built from eqs. (7)-(8), and in the linear loop
/// the distance of `f_j` to its fixed point shrinks every iteration by at
/// least that factor; with `w_s = 0`, `||e_j||_Wq` never increases.
#[test]
fn theorem2_contraction_and_monotone_convergence() {
    let cfg = axis_x();
    let b = cfg.blocks().unwrap();
    let n = 120;
    let r_d = raised_cosine(n, 1.0);
    for method in [Method::Milc, Method::Dilc] {
        // Slow learning (w_r large) so that the contraction is visible.
        let mut learning = cfg.learning.clone();
        learning.wq = Weight::Scalar(2e12);
        learning.wr = Weight::Pair([300.0, 30.0]);
        learning.ws = Weight::Scalar(20.0);
        let lp = LinearLoop::new(method, &b, &learning, &r_d);
        let w = &lp.model.weights;
        let rho = contraction_factor(&lp.model.h, w, n).unwrap();
        let lifted = LiftedSolver::new(&lp.model.h, w, n).unwrap();
        let (lu, le) = lifted.learning_matrices();
        let t = &lu - &le * lifted.h();
        let norm = t.singular_values().max();
        assert!(rho < 1.0, "{method:?}: contraction factor {rho}");
        assert!(
            (rho - norm).abs() < 1e-6 * norm,
            "{method:?}: {rho} vs ||L_u - L_e H|| = {norm}"
        );
        // Fixed point of eq. (34): (I - L_u + L_e H) f = L_e e_0.
        let m = lp.model.h.n_inputs();
        let e0 = DVector::from_iterator(lp.e0.len() * n, lp.e0.iter().flatten().copied());
        let a = DMatrix::<f64>::identity(m * n, m * n) - &t;
        let finf = a.lu().solve(&(&le * e0)).unwrap();
        let solver = RiccatiSolver::new(&lp.model.h, w, n).unwrap();
        let mut f = vec![vec![0.0; n]; m];
        let dist = |f: &[Vec<f64>]| {
            let fv = DVector::from_iterator(m * n, f.iter().flatten().copied());
            (fv - &finf).norm()
        };
        let mut d_prev = dist(&f);
        for j in 0..8 {
            let e = lp.error(&f);
            let fr: Vec<&[f64]> = f.iter().map(|v| v.as_slice()).collect();
            let er: Vec<&[f64]> = e.iter().map(|v| v.as_slice()).collect();
            f = solver.solve(&fr, &er).unwrap().f_next;
            let d = dist(&f);
            assert!(
                d <= rho * d_prev * (1.0 + 1e-6) + 1e-12,
                "{method:?} iteration {j}: {d:.3e} after {d_prev:.3e} (rho {rho:.4})"
            );
            d_prev = d;
        }
        assert!(
            rho > 0.5,
            "{method:?}: the test wants slow learning, rho = {rho}"
        );
        // w_s = 0: the weighted error norm never increases.
        learning.ws = Weight::Scalar(0.0);
        learning.wr = Weight::Scalar(1e-2);
        let lp = LinearLoop::new(method, &b, &learning, &r_d);
        let w = lp.model.weights.clone();
        let solver = RiccatiSolver::new(&lp.model.h, &w, n).unwrap();
        let mut f = vec![vec![0.0; n]; m];
        let mut prev = weighted_norm2(&w.q, &lp.error(&f));
        for j in 0..10 {
            let e = lp.error(&f);
            let fr: Vec<&[f64]> = f.iter().map(|v| v.as_slice()).collect();
            let er: Vec<&[f64]> = e.iter().map(|v| v.as_slice()).collect();
            f = solver.solve(&fr, &er).unwrap().f_next;
            let now = weighted_norm2(&w.q, &lp.error(&f));
            assert!(
                now <= prev * (1.0 + 1e-9),
                "{method:?} iteration {j}: ||e||_Wq^2 rose from {prev:.4e} to {now:.4e}"
            );
            prev = now;
        }
    }
}

/// Proposition 1 and Remark 3, model as plant, `w_s -> 0`: MILC drives both
/// `e_c` and `e_z` toward 0; DILC drives `e_z` down but `e_c` stays above
/// the floor `(||(1 - P_z) r_d|| - ||e_z||) / ||P_z||` of Prop. 1a.
#[test]
fn fixed_points_milc_clears_both_errors_dilc_cannot() {
    let cfg = axis_x();
    let b = cfg.blocks().unwrap();
    let n = 400;
    let r_d = raised_cosine(n, 2.0);
    let mut learning = cfg.learning.clone();
    learning.ws = Weight::Scalar(1e-9);
    learning.wr = Weight::Scalar(1e-4);
    let run = |method| {
        let lp = LinearLoop::new(method, &b, &learning, &r_d);
        let solver = RiccatiSolver::new(&lp.model.h, &lp.model.weights, n).unwrap();
        let m = lp.model.h.n_inputs();
        let mut f = vec![vec![0.0; n]; m];
        if method == Method::Milc {
            f[1] = milc::law::inverse::inverse_reference(&b.pz, &r_d).unwrap();
        }
        let first = lp.error(&f);
        for _ in 0..10 {
            let e = lp.error(&f);
            let fr: Vec<&[f64]> = f.iter().map(|v| v.as_slice()).collect();
            let er: Vec<&[f64]> = e.iter().map(|v| v.as_slice()).collect();
            f = solver.solve(&fr, &er).unwrap().f_next;
        }
        (first, lp.error(&f), f)
    };
    let (m0, m10, _) = run(Method::Milc);
    let (d0, d10, du) = run(Method::Dilc);
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    // DILC's motor error e_c = r_d - y_m, from its u and r = r_d.
    let t = b.position_loop().unwrap();
    let ym = {
        let a = t.forced_response(&[&r_d]).remove(0);
        let c = b.pm_s().unwrap().forced_response(&[&du[0]]).remove(0);
        a.iter().zip(&c).map(|(a, c)| a + c).collect::<Vec<_>>()
    };
    let dilc_ec: Vec<f64> = r_d.iter().zip(&ym).map(|(r, y)| r - y).collect();
    let one_minus_pz: Vec<f64> = {
        let y = b.pz.forced_response(&[&r_d]).remove(0);
        r_d.iter().zip(&y).map(|(r, y)| r - y).collect()
    };
    let pz_norm = b.pz.lifted(n).singular_values().max();
    let floor = (norm(&one_minus_pz) - norm(&d10[0])) / pz_norm;
    assert!(floor > 0.0);
    assert!(
        norm(&dilc_ec) >= floor * (1.0 - 1e-9),
        "Prop. 1a violated: ||e_c|| {} < floor {floor}",
        norm(&dilc_ec)
    );
    // DILC does learn the table error...
    assert!(
        norm(&d10[0]) < 0.05 * norm(&d0[0]),
        "DILC e_z: {} -> {}",
        norm(&d0[0]),
        norm(&d10[0])
    );
    // ...MILC clears both, far below DILC's motor-side floor.
    assert!(
        norm(&m10[1]) < 1e-3 * norm(&m0[1]),
        "MILC e_z: {} -> {}",
        norm(&m0[1]),
        norm(&m10[1])
    );
    assert!(
        norm(&m10[0]) < 1e-3 * floor,
        "MILC e_c {} vs DILC floor {floor}",
        norm(&m10[0])
    );
    eprintln!(
        "MILC e_z {:.3e} -> {:.3e}, e_c -> {:.3e}; DILC e_z {:.3e} -> {:.3e}, e_c {:.3e} (floor {floor:.3e})",
        norm(&m0[1]), norm(&m10[1]), norm(&m10[0]), norm(&d0[0]), norm(&d10[0]), norm(&dilc_ec)
    );
}

/// The stationary-gain shortcut (gains stored only near the horizon's end)
/// gives the same update as keeping all N gain steps, on the shipped axis
/// with a trial much longer than the settling length (~700 samples: the
/// gains reach the DARE solution's to 1e-12 long before `P` does).
#[test]
fn stationary_gains_equal_full_recursion() {
    let l = shortcut_against_full_recursion(16000);
    assert!(l < 16000 / 2, "gains did not settle: {l}");
}

/// Short trials (issue 21: "no trial under 1.8 s ever uses the stationary
/// gains" when they were judged by `P`'s settling, 7152 samples): judged by
/// the gains' own error, a 1 s trial (N = 4000) takes the shortcut, and
/// every length gives the update of all N gain steps to the solver's stated
/// accuracy. Below the rounding probe's length (~830 steps) or the settling
/// length the pass keeps every step, which is the full recursion itself.
#[test]
fn stationary_gains_on_short_trials_equal_full_recursion() {
    for n in [600, 1000, 1500, 2500, 4000] {
        let l = shortcut_against_full_recursion(n);
        if n == 4000 {
            assert!(l < n / 2, "N = {n}: the shortcut was not taken ({l} steps)");
        }
    }
}

/// The update of the shortcut solver against the one that keeps all `n`
/// gain steps (`tol = 0`), on the shipped axis's MILC model and a smooth
/// move; returns the shortcut's settling length. `f_next` to 1e-10
/// relative: the shortcut's gains lie within 1e-12 of the full recursion's
/// (`STATIONARY_TOL`, or twice the measured rounding band) and the update
/// is linear in them; 1e-10 leaves a decade below the 1e-9 the solver
/// states against the lifted solution.
fn shortcut_against_full_recursion(n: usize) -> usize {
    let cfg = axis_x();
    let b = cfg.blocks().unwrap();
    let model = LearningModel::new(Method::Milc, &b, &cfg.learning).unwrap();
    let short = RiccatiSolver::new(&model.h, &model.weights, n).unwrap();
    let full = RiccatiSolver::with_tolerance(&model.h, &model.weights, n, 0.0).unwrap();
    assert_eq!(full.settling_length(), n);
    let r_d: Vec<f64> = (0..n)
        .map(|k| 2.0 * (1.0 - (k as f64 * 0.004).cos()))
        .collect();
    let r = milc::law::inverse::inverse_reference(&b.pz, &r_d).unwrap();
    let u = vec![0.0; n];
    let y = model.h.forced_response(&[&u, &r]);
    let e_c: Vec<f64> = y[0].iter().map(|v| -v).collect();
    let e_z: Vec<f64> = r_d.iter().zip(&y[1]).map(|(a, b)| a - b).collect();
    let a = short.solve(&[&u, &r], &[&e_c, &e_z]).unwrap();
    let c = full.solve(&[&u, &r], &[&e_c, &e_z]).unwrap();
    let l = short.settling_length();
    for i in 0..2 {
        let d = rel_diff(&a.f_next[i], &c.f_next[i]);
        assert!(d < 1e-10, "N = {n} (settling {l}), input {i}: {d:.2e}");
        // The predicted error is a small difference `e - H Delta` (e_z is
        // nearly 0 after the inverse): its change is `H` times the change of
        // `Delta`, so it is bounded relative to the motion `r_d`, which `H`
        // maps `f` onto (|H| ~ 1), not relative to itself.
        let d = rel_diff(&a.e_pred[i], &c.e_pred[i]) * rms(&c.e_pred[i]) / rms(&r_d);
        assert!(d < 1e-9, "N = {n}: predicted error {i}: {d:.2e} of r_d");
    }
    l
}
