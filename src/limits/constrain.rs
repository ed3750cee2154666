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
//! is eq. (5) (`shared/NOTES-riccati.md`'s stage cost); [`crate::limits`]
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
//! the corrector followed by one round of iterative refinement (the LQ's
//! own gradient at the solution, computed by an adjoint pass, is solved
//! for with the same factor and the correction added). The factor keeps
//! the stationary gains where no limit weight acts ([`Stationary`]).
//!
//! The iteration starts from the unconstrained minimiser (the same Riccati
//! with `W = 0`), the slacks from its limit outputs (at least 0.1) and the
//! multipliers from the duality measure of the cost at no update. Once the
//! iterate is at the limits' boundary (primal residual 1e-8, duality gap
//! 1e-9 relative) the binding set it points at is solved exactly
//! (`active_solve`: equality constraints by the method of multipliers with
//! conjugate gradients, then primal-dual active-set corrections) and that
//! is the answer when its KKT residuals pass; otherwise the iteration goes
//! on until stationarity, primal feasibility and complementarity are all
//! below the tolerances relative to their terms ([`Kkt`]). The
//! interior-point iterate alone stops short: the weights `lambda / s` of
//! the binding samples grow without bound, and with cond(X) ~ 1e11 its
//! cost stayed 4e-8 (MILC) and its `f` 9e-4 (DILC) from a dense QP's. Limits no
//! feedforward can meet leave the primal residual up while the
//! multipliers grow: after [`MAX_ITER`] iterations that is reported as
//! infeasible, with where the residual is largest.

use crate::error::{Error, Result};

/// Newton iterations before giving up (Mehrotra needs 15-40 on these problems).
pub const MAX_ITER: usize = 150;

/// The stage-wise QP's fixed part: model, weights, limit outputs.
#[derive(Debug, Clone)]
#[non_exhaustive]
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
    /// The nonzeros `(row, column, value)` of `a` and `c`, for the data
    /// passes (the appended limit models make `a` block diagonal).
    nz_a: Vec<(u32, u32, f64)>,
    nz_c: Vec<(u32, u32, f64)>,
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
/// Cholesky factor of `G` (m x m, lower), stored once per distinct stage:
/// `idx[k]` is sample `k`'s slot; slot 0 holds the stationary gains (when
/// there are any), shared by every sample where no limit weight acts and
/// `P` has reached the stationary solution (see [`Stationary`]).
struct Factor {
    k: Vec<f64>,
    l: Vec<f64>,
    idx: Vec<u32>,
}

impl Factor {
    fn k_at(&self, k: usize, m: usize, n: usize) -> &[f64] {
        let s = self.idx[k] as usize;
        &self.k[s * m * n..(s + 1) * m * n]
    }
    fn l_at(&self, k: usize, m: usize) -> &[f64] {
        let s = self.idx[k] as usize;
        &self.l[s * m * m..(s + 1) * m * m]
    }
}

/// The stationary stage of the gain pass without limit weights: `P_inf`
/// of the DARE ([`crate::law::dare::stationary_riccati`]) and its gains. Where
/// no limit weight acts (or only weights below the rounding of the stage
/// matrices, [`DROP`]) and the backward recursion has come within `band`
/// of `P_inf`, every farther sample's gains are these (the argument of
/// [`crate::law::riccati::gain_pass`]; after a window with limit weights `P`
/// returns to `P_inf` at the closed loop's rate), so a Newton step costs
/// `O(n^3)` only on the limits' windows and the transients around them,
/// and `O(n (n + m))` elsewhere. The unconstrained solver's shortcut, shown
/// there to be as exact as the full recursion.
struct Stationary {
    p: Vec<f64>,
    k: Vec<f64>,
    l: Vec<f64>,
    band: f64,
    pscale: f64,
    gscale: f64,
}

/// A limit weight `w` at a sample counts as zero in the factor when its
/// contribution to the stage matrices (`w c c'` to `P`'s scale, `w d d'`
/// to `G`'s) is below this relative size: the rounding of those matrices
/// themselves. The data passes and the refinement still use `w` (the
/// factor only preconditions them), so the solution is that of the full
/// weights.
const DROP: f64 = 1e-15;

