//! The norm-optimal update under limits: the exact minimiser of a
//! stage-wise convex QP by a primal-dual interior-point method whose Newton
//! steps are Riccati recursions (O(N) time and memory).
//!
//! # The problem
//!
//! The learning model `x_{k+1} = A x_k + B Delta_k`, `x_0 = 0`, with outputs
//! `y_k = C x_k + D Delta_k` of two kinds: `p` cost outputs (the predicted
//! change of the errors, weighted by `W_q`, eq. 5) and `nc` limit outputs
//! `z_k` (already divided by their limit, so that each limit reads
//! `|z_k + o_k| <= 1` with a known offset `o_k`):
//!
//! ```text
//! min  phi(Delta) = sum_k 1/2 |tau_k - y_k|^2_Q + 1/2 |Delta_k|^2_{R+S} + c_k' Delta_k
//! s.t. -1 <= z_k + o_k <= 1          for every limit output and sample
//! ```
//!
//! With `tau_k = e_k` (this trial's error) and `c_k = S f_k`, `2 phi + const`
//! is eq. (5) (`shared/NOTES-riccati.md`'s stage cost); [`super::limits`]
//! also uses it re-centred on the production law's step.
//!
//! # The method
//!
//! Mehrotra's predictor-corrector (Nocedal & Wright, *Numerical
//! Optimization*, 2nd ed., Alg. 16.4, for convex QP), infeasible start, one
//! step length for primal and dual. With slacks `s_u = 1 - (z+o)`,
//! `s_l = 1 + (z+o)` and multipliers `lambda_u, lambda_l >= 0`, the
//! Newton step of the KKT conditions, with `s` and `lambda` eliminated, is
//! the stationarity of an LQ tracking problem with the same dynamics in
//! which every limit output gets the weight `W = lambda_u/s_u +
//! lambda_l/s_l` and a target (`solve_newton`): Rao, Wright & Rawlings,
//! "Application of interior-point methods to model predictive control", J.
//! Optim. Theory Appl. 99(3), 1998. So each Newton step is one Riccati
//! factorisation (`O(n^3)` per sample, `factor`) and two data passes
//! (`O(n (n + m))` per sample: predictor and corrector share the factor),
//! each followed by iterative refinement (the LQ's own gradient at the
//! solution, computed by an adjoint pass, is solved for with the same
//! factor and the correction added).
//!
//! The iteration starts from the unconstrained minimiser (the same Riccati
//! with `W = 0`), the slacks from its limit outputs (at least 0.1) and the
//! multipliers from the duality measure of the cost at no update; it ends
//! when stationarity, primal feasibility and complementarity are all below
//! the tolerances relative to their terms ([`Kkt`]). Limits no
//! feedforward can meet leave the primal residual up while the
//! multipliers grow: after [`MAX_ITER`] iterations that is reported as
//! infeasible, with where the residual is largest.

use crate::error::{Error, Result};

/// Newton iterations before giving up (Mehrotra needs 15-40 on these problems).
pub const MAX_ITER: usize = 150;

/// The stage-wise QP's fixed part: model, weights, limit outputs.
#[derive(Debug, Clone)]
pub struct StageQp {
    pub n: usize,
    pub m: usize,
    /// Cost outputs (first `p` rows of `c`, `d`).
    pub p: usize,
    /// Limit outputs (the next `nc` rows), scaled by 1/limit.
    pub nc: usize,
    /// Row-major: `a` n x n, `b` n x m, `c` (p+nc) x n, `d` (p+nc) x m.
    pub a: Vec<f64>,
    pub b: Vec<f64>,
    pub c: Vec<f64>,
    pub d: Vec<f64>,
    /// `W_q` per cost output.
    pub q: Vec<f64>,
    /// `W_r + W_s` per input.
    pub rs: Vec<f64>,
}

/// One trial's data: targets of the cost outputs, linear input terms,
/// offsets of the limit outputs (scaled), all `N` long.
#[derive(Debug, Clone)]
pub struct QpData<'a> {
    pub target: Vec<&'a [f64]>,
    pub lin: Vec<Vec<f64>>,
    pub offset: Vec<Vec<f64>>,
    /// Added to `phi` so that `2 (phi + constant)` is the reported cost.
    pub constant: f64,
}

/// The KKT residuals of a solution, each relative to the size of its terms.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Kkt {
    /// `max_k |grad phi + H_z' nu|` over the largest of its three terms
    /// (error part, input part, limit part), infinity norms, per input
    /// channel; the worst channel.
    pub stationarity: f64,
    /// The largest excess of a limit output beyond its limit, relative to the limit.
    pub primal_feasibility: f64,
    /// `sum |nu| * slack` (the duality gap) over `phi` (the larger of its
    /// value here and at no update), slacks from the primal solution.
    pub complementarity: f64,
    /// Smallest multiplier sign error (`nu` on the wrong side), relative to `max |nu|`.
    pub dual_feasibility: f64,
}

