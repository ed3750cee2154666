//! Feedforward in a basis of the reference (issue 25): `f = f_0 + Psi theta`,
//! the parameters `theta` learned by the norm-optimal update in parameter
//! space (van de Wijdeven & Bosgra, *Using basis functions in iterative
//! learning control*, 2010; Bolder & Oomen, IEEE TCST 2015), so that what
//! is learned on one reference carries to the next part program.
//!
//! **The basis, from the physics of eq. (10).** For the table to follow
//! `r_d` exactly, the spring must be deflected by `delta = y_m - y_t`,
//! `k_s delta + c_s delta' = m_T a + c_T v`, i.e. `delta ~ (c_T/k_s) v +
//! (m_T/k_s) a` (the next terms are `c_s/k_s = 1e-4 s` smaller), and the
//! force is `F = (m_M + m_T) a + (c_M + c_T) v + m_M delta'' + c_M delta'`
//! plus friction. In milc's loop (eqs. 40-42) the motor follows
//! `r = r_d + delta` with no position error when the velocity command is
//! `u = D r + C_v^{-1} F`: `D` the backward difference the drive measures
//! the velocity with, `C_v^{-1}` the exact inverse of the PI (eq. 41;
//! adding `C_v^{-1} F` to the velocity command adds exactly `F` to the force
//! command, from rest). So the parameters are physical:
//!
//! | channel | name     | column of `Psi` (`[u; r]`)            | unit of theta  | ideal value            |
//! |---------|----------|---------------------------------------|----------------|------------------------|
//! | u       | `v`      | `[D r_d; 0]`                          | 1              | 1 (velocity FF gain)   |
//! | u       | `visc`   | `[C_v^-1 v_d; 0]`                     | cmd s/mm       | `c_M + c_T`            |
//! | u       | `a`      | `[C_v^-1 a_d; 0]`                     | cmd s^2/mm     | `m_M + m_T`            |
//! | u       | `j`      | `[C_v^-1 j_d; 0]`                     | cmd s^3/mm     | `(m_M c_T + c_M m_T)/k_s` |
//! | u       | `s`      | `[C_v^-1 s_d; 0]`                     | cmd s^4/mm     | `m_M m_T / k_s`        |
//! | u       | `sign_v` | `[C_v^-1 tanh(v_d / v_eps); 0]`       | cmd            | Coulomb friction       |
//! | r       | `v`      | `[D v_d; v_d]`                        | s              | `c_T / k_s`            |
//! | r       | `a`      | `[D a_d; a_d]`                        | s^2            | `m_T / k_s` (deflection) |
//! | r       | `j`, `s` | `[D j_d; j_d]`, `[D s_d; s_d]`        | s^3, s^4       | ~0                     |
//!
//! with `f_0 = [0; r_d]` (no learned feedforward). An `r` parameter moves
//! the motor by `theta psi`, so its column also carries the velocity
//! command `D psi` that motion needs (the velocity feedforward of the
//! shifted position command, as a controller's own velocity feedforward
//! does). DILC learns `u` only (App. B): `r` is refused there.
//!
//! **Discrete scheme.** Derivatives of the sampled `r_d` by central
//! differences (`v_k = (x_{k+1} - x_{k-1})/2Ts`, `a_k = (x_{k+1} - 2x_k +
//! x_{k-1})/Ts^2`, `j`, `s` the 5-point central 3rd and 4th differences),
//! the reference held at its ends (it starts and ends at rest). The motor
//! position (`r` channel) is wanted at the samples `k Ts`; the force acts
//! through the zero-order hold over `[k + d, k + d + 1) Ts` (`d` the plant's
//! `delay_samples`), whose mean the force columns take: the average of the
//! derivative at `k + d` and `k + d + 1` (the value at `k + d + 1/2` to
//! `O(Ts^2)`). Without that half sample the lag `Ts/2` would move
//! `m Ts/2 = 3e-8 cmd s^3/mm` into the jerk parameter, ten times the
//! physical one. The smooth sign `tanh(v / v_eps)` (`sign_scale_mm_s`,
//! default 0.5 mm/s) keeps the friction column differentiable through the
//! reversals. No time-offset parameter: it is not linear in `theta`; a
//! controller's offset (e.g. TF5200 P-AXIS-00165) stays at its default.
//!
//! **The update.** Eq. (5) with `f_{j+1} = f_0 + Psi theta` and the size
//! term on the learned part `Psi theta` (the reference `r_d` in `f_0` is no
//! correction): with `d = f_j - f_0` (what trial `j` played beyond `f_0`)
//! and `G = H Psi`, `e_{j+1} = e_j + H d - G theta` and
//! `J(theta) = ||e_j + H d - G theta||^2_Wq + ||Psi theta - d||^2_Wr + ||Psi theta||^2_Ws`,
//! minimised by `(G' Wq G + Psi' (Wr + Ws) Psi) theta = G' Wq (e_j + H d) + Psi' Wr d`.
//! `G`'s columns are `H` simulated on each column of `Psi` (`O(N n_theta)`,
//! no `N x N` matrix); the `n_theta x n_theta` system is solved after
//! scaling each column to unit norm (the raw columns differ by 1e15).
//! Iterated, `theta_{j+1} = theta_j + G^+ e_j`: its fixed point makes the
//! measured error orthogonal to `G`, so a wrong model (mass, stiffness)
//! slows convergence but does not bias the fixed point.
//!
//! **Noise and the instrumental variable.** `G` comes from the model and
//! `r_d`, not from measured signals, so the update's only noise is the
//! additive noise of `e_j` (variance, no bias). The independent physical
//! estimate ([`physical_estimate`]) regresses the measured force command
//! on the measured motion; there the closed loop puts the encoders' noise
//! into both the regressors (differentiated encoder positions) and the
//! force (the feedback's reaction), and plain least squares is biased
//! (errors in variables). The instrumental variable (Boeren & Oomen,
//! *Iterative feedforward control: a closed-loop identification problem
//! and a solution*, CDC 2013) takes as instruments the same functions of
//! `r_d`, which are correlated with the motion and not with the noise:
//! `theta_IV = (Z' Phi)^-1 Z' y`. Both are reported.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::error::{num, Error, Result};
use crate::io::{Feedforward, Trial};
use crate::law::model::LearningModel;
use crate::law::settings::Method;
use crate::lti::StateSpace;
use crate::metrics::{rms, ErrorFigures};

