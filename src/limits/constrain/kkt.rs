//! The KKT residuals of a primal-dual pair and the system's outputs: what
//! the iteration stops on and what the sidecar's residuals are recomputed with.

use super::*;

/// Relative stationarity of `(delta, nu)`: the reduced gradient of the
/// Lagrangian over the largest of its terms (see [`Kkt`]).
pub(super) fn stationarity(
    qp: &StageQp,
    data: &QpData,
    delta: &[Vec<f64>],
    y: &[Vec<f64>],
    nu: &[Vec<f64>],
    ey: Option<&[Vec<f64>]>,
    s: &mut Scratch,
) -> f64 {
    let (m, p, nc) = (qp.m, qp.p, qp.nc);
    let n_s = delta[0].len();
    for o in 0..p {
        for k in 0..n_s {
            let r = match ey {
                Some(ey) => ey[o][k],
                None => y[o][k] - data.target[o][k],
            };
            s.v[o][k] = qp.q[o] * r;
        }
    }
    let nr: Vec<&[f64]> = nu.iter().map(|v| v.as_slice()).collect();
    // The error part's own two terms, H' W_q y (the model's) and
    // H' W_q target (= that minus the error part): near the optimum the
    // error part of a channel the cost weighs little is a small
    // difference of them (module doc of [`Kkt`]).
    let mut model = vec![vec![0.0; n_s]; m];
    {
        let vr: Vec<&[f64]> = s.v[..p].iter().map(|v| v.as_slice()).collect();
        qp.adjoint(&vr, 0..p, &mut s.g);
    }
    qp.adjoint(&nr, p..p + nc, &mut s.dd);
    for o in 0..p {
        for k in 0..n_s {
            s.v[o][k] = qp.q[o] * y[o][k];
        }
    }
    {
        let vr: Vec<&[f64]> = s.v[..p].iter().map(|v| v.as_slice()).collect();
        qp.adjoint(&vr, 0..p, &mut model);
    }
    // Per input channel (see `refine`), the worst channel.
    let mut worst: f64 = 0.0;
    for i in 0..m {
        let (mut e_part, mut in_part, mut lim_part, mut res): (f64, f64, f64, f64) =
            (0.0, 0.0, 0.0, 0.0);
        let mut sides: f64 = 0.0;
        for k in 0..n_s {
            let inp = qp.rs[i] * delta[i][k] + data.lin[i][k];
            e_part = e_part.max(s.g[i][k].abs());
            sides = sides
                .max(model[i][k].abs())
                .max((model[i][k] - s.g[i][k]).abs());
            in_part = in_part.max(inp.abs());
            lim_part = lim_part.max(s.dd[i][k].abs());
            res = res.max((s.g[i][k] + inp + s.dd[i][k]).abs());
        }
        let big = e_part.max(sides).max(in_part).max(lim_part);
        if trace() {
            eprintln!("TRACE stationarity channel {i}: error {e_part:.3e} (model {sides:.3e}) input {in_part:.3e} limit {lim_part:.3e} residual {res:.3e}");
        }
        if big > 0.0 {
            worst = worst.max(res / big);
        }
    }
    worst
}

/// The KKT residuals of a primal-dual pair (see [`Kkt`]); public through
/// [`check`] for the sidecar's recomputation.
#[allow(clippy::too_many_arguments)]
pub(super) fn kkt_of(
    qp: &StageQp,
    data: &QpData,
    delta: &[Vec<f64>],
    y: &[Vec<f64>],
    z: &[Vec<f64>],
    nu: &[Vec<f64>],
    ey: Option<&[Vec<f64>]>,
    s: &mut Scratch,
    phi0: f64,
) -> Kkt {
    let stat = stationarity(qp, data, delta, y, nu, ey, s);
    let mut primal: f64 = 0.0;
    let mut gap = 0.0;
    let mut wrong: f64 = 0.0;
    let nmax = amax(nu).max(f64::MIN_POSITIVE);
    for (zi, ni) in z.iter().zip(nu) {
        for (&zk, &nk) in zi.iter().zip(ni) {
            primal = primal.max(zk.abs() - 1.0);
            // nu > 0 acts on the upper limit, nu < 0 on the lower one.
            let slack = if nk >= 0.0 { 1.0 - zk } else { 1.0 + zk };
            gap += nk.abs() * slack.abs();
            // A multiplier pushing an output away from a limit it is not
            // even nearer to than to the opposite one (a sign error; a
            // slack below zero by rounding is primal feasibility's).
            if nk != 0.0 && slack > 1.0 {
                wrong = wrong.max(nk.abs() / nmax);
            }
        }
    }
    let phi = phi_of(qp, data, delta, y);
    let scale = phi.abs().max(phi0.abs()).max(f64::MIN_POSITIVE);
    Kkt {
        stationarity: stat,
        primal_feasibility: primal.max(0.0),
        complementarity: gap / scale,
        dual_feasibility: wrong,
    }
}