/// The solution: `Delta` per input, the limit outputs `z + o` (scaled) and
/// multipliers `nu = lambda_u - lambda_l` per limit output (scaled units:
/// `phi` per unit of `z / limit`).
#[derive(Debug, Clone)]
pub struct IpmSolution {
    pub delta: Vec<Vec<f64>>,
    pub z: Vec<Vec<f64>>,
    pub nu: Vec<Vec<f64>>,
    pub iterations: usize,
    pub kkt: Kkt,
    /// `2 (phi + constant)` at the solution.
    pub cost: f64,
}

/// No feedforward meets the limits: the limit output and samples where the
/// last iterate's primal residual was largest.
#[derive(Debug, Clone)]
pub struct Infeasible {
    pub output: usize,
    pub first: usize,
    pub last: usize,
    pub worst: usize,
    pub residual: f64,
}

/// What went wrong.
#[derive(Debug)]
pub enum IpmError {
    Infeasible(Infeasible),
    Other(Error),
}

impl From<Error> for IpmError {
    fn from(e: Error) -> Self {
        IpmError::Other(e)
    }
}

/// The Riccati factor of one Newton step: per sample `K` (m x n) and the
/// Cholesky factor of `G` (m x m, lower), by sample index.
struct Factor {
    k: Vec<f64>,
    l: Vec<f64>,
}

impl StageQp {
    fn np(&self) -> usize {
        self.p + self.nc
    }

    /// The Riccati gain pass for the weights `q` on the cost outputs and
    /// `wc[i][k]` on the limit outputs (see the module doc).
    fn factor(&self, n_s: usize, wc: &[Vec<f64>]) -> Result<Factor> {
        let (n, m, p) = (self.n, self.m, self.p);
        let mut f = Factor {
            k: vec![0.0; n_s * m * n],
            l: vec![0.0; n_s * m * m],
        };
        // The cost outputs' part of Qx, Nx, Ru: the same at every sample.
        let mut qx0 = vec![0.0; n * n];
        let mut nx0 = vec![0.0; n * m];
        let mut ru0 = vec![0.0; m * m];
        for o in 0..p {
            rank_one(&mut qx0, &mut nx0, &mut ru0, self, o, self.q[o]);
        }
        for i in 0..m {
            ru0[i * m + i] += self.rs[i];
        }
        let (a, b) = (&self.a, &self.b);
        let mut pm = vec![0.0; n * n];
        let (mut qx, mut nx, mut ru) = (qx0.clone(), nx0.clone(), ru0.clone());
        let mut pa = vec![0.0; n * n];
        let mut pb = vec![0.0; n * m];
        let mut mm = vec![0.0; m * n];
        let mut g = vec![0.0; m * m];
        for k in (0..n_s).rev() {
            qx.copy_from_slice(&qx0);
            nx.copy_from_slice(&nx0);
            ru.copy_from_slice(&ru0);
            for (i, w) in wc.iter().enumerate() {
                if w[k] != 0.0 {
                    rank_one(&mut qx, &mut nx, &mut ru, self, p + i, w[k]);
                }
            }
            // PA, PB
            for r in 0..n {
                for cidx in 0..n {
                    let mut s = 0.0;
                    for t in 0..n {
                        s += pm[r * n + t] * a[t * n + cidx];
                    }
                    pa[r * n + cidx] = s;
                }
                for cidx in 0..m {
                    let mut s = 0.0;
                    for t in 0..n {
                        s += pm[r * n + t] * b[t * m + cidx];
                    }
                    pb[r * m + cidx] = s;
                }
            }
            // G = Ru + B'PB; M = Nx' + B'PA
            for i in 0..m {
                for j in 0..m {
                    let mut s = ru[i * m + j];
                    for t in 0..n {
                        s += b[t * m + i] * pb[t * m + j];
                    }
                    g[i * m + j] = s;
                }
                for j in 0..n {
                    let mut s = nx[j * m + i];
                    for t in 0..n {
                        s += b[t * m + i] * pa[t * n + j];
                    }
                    mm[i * n + j] = s;
                }
            }
            let l = &mut f.l[k * m * m..(k + 1) * m * m];
            cholesky(&g, m, l).ok_or_else(|| {
                Error::Numeric("constrained update: G = R_u + B'PB is not positive definite".into())
            })?;
            let kk = &mut f.k[k * m * n..(k + 1) * m * n];
            kk.copy_from_slice(&mm);
            for j in 0..n {
                chol_solve_strided(l, m, kk, j, n);
            }
            // P <- Qx + A'PA - M'K
            for r in 0..n {
                for cidx in r..n {
                    let mut s = qx[r * n + cidx];
                    for t in 0..n {
                        s += a[t * n + r] * pa[t * n + cidx];
                    }
                    for t in 0..m {
                        s -= mm[t * n + r] * kk[t * n + cidx];
                    }
                    pm[r * n + cidx] = s;
                }
            }
            for r in 0..n {
                for cidx in 0..r {
                    pm[r * n + cidx] = pm[cidx * n + r];
                }
            }
        }
        Ok(f)
    }

