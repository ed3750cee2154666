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

pub mod learn;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::config::AxisConfig;
use crate::error::{Error, Result};
use crate::iteration::guard::GuardConfig;
use crate::law::Method;
use crate::limits::Limits;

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
    /// What `milc init` was given on its command line (beyond the files):
    /// part of the run, so that `learn` uses it without being told again.
    #[serde(default)]
    pub command_line: InitCommandLine,
    /// The configuration the run started with, as parsed ([`settings_record`]):
    /// `learn` names the keys that changed since (absent in runs started
    /// before issue 22, which are compared by digest only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub settings: Option<serde_json::Value>,
    /// `init --params`: `ff_00` is `f_0 + Psi theta` of these learned
    /// parameters (`law::basis`), no trial needed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub basis: Option<crate::law::basis::InitBasis>,
}

/// The settings `milc init` was given on its command line.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct InitCommandLine {
    /// `--method`: the run's method whatever a later config says.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub method: Option<Method>,
}

/// A configuration as a sidecar records it: the parsed config (with the
/// run's method) as JSON, so that two records compare key by key.
pub fn settings_record(cfg: &AxisConfig) -> serde_json::Value {
    serde_json::to_value(cfg).expect("a parsed configuration serialises")
}

/// One key whose value differs between two settings records.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SettingChange {
    /// Dotted key, `learning.q_cutoff_hz`, `plant.k_s`.
    pub key: String,
    /// Its value before (None: unset).
    pub before: Option<serde_json::Value>,
    /// Its value now (None: unset).
    pub now: Option<serde_json::Value>,
}

impl SettingChange {
    /// A change of the learning model: the plant, the loop around it, the
    /// sample rate, the method (issue 22). Learning across one mixes two
    /// models. `[learning]`'s weights, cutoff, gain and horizon, `[limits]`,
    /// `[guard]`, `[trace]` and `[simulation]` change how the next step is
    /// learned or checked, not what is learned about: they may change
    /// between trials (the guard and the limits advise exactly that).
    pub fn is_model(&self) -> bool {
        let k = self.key.as_str();
        ["axis.", "controller.", "plant."]
            .iter()
            .any(|p| k.starts_with(p))
            || k == "learning.method"
    }

    /// `key: before -> now`, unset values said as such.
    pub fn describe(&self) -> String {
        let v = |x: &Option<serde_json::Value>| match x {
            None => "(unset)".to_string(),
            Some(v) => v.to_string(),
        };
        format!("{}: {} -> {}", self.key, v(&self.before), v(&self.now))
    }
}

/// The keys whose values differ between two settings records, in key order.
pub fn setting_changes(before: &serde_json::Value, now: &serde_json::Value) -> Vec<SettingChange> {
    use std::collections::BTreeMap;
    fn flatten(v: &serde_json::Value, key: String, out: &mut BTreeMap<String, serde_json::Value>) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, x) in m {
                    let key = if key.is_empty() {
                        k.clone()
                    } else {
                        format!("{key}.{k}")
                    };
                    flatten(x, key, out);
                }
            }
            serde_json::Value::Null => {}
            _ => {
                out.insert(key, v.clone());
            }
        }
    }
    let (mut a, mut b) = (BTreeMap::new(), BTreeMap::new());
    flatten(before, String::new(), &mut a);
    flatten(now, String::new(), &mut b);
    let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    keys.into_iter()
        .filter(|k| a.get(*k) != b.get(*k))
        .map(|k| SettingChange {
            key: k.clone(),
            before: a.get(k).cloned(),
            now: b.get(k).cloned(),
        })
        .collect()
}

/// The run's method and where it is recorded: `ff_00.json` (`milc init`).
pub fn run_method(folder: &Path) -> Option<(Method, PathBuf, bool)> {
    let p = folder.join("ff_00.json");
    let text = std::fs::read_to_string(&p).ok()?;
    let s: InitSidecar = serde_json::from_str(&text).ok()?;
    let from_cli = s.command_line.method.is_some();
    Some((s.method, p, from_cli))
}

