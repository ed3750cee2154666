//! The O(N) norm-optimal update as a finite-horizon LQ problem (replaces
//! the paper's App. A, whose eqs. A8-A11 have typos and an undefined `L_f`;
//! derivation in `shared/NOTES-riccati.md`).
//!
//! With `x_{k+1} = A x_k + B Delta_k`, `yhat_k = C x_k + D Delta_k`,
//! `x_0 = 0`, eq. (5) is `sum_k |e_k - yhat_k|^2_Q + |Delta_k|^2_R +
//! |f_k + Delta_k|^2_S`, a stage cost with the cross term `N_x = C'QD` and
//! the linear term `S f_k`.
//!
//! - Gain pass (model, weights only; once per solver): `G = R_u + B'PB`,
//!   `K = G^{-1}(N_x' + B'PA)`, `P <- Q_x + A'PA - K'GK`, backwards from
//!   `P_N = 0`. The gains depend only on the distance to the horizon's end,
//!   and converge (A is stable) to the stationary ones: they are stored only
//!   until they are within [`STATIONARY_TOL`] of the gains of the
//!   stationary DARE solution (see [`gain_pass`] for why "the gains stopped
//!   changing" is not a test of that), so memory
//!   is `O(n m L)` for a settling length `L`, not `O(n m N)`.
//! - Data pass (per trial, O(n m) per sample, no allocation in the loop):
//!   backwards `rho = ru_k + B'p`, `kff_k = G^{-1} rho`,
//!   `p <- qx_k + A'p - K'rho`; forwards `Delta_k = -K x_k - kff_k`,
//!   `x <- A x + B Delta_k`, with the predicted error `e_k - C x_k - D Delta_k`.

use nalgebra::DMatrix;

use crate::error::Result;
use crate::law::dare::stationary_riccati;
use crate::law::model::Weights;
use crate::law::update::{check_signals, cost_of, Solution};
use crate::lti::ss::FixedSs;
use crate::lti::StateSpace;

mod gain_step;
use gain_step::{amax, max_diff, row_major, GainStep};

/// Distance of the gains `K_k`, `G_k^{-1}` to the stationary ones (from the
/// DARE solution `P_inf`), relative to the largest entry of each, below
/// which they count as stationary. The update is linear in the gains, so a
/// relative gain error `tol` moves the update by about `tol` of its size:
/// 1e-12 is three decades below the solver's stated accuracy (1e-9 of the
/// lifted solution, `tests/ilc.rs`) and two above the recursion's own
/// rounding of the gains (~1e-14 on the shipped axis).
pub(crate) const STATIONARY_TOL: f64 = 1e-12;

/// Consecutive gain steps that must lie within the tolerance before the
/// gains count as stationary: once in the asymptotic regime the gains'
/// error decays geometrically with the slowest mode that reaches them, so a
/// run of steps inside the band is not a crossing on the way.
const STATIONARY_RUN: usize = 32;

/// Where the gain pass stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Settling {
    /// `P` reached the stationary solution after this many steps from the
    /// horizon's end: the gains of every farther step equal the last ones
    /// (to the tolerance).
    Stationary(usize),
    /// `P` did not reach it within this many steps (all were kept or
    /// probed); no stationary solution was found, or it is farther away.
    NotWithin(usize),
}

impl Settling {
    /// The number of gain steps computed.
    pub fn steps(self) -> usize {
        match self {
            Settling::Stationary(l) | Settling::NotWithin(l) => l,
        }
    }
}