    /// The LQ's solution for output targets `tau` (all `p + nc` outputs;
    /// weights `q` and `wc` as factored) and linear input terms `lin`:
    /// `Delta` and all outputs `y = C x + D Delta`.
    fn solve_lq(
        &self,
        fac: &Factor,
        wc: &[Vec<f64>],
        tau: &[&[f64]],
        lin: &[&[f64]],
        delta: &mut [Vec<f64>],
        y: &mut [Vec<f64>],
    ) {
        let (n, m, p, np) = (self.n, self.m, self.p, self.np());
        let n_s = delta[0].len();
        let (a, b, c, d) = (&self.a, &self.b, &self.c, &self.d);
        let mut pv = vec![0.0; n];
        let mut pn = vec![0.0; n];
        let mut qx = vec![0.0; n];
        let mut rho = vec![0.0; m];
        // kff into delta (then overwritten by the forward pass).
        for k in (0..n_s).rev() {
            qx.iter_mut().for_each(|v| *v = 0.0);
            for i in 0..m {
                rho[i] = lin[i][k];
            }
            for o in 0..np {
                let w = if o < p { self.q[o] } else { wc[o - p][k] };
                let t = tau[o][k];
                if w == 0.0 || t == 0.0 {
                    continue;
                }
                let wt = w * t;
                for j in 0..n {
                    qx[j] -= wt * c[o * n + j];
                }
                for i in 0..m {
                    rho[i] -= wt * d[o * m + i];
                }
            }
            for i in 0..m {
                let mut s = 0.0;
                for t in 0..n {
                    s += b[t * m + i] * pv[t];
                }
                rho[i] += s;
            }
            let kk = &fac.k[k * m * n..(k + 1) * m * n];
            for j in 0..n {
                let mut s = qx[j];
                for t in 0..n {
                    s += a[t * n + j] * pv[t];
                }
                for t in 0..m {
                    s -= kk[t * n + j] * rho[t];
                }
                pn[j] = s;
            }
            std::mem::swap(&mut pv, &mut pn);
            let l = &fac.l[k * m * m..(k + 1) * m * m];
            chol_solve_strided(l, m, &mut rho, 0, 1);
            for i in 0..m {
                delta[i][k] = rho[i];
            }
        }
        let mut x = vec![0.0; n];
        let mut xn = vec![0.0; n];
        let mut dk = vec![0.0; m];
        for k in 0..n_s {
            let kk = &fac.k[k * m * n..(k + 1) * m * n];
            for i in 0..m {
                let mut s = delta[i][k];
                for j in 0..n {
                    s += kk[i * n + j] * x[j];
                }
                dk[i] = -s;
                delta[i][k] = -s;
            }
            stage(self, &x, &dk, |o, v| y[o][k] = v, &mut xn);
            std::mem::swap(&mut x, &mut xn);
        }
    }

    /// The reduced gradient `sum_o H_o' v_o` (x eliminated) of output
    /// adjoints `v[o][k]`, into `g` (per input).
    fn adjoint(&self, v: &[&[f64]], outs: std::ops::Range<usize>, g: &mut [Vec<f64>]) {
        let (n, m) = (self.n, self.m);
        let n_s = g[0].len();
        let (a, b, c, d) = (&self.a, &self.b, &self.c, &self.d);
        let mut mu = vec![0.0; n];
        let mut mn = vec![0.0; n];
        for k in (0..n_s).rev() {
            for i in 0..m {
                let mut s = 0.0;
                for t in 0..n {
                    s += b[t * m + i] * mu[t];
                }
                for (vi, o) in outs.clone().enumerate() {
                    s += d[o * m + i] * v[vi][k];
                }
                g[i][k] = s;
            }
            for j in 0..n {
                let mut s = 0.0;
                for t in 0..n {
                    s += a[t * n + j] * mu[t];
                }
                for (vi, o) in outs.clone().enumerate() {
                    s += c[o * n + j] * v[vi][k];
                }
                mn[j] = s;
            }
            std::mem::swap(&mut mu, &mut mn);
        }
    }

