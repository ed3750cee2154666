//! The feasible reference nearest to the learned one: the Euclidean
//! projection of `r` onto the rate limits of `[limits]` (`on_limit = "clip"`).
//!
//! **What is limited.** A drive does not take `r` sample by sample: its P
//! position loop (gain `K_pp`, the `K_v` factor) with a much faster velocity
//! loop makes the motor follow `r` through the first-order lag
//! `K_pp / (s + K_pp)` (the standard model of a CNC position loop, e.g.
//! Groß, Hamann, Wiegärtner, *Electrical Feed Drives in Automation*, ch. 6:
//! following error `v / K_v`; Altintas, *Manufacturing Automation*, ch. 6).
//! The rate limits are therefore judged on the drive's setpoint path
//! `y = S r`, the lag discretised with its exact step response,
//! `y[k] = a y[k-1] + (1 - a) r[k]`, `a = exp(-K_pp Ts)`, starting at rest at
//! `r_d[0]`; velocity and acceleration are its backward differences. A
//! sample-to-sample wiggle of `r` near Nyquist (noise learned through the
//! non-minimum-phase inverse, amplified twice by `1/Ts` in a raw second
//! difference at 4 kHz) barely moves the motor and is not counted; a step
//! of `r` still is (`K_pp` times the step per sample of acceleration).
//! Without a position-loop gain (`a = 0`) `y = r`.
//!
//! **Which norm.** The projection minimises `||r - r_learned||_2` (plain
//! least squares). The limit set is a product of a set for `u` (a box) and
//! one for `r`, and the weights of eq. (5) are scalars per channel, so the
//! `W_s`- or `W_r`-weighted nearest point is the same point: the channels
//! separate and a scalar weight does not move a minimiser. `u` is clamped
//! (the projection onto a box); `r` is projected here.
//!
//! **How.** In the variable `delta = S (r - r_learned)` every constraint
//! touches at most three neighbouring samples (`|r - r_d| <= D` through
//! `S^{-1}`, bidiagonal; velocity and acceleration directly) and the
//! objective `||S^{-1} delta||^2` is tridiagonal. The QP is solved by
//! Mehrotra's primal-dual interior-point method (Nocedal & Wright,
//! *Numerical Optimization*, 2nd ed., Alg. 16.4), each Newton step one
//! banded (bandwidth 2) Cholesky factorisation: O(N) per iteration, some
//! 20-40 iterations whatever N. It stops when every constraint holds to
//! [`FEASIBILITY`] of its limit and the duality measure is below
//! [`GAP`]; the multipliers are returned as the certificate (KKT).

use crate::error::{Error, Result};

/// Every constraint holds to this fraction of its limit at the returned point
/// (the limit check downstream accepts 1e-9).
pub const FEASIBILITY: f64 = 1e-11;

/// Duality gap `sum s_i z_i` (mm^2) at which the point counts as optimal:
/// for a feasible point the objective `1/2 ||r - r_learned||^2` is then
/// within the gap of its minimum, and (the objective being 1-strongly
/// convex in `r`) `||r - r_exact||_2 <= sqrt(2 gap)` = 0.14 nm.
pub const GAP: f64 = 1e-14;

/// Dual residual (stationarity of the Lagrangian) at which the point counts
/// as optimal, mm: the `r` it leaves is within about this of the exact
/// projection (rows on `delta` are rows on `r` times `S^{-1}`, of norm ~`b`).
pub const STATIONARITY_MM: f64 = 1e-9;

/// Most interior-point iterations before the projection gives up (a set
/// with no point at all, e.g. `r_d` itself faster than the velocity limit
/// but `max_r_dev_mm` too tight to let `r` cut the corner).
pub const MAX_ITERATIONS: usize = 200;

/// The drive's setpoint path `y = S r`: the position loop's lag.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SetpointPath {
    /// `a = exp(-K_pp Ts)`; 0: `y = r`.
    pub pole: f64,
    pub ts: f64,
}

