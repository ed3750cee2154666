//! What identify reports: the summary (JSON and text) of an identification.

use super::*;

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
    /// The fitted pure delay of `P_x`, s, and in samples.
    pub delay_s: f64,
    pub delay_samples: f64,
    /// Resonances the FRFs show and the model does not (Hz, damping).
    pub unmodelled_modes_hz: Vec<f64>,
    pub unmodelled_damping: Vec<f64>,
    /// Noise of the period-averaged spectrum relative to the excited
    /// level, dB, per signal (`null`: Welch, or fewer than 3 periods).
    pub noise_db: Option<PerSignal<f64>>,
    /// Levels of the non-excited odd and even lines relative to the
    /// excited ones, dB, per signal (`null` where the design leaves no
    /// lines out).
    pub nonlinear_distortion: Option<PerSignal<Distortion>>,
    /// Two-mass parameters at the optimiser's box, with their meaning.
    pub at_bound: Vec<BoundSummary>,
    /// The fit errors against noise and distortion.
    pub judgement: JudgementSummary,
    pub warnings: &'a [String],
    /// The `[plant]` is fit for pasting (see [`Identification::plant_offered`]).
    pub plant_offered: bool,
    pub not_offered_because: &'a [String],
    /// The peaks and dips of the measured lines, Hz.
    pub line_grid: &'a fit::LineGrid,
}

#[derive(Debug, Serialize)]
pub struct PerSignal<T> {
    pub tau: T,
    pub y_m: T,
    pub y_t: T,
}

#[derive(Debug, Serialize)]
pub struct Distortion {
    pub odd_db: Option<f64>,
    pub even_db: Option<f64>,
    /// Above the noise by the test of [`noise`] (4 sigma).
    pub odd_above_noise: Option<bool>,
    pub even_above_noise: Option<bool>,
}

#[derive(Debug, Serialize)]
pub struct BoundSummary {
    pub parameter: &'static str,
    pub bound: fit::Bound,
    pub meaning: &'static str,
}

#[derive(Debug, Serialize)]
pub struct JudgementSummary {
    pub px: Judgement,
    pub pz: Judgement,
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
    /// From `P_z`'s own FRF (a 2/2 discrete fit of it alone).
    pub resonances_hz: Vec<f64>,
    pub damping: Vec<f64>,
    /// The fitted model's `P_z` resonance (for a two-mass fit: `P_x`'s antiresonance).
    pub model_resonances_hz: Vec<f64>,
    /// `P_z`'s own resonance minus `P_x`'s antiresonance, Hz: zero for a
    /// true two-mass plant (the model check).
    pub minus_px_antiresonance_hz: Option<f64>,
}

#[derive(Debug, Serialize)]
pub struct FitSummary {
    /// `two_mass` or `transfer_functions`.
    pub model: &'static str,
    /// For a transfer-function fit: whether `P_x`'s and `P_z`'s
    /// Sanathanan–Koerner iterations converged.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub converged: Option<[bool; 2]>,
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
    /// The fitted model's `(P_x, P_z)` at angular frequencies, with the
    /// fitted delay of `P_x`: what the fit error and the figure compare.
    pub fn model_frf(&self, omega_rad_s: &[f64]) -> Result<fit::FrfPair> {
        let (mut a, b) = plant_frf(&self.plant, self.frfs.ts, omega_rad_s)?;
        let on_top = delay_on_top(&self.plant, self.delay_s, self.frfs.ts);
        fit::delayed(&mut a, omega_rad_s, on_top);
        Ok((a, b))
    }

