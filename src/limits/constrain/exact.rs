//! The exact solve on a binding set: equality constraints by the method of
//! multipliers with conjugate gradients, then primal-dual active-set corrections.

use super::*;

/// The penalty per limit output for [`active_solve`]: the weight at which
/// the output's own term in the stage matrices is as large as the cost's
/// along it, `min(c'Pc / |c|^4, d'Gd / |d|^4)` with the stationary `P`,
/// `G` (the cost's `Q_x`, `R_u` without one): a penalty of the problem's
/// own scale in the limit's direction, so that the factor stays as well
/// conditioned as the unconstrained one. (For a limit model appended with
/// states the cost does not weigh, `c'Pc` is near zero and so is the
/// penalty: the method of multipliers is then the plain dual method, with
/// conjugate gradients as fast on these problems: 1-5 steps per round.)
pub(super) fn penalties(qp: &StageQp, st: Option<&Stationary>) -> Vec<f64> {
    let (n, m, p) = (qp.n, qp.m, qp.p);
    let (pm, g) = match st {
        Some(s) => {
            let mut g = vec![0.0; m * m];
            for i in 0..m {
                for j in 0..m {
                    g[i * m + j] = (0..m).map(|t| s.l[i * m + t] * s.l[j * m + t]).sum();
                }
            }
            (s.p.clone(), g)
        }
        None => {
            let (qx0, _, ru0) = qp.base_stage();
            (qx0, ru0)
        }
    };
    let pscale = pm.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let quad = |v: &[f64], mat: &[f64], k: usize| -> (f64, f64) {
        let mut q = 0.0;
        for r in 0..k {
            for c in 0..k {
                q += v[r] * mat[r * k + c] * v[c];
            }
        }
        let n2: f64 = v.iter().map(|x| x * x).sum();
        (q, n2)
    };
    (0..qp.nc)
        .map(|i| {
            let o = p + i;
            let (qc, nc2) = quad(&qp.c[o * n..(o + 1) * n], &pm, n);
            let (qd, nd2) = quad(&qp.d[o * m..(o + 1) * m], &g, m);
            // `c'Pc` at the rounding of `P` (a limit model's appended
            // states, which the cost does not weigh: 1e-21 for
            // `max_motor_vel_mm_s`) gives no scale: [`probe_penalties`].
            let a = if nc2 > 0.0 && qc > 1e-12 * pscale * nc2 {
                qc / (nc2 * nc2)
            } else {
                f64::INFINITY
            };
            let b = if nd2 > 0.0 && qd > 0.0 {
                qd / (nd2 * nd2)
            } else {
                f64::INFINITY
            };
            a.min(b)
        })
        .collect()
}

/// The penalty of a limit output whose direction the stage matrices give
/// no scale for ([`penalties`] not finite: a limit on a limit model's
/// appended states alone, `max_motor_vel_mm_s`, `max_motor_acc_mm_s2`,
/// `max_deflection_um`): `1 / J_kk` with `J = H_z X^{-1} H_z'` at the
/// middle binding sample `k`, the same scale the stage-matrix estimate
/// approximates (`1 / X^{-1}_kk` along the limit), read off one LQ solve
/// with the unit linear term at `k` on the unconstrained factor. A
/// penalty of 1e-21 (`c'Pc` at rounding) left the exact solve the plain
/// dual method, whose CG stalled at |r| 3e-4 with 281 of 300 samples
/// binding `max_motor_vel_mm_s` at 0.4x its peak.
fn probe_penalties(
    qp: &StageQp,
    st: Option<&Stationary>,
    side: &[Vec<f64>],
    rho: &mut [f64],
) -> Result<()> {
    let (m, p, nc, np) = (qp.m, qp.p, qp.nc, qp.np());
    let n_s = side[0].len();
    let wc = vec![vec![0.0; n_s]; nc];
    let fac = qp.factor(n_s, &wc, st)?;
    let zeros = vec![0.0; n_s];
    let t: Vec<&[f64]> = (0..np).map(|_| zeros.as_slice()).collect();
    let lin: Vec<&[f64]> = (0..m).map(|_| zeros.as_slice()).collect();
    let mut d = vec![vec![0.0; n_s]; m];
    let mut y = vec![vec![0.0; n_s]; np];
    for i in 0..nc {
        if rho[i].is_finite() && rho[i] > 0.0 {
            continue;
        }
        let bound: Vec<usize> = (0..n_s).filter(|&k| side[i][k] != 0.0).collect();
        let Some(&k) = bound.get(bound.len() / 2) else {
            rho[i] = 1.0; // not binding: its penalty multiplies nothing
            continue;
        };
        let mut glin = vec![vec![0.0; n_s]; nc];
        glin[i][k] = 1.0;
        qp.solve_lq(&fac, &wc, &t, &lin, &glin, &mut d, &mut y);
        let jkk = y[p + i][k].abs();
        if jkk > 0.0 {
            rho[i] = 1.0 / jkk;
        }
    }
    Ok(())
}