    /// The LQ solve with iterative refinement: the solution's own gradient
    /// (output weights times residuals through the adjoint, plus the input
    /// terms) solved for with the same factor and subtracted, while it
    /// shrinks.
    #[allow(clippy::too_many_arguments)]
    fn solve_refined(
        &self,
        fac: &Factor,
        wc: &[Vec<f64>],
        tau: &[&[f64]],
        lin: &[&[f64]],
        delta: &mut [Vec<f64>],
        y: &mut [Vec<f64>],
        scratch: &mut Scratch,
    ) {
        self.solve_lq(fac, wc, tau, lin, delta, y);
        let (m, p, np) = (self.m, self.p, self.np());
        let mut last = f64::INFINITY;
        for _ in 0..3 {
            // v_o = w_o (y_o - tau_o)
            for o in 0..np {
                for k in 0..y[o].len() {
                    let w = if o < p { self.q[o] } else { wc[o - p][k] };
                    scratch.v[o][k] = w * (y[o][k] - tau[o][k]);
                }
            }
            let vr: Vec<&[f64]> = scratch.v.iter().map(|v| v.as_slice()).collect();
            self.adjoint(&vr, 0..np, &mut scratch.g);
            // Per input channel, relative to that channel's terms (the
            // channels' scales differ by orders of magnitude: `r` moves
            // the table directly, `u` through an integration).
            let mut res: f64 = 0.0;
            for i in 0..m {
                let (mut big, mut r): (f64, f64) = (0.0, 0.0);
                for k in 0..delta[i].len() {
                    let inp = self.rs[i] * delta[i][k] + lin[i][k];
                    big = big.max(scratch.g[i][k].abs()).max(inp.abs());
                    scratch.g[i][k] += inp;
                    r = r.max(scratch.g[i][k].abs());
                }
                if big > 0.0 {
                    res = res.max(r / big);
                }
            }
            if !(res > 1e-15) || res >= 0.5 * last {
                break;
            }
            last = res;
            let zero: Vec<&[f64]> = (0..np).map(|_| scratch.zeros.as_slice()).collect();
            let gl: Vec<&[f64]> = scratch.g.iter().map(|v| v.as_slice()).collect();
            self.solve_lq(fac, wc, &zero, &gl, &mut scratch.dd, &mut scratch.dy);
            for i in 0..m {
                for (a, b) in delta[i].iter_mut().zip(&scratch.dd[i]) {
                    *a += b;
                }
            }
            for o in 0..np {
                for (a, b) in y[o].iter_mut().zip(&scratch.dy[o]) {
                    *a += b;
                }
            }
        }
    }
}

/// Work buffers of the refinement.
struct Scratch {
    v: Vec<Vec<f64>>,
    g: Vec<Vec<f64>>,
    dd: Vec<Vec<f64>>,
    dy: Vec<Vec<f64>>,
    zeros: Vec<f64>,
}

/// `Qx += w c_o c_o'`, `Nx += w c_o d_o'`, `Ru += w d_o d_o'`.
fn rank_one(qx: &mut [f64], nx: &mut [f64], ru: &mut [f64], s: &StageQp, o: usize, w: f64) {
    let (n, m) = (s.n, s.m);
    let co = &s.c[o * n..(o + 1) * n];
    let dof = &s.d[o * m..(o + 1) * m];
    for r in 0..n {
        let wc = w * co[r];
        if wc == 0.0 {
            continue;
        }
        for j in 0..n {
            qx[r * n + j] += wc * co[j];
        }
        for j in 0..m {
            nx[r * m + j] += wc * dof[j];
        }
    }
    for r in 0..m {
        let wd = w * dof[r];
        for j in 0..m {
            ru[r * m + j] += wd * dof[j];
        }
    }
}

/// Cholesky `g = L L'` (lower, row-major); `None` if not positive definite.
fn cholesky(g: &[f64], m: usize, l: &mut [f64]) -> Option<()> {
    l.iter_mut().for_each(|v| *v = 0.0);
    for i in 0..m {
        for j in 0..=i {
            let mut s = g[i * m + j];
            for t in 0..j {
                s -= l[i * m + t] * l[j * m + t];
            }
            if i == j {
                if !(s > 0.0) {
                    return None;
                }
                l[i * m + i] = s.sqrt();
            } else {
                l[i * m + j] = s / l[j * m + j];
            }
        }
    }
    Some(())
}

/// Solve `L L' x = b` in place for the column `b[col + i * stride]`.
fn chol_solve_strided(l: &[f64], m: usize, b: &mut [f64], col: usize, stride: usize) {
    for i in 0..m {
        let mut s = b[col + i * stride];
        for t in 0..i {
            s -= l[i * m + t] * b[col + t * stride];
        }
        b[col + i * stride] = s / l[i * m + i];
    }
    for i in (0..m).rev() {
        let mut s = b[col + i * stride];
        for t in i + 1..m {
            s -= l[t * m + i] * b[col + t * stride];
        }
        b[col + i * stride] = s / l[i * m + i];
    }
}

fn amax(v: &[Vec<f64>]) -> f64 {
    v.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()))
}

/// Tolerances the iteration runs to (below the 1e-8 the sidecar promises,
/// so that the residuals recomputed from the rounded output still pass).
const TOL_STAT: f64 = 1e-10;
const TOL_PRIMAL: f64 = 1e-10;
const TOL_COMP: f64 = 1e-12;

/// Past convergence the Newton steps lose accuracy (the weights
/// `lambda / s` of the binding limits grow without bound and an error in
/// `dz` comes back multiplied by them in `dlambda`), so the iteration also
/// stops, returning its best iterate, once that met the residuals the
/// report promises with this margin and the current one is far worse.
const STALL_OK: f64 = 1e-9;

