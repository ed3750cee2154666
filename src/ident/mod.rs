//! System identification: the models `P_x` and `P_z` of the learning model
//! (SPEC physics; paper Fig. 7, "identified through the analysis of
//! experimental data") from an identification record.
//!
//! [`frf`] estimates the measured frequency responses (periodic averaging
//! or Welch; the excitation `x` as instrument in closed loop); [`fit`]
//! fits the physical two-mass parameters of eq. (10) or discrete transfer
//! functions; [`plot`] draws the Bode figure. [`identify`] runs the chain
//! and returns what `milc identify` prints and writes: the `[plant]`
//! section (a [`PlantConfig`], which `build-model` reads as it is), the
//! modes, the fit errors and warnings.

pub mod fit;
pub mod frf;
pub mod plot;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::lti::TransferFunction;
use crate::plant::{PlantConfig, TfConfig, TwoMassParams};

pub use fit::{FitError, Mode, Modes};
pub use frf::{Averaging, Frf, FrfOptions, FrfSet, Record, Reference};

/// Below this coherence a line is called noisy in the warnings.
pub const LOW_COHERENCE: f64 = 0.8;
/// Lines below this coherence are left out of the parametric fit (and of
/// its error figures): their scatter is heavy-tailed in the log domain and,
/// outside the band where the plant responds, they can outnumber the good
/// lines (a PRBS excites far above the modes).
pub const FIT_COHERENCE: f64 = 0.5;
/// At least this many lines per FRF are kept for the fit (the most coherent).
pub const MIN_FIT_LINES: usize = 12;
/// A coherence-weighted relative fit error above this is called poor.
pub const POOR_FIT: f64 = 0.15;

/// Which parametric model to fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelKind {
    /// The six physical parameters of eq. (10).
    TwoMass,
    /// Discrete transfer functions, orders `(nb, na)` for `P_x` and `P_z`.
    TransferFunctions {
        px: (usize, usize),
        pz: (usize, usize),
    },
}

/// Options of [`identify`].
#[derive(Debug, Clone)]
pub struct IdentOptions {
    pub frf: FrfOptions,
    pub model: ModelKind,
}

impl Default for IdentOptions {
    fn default() -> Self {
        IdentOptions {
            frf: FrfOptions::default(),
            model: ModelKind::TwoMass,
        }
    }
}

/// Everything `milc identify` reports.
#[derive(Debug, Clone)]
pub struct Identification {
    pub frfs: FrfSet,
    /// The fitted plant, as the config's `[plant]` section.
    pub plant: PlantConfig,
    /// For a two-mass fit, the optimiser's start (read off the FRFs).
    pub start: Option<TwoMassParams>,
    pub modes: Modes,
    /// Lines of `P_x` and `P_z` the fit used (coherence >= [`FIT_COHERENCE`]).
    pub fit_lines: (usize, usize),
    /// Fit errors over the lines the fit used.
    pub px_error: FitError,
    pub pz_error: FitError,
    /// Human-readable warnings (low coherence, poor fit, biased estimate).
    pub warnings: Vec<String>,
}

/// The FRFs of a `[plant]` section at angular frequencies, `(P_x, P_z)`,
/// as milc models them (see [`fit::two_mass_frf`]).
pub fn plant_frf(plant: &PlantConfig, ts: f64, omega_rad_s: &[f64]) -> Result<fit::FrfPair> {
    match plant {
        PlantConfig::TwoMass(p) => fit::two_mass_frf(p, ts, omega_rad_s),
        PlantConfig::TransferFunctions { px, pz } => {
            let a = TransferFunction::new(px.num.clone(), px.den.clone(), Some(ts))?;
            let b = TransferFunction::new(pz.num.clone(), pz.den.clone(), Some(ts))?;
            Ok((
                fit::tf_frf(&a, ts, omega_rad_s),
                fit::tf_frf(&b, ts, omega_rad_s),
            ))
        }
    }
}

fn coherence_warning(name: &str, f: &Frf) -> Option<String> {
    let low: Vec<usize> = (0..f.len())
        .filter(|&k| f.coherence[k] < LOW_COHERENCE)
        .collect();
    if low.len() * 10 <= f.len() {
        return None;
    }
    let lo = f.freq_hz[low[0]];
    let hi = f.freq_hz[*low.last().unwrap()];
    Some(format!(
        "{name}: low coherence (< {LOW_COHERENCE}) on {} of {} lines, between {lo:.1} and {hi:.1} Hz: \
         more periods or a larger excitation would help there",
        low.len(),
        f.len()
    ))
}

