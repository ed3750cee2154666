//! `[limits] on_limit = "constrain"`: the update is the minimiser of the
//! norm-optimal cost subject to the limits, solved by the O(N)
//! interior-point method of [`crate::limits::constrain`] on the learning model's
//! state space, extended by what the limits need.
//!
//! # The limits, on the signals the drive sees
//!
//! Each limit is a linear function of the change `Delta` through the model
//! plus what this trial measured (`z_{j+1} = z_j + H_z Delta`, the same
//! iteration-domain prediction as the errors' eq. 9):
//!
//! - `max_u_mm_s`: `|u|`, on `u` itself;
//! - `max_r_dev_mm` (MILC): `|r - r_d|`, on `r` itself (DILC keeps `r = r_d`);
//! - `max_du_mm_s2`: `|u_k - u_{k-1}| / Ts`, on `u` itself, from rest
//!   (`u_{-1} = 0`), through one extra state holding the last `Delta_u`;
//! - `max_tau_cmd`: `|tau|`, the velocity controller's force command: the
//!   trial's recorded `tau` plus the model's `H_tau Delta` with
//!   `H_tau = C_v / (1 + C_v P_x) * S * [1, C_p]` (the velocity command
//!   `S (u + C_p r)` through the velocity loop's controller sensitivity),
//!   its states appended to the learning model's.
//!
//! `max_r_vel_mm_s` and `max_r_acc_mm_s2` stay with `refuse` and `clip`
//! (judged on `r` through the position loop's lag, [`crate::limits::projection`]).
//!
//! # With the production law
//!
//! The law (`law`: Q filter, gain) turns the norm-optimal `Delta*`
//! into the step it plays, `Delta_L`. The constrained step is the feasible
//! `Delta` nearest to `Delta_L` in eq. (5)'s own metric,
//! `X = H' W_q H + W_r + W_s`: `min |Delta - Delta_L|^2_X` under the limits.
//! Since `J(Delta) = |Delta - Delta*|^2_X + J*`, with the paper's plain law
//! (`Delta_L = Delta*`) this is exactly the constrained minimiser of eq.
//! (5) (and it is solved in that form, so its cost is eq. 5's); with a Q
//! filter or a gain it leaves the law's step untouched where no limit binds
//! (Q's robustness and the gain's noise averaging stay), and where one
//! binds it trades in the metric the update itself is optimal in. The
//! other order (the constrained optimum, then Q and the gain) would filter
//! the constrained step and break the limit it was made to meet. Either
//! way, when `Delta_L` already meets the limits it is the answer, exactly,
//! and the method is not run.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::io::{Feedforward, Trial};
use crate::law::model::LearningModel;
use crate::law::Method;
use crate::limits::constrain::{self, IpmError, Kkt, QpData, StageQp};
use crate::limits::drive::{self, Drive};
use crate::limits::Limits;
use crate::lti::StateSpace;
use crate::plant::Blocks;

/// The drive's force command from the feedforward channels (`u` or
/// `[u, r]`), loop closed: see the module doc.
pub fn tau_model(method: Method, blocks: &Blocks) -> Result<StateSpace> {
    let t = Some(blocks.ts);
    let cs = blocks.cv.feedback(&blocks.px, -1.0)?;
    let vcmd = blocks.sensitivity()?;
    let entry = match method {
        Method::Milc => StateSpace::scalar(1.0, t).hstack(&blocks.cp)?,
        Method::Dilc => StateSpace::scalar(1.0, t),
    };
    entry.series(&vcmd)?.series(&cs)
}

/// What a limit output is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    U,
    RDev,
    Du,
    Tau,
    Drive(Drive),
}

/// One limit output of the QP.
#[derive(Debug, Clone)]
pub struct Row {
    pub key: &'static str,
    pub limit: f64,
    kind: Kind,
    /// The model's signal unit per unit of the limit (um -> mm: 1e-3).
    unit: f64,
    /// Its appended model (`max_tau_cmd`, the drive limits), by index.
    model: Option<usize>,
}

/// The QP's fixed part for a model and the limits, and its limit rows.
pub struct Built {
    pub qp: StageQp,
    pub rows: Vec<Row>,
}

