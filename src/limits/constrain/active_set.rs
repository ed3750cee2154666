//! The first method tried: a primal-dual active-set method (Hintermueller,
//! Ito & Kunisch, SIAM J. Optim. 13(3), 2003) on ONE Riccati factor, that
//! of the unconstrained problem.
//!
//! With the binding samples `A` held as equalities `z_A = b_A` (`b = +-1`,
//! the side), the minimiser is the dual one: `Delta(nu) = argmin phi +
//! nu' z_A`, one LQ solve with the linear term `nu` on the limit outputs
//! (the factor does not change: the limits enter linearly), and `nu` solves
//! `J nu = z_A(0) - b_A` with `J = H_A X^{-1} H_A'` (symmetric positive
//! definite: `X = H' W_q H + W_r + W_s`, eq. 5's normal matrix), by
//! conjugate gradients, each product `J p` one LQ solve. Then samples
//! beyond their limit join `A` and multipliers of the wrong sign leave,
//! until neither happens: the KKT conditions hold exactly.
//!
//! The set starts from the unconstrained minimiser's violations, or from
//! a previous trial's binding windows and multipliers ([`WarmStart`]: the
//! update converges over the trials, and so does where the limits bind).
//! Its cost is one gain pass (`O(N n^3)`, the same as the unconstrained
//! update's) plus `O(N n (n + m))` per CG step, against one gain pass per
//! Newton step for the interior-point method (module doc); with the
//! drive's limits binding at a few short windows (the issue-24 bench:
//! 2 samples at N = 1e5) a handful of CG steps in one or two rounds. When
//! it does not settle in [`MAX_ROUNDS`] rounds, or its certificate misses
//! the tolerances, the interior-point method runs instead.

use super::exact::{cg_multipliers, correct_set, CG_DONE};
use super::*;

/// Active-set rounds before handing over to the interior-point method.
pub const MAX_ROUNDS: usize = 25;

/// Conjugate-gradient steps per round at most.
const MAX_CG: usize = 400;

/// Rounds whose CG ends above [`CG_DONE`] before the method hands over.
const STALLED_ROUNDS: usize = 2;

/// Where the limits bound in a previous solve: per limit output and
/// sample, the side (`1.0` upper, `-1.0` lower, `0.0` free) and the
/// multiplier `nu` in the QP's scaled units (`phi` per unit of `z`).
#[derive(Debug, Clone, Default)]
pub struct WarmStart {
    pub side: Vec<Vec<f64>>,
    pub nu: Vec<Vec<f64>>,
}

/// What the active-set method did besides its answer.
#[derive(Debug, Clone, Copy, Default)]
pub struct ActiveStats {
    pub rounds: usize,
    pub cg_steps: usize,
}