/// Active-set corrections of [`active_solve`] before it gives up.
const SET_ROUNDS: usize = 6;

/// Conjugate-gradient steps of one [`active_solve`] round at most (the
/// recurrence's residual replaced by the true one every 25): `CG_STEPS.0`
/// while the penalty may still be raised ([`BOOST`]; at a penalty that
/// suits the binding set CG needs 1-15), `CG_STEPS.1` at the largest.
const CG_STEPS: (usize, usize) = (30, 200);

/// The binding set's residual `|z_A - b_A|` (scaled: a fraction of the
/// limit) at which its CG counts as converged: 100x below the primal
/// tolerance the iteration stops on.
pub(super) const CG_DONE: f64 = 1e-12;

/// The factor by which [`active_solve`] raises the penalty when CG does
/// not converge, and how often at most. The method of multipliers' CG
/// solves `J_rho nu = r` with `J_rho = J (I + rho J)^{-1}`, `J = H_A X^{-1}
/// H_A'`, whose eigenvalues times `rho` lie in `[rho j_min / (1 + rho
/// j_min), 1)`: its condition is at most `1 + 1 / (rho j_min)` and CG's
/// rate follows (Nocedal & Wright Sec. 5.1, 17.3). The starting penalty
/// is the limit direction's own curvature, about `1 / X^{-1}_kk`, which
/// suffices while the binding samples are few; a long run of them has
/// smooth multiplier patterns with `j_min` far below the diagonal (`j_min
/// >= sigma_min(H_A)^2 / lambda_max(X)`, cond(X) ~ 1e11 with the shipped
/// weights): on the shipped axis with `max_u_mm_s = 45` (475 binding
/// samples of 800) CG left `|r|` at 1e-1 after 200 steps at the starting
/// penalty, 3e-14 after 100 steps at 1e4 times it and 4e-15 after 11
/// steps at 1e6. A larger penalty adds to the factor's conditioning only
/// along the binding directions, which the constraints fix; the
/// stationarity read 3e-16 at 1e6.
const BOOST: f64 = 100.0;
const MAX_BOOSTS: usize = 5;

