//! `on_limit = "constrain"` (issue 24): the O(N) interior-point update
//! against a dense QP solved independently (the `clarabel` crate, a
//! dev-dependency: a conic interior-point solver on the dense lifted
//! problem, with its own KKT factorisation), on MILC and DILC with and
//! without a delay on `P_z`; the KKT residuals of the report recomputed
//! here from the dense model and the report's windows.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, ZeroConeT,
};
use milc::config::AxisConfig;
use milc::io::{Feedforward, Trial};
use milc::law::step::learn_step;
use milc::law::{LearningModel, Method, Solver, SolverKind};
use milc::limits::constrained::{self, ConstrainReport};
use milc::limits::{Limits, OnLimit};
use nalgebra::DMatrix;

use crate::common::*;

pub(crate) const N: usize = 300;

/// A first trial of `cfg` without the inverse (`u = 0`, `r = r_d`) on the
/// nominal linear axis, with the force command of the model (`tau`).
pub(crate) fn first_trial(cfg: &AxisConfig, method: Method, n: usize) -> Trial {
    let r_d = raised_cosine(n, 2.0);
    let ff = Feedforward {
        ts: cfg.ts(),
        r_d: r_d.clone(),
        r: r_d.clone(),
        u: vec![0.0; n],
    };
    let mut t = play_linear(cfg, &ff);
    let b = cfg.blocks().unwrap();
    let tm = constrained::tau_model(Method::Milc, &b).unwrap();
    t.tau = Some(tm.forced_response(&[&ff.u, &ff.r]).remove(0));
    // The position loop's output K_pp (r - y_m) (eq. 40), for max_vcmd_mm_s.
    let kpp = cfg.controller.kpp;
    t.u_c = Some((0..n).map(|k| kpp * (t.r[k] - t.y_m[k])).collect());
    let _ = method;
    t
}

/// The dense limit rows `z = z0 + Hz Delta` (physical units) with their
/// limits, built from the definitions (not from the QP's state space).
struct DenseLimits {
    hz: DMatrix<f64>,
    z0: Vec<f64>,
    lim: Vec<f64>,
}