/// The stage-wise QP of the model and the limits (module doc); `tau` the
/// force-command model ([`tau_model`]) when `max_tau_cmd` is set.
pub fn build(model: &LearningModel, tau: Option<&StateSpace>, lim: &Limits) -> Result<Built> {
    let h = &model.h;
    let (nh, m, p) = (h.n_states(), h.n_inputs(), h.n_outputs());
    let ts = model.ts();
    let mut rows = Vec::new();
    if let Some(v) = lim.max_u_mm_s {
        rows.push(Row {
            key: "limits.max_u_mm_s",
            limit: v,
            kind: Kind::U,
            unit: 1.0,
            model: None,
        });
    }
    if let (Some(v), Method::Milc) = (lim.max_r_dev_mm, model.method) {
        rows.push(Row {
            key: "limits.max_r_dev_mm",
            limit: v,
            kind: Kind::RDev,
            unit: 1.0,
            model: None,
        });
    }
    if let Some(v) = lim.max_du_mm_s2 {
        rows.push(Row {
            key: "limits.max_du_mm_s2",
            limit: v,
            kind: Kind::Du,
            unit: 1.0,
            model: None,
        });
    }
    // The limits on other outputs than the update itself: their models
    // appended to the learning model's states.
    let mut models: Vec<StateSpace> = Vec::new();
    if let Some(v) = lim.max_tau_cmd {
        let t = tau.ok_or_else(|| {
            Error::Usage(
                "limits.max_tau_cmd needs the drive's loop (learn with --config, not a model file)"
                    .into(),
            )
        })?;
        rows.push(Row {
            key: "limits.max_tau_cmd",
            limit: v,
            kind: Kind::Tau,
            unit: 1.0,
            model: Some(models.len()),
        });
        models.push(t.clone());
    }
    for dr in Drive::ALL {
        if let Some(v) = lim.drive(dr) {
            rows.push(Row {
                key: dr.key(),
                limit: v,
                kind: Kind::Drive(dr),
                unit: dr.unit(),
                model: Some(models.len()),
            });
            models.push(drive::model_of(dr, model, lim.position_loop_gain_per_s)?);
        }
    }
    let nt: usize = models.iter().map(|t| t.n_states()).sum();
    let nd = usize::from(lim.max_du_mm_s2.is_some());
    let n = nh + nt + nd;
    let nc = rows.len();
    let np = p + nc;
    let mut a = vec![0.0; n * n];
    let mut b = vec![0.0; n * m];
    let mut c = vec![0.0; np * n];
    let mut d = vec![0.0; np * m];
    for r in 0..nh {
        for j in 0..nh {
            a[r * n + j] = h.a[(r, j)];
        }
        for j in 0..m {
            b[r * m + j] = h.b[(r, j)];
        }
    }
    for o in 0..p {
        for j in 0..nh {
            c[o * n + j] = h.c[(o, j)];
        }
        for j in 0..m {
            d[o * m + j] = h.d[(o, j)];
        }
    }
    // Each appended model's first state, block diagonal after H's.
    let mut first = Vec::with_capacity(models.len());
    let mut at = nh;
    for t in &models {
        first.push(at);
        for r in 0..t.n_states() {
            for j in 0..t.n_states() {
                a[(at + r) * n + at + j] = t.a[(r, j)];
            }
            for j in 0..m {
                b[(at + r) * m + j] = t.b[(r, j)];
            }
        }
        at += t.n_states();
    }
    if nd == 1 {
        // xi_{k+1} = Delta_u,k
        b[(nh + nt) * m] = 1.0;
    }
    for (i, row) in rows.iter().enumerate() {
        let o = p + i;
        let s = 1.0 / (row.limit * row.unit);
        match row.kind {
            Kind::U => d[o * m] = s,
            Kind::RDev => d[o * m + 1] = s,
            Kind::Du => {
                d[o * m] = s / ts;
                c[o * n + nh + nt] = -s / ts;
            }
            Kind::Tau | Kind::Drive(_) => {
                let idx = row.model.expect("an appended model");
                let t = &models[idx];
                for j in 0..t.n_states() {
                    c[o * n + first[idx] + j] = s * t.c[(0, j)];
                }
                for j in 0..m {
                    d[o * m + j] = s * t.d[(0, j)];
                }
            }
        }
    }
    let w = &model.weights;
    Ok(Built {
        qp: StageQp::new(
            n,
            m,
            p,
            nc,
            a,
            b,
            c,
            d,
            w.q.clone(),
            w.r.iter().zip(&w.s).map(|(r, s)| r + s).collect(),
        ),
        rows,
    })
}