/// The gain pass, backwards from `P_N = 0`, for at most `max_steps` steps;
/// `store(K, G^{-1})` receives each step's gains (row-major `m x nx` and
/// `m x m`), nearest the horizon's end first.
///
/// Stationarity is decided on what the update uses, the gains `K_k` and
/// `G_k^{-1}`, against the stationary gains computed from the DARE solution
/// `P_inf` ([`stationary_riccati`]), not on their change between steps:
/// with `D = 0` and relative degree `d` (a delay on `P_z`), `K` is exactly 0
/// and `G = R_u` for the first `d` steps while `P` is still filling up, so
/// "no change" there means "not started", not "converged"; against `K_inf`
/// those steps are far off. Nor on `P` itself: `P`'s slowest error mode
/// (rho^(2j) with rho ~ 0.9976 on the shipped axis, 7152 steps to 1e-15)
/// hardly reaches the gains, which are within 1e-12 after ~600 steps
/// (measured: K 7.7e-12 at 400 steps, 7.6e-14 at 890). The update is linear
/// in the gains, so the tolerance on them is the accuracy kept (see
/// [`STATIONARY_TOL`]); they must stay inside it for [`STATIONARY_RUN`]
/// consecutive steps. In floating point the recursion cannot come nearer
/// than its own rounding band, so the threshold is `max(tol, 2 band)`
/// with the band measured (see [`rounding_band`]). `tol = 0` (or no
/// stationary solution, or a trial too short to gain from the shortcut)
/// keeps every step.
pub fn gain_pass(
    sys: &StateSpace,
    w: &Weights,
    max_steps: usize,
    tol: f64,
    store: impl FnMut(&[f64], &[f64]),
) -> Result<Settling> {
    let two = crate::parallel::two_threads(max_steps);
    gain_pass_on(sys, w, max_steps, tol, store, two)
}

/// [`gain_pass`], its band probed beside the pass when `two_threads`.
fn gain_pass_on(
    sys: &StateSpace,
    w: &Weights,
    max_steps: usize,
    tol: f64,
    mut store: impl FnMut(&[f64], &[f64]),
    two_threads: bool,
) -> Result<Settling> {
    let (nx, m) = (sys.n_states(), sys.n_inputs());
    let (a, b, c, d) = (&sys.a, &sys.b, &sys.c, &sys.d);
    let q = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(w.q.clone()));
    let qc = &q * c;
    let qx = c.tr_mul(&qc);
    let nxm = c.tr_mul(&(&q * d)); // nx x m
    let mut ru = d.tr_mul(&(&q * d));
    for i in 0..m {
        ru[(i, i)] += w.r[i] + w.s[i];
    }
    let mut step = GainStep::new(a, b, &qx, &nxm, &ru);
    let p_inf = if tol > 0.0 {
        stationary_riccati(a, b, &qx, &nxm, &ru)
    } else {
        None
    };
    let mut kk = vec![0.0; m * nx];
    let mut gi = vec![0.0; m * m];
    let mut pn = vec![0.0; nx * nx];
    // The stationary gains, and (below) how near the recursion can come to them.
    let stationary = match p_inf {
        Some(pi) => {
            let pi = row_major(&pi);
            step.step(&pi, &mut kk, &mut gi, &mut pn)?;
            let (k_inf, gi_inf) = (kk.clone(), gi.clone());
            let scale_k = amax(&k_inf).max(f64::MIN_POSITIVE);
            let scale_g = amax(&gi_inf).max(f64::MIN_POSITIVE);
            Some((pi, k_inf, gi_inf, scale_k, scale_g))
        }
        None => None,
    };
    let band = |step: &mut GainStep| match &stationary {
        Some((pi, k_inf, gi_inf, ..)) => rounding_band(step, sys, pi, k_inf, gi_inf, max_steps),
        None => Ok(None),
    };
    let limits = |b: Option<(f64, f64)>| b.map(|(bk, bg)| (tol.max(2.0 * bk), tol.max(2.0 * bg)));
    // The band's probe costs more steps than the pass usually takes (834
    // against ~690 on the shipped axis, a quarter of a short `learn`'s
    // instructions): with a core free it runs beside the pass
    // (`crate::parallel`), whose steps wait, held with their distances to
    // the stationary gains, until the band is known; then the same test
    // runs over them in order. Same steps, same test: the same gains and
    // settling length either way.
    std::thread::scope(|sc| {
        let (mut known, mut probe) = (None, None);
        if stationary.is_some() && two_threads {
            probe = Some(sc.spawn(|| band(&mut GainStep::new(a, b, &qx, &nxm, &ru))));
        } else {
            known = Some(limits(band(&mut step)?));
        }
        let mut held: Vec<(Vec<f64>, Vec<f64>, Option<(f64, f64)>)> = Vec::new();
        let mut run = 0;
        // `store` the step, then whether `STATIONARY_RUN` steps in a row are in the band.
        let mut settled =
            |kk: &[f64], gi: &[f64], e: Option<(f64, f64)>, lim: Option<(f64, f64)>| {
                store(kk, gi);
                if let (Some((ek, eg)), Some((lk, lg))) = (e, lim) {
                    run = if ek <= lk && eg <= lg { run + 1 } else { 0 };
                }
                run >= STATIONARY_RUN
            };
        let joined = |h: std::thread::ScopedJoinHandle<'_, Result<Option<(f64, f64)>>>| {
            h.join()
                .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
        };
        let mut pm = vec![0.0; nx * nx];
        for s in 1..=max_steps {
            if let Err(e) = step.step(&pm, &mut kk, &mut gi, &mut pn) {
                // The probe's error first, as when it ran before the pass.
                probe.map(joined).transpose()?;
                return Err(e);
            }
            let e = stationary.as_ref().map(|(_, k_inf, gi_inf, sk, sg)| {
                (max_diff(&kk, k_inf) / sk, max_diff(&gi, gi_inf) / sg)
            });
            match known {
                Some(lim) => {
                    if settled(&kk, &gi, e, lim) {
                        return Ok(Settling::Stationary(s));
                    }
                }
                None => {
                    held.push((kk.clone(), gi.clone(), e));
                    if probe.as_ref().is_some_and(|h| h.is_finished()) || s == max_steps {
                        let lim = limits(probe.take().map(joined).transpose()?.flatten());
                        known = Some(lim);
                        let first = s + 1 - held.len();
                        for (j, (hk, hg, he)) in held.drain(..).enumerate() {
                            if settled(&hk, &hg, he, lim) {
                                return Ok(Settling::Stationary(first + j));
                            }
                        }
                    }
                }
            }
            std::mem::swap(&mut pm, &mut pn);
        }
        probe.map(joined).transpose()?;
        Ok(Settling::NotWithin(max_steps))
    })
}