fn dense_limits(cfg: &AxisConfig, method: Method, lim: &Limits, trial: &Trial) -> DenseLimits {
    let n = trial.len();
    let m = if method == Method::Milc { 2 } else { 1 };
    let mut rows: Vec<(Vec<f64>, f64, f64)> = Vec::new();
    if let Some(l) = lim.max_u_mm_s {
        for k in 0..n {
            let mut g = vec![0.0; m * n];
            g[k] = 1.0;
            rows.push((g, trial.u[k], l));
        }
    }
    if let (Some(l), Method::Milc) = (lim.max_r_dev_mm, method) {
        for k in 0..n {
            let mut g = vec![0.0; m * n];
            g[n + k] = 1.0;
            rows.push((g, trial.r[k] - trial.r_d[k], l));
        }
    }
    if let Some(l) = lim.max_du_mm_s2 {
        let ts = trial.ts;
        for k in 0..n {
            let mut g = vec![0.0; m * n];
            g[k] = 1.0 / ts;
            if k > 0 {
                g[k - 1] = -1.0 / ts;
            }
            let prev = if k > 0 { trial.u[k - 1] } else { 0.0 };
            rows.push((g, (trial.u[k] - prev) / ts, l));
        }
    }
    if let Some(l) = lim.max_tau_cmd {
        let b = cfg.blocks().unwrap();
        let ht = constrained::tau_model(method, &b).unwrap().lifted(n);
        let tau = trial.tau.as_ref().unwrap();
        for k in 0..n {
            rows.push((ht.row(k).iter().copied().collect(), tau[k], l));
        }
    }
    // The drive limits on the motor position y_m = (y_m - r) + r and the
    // table's y_t, from H_M's lifted rows (MILC: [y_m - r; y_t] from
    // [u; r]); DILC plays r = r_d unchanged, so its rows are H_M's u
    // columns (the DILC motor model is not used here).
    let drive = lim.max_motor_vel_mm_s.is_some()
        || lim.max_motor_acc_mm_s2.is_some()
        || lim.max_vcmd_mm_s.is_some()
        || lim.max_deflection_um.is_some();
    if drive {
        let b = cfg.blocks().unwrap();
        let h = milc::law::model::milc_model(&b).unwrap().lifted(n);
        let cols = |g: Vec<f64>| -> Vec<f64> { g[..m * n].to_vec() };
        // Delta(y_m - r) and Delta y_m at sample k.
        let err_row = |k: usize| -> Vec<f64> { cols(h.row(k).iter().copied().collect()) };
        let ym_row = |k: usize| -> Vec<f64> {
            let mut g: Vec<f64> = h.row(k).iter().copied().collect();
            g[n + k] += 1.0;
            cols(g)
        };
        let ts = trial.ts;
        // Backward difference from rest of a row family and of its signal.
        let diff = |row: &dyn Fn(usize) -> Vec<f64>, sig: &dyn Fn(usize) -> f64, k: usize| {
            let mut g = row(k);
            let mut s = sig(k);
            if k > 0 {
                for (a, b) in g.iter_mut().zip(row(k - 1)) {
                    *a -= b;
                }
                s -= sig(k - 1);
            }
            (g.iter().map(|v| v / ts).collect::<Vec<f64>>(), s / ts)
        };
        let ym = |k: usize| trial.y_m[k];
        if let Some(l) = lim.max_motor_vel_mm_s {
            for k in 0..n {
                let (g, s) = diff(&ym_row, &ym, k);
                rows.push((g, s, l));
            }
        }
        if let Some(l) = lim.max_motor_acc_mm_s2 {
            let vel_row = |k: usize| diff(&ym_row, &ym, k).0;
            let vel = |k: usize| diff(&ym_row, &ym, k).1;
            for k in 0..n {
                let (g, s) = diff(&vel_row, &vel, k);
                rows.push((g, s, l));
            }
        }
        if let Some(l) = lim.max_vcmd_mm_s {
            // u_c + u with u_c = K_pp (r - y_m): Delta u - K_pp Delta(y_m - r).
            let kpp = lim.position_loop_gain_per_s.unwrap();
            let uc = trial.u_c.as_ref().unwrap();
            for k in 0..n {
                let mut g: Vec<f64> = err_row(k).iter().map(|v| -kpp * v).collect();
                g[k] += 1.0;
                rows.push((g, uc[k] + trial.u[k], l));
            }
        }
        if let Some(l) = lim.max_deflection_um {
            // In um, as the limit.
            for k in 0..n {
                let g: Vec<f64> = ym_row(k)
                    .iter()
                    .zip(cols(h.row(n + k).iter().copied().collect()))
                    .map(|(a, b)| (a - b) * 1e3)
                    .collect();
                rows.push((g, (trial.y_m[k] - trial.y_t[k]) * 1e3, l));
            }
        }
    }
    let hz = DMatrix::from_fn(rows.len(), m * n, |i, j| rows[i].0[j]);
    DenseLimits {
        hz,
        z0: rows.iter().map(|r| r.1).collect(),
        lim: rows.iter().map(|r| r.2).collect(),
    }
}

