//! One norm-optimal update, eq. (5) minimised exactly, behind one interface
//! for both solvers.
//!
//! With `Delta = f_{j+1} - f_j` and the iteration-domain error dynamics of
//! eq. (9), `e_{j+1} = e_j - H Delta`, eq. (5) reads
//! `J = ||e_j - H Delta||^2_Wq + ||Delta||^2_Wr + ||f_j + Delta||^2_Ws`,
//! whose minimiser is eqs. (7)-(8): `f_{j+1} = L_u f_j + L_e e_j`. Both
//! solvers return that minimiser, the predicted next error `e_{j+1}` and the
//! cost `J`. What depends only on the model, the weights and `N` (the
//! Riccati gains, or the lifted factorisation) is computed in `new` and
//! reused by every `solve`.

use crate::error::{Error, Result};
use crate::law::SolverKind;
use crate::lti::StateSpace;

use crate::law::lifted::LiftedSolver;
use crate::law::model::Weights;
use crate::law::riccati::RiccatiSolver;

/// The result of one update.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// `f_{j+1}`, one vector per input channel.
    pub f_next: Vec<Vec<f64>>,
    /// `Delta = f_{j+1} - f_j`.
    pub delta: Vec<Vec<f64>>,
    /// The model's prediction of the next trial's error, `e_j - H Delta`.
    pub e_pred: Vec<Vec<f64>>,
    /// The minimised cost `J` of eq. (5).
    pub cost: f64,
}

/// A prepared solver for one model, weights and trial length.
#[derive(Debug, Clone)]
pub enum Solver {
    Riccati(RiccatiSolver),
    Lifted(LiftedSolver),
}

impl Solver {
    /// Prepare the solver (gains or factorisation) for `n` samples.
    pub fn new(kind: SolverKind, h: &StateSpace, w: &Weights, n: usize) -> Result<Self> {
        check_weights(h, w)?;
        Ok(match kind {
            SolverKind::Riccati => Solver::Riccati(RiccatiSolver::new(h, w, n)?),
            SolverKind::Lifted => Solver::Lifted(LiftedSolver::new(h, w, n)?),
        })
    }

    /// The update for this trial's feedforward `f` and error `e`.
    pub fn solve(&self, f: &[&[f64]], e: &[&[f64]]) -> Result<Solution> {
        let sol = match self {
            Solver::Riccati(s) => s.solve(f, e)?,
            Solver::Lifted(s) => s.solve(f, e)?,
        };
        if sol.f_next.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Error::Numeric(
                "the update produced non-finite values".into(),
            ));
        }
        Ok(sol)
    }

    /// The number of samples this solver was prepared for.
    pub fn horizon(&self) -> usize {
        match self {
            Solver::Riccati(s) => s.horizon(),
            Solver::Lifted(s) => s.horizon(),
        }
    }
}

fn check_weights(h: &StateSpace, w: &Weights) -> Result<()> {
    if w.q.len() != h.n_outputs() || w.r.len() != h.n_inputs() || w.s.len() != h.n_inputs() {
        return Err(Error::Model(format!(
            "weights do not match the model: {} outputs, {} inputs",
            h.n_outputs(),
            h.n_inputs()
        )));
    }
    Ok(())
}

/// Check the signal shapes for a solver of `m` inputs, `p` outputs, `n` samples.
pub(crate) fn check_signals(
    f: &[&[f64]],
    e: &[&[f64]],
    m: usize,
    p: usize,
    n: usize,
) -> Result<()> {
    if f.len() != m || e.len() != p {
        return Err(Error::Usage(format!(
            "the model has {m} inputs and {p} outputs, the data {} and {}",
            f.len(),
            e.len()
        )));
    }
    if let Some(bad) = f.iter().chain(e).map(|s| s.len()).find(|&l| l != n) {
        return Err(Error::Usage(format!(
            "the solver was prepared for N = {n} samples, the data has {bad}"
        )));
    }
    Ok(())
}

/// The cost of eq. (5) for a candidate update.
pub fn cost(w: &Weights, e_next: &[Vec<f64>], delta: &[Vec<f64>], f_next: &[Vec<f64>]) -> f64 {
    cost_of(&w.q, &w.r, &w.s, e_next, delta, f_next)
}

/// Eq. (5), `J = sum_i q_i |e_i|^2 + r_i |Delta_i|^2 + s_i |f_i|^2`, with the
/// per-channel weights as slices: the one cost function of both solvers.
pub fn cost_of(
    q: &[f64],
    r: &[f64],
    s: &[f64],
    e_next: &[Vec<f64>],
    delta: &[Vec<f64>],
    f_next: &[Vec<f64>],
) -> f64 {
    let sq = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>();
    let weighted =
        |w: &[f64], sig: &[Vec<f64>]| -> f64 { sig.iter().zip(w).map(|(x, wi)| wi * sq(x)).sum() };
    weighted(q, e_next) + weighted(r, delta) + weighted(s, f_next)
}
