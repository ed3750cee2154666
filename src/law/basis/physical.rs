//! The physical check (issue 25): total mass and deflection per
//! acceleration from a trial's own data, by plain least squares and by an
//! instrumental variable (module doc of `law::basis`), against the learned
//! parameters and the configuration's plant.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::columns::ahead_half;
use super::update::dot;
use super::{derivative, BasisSection, Channel, Function, Parameter};
use crate::error::Result;
use crate::io::Trial;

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
/// coordinates (at rest at the origin); `origin` the absolute start, for
/// the lead error's phase.
///
/// - force: `tau = m_M a_m + m_T a_t + c_M v_m + c_T v_t + F_c sign(v)`,
///   the accelerations of both encoders at the hold's midpoint, total mass
///   `m_M + m_T`; instruments `a_d`, `s_d`, `v_d`, `j_d`, `sign(v_d)`
///   (`a_m - a_t = delta''` is told from `a_t` by the snap);
/// - deflection, the table's equation of motion (eq. 10 with the nut's lead
///   error `L(y_m)` and the guideways' Coulomb friction `F_cT`) solved for
///   what the encoders read: `k_s (y_m + L(y_m) - y_t) + c_s (y_m - y_t)' =
///   m_T a_t + c_T v_t + F_cT sign(v_t)`, so `y_m - y_t = (m_T/k_s) a_t +
///   (c_T/k_s) v_t + (F_cT/k_s) sign(v_t) - (c_s/k_s) (y_m - y_t)' -
///   lambda y_m - A_s sin(w y_m) - A_c cos(w y_m) + c`, `lambda` the lead's
///   slope, `w = 2 pi / lead_period_mm` (the periodic terms with a lead
///   period only); instruments `a_d`, `v_d`, `sign(v_d)`, `j_d`, `r_d`,
///   `sin`/`cos(w r_d)`, 1. Without the friction and lead terms their
///   share leaks into `a_t`'s coefficient (it was -1.2 % on the shipped
///   axis: the friction's step at each start correlates with `a_t`).
pub fn physical_estimate(
    trial: &Trial,
    sign_scale: f64,
    lead_period_mm: Option<f64>,
    origin: f64,
) -> Result<Vec<Estimate>> {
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
        let v_t = derivative(&yt, 1, ts);
        let v_d = derivative(&rd, 1, ts);
        let mut phi = vec![
            derivative(&yt, 2, ts),
            sgn(&v_t),
            v_t,
            derivative(&defl, 1, ts),
            ym.clone(),
            vec![1.0; n],
        ];
        let mut z = vec![
            derivative(&rd, 2, ts),
            sgn(&v_d),
            v_d,
            derivative(&rd, 3, ts),
            rd.clone(),
            vec![1.0; n],
        ];
        if let Some(p) = lead_period_mm.filter(|p| p.is_finite() && *p > 0.0) {
            let w = 2.0 * std::f64::consts::PI / p;
            let wave = |x: &[f64], g: fn(f64) -> f64| -> Vec<f64> {
                x.iter().map(|v| g(w * (v + origin))).collect()
            };
            phi.push(wave(&ym, f64::sin));
            phi.push(wave(&ym, f64::cos));
            z.push(wave(&rd, f64::sin));
            z.push(wave(&rd, f64::cos));
        }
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

/// The physical check of learned parameters (see [`PhysicalCheck`]).
pub fn physical_check(
    params: &[Parameter],
    trial: &Trial,
    section: &BasisSection,
    origin: f64,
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
    let data = physical_estimate(trial, section.sign_scale(), section.lead_period_mm, origin)?;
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