/// One window where a limit binds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Window {
    /// First and last sample (0-based) and their times, s.
    pub first: usize,
    pub last: usize,
    pub t_first_s: f64,
    pub t_last_s: f64,
    /// `upper` (`+limit`) or `lower` (`-limit`).
    pub side: String,
    /// The multiplier per sample of the window: `dJ/d(limit)` of that
    /// sample's constraint, signed as the side (the Lagrangian is
    /// `J + sum lambda_k (z_k - limit)` upper, `J + sum |lambda_k| (-z_k - limit)` lower).
    pub multipliers: Vec<f64>,
    /// `sum |lambda_k|`: how much eq. (5)'s cost falls per unit the limit
    /// is raised over this window (cost units per limit unit).
    pub sensitivity: f64,
}

/// One limit's findings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Binding {
    pub key: String,
    pub limit: f64,
    /// The largest `|z|` of the written feedforward (model prediction), in the limit's unit.
    pub peak: f64,
    /// `dJ/d(limit)` over all windows, cost units per limit unit (>= 0:
    /// the cost falls by this much per unit the limit is raised), and the
    /// same in um^2 of table error (over `wq` of `e_z`).
    pub sensitivity: f64,
    pub sensitivity_um2: f64,
    pub windows: Vec<Window>,
}

/// What `constrain` did (in the sidecar's `limits.constrained`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConstrainReport {
    /// True when the law's step already met every limit (no iteration run).
    pub unconstrained_feasible: bool,
    /// The method's iterations: active-set rounds (`method =
    /// "active_set"`) or interior-point Newton steps (`"interior_point"`).
    pub iterations: usize,
    /// `active_set` (the first tried: one Riccati factor, the binding set
    /// corrected in rounds) or `interior_point` (when that did not
    /// settle); empty when no limit bound.
    #[serde(default)]
    pub method: String,
    /// The active-set method's conjugate-gradient steps (each one O(N) solve).
    #[serde(default)]
    pub cg_steps: usize,
    /// True when the binding set started from the played feedforward's
    /// sidecar (the previous trial's windows and multipliers).
    #[serde(default)]
    pub warm_started: bool,
    /// KKT residuals of the written feedforward with the windows' multipliers.
    pub kkt: Kkt,
    /// The problem solved: `eq5` (the plain law) or `law_metric`
    /// (`|Delta - Delta_L|_X`, the production law's step; module doc).
    pub objective: String,
    /// Eq. (5)'s cost of the written feedforward.
    pub cost: f64,
    pub limits: Vec<Binding>,
}

impl ConstrainReport {
    /// Lines for people: what bound where, and the certificate.
    pub fn describe(&self) -> String {
        if self.unconstrained_feasible {
            return "constrain: the update meets every limit as it is (no limit binds)".into();
        }
        let how = match self.method.as_str() {
            "active_set" => format!(
                "{} active-set round(s), {} CG steps{}",
                self.iterations,
                self.cg_steps,
                if self.warm_started {
                    ", started from the played feedforward's binding set"
                } else {
                    ""
                }
            ),
            _ => format!("{} interior-point iterations", self.iterations),
        };
        let mut s = format!(
            "constrain: the best feedforward within the limits ({how}; KKT residuals: stationarity {:.1e}, primal {:.1e}, complementarity {:.1e})",
            self.kkt.stationarity, self.kkt.primal_feasibility, self.kkt.complementarity
        );
        for b in &self.limits {
            let samples: usize = b.windows.iter().map(|w| w.last + 1 - w.first).sum();
            s.push_str(&format!(
                "\n  {} = {}: binds at {} sample(s) in {} window(s){}; raising it by 1 lowers the cost by {:.4e} ({:.4e} um^2 of e_z)",
                b.key,
                b.limit,
                samples,
                b.windows.len(),
                b.windows
                    .first()
                    .map(|w| format!(", first t = {:.6} .. {:.6} s", w.t_first_s, w.t_last_s))
                    .unwrap_or_default(),
                b.sensitivity,
                b.sensitivity_um2
            ));
        }
        s
    }
}