/// Work buffers of one Riccati step.
struct StepWork {
    pa: Vec<f64>,
    pb: Vec<f64>,
    mm: Vec<f64>,
    g: Vec<f64>,
}

impl StageQp {
    /// The QP for the given model, limit outputs and weights (fields as documented).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        n: usize,
        m: usize,
        p: usize,
        nc: usize,
        a: Vec<f64>,
        b: Vec<f64>,
        c: Vec<f64>,
        d: Vec<f64>,
        q: Vec<f64>,
        rs: Vec<f64>,
    ) -> Self {
        let nz = |v: &[f64], cols: usize| -> Vec<(u32, u32, f64)> {
            v.iter()
                .enumerate()
                .filter(|(_, x)| **x != 0.0)
                .map(|(i, x)| ((i / cols) as u32, (i % cols) as u32, *x))
                .collect()
        };
        let nz_a = nz(&a, n);
        let nz_c = nz(&c, n);
        StageQp {
            n,
            m,
            p,
            nc,
            a,
            b,
            c,
            d,
            q,
            rs,
            nz_a,
            nz_c,
        }
    }

    fn np(&self) -> usize {
        self.p + self.nc
    }

    /// The cost outputs' part of `Qx`, `Nx`, `Ru`: the same at every sample.
    fn base_stage(&self) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let (n, m) = (self.n, self.m);
        let mut qx0 = vec![0.0; n * n];
        let mut nx0 = vec![0.0; n * m];
        let mut ru0 = vec![0.0; m * m];
        for o in 0..self.p {
            rank_one(&mut qx0, &mut nx0, &mut ru0, self, o, self.q[o]);
        }
        for i in 0..m {
            ru0[i * m + i] += self.rs[i];
        }
        (qx0, nx0, ru0)
    }

    /// One step of the gain pass: from `P_{k+1}` (`pm`, overwritten with
    /// `P_k`) and the stage's `Qx`, `Nx`, `Ru`, the gain `K` and `chol(G)`.
    #[allow(clippy::too_many_arguments)]
    fn riccati_step(
        &self,
        pm: &mut [f64],
        qx: &[f64],
        nx: &[f64],
        ru: &[f64],
        w: &mut StepWork,
        kk: &mut [f64],
        l: &mut [f64],
    ) -> Result<()> {
        let (n, m) = (self.n, self.m);
        let (a, b) = (&self.a, &self.b);
        let (pa, pb, mm, g) = (&mut w.pa, &mut w.pb, &mut w.mm, &mut w.g);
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
        cholesky(g, m, l).ok_or_else(|| {
            Error::Numeric("constrained update: G = R_u + B'PB is not positive definite".into())
        })?;
        kk.copy_from_slice(mm);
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
        Ok(())
    }

    fn step_work(&self) -> StepWork {
        let (n, m) = (self.n, self.m);
        StepWork {
            pa: vec![0.0; n * n],
            pb: vec![0.0; n * m],
            mm: vec![0.0; m * n],
            g: vec![0.0; m * m],
        }
    }

    /// The stationary stage (see [`Stationary`]), `None` when the DARE has
    /// no stabilising solution (then every sample is factored).
    fn stationary(&self) -> Result<Option<Stationary>> {
        let (n, m) = (self.n, self.m);
        let (qx0, nx0, ru0) = self.base_stage();
        let dm = |v: &[f64], r: usize, c: usize| nalgebra::DMatrix::from_row_slice(r, c, v);
        let Some(pi) = crate::law::dare::stationary_riccati(
            &dm(&self.a, n, n),
            &dm(&self.b, n, m),
            &dm(&qx0, n, n),
            &dm(&nx0, n, m),
            &dm(&ru0, m, m),
        ) else {
            return Ok(None);
        };
        let p_inf: Vec<f64> = (0..n * n).map(|i| pi[(i / n, i % n)]).collect();
        let mut w = self.step_work();
        let (mut k, mut l) = (vec![0.0; m * n], vec![0.0; m * m]);
        let mut pm = p_inf.clone();
        self.riccati_step(&mut pm, &qx0, &nx0, &ru0, &mut w, &mut k, &mut l)?;
        // The recursion's own rounding band around P_inf (as
        // `riccati::rounding_band`): the largest distance over steps from it.
        let mut band: f64 = (0..n * n)
            .map(|i| (pm[i] - p_inf[i]).abs())
            .fold(0.0, f64::max);
        let (mut k2, mut l2) = (k.clone(), l.clone());
        for _ in 0..32 {
            self.riccati_step(&mut pm, &qx0, &nx0, &ru0, &mut w, &mut k2, &mut l2)?;
            band = band.max(
                (0..n * n)
                    .map(|i| (pm[i] - p_inf[i]).abs())
                    .fold(0.0, f64::max),
            );
        }
        let pscale = p_inf.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let gscale = (0..m)
            .map(|i| l[i * m + i] * l[i * m + i])
            .fold(0.0f64, f64::max);
        if !(pscale > 0.0) || !band.is_finite() {
            return Ok(None);
        }
        Ok(Some(Stationary {
            p: p_inf,
            k,
            l,
            band: (2.0 * band).max(1e-14 * pscale),
            pscale,
            gscale,
        }))
    }

    /// Whether the limit weight `w` on limit output `i` counts as zero in
    /// the factor ([`DROP`]).
    fn negligible(&self, st: Option<&Stationary>, i: usize, w: f64) -> bool {
        if w == 0.0 {
            return true;
        }
        let Some(st) = st else { return false };
        let (n, m) = (self.n, self.m);
        let o = self.p + i;
        let cn = self.c[o * n..(o + 1) * n]
            .iter()
            .fold(0.0f64, |a, v| a.max(v * v));
        let dn = self.d[o * m..(o + 1) * m]
            .iter()
            .fold(0.0f64, |a, v| a.max(v * v));
        w * cn <= DROP * st.pscale && w * dn <= DROP * st.gscale
    }

    /// The Riccati gain pass for the weights `q` on the cost outputs and
    /// `wc[i][k]` on the limit outputs (see the module doc), with the
    /// stationary shortcut of [`Stationary`].
    fn factor(&self, n_s: usize, wc: &[Vec<f64>], st: Option<&Stationary>) -> Result<Factor> {
        let (n, m, p) = (self.n, self.m, self.p);
        let mut f = Factor {
            k: Vec::new(),
            l: Vec::new(),
            idx: vec![0; n_s],
        };
        if let Some(st) = st {
            f.k.extend_from_slice(&st.k);
            f.l.extend_from_slice(&st.l);
        }
        let (qx0, nx0, ru0) = self.base_stage();
        let mut pm = vec![0.0; n * n];
        let (mut qx, mut nx, mut ru) = (qx0.clone(), nx0.clone(), ru0.clone());
        let mut w = self.step_work();
        let (mut kk, mut l) = (vec![0.0; m * n], vec![0.0; m * m]);
        let mut snapped = false;
        let (mut n_free, mut min_dev) = (0usize, f64::INFINITY);
        for k in (0..n_s).rev() {
            let weighted: Vec<usize> = (0..wc.len())
                .filter(|&i| !self.negligible(st, i, wc[i][k]))
                .collect();
            n_free += usize::from(weighted.is_empty());
            if snapped && weighted.is_empty() {
                continue; // slot 0
            }
            qx.copy_from_slice(&qx0);
            nx.copy_from_slice(&nx0);
            ru.copy_from_slice(&ru0);
            for &i in &weighted {
                rank_one(&mut qx, &mut nx, &mut ru, self, p + i, wc[i][k]);
            }
            self.riccati_step(&mut pm, &qx, &nx, &ru, &mut w, &mut kk, &mut l)?;
            f.idx[k] = (f.k.len() / (m * n).max(1)) as u32;
            f.k.extend_from_slice(&kk);
            f.l.extend_from_slice(&l);
            snapped = false;
            if let Some(st) = st {
                let dev = (0..n * n)
                    .map(|i| (pm[i] - st.p[i]).abs())
                    .fold(0.0, f64::max);
                min_dev = min_dev.min(dev);
                if dev <= st.band {
                    pm.copy_from_slice(&st.p);
                    snapped = true;
                }
            }
        }
        if trace() {
            eprintln!(
                "TRACE factor: {n_free} samples without limit weight, closest to P_inf {min_dev:.3e} (band {:.3e})",
                st.map_or(0.0, |s| s.band)
            );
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
        let (b, c, d) = (&self.b, &self.c, &self.d);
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
            let kk = fac.k_at(k, m, n);
            pn.copy_from_slice(&qx);
            for &(t, j, v) in &self.nz_a {
                pn[j as usize] += v * pv[t as usize];
            }
            for j in 0..n {
                let mut s = 0.0;
                for t in 0..m {
                    s += kk[t * n + j] * rho[t];
                }
                pn[j] -= s;
            }
            std::mem::swap(&mut pv, &mut pn);
            let l = fac.l_at(k, m);
            chol_solve_strided(l, m, &mut rho, 0, 1);
            for i in 0..m {
                delta[i][k] = rho[i];
            }
        }
        let mut x = vec![0.0; n];
        let mut xn = vec![0.0; n];
        let mut dk = vec![0.0; m];
        for k in 0..n_s {
            let kk = fac.k_at(k, m, n);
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
        let (b, d) = (&self.b, &self.d);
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
            mn.iter_mut().for_each(|x| *x = 0.0);
            for &(t, j, val) in &self.nz_a {
                mn[j as usize] += val * mu[t as usize];
            }
            for &(o, j, val) in &self.nz_c {
                let o = o as usize;
                if outs.contains(&o) {
                    mn[j as usize] += val * v[o - outs.start][k];
                }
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
        rounds: usize,
    ) -> f64 {
        self.solve_lq(fac, wc, tau, lin, delta, y);
        let (m, p, np) = (self.m, self.p, self.np());
        let mut last = f64::INFINITY;
        for _ in 0..rounds {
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
                last = last.min(res);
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
        last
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

/// The exact solve on the binding set ([`active_solve`]) is taken once its
/// stationarity is below this (still 10x below the 1e-8 the sidecar
/// promises): its other residuals are at rounding, and its stationarity
/// is limited by the adjoint pass that measures it (the `u` channel's
/// gradient is small against the `r` channel's terms it is computed
/// among), not by the solution, which the dense oracle tests find within
/// 1e-10 of the dense QP's.
const TOL_STAT_ACTIVE: f64 = 1e-9;

/// Past convergence the Newton steps lose accuracy (the weights
/// `lambda / s` of the binding limits grow without bound and an error in
/// `dz` comes back multiplied by them in `dlambda`), so the iteration also
/// stops, returning its best iterate, once that met the residuals the
/// report promises with this margin and the current one is far worse.
const STALL_OK: f64 = 1e-9;

/// `MILC_IPM_TRACE=1` prints the iteration's residuals, the factor's
/// shortcut and the exact solve's rounds to stderr (for profiling).
fn trace() -> bool {
    std::env::var_os("MILC_IPM_TRACE").is_some()
}

/// Minimise the QP (module doc).
pub fn solve(qp: &StageQp, data: &QpData) -> std::result::Result<IpmSolution, IpmError> {
    let (m, p, nc, np) = (qp.m, qp.p, qp.nc, qp.np());
    let n_s = data.lin[0].len();
    let t_start = std::time::Instant::now();
    let zeros = vec![0.0; n_s];
    let mut scratch = Scratch {
        v: vec![vec![0.0; n_s]; np],
        g: vec![vec![0.0; n_s]; m],
        dd: vec![vec![0.0; n_s]; m],
        dy: vec![vec![0.0; n_s]; np],
        zeros: zeros.clone(),
    };
    let st = qp.stationary()?;
    let st = st.as_ref();
    let lin: Vec<&[f64]> = data.lin.iter().map(|v| v.as_slice()).collect();
    // The unconstrained minimiser: the start.
    let mut wc = vec![vec![0.0; n_s]; nc];
    let mut delta = vec![vec![0.0; n_s]; m];
    let mut y = vec![vec![0.0; n_s]; np];
    let mut tau: Vec<Vec<f64>> = vec![vec![0.0; n_s]; nc];
    {
        let fac = qp.factor(n_s, &wc, st)?;
        let t: Vec<&[f64]> = data
            .target
            .iter()
            .copied()
            .chain(tau.iter().map(|v| v.as_slice()))
            .collect();
        let _ = qp.solve_refined(&fac, &wc, &t, &lin, &mut delta, &mut y, &mut scratch, 3);
    }
    let phi_at = |delta: &[Vec<f64>], y: &[Vec<f64>]| -> f64 { phi_of(qp, data, delta, y) };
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
    let mut last_try: Option<f64> = None;
    let finish = |delta: Vec<Vec<f64>>,
                  y: Vec<Vec<f64>>,
                  nu: Vec<Vec<f64>>,
                  iterations: usize,
                  scratch: &mut Scratch| {
        let z: Vec<Vec<f64>> = (0..nc)
            .map(|i| (0..n_s).map(|k| zf(&y, i, k)).collect())
            .collect();
        let kkt = kkt_of(qp, data, &delta, &y, &z, &nu, scratch, phi0);
        let cost = 2.0 * phi_of(qp, data, &delta, &y);
        IpmSolution {
            delta,
            z,
            nu,
            iterations,
            kkt,
            cost,
        }
    };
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
        let comp = gap / scale;
        let nu_of = |lu: &[Vec<f64>], ll: &[Vec<f64>]| -> Vec<Vec<f64>> {
            (0..nc)
                .map(|i| lu[i].iter().zip(&ll[i]).map(|(a, b)| a - b).collect())
                .collect()
        };
        if trace() {
            eprintln!(
                "TRACE it {iterations} rp {rp:.2e} comp {comp:.2e} t {:?}",
                t_start.elapsed()
            );
        }
        // Once the iterate is near the limits' boundary the binding set is
        // known: the exact solve on it ([`active_solve`]), tried again
        // only after the duality gap fell a further 1e3.
        if rp <= 1e-8 && comp <= 1e-9 && last_try.is_none_or(|c| comp <= 1e-1 * c) {
            last_try = Some(comp);
            let nu = nu_of(&lu, &ll);
            let got = active_solve(qp, data, st, &y, &nu, &mut scratch)?;
            if trace() {
                eprintln!(
                    "TRACE active solve {} t {:?}",
                    got.is_some(),
                    t_start.elapsed()
                );
            }
            if let Some((d, yy, nn)) = got {
                let sol = finish(d, yy, nn, iterations, &mut scratch);
                let k = sol.kkt;
                if trace() {
                    eprintln!("TRACE active kkt {k:?}");
                }
                if k.stationarity <= TOL_STAT_ACTIVE
                    && k.primal_feasibility <= TOL_PRIMAL
                    && k.complementarity <= TOL_COMP
                {
                    return Ok(sol);
                }
            }
        }
        // Stationarity (two adjoint passes) only once the other two are met.
        if rp <= TOL_PRIMAL && comp <= TOL_COMP {
            let nu = nu_of(&lu, &ll);
            let stat = stationarity(qp, data, &delta, &y, &nu, &mut scratch);
            if stat <= TOL_STAT {
                break;
            }
            let merit = stat.max(rp).max(comp);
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
        }
        if iterations >= MAX_ITER {
            if let Some(b) = best.take().filter(|b| b.merit <= STALL_OK) {
                let nu = nu_of(&b.lu, &b.ll);
                return Ok(finish(b.delta, b.y, nu, iterations, &mut scratch));
            }
            if rp > 1e-6 {
                return Err(IpmError::Infeasible(worst_residual(&su, &sl, &y, data, p)));
            }
            return Err(IpmError::Other(Error::Numeric(format!(
                "constrained update: the interior-point method did not converge in {MAX_ITER} iterations \
                 (primal {rp:.1e}, complementarity {comp:.1e})"
            ))));
        }
        iterations += 1;
        let mu = gap / n_ineq;
        for i in 0..nc {
            for k in 0..n_s {
                wc[i][k] = lu[i][k] / su[i][k] + ll[i][k] / sl[i][k];
            }
        }
        let fac = qp.factor(n_s, &wc, st)?;
        if trace() {
            eprintln!(
                "TRACE factor slots {} st {}",
                fac.k.len() / (qp.m * qp.n).max(1),
                st.is_some()
            );
        }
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
            // The predictor only sets the centring: no refinement.
            let rounds = if pass == 0 { 0 } else { 1 };
            let _ = qp.solve_refined(
                &fac,
                &wc,
                &t,
                &lin,
                &mut d_new,
                &mut y_new,
                &mut scratch,
                rounds,
            );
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
    let nu: Vec<Vec<f64>> = (0..nc)
        .map(|i| lu[i].iter().zip(&ll[i]).map(|(a, b)| a - b).collect())
        .collect();
    let own = finish(delta, y, nu.clone(), iterations, &mut scratch);
    // The exact solve on the final iterate's binding set, kept when its
    // certificate is at least as good.
    if let Some((d, yy, nn)) =
        active_solve(qp, data, st, &outputs(qp, &own.delta), &nu, &mut scratch)?
    {
        let sol = finish(d, yy, nn, iterations, &mut scratch);
        let (a, b) = (sol.kkt, own.kkt);
        if trace() {
            eprintln!("TRACE final active kkt {a:?} vs the iterate's {b:?}");
        }
        if a.stationarity <= b.stationarity.max(TOL_STAT)
            && a.primal_feasibility <= b.primal_feasibility.max(TOL_PRIMAL)
            && a.complementarity <= b.complementarity.max(TOL_COMP)
        {
            return Ok(sol);
        }
    }
    Ok(own)
}

/// `phi` (module doc) at `delta` with outputs `y`.
fn phi_of(qp: &StageQp, data: &QpData, delta: &[Vec<f64>], y: &[Vec<f64>]) -> f64 {
    let mut s = data.constant;
    for o in 0..qp.p {
        s += 0.5
            * qp.q[o]
            * y[o]
                .iter()
                .zip(data.target[o])
                .map(|(a, b)| (b - a) * (b - a))
                .sum::<f64>();
    }
    for i in 0..qp.m {
        s += delta[i]
            .iter()
            .zip(&data.lin[i])
            .map(|(d, c)| 0.5 * qp.rs[i] * d * d + c * d)
            .sum::<f64>();
    }
    s
}

/// The penalty per limit output for [`active_solve`]: the weight at which
/// the output's own term in the stage matrices is as large as the cost's
/// along it, `min(c'Pc / |c|^4, d'Gd / |d|^4)` with the stationary `P`,
/// `G` (the cost's `Q_x`, `R_u` without one): a penalty of the problem's
/// own scale in the limit's direction, so that the factor stays as well
/// conditioned as the unconstrained one. (For a limit model appended with
/// states the cost does not weigh, `c'Pc` is near zero and so is the
/// penalty: the method of multipliers is then the plain dual method, with
/// conjugate gradients as fast on these problems: 1-5 steps per round.)
fn penalties(qp: &StageQp, st: Option<&Stationary>) -> Vec<f64> {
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
            let a = if nc2 > 0.0 && qc > 0.0 {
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

/// The exact minimiser on the binding set the interior-point iterate
/// points at (the usual end of an interior-point QP solve, e.g. Gondzio's
/// or OSQP's polish; Nocedal & Wright Sec. 16.4-16.5): with the binding
/// samples `A` (multiplier on the side of a limit within 1e-6 of it) held
/// as equalities `z_A = b_A` and the rest dropped, the equality-constrained
/// QP is solved by the method of multipliers with a fixed penalty `rho` on
/// `A` (one Riccati factor, whose weights stay moderate: the interior-point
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
fn active_solve(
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
    let rho = penalties(qp, st);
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
    for _round in 0..6 {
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
        let fac = qp.factor(n_s, &wc, st)?;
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
            let t: Vec<&[f64]> = data
                .target
                .iter()
                .copied()
                .chain(tau.iter().map(|v| v.as_slice()))
                .collect();
            let res = qp.solve_refined(&fac, &wc, &t, &lin, d, yy, scratch, 3);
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
        let dot = |a: &[Vec<f64>], b: &[Vec<f64>]| -> f64 {
            a.iter()
                .zip(b)
                .map(|(x, y)| x.iter().zip(y).map(|(u, v)| u * v).sum::<f64>())
                .sum()
        };
        let mut pdir = r.clone();
        let mut rr = dot(&r, &r);
        let mut cg = 0;
        let mut restarts = 0;
        loop {
            let rmax = amax(&r);
            if rmax <= 1e-14 || cg >= 200 {
                break;
            }
            cg += 1;
            // J p: the outputs of the solve with only the linear term p on A.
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
            let zl: Vec<&[f64]> = (0..m).map(|_| zeros.as_slice()).collect();
            let _ = qp.solve_refined(&fac, &wc, &t, &zl, &mut dp, &mut yp, scratch, 3);
            let mut pjp = 0.0;
            for i in 0..nc {
                for k in 0..n_s {
                    if side[i][k] != 0.0 {
                        pjp += pdir[i][k] * yp[p + i][k];
                    }
                }
            }
            if !(pjp > 0.0) {
                break;
            }
            let alpha = rr / pjp;
            for i in 0..nc {
                for k in 0..n_s {
                    if side[i][k] != 0.0 {
                        nu_a[i][k] += alpha * pdir[i][k];
                        r[i][k] -= alpha * yp[p + i][k];
                    }
                }
            }
            for i in 0..m {
                for (a, b) in d[i].iter_mut().zip(&dp[i]) {
                    *a -= alpha * b;
                }
            }
            for o in 0..np {
                for (a, b) in yy[o].iter_mut().zip(&yp[o]) {
                    *a -= alpha * b;
                }
            }
            let rr_new = dot(&r, &r);
            // Every 25 steps (or when the recurrence says converged), the
            // true residual from a full solve: CG's recurrences drift.
            if cg % 25 == 0 || amax(&r) <= 1e-14 {
                full(&nu_a, &mut tau, &mut d, &mut yy, scratch);
                resid(&yy, &mut r);
                let rr_true = dot(&r, &r);
                pdir.clone_from(&r);
                rr = rr_true;
                restarts += 1;
                if restarts > 8 {
                    break;
                }
                continue;
            }
            let beta = rr_new / rr;
            rr = rr_new;
            for i in 0..nc {
                for k in 0..n_s {
                    pdir[i][k] = r[i][k] + beta * pdir[i][k];
                }
            }
        }
        if trace() {
            eprintln!("TRACE active round: {cg} CG steps, |r| {:.2e}", amax(&r));
        }
        // The multipliers of the stationarity this solve meets: nu + rho r.
        for i in 0..nc {
            for k in 0..n_s {
                if side[i][k] != 0.0 {
                    nu_a[i][k] += rho[i] * r[i][k];
                }
            }
        }
        // Primal-dual active-set correction.
        let mut changed = false;
        for i in 0..nc {
            for k in 0..n_s {
                let z = zf(&yy, i, k);
                if side[i][k] == 0.0 {
                    if z > 1.0 + 1e-12 {
                        side[i][k] = 1.0;
                        changed = true;
                    } else if z < -1.0 - 1e-12 {
                        side[i][k] = -1.0;
                        changed = true;
                    }
                } else if side[i][k] * nu_a[i][k] < 0.0 {
                    side[i][k] = 0.0;
                    nu_a[i][k] = 0.0;
                    changed = true;
                }
            }
        }
        if !changed {
            return Ok(Some((d, yy, nu_a)));
        }
        if trace() {
            eprintln!("TRACE active set changed");
        }
    }
    Ok(None)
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
