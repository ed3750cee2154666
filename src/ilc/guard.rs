//! The divergence guard (`[guard]` in the axis configuration).
//!
//! Norm-optimal ILC converges monotonically *for the model* (Theorem 2);
//! on the machine it converges only as far as the model is right. A model
//! that is badly off (wrong stiffness, wrong gain) with too little `W_s`/`W_r`
//! makes the loop grow from trial to trial, and every trial played on the
//! machine is worse than the last. Before each update `learn` therefore
//! compares this trial's measured RMS of `e_z` with
//!
//! - the prediction the previous update made for it (the sidecar
//!   `ff_NN.json` beside `trial_NN.csv`, [`super::step::StepReport`]), and
//! - the measured RMS of the previous trial (`trial_{NN-1}.csv`),
//!
//! and refuses when it grew by more than `factor` (default 1.2) over the
//! previous trial, or missed the prediction by that factor while growing
//! (see [`evaluate`]), naming the weights to raise. When the previous trial's
//! file is gone, the previous sidecar's `measured` figure stands in for it. Below `floor_um` (default 0.5 um) no growth
//! counts: there the noise floor, not the model, decides the error, and a
//! prediction of 0.01 um measured as 0.3 um is not divergence.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::model::Weights;
use super::step::StepReport;
use crate::error::{Error, Result};

/// `[guard]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GuardConfig {
    /// Largest allowed growth of RMS e_z over the prediction and over the previous trial.
    #[serde(default = "default_factor")]
    pub factor: f64,
    /// RMS e_z (um) below which no growth counts (noise floor).
    #[serde(default = "default_floor_um")]
    pub floor_um: f64,
}

fn default_factor() -> f64 {
    1.2
}

fn default_floor_um() -> f64 {
    0.5
}

impl Default for GuardConfig {
    fn default() -> Self {
        GuardConfig {
            factor: default_factor(),
            floor_um: default_floor_um(),
        }
    }
}

impl GuardConfig {
    /// Parse and check the `[guard]` table; `path` is only used in messages.
    pub fn from_table(table: Option<&toml::Table>, path: &Path) -> Result<Self> {
        let Some(t) = table else {
            return Ok(GuardConfig::default());
        };
        let g: GuardConfig = toml::Value::Table(t.clone())
            .try_into()
            .map_err(|e: toml::de::Error| {
                Error::config(
                    path,
                    "guard",
                    format!(
                        "{}; the keys are factor (> 1, default 1.2) and floor_um (>= 0, default 0.5)",
                        e.message().trim()
                    ),
                )
            })?;
        if !(g.factor.is_finite() && g.factor >= 1.0) {
            return Err(Error::config(
                path,
                "guard.factor",
                format!(
                    "must be a finite number >= 1 (1.2 is the default), found {}",
                    g.factor
                ),
            ));
        }
        if !(g.floor_um.is_finite() && g.floor_um >= 0.0) {
            return Err(Error::config(
                path,
                "guard.floor_um",
                format!("must be a finite number >= 0, found {}", g.floor_um),
            ));
        }
        Ok(g)
    }
}

/// One comparison the guard made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GuardCheck {
    /// `prediction` (from the previous sidecar) or `previous_trial`.
    pub against: String,
    /// The file the reference figure came from.
    pub file: String,
    /// The reference RMS e_z, um.
    pub reference_rms_e_z_um: f64,
    /// This trial's RMS e_z, um.
    pub measured_rms_e_z_um: f64,
    /// `measured / reference`.
    pub ratio: f64,
    /// True when this comparison trips the guard.
    pub tripped: bool,
}

/// What the guard found.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct GuardReport {
    pub factor: f64,
    pub floor_um: f64,
    pub checks: Vec<GuardCheck>,
    /// True when a check tripped but `--force` overrode it.
    pub overridden: bool,
}

impl GuardReport {
    pub fn tripped(&self) -> bool {
        self.checks.iter().any(|c| c.tripped)
    }
}

/// Read a sidecar `ff_NN.json` (errors name the file, line and column).
pub fn read_sidecar(path: &Path) -> Result<StepReport> {
    let text = crate::io::read::read_text(path)?;
    let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
    serde_json::from_str(text).map_err(|e| {
        Error::input(
            path,
            e.line(),
            e.column(),
            format!("{e}; this sidecar was written by `milc learn`: restore it, or move it away to learn without the divergence guard's prediction check"),
        )
    })
}

/// The previous update's report from a sidecar, or `None` for the sidecar
/// `milc init` writes beside `ff_00.csv` (`"kind": "init"`: no prediction).
pub fn read_sidecar_prediction(path: &Path) -> Result<Option<StepReport>> {
    let text = crate::io::read::read_text(path)?;
    let body = text.strip_prefix('\u{feff}').unwrap_or(&text);
    if let Ok(v) = serde_json::from_str::<serde_json::Value>(body) {
        if v.get("kind").and_then(|k| k.as_str()) == Some("init") {
            return Ok(None);
        }
    }
    read_sidecar(path).map(Some)
}

