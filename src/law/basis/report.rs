//! The sidecar's record of a basis update and its report lines.

use serde::{Deserialize, Serialize};

use super::{Parameter, PhysicalCheck, Trained};
use crate::io::Feedforward;
use crate::metrics::ErrorFigures;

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
    /// How well this trial excited the parameters (`law::basis::update`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub excitation: Option<Excitation>,
    /// The speeds of the trial's reference (`init --params` warns far
    /// outside them, `law::basis::extrapolation`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trained: Option<Trained>,
    /// Set when `[limits] on_limit = "clip"` or `"constrain"` changed the
    /// feedforward the update gave: the written `ff_NN.csv` is then not
    /// `f_0 + Psi theta` (plus the residual), and `theta` describes the
    /// feedforward before the limits.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub limited: Option<Limited>,
}

/// The excitation of the parameters by one trial: the singular values of
/// the whitened, column-normalised `H Psi` (1 for a parameter alone).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Excitation {
    /// Largest over smallest singular value.
    pub condition: f64,
    pub smallest_singular_value: f64,
    /// The two weakest directions, weakest first.
    pub weakest: Vec<Direction>,
}

/// A parameter combination the trial excited weakly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Direction {
    /// The predicted error's change along this unit direction, relative to
    /// one parameter alone.
    pub singular_value: f64,
    /// Its components of at least 0.2 (`"r.v"`, ...), in the scaled
    /// coordinates (each parameter in units of its own unit effect),
    /// largest first.
    pub components: Vec<(String, f64)>,
}

/// How far the limits moved the written feedforward from the update's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Limited {
    pub note: String,
    /// Largest `|u_written - u_update|`, mm/s.
    pub max_change_u_mm_s: f64,
    /// Largest `|r_written - r_update|`, um.
    pub max_change_r_um: f64,
    /// The samples where the written feedforward differs.
    pub samples_changed: usize,
}

impl BasisReport {
    /// Record whether the limits changed `update` (the update's
    /// feedforward, `f_0 + Psi theta` plus the residual) into `written`.
    /// Exact comparison: where a limit did not act the sample is the
    /// update's own, unchanged.
    pub fn note_limits(&mut self, update: &Feedforward, written: &Feedforward) {
        let max_change = |a: &[f64], b: &[f64]| {
            a.iter()
                .zip(b)
                .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
        };
        let samples_changed = (0..update.len().min(written.len()))
            .filter(|&k| update.u[k] != written.u[k] || update.r[k] != written.r[k])
            .count();
        self.limited = (samples_changed > 0).then(|| Limited {
            note: "the limits (on_limit) changed the feedforward the update gave: the written ff is not f_0 + Psi theta; theta is the learned parameters before the limits (what init --params replays on another reference)".into(),
            max_change_u_mm_s: max_change(&update.u, &written.u),
            max_change_r_um: max_change(&update.r, &written.r) * crate::metrics::UM_PER_MM,
            samples_changed,
        });
    }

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
        if let Some(x) = &self.excitation {
            for d in &x.weakest {
                let comb: Vec<String> = d
                    .components
                    .iter()
                    .map(|(n, c)| format!("{c:+.2} {n}"))
                    .collect();
                v.push(format!(
                    "basis: a combination this trial excites {:.3} x as much as one parameter alone: {}; the further below 1, the less theta along it carries to references that excite it (another speed, acceleration)",
                    d.singular_value,
                    comb.join(" ")
                ));
            }
        }
        if let Some(l) = &self.limited {
            v.push(format!(
                "basis: {} (max change u {:.4} mm/s, r {:.4} um, {} samples)",
                l.note, l.max_change_u_mm_s, l.max_change_r_um, l.samples_changed
            ));
        }
        v
    }
}