/// Default smooth-sign velocity scale, mm/s.
pub const DEFAULT_SIGN_SCALE_MM_S: f64 = 0.5;

/// A named function of `r_d`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Function {
    /// Velocity (in `u`: the backward-difference velocity feedforward gain).
    V,
    /// Viscous force `v` through `C_v^{-1}` (`u` only).
    Visc,
    A,
    J,
    S,
    /// Smooth sign of the velocity, Coulomb friction (`u` only).
    SignV,
    /// Position `r_d` from the start (`r` only): the lead error's slope.
    Pos,
    /// `sin`, `cos` of `2 pi r_d / lead_period_mm` in absolute position
    /// (`r` only): a ball screw's periodic lead error.
    LeadSin,
    LeadCos,
}

impl Function {
    pub fn name(self) -> &'static str {
        match self {
            Function::V => "v",
            Function::Visc => "visc",
            Function::A => "a",
            Function::J => "j",
            Function::S => "s",
            Function::SignV => "sign_v",
            Function::Pos => "pos",
            Function::LeadSin => "lead_sin",
            Function::LeadCos => "lead_cos",
        }
    }
    /// The derivative order of `r_d` it is made of (sign: of `v`).
    fn order(self) -> usize {
        match self {
            Function::V | Function::Visc | Function::SignV => 1,
            Function::A => 2,
            Function::J => 3,
            Function::S => 4,
            Function::Pos | Function::LeadSin | Function::LeadCos => 0,
        }
    }
}

/// The channel a parameter belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Channel {
    U,
    R,
}

/// `[learning.basis]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BasisSection {
    /// Functions of the velocity-command channel: `v`, `visc`, `a`, `j`, `s`, `sign_v`.
    #[serde(default)]
    pub u: Vec<Function>,
    /// Functions of the position-reference channel (MILC only): `v`, `a`, `j`, `s`.
    #[serde(default)]
    pub r: Vec<Function>,
    /// `v_eps` of the smooth sign `tanh(v / v_eps)`, mm/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sign_scale_mm_s: Option<f64>,
    /// Add a time-domain update on top of the parameters for what the
    /// basis cannot express ("basis plus residual").
    #[serde(default)]
    pub residual: bool,
    /// The period of `lead_sin`, `lead_cos`, mm: the screw's lead (the
    /// lead error repeats every revolution).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lead_period_mm: Option<f64>,
}

impl BasisSection {
    pub fn sign_scale(&self) -> f64 {
        self.sign_scale_mm_s.unwrap_or(DEFAULT_SIGN_SCALE_MM_S)
    }