/// The KKT residuals of a given `delta` and multipliers `nu` (scaled
/// units) for this QP: what the sidecar's residuals are recomputed with.
/// The errors `y - target` are simulated in compensated arithmetic
/// ([`outputs_compensated`]): near the optimum they are a small difference
/// of large outputs, and in plain floating point their rounding alone,
/// weighted by `W_q` and carried back through `H'`, are of the order
/// of the 1e-8 promised at N = 1e5 (the iteration's own plain residual
/// read 1.5e-10 where this one read 5e-8: hence the solver's last solve
/// refines with these residuals, `StageQp::refine` with `exact`).
pub fn check(qp: &StageQp, data: &QpData, delta: &[Vec<f64>], nu: &[Vec<f64>]) -> Kkt {
    let (m, np) = (qp.m, qp.np());
    let n_s = delta[0].len();
    let mut s = Scratch {
        v: vec![vec![0.0; n_s]; np],
        g: vec![vec![0.0; n_s]; m],
        dd: vec![vec![0.0; n_s]; m],
        dy: vec![vec![0.0; n_s]; np],
        zeros: vec![0.0; n_s],
    };
    let (y, ey) = outputs_compensated(qp, delta, &data.target);
    let z: Vec<Vec<f64>> = (0..qp.nc)
        .map(|i| {
            y[qp.p + i]
                .iter()
                .zip(&data.offset[i])
                .map(|(a, b)| a + b)
                .collect()
        })
        .collect();
    let phi0 = data.constant
        + (0..qp.p)
            .map(|o| 0.5 * qp.q[o] * data.target[o].iter().map(|v| v * v).sum::<f64>())
            .sum::<f64>();
    kkt_of(qp, data, delta, &y, &z, nu, Some(&ey), &mut s, phi0)
}

/// All outputs `C x + D Delta` of the QP's system for `delta`.
pub fn outputs(qp: &StageQp, delta: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let (n, m, np) = (qp.n, qp.m, qp.np());
    let n_s = delta[0].len();
    let mut y = vec![vec![0.0; n_s]; np];
    let mut x = vec![0.0; n];
    let mut xn = vec![0.0; n];
    let mut dk = vec![0.0; m];
    for k in 0..n_s {
        for (i, v) in dk.iter_mut().enumerate() {
            *v = delta[i][k];
        }
        stage(qp, &x, &dk, |o, v| y[o][k] = v, &mut xn);
        std::mem::swap(&mut x, &mut xn);
    }
    y
}

/// One sample of the QP's system: the outputs `C x + D d` (each handed to
/// `out(o, value)`) and the next state `A x + B d` into `xn`.
pub(super) fn stage(
    qp: &StageQp,
    x: &[f64],
    dk: &[f64],
    mut out: impl FnMut(usize, f64),
    xn: &mut [f64],
) {
    let (n, m, np) = (qp.n, qp.m, qp.np());
    // C x, then D d, per output.
    let mut ys = [0.0f64; 16];
    let mut yv;
    let y: &mut [f64] = if np <= 16 {
        &mut ys[..np]
    } else {
        yv = vec![0.0; np];
        &mut yv
    };
    y.iter_mut().for_each(|v| *v = 0.0);
    for &(o, j, v) in &qp.nz_c {
        y[o as usize] += v * x[j as usize];
    }
    for (o, yo) in y.iter().enumerate() {
        let mut s = *yo;
        for i in 0..m {
            s += qp.d[o * m + i] * dk[i];
        }
        out(o, s);
    }
    for r in 0..n {
        let mut s = 0.0;
        for i in 0..m {
            s += qp.b[r * m + i] * dk[i];
        }
        xn[r] = s;
    }
    for &(r, j, v) in &qp.nz_a {
        xn[r as usize] += v * x[j as usize];
    }
    flush_subnormal(xn);
}

