//! `on_limit = "clip"` writes the feasible feedforward nearest to the learned
//! one: checked against an independent dense route (Dykstra's alternating
//! projections onto each constraint's slab, which converges to the
//! Euclidean projection onto their intersection: Boyle & Dykstra 1986),
//! with the constraints evaluated here from their definitions, and by the
//! KKT conditions of the returned multipliers.

use std::path::Path;

use milc::io::Feedforward;
use milc::limits::projection::{project, Kind, RateLimits, SetpointPath};
use milc::limits::{Limits, OnLimit};

use crate::common::*;

const TS: f64 = 1e-3;
const N: usize = 40;

/// The physical constraints of `r` as dense rows `g_i . r + c_i` with their
/// limits, built from the definitions: `y = S r + a^{k+1} r_d[0]` with
/// `S[k][j] = (1 - a) a^{k-j}` (the lag from rest at `r_d[0]`), velocity and
/// acceleration its backward differences (rest before the trial).
struct Dense {
    rows: Vec<(Kind, usize, Vec<f64>, f64, f64)>, // kind, k, g, c, limit
}

impl Dense {
    fn new(r_d: &[f64], pole: f64, lim: &RateLimits) -> Self {
        let n = r_d.len();
        let c = r_d[0];
        // y_k = sum_j S[k][j] r_j + a^{k+1} c; index -1 and -2: y = c.
        let y_row = |k: i64| -> (Vec<f64>, f64) {
            if k < 0 {
                return (vec![0.0; n], c);
            }
            let k = k as usize;
            let g = (0..n)
                .map(|j| {
                    if j <= k {
                        (1.0 - pole) * pole.powi((k - j) as i32)
                    } else {
                        0.0
                    }
                })
                .collect();
            (g, pole.powi(k as i32 + 1) * c)
        };
        let comb = |parts: &[(f64, (Vec<f64>, f64))]| -> (Vec<f64>, f64) {
            let mut g = vec![0.0; n];
            let mut c0 = 0.0;
            for (w, (gi, ci)) in parts {
                for j in 0..n {
                    g[j] += w * gi[j];
                }
                c0 += w * ci;
            }
            (g, c0)
        };
        let mut rows = Vec::new();
        for k in 0..n as i64 {
            if let Some(d) = lim.dev {
                let mut g = vec![0.0; n];
                g[k as usize] = 1.0;
                rows.push((Kind::Dev, k as usize, g, -r_d[k as usize], d));
            }
            if let Some(v) = lim.vel {
                let (g, c0) = comb(&[(1.0 / TS, y_row(k)), (-1.0 / TS, y_row(k - 1))]);
                rows.push((Kind::Vel, k as usize, g, c0, v));
            }
            if let Some(a) = lim.acc {
                let t2 = TS * TS;
                // acc_0 = vel_0 / Ts (vel_{-1} = 0): y_{-1} = y_{-2} = c makes it so.
                let (g, c0) = comb(&[
                    (1.0 / t2, y_row(k)),
                    (-2.0 / t2, y_row(k - 1)),
                    (1.0 / t2, y_row(k - 2)),
                ]);
                rows.push((Kind::Acc, k as usize, g, c0, a));
            }
        }
        Dense { rows }
    }

    fn value(&self, i: usize, r: &[f64]) -> f64 {
        let (_, _, g, c, _) = &self.rows[i];
        g.iter().zip(r).map(|(a, b)| a * b).sum::<f64>() + c
    }

