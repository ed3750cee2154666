//! `model.json`, written by `milc build-model` and read by `milc learn
//! --model`: the learning model's matrices, weights and solver, with a
//! digest that is checked on reading (a hand-edited or damaged file is
//! refused, not silently used), plus the build summary for people.

use crate::law::Law;
use std::path::Path;

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::law::{LearningModel, Weights};
use crate::law::{Method, SolverKind as Solver};
use crate::lti::StateSpace;

/// The format tag of this file.
pub const MODEL_FORMAT: &str = "milc-model-1";

/// A state-space system as rows of numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Matrices {
    pub a: Vec<Vec<f64>>,
    pub b: Vec<Vec<f64>>,
    pub c: Vec<Vec<f64>>,
    pub d: Vec<Vec<f64>>,
}

fn rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| m.row(i).iter().copied().collect())
        .collect()
}

fn matrix(rows: &[Vec<f64>], ncols: usize, what: &str) -> Result<DMatrix<f64>> {
    if rows.iter().any(|r| r.len() != ncols) {
        return Err(Error::Model(format!("model file: ragged matrix {what}")));
    }
    Ok(DMatrix::from_fn(rows.len(), ncols, |i, j| rows[i][j]))
}

impl Matrices {
    pub fn from_ss(s: &StateSpace) -> Self {
        Matrices {
            a: rows(&s.a),
            b: rows(&s.b),
            c: rows(&s.c),
            d: rows(&s.d),
        }
    }

    pub fn to_ss(&self, ts: f64) -> Result<StateSpace> {
        let n = self.a.len();
        let m = self
            .b
            .first()
            .map_or(self.d.first().map_or(0, |r| r.len()), |r| r.len());
        let a = matrix(&self.a, n, "a")?;
        let b = matrix(&self.b, m, "b")?;
        let c = matrix(&self.c, n, "c")?;
        let d = matrix(&self.d, m, "d")?;
        StateSpace::new(a, b, c, d, Some(ts))
    }
}

/// The law's settings in a model file (see [`Law`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LawFile {
    pub q_form: crate::law::QForm,
    pub gain: f64,
    pub min_gain: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_mm: Option<Vec<f64>>,
    #[serde(default)]
    pub adaptive: bool,
}

/// The content of `model.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelFile {
    /// Always `milc-model-1`.
    pub format: String,
    pub method: Method,
    pub solver: Solver,
    /// Sample period, s.
    pub ts: f64,
    pub weights: Weights,
    /// `H_M` or `H_D` in state space.
    pub h: Matrices,
    /// DILC: `P_M S`, for the predicted motor error.
    pub motor: Option<Matrices>,
    /// The robustness filter's cutoff per input channel, Hz (absent: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_cutoff_hz: Option<Vec<f64>>,
    /// MILC: `P_z`, for the standard form's nominal `r_0 = P_z^{-1} r_d`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pz: Option<Matrices>,
    /// The law (`law`) when it is not the paper's plain update.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub law: Option<LawFile>,
    /// Digest of the above (see `LearningModel::digest`).
    pub digest: String,
    /// What `build-model` printed, for people; not read back.
    pub summary: serde_json::Value,
}

impl ModelFile {
    pub fn new(model: &LearningModel, solver: Solver, summary: serde_json::Value) -> Self {
        ModelFile {
            format: MODEL_FORMAT.to_string(),
            method: model.method,
            solver,
            ts: model.ts(),
            weights: model.weights.clone(),
            h: Matrices::from_ss(&model.h),
            motor: model.motor.as_ref().map(Matrices::from_ss),
            q_cutoff_hz: model.q.as_ref().map(|q| q.cutoffs_hz()),
            pz: model.pz.as_ref().map(Matrices::from_ss),
            law: (model.law != Law::default()).then(|| LawFile {
                q_form: model.law.form,
                gain: model.law.gain,
                min_gain: model.law.min_gain,
                noise_mm: model.law.noise_mm.clone(),
                adaptive: model.law.adaptive,
            }),
            digest: model.digest(),
            summary,
        }
    }

    pub fn to_json(&self) -> Vec<u8> {
        let mut v = serde_json::to_vec_pretty(self).expect("model serialises");
        v.push(b'\n');
        v
    }

    /// Read `model.json` and rebuild the learning model; checks the digest.
    pub fn load(path: &Path) -> Result<(LearningModel, Solver)> {
        let text = crate::io::read::read_text(path)?;
        let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
        let mf: ModelFile = serde_json::from_str(text).map_err(|e| {
            Error::input(
                path,
                e.line(),
                e.column(),
                format!("{e}; this is not a model written by `milc build-model`: rebuild it"),
            )
        })?;
        if mf.format != MODEL_FORMAT {
            return Err(Error::config(
                path,
                "format",
                format!(
                    "not a milc model file (format {:?}, expected {MODEL_FORMAT:?}); write it with `milc build-model`",
                    mf.format
                ),
            ));
        }
        if !(mf.ts.is_finite() && mf.ts > 0.0) {
            return Err(Error::config(
                path,
                "ts",
                "must be a positive number; rebuild the file with `milc build-model`",
            ));
        }
        let bad = |e: Error| {
            Error::config(
                path,
                "h",
                format!("{e}; rebuild the file with `milc build-model`"),
            )
        };
        let h = mf.h.to_ss(mf.ts).map_err(bad)?;
        let q = match &mf.q_cutoff_hz {
            Some(c) => Some(
                crate::law::qfilter::QFilter::new(c, h.n_inputs(), mf.ts)
                    .map_err(|e| Error::config(path, "q_cutoff_hz", e.to_string()))?,
            ),
            None => None,
        };
        let model = LearningModel {
            method: mf.method,
            h,
            motor: match &mf.motor {
                Some(m) => Some(m.to_ss(mf.ts).map_err(bad)?),
                None => None,
            },
            weights: mf.weights.clone(),
            q,
            law: match &mf.law {
                Some(l) => Law {
                    form: l.q_form,
                    gain: l.gain,
                    min_gain: l.min_gain,
                    noise_mm: l.noise_mm.clone(),
                    adaptive: l.adaptive,
                },
                None => Law::default(),
            },
            pz: match &mf.pz {
                Some(m) => Some(m.to_ss(mf.ts).map_err(bad)?),
                None => None,
            },
        };
        let (ni, no) = (model.h.n_inputs(), model.h.n_outputs());
        let want = match mf.method {
            Method::Milc => (2, 2),
            Method::Dilc => (1, 1),
        };
        if (ni, no) != want
            || model.weights.q.len() != no
            || model.weights.r.len() != ni
            || model.weights.s.len() != ni
        {
            return Err(Error::config(
                path,
                "weights",
                "model shape does not match its method and weights; rebuild the file with `milc build-model`",
            ));
        }
        if model.digest() != mf.digest {
            return Err(Error::config(
                path,
                "digest",
                "digest mismatch: the file was edited or damaged; rebuild it with `milc build-model`",
            ));
        }
        Ok((model, mf.solver))
    }
}