    /// Names known and allowed on their channel, no repeats, something to learn.
    pub fn check(&self, path: &Path, method: Method) -> Result<()> {
        let key = |c: &str| format!("learning.basis.{c}");
        if self.u.is_empty() && self.r.is_empty() {
            return Err(Error::config(
                path,
                "learning.basis",
                "lists no function: give e.g. u = [\"v\", \"a\", \"j\", \"s\", \"sign_v\"] and r = [\"v\", \"a\"], or leave the section out",
            ));
        }
        if method == Method::Dilc && !self.r.is_empty() {
            return Err(Error::config(
                path,
                key("r"),
                "DILC learns u only and keeps r = r_d (App. B): leave learning.basis.r out, or learn with method = \"milc\"",
            ));
        }
        for (c, list) in [("u", &self.u), ("r", &self.r)] {
            for (i, f) in list.iter().enumerate() {
                if list[..i].contains(f) {
                    return Err(Error::config(
                        path,
                        key(c),
                        format!("lists {:?} twice", f.name()),
                    ));
                }
                if c == "u" && matches!(f, Function::Pos | Function::LeadSin | Function::LeadCos) {
                    return Err(Error::config(
                        path,
                        key(c),
                        format!("{:?} is a position correction (r channel only)", f.name()),
                    ));
                }
                let lead = matches!(f, Function::LeadSin | Function::LeadCos);
                if lead
                    && !self
                        .lead_period_mm
                        .is_some_and(|p| p.is_finite() && p > 0.0)
                {
                    return Err(Error::config(
                        path,
                        "learning.basis.lead_period_mm",
                        format!(
                            "{:?} needs the screw's lead in mm (> 0), e.g. lead_period_mm = 10.0",
                            f.name()
                        ),
                    ));
                }
                if c == "r" && matches!(f, Function::Visc | Function::SignV) {
                    return Err(Error::config(
                        path,
                        key(c),
                        format!(
                            "{:?} is a force (u channel only); r takes \"v\", \"a\", \"j\", \"s\"",
                            f.name()
                        ),
                    ));
                }
            }
        }
        let s = self.sign_scale();
        if !(s.is_finite() && s > 0.0 && s < 1e6) {
            return Err(Error::config(
                path,
                key("sign_scale_mm_s"),
                format!("must be a velocity > 0 in mm/s, found {}", num(s)),
            ));
        }
        Ok(())
    }
}

/// One parameter of the basis, with its value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Parameter {
    pub channel: Channel,
    pub name: Function,
    pub value: f64,
    pub unit: String,
    /// What it is physically.
    pub meaning: String,
}

/// Unit and meaning of a parameter.
pub fn describe(channel: Channel, f: Function) -> (&'static str, &'static str) {
    match (channel, f) {
        (Channel::U, Function::V) => ("1", "velocity feedforward gain (ideal 1)"),
        (Channel::U, Function::Visc) => ("cmd s/mm", "viscous friction c_M + c_T"),
        (Channel::U, Function::A) => (
            "cmd s^2/mm",
            "total mass m_M + m_T (acceleration feedforward)",
        ),
        (Channel::U, Function::J) => ("cmd s^3/mm", "jerk feedforward (damping of the deflection)"),
        (Channel::U, Function::S) => ("cmd s^4/mm", "snap feedforward m_M m_T / k_s"),
        (Channel::U, Function::SignV) => ("cmd", "Coulomb friction"),
        (Channel::R, Function::V) => ("s", "deflection per velocity c_T / k_s"),
        (Channel::R, Function::A) => ("s^2", "deflection per acceleration m_T / k_s"),
        (Channel::R, Function::J) => ("s^3", "deflection per jerk"),
        (Channel::R, Function::S) => ("s^4", "deflection per snap"),
        (Channel::R, Function::Pos) => ("1", "lead error slope (position correction per mm)"),
        (Channel::R, Function::LeadSin) => ("mm", "periodic lead error, sine part"),
        (Channel::R, Function::LeadCos) => ("mm", "periodic lead error, cosine part"),
        _ => ("-", "-"),
    }
}

/// The basis of an axis: the section, and what the columns need of the
/// loop (`C_v`, the force path's delay, `Ts`).
#[derive(Debug, Clone)]
pub struct Basis {
    pub section: BasisSection,
    pub method: Method,
    pub ts: f64,
    /// The velocity controller `C_v` (eq. 41), inverted for the force columns.
    pub cv: StateSpace,
    /// Whole samples between force command and force (`[plant] delay_samples`).
    pub delay: usize,
}

