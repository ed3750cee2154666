//! Feedforward in a basis of the reference (issue 25): `f = f_0 + Psi theta`,
//! the parameters `theta` learned by the norm-optimal update in parameter
//! space (van de Wijdeven & Bosgra, *Using basis functions in iterative
//! learning control*, 2010; Bolder & Oomen, IEEE TCST 2015), so that what
//! is learned on one reference carries to the next part program.
//!
//! **The basis, from the physics of eq. (10).** For the table to follow
//! `r_d` exactly, the spring must be deflected by `delta = y_m - y_t`,
//! `k_s delta + c_s delta' = m_T a + c_T v + F_cT sign(v)` (`F_cT` the
//! guideways' Coulomb friction, which the spring carries as well), i.e.
//! `delta = g/k_s - (c_s/k_s) g'/k_s + ...` with `g` the right-hand side:
//! `delta ~ (c_T/k_s) v + (m_T/k_s) a - (c_s m_T/k_s^2) j + (F_cT/k_s)
//! sign(v)` (the next terms are `c_s/k_s = 1e-4 s` smaller again), and the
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
//! | r       | `j`      | `[D j_d; j_d]`                        | s^3            | `-c_s m_T / k_s^2`     |
//! | r       | `s`      | `[D s_d; s_d]`                        | s^4            | ~0                     |
//! | r       | `sign_v` | `[D tanh(v_d/v_eps); tanh(v_d/v_eps)]`| mm             | `F_cT / k_s`           |
//! | r       | `lead_sin`, `lead_cos` | `[D psi; psi]`, `psi = sin, cos(w r_d)` | mm | `-A`, 0 (lead error `A sin(w y_m)`) |
//! | u       | `lead_sin`, `lead_cos` | `[C_v^-1 psi''; 0]`     | cmd s^2        | `-m_M A`, 0            |
//!
//! The `r` lead columns move the motor along the lead error (`w = 2 pi /
//! lead_period_mm`); their `u` part is the velocity only, the force that
//! accelerates the motor along it, `m_M psi''`, is `u`'s own lead column:
//! it grows with the square of the speed (`m_M A (w v)^2`, 5e-3 cmd at
//! 300 mm/s on the shipped axis, 0.1 um of position error at 30 Hz).
//!
//! `r.j` and `r.sign_v` are small (on the shipped axis `-8e-10 s^3`, 0.4
//! um at the README's jerk; `9e-4 mm`, 0.9 um while moving) but without
//! them `r.v` stands in for the friction's deflection (learned `2.1e-5 s`
//! against the plant's `1.07e-5 s`), which is right at the training speed
//! only: at 3x the speed the error was 5x the training reference's. With
//! them the learned parameters match the plant's (`u.visc` within 0.1 %,
//! `u.sign_v` within 1 %) and carry to speeds within half the trained
//! speed of it (`tests/basis_transfer.rs`; beyond, `init --params` warns:
//! [`Trained`]).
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

use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::error::{num, Error, Result};
use crate::law::settings::Method;
use crate::lti::StateSpace;

mod columns;
mod extrapolation;
mod params;
mod physical;
mod report;
mod update;

pub use columns::{derivative, Columns};
pub use extrapolation::{move_speeds, Trained, MARGIN};
pub use params::{from_params, read_params, section_of, InitBasis};
pub use physical::{
    physical_check, physical_estimate, Estimate, PhysicalCheck, PHYSICAL_CUTOFF_FRACTION,
};
pub use report::{BasisReport, Direction, Excitation, Limited};
pub use update::{learn_step, update, ParamUpdate};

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
    /// Smooth sign of the velocity: Coulomb friction in `u`, the
    /// deflection the table's friction takes in `r`.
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

impl Channel {
    pub fn name(self) -> &'static str {
        match self {
            Channel::U => "u",
            Channel::R => "r",
        }
    }
}

/// `[learning.basis]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BasisSection {
    /// Functions of the velocity-command channel: `v`, `visc`, `a`, `j`, `s`, `sign_v`.
    #[serde(default)]
    pub u: Vec<Function>,
    /// Functions of the position-reference channel (MILC only): `v`, `a`, `j`, `s`, `sign_v`, `pos`, `lead_sin`, `lead_cos`.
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
                "lists no function: give e.g. u = [\"v\", \"a\", \"j\", \"s\", \"sign_v\"] and r = [\"v\", \"a\", \"j\", \"sign_v\"], or leave the section out",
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
                if c == "u" && *f == Function::Pos {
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
                if c == "r" && *f == Function::Visc {
                    return Err(Error::config(
                        path,
                        key(c),
                        format!(
                            "{:?} is a force (u channel only); r takes \"v\", \"a\", \"j\", \"s\", \"sign_v\"",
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
        (Channel::U, Function::LeadSin) => (
            "cmd s^2",
            "force moving the motor through the lead error, sine part (-m_M x its amplitude)",
        ),
        (Channel::U, Function::LeadCos) => (
            "cmd s^2",
            "force moving the motor through the lead error, cosine part",
        ),
        (Channel::R, Function::V) => ("s", "deflection per velocity c_T / k_s"),
        (Channel::R, Function::A) => ("s^2", "deflection per acceleration m_T / k_s"),
        (Channel::R, Function::J) => ("s^3", "deflection per jerk"),
        (Channel::R, Function::S) => ("s^4", "deflection per snap"),
        (Channel::R, Function::SignV) => (
            "mm",
            "deflection by the table's Coulomb friction F_cT / k_s",
        ),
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
