//! The norm-optimal update in parameter space (module doc of `law::basis`,
//! eq. 5 with `f = f_0 + Psi theta`), and a learning step with it.

use nalgebra::{DMatrix, DVector};

use super::{physical_check, Basis, BasisReport, Columns, Direction, Excitation, Method};
use crate::error::{Error, Result};
use crate::io::{Feedforward, Trial};
use crate::law::model::LearningModel;
use crate::metrics::{rms, ErrorFigures};

pub(super) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Solve the small symmetric system `A x = b` after scaling to unit
/// diagonal (the columns differ by many decades), by SVD with a relative
/// threshold so that a column the data cannot tell apart from the others
/// gets the least-norm value instead of noise.
fn solve_scaled(a: &DMatrix<f64>, b: &DVector<f64>) -> Result<DVector<f64>> {
    let n = a.nrows();
    let s: Vec<f64> = (0..n)
        .map(|i| {
            let d = a[(i, i)];
            if d > 0.0 {
                1.0 / d.sqrt()
            } else {
                1.0
            }
        })
        .collect();
    let sa = DMatrix::from_fn(n, n, |i, j| a[(i, j)] * s[i] * s[j]);
    let sb = DVector::from_fn(n, |i, _| b[i] * s[i]);
    let y = sa
        .svd(true, true)
        .solve(&sb, 1e-12)
        .map_err(|e| Error::Numeric(format!("the parameter update's system: {e}")))?;
    let x = DVector::from_fn(n, |i, _| y[i] * s[i]);
    if x.iter().any(|v| !v.is_finite()) {
        return Err(Error::Numeric("the parameter update is not finite".into()));
    }
    Ok(x)
}

/// The outcome of a parameter update.
#[derive(Debug, Clone)]
pub struct ParamUpdate {
    pub theta: Vec<f64>,
    /// `Psi theta` per channel (the learned part, `f_0` excluded).
    pub learned: Vec<Vec<f64>>,
    /// The predicted next error per output channel, `e_j + H d - G theta`.
    pub e_pred: Vec<Vec<f64>>,
    pub cost: f64,
    /// Which parameter combinations the trial excited weakly.
    pub excitation: Excitation,
}

/// How many of the weakest directions the sidecar lists.
pub const WEAKEST_LISTED: usize = 2;

/// The excitation of the parameters by one trial: the singular values of
/// the whitened regressor `W_q^{1/2} H Psi` with each column scaled to unit
/// norm (equal observability: a parameter moved by the amount that changes
/// the predicted error by 1 alone), from its Gram matrix `G' W_q G`
/// (`gq`). A singular value `sigma` far below 1 is a combination of
/// parameters whose effects on this trial's error nearly cancel: the data
/// pin it `1/sigma` times worse than each parameter alone, so a small
/// unmodelled or noisy share of the error moves `theta` along it, and what
/// is learned there may not carry to a reference that excites it (the
/// regressor's condition number, Bolder & Oomen 2015, Sec. IV).
fn excitation(gq: &DMatrix<f64>, names: &[String]) -> Excitation {
    let n = gq.nrows();
    let s: Vec<f64> = (0..n)
        .map(|i| match gq[(i, i)] {
            d if d > 0.0 => 1.0 / d.sqrt(),
            _ => 0.0,
        })
        .collect();
    let sg = DMatrix::from_fn(n, n, |i, j| gq[(i, j)] * s[i] * s[j]);
    let eig = sg.symmetric_eigen();
    let sv: Vec<f64> = eig.eigenvalues.iter().map(|l| l.max(0.0).sqrt()).collect();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|a, b| sv[*a].total_cmp(&sv[*b]));
    let top = order.last().map_or(0.0, |&k| sv[k]);
    let low = order.first().map_or(0.0, |&k| sv[k]);
    let weakest = order
        .iter()
        .take(WEAKEST_LISTED)
        .map(|&k| {
            let v = eig.eigenvectors.column(k);
            // The sign of an eigenvector is arbitrary: largest component positive.
            let big = (0..n).max_by(|a, b| v[*a].abs().total_cmp(&v[*b].abs()));
            let sign = big.map_or(1.0, |i| v[i].signum());
            let mut comps: Vec<(String, f64)> = (0..n)
                .map(|i| (names[i].clone(), sign * v[i]))
                .filter(|(_, c)| c.abs() >= 0.2)
                .collect();
            comps.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()));
            Direction {
                singular_value: sv[k],
                components: comps,
            }
        })
        .collect();
    Excitation {
        condition: if low > 0.0 { top / low } else { f64::INFINITY },
        smallest_singular_value: low,
        weakest,
    }
}

