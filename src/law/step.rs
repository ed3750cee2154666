//! One learning step on trial data: the errors of eqs. (25)-(26) from the
//! recorded trial, the update of eq. (29) (MILC) or eq. (4) (DILC), the next
//! feedforward and what the model predicts for the next trial.

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::io::{Feedforward, Trial};
use crate::law::model::{LearningModel, Weights};
use crate::law::update::{Solution, Solver};
use crate::law::{self, LawReport, Previous};
use crate::law::{Method, SolverKind};
use crate::metrics::ErrorFigures;

/// The sidecar `ff_NN.json` written beside each `ff_NN.csv` (and what
/// `learn --format json` prints).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepReport {
    /// `milc` and its version.
    pub tool: String,
    /// `milc` or `dilc`.
    pub method: Method,
    /// `riccati` or `lifted`.
    pub solver: SolverKind,
    /// The per-channel weights of eq. (5) that were used.
    pub weights: Weights,
    /// Digest of the learning model (method, matrices, weights, Ts).
    pub model_digest: String,
    /// Iteration index of the feedforward written (`NN+1`), when known.
    pub iteration: Option<u32>,
    /// The trial(s) learned from.
    pub trials: Vec<String>,
    /// Number of samples `N`.
    pub samples: usize,
    /// Sample period, s.
    pub ts: f64,
    /// This trial's measured errors.
    pub measured: ErrorFigures,
    /// The model's prediction of the next trial's errors (`e_j - H Delta`, eq. 9).
    pub predicted: ErrorFigures,
    /// The minimised cost `J` of eq. (5).
    pub cost: f64,
    /// What the law did: Q's form and the gain of this step (`law`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub law: Option<LawReport>,
}

impl StepReport {
    /// The report of a step on `trial` (iteration and trial names left for
    /// the caller), with the model's prediction of the next trial.
    pub fn new(
        model: &LearningModel,
        kind: SolverKind,
        trial: &Trial,
        predicted: ErrorFigures,
        cost: f64,
        law: Option<LawReport>,
    ) -> Self {
        StepReport {
            tool: format!("milc {}", env!("CARGO_PKG_VERSION")),
            method: model.method,
            solver: kind,
            weights: model.weights.clone(),
            model_digest: model.digest(),
            iteration: None,
            trials: vec![],
            samples: trial.len(),
            ts: trial.ts,
            measured: ErrorFigures::from_errors_mm(&trial.e_c(), &trial.e_z()),
            predicted,
            cost,
            law,
        }
    }
}

/// The outcome of a step: the next feedforward and its report.
#[derive(Debug, Clone)]
pub struct Step {
    pub ff: Feedforward,
    pub report: StepReport,
}

/// The update from one (possibly averaged) trial.
pub fn learn_step(
    model: &LearningModel,
    kind: SolverKind,
    solver: &Solver,
    trial: &Trial,
) -> Result<Step> {
    learn_step_after(model, kind, solver, trial, None)
}