/// Minimise the QP (module doc).
pub fn solve(qp: &StageQp, data: &QpData) -> std::result::Result<IpmSolution, IpmError> {
    let (m, p, nc, np) = (qp.m, qp.p, qp.nc, qp.np());
    let n_s = data.lin[0].len();
    let zeros = vec![0.0; n_s];
    let mut scratch = Scratch {
        v: vec![vec![0.0; n_s]; np],
        g: vec![vec![0.0; n_s]; m],
        dd: vec![vec![0.0; n_s]; m],
        dy: vec![vec![0.0; n_s]; np],
        zeros: zeros.clone(),
    };
    let lin: Vec<&[f64]> = data.lin.iter().map(|v| v.as_slice()).collect();
    // The unconstrained minimiser: the start.
    let mut wc = vec![vec![0.0; n_s]; nc];
    let mut delta = vec![vec![0.0; n_s]; m];
    let mut y = vec![vec![0.0; n_s]; np];
    let mut tau: Vec<Vec<f64>> = vec![vec![0.0; n_s]; nc];
    {
        let fac = qp.factor(n_s, &wc)?;
        let t: Vec<&[f64]> = data
            .target
            .iter()
            .copied()
            .chain(tau.iter().map(|v| v.as_slice()))
            .collect();
        qp.solve_refined(&fac, &wc, &t, &lin, &mut delta, &mut y, &mut scratch);
    }
    let phi_at = |delta: &[Vec<f64>], y: &[Vec<f64>]| -> f64 {
        let mut s = data.constant;
        for o in 0..p {
            s += 0.5
                * qp.q[o]
                * y[o]
                    .iter()
                    .zip(data.target[o])
                    .map(|(a, b)| (b - a) * (b - a))
                    .sum::<f64>();
        }
        for i in 0..m {
            s += delta[i]
                .iter()
                .zip(&data.lin[i])
                .map(|(d, c)| 0.5 * qp.rs[i] * d * d + c * d)
                .sum::<f64>();
        }
        s
    };
    let phi0 = {
        let mut s = data.constant;
        for o in 0..p {
            s += 0.5 * qp.q[o] * data.target[o].iter().map(|v| v * v).sum::<f64>();
        }
        s
    };
    let zf = |y: &[Vec<f64>], i: usize, k: usize| y[p + i][k] + data.offset[i][k];
    // Slacks and multipliers.
    let n_ineq = (2 * nc * n_s).max(1) as f64;
    let phi_scale = phi0
        .abs()
        .max(phi_at(&delta, &y).abs())
        .max(f64::MIN_POSITIVE);
    let mu0 = phi_scale / n_ineq;
    let mut su = vec![vec![0.0; n_s]; nc];
    let mut sl = vec![vec![0.0; n_s]; nc];
    let mut lu = vec![vec![0.0; n_s]; nc];
    let mut ll = vec![vec![0.0; n_s]; nc];
    for i in 0..nc {
        for k in 0..n_s {
            let z = zf(&y, i, k);
            su[i][k] = (1.0 - z).max(0.1);
            sl[i][k] = (1.0 + z).max(0.1);
            lu[i][k] = mu0 / su[i][k];
            ll[i][k] = mu0 / sl[i][k];
        }
    }
    if nc == 0 {
        let kkt = Kkt::default();
        let cost = 2.0 * phi_at(&delta, &y);
        return Ok(IpmSolution {
            delta,
            z: vec![],
            nu: vec![],
            iterations: 0,
            kkt,
            cost,
        });
    }
    let mut d_new = vec![vec![0.0; n_s]; m];
    let mut y_new = vec![vec![0.0; n_s]; np];
    let mut dsu = vec![vec![0.0; n_s]; nc];
    let mut dsl = dsu.clone();
    let mut dlu = dsu.clone();
    let mut dll = dsu.clone();
    let mut rcu = dsu.clone();
    let mut rcl = dsu.clone();
    let mut iterations = 0;
    struct Best {
        merit: f64,
        delta: Vec<Vec<f64>>,
        y: Vec<Vec<f64>>,
        lu: Vec<Vec<f64>>,
        ll: Vec<Vec<f64>>,
    }
    let mut best: Option<Best> = None;
    loop {
        // Residuals and the stopping test.
        let mut rp: f64 = 0.0;
        let mut gap = 0.0;
        for i in 0..nc {
            for k in 0..n_s {
                let z = zf(&y, i, k);
                rp = rp
                    .max((su[i][k] + z - 1.0).abs())
                    .max((sl[i][k] - z - 1.0).abs());
                gap += su[i][k] * lu[i][k] + sl[i][k] * ll[i][k];
            }
        }
        let phi = phi_at(&delta, &y);
        let scale = phi.abs().max(phi0.abs()).max(f64::MIN_POSITIVE);
        let nu: Vec<Vec<f64>> = (0..nc)
            .map(|i| lu[i].iter().zip(&ll[i]).map(|(a, b)| a - b).collect())
            .collect();
        let stat = stationarity(qp, data, &delta, &y, &nu, &mut scratch);
        if stat <= TOL_STAT && rp <= TOL_PRIMAL && gap / scale <= TOL_COMP {
            break;
        }
        let merit = stat.max(rp).max(gap / scale);
        if best.as_ref().is_none_or(|b: &Best| merit < b.merit) {
            best = Some(Best {
                merit,
                delta: delta.clone(),
                y: y.clone(),
                lu: lu.clone(),
                ll: ll.clone(),
            });
        } else if let Some(b) = best
            .as_ref()
            .filter(|b| b.merit <= STALL_OK && merit > 100.0 * b.merit)
        {
            delta = b.delta.clone();
            y = b.y.clone();
            lu = b.lu.clone();
            ll = b.ll.clone();
            break;
        }
        if iterations >= MAX_ITER {
            if rp > 1e-6 {
                return Err(IpmError::Infeasible(worst_residual(&su, &sl, &y, data, p)));
            }
            return Err(IpmError::Other(Error::Numeric(format!(
                "constrained update: the interior-point method did not converge in {MAX_ITER} iterations \
                 (stationarity {stat:.1e}, primal {rp:.1e}, complementarity {:.1e})",
                gap / scale
            ))));
        }
        iterations += 1;
        let mu = gap / n_ineq;
        for i in 0..nc {
            for k in 0..n_s {
                wc[i][k] = lu[i][k] / su[i][k] + ll[i][k] / sl[i][k];
            }
        }
        let fac = qp.factor(n_s, &wc)?;
        // Predictor (sigma = 0), then the corrector with its second-order term.
        for i in 0..nc {
            for k in 0..n_s {
                rcu[i][k] = su[i][k] * lu[i][k];
                rcl[i][k] = sl[i][k] * ll[i][k];
            }
        }
        let mut alpha = 0.0;
        for pass in 0..2 {
            // Targets of the limit outputs: t = zbar - beta / W (module doc).
            for i in 0..nc {
                for k in 0..n_s {
                    let z = zf(&y, i, k);
                    let ru = su[i][k] + z - 1.0;
                    let rl = sl[i][k] - z - 1.0;
                    let beta = lu[i][k] - ll[i][k] + (lu[i][k] * ru - rcu[i][k]) / su[i][k]
                        - (ll[i][k] * rl - rcl[i][k]) / sl[i][k];
                    tau[i][k] = y[p + i][k] - beta / wc[i][k];
                }
            }
            let t: Vec<&[f64]> = data
                .target
                .iter()
                .copied()
                .chain(tau.iter().map(|v| v.as_slice()))
                .collect();
            qp.solve_refined(&fac, &wc, &t, &lin, &mut d_new, &mut y_new, &mut scratch);
            // ds, dlambda from dz; the longest step to the boundary.
            let mut amax_step: f64 = 1.0;
            for i in 0..nc {
                for k in 0..n_s {
                    let z = zf(&y, i, k);
                    let ru = su[i][k] + z - 1.0;
                    let rl = sl[i][k] - z - 1.0;
                    let dz = y_new[p + i][k] - y[p + i][k];
                    dsu[i][k] = -ru - dz;
                    dsl[i][k] = -rl + dz;
                    dlu[i][k] = (-rcu[i][k] - lu[i][k] * dsu[i][k]) / su[i][k];
                    dll[i][k] = (-rcl[i][k] - ll[i][k] * dsl[i][k]) / sl[i][k];
                    for (v, dv) in [
                        (su[i][k], dsu[i][k]),
                        (sl[i][k], dsl[i][k]),
                        (lu[i][k], dlu[i][k]),
                        (ll[i][k], dll[i][k]),
                    ] {
                        if dv < 0.0 {
                            amax_step = amax_step.min(-v / dv);
                        }
                    }
                }
            }
            if pass == 0 {
                let mut g_aff = 0.0;
                for i in 0..nc {
                    for k in 0..n_s {
                        g_aff += (su[i][k] + amax_step * dsu[i][k])
                            * (lu[i][k] + amax_step * dlu[i][k])
                            + (sl[i][k] + amax_step * dsl[i][k])
                                * (ll[i][k] + amax_step * dll[i][k]);
                    }
                }
                let sigma = (g_aff / n_ineq / mu).clamp(0.0, 1.0).powi(3);
                for i in 0..nc {
                    for k in 0..n_s {
                        rcu[i][k] += dsu[i][k] * dlu[i][k] - sigma * mu;
                        rcl[i][k] += dsl[i][k] * dll[i][k] - sigma * mu;
                    }
                }
            } else {
                alpha = (0.995 * amax_step).min(1.0);
                if amax_step >= 1.0 {
                    alpha = 1.0;
                }
            }
        }
        for i in 0..m {
            for (a, b) in delta[i].iter_mut().zip(&d_new[i]) {
                *a += alpha * (b - *a);
            }
        }
        for o in 0..np {
            for (a, b) in y[o].iter_mut().zip(&y_new[o]) {
                *a += alpha * (b - *a);
            }
        }
        for i in 0..nc {
            for k in 0..n_s {
                su[i][k] += alpha * dsu[i][k];
                sl[i][k] += alpha * dsl[i][k];
                lu[i][k] += alpha * dlu[i][k];
                ll[i][k] += alpha * dll[i][k];
            }
        }
    }
    let mut nu: Vec<Vec<f64>> = (0..nc)
        .map(|i| lu[i].iter().zip(&ll[i]).map(|(a, b)| a - b).collect())
        .collect();
    if let Some((d, yy, nn)) = polish(qp, data, &delta, &y, &nu, &wc, &mut scratch)? {
        delta = d;
        y = yy;
        nu = nn;
    }
    let z: Vec<Vec<f64>> = (0..nc)
        .map(|i| (0..n_s).map(|k| zf(&y, i, k)).collect())
        .collect();
    let kkt = kkt_of(qp, data, &delta, &y, &z, &nu, &mut scratch, phi0);
    let cost = 2.0 * phi_at(&delta, &y);
    Ok(IpmSolution {
        delta,
        z,
        nu,
        iterations,
        kkt,
        cost,
    })
}

