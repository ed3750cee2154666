//! The axis configuration file (SPEC "Axis configuration (TOML)").
//!
//! Parsed with `deny_unknown_fields`, so that a misspelt key is an error that
//! names the key, not a silently ignored setting. Values are checked here
//! (positive masses, positive weights...) so that the rest of milc only ever
//! sees a configuration that makes physical sense.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Largest magnitude of a physical parameter or coefficient (gains, masses,
/// stiffness, damping, transfer-function coefficients), in the config's units.
pub const PARAM_MAX: f64 = 1e9;
/// Smallest value of a parameter that must be positive (gains, masses, stiffness).
pub const PARAM_MIN: f64 = 1e-15;
/// Largest weight (`wq` = 2e12 per mm^2 on the shipped axis).
pub const WEIGHT_MAX: f64 = 1e30;
/// Largest two-mass mode rate (resonance, damping) times `Ts`.
pub const MAX_RATE_TS: f64 = 1e3;
/// Largest `wq / (wr + ws)` (per channel pair).
pub const MAX_WEIGHT_RATIO: f64 = 1e24;
/// Most coefficients of a transfer function.
pub const MAX_TF_LEN: usize = 32;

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
    /// `[trace]`: how the machine's trace tool lays out a recorded trial.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trace: Option<super::trace::TraceMapping>,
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
        cfg.check(path).map_err(|e| with_line(e, text))?;
        Ok(cfg)
    }

    /// The checks that a type cannot express.
    ///
    /// Besides signs, every number must lie in a sane range
    /// ([`PARAM_MAX`], [`PARAM_MIN`], [`WEIGHT_MAX`], sample rate 1 Hz to
    /// 1 MHz), and the two-mass modes must be representable at the sample
    /// rate ([`MAX_RATE_TS`]): absurd values (a mass of 1e-300, a stiffness
    /// of 1e300) are unit errors, and would overflow the discretisation into
    /// infinities on which the eigenvalue routines never converge.
    pub fn check(&self, path: &Path) -> Result<()> {
        let range = |v: f64, lo: f64| v.is_finite() && v >= lo && v <= PARAM_MAX;
        let pos = |key: &str, v: f64| -> Result<()> {
            if range(v, PARAM_MIN) {
                Ok(())
            } else {
                Err(Error::config(
                    path,
                    key,
                    format!(
                        "must be a positive finite number between {PARAM_MIN:e} and {PARAM_MAX:e}, found {}; check its units",
                        num(v)
                    ),
                ))
            }
        };
        let nonneg = |key: &str, v: f64| -> Result<()> {
            if range(v, 0.0) {
                Ok(())
            } else {
                Err(Error::config(
                    path,
                    key,
                    format!(
                        "must be a finite number >= 0 and <= {PARAM_MAX:e}, found {}; check its units",
                        num(v)
                    ),
                ))
            }
        };
        let rate = self.axis.sample_rate_hz;
        if !(rate.is_finite() && (1.0..=1e6).contains(&rate)) {
            return Err(Error::config(
                path,
                "axis.sample_rate_hz",
                format!(
                    "must be a positive finite number between 1 and 1e6 Hz, found {}",
                    num(rate)
                ),
            ));
        }
        let ts = 1.0 / rate;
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
                let w_res = (p.k_s * (p.m_motor + p.m_table) / (p.m_motor * p.m_table)).sqrt();
                let rates = [
                    (
                        "plant.k_s",
                        w_res,
                        "the resonance sqrt(k_s (m_motor + m_table) / (m_motor m_table))",
                    ),
                    (
                        "plant.c_s",
                        (p.c_s + p.c_motor) / p.m_motor,
                        "the motor-side damping rate (c_s + c_motor) / m_motor",
                    ),
                    (
                        "plant.c_s",
                        (p.c_s + p.c_table) / p.m_table,
                        "the table-side damping rate (c_s + c_table) / m_table",
                    ),
                ];
                for (key, r, what) in rates {
                    if r.is_nan() || r * ts > MAX_RATE_TS {
                        return Err(Error::config(
                            path,
                            key,
                            format!(
                                "{what} is {r:e} 1/s, {:e} times the sample rate: no drive samples that; check the units of the masses (cmd s^2/mm), k_s (cmd/mm) and the dampings (cmd s/mm)",
                                r * ts
                            ),
                        ));
                    }
                }
            }
            PlantConfig::TransferFunctions { px, pz } => {
                for (key, tf) in [("plant.px", px), ("plant.pz", pz)] {
                    if tf.den.is_empty() || tf.num.is_empty() {
                        return Err(Error::config(path, key, "num and den must not be empty"));
                    }
                    if tf.num.len() > MAX_TF_LEN || tf.den.len() > MAX_TF_LEN {
                        return Err(Error::config(
                            path,
                            key,
                            format!(
                                "at most {MAX_TF_LEN} coefficients (degree {}) are supported",
                                MAX_TF_LEN - 1
                            ),
                        ));
                    }
                    if tf
                        .num
                        .iter()
                        .chain(&tf.den)
                        .any(|v| !(v.is_finite() && v.abs() <= PARAM_MAX))
                    {
                        return Err(Error::config(
                            path,
                            key,
                            format!(
                                "coefficients must be finite numbers of magnitude <= {PARAM_MAX:e}"
                            ),
                        ));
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
                let ok = if name == "wq" {
                    v.is_finite() && v > 0.0 && v <= WEIGHT_MAX
                } else {
                    (0.0..=WEIGHT_MAX).contains(&v)
                };
                if !ok {
                    let sign = if name == "wq" { "> 0" } else { ">= 0" };
                    return Err(Error::config(
                        path,
                        key,
                        format!(
                            "must be a finite number {sign} and <= {WEIGHT_MAX:e}, found {}",
                            num(v)
                        ),
                    ));
                }
            }
        }
        // `[limits]` and `[guard]` are parsed by their users; check them here
        // so that a bad key is refused when the config is read, by every command.
        crate::ilc::limits::Limits::from_table(self.limits.as_ref(), path)?;
        crate::ilc::guard::GuardConfig::from_table(self.guard.as_ref(), path)?;
        if let Some(t) = &self.trace {
            t.check(path)?;
        }
        // The update needs `D'QD + R + S` positive definite per channel, and
        // numerically so: beyond wq / (wr + ws) = MAX_WEIGHT_RATIO the normal
        // matrix is singular in double precision.
        for i in 0..2 {
            let damp = l.wr.channel(i) + l.ws.channel(i);
            if damp <= 0.0 {
                return Err(Error::config(
                    path,
                    "learning.wr",
                    "wr + ws must be > 0 on every channel (the update is not unique otherwise)",
                ));
            }
            for j in 0..2 {
                let ratio = l.wq.channel(j) / damp;
                if ratio.is_nan() || ratio > MAX_WEIGHT_RATIO {
                    return Err(Error::config(
                        path,
                        "learning.wr",
                        format!(
                            "wq / (wr + ws) = {ratio:e} exceeds {MAX_WEIGHT_RATIO:e}: the update is numerically singular; raise wr or ws (the shipped axis has 1e11)"
                        ),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// A configuration error at a key, given the line and column of that key in
/// `text` when it can be found (the key is still named in the message).
/// Other errors pass unchanged.
pub fn with_line(e: Error, text: &str) -> Error {
    match e {
        Error::Config { path, key, msg } => match locate_key(text, &key) {
            Some((line, column)) => Error::input(&path, line, column, format!("[{key}]: {msg}")),
            None => Error::Config { path, key, msg },
        },
        other => other,
    }
}

/// A number for a message: plain where that is short, else in e-notation.
fn num(v: f64) -> String {
    if v == 0.0 || !v.is_finite() || (1e-4..1e9).contains(&v.abs()) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// 1-based line and column of `section.key` (or of the `[section]` header)
/// in TOML text written in the usual one-key-a-line form.
pub fn locate_key(text: &str, key: &str) -> Option<(usize, usize)> {
    let (section, leaf) = match key.split_once('.') {
        Some((s, k)) => (s, Some(k)),
        None => (key, None),
    };
    let mut in_section = false;
    let mut header = None;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim_start_matches('\u{feff}').trim();
        if let Some(rest) = line.strip_prefix('[') {
            let name = rest.split(']').next().unwrap_or("").trim();
            in_section = name == section;
            if in_section && header.is_none() {
                header = Some((i + 1, 1));
                if leaf.is_none() {
                    return header;
                }
            }
            continue;
        }
        if let (true, Some(leaf)) = (in_section, leaf) {
            let name = line.split('=').next().unwrap_or("").trim();
            if line.contains('=') && name == leaf {
                let col = raw.find(leaf).map_or(1, |c| c + 1);
                return Some((i + 1, col));
            }
        }
    }
    header
}

/// Turn a TOML error into an input error at its line and column.
pub fn toml_error(path: &Path, text: &str, e: &toml::de::Error) -> Error {
    let (line, column) = match e.span() {
        Some(span) => line_col(text, span.start),
        None => (0, 0),
    };
    let msg = e.message().trim().to_string();
    let hint = if msg.contains("unknown field") {
        "; check the spelling (configs/axis_x.toml lists every key)"
    } else if msg.contains("missing field") {
        "; add it (configs/axis_x.toml shows every section and key)"
    } else if msg.contains("untagged enum Weight") {
        "; a weight is a number or a list of two numbers, e.g. ws = 20.0 or ws = [20.0, 1.0]"
    } else if msg.contains("duplicate key") {
        "; give each key (and each [section]) once"
    } else if msg.contains("invalid type") || msg.contains("expected") {
        "; see configs/axis_x.toml for the expected form"
    } else {
        ""
    };
    Error::input(path, line, column, format!("{msg}{hint}"))
}

/// 1-based line and column of a byte offset.
pub fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |s| s.chars().count()) + 1;
    (line, col)
}
