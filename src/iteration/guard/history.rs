//! What the guard reads of the run: the sidecars before this trial (their
//! predictions, checked for range) and the previous trials beside it.

use super::*;

/// A sidecar that does not parse as `milc learn` writes it, named with
/// its line and column.
fn not_a_sidecar(path: &Path, e: &serde_json::Error) -> Error {
    Error::input(
        path,
        e.line(),
        e.column(),
        format!("{e}; this sidecar was written by `milc learn`: restore it, or move it away to learn without the divergence guard's prediction check"),
    )
}

/// The largest error figure a sidecar may hold, um: a kilometre, beyond
/// any feed drive's travel; above it the guard's squared limits lose all
/// meaning (1e308 squared is infinite and switched the check off).
pub const MAX_SIDECAR_UM: f64 = 1e9;

/// The sidecar's error figures are RMS and MAX values: finite, `>= 0` and
/// at most [`MAX_SIDECAR_UM`] (issue 23: `predicted.rms_e_z_um = -5` was
/// taken, its square making a limit).
pub(super) fn check_figures(path: &Path, rep: &StepReport) -> Result<()> {
    for (part, f) in [("measured", &rep.measured), ("predicted", &rep.predicted)] {
        for (name, v) in [
            ("rms_e_z_um", f.rms_e_z_um),
            ("max_e_z_um", f.max_e_z_um),
            ("rms_e_c_um", f.rms_e_c_um),
            ("max_e_c_um", f.max_e_c_um),
        ] {
            if !(0.0..=MAX_SIDECAR_UM).contains(&v) {
                return Err(Error::input(
                    path,
                    0,
                    0,
                    format!("{part}.{name} = {v}: an RMS or MAX error is a number of um between 0 and {MAX_SIDECAR_UM:e}; this sidecar was not written so by `milc learn`: restore it, or move it away to learn without the divergence guard's prediction check"),
                ));
            }
        }
    }
    Ok(())
}

/// The played feedforward's sidecar `ff_NN.json`, read and parsed once:
/// the guard takes its prediction (`report`), the constrained solve its
/// warm start and the trend test its guard record (both from `json`, each
/// mapped where it is used).
#[derive(Debug, Clone)]
pub struct PlayedSidecar {
    pub path: PathBuf,
    /// The whole document.
    pub json: serde_json::Value,
    /// The previous update's report; `None` for the sidecar `milc init`
    /// writes beside `ff_00.csv` (`"kind": "init"`: no prediction).
    pub report: Option<StepReport>,
}

/// Read the played feedforward's sidecar (errors name the file, line and
/// column; its error figures are checked for range, [`check_figures`]).
pub fn read_played_sidecar(path: &Path) -> Result<PlayedSidecar> {
    let text = crate::io::read::read_text(path)?;
    let body = text.strip_prefix('\u{feff}').unwrap_or(&text);
    let json: serde_json::Value =
        serde_json::from_str(body).map_err(|e| not_a_sidecar(path, &e))?;
    let report = if json.get("kind").and_then(|k| k.as_str()) == Some("init") {
        None
    } else {
        let rep = StepReport::deserialize(&json).map_err(|e| {
            // A parsed document has no positions: only on this refusal is
            // the text parsed again, for the line and column of the fault.
            match serde_json::from_str::<StepReport>(body) {
                Err(at) => not_a_sidecar(path, &at),
                Ok(_) => not_a_sidecar(path, &e),
            }
        })?;
        check_figures(path, &rep)?;
        Some(rep)
    };
    Ok(PlayedSidecar {
        path: path.to_path_buf(),
        json,
        report,
    })
}

/// The guard reports of the trials before `trial_NN*.csv`, newest first,
/// from the sidecars `ff_NN.json` (trial `NN-1`), `ff_{NN-1}.json`, ...:
/// at most `k`, stopping at the first that is missing, unreadable, `milc
/// init`'s, or of another length of trial (another task). For the trend
/// test and the recent residual levels; a sidecar written before those
/// existed holds no bands and no residual levels, and counts as none.
/// `played`: the sidecar `ff_NN.json`, already read ([`read_played_sidecar`]).
pub fn recent_reports(
    trial: &Path,
    k: usize,
    samples: usize,
    played: Option<&serde_json::Value>,
) -> Vec<GuardReport> {
    let Some((nn, width)) = crate::io::naming::trial_index(trial) else {
        return vec![];
    };
    let dir = crate::io::naming::folder_of(trial);
    let mut out = vec![];
    for i in (1..=nn).rev().take(k) {
        let read;
        let v = match played {
            Some(v) if i == nn => v,
            _ => {
                let side = dir.join(format!("ff_{i:0width$}.json"));
                let Ok(text) = std::fs::read_to_string(&side) else {
                    break;
                };
                let Ok(v) = serde_json::from_str(text.trim_start_matches('\u{feff}')) else {
                    break;
                };
                read = v;
                &read
            }
        };
        if v.get("samples").and_then(|n| n.as_u64()) != Some(samples as u64) {
            break;
        }
        let Some(Ok(g)) = v
            .get("guard")
            .map(|g| serde_json::from_value::<GuardReport>(g.clone()))
        else {
            break;
        };
        out.push(g);
    }
    out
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
    let dir = crate::io::naming::folder_of(trial);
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