/// The update's channels (`u`, and `r` for MILC) as slices.
fn channels<'a>(method: Method, u: &'a [f64], r: &'a [f64]) -> Vec<&'a [f64]> {
    match method {
        Method::Milc => vec![u, r],
        Method::Dilc => vec![u],
    }
}

/// The data of the QP for this trial (`trial` in the coordinates the
/// update was computed in) with eq. (5)'s targets `e` (the plain law).
fn data<'a>(
    model: &LearningModel,
    built: &Built,
    trial: &Trial,
    e: &'a [Vec<f64>],
) -> Result<QpData<'a>> {
    let n_s = trial.len();
    let f = channels(model.method, &trial.u, &trial.r);
    let w = &model.weights;
    let mut offset = Vec::new();
    for row in &built.rows {
        let s = 1.0 / (row.limit * row.unit);
        let v: Vec<f64> = match row.kind {
            Kind::U => trial.u.iter().map(|x| x * s).collect(),
            Kind::RDev => trial
                .r
                .iter()
                .zip(&trial.r_d)
                .map(|(r, d)| (r - d) * s)
                .collect(),
            Kind::Du => (0..n_s)
                .map(|k| {
                    let prev = if k == 0 { 0.0 } else { trial.u[k - 1] };
                    (trial.u[k] - prev) * s / trial.ts
                })
                .collect(),
            Kind::Tau => {
                let tau = trial.tau.as_ref().ok_or_else(|| {
                    Error::Usage(
                        "limits.max_tau_cmd: the trial has no tau column (the force command the limit is judged on)"
                            .into(),
                    )
                })?;
                tau.iter().map(|x| x * s).collect()
            }
            Kind::Drive(dr) => drive::measured(dr, trial)?.iter().map(|x| x * s).collect(),
        };
        offset.push(v);
    }
    // phi + 1/2 |f|^2_S = J / 2 (eq. 5).
    let lin = f
        .iter()
        .zip(&w.s)
        .map(|(fi, s)| fi.iter().map(|v| s * v).collect())
        .collect();
    let constant = f
        .iter()
        .zip(&w.s)
        .map(|(fi, s)| 0.5 * s * fi.iter().map(|v| v * v).sum::<f64>())
        .sum();
    Ok(QpData {
        target: e.iter().map(|v| v.as_slice()).collect(),
        lin,
        offset,
        constant,
    })
}