/// Column-major dense to CSC (only entries with `keep(i, j)`).
pub(crate) fn csc(a: &DMatrix<f64>, keep: impl Fn(usize, usize) -> bool) -> CscMatrix<f64> {
    let (mut colptr, mut rowval, mut nzval) = (vec![0], vec![], vec![]);
    for j in 0..a.ncols() {
        for i in 0..a.nrows() {
            if keep(i, j) && a[(i, j)] != 0.0 {
                rowval.push(i);
                nzval.push(a[(i, j)]);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(a.nrows(), a.ncols(), colptr, rowval, nzval)
}

struct Dense {
    h: DMatrix<f64>,
    q: Vec<f64>,
    rs: Vec<f64>,
    s: Vec<f64>,
    e: Vec<f64>,
    f: Vec<f64>,
    lim: DenseLimits,
    /// Samples per channel.
    n: usize,
}

impl Dense {
    fn new(cfg: &AxisConfig, model: &LearningModel, lim: &Limits, trial: &Trial) -> Self {
        let n = trial.len();
        let h = model.h.lifted(n);
        let w = &model.weights;
        let per =
            |v: &[f64]| -> Vec<f64> { v.iter().flat_map(|x| std::iter::repeat_n(*x, n)).collect() };
        let (e, f): (Vec<f64>, Vec<f64>) = match model.method {
            Method::Milc => (
                trial.e_c().into_iter().chain(trial.e_z()).collect(),
                trial.u.iter().chain(&trial.r).copied().collect(),
            ),
            Method::Dilc => (trial.e_z(), trial.u.clone()),
        };
        Dense {
            h,
            q: per(&w.q),
            rs: per(&w.r.iter().zip(&w.s).map(|(a, b)| a + b).collect::<Vec<_>>()),
            s: per(&w.s),
            e,
            f,
            lim: dense_limits(cfg, model.method, lim, trial),
            n,
        }
    }

    /// Eq. (5) at `delta` (stacked).
    fn cost(&self, delta: &[f64]) -> f64 {
        let hd = &self.h * nalgebra::DVector::from_column_slice(delta);
        let mut j = 0.0;
        for i in 0..self.e.len() {
            j += self.q[i] * (self.e[i] - hd[i]).powi(2);
        }
        for i in 0..delta.len() {
            let r = self.rs[i] - self.s[i];
            j += r * delta[i] * delta[i] + self.s[i] * (self.f[i] + delta[i]).powi(2);
        }
        j
    }

    /// Clarabel on eq. (5) in its least-squares form, which keeps the
    /// dense problem well conditioned (the normal matrix `X` of the shipped
    /// weights has cond ~ 1e11, too much for a conic solver's KKT system):
    /// variables `d = sqrt(R+S) Delta` and `eps = sqrt(Q) (e - H Delta)`,
    /// `min 1/2 |eps|^2 + 1/2 |d|^2 + (S f / sqrt(R+S))' d` subject to
    /// `sqrt(Q) H Delta + eps = sqrt(Q) e` and `|z0 + Hz Delta| <= lim`,
    /// each limit row divided by its limit. Returns `Delta`.
    fn solve(&self) -> Vec<f64> {
        let nv = self.h.ncols();
        let ne = self.h.nrows();
        let sr: Vec<f64> = self.rs.iter().map(|v| v.sqrt()).collect();
        let nr = self.lim.hz.nrows();
        let nx = nv + ne;
        let rows = ne + 2 * nr;
        let mut a = DMatrix::zeros(rows, nx);
        let mut b = vec![0.0; rows];
        for i in 0..ne {
            let sq = self.q[i].sqrt();
            for j in 0..nv {
                a[(i, j)] = sq * self.h[(i, j)] / sr[j];
            }
            a[(i, nv + i)] = 1.0;
            b[i] = sq * self.e[i];
        }
        for i in 0..nr {
            let l = self.lim.lim[i];
            for j in 0..nv {
                a[(ne + i, j)] = self.lim.hz[(i, j)] / l / sr[j];
                a[(ne + nr + i, j)] = -self.lim.hz[(i, j)] / l / sr[j];
            }
            b[ne + i] = 1.0 - self.lim.z0[i] / l;
            b[ne + nr + i] = 1.0 + self.lim.z0[i] / l;
        }
        let p = csc(&DMatrix::identity(nx, nx), |i, j| i <= j);
        let ac = csc(&a, |_, _| true);
        let mut g = vec![0.0; nx];
        for j in 0..nv {
            g[j] = self.s[j] * self.f[j] / sr[j];
        }
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(400)
            .tol_gap_abs(1e-14)
            .tol_gap_rel(1e-14)
            .tol_feas(1e-13)
            .tol_ktratio(1e-10)
            .build()
            .unwrap();
        let mut solver = DefaultSolver::new(
            &p,
            &g,
            &ac,
            &b,
            &[ZeroConeT(ne), NonnegativeConeT(2 * nr)],
            settings,
        )
        .unwrap();
        solver.solve();
        // At these tolerances (1e-13/1e-14, past what its KKT system can
        // always reach) clarabel may end at AlmostSolved (its reduced
        // tolerances); its answer is still only an oracle if the
        // comparisons at the tolerances below pass.
        eprintln!("clarabel: {:?}", solver.solution.status);
        assert!(
            matches!(
                solver.solution.status,
                SolverStatus::Solved | SolverStatus::AlmostSolved
            ),
            "clarabel: {:?}",
            solver.solution.status
        );
        (0..nv).map(|j| solver.solution.x[j] / sr[j]).collect()
    }

    /// The limit outputs, scaled by their limits.
    fn z(&self, delta: &[f64]) -> Vec<f64> {
        let hz = &self.lim.hz * nalgebra::DVector::from_column_slice(delta);
        (0..hz.len())
            .map(|i| (self.lim.z0[i] + hz[i]) / self.lim.lim[i])
            .collect()
    }

    /// Relative stationarity of eq. (5)'s Lagrangian with the report's
    /// multipliers (`dJ/dlimit`, signed), from the dense model: over the
    /// largest of its terms (with the error part's two sides).
    fn stationarity(&self, delta: &[f64], lam: &[f64]) -> f64 {
        let d = nalgebra::DVector::from_column_slice(delta);
        let res = nalgebra::DVector::from_iterator(
            self.e.len(),
            (0..self.e.len()).map(|i| self.q[i] * ((&self.h * &d)[i] - self.e[i])),
        );
        let ge = 2.0 * (self.h.transpose() * res);
        let gi: Vec<f64> = (0..delta.len())
            .map(|i| {
                2.0 * ((self.rs[i] - self.s[i]) * delta[i] + self.s[i] * (self.f[i] + delta[i]))
            })
            .collect();
        let gl = self.lim.hz.transpose() * nalgebra::DVector::from_column_slice(lam);
        // The error part's two sides, 2 H' Q H Delta and 2 H' Q e: the
        // error part of a channel the cost weighs little is their small
        // difference (MILC's r with only u limited), and the rounding of
        // Delta itself is relative to them (the `Kkt` doc).
        let hd = &self.h * &d;
        let qv = |v: &dyn Fn(usize) -> f64| {
            2.0 * (self.h.transpose()
                * nalgebra::DVector::from_iterator(
                    self.e.len(),
                    (0..self.e.len()).map(|i| self.q[i] * v(i)),
                ))
        };
        let side_m = qv(&|i| hd[i]);
        let side_e = qv(&|i| self.e[i]);
        // Per input channel (their scales differ by orders of magnitude).
        let n = self.n;
        let mut worst: f64 = 0.0;
        for c in 0..delta.len() / n {
            let r = c * n..(c + 1) * n;
            let amax = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            let ge_c: Vec<f64> = r.clone().map(|i| ge[i]).collect();
            let gl_c: Vec<f64> = r.clone().map(|i| gl[i]).collect();
            let sides: Vec<f64> = r.clone().flat_map(|i| [side_m[i], side_e[i]]).collect();
            let big = amax(&ge_c)
                .max(amax(&gl_c))
                .max(amax(&gi[r.clone()]))
                .max(amax(&sides));
            let res = r
                .clone()
                .fold(0.0f64, |m, i| m.max((ge[i] + gi[i] + gl[i]).abs()));
            worst = worst.max(res / big);
        }
        worst
    }
}

/// The report's multipliers, stacked as the dense rows (limit by limit, sample by sample).
fn report_multipliers(rep: &ConstrainReport, n: usize) -> Vec<f64> {
    let mut out = Vec::new();
    for b in &rep.limits {
        let mut v = vec![0.0; n];
        for w in &b.windows {
            for (k, l) in (w.first..=w.last).zip(&w.multipliers) {
                v[k] = *l;
            }
        }
        out.extend(v);
    }
    out
}

/// The force command `ff` would give, from the trial's `tau` and the force
/// model's response to the change of feedforward (linear in it).
pub(crate) fn predicted_tau(
    tm: &milc::lti::StateSpace,
    method: Method,
    ff: &Feedforward,
    trial: &Trial,
) -> Vec<f64> {
    let du: Vec<f64> = ff.u.iter().zip(&trial.u).map(|(a, b)| a - b).collect();
    let dr: Vec<f64> = ff.r.iter().zip(&trial.r).map(|(a, b)| a - b).collect();
    let dtau = match method {
        Method::Milc => tm.forced_response(&[&du, &dr]).remove(0),
        Method::Dilc => tm.forced_response(&[&du]).remove(0),
    };
    let tau = trial.tau.as_ref().unwrap();
    tau.iter().zip(&dtau).map(|(a, b)| a + b).collect()
}

/// One config: the IPM's update against clarabel's.
pub(crate) fn check_against_dense(
    cfg: &AxisConfig,
    method: Method,
    lim_of: impl Fn(&Feedforward, &[f64]) -> Limits,
) {
    check_against_dense_on(cfg, method, &first_trial(cfg, method, N), lim_of)
}

/// [`check_against_dense`] from a given first trial (any length).
pub(crate) fn check_against_dense_on(
    cfg: &AxisConfig,
    method: Method,
    trial: &Trial,
    lim_of: impl Fn(&Feedforward, &[f64]) -> Limits,
) {
    let b = cfg.blocks().unwrap();
    let model = LearningModel::new(method, &b, &cfg.learning).unwrap();
    let n = trial.len();
    let solver = Solver::new(SolverKind::Riccati, &model.h, &model.weights, n).unwrap();
    let step = learn_step(&model, SolverKind::Riccati, &solver, trial).unwrap();
    let tm = constrained::tau_model(method, &b).unwrap();
    // The unconstrained update's force command, to set limits that bind.
    let tau = predicted_tau(&tm, method, &step.ff, trial);
    let lim = lim_of(&step.ff, &tau);
    let mut next = step.ff.clone();
    let t0 = std::time::Instant::now();
    let rep = constrained::apply(
        &model,
        Some(&tm),
        &lim,
        trial,
        &mut next,
        std::path::Path::new("c.toml"),
        None,
    )
    .unwrap();
    eprintln!("constrained step {:?}", t0.elapsed());
    assert!(
        !rep.unconstrained_feasible,
        "the limits were chosen to bind"
    );
    for b in &rep.limits {
        eprintln!("{}: {} windows", b.key, b.windows.len());
    }
    let dense = Dense::new(cfg, &model, &lim, trial);
    let x_cl = dense.solve();
    // Clarabel's violation of the limits, per row (in the limit's units).
    let excess: Vec<f64> = (dense.z(&x_cl).iter().zip(&dense.lim.lim))
        .map(|(z, l)| (z.abs() - 1.0).max(0.0) * l)
        .collect();
    let worst = dense
        .z(&x_cl)
        .iter()
        .fold(0.0f64, |a, z| a.max(z.abs() - 1.0));
    eprintln!("clarabel: primal violation {worst:.3e}");
    let mine: Vec<f64> = match method {
        Method::Milc => next
            .u
            .iter()
            .zip(&trial.u)
            .map(|(a, b)| a - b)
            .chain(next.r.iter().zip(&trial.r).map(|(a, b)| a - b))
            .collect(),
        Method::Dilc => next.u.iter().zip(&trial.u).map(|(a, b)| a - b).collect(),
    };
    // f = f_j + Delta: relative to |f_{j+1}| per channel.
    let f_mine: Vec<f64> = dense.f.iter().zip(&mine).map(|(a, b)| a + b).collect();
    let f_cl: Vec<f64> = dense.f.iter().zip(&x_cl).map(|(a, b)| a + b).collect();
    let m = mine.len() / n;
    {
        let zm = dense.z(&mine);
        let nr = zm.len() / n;
        for r in 0..nr {
            let w = zm[r * n..(r + 1) * n]
                .iter()
                .fold(0.0f64, |a, z| a.max(z.abs() - 1.0));
            eprintln!("mine: limit {r} dense violation {w:.3e}");
        }
    }
    let (jm, jc) = (dense.cost(&mine), dense.cost(&x_cl));
    eprintln!(
        "{method:?}: cost {jm:.12e} vs clarabel {jc:.12e}; report {:.12e}; kkt {:?}; iterations {}",
        rep.cost, rep.kkt, rep.iterations
    );
    let lam = report_multipliers(&rep, n);
    // Clarabel ended far above its 1e-13 feasibility tolerance
    // (`AlmostSolved` at 1e-5 of the limit when nearly every sample binds:
    // MILC with `max_motor_vel_mm_s` or `max_deflection_um` at 1/6 of
    // their peaks, 296 of 300 samples): its lower cost is bought by the
    // violation, so it is no oracle for `f` or the active set there. What
    // still holds: the optimal cost is convex in the limits, with the
    // multipliers (`dJ*/dlimit`) as a subgradient, so the optimum with the
    // limits relaxed by clarabel's own excess `delta`, which clarabel's
    // cost is not below, is at least `J* - sum |lambda| delta`: `J* - J_cl`
    // is at most that sum (1e-6 of it and 1e-12 of J for the rounding of
    // the dense costs). Our solution is certified on the dense model below
    // (feasibility, stationarity, complementarity from the report).
    let oracle = worst <= 1e-9;
    if !oracle {
        let gain: f64 = lam.iter().zip(&excess).map(|(l, d)| l.abs() * d).sum();
        eprintln!(
            "clarabel infeasible by {worst:.1e}: J - J_cl = {:.3e}, bound {gain:.3e}",
            jm - jc
        );
        assert!(
            jm - jc <= gain * (1.0 + 1e-6) + 1e-12 * jc.abs(),
            "cost {jm} above clarabel's {jc} by more than its violation buys ({gain:.3e})"
        );
    }
    for c in (0..m).filter(|_| oracle) {
        let d = rel_diff(&f_mine[c * n..(c + 1) * n], &f_cl[c * n..(c + 1) * n]);
        eprintln!("{method:?} channel {c}: f rel diff {d:.3e}");
        assert!(
            d < 1e-6,
            "{method:?} channel {c}: f differs by {d:.3e} relative"
        );
    }
    assert!(
        !oracle || ((jm - jc) / jc).abs() < 1e-9,
        "cost {jm} vs {jc}"
    );
    assert!(
        ((rep.cost - jm) / jm).abs() < 1e-9,
        "the report's cost {} vs {jm}",
        rep.cost
    );
    // The same active set: the samples at their limit (to 1e-6 of it) in
    // both, and the report's windows are exactly those.
    let (zm, zc) = (dense.z(&mine), dense.z(&x_cl));
    let act =
        |z: &[f64]| -> Vec<usize> { (0..z.len()).filter(|&i| z[i].abs() > 1.0 - 1e-6).collect() };
    if oracle {
        assert_eq!(act(&zm), act(&zc), "active sets differ");
    }
    let windows: Vec<usize> = (0..lam.len()).filter(|&i| lam[i] != 0.0).collect();
    // The windows are where a limit binds: every window sample is at its
    // limit (to 1e-9 of it, far inside the 1e-6 above; a sample near its
    // limit with no multiplier is simply not binding).
    assert!(
        windows.iter().all(|&i| zm[i].abs() > 1.0 - 1e-9),
        "every window sample is at its limit"
    );
    // KKT from the report, re-checked on the dense model.
    for v in [
        rep.kkt.stationarity,
        rep.kkt.primal_feasibility,
        rep.kkt.complementarity,
    ] {
        assert!(v < 1e-8, "{:?}", rep.kkt);
    }
    let st = dense.stationarity(&mine, &lam);
    assert!(
        st < 1e-8,
        "stationarity recomputed from the report: {st:.3e}"
    );
    let worst = zm.iter().fold(0.0f64, |a, z| a.max(z.abs() - 1.0));
    assert!(worst < 1e-8, "primal feasibility {worst:.3e}");
    // Complementarity: sum |lambda| * slack over eq. (5)'s cost.
    // Complementarity: sum |lambda| * slack (J units) over eq. (5)'s cost.
    let gap: f64 = (0..lam.len())
        .map(|i| lam[i].abs() * (1.0 - zm[i].abs()).abs() * dense.lim.lim[i])
        .sum();
    assert!(gap / jm < 1e-8, "complementarity {:.3e}", gap / jm);
}

pub(crate) fn peak(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

pub(crate) fn milc_limits(ff: &Feedforward, tau: &[f64]) -> Limits {
    let dev: Vec<f64> = ff.r.iter().zip(&ff.r_d).map(|(a, b)| a - b).collect();
    Limits {
        max_u_mm_s: Some(0.7 * peak(&ff.u)),
        max_r_dev_mm: Some(0.8 * peak(&dev)),
        max_tau_cmd: Some(0.7 * peak(tau)),
        on_limit: OnLimit::Constrain,
        ..Default::default()
    }
}

fn dilc_limits(ff: &Feedforward, tau: &[f64]) -> Limits {
    let du: Vec<f64> = (0..ff.u.len())
        .map(|k| (ff.u[k] - if k > 0 { ff.u[k - 1] } else { 0.0 }) / ff.ts)
        .collect();
    Limits {
        max_u_mm_s: Some(0.8 * peak(&ff.u)),
        max_du_mm_s2: Some(0.7 * peak(&du)),
        max_tau_cmd: Some(0.7 * peak(tau)),
        on_limit: OnLimit::Constrain,
        ..Default::default()
    }
}

#[test]
fn constrain_equals_dense_qp_milc() {
    check_against_dense(&axis_x(), Method::Milc, milc_limits);
}

#[test]
fn constrain_equals_dense_qp_dilc() {
    check_against_dense(&axis_x(), Method::Dilc, dilc_limits);
}

#[test]
fn constrain_equals_dense_qp_milc_delay() {
    check_against_dense(
        &crate::riccati_trust::delayed_axis(0, 3),
        Method::Milc,
        milc_limits,
    );
}

#[test]
fn constrain_equals_dense_qp_dilc_delay() {
    check_against_dense(
        &crate::riccati_trust::delayed_axis(0, 3),
        Method::Dilc,
        dilc_limits,
    );
}

/// The drive limits (issue 24): `max_deflection_um` at 0.7 x and
/// `max_motor_vel_mm_s` at 0.9 x the unconstrained update's predicted
/// peaks (both from the dense model here), against the dense QP.
#[test]
fn constrain_equals_dense_qp_milc_drive_limits() {
    let cfg = axis_x();
    let b = cfg.blocks().unwrap();
    let model = LearningModel::new(Method::Milc, &b, &cfg.learning).unwrap();
    let trial = first_trial(&cfg, Method::Milc, N);
    let solver = Solver::new(SolverKind::Riccati, &model.h, &model.weights, N).unwrap();
    let step = learn_step(&model, SolverKind::Riccati, &solver, &trial).unwrap();
    let h = milc::law::model::milc_model(&b).unwrap().lifted(N);
    let dr: Vec<f64> = step.ff.r.iter().zip(&trial.r).map(|(a, b)| a - b).collect();
    let delta: Vec<f64> = step
        .ff
        .u
        .iter()
        .zip(&trial.u)
        .map(|(a, b)| a - b)
        .chain(dr.iter().copied())
        .collect();
    let y = &h * nalgebra::DVector::from_column_slice(&delta);
    let ym: Vec<f64> = (0..N).map(|k| trial.y_m[k] + y[k] + dr[k]).collect();
    let defl: Vec<f64> = (0..N)
        .map(|k| (ym[k] - trial.y_t[k] - y[N + k]) * 1e3)
        .collect();
    let vel: Vec<f64> = (0..N)
        .map(|k| (ym[k] - if k > 0 { ym[k - 1] } else { 0.0 }) / trial.ts)
        .collect();
    let (pd, pv) = (peak(&defl), peak(&vel));
    eprintln!("unconstrained peaks: deflection {pd:.4} um, motor velocity {pv:.3} mm/s");
    check_against_dense(&cfg, Method::Milc, |_, _| Limits {
        max_deflection_um: Some(0.7 * pd),
        max_motor_vel_mm_s: Some(0.9 * pv),
        on_limit: OnLimit::Constrain,
        ..Default::default()
    });
}