/// The settings record a step is compared with: that of the newest
/// sidecar in `folder` (`ff_NN.json`, NN <= `upto` when given) that holds
/// one. A change accepted once (`--accept-changed-model`) is then the
/// run's from there on.
pub fn settings_before(folder: &Path, upto: Option<u32>) -> Option<(PathBuf, serde_json::Value)> {
    let mut sidecars: Vec<(u32, PathBuf)> = std::fs::read_dir(folder)
        .ok()?
        .flatten()
        .map(|e| e.path())
        .filter_map(|p| {
            let n = p.file_name()?.to_str()?;
            let nn: u32 = n.strip_prefix("ff_")?.strip_suffix(".json")?.parse().ok()?;
            upto.is_none_or(|u| nn <= u).then_some((nn, p))
        })
        .collect();
    sidecars.sort();
    sidecars.into_iter().rev().find_map(|(_, p)| {
        let text = std::fs::read_to_string(&p).ok()?;
        let mut v: serde_json::Value = serde_json::from_str(&text).ok()?;
        let s = v.get_mut("settings")?.take();
        s.is_object().then_some((p, s))
    })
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
    /// The run's starting digest differs (only with `--accept-changed-model` or `--config`).
    pub changed_within_run: bool,
    /// The keys that changed since the sidecar named (the run's last
    /// settings record), model keys and settings alike.
    pub changes: Vec<SettingChange>,
    /// The sidecar `changes` are relative to.
    pub compared_with: Option<PathBuf>,
    /// The run's method (`ff_00.json`), where it was recorded, and whether
    /// `milc init` was given it on its command line.
    pub run_method: Option<(Method, PathBuf, bool)>,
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
/// else the run folder's [`RUN_CONFIG`]; compared with the run's last
/// settings record ([`settings_before`] `upto`, the played feedforward's
/// index). A change of the model ([`SettingChange::is_model`]) in the run's
/// own `axis.toml` is refused (exit 2) naming the keys, unless
/// `accept_changed_model`; with `--config` it is the user's explicit choice
/// and only flagged. Other keys may change (issue 22); they are listed in
/// `changes`. A run without settings records (started before issue 22) is
/// compared by digest.
pub fn resolve_upto(
    given: Option<&Path>,
    run_folder: &Path,
    upto: Option<u32>,
    accept_changed_model: bool,
) -> Result<ResolvedConfig> {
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
    let refuse = source == ConfigSource::RunFolder && !accept_changed_model;
    let mut changed = false;
    let mut changes = Vec::new();
    let mut compared_with = None;
    if let Some((sidecar, before)) = settings_before(run_folder, upto) {
        changes = setting_changes(&before, &settings_record(&config));
        let model: Vec<&SettingChange> = changes.iter().filter(|c| c.is_model()).collect();
        changed = !model.is_empty();
        if changed && refuse {
            return Err(Error::Usage(format!(
                "{}: the model changed since {} ({}): learning across a changed model mixes two models. \
                 Start a new run with milc init, restore the keys, or pass --accept-changed-model to go on with the edited model",
                path.display(),
                sidecar.display(),
                model.iter().map(|c| c.describe()).collect::<Vec<_>>().join("; ")
            )));
        }
        compared_with = Some(sidecar);
    } else if let Some((sidecar, start)) = run_start_digest(run_folder) {
        if start != config.digest() {
            changed = true;
            if refuse {
                return Err(Error::Usage(format!(
                    "{}: the run's configuration changed since the run started \
                     (digest {} now, {} in {}; this run predates the key-by-key record, so which keys is not known): \
                     learning across a changed axis mixes two models. \
                     Start a new run with milc init, restore the file, or pass --accept-changed-model to go on with the edited one",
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
        changes,
        compared_with,
        run_method: run_method(run_folder),
    })
}

/// [`resolve_upto`] against the run's newest settings record.
pub fn resolve(
    given: Option<&Path>,
    run_folder: &Path,
    accept_changed_model: bool,
) -> Result<ResolvedConfig> {
    resolve_upto(given, run_folder, None, accept_changed_model)
}

impl ResolvedConfig {
    /// The settings of a learning iteration from this configuration: the
    /// model of its `[learning]` method, its `[limits]` and `[guard]`, and
    /// `H_M` as the alignment's predictor; `solver` overrides the config's
    /// (the digest stays the file's). The method is the run's
    /// ([`Self::method`]). `override_guard`: learn through a guard refusal.
    pub fn learning_settings(
        &self,
        method: Option<Method>,
        solver: Option<crate::law::SolverKind>,
        align: bool,
        override_guard: bool,
    ) -> Result<crate::iteration::Settings> {
        let mut cfg = self.config.clone();
        cfg.learning.method = self.method(method)?;
        cfg.learning.solver = solver.unwrap_or(cfg.learning.solver);
        let cfg = &cfg;
        let (blocks, model) = cfg.learning_model(&self.path, cfg.learning.method)?;
        let basis = cfg.basis(&self.path, cfg.learning.method, &blocks)?;
        Ok(crate::iteration::Settings {
            basis,
            plant: cfg.two_mass(),
            model,
            solver: cfg.learning.solver,
            limits: Limits::from_table(cfg.limits.as_ref(), &self.path)?
                .through_position_loop(cfg.controller.kpp),
            guard: GuardConfig::from_table(cfg.guard.as_ref(), &self.path)?,
            predictor: Some(crate::law::model::milc_model(&blocks)?),
            align,
            override_guard,
            accepted_changed_model: self.changed_within_run
                && self.source == ConfigSource::RunFolder,
            source: self.path.clone(),
            source_text: Some(self.text.clone()),
            config_digest: Some(cfg.digest()),
            trace: cfg.trace.clone(),
            settings: Some(settings_record(cfg)),
            changes: self.changes.clone(),
            compared_with: self.compared_with.clone(),
            bandwidth_hz: blocks.position_bandwidth_hz().ok(),
            tau_model: Some(crate::limits::constrained::tau_model(
                cfg.learning.method,
                &blocks,
            )?),
        })
    }
}

impl ResolvedConfig {
    /// The method to learn with: the run's (`ff_00.json`, what `milc init`
    /// formed `ff_00` for), else the config's. A `--method` other than the
    /// run's is refused (exit 2): a run keeps its method, a new one is
    /// started with `milc init --method`.
    pub fn method(&self, asked: Option<Method>) -> Result<Method> {
        match (&self.run_method, asked) {
            (Some((run, p, _)), Some(m)) if *run != m => Err(Error::Usage(format!(
                "--method {}: this run learns with {} ({} says so: ff_00 was formed for it); \
                 a run keeps its method: start a new run with milc init --method {} to learn with it",
                method_name(m),
                method_name(*run),
                p.display(),
                method_name(m)
            ))),
            (Some((run, _, _)), _) => Ok(*run),
            (None, Some(m)) => Ok(m),
            (None, None) => Ok(self.config.learning.method),
        }
    }
}

/// `milc` / `dilc`, as the command line and the config spell it.
pub fn method_name(m: Method) -> &'static str {
    match m {
        Method::Milc => "milc",
        Method::Dilc => "dilc",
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
    /// The config has no `[limits]`: nothing would stop a gross error (an
    /// encoder offset, a unit slip) from reaching the machine; `init` warns.
    pub no_limits: bool,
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
///
/// With `params` (a sidecar holding learned basis parameters, `init
/// --params`), `ff_00` is instead `f_0 + Psi theta` for this reference
/// (`law::basis`): the feedforward learned on another part program.
pub fn start(
    cfg_path: &Path,
    method: Option<Method>,
    reference_path: &Path,
    params: Option<&Path>,
) -> Result<RunStart> {
    let mut config_text = crate::io::read::read_text(cfg_path)?;
    let mut cfg = AxisConfig::parse(&config_text, cfg_path)?;
    let asked = method;
    let method = method.unwrap_or(cfg.learning.method);
    // The run folder's copy says the run's method: `init --method dilc`
    // on a milc config must not leave a copy that says milc (issue 22).
    if method != cfg.learning.method {
        config_text = with_method(&config_text, cfg_path, method, cfg.learning.method)?;
        cfg = AxisConfig::parse(&config_text, cfg_path)?;
    }
    let digest = cfg.digest();
    let reference = crate::io::Reference::read(reference_path, Some(cfg.ts()))?;
    let (blocks, _) = cfg.learning_model(cfg_path, method)?;
    crate::law::inverse::check_reference_rest(&reference.r_d, cfg.ts(), reference_path)?;
    let (mut ff, basis) = match params {
        None => {
            let ff = crate::law::inverse::initial_feedforward(method, &blocks, &reference)?;
            crate::law::inverse::check_initial_feedforward(&blocks.pz_tf, &ff, reference_path)?;
            if method == Method::Milc {
                crate::law::inverse::check_inverse_accuracy(&blocks, &ff, reference_path)?;
            }
            (ff, None)
        }
        Some(p) => {
            let delay = cfg.two_mass().map_or(0, |t| t.delay_samples);
            let (ff, b) =
                crate::law::basis::from_params(p, method, &blocks.cv, delay, &reference, cfg_path)?;
            (ff, Some(b))
        }
    };
    // `[limits]` hold for the first trial as for every other: a refusal
    // points at the key's line, `on_limit = "clip"` clips.
    Limits::from_table(cfg.limits.as_ref(), cfg_path)?
        .through_position_loop(cfg.controller.kpp)
        .enforce(&mut ff, cfg_path)
        .map_err(|e| crate::io::config::with_line(e, &config_text))?;
    let inverse_rms_um = crate::law::inverse::inverse_residual_rms_um(&blocks, &ff);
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
            command_line: InitCommandLine { method: asked },
            settings: Some(settings_record(&cfg)),
            basis,
        },
        ff,
        no_limits: cfg.limits.is_none(),
        config_text,
    })
}

/// `text` with `[learning] method` set to `method` (comments and layout
/// kept), and a comment saying it was `milc init --method`'s.
fn with_method(text: &str, path: &Path, method: Method, was: Method) -> Result<String> {
    let mut doc: toml_edit::DocumentMut = text
        .parse()
        .map_err(|e| Error::config(path, "learning", format!("cannot edit: {e}")))?;
    let learning = doc
        .entry("learning")
        .or_insert_with(toml_edit::table)
        .as_table_like_mut()
        .ok_or_else(|| Error::config(path, "learning", "is not a table"))?;
    let mut v = toml_edit::Value::from(method_name(method));
    v.decor_mut().set_suffix(format!(
        "  # milc init --method {} (the config said \"{}\")",
        method_name(method),
        method_name(was)
    ));
    learning.insert("method", toml_edit::Item::Value(v));
    Ok(doc.to_string())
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
             start the run in a new folder, or pass --overwrite to replace it",
            p.display()
        )));
    }
    Ok(())
}