/// The polish after the interior-point iteration (as OSQP's, Stellato et
/// al., Math. Prog. Comp. 12, 2020, but with the method of multipliers
/// instead of a direct solve): the binding limits (multiplier on the side
/// of a slack below 1e-6) held as equalities `z = +-1` and the rest
/// dropped, `min phi + nu'(z - b) + rho/2 |z - b|^2` minimised by the same
/// Riccati with the fixed weight `rho` on the binding samples, and `nu <-
/// nu + rho (z - b)`, until `z = b` to rounding. Near the end the
/// interior-point weights `lambda / s` grow without bound and the Newton
/// steps lose accuracy in the directions the cost weighs little (the
/// shipped weights give cond(X) ~ 1e11); a fixed `rho` does not. Kept only
/// if the other limits still hold and no multiplier changed sign (then
/// the active set was the right one and the result solves the KKT
/// conditions more accurately); `None` otherwise.
fn polish(
    qp: &StageQp,
    data: &QpData,
    delta: &[Vec<f64>],
    y: &[Vec<f64>],
    nu: &[Vec<f64>],
    w_ipm: &[Vec<f64>],
    scratch: &mut Scratch,
) -> Result<Option<(Vec<Vec<f64>>, Vec<Vec<f64>>, Vec<Vec<f64>>)>> {
    let (m, p, nc, np) = (qp.m, qp.p, qp.nc, qp.np());
    let n_s = delta[0].len();
    let zf = |y: &[Vec<f64>], i: usize, k: usize| y[p + i][k] + data.offset[i][k];
    // The binding samples and their side.
    let mut side = vec![vec![0.0; n_s]; nc];
    let mut rho = vec![0.0; nc];
    let mut any = false;
    for i in 0..nc {
        let mut wmax: f64 = 0.0;
        for k in 0..n_s {
            let z = zf(y, i, k);
            if nu[i][k] > 0.0 && z > 1.0 - 1e-6 {
                side[i][k] = 1.0;
            } else if nu[i][k] < 0.0 && z < -1.0 + 1e-6 {
                side[i][k] = -1.0;
            } else {
                continue;
            }
            any = true;
            wmax = wmax.max(w_ipm[i][k]);
        }
        rho[i] = 1e-6 * wmax;
    }
    if !any {
        return Ok(None);
    }
    let wc: Vec<Vec<f64>> = (0..nc)
        .map(|i| {
            (0..n_s)
                .map(|k| if side[i][k] != 0.0 { rho[i] } else { 0.0 })
                .collect()
        })
        .collect();
    let fac = qp.factor(n_s, &wc)?;
    let lin: Vec<&[f64]> = data.lin.iter().map(|v| v.as_slice()).collect();
    let mut nu_a: Vec<Vec<f64>> = (0..nc)
        .map(|i| {
            (0..n_s)
                .map(|k| if side[i][k] != 0.0 { nu[i][k] } else { 0.0 })
                .collect()
        })
        .collect();
    let mut d = delta.to_vec();
    let mut yy = y.to_vec();
    let mut tau = vec![vec![0.0; n_s]; nc];
    let mut last = f64::INFINITY;
    for _ in 0..50 {
        for i in 0..nc {
            for k in 0..n_s {
                if side[i][k] != 0.0 {
                    // 1/2 rho (zbar + o - b + nu/rho)^2: target b - o - nu/rho.
                    tau[i][k] = side[i][k] - data.offset[i][k] - nu_a[i][k] / rho[i];
                }
            }
        }
        let t: Vec<&[f64]> = data
            .target
            .iter()
            .copied()
            .chain(tau.iter().map(|v| v.as_slice()))
            .collect();
        qp.solve_refined(&fac, &wc, &t, &lin, &mut d, &mut yy, scratch);
        let mut viol: f64 = 0.0;
        for i in 0..nc {
            for k in 0..n_s {
                if side[i][k] != 0.0 {
                    let r = zf(&yy, i, k) - side[i][k];
                    nu_a[i][k] += rho[i] * r;
                    viol = viol.max(r.abs());
                }
            }
        }
        if viol <= 1e-15 || viol >= 0.5 * last {
            break;
        }
        last = viol;
    }
    let _ = (m, np);
    for i in 0..nc {
        for k in 0..n_s {
            let z = zf(&yy, i, k);
            if side[i][k] == 0.0 && z.abs() > 1.0 + 1e-12 {
                return Ok(None);
            }
            if side[i][k] * nu_a[i][k] < 0.0 {
                return Ok(None);
            }
        }
    }
    Ok(Some((d, yy, nu_a)))
}