/// How far the gains drift from the stationary ones `k_inf`, `gi_inf` in
/// floating point when the recursion starts *at* the stationary solution
/// `pi`: the largest relative deviation of `K_j` and of `G_j^{-1}` over a
/// few time constants of the slowest closed-loop mode `rho = max |eig(A -
/// B K_inf)|`. At the paper's weights `P` is of order 1e10 and the
/// recursion cancels large terms (`A'PA - K'GK`), so no gain comes nearer
/// than this band; gains inside it are as stationary as this arithmetic
/// can tell, and the full recursion's carry the same noise. `None` (no
/// shortcut) if the closed loop is not stable or the probe would cost more
/// than the `max_steps` it could save. All matrices row-major.
fn rounding_band(
    step: &mut GainStep,
    sys: &StateSpace,
    pi: &[f64],
    k_inf: &[f64],
    gi_inf: &[f64],
    max_steps: usize,
) -> Result<Option<(f64, f64)>> {
    let (nx, m) = (step.nx(), step.m());
    let k_mat = DMatrix::from_row_slice(m, nx, k_inf);
    let acl = &sys.a - &sys.b * k_mat;
    let rho = acl
        .complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max);
    if !(rho < 1.0) {
        return Ok(None);
    }
    // Four time constants of the slowest mode of the error, rho^(2j).
    let probe = (4.0 / (1.0 - rho * rho)).ceil().max(16.0);
    if probe >= max_steps as f64 {
        return Ok(None);
    }
    let sk = amax(k_inf).max(f64::MIN_POSITIVE);
    let sg = amax(gi_inf).max(f64::MIN_POSITIVE);
    let (mut bk, mut bg): (f64, f64) = (0.0, 0.0);
    let mut pj = pi.to_vec();
    let (mut kk, mut gi, mut pn) = (vec![0.0; m * nx], vec![0.0; m * m], vec![0.0; nx * nx]);
    for _ in 0..probe as usize {
        step.step(&pj, &mut kk, &mut gi, &mut pn)?;
        bk = bk.max(max_diff(&kk, k_inf) / sk);
        bg = bg.max(max_diff(&gi, gi_inf) / sg);
        std::mem::swap(&mut pj, &mut pn);
    }
    Ok(Some((bk, bg)))
}

/// Prepared Riccati gains for one model, weights and horizon.
#[derive(Debug, Clone)]
pub struct RiccatiSolver {
    n: usize,
    nx: usize,
    m: usize,
    p: usize,
    /// Row-major copies of the model matrices.
    a: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    d: Vec<f64>,
    q: Vec<f64>,
    s: Vec<f64>,
    r: Vec<f64>,
    /// `K` by distance from the end (`m x nx`, row-major), `tail[0]` at `k = N-1`.
    k_tail: Vec<f64>,
    /// `G^{-1}` by distance from the end (`m x m`).
    gi_tail: Vec<f64>,
    /// Number of stored gain steps; beyond it the last one is used.
    len: usize,
}