impl SetpointPath {
    /// The lag of a P position loop with gain `kpp` (1/s), or none.
    pub fn new(kpp_per_s: Option<f64>, ts: f64) -> Self {
        SetpointPath {
            pole: kpp_per_s.map_or(0.0, |k| (-k * ts).exp()),
            ts,
        }
    }

    /// `y = S r`, at rest at `rest` before the trial.
    pub fn filter(&self, r: &[f64], rest: f64) -> Vec<f64> {
        let a = self.pole;
        let mut prev = rest;
        r.iter()
            .map(|&x| {
                prev = a * prev + (1.0 - a) * x;
                prev
            })
            .collect()
    }

    /// Velocity and acceleration of the setpoint path, backward differences
    /// with the axis at rest at `rest` before the trial.
    pub fn rates(&self, r: &[f64], rest: f64) -> (Vec<f64>, Vec<f64>) {
        let y = self.filter(r, rest);
        let ts = self.ts;
        let vel: Vec<f64> = (0..y.len())
            .map(|k| (y[k] - if k == 0 { rest } else { y[k - 1] }) / ts)
            .collect();
        let acc: Vec<f64> = (0..vel.len())
            .map(|k| (vel[k] - if k == 0 { 0.0 } else { vel[k - 1] }) / ts)
            .collect();
        (vel, acc)
    }
}

/// The limits on `r` the projection enforces (each optional).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RateLimits {
    /// `|r - r_d| <= dev`, mm.
    pub dev: Option<f64>,
    /// `|dy/dt| <= vel`, mm/s.
    pub vel: Option<f64>,
    /// `|d^2y/dt^2| <= acc`, mm/s^2.
    pub acc: Option<f64>,
}

/// Which constraint a multiplier belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Dev,
    Vel,
    Acc,
}

/// The projected `r` and its certificate.
#[derive(Debug, Clone, PartialEq)]
pub struct Projected {
    pub r: Vec<f64>,
    /// Per constraint `(kind, k, lambda)` with `lambda` the multiplier of the
    /// physical constraint (`r_k - r_d,k`, `vel_k`, `acc_k` in their units):
    /// KKT reads `r - r_learned + sum lambda grad g = 0`, `lambda > 0` only
    /// where `g = +limit`, `lambda < 0` only where `g = -limit`.
    pub multipliers: Vec<(Kind, usize, f64)>,
    pub iterations: usize,
}

/// One constraint row on `delta`: `lo <= c0 d[k] + c1 d[k-1] + c2 d[k-2] <= hi`,
/// scaled to unit half-width (`scale` = the half-width it was divided by,
/// in the physical unit).
struct Row {
    kind: Kind,
    k: usize,
    c: [f64; 3],
    lo: f64,
    hi: f64,
    scale: f64,
}

impl Row {
    fn dot(&self, d: &[f64]) -> f64 {
        let mut s = self.c[0] * d[self.k];
        if self.k >= 1 {
            s += self.c[1] * d[self.k - 1];
        }
        if self.k >= 2 {
            s += self.c[2] * d[self.k - 2];
        }
        s
    }

    /// `out += w * g`.
    fn add_to(&self, out: &mut [f64], w: f64) {
        out[self.k] += w * self.c[0];
        if self.k >= 1 {
            out[self.k - 1] += w * self.c[1];
        }
        if self.k >= 2 {
            out[self.k - 2] += w * self.c[2];
        }
    }
}

/// A symmetric matrix of bandwidth 2: `d0[k] = K[k][k]`, `d1[k] = K[k][k-1]`,
/// `d2[k] = K[k][k-2]`.
struct Band {
    d0: Vec<f64>,
    d1: Vec<f64>,
    d2: Vec<f64>,
}

impl Band {
    fn add_row(&mut self, row: &Row, w: f64) {
        let k = row.k;
        for i in 0..3 {
            for j in 0..=i {
                if k < i {
                    continue;
                }
                // (k - j, k - i): the row of the entry is k - j >= k - i.
                let v = w * row.c[i] * row.c[j];
                let (r, off) = (k - j, i - j);
                match off {
                    0 => self.d0[r] += v,
                    1 => self.d1[r] += v,
                    _ => self.d2[r] += v,
                }
            }
        }
    }