/// The columns of `Psi` for one reference: per parameter, one signal per
/// input channel of the model (`[u, r]` for MILC, `[u]` for DILC).
#[derive(Debug, Clone)]
pub struct Columns {
    pub params: Vec<(Channel, Function)>,
    pub cols: Vec<Vec<Vec<f64>>>,
}

/// Value of `x` at index `i`, held at the ends.
fn at(x: &[f64], i: isize) -> f64 {
    x[i.clamp(0, x.len() as isize - 1) as usize]
}

/// The central-difference derivative of `order` (0-4) at every sample.
pub fn derivative(x: &[f64], order: usize, ts: f64) -> Vec<f64> {
    (0..x.len() as isize)
        .map(|k| {
            let p = |d: isize| at(x, k + d);
            match order {
                0 => p(0),
                1 => (p(1) - p(-1)) / (2.0 * ts),
                2 => (p(1) - 2.0 * p(0) + p(-1)) / (ts * ts),
                3 => (p(2) - 2.0 * p(1) + 2.0 * p(-1) - p(-2)) / (2.0 * ts.powi(3)),
                _ => (p(2) - 4.0 * p(1) + 6.0 * p(0) - 4.0 * p(-1) + p(-2)) / ts.powi(4),
            }
        })
        .collect()
}

/// `x` at `k + d + 1/2`: the mean of the samples `k + d` and `k + d + 1`.
fn ahead_half(x: &[f64], d: usize) -> Vec<f64> {
    let d = d as isize;
    (0..x.len() as isize)
        .map(|k| 0.5 * (at(x, k + d) + at(x, k + d + 1)))
        .collect()
}

/// Backward difference `(x_k - x_{k-1}) / Ts`, from rest.
fn backward(x: &[f64], ts: f64) -> Vec<f64> {
    (0..x.len() as isize)
        .map(|k| (at(x, k) - at(x, k - 1)) / ts)
        .collect()
}

/// `C_v^{-1}` applied to a force signal, from rest: with `C_v = (A, B, C,
/// D)` (1x1, `D != 0`), `e_k = (F_k - C x_k) / D`, `x_{k+1} = A x_k + B e_k`.
fn cv_inverse(cv: &StateSpace, f: &[f64]) -> Vec<f64> {
    let d = cv.d[(0, 0)];
    let n = cv.n_states();
    let mut x = DVector::<f64>::zeros(n);
    f.iter()
        .map(|&fk| {
            let cx = if n > 0 { (&cv.c * &x)[(0, 0)] } else { 0.0 };
            let e = (fk - cx) / d;
            if n > 0 {
                x = &cv.a * &x + &cv.b * e;
            }
            e
        })
        .collect()
}

impl Basis {
    /// The basis of a configuration, checked.
    pub fn new(
        section: &BasisSection,
        method: Method,
        cv: &StateSpace,
        ts: f64,
        delay: usize,
        path: &Path,
    ) -> Result<Self> {
        section.check(path, method)?;
        Ok(Basis {
            section: section.clone(),
            method,
            ts,
            cv: cv.clone(),
            delay,
        })
    }

    /// The parameters in order: `u`'s, then `r`'s.
    pub fn params(&self) -> Vec<(Channel, Function)> {
        let u = self.section.u.iter().map(|f| (Channel::U, *f));
        let r = self.section.r.iter().map(|f| (Channel::R, *f));
        u.chain(r).collect()
    }

    fn channels(&self) -> usize {
        match self.method {
            Method::Milc => 2,
            Method::Dilc => 1,
        }
    }

