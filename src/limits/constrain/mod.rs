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

mod active_set;
mod exact;
mod kkt;
mod riccati;

pub use active_set::{ActiveStats, WarmStart, MAX_ROUNDS};
use exact::active_solve;
pub use kkt::{check, outputs, outputs_compensated};
use kkt::{kkt_of, stage, stationarity};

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
    /// `max_k |grad phi + H_z' nu|` over the largest of its terms (the
    /// error part `H' W_q (y - e)` and its two sides `H' W_q y` and
    /// `H' W_q e`, the input part, the limit part), infinity norms, per
    /// input channel; the worst channel. The sides count because the
    /// error part of a channel the cost weighs little is their small
    /// difference: MILC's `r` with only `u` limited (issue 24) had an error
    /// part ~40 against sides above 1e10 and a residual 2.4e-5 (the same
    /// with the adjoint in double-double arithmetic: not the gradient's
    /// evaluation but `Delta`'s own rounding carried through `X`), a
    /// normwise backward error (Higham, *Accuracy and Stability*, 2nd ed.,
    /// Sec. 7.1) that no solve in double precision goes below.
    pub stationarity: f64,
    /// The largest excess of a limit output beyond its limit, relative to the limit.
    pub primal_feasibility: f64,
    /// `sum |nu| * slack` (the duality gap) over `phi` (the larger of its
    /// value here and at no update), slacks from the primal solution.
    pub complementarity: f64,
    /// The largest multiplier pushing its output away from a limit it is
    /// not nearer to than to the opposite one (a sign error), relative
    /// to `max |nu|`: 0 for a solution.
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
    /// The active-set method's rounds and CG steps when it gave the
    /// answer (`iterations` is then its rounds); `None`: the
    /// interior-point method's (`iterations` its Newton steps).
    pub active_set: Option<ActiveStats>,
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

/// The solver could not go on although the limits looked feasible: the
/// limit output that weighs most in the last Newton step (the largest
/// interior-point weight `lambda / s`) and its sample, the number of
/// samples where that output binds, and what failed.
#[derive(Debug, Clone)]
pub struct Stuck {
    pub output: usize,
    pub sample: usize,
    pub binding: usize,
    pub what: String,
}

/// What went wrong.
#[derive(Debug)]
pub enum IpmError {
    Infeasible(Infeasible),
    Stuck(Stuck),
    Other(Error),
}

/// [`Stuck`] at the iterate's weights `wc` and limit outputs `z` (bound:
/// within 1e-6 of a limit).
fn stuck(wc: &[Vec<f64>], z: impl Fn(usize, usize) -> f64, what: String) -> IpmError {
    let (mut output, mut sample, mut top) = (0, 0, -1.0);
    for (i, row) in wc.iter().enumerate() {
        for (k, w) in row.iter().enumerate() {
            if *w > top {
                (output, sample, top) = (i, k, *w);
            }
        }
    }
    let binding = (0..wc[output].len())
        .filter(|&k| z(output, k).abs() > 1.0 - 1e-6)
        .count();
    IpmError::Stuck(Stuck {
        output,
        sample,
        binding,
        what,
    })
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
    /// Joseph's form: `A - BK`, `P (A - BK)`, one `v_o`.
    f: Vec<f64>,
    pf: Vec<f64>,
    v: Vec<f64>,
}