/// The exact minimiser on the binding set the interior-point iterate
/// points at (the usual end of an interior-point QP solve, e.g. Gondzio's
/// or OSQP's polish; Nocedal & Wright Sec. 16.4-16.5): with the binding
/// samples `A` (multiplier on the side of a limit within 1e-6 of it) held
/// as equalities `z_A = b_A` and the rest dropped, the equality-constrained
/// QP is solved by the method of multipliers with a penalty `rho` on
/// `A` (one Riccati factor, raised by [`BOOST`] while CG does not
/// converge; its weights stay moderate: the interior-point
/// weights `lambda / s` grow without bound and with them the Newton steps'
/// error in the directions eq. (5) weighs little, cond(X) ~ 1e11 with the
/// shipped weights), its multiplier update accelerated by conjugate
/// gradients: `z_A(nu) - b_A = r(0) - J nu` with `J = H_A X_rho^{-1} H_A'`
/// symmetric positive definite, each product `J p` one data pass with
/// refinement. Then the active set is corrected as a primal-dual active-set
/// step (Hintermueller, Ito & Kunisch, SIAM J. Optim. 13(3), 2003): samples
/// beyond their limit join, multipliers of the wrong sign leave, until
/// neither happens (a few rounds at most, else `None` and the
/// interior-point iteration goes on).
pub(super) fn active_solve(
    qp: &StageQp,
    data: &QpData,
    st: Option<&Stationary>,
    y: &[Vec<f64>],
    nu: &[Vec<f64>],
    scratch: &mut Scratch,
) -> Result<Option<(Vec<Vec<f64>>, Vec<Vec<f64>>, Vec<Vec<f64>>)>> {
    let (m, p, nc, np) = (qp.m, qp.p, qp.nc, qp.np());
    let n_s = y[0].len();
    let zf = |y: &[Vec<f64>], i: usize, k: usize| y[p + i][k] + data.offset[i][k];
    let mut side = vec![vec![0.0; n_s]; nc];
    for i in 0..nc {
        for k in 0..n_s {
            let z = zf(y, i, k);
            if nu[i][k] > 0.0 && z > 1.0 - 1e-6 {
                side[i][k] = 1.0;
            } else if nu[i][k] < 0.0 && z < -1.0 + 1e-6 {
                side[i][k] = -1.0;
            }
        }
    }
    let mut rho = penalties(qp, st);
    if rho.iter().any(|r| !r.is_finite() || !(*r > 0.0)) {
        probe_penalties(qp, st, &side, &mut rho)?;
    }
    if trace() {
        let na: usize = side.iter().flatten().filter(|s| **s != 0.0).count();
        eprintln!("TRACE active: rho {rho:?} |A| {na}");
    }
    if rho.iter().any(|r| !r.is_finite() || !(*r > 0.0)) {
        // A limit output the cost does not see at all: no scale to take.
        return Ok(None);
    }
    let lin: Vec<&[f64]> = data.lin.iter().map(|v| v.as_slice()).collect();
    let zeros = scratch.zeros.clone();
    let mut nu_a: Vec<Vec<f64>> = (0..nc)
        .map(|i| {
            (0..n_s)
                .map(|k| if side[i][k] != 0.0 { nu[i][k] } else { 0.0 })
                .collect()
        })
        .collect();
    let mut d = vec![vec![0.0; n_s]; m];
    let mut yy = vec![vec![0.0; n_s]; np];
    let mut dp = vec![vec![0.0; n_s]; m];
    let mut yp = vec![vec![0.0; n_s]; np];
    let mut tau = vec![vec![0.0; n_s]; nc];
    let (mut rounds, mut boosts, mut max_boosts) = (0, 0, MAX_BOOSTS);
    while rounds < SET_ROUNDS {
        if !side.iter().flatten().any(|s| *s != 0.0) {
            return Ok(None);
        }
        let wc: Vec<Vec<f64>> = (0..nc)
            .map(|i| {
                (0..n_s)
                    .map(|k| if side[i][k] != 0.0 { rho[i] } else { 0.0 })
                    .collect()
            })
            .collect();
        let fac = match qp.factor(n_s, &wc, st) {
            Ok(f) => f,
            // The raised penalty outgrew the factor's precision (a limit
            // on the state alone: `c'Pc` grows with it): back to the last
            // penalty that factored, raised no further.
            Err(_) if boosts > 0 => {
                boosts -= 1;
                max_boosts = boosts;
                rho.iter_mut().for_each(|r| *r /= BOOST);
                continue;
            }
            Err(_) => return Ok(None),
        };
        // The full solve at nu: 1/2 rho (zbar + o - b + nu/rho)^2.
        let full = |nu_a: &[Vec<f64>],
                    tau: &mut [Vec<f64>],
                    d: &mut [Vec<f64>],
                    yy: &mut [Vec<f64>],
                    scratch: &mut Scratch| {
            for i in 0..nc {
                for k in 0..n_s {
                    tau[i][k] = if side[i][k] != 0.0 {
                        side[i][k] - data.offset[i][k] - nu_a[i][k] / rho[i]
                    } else {
                        0.0
                    };
                }
            }
            let t = targets(data, tau);
            let res = qp.refine(&fac, &wc, &t, &lin, &[], d, yy, scratch, 3, false);
            if trace() {
                eprintln!("TRACE active full solve: refinement residual {res:.2e}");
            }
        };
        full(&nu_a, &mut tau, &mut d, &mut yy, scratch);
        let resid = |yy: &[Vec<f64>], r: &mut Vec<Vec<f64>>| {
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
        let mut r = vec![vec![0.0; n_s]; nc];
        resid(&yy, &mut r);
        let zl: Vec<&[f64]> = (0..m).map(|_| zeros.as_slice()).collect();
        // J p: the outputs of the solve with only the linear term p on A.
        let product = |(tau, scratch): &mut (&mut Vec<Vec<f64>>, &mut Scratch),
                       pdir: &[Vec<f64>],
                       dp: &mut [Vec<f64>],
                       yp: &mut [Vec<f64>]| {
            for i in 0..nc {
                for k in 0..n_s {
                    tau[i][k] = if side[i][k] != 0.0 {
                        pdir[i][k] / rho[i]
                    } else {
                        0.0
                    };
                }
            }
            let t: Vec<&[f64]> = (0..p)
                .map(|_| zeros.as_slice())
                .chain(tau.iter().map(|v| v.as_slice()))
                .collect();
            let _ = qp.refine(&fac, &wc, &t, &zl, &[], dp, yp, scratch, 3, false);
        };
        let refresh = |(tau, scratch): &mut (&mut Vec<Vec<f64>>, &mut Scratch),
                       nu_a: &[Vec<f64>],
                       d: &mut [Vec<f64>],
                       yy: &mut [Vec<f64>],
                       r: &mut Vec<Vec<f64>>| {
            full(nu_a, tau, d, yy, scratch);
            resid(yy, r);
        };
        let cg = cg_multipliers(
            &mut (&mut tau, &mut *scratch),
            &side,
            p,
            if boosts < max_boosts {
                (CG_STEPS.0, 2)
            } else {
                (CG_STEPS.1, 8)
            },
            &mut nu_a,
            &mut r,
            (&mut d, &mut yy),
            (&mut dp, &mut yp),
            product,
            refresh,
        );
        if trace() {
            eprintln!(
                "TRACE active round: rho x {:.0e}, {cg} CG steps, |r| {:.2e}",
                BOOST.powi(boosts as i32),
                amax(&r)
            );
        }
        // CG did not converge: the penalty is too small for this binding
        // set (see [`BOOST`]); again from the multipliers reached.
        if amax(&r) > CG_DONE && boosts < max_boosts {
            boosts += 1;
            rho.iter_mut().for_each(|r| *r *= BOOST);
            continue;
        }
        rounds += 1;
        // The multipliers of the stationarity this solve meets: nu + rho r.
        for i in 0..nc {
            for k in 0..n_s {
                if side[i][k] != 0.0 {
                    nu_a[i][k] += rho[i] * r[i][k];
                }
            }
        }
        let changed = correct_set(&mut side, &mut nu_a, |i, k| zf(&yy, i, k));
        if !changed {
            return Ok(Some((d, yy, nu_a)));
        }
        if trace() {
            eprintln!("TRACE active set changed");
        }
    }
    Ok(None)
}

/// One conjugate-gradient step on the binding samples (`side != 0`), shared
/// by the active-set method and the exact solve: `alpha = rr / p'Jp`,
/// Conjugate gradients on the binding samples' multipliers `nu`, from the
/// residual `r` of a full solve at `nu` (`d`, `yy` its update and outputs):
/// `product(ctx, p, dp, yp)` is the solve with only the direction `p`
/// (`J p` in `yp`'s limit outputs), `refresh(ctx, nu, d, yy, r)` the full
/// solve again with its true residual. Every 25 steps, or when the
/// recurrence says converged, the true residual replaces the recurrence's
/// (CG's recurrences drift), at most `max_restarts` times. Shared by the
/// active-set method and the exact solve, which differ in the product
/// (plain dual or penalty) and the limits. Returns the steps taken.
#[allow(clippy::too_many_arguments)]
pub(super) fn cg_multipliers<S>(
    ctx: &mut S,
    side: &[Vec<f64>],
    p: usize,
    (max_steps, max_restarts): (usize, usize),
    nu: &mut [Vec<f64>],
    r: &mut Vec<Vec<f64>>,
    (d, yy): (&mut [Vec<f64>], &mut [Vec<f64>]),
    (dp, yp): (&mut [Vec<f64>], &mut [Vec<f64>]),
    product: impl Fn(&mut S, &[Vec<f64>], &mut [Vec<f64>], &mut [Vec<f64>]),
    refresh: impl Fn(&mut S, &[Vec<f64>], &mut [Vec<f64>], &mut [Vec<f64>], &mut Vec<Vec<f64>>),
) -> usize {
    let dot = |a: &[Vec<f64>], b: &[Vec<f64>]| -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| x.iter().zip(y).map(|(u, v)| u * v).sum::<f64>())
            .sum()
    };
    let mut pdir = r.clone();
    let mut rr = dot(r, r);
    let mut cg = 0;
    let mut restarts = 0;
    loop {
        if amax(r) <= 1e-14 || cg >= max_steps {
            break;
        }
        cg += 1;
        product(ctx, &pdir, dp, yp);
        let Some(alpha) = cg_update(side, &pdir, &yp[p..], rr, nu, r) else {
            break;
        };
        for (a, b) in d.iter_mut().zip(dp.iter()) {
            a.iter_mut().zip(b).for_each(|(x, y)| *x -= alpha * y);
        }
        for (a, b) in yy.iter_mut().zip(yp.iter()) {
            a.iter_mut().zip(b).for_each(|(x, y)| *x -= alpha * y);
        }
        let rr_new = dot(r, r);
        if cg % 25 == 0 || amax(r) <= 1e-14 {
            refresh(ctx, nu, d, yy, r);
            pdir.clone_from(r);
            rr = dot(r, r);
            restarts += 1;
            if restarts > max_restarts {
                break;
            }
            continue;
        }
        let beta = rr_new / rr;
        rr = rr_new;
        for (pi, ri) in pdir.iter_mut().zip(r.iter()) {
            for (pk, rk) in pi.iter_mut().zip(ri) {
                *pk = rk + beta * *pk;
            }
        }
    }
    cg
}