    /// `L D L^T` in place: `d0 <- D`, `d1 <- L[k][k-1]`, `d2 <- L[k][k-2]`.
    fn factor(&mut self) -> Result<()> {
        let n = self.d0.len();
        for k in 0..n {
            if k >= 2 {
                self.d2[k] /= self.d0[k - 2];
            }
            if k >= 1 {
                let mut v = self.d1[k];
                if k >= 2 {
                    v -= self.d2[k] * self.d0[k - 2] * self.d1[k - 1];
                }
                self.d1[k] = v / self.d0[k - 1];
            }
            let mut dk = self.d0[k];
            if k >= 1 {
                dk -= self.d1[k] * self.d1[k] * self.d0[k - 1];
            }
            if k >= 2 {
                dk -= self.d2[k] * self.d2[k] * self.d0[k - 2];
            }
            if !(dk > 0.0 && dk.is_finite()) {
                return Err(Error::Numeric(format!(
                    "limit projection: the Newton matrix lost positive definiteness at sample {k}"
                )));
            }
            self.d0[k] = dk;
        }
        Ok(())
    }

    fn solve(&self, b: &mut [f64]) {
        let n = b.len();
        for k in 0..n {
            if k >= 1 {
                b[k] -= self.d1[k] * b[k - 1];
            }
            if k >= 2 {
                b[k] -= self.d2[k] * b[k - 2];
            }
        }
        for (x, d) in b.iter_mut().zip(&self.d0) {
            *x /= d;
        }
        for k in (0..n).rev() {
            if k + 1 < n {
                b[k] -= self.d1[k + 1] * b[k + 1];
            }
            if k + 2 < n {
                b[k] -= self.d2[k + 2] * b[k + 2];
            }
        }
    }
}

/// The `r` nearest to `learned` (least squares) with `|r - r_d| <= dev` and
/// the setpoint path's velocity and acceleration within `vel`, `acc`.
/// An error when no such `r` was found (the limits contradict each other).
pub fn project(
    learned: &[f64],
    r_d: &[f64],
    path: &SetpointPath,
    lim: &RateLimits,
) -> Result<Projected> {
    let n = learned.len();
    assert_eq!(n, r_d.len(), "r and r_d of one feedforward");
    if n == 0 || (lim.vel.is_none() && lim.acc.is_none() && lim.dev.is_none()) {
        return Ok(Projected {
            r: learned.to_vec(),
            multipliers: vec![],
            iterations: 0,
        });
    }
    let (a, ts) = (path.pole, path.ts);
    let b = 1.0 / (1.0 - a);
    let rest = r_d[0];
    // The learned path's rates: the constraints on delta are theirs shifted.
    let (v0, a0) = path.rates(learned, rest);
    let mut rows = Vec::with_capacity(3 * n);
    for k in 0..n {
        if let Some(d) = lim.dev {
            // r - x = S^{-1} delta = b (delta_k - a delta_{k-1}).
            let x = learned[k] - r_d[k];
            rows.push(Row {
                kind: Kind::Dev,
                k,
                c: [b / d, -a * b / d, 0.0],
                lo: (-d - x) / d,
                hi: (d - x) / d,
                scale: d,
            });
        }
        if let Some(v) = lim.vel {
            // vel_k = v0_k + (delta_k - delta_{k-1}) / ts.
            let w = v * ts;
            rows.push(Row {
                kind: Kind::Vel,
                k,
                c: [1.0 / w, -1.0 / w, 0.0],
                lo: (-v - v0[k]) / v,
                hi: (v - v0[k]) / v,
                scale: v,
            });
        }
        if let Some(acc) = lim.acc {
            let w = acc * ts * ts;
            rows.push(Row {
                kind: Kind::Acc,
                k,
                c: [1.0 / w, -2.0 / w, 1.0 / w],
                lo: (-acc - a0[k]) / acc,
                hi: (acc - a0[k]) / acc,
                scale: acc,
            });
        }
    }
    let delta = interior_point(n, a, b, &rows)?;
    let (delta, z, iterations) = delta;
    // r = x + b (delta_k - a delta_{k-1}).
    let r: Vec<f64> = (0..n)
        .map(|k| learned[k] + b * (delta[k] - if k > 0 { a * delta[k - 1] } else { 0.0 }))
        .collect();
    // Multipliers of the physical constraints: the scaled row is
    // g_phys / scale (its bounds too), so lambda_phys = lambda_scaled / scale
    // up to the factor S^T of the change of variables, which the row
    // coefficients already carry (rows on delta = S (r - x) are rows on r).
    let multipliers = rows
        .iter()
        .zip(z)
        .map(|(row, l)| (row.kind, row.k, l / row.scale))
        .collect();
    Ok(Projected {
        r,
        multipliers,
        iterations,
    })
}