/// The run's files after trial `nn`: `ff_MM.csv`, `ff_MM.json` for
/// MM > NN and `trial_MM*.csv` for MM > NN, in name order. Re-learning from
/// trial NN supersedes them (issue 22).
pub fn later_files(folder: &Path, nn: u32) -> Vec<PathBuf> {
    let Ok(rd) = std::fs::read_dir(folder) else {
        return vec![];
    };
    let mut v: Vec<PathBuf> = rd
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_file())
        .filter(|p| {
            let Some(name) = p.file_name().and_then(|n| n.to_str()) else {
                return false;
            };
            let ff = name
                .strip_prefix("ff_")
                .and_then(|r| r.strip_suffix(".csv").or_else(|| r.strip_suffix(".json")))
                .and_then(|d| d.parse::<u32>().ok());
            let trial = crate::io::naming::trial_index(p).map(|(m, _)| m);
            ff.or(trial).is_some_and(|m| m > nn)
        })
        .collect();
    v.sort();
    v
}

/// Whether `out` and `side` already hold this step: the same feedforward
/// bytes, and the sidecar's settings record equal to `settings`.
pub fn already_learned(
    out: &Path,
    side: &Path,
    ff: &[u8],
    settings: Option<&serde_json::Value>,
) -> bool {
    let same_ff = std::fs::read(out).is_ok_and(|b| b == ff);
    let recorded = std::fs::read_to_string(side)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .map(|v| v.get("settings").cloned());
    same_ff && recorded.is_some_and(|r| r.as_ref() == settings)
}

