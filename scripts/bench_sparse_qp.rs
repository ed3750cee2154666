//! `scripts/bench.sh --sparse-qp` (issue 24): milc's constrained update
//! (`limits::constrained::apply`, what `learn` calls with `on_limit =
//! "constrain"`) side by side with a general sparse QP solver (the
//! `clarabel` crate, a dev-dependency: a conic interior-point method with a
//! sparse LDL' factorisation of its KKT system) on the same problem, at N =
//! 1e4 and 1e5 samples per channel. A benchmark, not a test: it prints
//! figures and asserts nothing.
//!
//! The problem: 2x2 MILC on `configs/axis_x.toml`, a first trial (`u = 0`,
//! `r` the inverse reference) played on the nominal linear axis (the
//! learning model, as `scripts/bench.sh --constrained`), its `tau` from the
//! force-command model; `max_u_mm_s` and `max_tau_cmd` at 0.7 x the
//! unconstrained update's peaks, so both bind. Eq. (5) under the limits.
//!
//! Clarabel gets it in sparse (stage-wise) form, so its KKT system has O(N)
//! nonzeros: per sample k the states `x_k` of the learning model stacked
//! with the force-command model, the scaled inputs `d_k = sqrt(R+S) Delta_k`
//! and the scaled predicted errors `eps_k = sqrt(Q) (e_k - C x_k - D
//! Delta_k)` (the scaling of tests/constrain.rs's dense oracle, which keeps
//! the KKT system well conditioned); the dynamics `x_{k+1} = A x_k + B
//! Delta_k`, `x_0 = 0`, and the error rows as equalities; the cost
//! `1/2 |eps|^2 + 1/2 |d|^2 + (S f / sqrt(R+S))' d` (diagonal); the limits
//! as two-sided linear rows, each divided by its limit.
//!
//! Printed per N: wall time and peak RSS growth (VmHWM after resetting it
//! through /proc/self/clear_refs; "n/a" where the kernel refuses) of each,
//! the ratio, and the relative differences of f (per channel, largest
//! |difference| over largest |f|) and of eq. (5)'s cost. Clarabel stops at
//! 120 s (its `time_limit`) and the row says so.

// The stage-wise rows index several arrays by sample and channel at once.
#![allow(clippy::needless_range_loop)]

use std::path::Path;
use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, ZeroConeT,
};
use milc::config::AxisConfig;
use milc::io::{Feedforward, Trial};
use milc::law::step::learn_step;
use milc::law::{LearningModel, Method, Solver, SolverKind};
use milc::limits::constrained;
use milc::limits::{Limits, OnLimit};
use milc::lti::StateSpace;

const CLARABEL_LIMIT_S: f64 = 120.0;

#[path = "bench_moves.rs"]
mod bench_moves;
use bench_moves::moves;

fn first_trial(cfg: &AxisConfig, model: &LearningModel, tm: &StateSpace, n: usize) -> Trial {
    let b = cfg.blocks().unwrap();
    let ts = cfg.ts();
    let r_d = moves(n, ts);
    let r = milc::law::inverse::inverse_reference(&b.pz, &r_d).unwrap();
    let u = vec![0.0; n];
    let y = model.h.forced_response(&[&u, &r]);
    let y_m: Vec<f64> = y[0].iter().zip(&r).map(|(a, b)| a + b).collect();
    let tau = Some(tm.forced_response(&[&u, &r]).remove(0));
    Trial {
        ts,
        r_d,
        r,
        u,
        y_m,
        y_t: y[1].clone(),
        u_c: None,
        tau,
    }
}

fn peak(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

/// Peak RSS since the last reset, MB, and a reset for the next reading.
fn hwm_mb() -> Option<f64> {
    let t = std::fs::read_to_string("/proc/self/status").ok()?;
    let l = t.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = l.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}
fn reset_hwm() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}
fn rss_mb() -> f64 {
    let t = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    t.lines()
        .find(|l| l.starts_with("VmRSS:"))
        .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}