/// The active-set method (module doc): `Ok(None)` when it did not settle
/// or its KKT residuals miss the tolerances.
#[allow(clippy::too_many_arguments)]
pub(super) fn solve_active_set(
    qp: &StageQp,
    data: &QpData,
    fac: &Factor,
    delta0: &[Vec<f64>],
    y0: &[Vec<f64>],
    warm: Option<&WarmStart>,
    phi0: f64,
    scratch: &mut Scratch,
) -> Result<Option<(IpmSolution, ActiveStats)>> {
    let (m, p, nc, np) = (qp.m, qp.p, qp.nc, qp.np());
    let n_s = delta0[0].len();
    let zf = |y: &[Vec<f64>], i: usize, k: usize| y[p + i][k] + data.offset[i][k];
    let wc = vec![vec![0.0; n_s]; nc];
    let lin: Vec<&[f64]> = data.lin.iter().map(|v| v.as_slice()).collect();
    let zeros = scratch.zeros.clone();
    let mut side = vec![vec![0.0; n_s]; nc];
    let mut nu = vec![vec![0.0; n_s]; nc];
    let warm = warm.filter(|w| {
        w.side.len() == nc && w.nu.len() == nc && w.side.iter().chain(&w.nu).all(|v| v.len() == n_s)
    });
    for i in 0..nc {
        for k in 0..n_s {
            let z = zf(y0, i, k);
            if let Some(w) = warm {
                if w.side[i][k] != 0.0 && w.side[i][k] * w.nu[i][k] >= 0.0 {
                    side[i][k] = w.side[i][k].signum();
                    nu[i][k] = w.nu[i][k];
                    continue;
                }
            }
            if z > 1.0 {
                side[i][k] = 1.0;
            } else if z < -1.0 {
                side[i][k] = -1.0;
            }
        }
    }
    let mut stats = ActiveStats::default();
    let mut stalled = 0;
    let mut d = delta0.to_vec();
    let mut yy = y0.to_vec();
    let mut dp = vec![vec![0.0; n_s]; m];
    let mut yp = vec![vec![0.0; n_s]; np];
    let mut g = vec![vec![0.0; n_s]; nc];
    let targets: Vec<&[f64]> = data
        .target
        .iter()
        .copied()
        .chain((0..nc).map(|_| zeros.as_slice()))
        .collect();
    let zero_t: Vec<&[f64]> = (0..np).map(|_| zeros.as_slice()).collect();
    let zero_l: Vec<&[f64]> = (0..m).map(|_| zeros.as_slice()).collect();
    // The solve at `nu` (objective `phi + nu' z`): `glin = -nu`.
    let full = |nu: &[Vec<f64>],
                g: &mut Vec<Vec<f64>>,
                d: &mut [Vec<f64>],
                yy: &mut [Vec<f64>],
                scratch: &mut Scratch| {
        for (gi, ni) in g.iter_mut().zip(nu) {
            for (a, b) in gi.iter_mut().zip(ni) {
                *a = -b;
            }
        }
        qp.refine(fac, &wc, &targets, &lin, g, d, yy, scratch, 3, false);
    };
    let mut r = vec![vec![0.0; n_s]; nc];
    let resid = |yy: &[Vec<f64>], side: &[Vec<f64>], r: &mut Vec<Vec<f64>>| {
        for i in 0..nc {
            for k in 0..n_s {
                r[i][k] = if side[i][k] != 0.0 {
                    zf(yy, i, k) - side[i][k]
                } else {
                    0.0
                };
            }
        }
    };
    loop {
        stats.rounds += 1;
        if stats.rounds > MAX_ROUNDS {
            return Ok(None);
        }
        // The equality-constrained minimiser on `A` by CG on `nu_A`.
        if nu.iter().flatten().any(|v| *v != 0.0) || stats.rounds > 1 {
            full(&nu, &mut g, &mut d, &mut yy, scratch);
        }
        resid(&yy, &side, &mut r);
        // J p: the limit outputs of the solve with only `-p' z`.
        let product = |(g, scratch): &mut (&mut Vec<Vec<f64>>, &mut Scratch),
                       pdir: &[Vec<f64>],
                       dp: &mut [Vec<f64>],
                       yp: &mut [Vec<f64>]| {
            for i in 0..nc {
                for k in 0..n_s {
                    g[i][k] = if side[i][k] != 0.0 { pdir[i][k] } else { 0.0 };
                }
            }
            let _ = qp.refine(fac, &wc, &zero_t, &zero_l, g, dp, yp, scratch, 1, false);
        };
        let refresh = |(g, scratch): &mut (&mut Vec<Vec<f64>>, &mut Scratch),
                       nu: &[Vec<f64>],
                       d: &mut [Vec<f64>],
                       yy: &mut [Vec<f64>],
                       r: &mut Vec<Vec<f64>>| {
            full(nu, g, d, yy, scratch);
            resid(yy, &side, r);
        };
        let cg = cg_multipliers(
            &mut (&mut g, &mut *scratch),
            &side,
            p,
            (MAX_CG, 6),
            &mut nu,
            &mut r,
            (&mut d, &mut yy),
            (&mut dp, &mut yp),
            product,
            refresh,
        );
        stats.cg_steps += cg;
        // CG on the unconstrained factor's `J` converges slowly on a long
        // run of binding samples (its condition grows with the run, see
        // `exact::BOOST`): the interior-point method and the exact solve,
        // whose penalty adapts, take over instead of 25 rounds of it
        // (4 s at N = 800 on the shipped axis with `max_u_mm_s = 45`).
        if amax(&r) > CG_DONE {
            stalled += 1;
            if stalled >= STALLED_ROUNDS {
                return Ok(None);
            }
        }
        if trace() {
            let na: usize = side.iter().flatten().filter(|s| **s != 0.0).count();
            eprintln!(
                "TRACE active set round {}: |A| {na}, {cg} CG steps, |r| {:.2e}",
                stats.rounds,
                amax(&r)
            );
        }
        let changed = correct_set(&mut side, &mut nu, |i, k| zf(&yy, i, k));
        if changed {
            continue;
        }
        // The binding set is settled: the last solve at `nu` with its
        // residuals in compensated arithmetic (`refine` with `exact`), and
        // the certificate from the same exact outputs.
        for (gi, ni) in g.iter_mut().zip(&nu) {
            for (a, b) in gi.iter_mut().zip(ni) {
                *a = -b;
            }
        }
        qp.refine(
            fac, &wc, &targets, &lin, &g, &mut d, &mut yy, scratch, 3, true,
        );
        let (y_exact, ey) = outputs_compensated(qp, &d, &data.target);
        yy = y_exact;
        let z: Vec<Vec<f64>> = (0..nc)
            .map(|i| (0..n_s).map(|k| zf(&yy, i, k)).collect())
            .collect();
        let kkt = kkt_of(qp, data, &d, &yy, &z, &nu, Some(&ey), scratch, phi0);
        if trace() {
            eprintln!("TRACE active set kkt {kkt:?}");
        }
        if !(kkt.stationarity <= TOL_STAT_ACTIVE
            && kkt.primal_feasibility <= TOL_PRIMAL
            && kkt.complementarity <= TOL_COMP)
        {
            return Ok(None);
        }
        let cost = 2.0 * phi_of(qp, data, &d, &yy);
        return Ok(Some((
            IpmSolution {
                delta: d,
                z,
                nu,
                iterations: stats.rounds,
                kkt,
                cost,
                active_set: Some(stats),
            },
            stats,
        )));
    }
}