/// Subnormal state entries set to zero. The data passes of a conjugate-
/// gradient product `J p` are impulse responses from a few binding
/// samples; over a long horizon their tails decay into the subnormal
/// range and, on a slow mode (`x * 0.9999` rounds back to `x` there),
/// stay in it, and an operation on a subnormal costs the FPU ~100
/// cycles. At N = 1e6 (`scripts/bench.sh --constrained`, 1 active-set
/// round, 5 CG steps) 68 % of the time was in [`stage`], and the learn
/// took 62.7 s of CPU (28x the 2.2 s at N = 1e5); with the flush 18.3 s,
/// the sidecar's KKT residuals unchanged. Values below 2.2e-308 change no
/// sum these passes form.
#[inline]
pub(super) fn flush_subnormal(v: &mut [f64]) {
    for x in v.iter_mut() {
        if x.abs() < f64::MIN_POSITIVE {
            *x = 0.0;
        }
    }
}

/// `a + b` exactly as `s + e` (Knuth's TwoSum).
#[inline]
fn two_sum(a: f64, b: f64) -> (f64, f64) {
    let s = a + b;
    let bb = s - a;
    (s, (a - (s - bb)) + (b - bb))
}

/// A double-double accumulator `hi + lo` (Ogita, Rump & Oishi, "Accurate
/// sum and dot product", SIAM J. Sci. Comput. 26(6), 2005: Dot2): every
/// product's and sum's rounding error kept in `lo`.
#[derive(Clone, Copy, Default)]
struct Dd {
    hi: f64,
    lo: f64,
}

impl Dd {
    #[inline]
    fn add_prod(&mut self, a: f64, x: Dd) {
        let p = a * x.hi;
        let pe = a.mul_add(x.hi, -p);
        let (s, se) = two_sum(self.hi, p);
        self.hi = s;
        self.lo += se + pe + a * x.lo;
    }
    #[inline]
    fn norm(self) -> Dd {
        let (hi, lo) = two_sum(self.hi, self.lo);
        Dd { hi, lo }
    }
}

/// All outputs of the QP's system for `delta` (as [`outputs`]) and the
/// cost outputs' residuals `y - target`, the states and outputs carried in
/// double-double arithmetic (about 2^-106 relative per operation), so
/// that the residuals are exact to the rounding of the result.
pub fn outputs_compensated(
    qp: &StageQp,
    delta: &[Vec<f64>],
    target: &[&[f64]],
) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let (n, m, p, np) = (qp.n, qp.m, qp.p, qp.np());
    let n_s = delta[0].len();
    let mut y = vec![vec![0.0; n_s]; np];
    let mut ey = vec![vec![0.0; n_s]; p];
    let mut x = vec![Dd::default(); n];
    let mut xn = vec![Dd::default(); n];
    let mut yo = vec![Dd::default(); np];
    for k in 0..n_s {
        yo.iter_mut().for_each(|v| *v = Dd::default());
        for &(o, j, v) in &qp.nz_c {
            yo[o as usize].add_prod(v, x[j as usize]);
        }
        for (o, acc) in yo.iter_mut().enumerate() {
            add_inputs(acc, &qp.d[o * m..(o + 1) * m], delta, k);
            let v = acc.norm();
            y[o][k] = v.hi;
            if o < p {
                let (s, e) = two_sum(v.hi, -target[o][k]);
                ey[o][k] = s + (e + v.lo);
            }
        }
        xn.iter_mut().for_each(|v| *v = Dd::default());
        for (r, acc) in xn.iter_mut().enumerate() {
            add_inputs(acc, &qp.b[r * m..(r + 1) * m], delta, k);
        }
        for &(r, j, v) in &qp.nz_a {
            xn[r as usize].add_prod(v, x[j as usize]);
        }
        for v in xn.iter_mut() {
            *v = v.norm();
        }
        std::mem::swap(&mut x, &mut xn);
    }
    (y, ey)
}

/// `acc += row . delta[.][k]`, the inputs at sample `k` through one row of
/// `B` or `D`, in double-double (the order of the sum is the row's).
fn add_inputs(acc: &mut Dd, row: &[f64], delta: &[Vec<f64>], k: usize) {
    for (i, &c) in row.iter().enumerate() {
        acc.add_prod(
            c,
            Dd {
                hi: delta[i][k],
                lo: 0.0,
            },
        );
    }
}