/// The parameter update of the module doc for one trial (in the update's
/// coordinates, the axis at rest at the origin): `played` per input channel,
/// `e` per output channel.
pub fn update(
    basis: &Basis,
    model: &LearningModel,
    r_d: &[f64],
    origin: f64,
    played: &[&[f64]],
    e: &[&[f64]],
) -> Result<ParamUpdate> {
    let c = basis.columns(r_d, origin);
    let w = &model.weights;
    let h = &model.h;
    // d = f_j - f_0.
    let d: Vec<Vec<f64>> = played
        .iter()
        .enumerate()
        .map(|(i, f)| match (basis.method, i) {
            (Method::Milc, 1) => f.iter().zip(r_d).map(|(a, b)| a - b).collect(),
            _ => f.to_vec(),
        })
        .collect();
    let dref: Vec<&[f64]> = d.iter().map(|v| v.as_slice()).collect();
    let hd = h.forced_response(&dref);
    // The error f_0 would have left: e_j + H d.
    let e0: Vec<Vec<f64>> = e
        .iter()
        .zip(&hd)
        .map(|(a, b)| a.iter().zip(b).map(|(x, y)| x + y).collect())
        .collect();
    let g: Vec<Vec<Vec<f64>>> = c
        .cols
        .iter()
        .map(|col| {
            let r: Vec<&[f64]> = col.iter().map(|v| v.as_slice()).collect();
            h.forced_response(&r)
        })
        .collect();
    let p = g.len();
    let mut a = DMatrix::<f64>::zeros(p, p);
    let mut gq = DMatrix::<f64>::zeros(p, p);
    let mut b = DVector::<f64>::zeros(p);
    for i in 0..p {
        for k in 0..=i {
            let mut v = 0.0;
            for (o, q) in w.q.iter().enumerate() {
                v += q * dot(&g[i][o], &g[k][o]);
            }
            gq[(i, k)] = v;
            gq[(k, i)] = v;
            for (ch, (r, s)) in w.r.iter().zip(&w.s).enumerate() {
                v += (r + s) * dot(&c.cols[i][ch], &c.cols[k][ch]);
            }
            a[(i, k)] = v;
            a[(k, i)] = v;
        }
        let mut v = 0.0;
        for (o, q) in w.q.iter().enumerate() {
            v += q * dot(&g[i][o], &e0[o]);
        }
        for (ch, r) in w.r.iter().enumerate() {
            v += r * dot(&c.cols[i][ch], &d[ch]);
        }
        b[i] = v;
    }
    let theta: Vec<f64> = solve_scaled(&a, &b)?.iter().copied().collect();
    let learned = c.combine(&theta);
    let mut e_pred = e0;
    for (gi, t) in g.iter().zip(&theta) {
        for (ep, go) in e_pred.iter_mut().zip(gi) {
            for (x, y) in ep.iter_mut().zip(go) {
                *x -= t * y;
            }
        }
    }
    let mut cost = 0.0;
    for (q, ep) in w.q.iter().zip(&e_pred) {
        cost += q * dot(ep, ep);
    }
    for (ch, (r, s)) in w.r.iter().zip(&w.s).enumerate() {
        let l = &learned[ch];
        let dd: Vec<f64> = l.iter().zip(&d[ch]).map(|(x, y)| x - y).collect();
        cost += r * dot(&dd, &dd) + s * dot(l, l);
    }
    let names: Vec<String> = c
        .params
        .iter()
        .map(|(ch, f)| format!("{}.{}", ch.name(), f.name()))
        .collect();
    Ok(ParamUpdate {
        theta,
        learned,
        e_pred,
        cost,
        excitation: excitation(&gq, &names),
    })
}

/// RMS in the report's units: mm/s for `u`, um for `r`.
pub(crate) fn rms_channels(learned: &[Vec<f64>]) -> (f64, Option<f64>) {
    (
        learned.first().map_or(0.0, |u| rms(u)),
        learned.get(1).map(|r| rms(r) * crate::metrics::UM_PER_MM),
    )
}

/// The coefficients `c` of the `W_r`-weighted projection of `x` (per
/// channel) on the columns: `min_c sum_ch wr_ch ||x_ch - (Psi c)_ch||^2`.
fn project(c: &Columns, x: &[Vec<f64>], wr: &[f64]) -> Result<Vec<f64>> {
    let p = c.cols.len();
    let a = DMatrix::from_fn(p, p, |i, k| {
        (0..x.len())
            .map(|ch| wr[ch] * dot(&c.cols[i][ch], &c.cols[k][ch]))
            .sum()
    });
    let b = DVector::from_fn(p, |i, _| {
        (0..x.len())
            .map(|ch| wr[ch] * dot(&c.cols[i][ch], &x[ch]))
            .sum()
    });
    Ok(solve_scaled(&a, &b)?.iter().copied().collect())
}