/// Mehrotra's predictor-corrector on `min 1/2 ||b L delta||^2` subject to
/// `lo <= G delta <= hi` (rows scaled to unit half-width). Returns `delta`,
/// the multipliers `z_hi - z_lo` per row, and the iteration count.
fn interior_point(n: usize, a: f64, b: f64, rows: &[Row]) -> Result<(Vec<f64>, Vec<f64>, usize)> {
    let m = rows.len();
    // P = b^2 L^T L, (L d)_k = d_k - a d_{k-1}.
    let p_times = |d: &[f64]| -> Vec<f64> {
        let ld: Vec<f64> = (0..n)
            .map(|k| d[k] - if k > 0 { a * d[k - 1] } else { 0.0 })
            .collect();
        (0..n)
            .map(|k| b * b * (ld[k] - if k + 1 < n { a * ld[k + 1] } else { 0.0 }))
            .collect()
    };
    let mut d = vec![0.0; n];
    let (mut s1, mut s2) = (vec![1.0; m], vec![1.0; m]);
    let (mut z1, mut z2) = (vec![1.0; m], vec![1.0; m]);
    let step_to_boundary = |x: &[f64], dx: &[f64]| -> f64 {
        x.iter()
            .zip(dx)
            .filter(|(_, d)| **d < 0.0)
            .map(|(x, d)| -x / d)
            .fold(1.0, f64::min)
    };
    let infeasible = || {
        Error::Usage(
            "no reference within all of [limits] was found (the interior-point iteration of the projection diverged): the limits contradict each other, e.g. r_d itself moves faster than max_r_vel_mm_s while max_r_dev_mm keeps r close to it; relax one of them"
                .into(),
        )
    };
    let mut gap0 = None;
    for it in 0..MAX_ITERATIONS {
        let gd: Vec<f64> = rows.iter().map(|r| r.dot(&d)).collect();
        let rp1: Vec<f64> = (0..m).map(|i| gd[i] - rows[i].lo - s1[i]).collect();
        let rp2: Vec<f64> = (0..m).map(|i| rows[i].hi - gd[i] - s2[i]).collect();
        let mut rd = p_times(&d);
        for (i, row) in rows.iter().enumerate() {
            row.add_to(&mut rd, z2[i] - z1[i]);
        }
        let mu = (0..m).map(|i| s1[i] * z1[i] + s2[i] * z2[i]).sum::<f64>() / (2 * m) as f64;
        // Feasibility of the limits themselves (not of the slacks): what the
        // check downstream will see.
        let viol = (0..m)
            .map(|i| (rows[i].lo - gd[i]).max(gd[i] - rows[i].hi).max(0.0))
            .fold(0.0, f64::max);
        let gap = mu * (2 * m) as f64;
        let rd_inf = rd.iter().fold(0.0f64, |x, v| x.max(v.abs()));
        let done = |d: Vec<f64>| {
            let z = (0..m).map(|i| z2[i] - z1[i]).collect();
            Ok((d, z, it))
        };
        if viol <= FEASIBILITY && gap <= GAP && rd_inf <= STATIONARITY_MM * b {
            return done(d);
        }
        // A feasible problem's gap only shrinks; one that grows a
        // millionfold is the iteration chasing an empty set.
        let g0 = *gap0.get_or_insert(gap);
        if !gap.is_finite() || gap > 1e6 * g0 {
            return Err(infeasible());
        }
        // The Newton matrix P + G^T (Z1/S1 + Z2/S2) G.
        let mut k = Band {
            d0: vec![0.0; n],
            d1: vec![0.0; n],
            d2: vec![0.0; n],
        };
        for j in 0..n {
            k.d0[j] = b * b * (1.0 + if j + 1 < n { a * a } else { 0.0 });
            if j >= 1 {
                k.d1[j] = -a * b * b;
            }
        }
        for (i, row) in rows.iter().enumerate() {
            k.add_row(row, z1[i] / s1[i] + z2[i] / s2[i]);
        }
        if let Err(e) = k.factor() {
            // Near the solution the Newton matrix carries z/s ~ 1/gap: if
            // that is what broke it, the point is as good as it gets.
            if viol <= FEASIBILITY && gap <= 1e3 * GAP && rd_inf <= STATIONARITY_MM * b {
                return done(d);
            }
            return Err(if viol > FEASIBILITY { infeasible() } else { e });
        }
        // One Newton direction for complementarity targets rc1, rc2.
        let direction = |rc1: &[f64], rc2: &[f64]| {
            let mut rhs: Vec<f64> = rd.iter().map(|v| -v).collect();
            for (i, row) in rows.iter().enumerate() {
                let w = (rc2[i] + z2[i] * rp2[i]) / s2[i] - (rc1[i] + z1[i] * rp1[i]) / s1[i];
                row.add_to(&mut rhs, w);
            }
            k.solve(&mut rhs);
            let dd = rhs;
            let gdd: Vec<f64> = rows.iter().map(|r| r.dot(&dd)).collect();
            let ds1: Vec<f64> = (0..m).map(|i| gdd[i] + rp1[i]).collect();
            let ds2: Vec<f64> = (0..m).map(|i| -gdd[i] + rp2[i]).collect();
            let dz1: Vec<f64> = (0..m).map(|i| -(rc1[i] + z1[i] * ds1[i]) / s1[i]).collect();
            let dz2: Vec<f64> = (0..m).map(|i| -(rc2[i] + z2[i] * ds2[i]) / s2[i]).collect();
            (dd, ds1, ds2, dz1, dz2)
        };
        let max_step = |ds1: &[f64], ds2: &[f64], dz1: &[f64], dz2: &[f64]| {
            step_to_boundary(&s1, ds1)
                .min(step_to_boundary(&s2, ds2))
                .min(step_to_boundary(&z1, dz1))
                .min(step_to_boundary(&z2, dz2))
        };
        // Predictor (affine scaling).
        let c1: Vec<f64> = (0..m).map(|i| s1[i] * z1[i]).collect();
        let c2: Vec<f64> = (0..m).map(|i| s2[i] * z2[i]).collect();
        let (_, as1, as2, az1, az2) = direction(&c1, &c2);
        let alpha = max_step(&as1, &as2, &az1, &az2);
        let mu_aff = (0..m)
            .map(|i| {
                (s1[i] + alpha * as1[i]) * (z1[i] + alpha * az1[i])
                    + (s2[i] + alpha * as2[i]) * (z2[i] + alpha * az2[i])
            })
            .sum::<f64>()
            / (2 * m) as f64;
        let sigma = (mu_aff / mu).powi(3).min(1.0);
        // Corrector: centring plus the second-order term.
        let c1: Vec<f64> = (0..m)
            .map(|i| s1[i] * z1[i] + as1[i] * az1[i] - sigma * mu)
            .collect();
        let c2: Vec<f64> = (0..m)
            .map(|i| s2[i] * z2[i] + as2[i] * az2[i] - sigma * mu)
            .collect();
        let (dd, ds1, ds2, dz1, dz2) = direction(&c1, &c2);
        let alpha = (0.995 * max_step(&ds1, &ds2, &dz1, &dz2)).min(1.0);
        for j in 0..n {
            d[j] += alpha * dd[j];
        }
        for i in 0..m {
            s1[i] += alpha * ds1[i];
            s2[i] += alpha * ds2[i];
            z1[i] += alpha * dz1[i];
            z2[i] += alpha * dz2[i];
        }
    }
    Err(infeasible())
}