/// Apply `constrain` to the law's step `next` (in place) for `trial`
/// (both in the update's coordinates): the feedforward within the limits
/// (module doc) and its report. Infeasible limits: a configuration error
/// naming the limit and its window.
///
/// `warm`: the played feedforward's own report (its sidecar), whose
/// windows and multipliers start the binding set ([`warm_start`]).
#[allow(clippy::too_many_arguments)]
pub fn apply(
    model: &LearningModel,
    tau: Option<&StateSpace>,
    lim: &Limits,
    trial: &Trial,
    next: &mut Feedforward,
    config: &std::path::Path,
    warm: Option<&ConstrainReport>,
) -> Result<ConstrainReport> {
    let built = build(model, tau, lim)?;
    let warm = warm.and_then(|w| warm_start(&built, w, trial.len()));
    let plain = model.law.is_plain(model.q.as_ref());
    let e: Vec<Vec<f64>> = match model.method {
        Method::Milc => vec![trial.e_c(), trial.e_z()],
        Method::Dilc => vec![trial.e_z()],
    };
    let f = channels(model.method, &trial.u, &trial.r);
    let delta_l: Vec<Vec<f64>> = channels(model.method, &next.u, &next.r)
        .iter()
        .zip(&f)
        .map(|(a, b)| a.iter().zip(b.iter()).map(|(x, y)| x - y).collect())
        .collect();
    let law_targets: Vec<Vec<f64>>;
    let mut qd = data(model, &built, trial, &e)?;
    // The law's target: the outputs of Delta_L, and -(R+S) Delta_L.
    if !plain {
        let dl: Vec<&[f64]> = delta_l.iter().map(|v| v.as_slice()).collect();
        law_targets = model.h.forced_response(&dl);
        qd.target = law_targets.iter().map(|v| v.as_slice()).collect();
        qd.lin = delta_l
            .iter()
            .zip(&built.qp.rs)
            .map(|(d, rs)| d.iter().map(|v| -rs * v).collect())
            .collect();
        // phi = 1/2 |Delta - Delta_L|^2_X.
        qd.constant = delta_l
            .iter()
            .zip(&built.qp.rs)
            .map(|(d, rs)| 0.5 * rs * d.iter().map(|v| v * v).sum::<f64>())
            .sum();
    }
    let objective = if plain { "eq5" } else { "law_metric" }.to_string();
    // The law's step as it is, if it meets the limits: it is the answer.
    let y_l = constrain::outputs(&built.qp, &delta_l);
    let p = built.qp.p;
    let feasible = (0..built.rows.len()).all(|i| {
        y_l[p + i]
            .iter()
            .zip(&qd.offset[i])
            .all(|(a, b)| (a + b).abs() <= 1.0 + 1e-12)
    });
    let (delta, nu, iterations, stats) = if feasible {
        let nu = vec![vec![0.0; trial.len()]; built.rows.len()];
        (delta_l, nu, 0, None)
    } else {
        match constrain::solve(&built.qp, &qd, warm.as_ref()) {
            Ok(sol) => (sol.delta, sol.nu, sol.iterations, Some(sol.active_set)),
            Err(IpmError::Other(e)) => return Err(e),
            // Exit 1 (a runtime failure, not the user's input): which
            // limit, where, and what to do.
            Err(IpmError::Stuck(st)) => {
                let row = &built.rows[st.output];
                return Err(Error::Numeric(format!(
                    "the constrained update could not be computed: {} = {} binds on {} of {} samples and weighs most at t = {:.6} s (index {}), where the solver stopped: {}; nothing was written. Relax {} (or the limits it competes with), or set on_limit = \"clip\" for this trial",
                    row.key,
                    row.limit,
                    st.binding,
                    trial.len(),
                    st.sample as f64 * trial.ts,
                    st.sample,
                    st.what,
                    row.key
                )));
            }
            Err(IpmError::Infeasible(inf)) => {
                let row = &built.rows[inf.output];
                return Err(Error::config(
                    config,
                    row.key,
                    format!(
                        "no feedforward meets the limits together: {} = {} cannot be met between t = {:.6} s and {:.6} s (samples {}..={}, worst at index {}, the interior-point iteration's residual {:.3e} of the limit) with the other limits; nothing was written. Relax this limit or the ones it competes with",
                        row.key,
                        row.limit,
                        inf.first as f64 * trial.ts,
                        inf.last as f64 * trial.ts,
                        inf.first,
                        inf.last,
                        inf.worst,
                        inf.residual
                    ),
                ));
            }
        }
    };
    // The written feedforward.
    let mut nu = nu;
    let y = constrain::outputs(&built.qp, &delta);
    let mut limits = Vec::new();
    for (i, row) in built.rows.iter().enumerate() {
        let z: Vec<f64> = y[p + i]
            .iter()
            .zip(&qd.offset[i])
            .map(|(a, b)| a + b)
            .collect();
        let (windows, kept) = windows_of(&z, &nu[i], row.limit, trial.ts);
        nu[i] = kept;
        let sensitivity: f64 = windows.iter().map(|w| w.sensitivity).sum();
        let wq_z = model.weights.q.last().copied().unwrap_or(1.0);
        limits.push(Binding {
            key: row.key.to_string(),
            limit: row.limit,
            peak: z.iter().fold(0.0f64, |m, v| m.max(v.abs())) * row.limit,
            sensitivity,
            sensitivity_um2: sensitivity / wq_z * crate::metrics::UM_PER_MM.powi(2),
            windows,
        });
    }
    let kkt = constrain::check(&built.qp, &qd, &delta, &nu);
    let e_pred: Vec<Vec<f64>> = e
        .iter()
        .zip(&y[..p])
        .map(|(a, b)| a.iter().zip(b).map(|(x, y)| x - y).collect())
        .collect();
    let f_next: Vec<Vec<f64>> = f
        .iter()
        .zip(&delta)
        .map(|(a, b)| a.iter().zip(b).map(|(x, y)| x + y).collect())
        .collect();
    let cost = crate::law::update::cost(&model.weights, &e_pred, &delta, &f_next);
    next.u = next
        .u
        .iter()
        .zip(&delta[0])
        .zip(&trial.u)
        .map(|((_, d), f)| f + d)
        .collect();
    if model.method == Method::Milc {
        next.r = trial.r.iter().zip(&delta[1]).map(|(f, d)| f + d).collect();
    }
    let method = match stats {
        None => "",
        Some(Some(_)) => "active_set",
        Some(None) => "interior_point",
    };
    Ok(ConstrainReport {
        unconstrained_feasible: feasible,
        iterations,
        method: method.to_string(),
        cg_steps: stats.flatten().map_or(0, |a| a.cg_steps),
        warm_started: warm.is_some() && !feasible,
        kkt,
        objective,
        cost,
        limits,
    })
}

