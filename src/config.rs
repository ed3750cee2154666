//! The axis as configured (SPEC "Axis configuration (TOML)"): the sections
//! that each domain owns, composed into one `axis.toml`.
//!
//! Parsed with `deny_unknown_fields`, so that a misspelt key is an error that
//! names the key, not a silently ignored setting. Each section is checked by
//! its own type (`plant::PlantConfig::check`, `law::LearningSection::check`,
//! `limits::Limits`, `iteration::guard::GuardConfig`), so that the rest of
//! milc only ever sees a configuration that makes physical sense. `io`
//! supplies the TOML reading with `file:line:column` errors and knows none
//! of these types.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{num, Error, Result};
use crate::io::config::{parse_toml, with_line};
use crate::iteration::guard::GuardConfig;
use crate::law::model::LearningModel;
use crate::law::{LearningSection, Method};
use crate::limits::Limits;
use crate::plant::{Blocks, ControllerSection, PlantConfig};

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
    pub trace: Option<crate::io::trace::TraceMapping>,
}

/// The sections of an `axis.toml` that describe the machine alone
/// (`[axis]`, `[controller]`, `[plant]`): what `identify` compares with, so
/// that a config without `[learning]` (nothing learnt yet) is accepted. The
/// other sections may be present; they are not read.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MachineConfig {
    pub axis: AxisSection,
    pub controller: ControllerSection,
    pub plant: PlantConfig,
    #[serde(default)]
    pub learning: Option<toml::Table>,
    #[serde(default)]
    pub simulation: Option<toml::Table>,
    #[serde(default)]
    pub limits: Option<toml::Table>,
    #[serde(default)]
    pub guard: Option<toml::Table>,
    /// `[trace]`: `identify` reads its record through it.
    #[serde(default)]
    pub trace: Option<crate::io::trace::TraceMapping>,
}

