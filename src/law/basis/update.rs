//! The norm-optimal update in parameter space (module doc of `law::basis`,
//! eq. 5 with `f = f_0 + Psi theta`), and a learning step with it.

use nalgebra::{DMatrix, DVector};

use super::{physical_check, Basis, BasisReport, Method};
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
    let mut b = DVector::<f64>::zeros(p);
    for i in 0..p {
        for k in 0..=i {
            let mut v = 0.0;
            for (o, q) in w.q.iter().enumerate() {
                v += q * dot(&g[i][o], &g[k][o]);
            }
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
    Ok(ParamUpdate {
        theta,
        learned,
        e_pred,
        cost,
    })
}

/// RMS in the report's units: mm/s for `u`, um for `r`.
pub(crate) fn rms_channels(learned: &[Vec<f64>]) -> (f64, Option<f64>) {
    (
        learned.first().map_or(0.0, |u| rms(u)),
        learned.get(1).map(|r| rms(r) * crate::metrics::UM_PER_MM),
    )
}

/// A learning step in the basis: the parameter update, and with
/// `residual = true` the time-domain update (`solver`, eq. 5 on the
/// remaining signal) on top; the step's report as the plain step's, and the
/// basis's own. The law's `Q` and gain act on the time-domain update only
/// (the basis functions are smooth functions of `r_d`; their parameters
/// have no high-frequency content to filter). In the update's coordinates.
pub fn learn_step(
    basis: &Basis,
    model: &LearningModel,
    kind: crate::law::SolverKind,
    solver: &crate::law::Solver,
    trial: &Trial,
    origin: f64,
    plant: Option<&crate::plant::TwoMassParams>,
) -> Result<(crate::law::step::Step, BasisReport)> {
    let e_c = trial.e_c();
    let e_z = trial.e_z();
    let (played, e): (Vec<&[f64]>, Vec<&[f64]>) = match model.method {
        Method::Milc => (vec![&trial.u, &trial.r], vec![&e_c, &e_z]),
        Method::Dilc => (vec![&trial.u], vec![&e_z]),
    };
    let up = update(basis, model, &trial.r_d, origin, &played, &e)?;
    // f_0 + Psi theta, per channel.
    let mut next: Vec<Vec<f64>> = up.learned.clone();
    if let Some(r) = next.get_mut(1) {
        r.iter_mut().zip(&trial.r_d).for_each(|(a, b)| *a += b);
    }
    let mut e_pred = up.e_pred.clone();
    let mut cost = up.cost;
    let mut residual_rms = (None, None);
    if basis.section.residual {
        // rho_j: what the played feedforward holds beyond f_0 + Psi theta.
        let rho: Vec<Vec<f64>> = played
            .iter()
            .zip(&next)
            .map(|(p, n)| p.iter().zip(n).map(|(a, b)| a - b).collect())
            .collect();
        let rref: Vec<&[f64]> = rho.iter().map(|v| v.as_slice()).collect();
        let sol = solver.solve(&rref, &e)?;
        let (u, r) = rms_channels(&sol.f_next);
        residual_rms = (Some(u), r);
        for (n, f) in next.iter_mut().zip(&sol.f_next) {
            n.iter_mut().zip(f).for_each(|(a, b)| *a += b);
        }
        e_pred = sol.e_pred;
        cost = sol.cost;
    }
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
    let report = crate::law::step::StepReport::new(model, kind, trial, predicted, cost, None);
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
            limited: None,
        },
    ))
}