/// `x - Psi c`, per channel.
fn minus(x: &[Vec<f64>], psi: &[Vec<f64>]) -> Vec<Vec<f64>> {
    x.iter()
        .zip(psi)
        .map(|(a, b)| a.iter().zip(b).map(|(x, y)| x - y).collect())
        .collect()
}

/// "Basis plus residual": the time-domain update (eq. 5, `solver`) on what
/// the basis step leaves. The residual is kept orthogonal to the columns
/// (`W_r` metric), so the played feedforward splits back exactly into
/// `f_0 + Psi theta_j + rho_j`; the basis moves at once to `theta_{j+1}`
/// (`up`), the residual learns from the error predicted after that move,
/// `e_j - H Psi (theta_{j+1} - theta_j)`, starting from `rho_j` (so its
/// `W_r` term slows the residual only, not the basis). What the new residual
/// holds in the columns' span goes to `theta` (`up` is updated). Returns the
/// residual per channel, the predicted error and the cost.
#[allow(clippy::type_complexity)]
fn residual_step(
    basis: &Basis,
    model: &LearningModel,
    solver: &crate::law::Solver,
    trial: &Trial,
    origin: f64,
    played: &[&[f64]],
    up: &mut ParamUpdate,
) -> Result<(Vec<Vec<f64>>, Vec<Vec<f64>>, f64)> {
    let cols = basis.columns(&trial.r_d, origin);
    let wr = &model.weights.r;
    // d = f_j - f_0 = Psi theta_j + rho_j.
    let d: Vec<Vec<f64>> = played
        .iter()
        .enumerate()
        .map(|(i, f)| match i {
            1 => f.iter().zip(&trial.r_d).map(|(a, b)| a - b).collect(),
            _ => f.to_vec(),
        })
        .collect();
    let theta_j = project(&cols, &d, wr)?;
    let rho_j = minus(&d, &cols.combine(&theta_j));
    // The error after the basis step with rho_j kept: up.e_pred is f_0 +
    // Psi theta_{j+1}'s, and rho_j adds -H rho_j.
    let rref: Vec<&[f64]> = rho_j.iter().map(|v| v.as_slice()).collect();
    let h_rho = model.h.forced_response(&rref);
    let e_b = minus(&up.e_pred, &h_rho);
    let eref: Vec<&[f64]> = e_b.iter().map(|v| v.as_slice()).collect();
    let sol = solver.solve(&rref, &eref)?;
    // Its share in the columns' span belongs to theta.
    let c = project(&cols, &sol.f_next, wr)?;
    let moved = cols.combine(&c);
    let rho_next = minus(&sol.f_next, &moved);
    let mref: Vec<&[f64]> = moved.iter().map(|v| v.as_slice()).collect();
    let h_moved = model.h.forced_response(&mref);
    up.e_pred = minus(&up.e_pred, &h_moved);
    for (t, ci) in up.theta.iter_mut().zip(&c) {
        *t += ci;
    }
    up.learned = cols.combine(&up.theta);
    Ok((rho_next, sol.e_pred, sol.cost))
}

/// With the residual, the production law (its `Q`, gain and adaptive gain,
/// `law`) on the whole step `f_0 + Psi theta_{j+1} + rho_{j+1} - f_j`, as
/// on the plain step's: the residual is a time-domain update and at full
/// step learns each trial's noise (RMS e_z 0.0565 -> 0.067 um on the
/// shipped axis). On the whole step, not on the residual alone: the
/// basis's part is a full step on the whole error, and a residual held
/// back by a gain < 1 against it leaves the two split inconsistently
/// (measured: gain 0.3 on the residual alone, 1.9 um). A step of `gamma`
/// on both keeps the split (the played signal's projection on the columns
/// is linear), the residual's share of it included.
#[allow(clippy::too_many_arguments)]
fn through_law(
    model: &LearningModel,
    trial: &Trial,
    played: &[&[f64]],
    e: &[&[f64]],
    next: Vec<Vec<f64>>,
    e_pred: Vec<Vec<f64>>,
    cost: f64,
    previous: Option<&Trial>,
) -> (Vec<Vec<f64>>, Vec<Vec<f64>>, crate::law::LawReport) {
    let delta = next
        .iter()
        .zip(played)
        .map(|(n, p)| n.iter().zip(*p).map(|(a, b)| a - b).collect())
        .collect();
    let sol = crate::law::Solution {
        f_next: next,
        delta,
        e_pred,
        cost,
    };
    // Q in the standard form acts on what is learned, not on r_d.
    let base: Vec<Option<&[f64]>> = match model.method {
        Method::Milc => vec![None, Some(&trial.r_d)],
        Method::Dilc => vec![None],
    };
    let prev = previous.map(|t| crate::law::Previous {
        e: match model.method {
            Method::Milc => vec![t.e_c(), t.e_z()],
            Method::Dilc => vec![t.e_z()],
        },
    });
    let (sol, rep) = crate::law::apply(
        &model.law,
        model.q.as_ref(),
        &model.h,
        &model.weights,
        &base,
        played,
        e,
        sol,
        prev.as_ref(),
    );
    (sol.f_next, sol.e_pred, rep)
}