impl MachineConfig {
    /// Read, parse and check `[axis]`, `[controller]` and `[plant]`.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let cfg: MachineConfig = parse_toml(&text, path)?;
        let rate = cfg.axis.sample_rate_hz;
        if !(rate.is_finite() && (1.0..=1e6).contains(&rate)) {
            return Err(with_line(
                Error::config(
                    path,
                    "axis.sample_rate_hz",
                    format!(
                        "must be a positive finite number between 1 and 1e6 Hz, found {}",
                        num(rate)
                    ),
                ),
                &text,
            ));
        }
        cfg.controller
            .check(path)
            .map_err(|e| with_line(e, &text))?;
        cfg.plant
            .check(path, 1.0 / rate)
            .map_err(|e| with_line(e, &text))?;
        if let Some(t) = &cfg.trace {
            t.check(path).map_err(|e| with_line(e, &text))?;
        }
        Ok(cfg)
    }

    /// Sample period `Ts = 1 / sample_rate_hz`, s.
    pub fn ts(&self) -> f64 {
        1.0 / self.axis.sample_rate_hz
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisSection {
    pub name: String,
    pub sample_rate_hz: f64,
}

impl AxisConfig {
    /// Sample period `Ts = 1 / sample_rate_hz`, s.
    pub fn ts(&self) -> f64 {
        1.0 / self.axis.sample_rate_hz
    }

    /// Read, parse and check a configuration file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = crate::io::read::read_text(path)?;
        Self::parse(&text, path)
    }

    /// Parse and check configuration text; `path` is only used in messages.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let cfg: AxisConfig = parse_toml(text, path)?;
        cfg.check(path).map_err(|e| with_line(e, text))?;
        Ok(cfg)
    }

    /// The checks that a type cannot express, section by section.
    pub fn check(&self, path: &Path) -> Result<()> {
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
        self.controller.check(path)?;
        self.plant.check(path, 1.0 / rate)?;
        self.learning.check(path)?;
        self.learning.check_q_cutoff(path, rate)?;
        if let Some(b) = &self.learning.basis {
            b.check(path, self.learning.method)?;
        }
        // `[limits]` and `[guard]` are parsed by their users; check them here
        // so that a bad key is refused when the config is read, by every command.
        Limits::from_table(self.limits.as_ref(), path)?;
        GuardConfig::from_table(self.guard.as_ref(), path)?;
        if let Some(t) = &self.trace {
            t.check(path)?;
        }
        Ok(())
    }

    /// The discrete blocks of the loop (eqs. 10, 40-42).
    pub fn blocks(&self) -> Result<Blocks> {
        Blocks::from_sections(&self.plant, &self.controller, self.ts())
    }

    /// Form the blocks and the learning model of `method`, and refuse a
    /// configuration whose position loop is unstable (a configuration error:
    /// learning on an unstable loop is meaningless).
    pub fn learning_model(&self, path: &Path, method: Method) -> Result<(Blocks, LearningModel)> {
        let blocks = self
            .blocks()
            .map_err(|e| Error::config(path, "plant", e.to_string()))?;
        let t = blocks.position_loop()?;
        if !t.is_stable() {
            let worst = t.spectral_radius();
            return Err(Error::config(
                path,
                "controller",
                format!(
                    "the closed position loop is unstable (largest pole magnitude {worst:.6}); \
                     lower kpp/kvp/kvi or check the plant"
                ),
            ));
        }
        // An unstable P_z (a fitted table path with a pole outside the unit
        // circle: `identify --orders 5/6,5/6` once wrote one at -8) is not
        // a feed drive: its lifted matrices grow like |p|^N, and the dense
        // checks ran on in an SVD of overflowed numbers (issue 23). Refused
        // here, by name, before any of that.
        let unstable = |what: &str, radius: f64, remedy: &str| {
            Error::config(
                path,
                "plant",
                format!(
                    "{what} is unstable: its largest pole has |p| = {radius:.6} (>= 1); {remedy}"
                ),
            )
        };
        let pz_radius = blocks.pz.spectral_radius();
        if !(pz_radius < 1.0) {
            return Err(unstable(
                "P_z (motor -> table)",
                pz_radius,
                "a table that follows the motor through a spring is stable: refit it with lower orders \
                 (milc identify --orders) or use a two-mass [plant]",
            ));
        }
        let model = LearningModel::new(method, &blocks, &self.learning)?;
        let h_radius = model.h.spectral_radius();
        if !(h_radius < 1.0) {
            let what = format!("the learning model ({})", crate::run::method_name(method));
            return Err(unstable(&what, h_radius, "check [plant] and [controller]"));
        }
        Ok((blocks, model))
    }
}

impl AxisConfig {
    /// The two-mass parameters of the plant, in cmd units (none for a
    /// transfer-function plant).
    pub fn two_mass(&self) -> Option<crate::plant::TwoMassParams> {
        match &self.plant {
            PlantConfig::TwoMass(p) => Some(*p),
            PlantConfig::Physical(p) => Some(p.two_mass()),
            PlantConfig::TransferFunctions { .. } => None,
        }
    }

    /// `[learning.basis]` for `method` on these blocks, if the config has one.
    pub fn basis(
        &self,
        path: &Path,
        method: Method,
        blocks: &Blocks,
    ) -> Result<Option<crate::law::basis::Basis>> {
        let Some(b) = &self.learning.basis else {
            return Ok(None);
        };
        let delay = self.two_mass().map_or(0, |p| p.delay_samples);
        crate::law::basis::Basis::new(b, method, &blocks.cv, self.ts(), delay, path).map(Some)
    }

    /// A digest of the configuration as parsed (not its text: a comment or
    /// the order of keys is no change of the axis). 32 hex digits of SHA-256
    /// over the canonical JSON form. `[trace]` is left out: it describes the
    /// recording tool, not the axis, and a run may switch to trace exports.
    pub fn digest(&self) -> String {
        use sha2::{Digest, Sha256};
        let axis = AxisConfig {
            trace: None,
            ..self.clone()
        };
        let json = serde_json::to_vec(&axis).expect("a parsed configuration serialises");
        let d = Sha256::digest(&json);
        d.iter().take(16).map(|b| format!("{b:02x}")).collect()
    }
}