/// Relative stationarity of `(delta, nu)`: the reduced gradient of the
/// Lagrangian over the largest of its terms (see [`Kkt`]).
fn stationarity(
    qp: &StageQp,
    data: &QpData,
    delta: &[Vec<f64>],
    y: &[Vec<f64>],
    nu: &[Vec<f64>],
    s: &mut Scratch,
) -> f64 {
    let (m, p, nc) = (qp.m, qp.p, qp.nc);
    for o in 0..p {
        for k in 0..y[o].len() {
            s.v[o][k] = qp.q[o] * (y[o][k] - data.target[o][k]);
        }
    }
    let vr: Vec<&[f64]> = s.v[..p].iter().map(|v| v.as_slice()).collect();
    self_adjoint(qp, &vr, 0..p, &mut s.g);
    let nr: Vec<&[f64]> = nu.iter().map(|v| v.as_slice()).collect();
    self_adjoint(qp, &nr, p..p + nc, &mut s.dd);
    // Per input channel (see `solve_refined`), the worst channel.
    let mut worst: f64 = 0.0;
    for i in 0..m {
        let (mut e_part, mut in_part, mut lim_part, mut res): (f64, f64, f64, f64) =
            (0.0, 0.0, 0.0, 0.0);
        for k in 0..delta[i].len() {
            let inp = qp.rs[i] * delta[i][k] + data.lin[i][k];
            e_part = e_part.max(s.g[i][k].abs());
            in_part = in_part.max(inp.abs());
            lim_part = lim_part.max(s.dd[i][k].abs());
            res = res.max((s.g[i][k] + inp + s.dd[i][k]).abs());
        }
        let big = e_part.max(in_part).max(lim_part);
        if big > 0.0 {
            worst = worst.max(res / big);
        }
    }
    worst
}