/// [`learn_step`] knowing the run's previous trial of the same reference
/// (in the same coordinates as `trial`), for the law's adaptive gain
/// (`law`).
pub fn learn_step_after(
    model: &LearningModel,
    kind: SolverKind,
    solver: &Solver,
    trial: &Trial,
    previous: Option<&Trial>,
) -> Result<Step> {
    let e_c = trial.e_c();
    let e_z = trial.e_z();
    let law;
    let (ff, pred_c, pred_z, cost) = match model.method {
        Method::Milc => {
            let (f, e): (&[&[f64]], &[&[f64]]) = (&[&trial.u, &trial.r], &[&e_c, &e_z]);
            // The inverse (one Riccati pass on P_z) beside the update's own,
            // below N = 4e5: beyond, their buffers together (~5 columns of
            // N on top of the update's) would lift `learn`'s peak memory
            // at N = 1e6 past 200 MB (issue 21).
            let (r_0, solved) = crate::parallel::both_below(
                trial.len(),
                400_000,
                || nominal_reference(model, &trial.r_d),
                || solver.solve(f, e),
            );
            let r_0 = r_0?;
            let base = [None, Some(r_0.as_deref().unwrap_or(&trial.r_d))];
            let prev = previous.map(|t| Previous {
                e: vec![t.e_c(), t.e_z()],
            });
            let (sol, rep) = through_law(model, &base, f, e, solved?, prev.as_ref());
            law = rep;
            let mut f = sol.f_next.into_iter();
            let u = f.next().unwrap_or_default();
            let r = f.next().unwrap_or_default();
            let mut e = sol.e_pred.into_iter();
            let pc = e.next().unwrap_or_default();
            let pz = e.next().unwrap_or_default();
            (
                Feedforward {
                    ts: trial.ts,
                    r_d: trial.r_d.clone(),
                    r,
                    u,
                },
                pc,
                pz,
                sol.cost,
            )
        }
        Method::Dilc => {
            // DILC keeps r = r_d (App. B) and learns u from e_z alone.
            let (f, e): (&[&[f64]], &[&[f64]]) = (&[&trial.u], &[&e_z]);
            let prev = previous.map(|t| Previous { e: vec![t.e_z()] });
            let (sol, rep) = through_law(model, &[None], f, e, solver.solve(f, e)?, prev.as_ref());
            law = rep;
            let du = &sol.delta[0];
            let pc = match &model.motor {
                Some(pm_s) => {
                    let dy = pm_s.forced_response(&[du]).remove(0);
                    e_c.iter().zip(&dy).map(|(e, d)| e - d).collect()
                }
                None => e_c.clone(),
            };
            let u = sol.f_next.into_iter().next().unwrap_or_default();
            let pz = sol.e_pred.into_iter().next().unwrap_or_default();
            (
                Feedforward {
                    ts: trial.ts,
                    r_d: trial.r_d.clone(),
                    r: trial.r_d.clone(),
                    u,
                },
                pc,
                pz,
                sol.cost,
            )
        }
    };
    let predicted = ErrorFigures::from_errors_mm(&pred_c, &pred_z);
    let report = StepReport::new(model, kind, trial, predicted, cost, law);
    Ok(Step { ff, report })
}

/// MILC's nominal reference for the standard form, `r_0 = P_z^{-1} r_d`
/// as `milc init` writes it (`law::inverse`), so that the stop band keeps
/// the model's inverse instead of falling back to `r_d`; only when the law
/// filters the whole signal (`None`: not needed, or no `P_z`).
fn nominal_reference(model: &LearningModel, r_d: &[f64]) -> Result<Option<Vec<f64>>> {
    if model.q.is_none() || model.law.form != crate::law::QForm::Standard {
        return Ok(None);
    }
    let Some(pz) = &model.pz else {
        return Ok(None);
    };
    let p0 = crate::law::inverse::origin(r_d);
    let dev: Vec<f64> = r_d.iter().map(|v| v - p0).collect();
    let mut r = crate::law::inverse::inverse_reference(pz, &dev)?;
    r.iter_mut().for_each(|v| *v += p0);
    Ok(Some(r))
}

/// The update as written: through the law (`law`: Q in its form,
/// the gain), with the prediction and cost of the written feedforward; the
/// solver's own update when the law is the paper's plain one.
fn through_law(
    model: &LearningModel,
    base: &[Option<&[f64]>],
    f: &[&[f64]],
    e: &[&[f64]],
    sol: Solution,
    previous: Option<&Previous>,
) -> (Solution, Option<LawReport>) {
    if model.law.is_plain(model.q.as_ref()) {
        return (sol, None);
    }
    let (sol, rep) = law::apply(
        &model.law,
        model.q.as_ref(),
        &model.h,
        &model.weights,
        base,
        f,
        e,
        sol,
        previous,
    );
    (sol, Some(rep))
}