impl RiccatiSolver {
    /// The gain pass for horizon `n`, stopping where the gains are stationary.
    pub fn new(sys: &StateSpace, w: &Weights, n: usize) -> Result<Self> {
        Self::with_tolerance(sys, w, n, STATIONARY_TOL)
    }

    /// The gain pass with a chosen stationarity tolerance; `tol = 0` keeps
    /// every one of the `n` gain steps (no stationary shortcut: for checking).
    pub fn with_tolerance(sys: &StateSpace, w: &Weights, n: usize, tol: f64) -> Result<Self> {
        let (nx, m, p) = (sys.n_states(), sys.n_inputs(), sys.n_outputs());
        let mut k_tail = Vec::new();
        let mut gi_tail = Vec::new();
        let settling = gain_pass(sys, w, n.max(1), tol, |kk, gi| {
            k_tail.extend_from_slice(kk);
            gi_tail.extend_from_slice(gi);
        })?;
        let (a, b, c, d) = (&sys.a, &sys.b, &sys.c, &sys.d);
        Ok(RiccatiSolver {
            n,
            nx,
            m,
            p,
            a: row_major(a),
            b: row_major(b),
            c: row_major(c),
            d: row_major(d),
            q: w.q.clone(),
            s: w.s.clone(),
            r: w.r.clone(),
            k_tail,
            gi_tail,
            len: settling.steps(),
        })
    }

    pub fn horizon(&self) -> usize {
        self.n
    }

    /// How many gain steps were stored before they became stationary.
    pub fn settling_length(&self) -> usize {
        self.len
    }

    #[inline]
    fn gains(&self, k: usize) -> (&[f64], &[f64]) {
        let dist = (self.n - 1 - k).min(self.len - 1);
        let (nx, m) = (self.nx, self.m);
        (
            &self.k_tail[dist * m * nx..(dist + 1) * m * nx],
            &self.gi_tail[dist * m * m..(dist + 1) * m * m],
        )
    }

    /// The data pass: the minimiser of eq. (5) for this trial.
    ///
    /// Dispatches to a version with the dimensions fixed at compile time
    /// (stack arrays, unrolled loops) for the shapes milc uses: SISO and
    /// 2x2 with up to 16 states; other shapes take the general loop. Both
    /// do the same operations in the same order.
    pub fn solve(&self, f: &[&[f64]], e: &[&[f64]]) -> Result<Solution> {
        check_signals(f, e, self.m, self.p, self.n)?;
        macro_rules! fixed {
            ($m:literal, $p:literal, $($nx:literal)*) => {
                match self.nx {
                    $($nx => return Ok(self.pass::<$nx, $m, $p>(f, e)),)*
                    _ => {}
                }
            };
        }
        match (self.m, self.p) {
            (1, 1) => fixed!(1, 1, 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16),
            (2, 2) => fixed!(2, 2, 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16),
            _ => {}
        }
        Ok(self.pass_dyn(f, e))
    }