/// The lines of a measured FRF the fit uses: coherence at least
/// [`FIT_COHERENCE`], or the [`MIN_FIT_LINES`] most coherent ones.
pub fn fit_lines(f: &Frf) -> Frf {
    let good = f.coherence.iter().filter(|&&c| c >= FIT_COHERENCE).count();
    if good >= MIN_FIT_LINES.min(f.len()) {
        return f.select(|k| f.coherence[k] >= FIT_COHERENCE);
    }
    let mut c = f.coherence.clone();
    c.sort_by(|a, b| b.total_cmp(a));
    let cut = c[MIN_FIT_LINES.min(c.len()) - 1];
    f.select(|k| f.coherence[k] >= cut)
}

/// Estimate the FRFs, fit the model, collect the modes and warnings.
pub fn identify(rec: &Record, opts: &IdentOptions) -> Result<Identification> {
    let frfs = frf::estimate(rec, &opts.frf)?;
    let ts = frfs.ts;
    let mut warnings = Vec::new();
    if frfs.reference == Reference::Input {
        warnings.push(if rec.x.is_some() {
            "direct estimate (tau as reference) requested: biased if the record is closed loop".to_string()
        } else {
            "no excitation column `x`: direct estimate (tau as reference), biased if the record is closed loop"
                .to_string()
        });
    }
    if let Averaging::Welch { blocks, .. } = frfs.averaging {
        warnings.push(format!(
            "no periodic excitation found: Welch averaging over {blocks} Hann segments (leakage limits the accuracy at lightly damped modes; give --period if the excitation is periodic)"
        ));
    }
    warnings.extend(coherence_warning("P_x", &frfs.px));
    warnings.extend(coherence_warning("P_z", &frfs.pz));
    let fit_px = fit_lines(&frfs.px);
    let fit_pz = fit_lines(&frfs.pz);
    let (plant, start, modes) = match opts.model {
        ModelKind::TwoMass => {
            let f = fit::fit_two_mass(&fit_px, &fit_pz, ts)?;
            (
                PlantConfig::TwoMass(f.params),
                Some(f.start),
                fit::two_mass_modes(&f.params),
            )
        }
        ModelKind::TransferFunctions { px, pz } => {
            let a = fit::fit_tf(&fit_px, ts, px.0, px.1, 20)?;
            let b = fit::fit_tf(&fit_pz, ts, pz.0, pz.1, 20)?;
            let modes = fit::tf_modes(&a, &b, ts);
            for (name, tf) in [("P_x", &a), ("P_z", &b)] {
                if tf.poles().iter().any(|p| p.norm() >= 1.0) {
                    warnings.push(format!("{name}: the fitted transfer function has a pole on or outside the unit circle"));
                }
            }
            let plant = PlantConfig::TransferFunctions {
                px: TfConfig {
                    num: a.num.clone(),
                    den: a.den.clone(),
                },
                pz: TfConfig {
                    num: b.num.clone(),
                    den: b.den.clone(),
                },
            };
            (plant, None, modes)
        }
    };
    let (a, _) = plant_frf(&plant, ts, &fit_px.omega_rad_s())?;
    let (_, b) = plant_frf(&plant, ts, &fit_pz.omega_rad_s())?;
    if a.iter()
        .chain(&b)
        .any(|v| !v.re.is_finite() || !v.im.is_finite())
    {
        return Err(Error::Numeric(
            "the fitted model's frequency response is not finite".into(),
        ));
    }
    let px_error = FitError::new(&fit_px, &a);
    let pz_error = FitError::new(&fit_pz, &b);
    for (name, e) in [("P_x", &px_error), ("P_z", &pz_error)] {
        if e.rel_rms_coh.is_nan() || e.rel_rms_coh > POOR_FIT {
            warnings.push(format!(
                "{name}: poor fit, SNR-weighted relative error {:.1} % (> {:.0} %)",
                100.0 * e.rel_rms_coh,
                100.0 * POOR_FIT
            ));
        }
    }
    Ok(Identification {
        fit_lines: (fit_px.len(), fit_pz.len()),
        frfs,
        plant,
        start,
        modes,
        px_error,
        pz_error,
        warnings,
    })
}

/// The `[plant]` section as TOML text, ready to paste into an axis config.
pub fn plant_toml(plant: &PlantConfig) -> Result<String> {
    #[derive(Serialize)]
    struct File<'a> {
        plant: &'a PlantConfig,
    }
    toml::to_string(&File { plant })
        .map_err(|e| Error::Numeric(format!("cannot write the [plant] section: {e}")))
}