fn self_adjoint(qp: &StageQp, v: &[&[f64]], outs: std::ops::Range<usize>, g: &mut [Vec<f64>]) {
    qp.adjoint(v, outs, g);
}

/// The KKT residuals of a primal-dual pair (see [`Kkt`]); public through
/// [`check`] for the sidecar's recomputation.
#[allow(clippy::too_many_arguments)]
fn kkt_of(
    qp: &StageQp,
    data: &QpData,
    delta: &[Vec<f64>],
    y: &[Vec<f64>],
    z: &[Vec<f64>],
    nu: &[Vec<f64>],
    s: &mut Scratch,
    phi0: f64,
) -> Kkt {
    let stat = stationarity(qp, data, delta, y, nu, s);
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
            if slack < 0.0 {
                wrong = wrong.max(nk.abs() / nmax);
            }
        }
    }
    let mut phi = data.constant;
    for o in 0..qp.p {
        phi += 0.5
            * qp.q[o]
            * y[o]
                .iter()
                .zip(data.target[o])
                .map(|(a, b)| (b - a) * (b - a))
                .sum::<f64>();
    }
    for i in 0..qp.m {
        phi += delta[i]
            .iter()
            .zip(&data.lin[i])
            .map(|(d, c)| 0.5 * qp.rs[i] * d * d + c * d)
            .sum::<f64>();
    }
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
    let y = outputs(qp, delta);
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
    kkt_of(qp, data, delta, &y, &z, nu, &mut s, phi0)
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
fn stage(qp: &StageQp, x: &[f64], dk: &[f64], mut out: impl FnMut(usize, f64), xn: &mut [f64]) {
    let (n, m, np) = (qp.n, qp.m, qp.np());
    for o in 0..np {
        let mut s = 0.0;
        for j in 0..n {
            s += qp.c[o * n + j] * x[j];
        }
        for i in 0..m {
            s += qp.d[o * m + i] * dk[i];
        }
        out(o, s);
    }
    for r in 0..n {
        let mut s = 0.0;
        for j in 0..n {
            s += qp.a[r * n + j] * x[j];
        }
        for i in 0..m {
            s += qp.b[r * m + i] * dk[i];
        }
        xn[r] = s;
    }
}

/// Where the primal residual of the last iterate is largest: the limit
/// output and the window around its worst sample where it stays above a
/// tenth of that.
fn worst_residual(
    su: &[Vec<f64>],
    sl: &[Vec<f64>],
    y: &[Vec<f64>],
    data: &QpData,
    p: usize,
) -> Infeasible {
    let res = |i: usize, k: usize| {
        let z = y[p + i][k] + data.offset[i][k];
        (su[i][k] + z - 1.0).abs().max((sl[i][k] - z - 1.0).abs())
    };
    let (mut wi, mut wk, mut wv) = (0, 0, -1.0);
    for i in 0..su.len() {
        for k in 0..su[i].len() {
            let r = res(i, k);
            if r > wv {
                (wi, wk, wv) = (i, k, r);
            }
        }
    }
    let (mut first, mut last) = (wk, wk);
    while first > 0 && res(wi, first - 1) > 0.1 * wv {
        first -= 1;
    }
    while last + 1 < su[wi].len() && res(wi, last + 1) > 0.1 * wv {
        last += 1;
    }
    Infeasible {
        output: wi,
        first,
        last,
        worst: wk,
        residual: wv,
    }
}