    /// The columns of `Psi` for `r_d` in the update's coordinates (at rest
    /// at 0), `origin` its absolute start (for the lead error's phase).
    pub fn columns(&self, r_d: &[f64], origin: f64) -> Columns {
        let ts = self.ts;
        let n = r_d.len();
        let mut derivs: [Option<Vec<f64>>; 5] = Default::default();
        let mut der = |o: usize| -> Vec<f64> {
            derivs[o]
                .get_or_insert_with(|| derivative(r_d, o, ts))
                .clone()
        };
        let params = self.params();
        let cols = params
            .iter()
            .map(|&(ch, f)| {
                let (u, r) = match (ch, f) {
                    (Channel::U, Function::V) => (backward(r_d, ts), vec![0.0; n]),
                    (Channel::U, _) => {
                        let base = der(f.order());
                        let g = if f == Function::SignV {
                            let e = self.section.sign_scale();
                            base.iter().map(|v| (v / e).tanh()).collect()
                        } else {
                            base
                        };
                        (
                            cv_inverse(&self.cv, &ahead_half(&g, self.delay)),
                            vec![0.0; n],
                        )
                    }
                    (Channel::R, Function::LeadSin | Function::LeadCos) => {
                        let w =
                            2.0 * std::f64::consts::PI / self.section.lead_period_mm.unwrap_or(1.0);
                        let psi: Vec<f64> = r_d
                            .iter()
                            .map(|x| {
                                let ph = w * (x + origin);
                                if f == Function::LeadSin {
                                    ph.sin()
                                } else {
                                    ph.cos()
                                }
                            })
                            .collect();
                        (backward(&psi, ts), psi)
                    }
                    (Channel::R, _) => {
                        let psi = der(f.order());
                        (backward(&psi, ts), psi)
                    }
                };
                match self.channels() {
                    2 => vec![u, r],
                    _ => vec![u],
                }
            })
            .collect();
        Columns { params, cols }
    }

    /// The feedforward `f_0 + Psi theta` for `r_d` (absolute coordinates:
    /// every column is a derivative, `f_0`'s `r` is `r_d` itself).
    pub fn feedforward(&self, r_d: &[f64], origin: f64, theta: &[f64]) -> Feedforward {
        let c = self.columns(r_d, origin);
        let psi = c.combine(theta);
        let mut it = psi.into_iter();
        let u = it.next().unwrap_or_default();
        let r = match it.next() {
            Some(dr) => r_d.iter().zip(&dr).map(|(a, b)| a + b).collect(),
            None => r_d.to_vec(),
        };
        Feedforward {
            ts: self.ts,
            r_d: r_d.to_vec(),
            r,
            u,
        }
    }

    /// The parameters with their values, units and meanings.
    pub fn named(&self, theta: &[f64]) -> Vec<Parameter> {
        self.params()
            .into_iter()
            .zip(theta)
            .map(|((channel, name), &value)| {
                let (unit, meaning) = describe(channel, name);
                Parameter {
                    channel,
                    name,
                    value,
                    unit: unit.into(),
                    meaning: meaning.into(),
                }
            })
            .collect()
    }

    /// `theta` in this basis's order from named parameters (a sidecar's);
    /// a parameter of the basis the sidecar lacks is refused.
    pub fn theta_from(&self, params: &[Parameter], source: &Path) -> Result<Vec<f64>> {
        self.params()
            .iter()
            .map(|&(ch, f)| {
                params
                    .iter()
                    .find(|p| p.channel == ch && p.name == f)
                    .map(|p| p.value)
                    .ok_or_else(|| {
                        Error::Usage(format!(
                            "{}: holds no parameter {:?} of channel {:?}, which [learning.basis] lists; learn with the same basis",
                            source.display(),
                            f.name(),
                            ch
                        ))
                    })
            })
            .collect()
    }
}

impl Columns {
    /// `Psi theta`, per channel.
    pub fn combine(&self, theta: &[f64]) -> Vec<Vec<f64>> {
        let ch = self.cols.first().map_or(0, |c| c.len());
        let n = self
            .cols
            .first()
            .and_then(|c| c.first())
            .map_or(0, |v| v.len());
        let mut out = vec![vec![0.0; n]; ch];
        for (col, &t) in self.cols.iter().zip(theta) {
            for (o, c) in out.iter_mut().zip(col) {
                for (a, b) in o.iter_mut().zip(c) {
                    *a += t * b;
                }
            }
        }
        out
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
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

/// One physical quantity estimated two ways from a trial's data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    pub name: String,
    pub unit: String,
    /// Plain least squares on the measured motion.
    pub least_squares: f64,
    /// Instrumental variable, the instruments from `r_d`.
    pub instrumental: f64,
    /// `least_squares / instrumental - 1`.
    pub ls_bias_relative: f64,
}

/// The physical check: total mass and deflection per acceleration from the
/// basis, from the trial's data (LS and IV), and from the configuration's
/// plant (identify's two-mass fit, when the config came from `identify`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhysicalCheck {
    /// `theta` of `u`'s `a` (cmd s^2/mm), if the basis has it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub learned_total_mass: Option<f64>,
    /// `theta` of `r`'s `a` (s^2), if the basis has it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub learned_deflection_s2: Option<f64>,
    /// From the config's two-mass plant: `m_M + m_T`, `m_T / k_s`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub config_total_mass: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub config_deflection_s2: Option<f64>,
    /// From the trial (needs its `tau` column for the mass).
    pub data: Vec<Estimate>,
    /// Discrepancies, relative: learned against the config and against the data's IV.
    pub discrepancies: Vec<(String, f64)>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub skipped: Option<String>,
}