/// The machine-readable summary (SPEC "Machine-readable output"):
/// `{"px": {"resonances_hz", "antiresonances_hz", "damping", ...}, "pz":
/// {"resonances_hz", "damping"}, "fit": {...}, "plant": {...}, ...}`.
#[derive(Debug, Serialize)]
pub struct Summary<'a> {
    pub px: PxSummary,
    pub pz: PzSummary,
    pub fit: FitSummary,
    /// The `[plant]` section's content (`kind` and its keys).
    pub plant: &'a PlantConfig,
    pub frf: FrfSummary,
    pub warnings: &'a [String],
}

#[derive(Debug, Serialize)]
pub struct PxSummary {
    /// Natural frequencies of the pole pairs, Hz.
    pub resonances_hz: Vec<f64>,
    /// Natural frequencies of the zero pairs, Hz.
    pub antiresonances_hz: Vec<f64>,
    /// Damping ratios of the resonances.
    pub damping: Vec<f64>,
    /// Damping ratios of the antiresonances.
    pub antiresonance_damping: Vec<f64>,
}

#[derive(Debug, Serialize)]
pub struct PzSummary {
    pub resonances_hz: Vec<f64>,
    pub damping: Vec<f64>,
}

#[derive(Debug, Serialize)]
pub struct FitSummary {
    /// `two_mass` or `transfer_functions`.
    pub model: &'static str,
    pub px: FitError,
    pub pz: FitError,
    /// Lines the fit used (coherence >= 0.5) of `P_x` and of `P_z`.
    pub lines_px: usize,
    pub lines_pz: usize,
    /// For the two-mass fit: `k_s / m_T`, 1/s^2 (the table mode squared).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub k_s_over_m_table: Option<f64>,
}

#[derive(Debug, Serialize)]
pub struct FrfSummary {
    /// `periodic` or `welch`.
    pub averaging: &'static str,
    /// Period or segment length, samples.
    pub block_samples: usize,
    /// Periods or segments averaged.
    pub blocks: usize,
    /// `x` (instrument) or `tau` (direct).
    pub reference: &'static str,
    pub sample_rate_hz: f64,
    pub lines: usize,
    pub f_min_hz: f64,
    pub f_max_hz: f64,
    pub px_min_coherence: f64,
    pub pz_min_coherence: f64,
}

impl Identification {
    pub fn summary(&self) -> Summary<'_> {
        let m = &self.modes;
        let (averaging, block_samples, blocks) = match self.frfs.averaging {
            Averaging::Periodic { period, blocks } => ("periodic", period, blocks),
            Averaging::Welch { segment, blocks } => ("welch", segment, blocks),
        };
        let f = &self.frfs.px.freq_hz;
        let minc = |v: &[f64]| v.iter().cloned().fold(f64::INFINITY, f64::min);
        Summary {
            px: PxSummary {
                resonances_hz: m.px_resonances.iter().map(|m| m.freq_hz).collect(),
                antiresonances_hz: m.px_antiresonances.iter().map(|m| m.freq_hz).collect(),
                damping: m.px_resonances.iter().map(|m| m.damping).collect(),
                antiresonance_damping: m.px_antiresonances.iter().map(|m| m.damping).collect(),
            },
            pz: PzSummary {
                resonances_hz: m.pz_resonances.iter().map(|m| m.freq_hz).collect(),
                damping: m.pz_resonances.iter().map(|m| m.damping).collect(),
            },
            fit: FitSummary {
                model: match self.plant {
                    PlantConfig::TwoMass(_) => "two_mass",
                    PlantConfig::TransferFunctions { .. } => "transfer_functions",
                },
                px: self.px_error,
                pz: self.pz_error,
                lines_px: self.fit_lines.0,
                lines_pz: self.fit_lines.1,
                k_s_over_m_table: match &self.plant {
                    PlantConfig::TwoMass(p) => Some(p.k_s / p.m_table),
                    _ => None,
                },
            },
            plant: &self.plant,
            frf: FrfSummary {
                averaging,
                block_samples,
                blocks,
                reference: match self.frfs.reference {
                    Reference::Excitation => "x",
                    Reference::Input => "tau",
                },
                sample_rate_hz: 1.0 / self.frfs.ts,
                lines: f.len(),
                f_min_hz: f.first().copied().unwrap_or(f64::NAN),
                f_max_hz: f.last().copied().unwrap_or(f64::NAN),
                px_min_coherence: minc(&self.frfs.px.coherence),
                pz_min_coherence: minc(&self.frfs.pz.coherence),
            },
            warnings: &self.warnings,
        }
    }
}