/// A learning step in the basis: the parameter update, and with
/// `residual = true` the time-domain update (`solver`, eq. 5 on the
/// remaining signal) on top; the step's report as the plain step's, and the
/// basis's own. The law's `Q` and gain act on the time-domain update only
/// (the basis functions are smooth functions of `r_d`; their parameters
/// have no high-frequency content to filter); with the residual the law
/// takes the whole step (see [`through_law`]), `previous` (the run's
/// previous trial of the same reference) feeding its adaptive gain. In the
/// update's coordinates.
pub fn learn_step(
    basis: &Basis,
    model: &LearningModel,
    kind: crate::law::SolverKind,
    solver: &crate::law::Solver,
    trial: &Trial,
    origin: f64,
    plant: Option<&crate::plant::TwoMassParams>,
    previous: Option<&Trial>,
) -> Result<(crate::law::step::Step, BasisReport)> {
    let e_c = trial.e_c();
    let e_z = trial.e_z();
    let (played, e): (Vec<&[f64]>, Vec<&[f64]>) = match model.method {
        Method::Milc => (vec![&trial.u, &trial.r], vec![&e_c, &e_z]),
        Method::Dilc => (vec![&trial.u], vec![&e_z]),
    };
    let mut up = update(basis, model, &trial.r_d, origin, &played, &e)?;
    let mut e_pred = up.e_pred.clone();
    let mut cost = up.cost;
    let mut residual = None;
    if basis.section.residual {
        let (res, ep, c) = residual_step(basis, model, solver, trial, origin, &played, &mut up)?;
        residual = Some(res);
        e_pred = ep;
        cost = c;
    }
    // f_0 + Psi theta (+ the residual), per channel.
    let mut next: Vec<Vec<f64>> = up.learned.clone();
    if let Some(r) = next.get_mut(1) {
        r.iter_mut().zip(&trial.r_d).for_each(|(a, b)| *a += b);
    }
    let mut law = None;
    let residual_rms = match &residual {
        Some(res) => {
            for (n, f) in next.iter_mut().zip(res) {
                n.iter_mut().zip(f).for_each(|(a, b)| *a += b);
            }
            let (n, ep, rep) = through_law(model, trial, &played, &e, next, e_pred, cost, previous);
            // The sidecar's `law` as the plain step's: none for the paper's law.
            let plain = model.law.is_plain(model.q.as_ref());
            (next, e_pred, law) = (n, ep, (!plain).then_some(rep));
            let (u, r) = rms_channels(res);
            (Some(u), r)
        }
        None => (None, None),
    };
    let mut it = next.into_iter();
    let u = it.next().unwrap_or_default();
    let r = it.next().unwrap_or_else(|| trial.r_d.clone());
    let figures = |ep: &[Vec<f64>], u_next: &[f64]| -> ErrorFigures {
        match model.method {
            Method::Milc => ErrorFigures::from_errors_mm(&ep[0], &ep[1]),
            Method::Dilc => {
                let du: Vec<f64> = u_next.iter().zip(&trial.u).map(|(a, b)| a - b).collect();
                let pc = match &model.motor {
                    Some(pm_s) => {
                        let dy = pm_s.forced_response(&[&du]).remove(0);
                        e_c.iter().zip(&dy).map(|(e, d)| e - d).collect()
                    }
                    None => e_c.clone(),
                };
                ErrorFigures::from_errors_mm(&pc, &ep[0])
            }
        }
    };
    let predicted = figures(&e_pred, &u);
    let predicted_basis_only = figures(&up.e_pred, &up.learned[0]);
    let theta = basis.named(&up.theta);
    let (bu, br) = rms_channels(&up.learned);
    let physical = Some(physical_check(
        &theta,
        trial,
        &basis.section,
        origin,
        plant,
    )?);
    let report = crate::law::step::StepReport::new(model, kind, trial, predicted, cost, law);
    Ok((
        crate::law::step::Step {
            ff: Feedforward {
                ts: trial.ts,
                r_d: trial.r_d.clone(),
                r,
                u,
            },
            report,
        },
        BasisReport {
            theta,
            sign_scale_mm_s: basis.section.sign_scale(),
            lead_period_mm: basis.section.lead_period_mm,
            delay_samples: basis.delay,
            rms_basis_u_mm_s: bu,
            rms_basis_r_um: br,
            rms_residual_u_mm_s: residual_rms.0,
            rms_residual_r_um: residual_rms.1,
            predicted_basis_only,
            physical,
            excitation: Some(up.excitation),
            trained: super::Trained::of(&trial.r_d, trial.ts),
            limited: None,
        },
    ))
}
