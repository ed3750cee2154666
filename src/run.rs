//! The run folder: one learning run of one axis on one reference, as
//! `milc init` lays it out and `learn`, `simulate` and `report` find it.
//!
//! ```text
//! run/axis.toml      the axis configuration the run started with (a copy)
//! run/ff_00.csv      the first feedforward; ff_00.json its sidecar
//!                    (the config's digest, the inverse's accuracy)
//! run/trial_NN.csv   recorded on the machine
//! run/ff_NN.csv      learned; ff_NN.json its sidecar (prediction, findings)
//! ```
//!
//! A run folder knows its axis: without `--config`, commands read
//! `axis.toml` there, and refuse it when its digest differs from the one
//! the run started with (the axis changed under the run).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::config::AxisConfig;
use crate::error::{Error, Result};
use crate::ilc::guard::GuardConfig;
use crate::ilc::limits::Limits;
use crate::ilc::Method;

/// The run folder's own copy of the axis configuration, written by
/// `milc init` beside `ff_00.csv`: a run folder knows its axis, so that
/// `milc learn trial_NN.csv` needs no `--config`.
pub const RUN_CONFIG: &str = "axis.toml";

/// The sidecar `milc init` writes beside `ff_00.csv` (`ff_00.json`): what
/// the run started with. It has no prediction (`ff_00` is not learned).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InitSidecar {
    /// `milc` and its version.
    pub tool: String,
    /// Always `"init"`: tells this sidecar from a learning step's.
    pub kind: String,
    /// The method `ff_00` was formed for.
    pub method: Method,
    /// Number of samples `N`.
    pub samples: usize,
    /// Sample period, s.
    pub ts: f64,
    /// The run's configuration, relative to the run folder.
    pub config: String,
    /// [`AxisConfig::digest`] of that configuration: a later `learn` with
    /// another digest is refused (the run's axis changed under it).
    pub config_digest: String,
    /// The reference `r_d` came from.
    pub reference: String,
    /// `RMS(P_z r_0 - r_d)`, um: how well `r_0` inverts `P_z` (SPEC asks
    /// <= 1e-6 of the span).
    pub inverse_rms_um: f64,
}

/// Where a command's configuration came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConfigSource {
    /// `--config` on the command line.
    Given,
    /// The run folder's `axis.toml` (no `--config` given).
    RunFolder,
}

/// A configuration as a command resolved it.
#[derive(Debug, Clone)]
pub struct ResolvedConfig {
    pub config: AxisConfig,
    pub path: PathBuf,
    /// The file's text, for refusals that point at the line of a key.
    pub text: String,
    pub source: ConfigSource,
    /// The run's starting digest differs (only with `--force` or `--config`).
    pub changed_within_run: bool,
}

pub use crate::io::naming::folder_of;

/// The digest a run folder started with: `ff_00.json`'s `config_digest`
/// (written by `milc init`), else that of the lowest-numbered learning
/// sidecar that records one.
pub fn run_start_digest(folder: &Path) -> Option<(PathBuf, String)> {
    let mut sidecars: Vec<PathBuf> = std::fs::read_dir(folder)
        .ok()?
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.extension().is_some_and(|e| e == "json")
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("ff_"))
        })
        .collect();
    sidecars.sort();
    sidecars.into_iter().find_map(|p| {
        let text = std::fs::read_to_string(&p).ok()?;
        let v: serde_json::Value = serde_json::from_str(&text).ok()?;
        let d = v.get("config_digest")?.as_str()?.to_string();
        Some((p, d))
    })
}

/// Resolve a command's configuration: `given` (`--config`) when present,
/// else the run folder's [`RUN_CONFIG`]. A configuration whose digest
/// differs from the one the run started with is refused (exit 2), unless
/// `force`; with `--config` it is the user's explicit choice and only
/// flagged (`changed_within_run`).
pub fn resolve(given: Option<&Path>, run_folder: &Path, force: bool) -> Result<ResolvedConfig> {
    let (path, source) = match given {
        Some(p) => (p.to_path_buf(), ConfigSource::Given),
        None => {
            let p = run_folder.join(RUN_CONFIG);
            if !p.is_file() {
                return Err(Error::Usage(format!(
                    "{}: no {RUN_CONFIG} in this run folder (milc init writes it); pass --config axis.toml",
                    run_folder.display()
                )));
            }
            (p, ConfigSource::RunFolder)
        }
    };
    let text = crate::io::read::read_text(&path)?;
    let config = AxisConfig::parse(&text, &path)?;
    let mut changed = false;
    if let Some((sidecar, start)) = run_start_digest(run_folder) {
        if start != config.digest() {
            changed = true;
            if source == ConfigSource::RunFolder && !force {
                return Err(Error::Usage(format!(
                    "{}: the run's configuration changed since the run started \
                     (digest {} now, {} in {}): learning across a changed axis mixes two models. \
                     Start a new run with milc init, restore the file, or pass --force to go on with the edited one",
                    path.display(),
                    config.digest(),
                    start,
                    sidecar.display()
                )));
            }
        }
    }
    Ok(ResolvedConfig {
        config,
        path,
        text,
        source,
        changed_within_run: changed,
    })
}