/// The cutoff of the common zero-phase low-pass the physical regression
/// filters every signal with, as a fraction of the sample rate: a linear
/// relation between signals holds between the same filtering of each, and
/// a quarter of the sample rate keeps the references' content (their
/// jerk phases put it below a few hundred Hz) while removing the
/// quantisation noise that double differences raise by `1/Ts^2`.
pub const PHYSICAL_CUTOFF_FRACTION: f64 = 0.125;

/// `theta_LS = (Phi' Phi)^-1 Phi' y` and `theta_IV = (Z' Phi)^-1 Z' y`.
fn ls_iv(phi: &[Vec<f64>], z: &[Vec<f64>], y: &[f64]) -> Option<(Vec<f64>, Vec<f64>)> {
    let p = phi.len();
    let pp = DMatrix::from_fn(p, p, |i, k| dot(&phi[i], &phi[k]));
    let py = DVector::from_fn(p, |i, _| dot(&phi[i], y));
    let zp = DMatrix::from_fn(p, p, |i, k| dot(&z[i], &phi[k]));
    let zy = DVector::from_fn(p, |i, _| dot(&z[i], y));
    let ls = pp.lu().solve(&py)?;
    let iv = zp.lu().solve(&zy)?;
    Some((ls.iter().copied().collect(), iv.iter().copied().collect()))
}

/// The total mass and the deflection per acceleration from one trial's
/// measured data, by plain LS and by IV (module doc). In the update's
/// coordinates (at rest at the origin).
///
/// - force: `tau = m_M a_m + m_T a_t + c_M v_m + c_T v_t + F_c sign(v)`,
///   the accelerations of both encoders at the hold's midpoint, total mass
///   `m_M + m_T`; instruments `a_d`, `s_d`, `v_d`, `j_d`, `sign(v_d)`
///   (`a_m - a_t = delta''` is told from `a_t` by the snap);
/// - deflection: `y_m - y_t = (m_T/k_s) a_t + (c_T/k_s) v_t + lambda y_m + c`,
///   `lambda` the lead error's slope; instruments `a_d`, `v_d`, `r_d`, 1.
pub fn physical_estimate(trial: &Trial, sign_scale: f64) -> Result<Vec<Estimate>> {
    let ts = trial.ts;
    let n = trial.len();
    if n < 16 {
        return Ok(vec![]);
    }
    let lp = crate::lti::filter::ZeroPhaseLowPass::new(PHYSICAL_CUTOFF_FRACTION / ts, ts)?;
    let f = |x: &[f64]| lp.apply(x);
    let (ym, yt, rd) = (f(&trial.y_m), f(&trial.y_t), f(&trial.r_d));
    let sgn = |v: &[f64]| -> Vec<f64> { v.iter().map(|x| (x / sign_scale).tanh()).collect() };
    let mut out = Vec::new();
    // Deflection.
    {
        let defl: Vec<f64> = ym.iter().zip(&yt).map(|(a, b)| a - b).collect();
        let phi = vec![
            derivative(&yt, 2, ts),
            derivative(&yt, 1, ts),
            ym.clone(),
            vec![1.0; n],
        ];
        let z = vec![
            derivative(&rd, 2, ts),
            derivative(&rd, 1, ts),
            rd.clone(),
            vec![1.0; n],
        ];
        if let Some((ls, iv)) = ls_iv(&phi, &z, &defl) {
            out.push(Estimate {
                name: "deflection per acceleration m_T/k_s".into(),
                unit: "s^2".into(),
                least_squares: ls[0],
                instrumental: iv[0],
                ls_bias_relative: ls[0] / iv[0] - 1.0,
            });
        }
    }
    if let Some(tau) = &trial.tau {
        let tau = f(tau);
        let h = |x: &[f64], o: usize| ahead_half(&derivative(x, o, ts), 0);
        let phi = vec![h(&ym, 2), h(&yt, 2), h(&ym, 1), h(&yt, 1), sgn(&h(&yt, 1))];
        let z = vec![h(&rd, 2), h(&rd, 4), h(&rd, 1), h(&rd, 3), sgn(&h(&rd, 1))];
        if let Some((ls, iv)) = ls_iv(&phi, &z, &tau) {
            let (l, i) = (ls[0] + ls[1], iv[0] + iv[1]);
            out.push(Estimate {
                name: "total mass m_M + m_T".into(),
                unit: "cmd s^2/mm".into(),
                least_squares: l,
                instrumental: i,
                ls_bias_relative: l / i - 1.0,
            });
        }
    }
    Ok(out)
}