    fn pass<const NX: usize, const M: usize, const P: usize>(
        &self,
        f: &[&[f64]],
        e: &[&[f64]],
    ) -> Solution {
        let n = self.n;
        let sys = FixedSs::<NX, M, P>::from_fn(
            |i, j| self.a[i * NX + j],
            |i, j| self.b[i * M + j],
            |i, j| self.c[i * NX + j],
            |i, j| self.d[i * M + j],
        );
        let (a, b, c, d) = (&sys.a, &sys.b, &sys.c, &sys.d);
        let q: [f64; P] = std::array::from_fn(|i| self.q[i]);
        let s: [f64; M] = std::array::from_fn(|i| self.s[i]);
        let gains = |k: usize| -> ([[f64; NX]; M], [[f64; M]; M]) {
            let (kk, gi) = self.gains(k);
            (
                std::array::from_fn(|i| std::array::from_fn(|j| kk[i * NX + j])),
                std::array::from_fn(|i| std::array::from_fn(|j| gi[i * M + j])),
            )
        };
        let stationary_before = n.saturating_sub(self.len);
        let (k_inf, gi_inf) = gains(0);
        // The feedforward part of each sample's step, kff_k, is kept in
        // `delta` itself until the forward sweep replaces it by the step
        // (read, then written, at the same k): two columns of N fewer
        // held (16 MB at N = 1e6, issue 21), the same values.
        let mut delta = vec![vec![0.0; n]; M];
        let mut pv = [0.0; NX];
        for k in (0..n).rev() {
            let (kk, gi) = if k < stationary_before {
                (k_inf, gi_inf)
            } else {
                gains(k)
            };
            let qe: [f64; P] = std::array::from_fn(|i| q[i] * e[i][k]);
            let mut rho = [0.0; M];
            for j in 0..M {
                let mut v = s[j] * f[j][k];
                for i in 0..P {
                    v -= d[i][j] * qe[i];
                }
                for i in 0..NX {
                    v += b[i][j] * pv[i];
                }
                rho[j] = v;
            }
            for j in 0..M {
                let mut v = 0.0;
                for l in 0..M {
                    v += gi[j][l] * rho[l];
                }
                delta[j][k] = v;
            }
            let mut pn = [0.0; NX];
            for i in 0..NX {
                let mut v = 0.0;
                for l in 0..P {
                    v -= c[l][i] * qe[l];
                }
                for l in 0..NX {
                    v += a[l][i] * pv[l];
                }
                for l in 0..M {
                    v -= kk[l][i] * rho[l];
                }
                pn[i] = v;
            }
            pv = pn;
        }
        let mut e_pred = vec![vec![0.0; n]; P];
        let mut f_next = vec![vec![0.0; n]; M];
        let mut x = [0.0; NX];
        for k in 0..n {
            let kk = if k < stationary_before {
                k_inf
            } else {
                gains(k).0
            };
            let mut dk = [0.0; M];
            for j in 0..M {
                let mut v = -delta[j][k];
                for i in 0..NX {
                    v -= kk[j][i] * x[i];
                }
                dk[j] = v;
                delta[j][k] = v;
                let fj = f[j][k] + v;
                f_next[j][k] = fj;
            }
            for (i, y) in sys.output(&x, &dk).into_iter().enumerate() {
                e_pred[i][k] = e[i][k] - y;
            }
            x = sys.next(&x, &dk);
        }
        self.solution(f_next, delta, e_pred)
    }

    /// The update with its cost `J` (eq. 5) at these weights.
    fn solution(
        &self,
        f_next: Vec<Vec<f64>>,
        delta: Vec<Vec<f64>>,
        e_pred: Vec<Vec<f64>>,
    ) -> Solution {
        let cost = cost_of(&self.q, &self.r, &self.s, &e_pred, &delta, &f_next);
        Solution {
            f_next,
            delta,
            e_pred,
            cost,
        }
    }