/// `nu += alpha p`, `r -= alpha Jp` (`jp`: the limit outputs of the solve
/// with `p`). `None` when `p'Jp <= 0`: the direction carries no curvature
/// (rounding on a converged system), so CG stops.
pub(super) fn cg_update(
    side: &[Vec<f64>],
    pdir: &[Vec<f64>],
    jp: &[Vec<f64>],
    rr: f64,
    nu: &mut [Vec<f64>],
    r: &mut [Vec<f64>],
) -> Option<f64> {
    let on = |i: usize, k: usize| side[i][k] != 0.0;
    let mut pjp = 0.0;
    for (i, row) in pdir.iter().enumerate() {
        for (k, pk) in row.iter().enumerate().filter(|&(k, _)| on(i, k)) {
            pjp += pk * jp[i][k];
        }
    }
    if !(pjp > 0.0) {
        return None;
    }
    let alpha = rr / pjp;
    for (i, row) in pdir.iter().enumerate() {
        for (k, pk) in row.iter().enumerate().filter(|&(k, _)| on(i, k)) {
            nu[i][k] += alpha * pk;
            r[i][k] -= alpha * jp[i][k];
        }
    }
    Some(alpha)
}

/// The primal-dual active-set correction (Hintermueller, Ito & Kunisch
/// 2003), shared by the active-set method and the exact solve: a free
/// sample beyond its limit (`z` of output `i`, sample `k`, past `+-1` by
/// more than rounding) joins on that side, a bound one whose multiplier
/// has the wrong sign leaves (its `nu` zeroed). True when the set changed.
pub(super) fn correct_set(
    side: &mut [Vec<f64>],
    nu: &mut [Vec<f64>],
    z: impl Fn(usize, usize) -> f64,
) -> bool {
    let mut changed = false;
    for (i, (si, ni)) in side.iter_mut().zip(nu.iter_mut()).enumerate() {
        for (k, (sk, nk)) in si.iter_mut().zip(ni.iter_mut()).enumerate() {
            if *sk == 0.0 {
                let zk = z(i, k);
                if zk > 1.0 + 1e-12 {
                    *sk = 1.0;
                    changed = true;
                } else if zk < -1.0 - 1e-12 {
                    *sk = -1.0;
                    changed = true;
                }
            } else if *sk * *nk < 0.0 {
                *sk = 0.0;
                *nk = 0.0;
                changed = true;
            }
        }
    }
    changed
}