impl ResolvedConfig {
    /// The settings of a learning iteration from this configuration: the
    /// model of its `[learning]` method, its `[limits]` and `[guard]`, and
    /// `H_M` as the alignment's predictor; `method` and `solver` override
    /// the config's (the digest stays the file's).
    pub fn learning_settings(
        &self,
        method: Option<Method>,
        solver: Option<crate::ilc::SolverKind>,
        align: bool,
        force: bool,
    ) -> Result<crate::ilc::iteration::Settings> {
        let mut cfg = self.config.clone();
        cfg.learning.method = method.unwrap_or(cfg.learning.method);
        cfg.learning.solver = solver.unwrap_or(cfg.learning.solver);
        let cfg = &cfg;
        let (blocks, model) = cfg.learning_model(&self.path, cfg.learning.method)?;
        Ok(crate::ilc::iteration::Settings {
            model,
            solver: cfg.learning.solver,
            limits: Limits::from_table(cfg.limits.as_ref(), &self.path)?
                .through_position_loop(cfg.controller.kpp),
            guard: GuardConfig::from_table(cfg.guard.as_ref(), &self.path)?,
            predictor: Some(crate::ilc::model::milc_model(&blocks)?),
            align,
            force,
            source: self.path.clone(),
            source_text: Some(self.text.clone()),
            config_digest: Some(cfg.digest()),
            trace: cfg.trace.clone(),
            bandwidth_hz: blocks.position_bandwidth_hz().ok(),
            tau_model: Some(crate::ilc::constrained::tau_model(
                cfg.learning.method,
                &blocks,
            )?),
        })
    }
}

/// A run as `milc init` starts it: the first feedforward, its sidecar and
/// the configuration's text to copy into the run folder.
#[derive(Debug, Clone)]
pub struct RunStart {
    pub ff: crate::io::Feedforward,
    pub sidecar: InitSidecar,
    /// The configuration file's text, copied byte for byte to `axis.toml`.
    pub config_text: String,
}

impl RunStart {
    /// The sidecar's JSON text (pretty, with a final newline).
    pub fn sidecar_json(&self) -> Vec<u8> {
        let mut v = serde_json::to_vec_pretty(&self.sidecar).expect("the sidecar serialises");
        v.push(b'\n');
        v
    }
}

/// Start a run: `ff_00` for `reference` (`u_0 = 0`; DILC `r_0 = r_d`; MILC
/// `r_0 = P_z^{-1} r_d`, Section 4.1 Step 1), with the configuration's
/// digest and the inverse's accuracy in its sidecar. `method` overrides the
/// config's.
pub fn start(cfg_path: &Path, method: Option<Method>, reference_path: &Path) -> Result<RunStart> {
    let config_text = crate::io::read::read_text(cfg_path)?;
    let cfg = AxisConfig::parse(&config_text, cfg_path)?;
    let digest = cfg.digest();
    let method = method.unwrap_or(cfg.learning.method);
    let reference = crate::io::Reference::read(reference_path, Some(cfg.ts()))?;
    let (blocks, _) = cfg.learning_model(cfg_path, method)?;
    crate::ilc::inverse::check_reference_rest(&reference.r_d, cfg.ts(), reference_path)?;
    let mut ff = crate::ilc::inverse::initial_feedforward(method, &blocks, &reference)?;
    crate::ilc::inverse::check_initial_feedforward(&blocks.pz_tf, &ff, reference_path)?;
    if method == Method::Milc {
        crate::ilc::inverse::check_inverse_accuracy(&blocks, &ff, reference_path)?;
    }
    // `[limits]` hold for the first trial as for every other: a refusal
    // points at the key's line, `on_limit = "clip"` clips.
    Limits::from_table(cfg.limits.as_ref(), cfg_path)?
        .through_position_loop(cfg.controller.kpp)
        .enforce(&mut ff, cfg_path)
        .map_err(|e| crate::io::config::with_line(e, &config_text))?;
    let inverse_rms_um = crate::ilc::inverse::inverse_residual_rms_um(&blocks, &ff);
    Ok(RunStart {
        sidecar: InitSidecar {
            tool: format!("milc {}", env!("CARGO_PKG_VERSION")),
            kind: "init".into(),
            method,
            samples: ff.len(),
            ts: ff.ts,
            config: RUN_CONFIG.into(),
            config_digest: digest,
            reference: reference_path.display().to_string(),
            inverse_rms_um,
        },
        ff,
        config_text,
    })
}

/// The run folder's `axis.toml` may be written: absent, or holding the
/// same configuration (same digest), or `force`.
pub fn check_run_config_slot(folder: &Path, digest: &str, force: bool) -> Result<()> {
    let p = folder.join(RUN_CONFIG);
    if force || !p.exists() {
        return Ok(());
    }
    let text = crate::io::read::read_text(&p)?;
    let theirs = AxisConfig::parse(&text, &p)?.digest();
    if theirs != digest {
        return Err(Error::Usage(format!(
            "{}: this run folder already holds another axis configuration (digest {theirs}, the new one {digest}); \
             start the run in a new folder, or pass --force to replace it",
            p.display()
        )));
    }
    Ok(())
}