    /// The same pass for any shape (heap vectors, run-time bounds).
    ///
    /// Written apart from [`Self::pass`] rather than as one body generic
    /// over the sizes: the fixed one's loops have compile-time lengths
    /// (unrolled, no bounds tests, `x`, `p`, `rho` on the stack), which a
    /// run-time size cannot give; nalgebra's `Dim`-generic matrices would
    /// give one body but allocate per product for `Dyn` (what the flat
    /// buffers here avoid, issue 21). Their common pieces are shared
    /// ([`affine`], `cost_of`).
    fn pass_dyn(&self, f: &[&[f64]], e: &[&[f64]]) -> Solution {
        let (n, nx, m, p) = (self.n, self.nx, self.m, self.p);
        let (a, b, c, d) = (&self.a, &self.b, &self.c, &self.d);
        // kff in `delta` until the forward sweep, as in `pass`.
        let mut delta = vec![vec![0.0; n]; m];
        let mut pv = vec![0.0; nx];
        let mut pn = vec![0.0; nx];
        let mut rho = vec![0.0; m];
        let mut qe = vec![0.0; p];
        for k in (0..n).rev() {
            let (kk, gi) = self.gains(k);
            for i in 0..p {
                qe[i] = self.q[i] * e[i][k];
            }
            // rho = S f_k - D'Q e_k + B' p
            for j in 0..m {
                let mut v = self.s[j] * f[j][k];
                for i in 0..p {
                    v -= d[i * m + j] * qe[i];
                }
                for i in 0..nx {
                    v += b[i * m + j] * pv[i];
                }
                rho[j] = v;
            }
            for j in 0..m {
                let mut v = 0.0;
                for l in 0..m {
                    v += gi[j * m + l] * rho[l];
                }
                delta[j][k] = v;
            }
            // p <- -C'Q e_k + A' p - K' rho
            for i in 0..nx {
                let mut v = 0.0;
                for l in 0..p {
                    v -= c[l * nx + i] * qe[l];
                }
                for l in 0..nx {
                    v += a[l * nx + i] * pv[l];
                }
                for l in 0..m {
                    v -= kk[l * nx + i] * rho[l];
                }
                pn[i] = v;
            }
            std::mem::swap(&mut pv, &mut pn);
        }
        let mut e_pred = vec![vec![0.0; n]; p];
        let mut x = vec![0.0; nx];
        let mut xn = vec![0.0; nx];
        let mut dk = vec![0.0; m];
        let mut yk = vec![0.0; p];
        for k in 0..n {
            let (kk, _) = self.gains(k);
            for j in 0..m {
                let mut v = -delta[j][k];
                for i in 0..nx {
                    v -= kk[j * nx + i] * x[i];
                }
                dk[j] = v;
                delta[j][k] = v;
            }
            // e_pred = e - (C x + D delta), x <- A x + B delta (eq. 5).
            affine(&mut yk, c, &x, d, &dk);
            for i in 0..p {
                e_pred[i][k] = e[i][k] - yk[i];
            }
            affine(&mut xn, a, &x, b, &dk);
            std::mem::swap(&mut x, &mut xn);
        }
        let f_next: Vec<Vec<f64>> = (0..m)
            .map(|j| f[j].iter().zip(&delta[j]).map(|(a, b)| a + b).collect())
            .collect();
        self.solution(f_next, delta, e_pred)
    }
}

/// `out = M x + N u` for row-major `M` (`out.len()` x `x.len()`) and `N`
/// (`out.len()` x `u.len()`): one state-space step, the `M x` terms summed
/// first (the order the forward pass always summed in).
#[inline]
fn affine(out: &mut [f64], mm: &[f64], x: &[f64], nn: &[f64], u: &[f64]) {
    let (nx, nu) = (x.len(), u.len());
    for (i, o) in out.iter_mut().enumerate() {
        let mut v = 0.0;
        for l in 0..nx {
            v += mm[i * nx + l] * x[l];
        }
        for l in 0..nu {
            v += nn[i * nu + l] * u[l];
        }
        *o = v;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The gains and settling length of the pass with its band probed
    /// beside it equal those of the pass after the probe, bit for bit:
    /// however far the pass got before the probe's answer, the held steps
    /// are tested in order. On the shipped axis's MILC model (the probe's
    /// 834 steps against ~690 to settle) and at horizons where the probe
    /// is cut short (no shortcut) or the pass ends first.
    #[test]
    fn gain_pass_beside_its_probe_is_the_pass_after_it() {
        let cfg =
            crate::config::AxisConfig::load(std::path::Path::new("configs/axis_x.toml")).unwrap();
        let (_, model) = cfg
            .learning_model(
                std::path::Path::new("configs/axis_x.toml"),
                crate::law::Method::Milc,
            )
            .unwrap();
        let mut lengths = vec![];
        for n in [40, 700, 900, 4000, 20_000] {
            let run = |two: bool| {
                let mut gains: Vec<u64> = vec![];
                let settling = gain_pass_on(
                    &model.h,
                    &model.weights,
                    n,
                    STATIONARY_TOL,
                    |k, g| gains.extend(k.iter().chain(g).map(|v| v.to_bits())),
                    two,
                )
                .unwrap();
                (settling, gains)
            };
            let (one, two) = (run(false), run(true));
            assert_eq!(one.0, two.0, "N = {n}");
            assert!(one.1 == two.1, "N = {n}: the gains differ");
            lengths.push(one.0);
        }
        // Both outcomes occur: the whole horizon kept, and settled early.
        assert!(lengths.contains(&Settling::NotWithin(40)), "{lengths:?}");
        assert!(
            matches!(lengths.last(), Some(Settling::Stationary(l)) if *l < 4000),
            "{lengths:?}"
        );
    }
}