/// The sidecar's record of a basis update (`basis` in `ff_NN.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BasisReport {
    /// The learned parameters, by name, with units.
    pub theta: Vec<Parameter>,
    pub sign_scale_mm_s: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lead_period_mm: Option<f64>,
    pub delay_samples: usize,
    /// RMS of the basis part `Psi theta`: `u` mm/s, `r` um.
    pub rms_basis_u_mm_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rms_basis_r_um: Option<f64>,
    /// With `residual = true`: RMS of the time-domain part on top.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rms_residual_u_mm_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rms_residual_r_um: Option<f64>,
    /// What the model predicts with the basis part alone.
    pub predicted_basis_only: ErrorFigures,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub physical: Option<PhysicalCheck>,
}

impl BasisReport {
    pub fn lines(&self) -> Vec<String> {
        let mut v = vec!["basis parameters:".to_string()];
        for p in &self.theta {
            v.push(format!(
                "  {:?}.{:<7} = {:>14.6e} {:<11} {}",
                p.channel,
                p.name.name(),
                p.value,
                p.unit,
                p.meaning
            ));
        }
        let mut split = format!(
            "basis part RMS u {:.4} mm/s{}",
            self.rms_basis_u_mm_s,
            self.rms_basis_r_um
                .map_or(String::new(), |r| format!(", r - r_d {r:.4} um"))
        );
        if let Some(u) = self.rms_residual_u_mm_s {
            split += &format!(
                "; residual part RMS u {u:.4} mm/s{}",
                self.rms_residual_r_um
                    .map_or(String::new(), |r| format!(", r {r:.4} um"))
            );
        }
        v.push(split);
        v.push(format!(
            "predicted with the basis part alone: RMS e_z {:.4} um, RMS e_c {:.4} um",
            self.predicted_basis_only.rms_e_z_um, self.predicted_basis_only.rms_e_c_um
        ));
        if let Some(ph) = &self.physical {
            for e in &ph.data {
                v.push(format!(
                    "physical check, {} from the trial: IV {:.6e}, plain LS {:.6e} {} (LS bias {:+.2} %)",
                    e.name,
                    e.instrumental,
                    e.least_squares,
                    e.unit,
                    100.0 * e.ls_bias_relative
                ));
            }
            for (what, d) in &ph.discrepancies {
                v.push(format!("physical check: {what}: {:+.2} %", 100.0 * d));
            }
            if let Some(s) = &ph.skipped {
                v.push(format!("physical check: {s}"));
            }
        }
        v
    }
}

/// The physical check of learned parameters (see [`PhysicalCheck`]).
pub fn physical_check(
    params: &[Parameter],
    trial: &Trial,
    sign_scale: f64,
    plant: Option<&crate::plant::TwoMassParams>,
) -> Result<PhysicalCheck> {
    let find = |ch, f| {
        params
            .iter()
            .find(|p| p.channel == ch && p.name == f)
            .map(|p| p.value)
    };
    let learned_total_mass = find(Channel::U, Function::A);
    let learned_deflection_s2 = find(Channel::R, Function::A);
    let data = physical_estimate(trial, sign_scale)?;
    let mut discrepancies = Vec::new();
    let config_total_mass = plant.map(|p| p.m_motor + p.m_table);
    let config_deflection_s2 = plant.map(|p| p.m_table / p.k_s);
    let rel = |a: f64, b: f64| a / b - 1.0;
    if let (Some(l), Some(c)) = (learned_total_mass, config_total_mass) {
        discrepancies.push((
            "learned total mass vs the config's m_M + m_T".into(),
            rel(l, c),
        ));
    }
    if let (Some(l), Some(c)) = (learned_deflection_s2, config_deflection_s2) {
        discrepancies.push((
            "learned deflection vs the config's m_T / k_s".into(),
            rel(l, c),
        ));
    }
    for e in &data {
        let l = if e.unit == "s^2" {
            learned_deflection_s2
        } else {
            learned_total_mass
        };
        if let Some(l) = l {
            discrepancies.push((
                format!("learned {} vs the trial's IV", e.name),
                rel(l, e.instrumental),
            ));
        }
    }
    let skipped = trial.tau.is_none().then(|| {
        "the trial has no tau column: the total mass is not estimated from the data".to_string()
    });
    Ok(PhysicalCheck {
        learned_total_mass,
        learned_deflection_s2,
        config_total_mass,
        config_deflection_s2,
        data,
        discrepancies,
        skipped,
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
    kind: super::SolverKind,
    solver: &super::Solver,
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
        basis.section.sign_scale(),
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
        },
    ))
}