/// Compare `measured_rms_e_z_um` with the previous update's prediction and
/// the previous trial.
///
/// - Against the previous trial: growth beyond `factor` trips.
/// - Against the prediction: the model's prediction is optimistic on any
///   real machine (friction, noise and model errors are not in it: a first
///   learned trial measuring 20x its prediction while improving 200x on its
///   predecessor is a healthy loop). So missing the prediction by `factor`
///   trips only when the error also grew over the previous trial: the model
///   promised an improvement and the error got worse, the first sign of a
///   loop that diverges (it trips one trial before the growth check does).
///   Without a previous trial the prediction alone decides.
pub fn evaluate(
    cfg: &GuardConfig,
    measured_rms_e_z_um: f64,
    prediction: Option<(&Path, f64)>,
    previous: Option<(&Path, f64)>,
) -> GuardReport {
    let m = measured_rms_e_z_um;
    let grew = previous.is_none_or(|(_, prev)| m > prev);
    let mut checks = Vec::new();
    for (against, r) in [("prediction", prediction), ("previous_trial", previous)] {
        let Some((file, reference)) = r else { continue };
        let ratio = m / reference.max(f64::MIN_POSITIVE);
        let beyond = m > cfg.factor * reference.max(cfg.floor_um);
        let tripped = beyond && (against == "previous_trial" || grew);
        checks.push(GuardCheck {
            against: against.to_string(),
            file: file.display().to_string(),
            reference_rms_e_z_um: reference,
            measured_rms_e_z_um: m,
            ratio,
            tripped,
        });
    }
    GuardReport {
        factor: cfg.factor,
        floor_um: cfg.floor_um,
        checks,
        overridden: false,
    }
}

/// The refusal for a tripped guard: which figure grew, by how much, and
/// which weights to raise. `config` names the file holding the weights
/// (the config or the model file).
pub fn refusal(report: &GuardReport, trial: &Path, weights: &Weights, config: &Path) -> Error {
    let what: Vec<String> = report
        .checks
        .iter()
        .filter(|c| c.tripped)
        .map(|c| {
            format!(
                "RMS e_z = {} um is {}x the {} ({} um, {})",
                short(c.measured_rms_e_z_um),
                short(c.ratio),
                if c.against == "prediction" {
                    "previous update's prediction"
                } else {
                    "previous trial's"
                },
                short(c.reference_rms_e_z_um),
                c.file
            )
        })
        .collect();
    let fmt = |w: &[f64]| {
        w.iter()
            .map(|v| format!("{v}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    Error::config(
        config,
        "guard.factor",
        format!(
            "{}: the loop is diverging: {} (more than the factor {}); nothing was written. \
             The model is off where the update pushes hardest: raise w_s (learning.ws, now [{}]) \
             so the update stops amplifying what the model gets wrong, and/or w_r (learning.wr, now [{}]) \
             to take smaller steps; then re-learn from the last good trial. Pass --force to learn anyway",
            trial.display(),
            what.join("; "),
            report.factor,
            fmt(&weights.s),
            fmt(&weights.r),
        ),
    )
}

/// A figure for a message: 4 decimals, or e-notation when that would hide it.
fn short(v: f64) -> String {
    if v != 0.0 && !(1e-3..1e5).contains(&v.abs()) {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
}

/// `trial_{NN-1}*.csv` beside `trial_NN*.csv`: the exact name first, then
/// repeated trials of that iteration (`trial_02a.csv`, ...), sorted.
pub fn previous_trials(trial: &Path) -> Vec<PathBuf> {
    let Some((nn, width)) = crate::io::naming::trial_index(trial) else {
        return vec![];
    };
    if nn == 0 {
        return vec![];
    }
    let dir = match trial.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let stem = format!("trial_{:0width$}", nn - 1);
    let exact = dir.join(format!("{stem}.csv"));
    if exact.is_file() {
        return vec![exact];
    }
    let mut found: Vec<PathBuf> = std::fs::read_dir(&dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.extension().is_some_and(|e| e == "csv")
                && p.file_stem()
                    .and_then(|s| s.to_str())
                    .and_then(|s| s.strip_prefix(&stem))
                    .is_some_and(|rest| {
                        !rest.is_empty() && rest.chars().all(|c| c.is_ascii_lowercase())
                    })
        })
        .collect();
    found.sort();
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trips_on_growth_not_below_floor() {
        let g = GuardConfig::default();
        let p = Path::new("ff_03.json");
        let t = Path::new("trial_02.csv");
        // Growth over the previous trial.
        assert!(evaluate(&g, 5.0, None, Some((t, 1.0))).tripped());
        assert!(!evaluate(&g, 1.1, None, Some((t, 1.0))).tripped());
        // Below the noise floor nothing counts.
        assert!(!evaluate(&g, 0.55, None, Some((t, 0.1))).tripped());
        // A missed prediction while improving on the previous trial is healthy...
        assert!(!evaluate(&g, 1.4, Some((p, 0.07)), Some((t, 300.0))).tripped());
        // ...while missing it and growing is not.
        assert!(evaluate(&g, 9.2, Some((p, 0.02)), Some((t, 8.4))).tripped());
        // Without a previous trial the prediction decides.
        assert!(evaluate(&g, 3.0, Some((p, 2.0)), None).tripped());
        assert!(!evaluate(&g, 2.3, Some((p, 2.0)), None).tripped());
    }
}