/// Work buffers of the refinement.
struct Scratch {
    v: Vec<Vec<f64>>,
    g: Vec<Vec<f64>>,
    dd: Vec<Vec<f64>>,
    dy: Vec<Vec<f64>>,
    zeros: Vec<f64>,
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
///
/// The active-set method on the unconstrained factor ([`active_set`]) is
/// tried first, from `warm` (a previous trial's binding set) when given;
/// the interior-point iteration runs when it does not settle.
pub fn solve(
    qp: &StageQp,
    data: &QpData,
    warm: Option<&WarmStart>,
) -> std::result::Result<IpmSolution, IpmError> {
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
    let fac0 = qp.factor(n_s, &wc, st)?;
    {
        let t = targets(data, &tau);
        let _ = qp.refine(
            &fac0,
            &wc,
            &t,
            &lin,
            &[],
            &mut delta,
            &mut y,
            &mut scratch,
            3,
            false,
        );
    }
    let phi_at = |delta: &[Vec<f64>], y: &[Vec<f64>]| -> f64 { phi_of(qp, data, delta, y) };
    let phi0 = {
        let mut s = data.constant;
        for o in 0..p {
            s += 0.5 * qp.q[o] * data.target[o].iter().map(|v| v * v).sum::<f64>();
        }
        s
    };
    if nc > 0 {
        let got =
            active_set::solve_active_set(qp, data, &fac0, &delta, &y, warm, phi0, &mut scratch)?;
        if trace() {
            eprintln!(
                "TRACE active set method: {:?} t {:?}",
                got.as_ref().map(|g| g.1),
                t_start.elapsed()
            );
        }
        if let Some((sol, _)) = got {
            return Ok(sol);
        }
    }
    drop(fac0);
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
            active_set: None,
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
        let kkt = kkt_of(qp, data, &delta, &y, &z, &nu, None, scratch, phi0);
        let cost = 2.0 * phi_of(qp, data, &delta, &y);
        IpmSolution {
            delta,
            z,
            nu,
            iterations,
            kkt,
            cost,
            active_set: None,
        }
    };
    // The exact solve on the binding set the iterate points at
    // ([`active_solve`]), kept when its KKT residuals pass.
    let polish = |y: &[Vec<f64>],
                  nu: &[Vec<f64>],
                  iterations: usize,
                  scratch: &mut Scratch|
     -> Result<Option<IpmSolution>> {
        let got = active_solve(qp, data, st, y, nu, scratch)?;
        if trace() {
            eprintln!(
                "TRACE active solve {} t {:?}",
                got.is_some(),
                t_start.elapsed()
            );
        }
        let Some((d, yy, nn)) = got else {
            return Ok(None);
        };
        let sol = finish(d, yy, nn, iterations, scratch);
        let k = sol.kkt;
        if trace() {
            eprintln!("TRACE active kkt {k:?}");
        }
        Ok((k.stationarity <= TOL_STAT_ACTIVE
            && k.primal_feasibility <= TOL_PRIMAL
            && k.complementarity <= TOL_COMP)
            .then_some(sol))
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
            if let Some(sol) = polish(&y, &nu, iterations, &mut scratch)? {
                return Ok(sol);
            }
        }
        // Stationarity (two adjoint passes) only once the other two are met.
        if rp <= TOL_PRIMAL && comp <= TOL_COMP {
            let nu = nu_of(&lu, &ll);
            let stat = stationarity(qp, data, &delta, &y, &nu, None, &mut scratch);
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
            return Err(stuck(
                &wc,
                |i, k| zf(&y, i, k),
                format!(
                    "the interior-point method did not converge in {MAX_ITER} iterations \
                     (primal {rp:.1e}, complementarity {comp:.1e})"
                ),
            ));
        }
        iterations += 1;
        let mu = gap / n_ineq;
        for i in 0..nc {
            for k in 0..n_s {
                wc[i][k] = lu[i][k] / su[i][k] + ll[i][k] / sl[i][k];
            }
        }
        let fac = match qp.factor(n_s, &wc, st) {
            Ok(f) => f,
            // The weights `lambda / s` of the binding samples outgrew the
            // factor's precision even in Joseph's form: the exact solve on
            // the set the iterate points at, when it passes; else the best
            // iterate if it met the report's tolerances; else the limit.
            Err(e) => {
                let nu = nu_of(&lu, &ll);
                if let Some(sol) = polish(&y, &nu, iterations, &mut scratch)? {
                    return Ok(sol);
                }
                if let Some(b) = best.take().filter(|b| b.merit <= STALL_OK) {
                    let nu = nu_of(&b.lu, &b.ll);
                    return Ok(finish(b.delta, b.y, nu, iterations, &mut scratch));
                }
                return Err(stuck(&wc, |i, k| zf(&y, i, k), e.to_string()));
            }
        };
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
            let t = targets(data, &tau);
            // The predictor only sets the centring: no refinement.
            let rounds = if pass == 0 { 0 } else { 1 };
            let _ = qp.refine(
                &fac,
                &wc,
                &t,
                &lin,
                &[],
                &mut d_new,
                &mut y_new,
                &mut scratch,
                rounds,
                false,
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

/// The targets of all outputs: the cost outputs' (`data.target`), then
/// `tau` for the limit outputs.
fn targets<'a>(data: &QpData<'a>, tau: &'a [Vec<f64>]) -> Vec<&'a [f64]> {
    data.target
        .iter()
        .copied()
        .chain(tau.iter().map(|v| v.as_slice()))
        .collect()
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
