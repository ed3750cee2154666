//! The Riccati recursion of the stage-wise QP: the gain pass (`factor`,
//! with the stationary shortcut), the LQ solve for given targets, the
//! adjoint pass, and the solve with iterative refinement.

use super::*;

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

    pub(super) fn np(&self) -> usize {
        self.p + self.nc
    }

    /// The cost outputs' part of `Qx`, `Nx`, `Ru`: the same at every sample.
    pub(super) fn base_stage(&self) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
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
    /// With `joseph` (the stage's weighted outputs `(o, w)`), `P_k` in
    /// Joseph's form ([`Self::joseph_update`]) instead of `Qx + A'PA - M'K`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn riccati_step(
        &self,
        pm: &mut [f64],
        qx: &[f64],
        nx: &[f64],
        ru: &[f64],
        w: &mut StepWork,
        kk: &mut [f64],
        l: &mut [f64],
        joseph: Option<&[(usize, f64)]>,
    ) -> Result<()> {
        let (n, m) = (self.n, self.m);
        let (a, b) = (&self.a, &self.b);
        let (pa, pb, mm, g) = (&mut w.pa, &mut w.pb, &mut w.mm, &mut w.g);
        mul_into(pm, a, pa, n, n);
        mul_into(pm, b, pb, n, m);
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
        if let Some(outs) = joseph {
            self.joseph_update(pm, outs, w, kk);
            return Ok(());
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

    /// `P_k = (A - BK)' P_{k+1} (A - BK) + sum_o w_o v_o v_o' + sum_i rs_i
    /// k_i k_i'` with `v_o = c_o - K' d_o` and `k_i` the rows of `K`: the
    /// same `P_k` as `Qx + A'PA - M'K` in exact arithmetic (expand with
    /// `Qx = sum w c c'`, `Nx = sum w c d'`, `Ru = sum w d d' + diag(rs)`
    /// and `G K = M`), but a sum of positive semidefinite terms instead of
    /// a difference (Joseph's form; Anderson & Moore, *Optimal Filtering*,
    /// 1979, Sec. 6.5, for the dual filter). Under the interior-point
    /// weights of a limit on the state alone (`lambda / s` up to 1e17 on
    /// the velocity model's states, issue 24) `A'PA - M'K` is a difference
    /// of terms near 1e28 whose remainder along the limited direction is
    /// ~1e14: its rounding left `P` with eigenvalues down to -3.5e-3 of
    /// the largest, and `G = R_u + B'PB` indefinite a few samples on.
    fn joseph_update(&self, pm: &mut [f64], outs: &[(usize, f64)], w: &mut StepWork, kk: &[f64]) {
        let (n, m) = (self.n, self.m);
        let (a, b, c, d) = (&self.a, &self.b, &self.c, &self.d);
        let (f, pf, v) = (&mut w.f, &mut w.pf, &mut w.v);
        for r in 0..n {
            for j in 0..n {
                let mut s = a[r * n + j];
                for t in 0..m {
                    s -= b[r * m + t] * kk[t * n + j];
                }
                f[r * n + j] = s;
            }
        }
        mul_into(pm, f, pf, n, n);
        for r in 0..n {
            for j in r..n {
                let mut s = 0.0;
                for t in 0..n {
                    s += f[t * n + r] * pf[t * n + j];
                }
                pm[r * n + j] = s;
            }
        }
        let add = |pm: &mut [f64], v: &[f64], wt: f64| {
            for r in 0..n {
                let wr = wt * v[r];
                if wr != 0.0 {
                    for j in r..n {
                        pm[r * n + j] += wr * v[j];
                    }
                }
            }
        };
        for &(o, wt) in outs {
            for j in 0..n {
                let mut s = c[o * n + j];
                for t in 0..m {
                    s -= kk[t * n + j] * d[o * m + t];
                }
                v[j] = s;
            }
            add(pm, v, wt);
        }
        for i in 0..m {
            add(pm, &kk[i * n..(i + 1) * n], self.rs[i]);
        }
        for r in 0..n {
            for j in 0..r {
                pm[r * n + j] = pm[j * n + r];
            }
        }
    }

    pub(super) fn step_work(&self) -> StepWork {
        let (n, m) = (self.n, self.m);
        StepWork {
            pa: vec![0.0; n * n],
            pb: vec![0.0; n * m],
            mm: vec![0.0; m * n],
            g: vec![0.0; m * m],
            f: vec![0.0; n * n],
            pf: vec![0.0; n * n],
            v: vec![0.0; n],
        }
    }

    /// The stationary stage (see [`Stationary`]), `None` when the DARE has
    /// no stabilising solution (then every sample is factored).
    pub(super) fn stationary(&self) -> Result<Option<Stationary>> {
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
        self.riccati_step(&mut pm, &qx0, &nx0, &ru0, &mut w, &mut k, &mut l, None)?;
        // The recursion's own rounding band around P_inf (as
        // `riccati::rounding_band`): the largest distance over steps from it.
        let mut band: f64 = (0..n * n)
            .map(|i| (pm[i] - p_inf[i]).abs())
            .fold(0.0, f64::max);
        let (mut k2, mut l2) = (k.clone(), l.clone());
        for _ in 0..32 {
            self.riccati_step(&mut pm, &qx0, &nx0, &ru0, &mut w, &mut k2, &mut l2, None)?;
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
    pub(super) fn negligible(&self, st: Option<&Stationary>, i: usize, w: f64) -> bool {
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
    /// stationary shortcut of [`Stationary`]. When `G` fails to factor,
    /// the pass again with Joseph's form of the `P` update on the samples
    /// with limit weights ([`Self::joseph_update`]): the plain form where
    /// it works keeps the unconstrained factor and the bench's rounding
    /// as they were (Joseph's everywhere moved the N = 1e6 bench from 1
    /// to 2 active-set rounds, 15.5 to 20.4 s).
    pub(super) fn factor(
        &self,
        n_s: usize,
        wc: &[Vec<f64>],
        st: Option<&Stationary>,
    ) -> Result<Factor> {
        // `MILC_RICCATI_JOSEPH=1`: Joseph's form from the start (to check
        // it against the dense QP, `tests/constrain_tight.rs`).
        let forced = std::env::var_os("MILC_RICCATI_JOSEPH").is_some();
        self.factor_form(n_s, wc, st, forced).or_else(|e| {
            if trace() {
                eprintln!("TRACE factor: {e}; again in Joseph's form");
            }
            self.factor_form(n_s, wc, st, true)
        })
    }

    fn factor_form(
        &self,
        n_s: usize,
        wc: &[Vec<f64>],
        st: Option<&Stationary>,
        joseph: bool,
    ) -> Result<Factor> {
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
            let outs: Option<Vec<(usize, f64)>> = (joseph && !weighted.is_empty()).then(|| {
                let cost = (0..p).map(|o| (o, self.q[o]));
                cost.chain(weighted.iter().map(|&i| (p + i, wc[i][k])))
                    .collect()
            });
            self.riccati_step(
                &mut pm,
                &qx,
                &nx,
                &ru,
                &mut w,
                &mut kk,
                &mut l,
                outs.as_deref(),
            )?;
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
    /// weights `q` and `wc` as factored), linear input terms `lin` and
    /// linear terms `-glin' z` on the limit outputs (empty: none; the
    /// multipliers of the active-set method, `glin = -nu`):
    /// `Delta` and all outputs `y = C x + D Delta`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn solve_lq(
        &self,
        fac: &Factor,
        wc: &[Vec<f64>],
        tau: &[&[f64]],
        lin: &[&[f64]],
        glin: &[Vec<f64>],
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
                let mut wt = if w == 0.0 || t == 0.0 { 0.0 } else { w * t };
                if o >= p && !glin.is_empty() {
                    wt += glin[o - p][k];
                }
                if wt == 0.0 {
                    continue;
                }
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
            super::kkt::flush_subnormal(&mut pn);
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
    pub(super) fn adjoint(&self, v: &[&[f64]], outs: std::ops::Range<usize>, g: &mut [Vec<f64>]) {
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
            super::kkt::flush_subnormal(&mut mn);
            std::mem::swap(&mut mu, &mut mn);
        }
    }

    /// The LQ solve with iterative refinement: the solution's own gradient
    /// (output weights times residuals through the adjoint, plus the input
    /// terms) solved for with the same factor and subtracted, while it
    /// shrinks, `rounds` times at most. With `exact`, each round's residual
    /// from the outputs of `delta` simulated in compensated arithmetic
    /// ([`super::kkt::outputs_compensated`]): mixed-precision iterative
    /// refinement (Wilkinson; Higham, *Accuracy and Stability of
    /// Numerical Algorithms*, 2nd ed., ch. 12). Near the optimum the cost
    /// outputs' residuals `y - e` are a small difference of large
    /// signals, and their plain rounding, weighted by `W_q`, left the
    /// solution 5e-8 from stationarity at N = 1e5; `y` is returned as the
    /// exact outputs of the returned `delta`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn refine(
        &self,
        fac: &Factor,
        wc: &[Vec<f64>],
        tau: &[&[f64]],
        lin: &[&[f64]],
        glin: &[Vec<f64>],
        delta: &mut [Vec<f64>],
        y: &mut [Vec<f64>],
        scratch: &mut Scratch,
        rounds: usize,
        exact: bool,
    ) -> f64 {
        self.solve_lq(fac, wc, tau, lin, glin, delta, y);
        let (m, p, np) = (self.m, self.p, self.np());
        let mut last = f64::INFINITY;
        let mut ey: Vec<Vec<f64>> = Vec::new();
        for round in 0..=rounds {
            if exact {
                let (yc, e) = super::kkt::outputs_compensated(self, delta, &tau[..p]);
                for (a, b) in y.iter_mut().zip(yc) {
                    *a = b;
                }
                ey = e;
            }
            if round == rounds {
                break;
            }
            // v_o = w_o (y_o - tau_o)
            for o in 0..np {
                for k in 0..y[o].len() {
                    let w = if o < p { self.q[o] } else { wc[o - p][k] };
                    let r = if exact && o < p {
                        ey[o][k]
                    } else {
                        y[o][k] - tau[o][k]
                    };
                    let mut v = if w == 0.0 { 0.0 } else { w * r };
                    if o >= p && !glin.is_empty() {
                        v -= glin[o - p][k];
                    }
                    scratch.v[o][k] = v;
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
            self.solve_lq(fac, wc, &zero, &gl, &[], &mut scratch.dd, &mut scratch.dy);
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

/// `Qx += w c_o c_o'`, `Nx += w c_o d_o'`, `Ru += w d_o d_o'`.
pub(super) fn rank_one(
    qx: &mut [f64],
    nx: &mut [f64],
    ru: &mut [f64],
    s: &StageQp,
    o: usize,
    w: f64,
) {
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
pub(super) fn cholesky(g: &[f64], m: usize, l: &mut [f64]) -> Option<()> {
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
pub(super) fn chol_solve_strided(l: &[f64], m: usize, b: &mut [f64], col: usize, stride: usize) {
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

/// `out = x y` for row-major `x` (rows x `inner`) and `y` (`inner` x
/// `cols`), each entry summed over `t` in order (the pass's rounding, which
/// the bench's figures and the dense-QP tests were set against).
fn mul_into(x: &[f64], y: &[f64], out: &mut [f64], inner: usize, cols: usize) {
    for (row, o) in x.chunks_exact(inner).zip(out.chunks_exact_mut(cols)) {
        for (c, oc) in o.iter_mut().enumerate() {
            let mut s = 0.0;
            for t in 0..inner {
                s += row[t] * y[t * cols + c];
            }
            *oc = s;
        }
    }
}