    /// The largest violation, as a fraction of its limit.
    fn worst_violation(&self, r: &[f64]) -> f64 {
        (0..self.rows.len())
            .map(|i| (self.value(i, r).abs() - self.rows[i].4) / self.rows[i].4)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// Dykstra's algorithm over the slabs `|g r + c| <= limit`, until a whole
    /// cycle moves no coordinate by more than 1e-15 mm.
    fn dykstra(&self, x: &[f64]) -> Vec<f64> {
        let n = x.len();
        let mut r = x.to_vec();
        let mut inc = vec![vec![0.0; n]; self.rows.len()];
        let norms: Vec<f64> = self
            .rows
            .iter()
            .map(|row| row.2.iter().map(|v| v * v).sum())
            .collect();
        for _ in 0..400_000 {
            let mut change = 0.0f64;
            for (i, row) in self.rows.iter().enumerate() {
                let v: Vec<f64> = (0..n).map(|j| r[j] + inc[i][j]).collect();
                let t: f64 = row.2.iter().zip(&v).map(|(a, b)| a * b).sum::<f64>() + row.3;
                let over = t - t.clamp(-row.4, row.4);
                for j in 0..n {
                    let p = v[j] - over / norms[i] * row.2[j];
                    inc[i][j] = v[j] - p;
                    change = change.max((p - r[j]).abs());
                    r[j] = p;
                }
            }
            if change < 1e-15 {
                break;
            }
        }
        r
    }
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// `r` (the projection under test) against the dense route on the same
/// constraints: feasible by the definitions, no farther from `x`, and the
/// same point (the projection onto a convex set is unique). Dykstra stops
/// when a cycle moves no sample by 1e-15 mm; on these small problems it is
/// then within ~1e-9 mm of its limit point, against distances of ~0.1 mm.
fn assert_nearest_feasible(dense: &Dense, r: &[f64], x: &[f64]) {
    // The check downstream allows 1e-9 of a limit.
    let v = dense.worst_violation(r);
    assert!(v <= 1e-9, "the projected r exceeds a limit by {v:e} of it");
    let brute = dense.dykstra(x);
    let vb = dense.worst_violation(&brute);
    assert!(vb <= 1e-9, "Dykstra did not converge: {vb:e}");
    let (d_mine, d_brute) = (dist(r, x), dist(&brute, x));
    assert!(
        d_mine <= d_brute * (1.0 + 1e-7),
        "projection {d_mine:e} mm from the learned r, the dense route {d_brute:e} mm"
    );
    let diff: Vec<f64> = r.iter().zip(&brute).map(|(a, b)| a - b).collect();
    let gap = max_abs(&diff);
    assert!(
        gap < 1e-7,
        "projection and dense route differ by {gap:e} mm"
    );
}

/// A 1 mm move out and back in 40 ms (78.5 mm/s, 1.2e4 mm/s^2 at its
/// peaks) and a learned `r` with a spike and a sample-to-sample wiggle on it.
fn case() -> (Vec<f64>, Vec<f64>) {
    let r_d = raised_cosine(N, 1.0);
    let x: Vec<f64> = r_d
        .iter()
        .enumerate()
        .map(|(k, v)| {
            v + 0.004 * if k % 2 == 0 { 1.0 } else { -1.0 } + if k == 25 { 0.03 } else { 0.0 }
        })
        .collect();
    (r_d, x)
}

/// The velocity limit below r_d's own peak and an acceleration limit both
/// bind: the greedy sample-by-sample clipper lags and rings; the projection
/// must be feasible and as near to the learned `r` as the dense route.
#[test]
fn clip_is_the_nearest_feasible_reference() {
    let (r_d, x) = case();
    let lim = Limits {
        max_u_mm_s: Some(10.0),
        max_r_dev_mm: Some(0.2),
        max_r_vel_mm_s: Some(60.0),
        max_r_acc_mm_s2: Some(1.0e4),
        on_limit: OnLimit::Clip,
        ..Default::default()
    };
    let u: Vec<f64> = (0..N).map(|k| 15.0 * (k as f64 * 0.5).sin()).collect();
    let mut ff = Feedforward {
        ts: TS,
        r_d: r_d.clone(),
        r: x.clone(),
        u: u.clone(),
    };
    let rep = lim.enforce(&mut ff, Path::new("axis.toml")).unwrap();
    assert!(rep.clipped);
    // u: the box's projection is the clamp.
    for (a, b) in ff.u.iter().zip(&u) {
        assert_eq!(*a, b.clamp(-10.0, 10.0));
    }
    let rl = RateLimits {
        dev: lim.max_r_dev_mm,
        vel: lim.max_r_vel_mm_s,
        acc: lim.max_r_acc_mm_s2,
    };
    // Without a position-loop gain the rates are of r itself (pole 0).
    let dense = Dense::new(&r_d, 0.0, &rl);
    assert_nearest_feasible(&dense, &ff.r, &x);
    // The report says how far it moved.
    let m = rep.moved.expect("moved figures");
    let dr: Vec<f64> = ff.r.iter().zip(&x).map(|(a, b)| (a - b) * 1e3).collect();
    assert!((m.r_max_um - max_abs(&dr)).abs() < 1e-9 && (m.r_rms_um - rms(&dr)).abs() < 1e-9);
    let du_max = u.iter().fold(0.0f64, |m, v| m.max(v.abs() - 10.0));
    assert!(
        (m.u_max_mm_s - du_max).abs() < 1e-12,
        "u moved by the excess over 10 mm/s: {m:?}"
    );
}

/// Rates judged through the position loop's lag (K_pp = 180 1/s at 1 kHz:
/// pole 0.835): the same dense comparison, and the KKT conditions of the
/// returned multipliers, evaluated on the dense rows.
#[test]
fn projection_through_the_position_loop_meets_kkt() {
    let (r_d, x) = case();
    let path = SetpointPath::new(Some(180.0), TS);
    let rl = RateLimits {
        dev: Some(0.2),
        vel: Some(60.0),
        acc: Some(6.0e3),
    };
    let p = project(&x, &r_d, &path, &rl).unwrap();
    let dense = Dense::new(&r_d, (-180.0 * TS).exp(), &rl);
    assert_nearest_feasible(&dense, &p.r, &x);
    // KKT: r - x + sum lambda_i grad g_i = 0 (stationarity), lambda_i of
    // the sign of the bound it presses, and nonzero only where g_i is at it.
    assert_eq!(p.multipliers.len(), dense.rows.len());
    let mut station: Vec<f64> = p.r.iter().zip(&x).map(|(a, b)| a - b).collect();
    let lmax = p.multipliers.iter().fold(0.0f64, |m, l| m.max(l.2.abs()));
    let mut active = 0;
    for (i, &(kind, k, l)) in p.multipliers.iter().enumerate() {
        let (dk, kk, g, _, limit) = &dense.rows[i];
        assert_eq!((kind, k), (*dk, *kk));
        for j in 0..N {
            station[j] += l * g[j];
        }
        // Complementarity: |lambda| times the distance to the pressed bound.
        let slack = limit - l.signum() * dense.value(i, &p.r);
        assert!(
            l.abs() * slack <= 1e-9 * lmax * limit,
            "{kind:?} at {k}: lambda {l:e} with slack {slack:e}"
        );
        if l.abs() > 1e-6 * lmax {
            active += 1;
        }
    }
    assert!(
        active >= 3,
        "the case should press several limits: {active}"
    );
    // The gradients' scale: up to 2/Ts^2 = 2e6 per mm times lambda; the
    // residual is left by the interior-point's last step (gap 1e-13).
    let st = max_abs(&station);
    assert!(st < 1e-9, "stationarity residual {st:e} mm");
}

/// With no rate limit binding the projection leaves a feasible r alone, and
/// an infeasible set (r_d faster than the velocity limit, r held within
/// 1 um of it) is refused with the limits named, nothing written.
#[test]
fn feasible_is_kept_and_contradictory_limits_refused() {
    let (r_d, _) = case();
    let lim = Limits {
        max_r_vel_mm_s: Some(100.0),
        max_r_acc_mm_s2: Some(2.0e4),
        on_limit: OnLimit::Clip,
        ..Default::default()
    };
    let mut ff = Feedforward {
        ts: TS,
        r_d: r_d.clone(),
        r: r_d.clone(),
        u: vec![0.0; N],
    };
    let rep = lim.enforce(&mut ff, Path::new("axis.toml")).unwrap();
    assert!(!rep.clipped && ff.r == r_d);
    let tight = Limits {
        max_r_dev_mm: Some(1e-3),
        max_r_vel_mm_s: Some(40.0),
        ..lim
    };
    let e = tight.enforce(&mut ff, Path::new("axis.toml")).unwrap_err();
    assert_eq!(e.exit_code(), 2, "{e}");
    assert!(e.to_string().contains("limits"), "{e}");
}
