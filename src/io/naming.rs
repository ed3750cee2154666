//! Iteration file names: `trial_NN.csv` -> `ff_{NN+1}.csv` (SPEC "Files").
//! `NN` has two or more digits; the next name keeps the width. A letter
//! suffix (`trial_03a.csv`, `trial_03b.csv`: repeated trials of one
//! iteration) is allowed and dropped.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// The iteration index and digit width of `trial_NN[suffix].csv`, if the name has that form.
pub fn trial_index(path: &Path) -> Option<(u32, usize)> {
    let stem = path.file_stem()?.to_str()?;
    let rest = stem.strip_prefix("trial_")?;
    let digits: String = rest.chars().take_while(|c| c.is_ascii_digit()).collect();
    let suffix = &rest[digits.len()..];
    if digits.len() < 2 || !suffix.chars().all(|c| c.is_ascii_alphabetic()) {
        return None;
    }
    Some((digits.parse().ok()?, digits.len()))
}

/// The iteration index of `ff_NN.csv` (two or more digits), if the name has that form.
pub fn ff_index(path: &Path) -> Option<u32> {
    let digits = path.file_stem()?.to_str()?.strip_prefix("ff_")?;
    if digits.len() < 2 || !digits.chars().all(|c| c.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// `ff_{NN+1}.csv` beside `trial_NN.csv` (None for a name that is no
/// trial's, or whose NN is the last index: the next one does not wrap to 0).
pub fn next_ff_path(trial: &Path) -> Option<(PathBuf, u32)> {
    let (nn, width) = trial_index(trial)?;
    let next = nn.checked_add(1)?;
    let name = format!("ff_{next:0width$}.csv");
    Some((trial.with_file_name(name), next))
}

/// The iteration after `trial_NN[x].csv`'s, refused when it would wrap
/// (`trial_4294967295.csv` once learned into `ff_0000000000.csv`, issue 15).
pub fn next_iteration(trial: &Path) -> crate::error::Result<Option<u32>> {
    match trial_index(trial) {
        None => Ok(None),
        Some((nn, _)) => nn.checked_add(1).map(Some).ok_or_else(|| {
            crate::error::Error::Usage(format!(
                "{}: iteration {nn} is the last index milc numbers; start a new run (milc init) with trial_00.csv",
                trial.display()
            ))
        }),
    }
}

/// The sidecar `ff_NN.json` of `ff_NN.csv`.
pub fn sidecar_path(ff: &Path) -> PathBuf {
    ff.with_extension("json")
}

/// True for a file name that is a recorded trial (never written by `learn`).
/// In any case (`TRIAL_05.csv`): on a case-insensitive file system (macOS,
/// Windows, a FAT stick) that name is the recorded trial (issue 23).
pub fn is_trial_name(path: &Path) -> bool {
    path.file_name().is_some_and(|n| {
        n.to_string_lossy()
            .get(..6)
            .is_some_and(|p| p.eq_ignore_ascii_case("trial_"))
    })
}

/// A `--plot` path: milc draws SVG only. `folder_ok`: a name without an
/// extension is a folder of figures (`report --plot DIR`). Another
/// extension (`.png`, `.pdf`) is refused rather than filled with SVG text.
pub fn check_plot_path(path: &Path, folder_ok: bool) -> Result<()> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("svg") => Ok(()),
        None if folder_ok => Ok(()),
        Some(e) => Err(Error::Usage(format!(
            "{}: milc draws SVG figures, not .{e}; name the file *.svg{}",
            path.display(),
            if folder_ok {
                " (or a folder, for one SVG per figure)"
            } else {
                ""
            }
        ))),
        None => Err(Error::Usage(format!(
            "{}: name the figure *.svg (milc draws SVG)",
            path.display()
        ))),
    }
}

/// The folder a file lies in (`.` for a bare name).
pub fn folder_of(file: &Path) -> &Path {
    match file.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// Same file (by canonical path when both exist).
pub fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}

/// The run's files a learning step from `trial` reads (issue 23): the
/// feedforwards and sidecars `ff_MM.csv` / `ff_MM.json` beside it with
/// `MM <= NN` (the played pair, the guard's history). They are inputs of
/// the step, never its outputs: `--out ff_02.bak` once replaced the played
/// `ff_02.json` the guard had just read.
pub fn run_history(trial: &Path) -> Vec<PathBuf> {
    let Some((nn, _)) = trial_index(trial) else {
        return vec![];
    };
    let Ok(rd) = std::fs::read_dir(folder_of(trial)) else {
        return vec![];
    };
    let mut v: Vec<PathBuf> = rd
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.extension().is_some_and(|e| e == "csv" || e == "json")
                && ff_index(p).is_some_and(|mm| mm <= nn)
        })
        .map(|p| match trial.parent() {
            Some(d) => d.join(p.file_name().unwrap_or_default()),
            None => p,
        })
        .collect();
    v.sort();
    v
}

/// The outputs of a learning step: the feedforward (`out`, else
/// `ff_{NN+1}.csv` beside `first`), its sidecar, and the iteration index of
/// the feedforward. Refused (bad usage): a name that is no trial_NN.csv
/// without `out`, a trial name as output, a sidecar that would be the
/// feedforward, an output that is one of `inputs`, or an existing output
/// without `force`.
pub fn learn_outputs(
    first: &Path,
    out: Option<&Path>,
    inputs: &[&Path],
    force: bool,
) -> Result<(PathBuf, PathBuf, Option<u32>)> {
    let next = next_iteration(first)?;
    let (out, iteration) = match (out, next_ff_path(first)) {
        (Some(o), _) => (o.to_path_buf(), next),
        (None, Some((p, nn))) => (p, Some(nn)),
        (None, None) => {
            return Err(Error::Usage(format!(
                "{}: cannot name the output: the trial is not called trial_NN.csv; pass --out",
                first.display()
            )))
        }
    };
    let side = sidecar_path(&out);
    if is_trial_name(&out) || is_trial_name(&side) {
        return Err(Error::Usage(format!(
            "{}: refusing to write a feedforward over a trial_*.csv name (recorded trials are never written)",
            out.display()
        )));
    }
    if side == out {
        return Err(Error::Usage(format!(
            "{}: the feedforward and its sidecar would be the same file; name the output *.csv",
            out.display()
        )));
    }
    for inp in inputs {
        if same_file(inp, &out) || same_file(inp, &side) {
            return Err(Error::Usage(format!(
                "{}: is an input of this run; milc does not write over its inputs, choose another --out",
                out.display()
            )));
        }
    }
    // Existing outputs (and --overwrite) are the write plan's to check
    // (io::output): under the folder lock, after a dead run's torn pair
    // has been undone.
    let _ = force;
    Ok((out, side, iteration))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        assert_eq!(trial_index(Path::new("a/trial_03.csv")), Some((3, 2)));
        assert_eq!(trial_index(Path::new("trial_003b.csv")), Some((3, 3)));
        assert_eq!(trial_index(Path::new("trial_3.csv")), None);
        assert_eq!(trial_index(Path::new("ff_03.csv")), None);
        assert_eq!(ff_index(Path::new("run/ff_07.csv")), Some(7));
        assert_eq!(ff_index(Path::new("ff_7.csv")), None);
        assert_eq!(ff_index(Path::new("ff_07b.csv")), None);
        assert_eq!(
            next_ff_path(Path::new("t/trial_09.csv")).unwrap().0,
            PathBuf::from("t/ff_10.csv")
        );
        assert_eq!(
            next_ff_path(Path::new("trial_99.csv")).unwrap().0,
            PathBuf::from("ff_100.csv")
        );
    }
}