/// Eq. (5) at `delta` (per channel), O(N) through the model's response.
fn cost(model: &LearningModel, e: &[Vec<f64>], f: &[Vec<f64>], delta: &[Vec<f64>]) -> f64 {
    let w = &model.weights;
    let refs: Vec<&[f64]> = delta.iter().map(|v| v.as_slice()).collect();
    let y = model.h.forced_response(&refs);
    let mut j = 0.0;
    for (i, (ei, yi)) in e.iter().zip(&y).enumerate() {
        j += w.q[i] * ei.iter().zip(yi).map(|(a, b)| (a - b).powi(2)).sum::<f64>();
    }
    for c in 0..delta.len() {
        for (d, fv) in delta[c].iter().zip(&f[c]) {
            j += w.r[c] * d * d + w.s[c] * (fv + d).powi(2);
        }
    }
    j
}

/// Column-wise triplets to CSC (duplicates summed by order, none here).
fn csc(rows: usize, cols: usize, mut t: Vec<(usize, usize, f64)>) -> CscMatrix<f64> {
    t.retain(|x| x.2 != 0.0);
    t.sort_by_key(|x| (x.1, x.0));
    let mut colptr = vec![0usize; cols + 1];
    for x in &t {
        colptr[x.1 + 1] += 1;
    }
    for j in 0..cols {
        colptr[j + 1] += colptr[j];
    }
    let rowval = t.iter().map(|x| x.0).collect();
    let nzval = t.iter().map(|x| x.2).collect();
    CscMatrix::new(rows, cols, colptr, rowval, nzval)
}

struct Sparse {
    delta: Option<Vec<Vec<f64>>>,
    status: SolverStatus,
    iterations: u32,
    nnz_kkt: usize,
}

/// Clarabel on the stage-wise problem (module doc). `lim_rows`: for each
/// limit, (output row of the stacked model or `None` for the input u, its
/// value before the update per sample, the limit).
fn sparse_clarabel(
    model: &LearningModel,
    tm: &StateSpace,
    e: &[Vec<f64>],
    f: &[Vec<f64>],
    u_lim: f64,
    tau0: &[f64],
    tau_lim: f64,
) -> Sparse {
    let h = &model.h;
    let w = &model.weights;
    let (nh, nt) = (h.n_states(), tm.n_states());
    let (m, p) = (h.n_inputs(), h.n_outputs());
    let n = e[0].len();
    let nx = nh + nt;
    // Stacked A, B; C, D of the errors; tau's row.
    let a = |i: usize, j: usize| -> f64 {
        match (i < nh, j < nh) {
            (true, true) => h.a[(i, j)],
            (false, false) => tm.a[(i - nh, j - nh)],
            _ => 0.0,
        }
    };
    let bm = |i: usize, c: usize| {
        if i < nh {
            h.b[(i, c)]
        } else {
            tm.b[(i - nh, c)]
        }
    };
    let sr: Vec<f64> = (0..m).map(|c| (w.r[c] + w.s[c]).sqrt()).collect();
    let sq: Vec<f64> = (0..p).map(|i| w.q[i].sqrt()).collect();
    // The states are carried scaled by the largest sqrt(q), `z = sg x`, so
    // that a dynamics residual weighs as a residual of eps does (unscaled,
    // clarabel ended AlmostSolved with 1e-2 mm dynamics residuals).
    let sg = sq.iter().fold(0.0f64, |m, v| m.max(*v));
    // Variables per sample: [x_k (nx), d_k (m), eps_k (p)].
    let blk = nx + m + p;
    let nv = blk * n;
    let (ix, id, ie) = (
        |k: usize, i| k * blk + i,
        |k: usize, c| k * blk + nx + c,
        |k: usize, i| k * blk + nx + m + i,
    );
    let mut t = Vec::new();
    let mut b = Vec::new();
    let mut row = 0;
    // Dynamics: x_0 = 0; x_{k+1} - A x_k - B D^-1 d_k = 0.
    for i in 0..nx {
        t.push((row, ix(0, i), 1.0));
        b.push(0.0);
        row += 1;
    }
    for k in 0..n - 1 {
        for i in 0..nx {
            t.push((row, ix(k + 1, i), 1.0));
            for j in 0..nx {
                t.push((row, ix(k, j), -a(i, j)));
            }
            for c in 0..m {
                t.push((row, id(k, c), -sg * bm(i, c) / sr[c]));
            }
            b.push(0.0);
            row += 1;
        }
    }
    // Errors: eps_k + sqrt(q) (C x_k + D D^-1 d_k) = sqrt(q) e_k.
    for k in 0..n {
        for i in 0..p {
            t.push((row, ie(k, i), 1.0));
            for j in 0..nh {
                t.push((row, ix(k, j), sq[i] / sg * h.c[(i, j)]));
            }
            for c in 0..m {
                t.push((row, id(k, c), sq[i] * h.d[(i, c)] / sr[c]));
            }
            b.push(sq[i] * e[i][k]);
            row += 1;
        }
    }
    let neq = row;
    // Limits, two-sided, divided by the limit: |f_u + Delta u| <= u_lim,
    // |tau0 + Ct x_k + Dt Delta_k| <= tau_lim.
    for sign in [1.0, -1.0] {
        for k in 0..n {
            t.push((row, id(k, 0), sign / u_lim / sr[0]));
            b.push(1.0 - sign * f[0][k] / u_lim);
            row += 1;
            for j in 0..nt {
                t.push((row, ix(k, nh + j), sign * tm.c[(0, j)] / tau_lim / sg));
            }
            for c in 0..m {
                t.push((row, id(k, c), sign * tm.d[(0, c)] / tau_lim / sr[c]));
            }
            b.push(1.0 - sign * tau0[k] / tau_lim);
            row += 1;
        }
    }
    let nin = row - neq;
    let ac = csc(row, nv, t);
    let mut pt = Vec::new();
    let mut g = vec![0.0; nv];
    for k in 0..n {
        for c in 0..m {
            pt.push((id(k, c), id(k, c), 1.0));
            g[id(k, c)] = w.s[c] * f[c][k] / sr[c];
        }
        for i in 0..p {
            pt.push((ie(k, i), ie(k, i), 1.0));
        }
    }
    let pc = csc(nv, nv, pt);
    let nnz_kkt = ac.nnz() + pc.nnz() + nv + row;
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(200)
        .time_limit(CLARABEL_LIMIT_S)
        .tol_gap_abs(1e-10)
        .tol_gap_rel(1e-10)
        .tol_feas(1e-10)
        .build()
        .unwrap();
    let mut s = DefaultSolver::new(
        &pc,
        &g,
        &ac,
        &b,
        &[ZeroConeT(neq), NonnegativeConeT(nin)],
        settings,
    )
    .unwrap();
    s.solve();
    let status = s.solution.status;
    let ok = matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved);
    let delta = ok.then(|| {
        (0..m)
            .map(|c| (0..n).map(|k| s.solution.x[id(k, c)] / sr[c]).collect())
            .collect()
    });
    Sparse {
        delta,
        status,
        iterations: s.solution.iterations,
        nnz_kkt,
    }
}