/// The refusal of a step already taken with other settings or data: what
/// differs, and the two ways on (`--relearn`, `--overwrite`).
pub fn relearn_refusal(
    trial: &Path,
    out: &Path,
    side: &Path,
    later: &[PathBuf],
    settings: Option<&serde_json::Value>,
) -> Error {
    let before = std::fs::read_to_string(side)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|mut v| v.get_mut("settings").map(|s| s.take()));
    let what = match (before, settings) {
        (Some(b), Some(now)) => {
            let ch = setting_changes(&b, now);
            if ch.is_empty() {
                "with these settings but another result (the trial or the played feedforward differs)".to_string()
            } else {
                format!(
                    "with other settings ({})",
                    ch.iter()
                        .map(|c| c.describe())
                        .collect::<Vec<_>>()
                        .join("; ")
                )
            }
        }
        _ => "by another step".to_string(),
    };
    let names: Vec<String> = later
        .iter()
        .map(|p| {
            p.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        })
        .collect();
    Error::Usage(format!(
        "{}: already exists, learned from {} {what}. To re-learn from {} with the settings now, pass --relearn: \
         the later files ({}) are moved into a new aside_KK/ folder of the run, never deleted; \
         or --overwrite to replace {} alone",
        out.display(),
        trial.display(),
        trial.display(),
        if names.is_empty() { "none".to_string() } else { names.join(", ") },
        out.display()
    ))
}

