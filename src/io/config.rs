//! The axis configuration file (SPEC "Axis configuration (TOML)").
//!
//! Parsed with `deny_unknown_fields`, so that a misspelt key is an error that
//! names the key, not a silently ignored setting. Values are checked here
//! (positive masses, positive weights...) so that the rest of milc only ever
//! sees a configuration that makes physical sense.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The whole `axis.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisConfig {
    pub axis: AxisSection,
    pub controller: ControllerSection,
    pub plant: PlantConfig,
    pub learning: LearningSection,
    /// `[simulation]`: the simulated machine's realism (see `sim`), checked there.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub simulation: Option<toml::Table>,
    /// `[limits]`: feedforward limits checked by `learn` before writing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub limits: Option<toml::Table>,
    /// `[guard]`: the divergence guard's settings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guard: Option<toml::Table>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisSection {
    pub name: String,
    pub sample_rate_hz: f64,
}

/// The commercial controller of eqs. (40)-(41): `C_p = kpp`,
/// `C_v(z) = kvp + kvi Ts z/(z-1)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSection {
    /// Position loop gain, 1/s.
    pub kpp: f64,
    /// Velocity loop proportional gain, cmd/(mm/s).
    pub kvp: f64,
    /// Velocity loop integral gain, cmd/mm.
    pub kvi: f64,
}

/// The plant, in one of two forms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum PlantConfig {
    /// Physical two-mass parameters of eq. (10), discretised by ZOH.
    TwoMass(TwoMassParams),
    /// Discrete transfer functions in descending powers of z.
    TransferFunctions {
        /// Force command -> backward-difference motor velocity.
        px: TfConfig,
        /// Sampled motor position -> sampled table position.
        pz: TfConfig,
    },
}

/// Eq. (10): masses in cmd s^2/mm, stiffness in cmd/mm, damping in cmd s/mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TwoMassParams {
    pub m_motor: f64,
    pub m_table: f64,
    pub k_s: f64,
    pub c_s: f64,
    pub c_motor: f64,
    pub c_table: f64,
}

/// A discrete transfer function, coefficients in descending powers of z.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TfConfig {
    pub num: Vec<f64>,
    pub den: Vec<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    Milc,
    Dilc,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Solver {
    #[default]
    Riccati,
    Lifted,
}

/// A weight: one value for every channel, or one per channel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Weight {
    Scalar(f64),
    Pair([f64; 2]),
}

impl Weight {
    /// The weight of channel `i` of two (a scalar applies to both).
    pub fn channel(&self, i: usize) -> f64 {
        match self {
            Weight::Scalar(w) => *w,
            Weight::Pair(p) => p[i],
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearningSection {
    pub method: Method,
    #[serde(default)]
    pub solver: Solver,
    /// Error weight: scalar or `[w_motor, w_table]` (on `[e_c, e_z]`).
    pub wq: Weight,
    /// Change weight: scalar or `[w_u, w_r]` (on `f_{j+1} - f_j`).
    pub wr: Weight,
    /// Size weight: scalar or `[w_u, w_r]` (on `f_{j+1}`).
    pub ws: Weight,
}

impl AxisConfig {
    /// Sample period `Ts = 1 / sample_rate_hz`, s.
    pub fn ts(&self) -> f64 {
        1.0 / self.axis.sample_rate_hz
    }

    /// Read, parse and check a configuration file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::parse(&text, path)
    }

    /// Parse and check configuration text; `path` is only used in messages.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let cfg: AxisConfig = toml::from_str(text).map_err(|e| toml_error(path, text, &e))?;
        cfg.check(path)?;
        Ok(cfg)
    }

    /// The checks that a type cannot express.
    pub fn check(&self, path: &Path) -> Result<()> {
        let pos = |key: &str, v: f64| -> Result<()> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::config(
                    path,
                    key,
                    format!("must be a positive finite number, found {v}"),
                ))
            }
        };
        let nonneg = |key: &str, v: f64| -> Result<()> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(Error::config(
                    path,
                    key,
                    format!("must be a finite number >= 0, found {v}"),
                ))
            }
        };
        pos("axis.sample_rate_hz", self.axis.sample_rate_hz)?;
        pos("controller.kpp", self.controller.kpp)?;
        pos("controller.kvp", self.controller.kvp)?;
        nonneg("controller.kvi", self.controller.kvi)?;
        match &self.plant {
            PlantConfig::TwoMass(p) => {
                pos("plant.m_motor", p.m_motor)?;
                pos("plant.m_table", p.m_table)?;
                pos("plant.k_s", p.k_s)?;
                nonneg("plant.c_s", p.c_s)?;
                nonneg("plant.c_motor", p.c_motor)?;
                nonneg("plant.c_table", p.c_table)?;
            }
            PlantConfig::TransferFunctions { px, pz } => {
                for (key, tf) in [("plant.px", px), ("plant.pz", pz)] {
                    if tf.den.is_empty() || tf.num.is_empty() {
                        return Err(Error::config(path, key, "num and den must not be empty"));
                    }
                    if tf.num.iter().chain(&tf.den).any(|v| !v.is_finite()) {
                        return Err(Error::config(path, key, "coefficients must be finite"));
                    }
                    if tf.den[0] == 0.0 {
                        return Err(Error::config(
                            path,
                            key,
                            "leading den coefficient must not be 0",
                        ));
                    }
                    let lead = tf
                        .num
                        .iter()
                        .position(|&v| v != 0.0)
                        .unwrap_or(tf.num.len());
                    if tf.num.len() - lead > tf.den.len() {
                        return Err(Error::config(
                            path,
                            key,
                            "improper transfer function: num has a higher degree than den",
                        ));
                    }
                }
            }
        }
        let l = &self.learning;
        for (name, w) in [("wq", l.wq), ("wr", l.wr), ("ws", l.ws)] {
            for i in 0..2 {
                let v = w.channel(i);
                let key = format!("learning.{name}");
                if name == "wq" {
                    pos(&key, v)?;
                } else {
                    nonneg(&key, v)?;
                }
            }
        }
        // The update needs `D'QD + R + S` positive definite per channel.
        for i in 0..2 {
            if l.wr.channel(i) + l.ws.channel(i) <= 0.0 {
                return Err(Error::config(
                    path,
                    "learning.wr",
                    "wr + ws must be > 0 on every channel (the update is not unique otherwise)",
                ));
            }
        }
        Ok(())
    }
}

/// Turn a TOML error into an input error at its line and column.
pub fn toml_error(path: &Path, text: &str, e: &toml::de::Error) -> Error {
    let (line, column) = match e.span() {
        Some(span) => line_col(text, span.start),
        None => (0, 0),
    };
    let msg = e.message().trim().to_string();
    Error::input(path, line, column, msg)
}

/// 1-based line and column of a byte offset.
pub fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |s| s.chars().count()) + 1;
    (line, col)
}