fn main() {
    let path = Path::new("configs/axis_x.toml");
    let cfg = AxisConfig::load(path).unwrap();
    let b = cfg.blocks().unwrap();
    let model = LearningModel::new(Method::Milc, &b, &cfg.learning).unwrap();
    let tm = constrained::tau_model(Method::Milc, &b).unwrap();
    println!(
        "on_limit = \"constrain\" against clarabel (sparse stage-wise QP), 2x2 MILC on {}, max_u_mm_s and max_tau_cmd at 0.7 x the unconstrained peaks",
        path.display()
    );
    println!(
        "{:>7} {:>9} {:>9} {:>9} {:>10} {:>10} {:>9} {:>10} {:>10} {:>10}",
        "N",
        "milc s",
        "milc MB",
        "clar s",
        "clar MB",
        "clar/milc",
        "clar it",
        "KKT nnz",
        "f rel",
        "cost rel"
    );
    let hwm_ok = reset_hwm();
    // `--n N`: only that size.
    let args: Vec<String> = std::env::args().collect();
    let only = args
        .iter()
        .position(|a| a == "--n")
        .and_then(|i| args.get(i + 1)?.parse().ok());
    for n in only.map_or(vec![10_000usize, 100_000], |n| vec![n]) {
        let trial = first_trial(&cfg, &model, &tm, n);
        let e = vec![trial.e_c(), trial.e_z()];
        let f = vec![trial.u.clone(), trial.r.clone()];
        // milc: the unconstrained step and the constrained update, as learn.
        let base = rss_mb();
        reset_hwm();
        let t0 = Instant::now();
        let solver = Solver::new(SolverKind::Riccati, &model.h, &model.weights, n).unwrap();
        let step = learn_step(&model, SolverKind::Riccati, &solver, &trial).unwrap();
        let t_plain = t0.elapsed().as_secs_f64();
        let du: Vec<f64> = step.ff.u.iter().zip(&trial.u).map(|(a, b)| a - b).collect();
        let dr: Vec<f64> = step.ff.r.iter().zip(&trial.r).map(|(a, b)| a - b).collect();
        let dtau = tm.forced_response(&[&du, &dr]).remove(0);
        let tau: Vec<f64> = trial
            .tau
            .as_ref()
            .unwrap()
            .iter()
            .zip(&dtau)
            .map(|(a, b)| a + b)
            .collect();
        let lim = Limits {
            max_u_mm_s: Some(0.7 * peak(&step.ff.u)),
            max_tau_cmd: Some(0.7 * peak(&tau)),
            on_limit: OnLimit::Constrain,
            ..Default::default()
        };
        let t1 = Instant::now();
        let mut next: Feedforward = step.ff.clone();
        let rep =
            constrained::apply(&model, Some(&tm), &lim, &trial, &mut next, path, None).unwrap();
        let t_milc = t_plain + t1.elapsed().as_secs_f64();
        let m_milc = hwm_mb().filter(|_| hwm_ok).map(|h| h - base);
        let mine = vec![
            next.u
                .iter()
                .zip(&trial.u)
                .map(|(a, b)| a - b)
                .collect::<Vec<f64>>(),
            next.r.iter().zip(&trial.r).map(|(a, b)| a - b).collect(),
        ];
        drop(solver);
        drop(step);
        // clarabel on the same problem.
        let base = rss_mb();
        reset_hwm();
        let t2 = Instant::now();
        let sp = sparse_clarabel(
            &model,
            &tm,
            &e,
            &f,
            lim.max_u_mm_s.unwrap(),
            trial.tau.as_ref().unwrap(),
            lim.max_tau_cmd.unwrap(),
        );
        let t_cl = t2.elapsed().as_secs_f64();
        let m_cl = hwm_mb().filter(|_| hwm_ok).map(|h| h - base);
        let mb = |v: Option<f64>| v.map_or("n/a".to_string(), |x| format!("{x:.0}"));
        let (f_rel, c_rel) = match &sp.delta {
            Some(d) => {
                let fr = (0..2)
                    .map(|c| {
                        let fm: Vec<f64> = f[c].iter().zip(&mine[c]).map(|(a, b)| a + b).collect();
                        let diff = fm
                            .iter()
                            .zip(f[c].iter().zip(&d[c]))
                            .fold(0.0f64, |m, (a, (fv, dv))| m.max((a - fv - dv).abs()));
                        diff / peak(&fm)
                    })
                    .fold(0.0f64, f64::max);
                let (jm, jc) = (cost(&model, &e, &f, &mine), cost(&model, &e, &f, d));
                (format!("{fr:.1e}"), format!("{:.1e}", (jm - jc) / jc))
            }
            None => ("-".into(), "-".into()),
        };
        let clar_s = if sp.status == SolverStatus::MaxTime {
            format!(">{CLARABEL_LIMIT_S:.0}")
        } else {
            format!("{t_cl:.2}")
        };
        println!(
            "{n:>7} {t_milc:>9.3} {:>9} {clar_s:>9} {:>10} {:>10.0} {:>9} {:>10} {f_rel:>10} {c_rel:>10}",
            mb(m_milc),
            mb(m_cl),
            t_cl / t_milc,
            sp.iterations,
            sp.nnz_kkt,
        );
        println!(
            "{:>7} milc: {} iterations, KKT {:?}; clarabel: {:?}",
            "", rep.iterations, rep.kkt, sp.status
        );
        if sp.status == SolverStatus::MaxTime {
            println!(
                "{:>7} clarabel exceeded {CLARABEL_LIMIT_S:.0} s and was stopped",
                ""
            );
        }
    }
    println!("f rel: per channel, max |f_milc - f_clarabel| / max |f_milc| (the worse channel); cost rel: (J_milc - J_clarabel) / J_clarabel of eq. (5); MB: peak RSS growth during the solve; clar/milc: wall-time ratio");
}