/// Move `files` into a new folder `aside_KK` of `folder` (the first free
/// KK from 01), never over anything; on a failure the files already moved
/// are moved back. Returns the folder and the files' old paths.
pub fn move_aside(folder: &Path, files: &[PathBuf]) -> Result<(PathBuf, Vec<PathBuf>)> {
    let mut k = 1;
    let dir = loop {
        let d = folder.join(format!("aside_{k:02}"));
        match std::fs::create_dir(&d) {
            Ok(()) => break d,
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && k < 999 => k += 1,
            Err(e) => return Err(Error::io(&d, e)),
        }
    };
    let mut moved: Vec<(PathBuf, PathBuf)> = Vec::new();
    for f in files {
        let to = dir.join(f.file_name().expect("a file name"));
        if let Err(e) = std::fs::rename(f, &to) {
            for (from, to) in moved.iter().rev() {
                let _ = std::fs::rename(to, from);
            }
            let _ = std::fs::remove_dir(&dir);
            return Err(Error::io(f, e));
        }
        moved.push((f.clone(), to));
    }
    Ok((dir, files.to_vec()))
}

/// Where a run's settings changed: per sidecar `ff_NN.json` (in index
/// order) whose settings record differs from the previous one's, the keys
/// that changed. `milc report` prints it.
pub fn settings_history(folder: &Path) -> Vec<(PathBuf, Vec<SettingChange>)> {
    let Ok(rd) = std::fs::read_dir(folder) else {
        return vec![];
    };
    let mut sidecars: Vec<(u32, PathBuf)> = rd
        .flatten()
        .map(|e| e.path())
        .filter_map(|p| {
            let n = p.file_name()?.to_str()?;
            let nn: u32 = n.strip_prefix("ff_")?.strip_suffix(".json")?.parse().ok()?;
            Some((nn, p))
        })
        .collect();
    sidecars.sort();
    let mut out = Vec::new();
    let mut prev: Option<serde_json::Value> = None;
    for (_, p) in sidecars {
        let Some(s) = std::fs::read_to_string(&p)
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|mut v| v.get_mut("settings").map(|s| s.take()))
            .filter(|s| s.is_object())
        else {
            continue;
        };
        if let Some(b) = &prev {
            let ch = setting_changes(b, &s);
            if !ch.is_empty() {
                out.push((p, ch));
            }
        }
        prev = Some(s);
    }
    out
}