    /// The fit errors of `P_x` and `P_z` against noise and distortion.
    pub fn judgement(&self) -> (Judgement, Judgement) {
        let judge = |f: &Frf, e: &FitError, out: Option<&SignalLevels>| {
            let lines = fit_lines(f);
            let s: Vec<f64> = lines
                .std_rel
                .iter()
                .copied()
                .filter(|v| v.is_finite())
                .collect();
            let noise_rel = (!s.is_empty() && s.len() == lines.len())
                .then(|| (s.iter().map(|v| v * v).sum::<f64>() / s.len() as f64).sqrt());
            let design = self
                .evidence
                .as_ref()
                .map_or(noise::Design::Full, |e| e.design);
            let distortion_rel = out.and_then(|s| Evidence::distortion_rel(s, design));
            let explained = match (noise_rel, distortion_rel) {
                (None, None) => None,
                (n, d) => {
                    let budget = (n.unwrap_or(0.0).powi(2) + d.unwrap_or(0.0).powi(2)).sqrt();
                    Some(e.rel_rms <= EXPLAINED * budget)
                }
            };
            Judgement {
                fit_rel_rms: e.rel_rms,
                noise_rel,
                distortion_rel,
                explained,
            }
        };
        let ev = self.evidence.as_ref();
        (
            judge(&self.frfs.px, &self.px_error, ev.map(|e| &e.y_m)),
            judge(&self.frfs.pz, &self.pz_error, ev.map(|e| &e.y_t)),
        )
    }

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
                resonances_hz: self.pz_own.iter().map(|m| m.freq_hz).collect(),
                damping: self.pz_own.iter().map(|m| m.damping).collect(),
                model_resonances_hz: m.pz_resonances.iter().map(|m| m.freq_hz).collect(),
                minus_px_antiresonance_hz: match (self.pz_own.first(), m.px_antiresonances.first())
                {
                    (Some(o), Some(x)) => Some(o.freq_hz - x.freq_hz),
                    _ => None,
                },
            },
            fit: FitSummary {
                model: match self.plant {
                    PlantConfig::TwoMass(_) => "two_mass",
                    PlantConfig::Physical(_) => "physical",
                    PlantConfig::TransferFunctions { .. } => "transfer_functions",
                },
                converged: self.tf_converged.map(|(a, b)| [a, b]),
                px: self.px_error,
                pz: self.pz_error,
                lines_px: self.fit_lines.0,
                lines_pz: self.fit_lines.1,
                k_s_over_m_table: self.plant.two_mass().map(|p| p.k_s / p.m_table),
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
            delay_s: self.delay_s + self.tf_delay_s,
            delay_samples: (self.delay_s + self.tf_delay_s) / self.frfs.ts,
            unmodelled_modes_hz: self.unmodelled.iter().map(|m| m.mode.freq_hz).collect(),
            unmodelled_damping: self.unmodelled.iter().map(|m| m.mode.damping).collect(),
            noise_db: self.evidence.as_ref().map(|e| PerSignal {
                tau: e.tau.noise_db,
                y_m: e.y_m.noise_db,
                y_t: e.y_t.noise_db,
            }),
            nonlinear_distortion: self
                .evidence
                .as_ref()
                .filter(|e| e.design != noise::Design::Full)
                .map(|e| {
                    let d = |s: &SignalLevels| Distortion {
                        odd_db: s.odd.map(|l| l.db),
                        even_db: s.even.map(|l| l.db),
                        odd_above_noise: s.odd.map(|l| l.above_noise),
                        even_above_noise: s.even.map(|l| l.above_noise),
                    };
                    PerSignal {
                        tau: d(&e.tau),
                        y_m: d(&e.y_m),
                        y_t: d(&e.y_t),
                    }
                }),
            at_bound: self
                .at_bound
                .iter()
                .map(|&(parameter, bound, meaning)| BoundSummary {
                    parameter,
                    bound,
                    meaning,
                })
                .collect(),
            judgement: {
                let (px, pz) = self.judgement();
                JudgementSummary { px, pz }
            },
            warnings: &self.warnings,
            plant_offered: self.plant_offered,
            not_offered_because: &self.not_offered,
            line_grid: &self.grid,
        }
    }
}