/// The windows where the limit acts: its multiplier above 1e-9 of its
/// largest (the iteration's `mu / s` of the samples away from the limit,
/// vanishing, are dropped and returned as zero, so that the KKT residuals
/// are those of what the sidecar records).
fn windows_of(z: &[f64], nu: &[f64], limit: f64, ts: f64) -> (Vec<Window>, Vec<f64>) {
    let mut kept = vec![0.0; z.len()];
    let mut out: Vec<Window> = Vec::new();
    let big = nu.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for k in 0..z.len() {
        // The multipliers' support: where the limit acts on the cost. A
        // sample at its limit keeps its multiplier however small (the exact
        // solve on the binding set has exact zeros elsewhere, and dropping
        // a binding sample's multiplier of 1e-9 of the largest cost 1e-8 of
        // stationarity at N = 1e5).
        let at_limit = z[k] * nu[k].signum() > 1.0 - 1e-9;
        if nu[k] == 0.0 || !(nu[k].abs() > 1e-9 * big || at_limit) {
            continue;
        }
        let side = if nu[k] > 0.0 { "upper" } else { "lower" };
        kept[k] = nu[k];
        // dJ/dlimit of this sample: J = 2 phi, z scaled by 1/limit.
        let lam = 2.0 * nu[k] / limit;
        match out.last_mut() {
            Some(w) if w.last + 1 == k && w.side == side => {
                w.last = k;
                w.t_last_s = k as f64 * ts;
                w.multipliers.push(lam);
                w.sensitivity += lam.abs();
            }
            _ => out.push(Window {
                first: k,
                last: k,
                t_first_s: k as f64 * ts,
                t_last_s: k as f64 * ts,
                side: side.to_string(),
                multipliers: vec![lam],
                sensitivity: lam.abs(),
            }),
        }
    }
    (out, kept)
}

/// The binding set of a previous report (the played feedforward's
/// sidecar) as a start for this solve: per limit of the same key, its
/// windows' sides and multipliers (`nu = lambda * limit / 2`, the inverse
/// of [`windows_of`]'s scaling); `None` when nothing matches or a window
/// lies beyond this trial.
fn warm_start(built: &Built, prev: &ConstrainReport, n_s: usize) -> Option<constrain::WarmStart> {
    let nc = built.rows.len();
    let mut w = constrain::WarmStart {
        side: vec![vec![0.0; n_s]; nc],
        nu: vec![vec![0.0; n_s]; nc],
    };
    let mut any = false;
    for (i, row) in built.rows.iter().enumerate() {
        let Some(b) = prev.limits.iter().find(|b| b.key == row.key) else {
            continue;
        };
        for win in &b.windows {
            if win.last >= n_s || win.multipliers.len() != win.last + 1 - win.first {
                return None;
            }
            let side = if win.side == "upper" { 1.0 } else { -1.0 };
            for (k, lam) in (win.first..=win.last).zip(&win.multipliers) {
                w.side[i][k] = side;
                w.nu[i][k] = lam * row.limit / 2.0;
                any = true;
            }
        }
    }
    any.then_some(w)
}