/// What `init --params` records in `ff_00.json` (`basis`): the same keys
/// as a learning step's [`BasisReport`], so that either sidecar can be
/// given to `init --params` and `export params`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InitBasis {
    /// The sidecar the parameters were read from.
    pub from: String,
    pub theta: Vec<Parameter>,
    pub sign_scale_mm_s: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lead_period_mm: Option<f64>,
}

/// The learned parameters of a sidecar (`basis.theta`, `basis.sign_scale_mm_s`).
pub fn read_params(path: &Path) -> Result<(Vec<Parameter>, BasisSection)> {
    let text = crate::io::read::read_text(path)?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
        Error::input(
            path,
            e.line(),
            e.column(),
            format!("not a JSON sidecar: {e}"),
        )
    })?;
    let Some(b) = v.get("basis") else {
        return Err(Error::Usage(format!(
            "{}: holds no learned parameters (no \"basis\"): give the sidecar ff_NN.json of a trial learned with [learning.basis]",
            path.display()
        )));
    };
    let theta: Vec<Parameter> = b
        .get("theta")
        .cloned()
        .map(serde_json::from_value)
        .transpose()
        .map_err(|e| Error::Usage(format!("{}: basis.theta: {e}", path.display())))?
        .unwrap_or_default();
    if theta.is_empty() {
        return Err(Error::Usage(format!(
            "{}: basis.theta lists no parameter",
            path.display()
        )));
    }
    for p in &theta {
        if !p.value.is_finite() {
            return Err(Error::Usage(format!(
                "{}: basis.theta {:?}.{}: not a finite number",
                path.display(),
                p.channel,
                p.name.name()
            )));
        }
    }
    let scale = b
        .get("sign_scale_mm_s")
        .and_then(|s| s.as_f64())
        .unwrap_or(DEFAULT_SIGN_SCALE_MM_S);
    let lead = b.get("lead_period_mm").and_then(|s| s.as_f64());
    let section = section_of(&theta, scale, lead);
    Ok((theta, section))
}

/// The basis a parameter list was learned in.
pub fn section_of(
    theta: &[Parameter],
    sign_scale: f64,
    lead_period_mm: Option<f64>,
) -> BasisSection {
    let of = |c| {
        theta
            .iter()
            .filter(|p| p.channel == c)
            .map(|p| p.name)
            .collect()
    };
    BasisSection {
        u: of(Channel::U),
        r: of(Channel::R),
        sign_scale_mm_s: Some(sign_scale),
        residual: false,
        lead_period_mm,
    }
}

/// `init --params`: the feedforward `f_0 + Psi theta` of learned
/// parameters for a new reference, in its absolute coordinates.
pub fn from_params(
    params: &Path,
    method: Method,
    cv: &StateSpace,
    delay: usize,
    reference: &crate::io::Reference,
    cfg_path: &Path,
) -> Result<(Feedforward, InitBasis)> {
    let (theta, section) = read_params(params)?;
    if method == Method::Dilc && !section.r.is_empty() {
        return Err(Error::Usage(format!(
            "{}: holds r-channel parameters (MILC's), and {} learns with DILC, which keeps r = r_d: init with --method milc",
            params.display(),
            cfg_path.display()
        )));
    }
    let basis = Basis::new(&section, method, cv, reference.ts, delay, params)?;
    let values: Vec<f64> = theta.iter().map(|p| p.value).collect();
    // `section_of` keeps theta's order within each channel, u before r: the same as `params()`.
    let values = basis.theta_from(&theta, params).unwrap_or(values);
    let origin = crate::law::inverse::origin(&reference.r_d);
    let local: Vec<f64> = reference.r_d.iter().map(|v| v - origin).collect();
    let ff = basis.feedforward(&local, origin, &values).shifted(origin);
    Ok((
        ff,
        InitBasis {
            from: params.display().to_string(),
            theta: basis.named(&values),
            sign_scale_mm_s: section.sign_scale(),
            lead_period_mm: section.lead_period_mm,
        },
    ))
}
