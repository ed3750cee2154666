//! `milc report`: the figures of merit of a learning loop, per iteration,
//! as the paper reports them (Section 5.2): RMS and MAX of the table error
//! `e_z = r_d - y_t` and of the motor-side feedback error `e_c = r - y_m`
//! (Figure 9, Table 1), in um, and the RMS of the feedback effort `u_c`
//! (Figure 11), in mm/s (the velocity command the position loop adds).
//!
//! A run is a folder of `trial_NN.csv` (NN two or more digits, the
//! iteration index; files with a letter suffix, repeated trials of one
//! iteration, are averaged into that iteration, as `learn` averages them). Only the needed columns are parsed, files in
//! parallel, so that 100 trials of 4e4 samples take well under 2 s.
//!
//! With several runs, [`Comparison`] puts them side by side in the form of
//! the paper's Table 1: RMS e_z(0), RMS e_c(0), RMS e_z(J), RMS e_c(J),
//! MAX e_z(J), the best of each column marked `*` among the runs that
//! follow the same reference ([`reference`]; a note says so when the runs
//! follow several).
//!
//! Output: one [`export::Formatter`] per `--format` (text, markdown, json,
//! csv) and SVG figures ([`plot`]).

pub mod format;
pub mod plot;
pub mod reading;
pub mod reference;

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::actuator::ActuatorFigures;
use crate::error::{Error, Result};
use crate::io::table::read_csv;
use crate::metrics::{max_abs, rms, UM_PER_MM};

pub use reading::Reading;

/// The figures of one trial (one iteration of one run).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IterationFigures {
    /// The iteration index `j` (the `NN` of `trial_NN.csv`).
    pub iteration: u32,
    /// RMS of the table error `e_z = r_d - y_t`, um.
    pub rms_e_z_um: f64,
    /// Largest |e_z|, um.
    pub max_e_z_um: f64,
    /// RMS of the motor-side feedback error `e_c = r - y_m`, um.
    pub rms_e_c_um: f64,
    /// Largest |e_c|, um.
    pub max_e_c_um: f64,
    /// RMS of the feedback effort `u_c` (position-loop output), mm/s; from
    /// the trial's `u_c` column, else `kpp (r - y_m)` when the config is
    /// known; absent otherwise.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rms_u_c: Option<f64>,
    /// What the trial asked of the actuator ([`crate::actuator`]): RMS, MAX
    /// and RMS above the position loop's bandwidth (known with a
    /// configuration) and above 200 Hz, of the force command `tau` (cmd,
    /// when recorded) and of the feedforward `u` (mm/s); absent for a trial
    /// without a `u` column.
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub actuator: Option<ActuatorFigures>,
    /// The trial file (the first of the repeats, when there are several).
    pub file: String,
    /// Repeated trials of this iteration (`trial_NNa.csv`, `trial_NNb.csv`,
    /// ...), averaged as `milc learn` averages them; empty for one trial.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub repeats: Vec<String>,
    /// Number of samples.
    pub samples: usize,
}

/// All iterations of one run (one folder), in iteration order.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunReport {
    /// The folder, as given on the command line.
    pub dir: String,
    /// One entry per `trial_NN.csv`, sorted by `iteration`.
    pub iterations: Vec<IterationFigures>,
    /// The digest of the first iteration's reference `r_d`
    /// ([`reference::reference_digest`]): runs with the same one follow
    /// the same trajectory and are compared in the Table-1 form.
    pub reference: String,
}

/// The whole report (`--format json` prints this).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// One entry per folder, in command-line order.
    pub runs: Vec<RunReport>,
    /// Table 1 side by side, with two or more runs.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub comparison: Option<Comparison>,
    /// What makes a figure mean less than it seems: repeated trials that
    /// are copies of one (no spread), a reference that changed within a run.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
}

/// One row of the Table-1 comparison.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ComparisonRow {
    /// The run's folder.
    pub dir: String,
    /// The last iteration `J` of the run.
    pub last_iteration: u32,
    /// RMS e_z of iteration 0 (the first in the folder), um.
    pub rms_e_z_0_um: f64,
    /// RMS e_c of iteration 0, um.
    pub rms_e_c_0_um: f64,
    /// RMS e_z of iteration J, um.
    pub rms_e_z_last_um: f64,
    /// RMS e_c of iteration J, um.
    pub rms_e_c_last_um: f64,
    /// MAX e_z of iteration J, um.
    pub max_e_z_last_um: f64,
    /// RMS u_c of iteration J, mm/s (when known).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rms_u_c_last: Option<f64>,
    /// The run's reference group (0, 1, ...: A, B, ... in the tables):
    /// rows are compared only within a group.
    pub reference_group: usize,
}

/// The paper's Table 1 form, the best (smallest) value of each column
/// marked among the runs of one reference.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comparison {
    /// One row per run.
    pub rows: Vec<ComparisonRow>,
    /// For each column (`rms_e_z_0_um`, `rms_e_c_0_um`, `rms_e_z_last_um`,
    /// `rms_e_c_last_um`, `max_e_z_last_um`, `rms_u_c_last`) and each
    /// reference group of two or more runs, the index of the best row.
    pub best: Vec<(String, usize)>,
    /// Set when the runs follow more than one reference: what `best` means then.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

impl Comparison {
    /// The comparison of runs that each have at least one iteration.
    pub fn new(runs: &[RunReport]) -> Option<Self> {
        if runs.len() < 2 || runs.iter().any(|r| r.iterations.is_empty()) {
            return None;
        }
        let group = reference::groups(&runs.iter().map(|r| &r.reference).collect::<Vec<_>>());
        let rows: Vec<ComparisonRow> = runs
            .iter()
            .zip(&group)
            .map(|(r, &reference_group)| {
                let first = &r.iterations[0];
                let last = r.iterations.last().expect("non-empty");
                ComparisonRow {
                    dir: r.dir.clone(),
                    last_iteration: last.iteration,
                    rms_e_z_0_um: first.rms_e_z_um,
                    rms_e_c_0_um: first.rms_e_c_um,
                    rms_e_z_last_um: last.rms_e_z_um,
                    rms_e_c_last_um: last.rms_e_c_um,
                    max_e_z_last_um: last.max_e_z_um,
                    rms_u_c_last: last.rms_u_c,
                    reference_group,
                }
            })
            .collect();
        let mut best = Vec::new();
        let n_groups = group.iter().max().map_or(0, |m| m + 1);
        for (name, f) in Self::columns() {
            for g in 0..n_groups {
                let vals: Vec<(usize, Option<f64>)> = rows
                    .iter()
                    .enumerate()
                    .filter(|(_, r)| r.reference_group == g)
                    .map(|(i, r)| (i, f(r)))
                    .collect();
                if vals.len() > 1 && vals.iter().all(|v| v.1.is_some()) {
                    let i = vals
                        .iter()
                        .min_by(|a, b| a.1.partial_cmp(&b.1).unwrap_or(std::cmp::Ordering::Equal))
                        .map_or(0, |v| v.0);
                    best.push((name.to_string(), i));
                }
            }
        }
        let note = reference::comparison_note(&group);
        Some(Comparison { rows, best, note })
    }

    /// The columns: key and accessor.
    #[allow(clippy::type_complexity)]
    pub fn columns() -> [(&'static str, fn(&ComparisonRow) -> Option<f64>); 6] {
        [
            ("rms_e_z_0_um", |r| Some(r.rms_e_z_0_um)),
            ("rms_e_c_0_um", |r| Some(r.rms_e_c_0_um)),
            ("rms_e_z_last_um", |r| Some(r.rms_e_z_last_um)),
            ("rms_e_c_last_um", |r| Some(r.rms_e_c_last_um)),
            ("max_e_z_last_um", |r| Some(r.max_e_z_last_um)),
            ("rms_u_c_last", |r| r.rms_u_c_last),
        ]
    }

    /// Whether the runs follow more than one reference (the tables then
    /// show each row's group).
    pub fn several_references(&self) -> bool {
        self.rows.iter().any(|r| r.reference_group > 0)
    }

    /// Whether row `i` is the best in column `key`.
    pub fn is_best(&self, key: &str, i: usize) -> bool {
        self.best.iter().any(|(k, j)| k == key && *j == i)
    }
}

/// The trial files of a folder by iteration: `trial_NN.csv`, or repeats of
/// one iteration `trial_NNa.csv`, `trial_NNb.csv`, ... (`io::naming`).
///
/// Two spellings of one iteration (`trial_01.csv` and `trial_001.csv`) are
/// refused: which of them is iteration 1 is a guess, and averaging them as
/// repeats would be wrong if they are not (`learn` names its output by the
/// width, so the two belong to different runs).
pub fn trial_files(dir: &Path) -> Result<Vec<(u32, Vec<PathBuf>)>> {
    if dir.is_file() {
        return Err(Error::Usage(format!(
            "{}: is a file; milc report takes the folders of runs (e.g. `milc report {}`)",
            dir.display(),
            dir.parent()
                .filter(|p| !p.as_os_str().is_empty())
                .map_or(".".to_string(), |p| p.display().to_string())
        )));
    }
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut found = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let path = entry.path();
        if path.extension().and_then(|e| e.to_str()) != Some("csv") {
            continue;
        }
        if let Some((nn, width)) = crate::io::naming::trial_index(&path) {
            found.push((nn, width, path));
        }
    }
    found.sort();
    let mut out: Vec<(u32, Vec<PathBuf>)> = Vec::new();
    let mut widths: Vec<usize> = Vec::new();
    for (nn, width, p) in found {
        match out.last_mut() {
            Some((last, group)) if *last == nn => {
                if widths.last() != Some(&width) {
                    return Err(Error::Usage(format!(
                        "{} and {}: two spellings of iteration {nn}; rename one (each iteration is named with one width of NN)",
                        group[0].display(),
                        p.display()
                    )));
                }
                group.push(p)
            }
            _ => {
                out.push((nn, vec![p]));
                widths.push(width);
            }
        }
    }
    Ok(out)
}

/// The signals of one trial that the figures need, mm (and mm/s).
#[derive(Debug, Clone, PartialEq)]
pub struct TrialSignals {
    pub ts: f64,
    pub r_d: Vec<f64>,
    /// `e_z = r_d - y_t`, mm.
    pub e_z: Vec<f64>,
    /// `e_c = r - y_m`, mm.
    pub e_c: Vec<f64>,
    /// The feedback effort, mm/s, when known.
    pub u_c: Option<Vec<f64>>,
    /// The feedforward played, mm/s, when the trial has the column.
    pub u: Option<Vec<f64>>,
    /// The force command, cmd, when the trial records it.
    pub tau: Option<Vec<f64>>,
}

impl TrialSignals {
    /// Read only the columns needed. `kpp` (from `--config`) fills in `u_c`
    /// when the trial has no `u_c` column: `u_c = kpp (r - y_m)` (eq. 40).
    /// With `[trace]`, the trial is read through it as `learn` reads it.
    pub fn read(path: &Path, reading: &Reading) -> Result<Self> {
        Self::read_played(path, reading).map(|(t, _, _)| t)
    }

    /// [`Self::read`], and the `[r_d, r, u]` that were played (repeats of
    /// one iteration must have played the same feedforward), and how the
    /// trace was read (when it was one).
    fn read_played(
        path: &Path,
        reading: &Reading,
    ) -> Result<(Self, [Vec<f64>; 3], Option<crate::io::trace::TraceReport>)> {
        let kpp = reading.kpp;
        if let Some(tr) = &reading.trace {
            let (t, rep) = reading::read_trial(path, tr)?;
            let e_z: Vec<f64> = t.r_d.iter().zip(&t.y_t).map(|(a, b)| a - b).collect();
            let e_c: Vec<f64> = t.r.iter().zip(&t.y_m).map(|(a, b)| a - b).collect();
            let u_c = t
                .u_c
                .or_else(|| kpp.map(|k| e_c.iter().map(|e| k * e).collect()));
            let signals = TrialSignals {
                ts: t.ts,
                r_d: t.r_d.clone(),
                e_z,
                e_c,
                u_c,
                u: Some(t.u.clone()),
                tau: t.tau,
            };
            return Ok((signals, [t.r_d, t.r, t.u], Some(rep)));
        }
        let mut t = read_csv(path, &["t", "r_d", "r", "y_m", "y_t"], &["u_c", "u", "tau"])?;
        let ts = t.check_time(None)?;
        let r_d = t.take("r_d").unwrap_or_default();
        let r = t.take("r").unwrap_or_default();
        let y_m = t.take("y_m").unwrap_or_default();
        let y_t = t.take("y_t").unwrap_or_default();
        let e_z: Vec<f64> = r_d.iter().zip(&y_t).map(|(a, b)| a - b).collect();
        let e_c: Vec<f64> = r.iter().zip(&y_m).map(|(a, b)| a - b).collect();
        let u_c = t
            .take("u_c")
            .or_else(|| kpp.map(|k| e_c.iter().map(|e| k * e).collect()));
        let u = t.take("u");
        let tau = t.take("tau");
        let played = [r_d.clone(), r, u.clone().unwrap_or_default()];
        Ok((
            TrialSignals {
                ts,
                r_d,
                e_z,
                e_c,
                u_c,
                u,
                tau,
            },
            played,
            None,
        ))
    }

    /// The mean of repeated trials of one iteration (same length and time
    /// base; the errors average as the positions do, for one `r_d`, `r`).
    pub fn read_group(paths: &[PathBuf], reading: &Reading) -> Result<Self> {
        Self::read_group_spread(paths, reading).map(|(t, _)| t)
    }

    /// [`Self::read_group`], and whether two or more repeats are all the
    /// same recording (`y_m` and `y_t` equal sample for sample: no two
    /// recordings of a real axis are, their encoder noise differs).
    pub fn read_group_spread(paths: &[PathBuf], reading: &Reading) -> Result<(Self, bool)> {
        let mut it = paths.iter();
        let first = it
            .next()
            .ok_or_else(|| Error::Usage("no trial file".into()))?;
        let (mut acc, played0, _) = Self::read_played(first, reading)?;
        let (e_z0, e_c0) = (acc.e_z.clone(), acc.e_c.clone());
        let mut identical = paths.len() > 1;
        for p in it {
            let (t, played, trace) = Self::read_played(p, reading)?;
            identical &= t.e_z == e_z0 && t.e_c == e_c0;
            if t.e_z.len() == acc.e_z.len() {
                // As `learn` refuses them (io::files::average_trials).
                for (name, a, b) in [
                    ("r_d", &played[0], &played0[0]),
                    ("r", &played[1], &played0[1]),
                    ("u", &played[2], &played0[2]),
                ] {
                    if let Some(k) = crate::io::files::first_mismatch(a, b) {
                        let relocate = |e| match &trace {
                            Some(t) => t.relocate(e),
                            None => e,
                        };
                        return Err(relocate(Error::input(
                            p,
                            crate::io::files::row_line(k),
                            0,
                            format!(
                                "({name}): {} at sample {k} but {} has {}: repeats of one iteration must have played the same feedforward; rename one to another iteration or folder",
                                a[k],
                                first.display(),
                                b[k]
                            ),
                        )));
                    }
                }
            }
            if t.e_z.len() != acc.e_z.len() {
                return Err(Error::Usage(format!(
                    "{} has {} samples, {} has {}: repeats of one iteration must have the same length",
                    p.display(),
                    t.e_z.len(),
                    first.display(),
                    acc.e_z.len()
                )));
            }
            let add = |a: &mut Vec<f64>, b: &[f64]| a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
            add(&mut acc.e_z, &t.e_z);
            add(&mut acc.e_c, &t.e_c);
            acc.u_c = match (acc.u_c.take(), t.u_c) {
                (Some(mut a), Some(b)) => {
                    add(&mut a, &b);
                    Some(a)
                }
                _ => None,
            };
            // `u` is the same in every repeat (checked above); `tau` averages as `learn` averages it.
            acc.tau = match (acc.tau.take(), t.tau) {
                (Some(mut a), Some(b)) => {
                    add(&mut a, &b);
                    Some(a)
                }
                _ => None,
            };
        }
        let k = paths.len() as f64;
        if k > 1.0 {
            let scale = |v: &mut Vec<f64>| v.iter_mut().for_each(|x| *x /= k);
            scale(&mut acc.e_z);
            scale(&mut acc.e_c);
            if let Some(u) = acc.u_c.as_mut() {
                scale(u);
            }
            if let Some(tau) = acc.tau.as_mut() {
                scale(tau);
            }
        }
        Ok((acc, identical))
    }

    /// The figures of this trial; `bandwidth_hz`, the position loop's, is
    /// the band edge of the actuator figures.
    pub fn figures(
        &self,
        iteration: u32,
        file: &Path,
        bandwidth_hz: Option<f64>,
    ) -> IterationFigures {
        IterationFigures {
            iteration,
            rms_e_z_um: rms(&self.e_z) * UM_PER_MM,
            max_e_z_um: max_abs(&self.e_z) * UM_PER_MM,
            rms_e_c_um: rms(&self.e_c) * UM_PER_MM,
            max_e_c_um: max_abs(&self.e_c) * UM_PER_MM,
            rms_u_c: self.u_c.as_deref().map(rms),
            actuator: self
                .u
                .as_deref()
                .map(|u| ActuatorFigures::of(u, self.tau.as_deref(), self.ts, bandwidth_hz)),
            file: file.display().to_string(),
            repeats: vec![],
            samples: self.e_z.len(),
        }
    }
}

/// The report of one folder. Files are read in parallel (one thread per core).
pub fn run_report(dir: &Path, reading: &Reading) -> Result<RunReport> {
    read_run(dir, reading).map(|(r, _)| r)
}

/// [`run_report`], and per iteration its reference digest and whether its
/// repeats are all one recording.
fn read_run(dir: &Path, reading: &Reading) -> Result<(RunReport, Vec<(String, bool)>)> {
    let files = trial_files(dir)?;
    if files.is_empty() {
        return Err(Error::Usage(format!(
            "{}: no trial_NN.csv in this folder (NN: two or more digits)",
            dir.display()
        )));
    }
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(files.len());
    type Read = (IterationFigures, String, bool);
    let mut results: Vec<Option<Result<Read>>> = (0..files.len()).map(|_| None).collect();
    std::thread::scope(|s| {
        let chunk = files.len().div_ceil(threads);
        for (fs, rs) in files.chunks(chunk).zip(results.chunks_mut(chunk)) {
            s.spawn(move || {
                for ((nn, group), slot) in fs.iter().zip(rs.iter_mut()) {
                    *slot = Some(TrialSignals::read_group_spread(group, reading).map(
                        |(t, same)| {
                            let mut f = t.figures(*nn, &group[0], reading.bandwidth_hz);
                            if group.len() > 1 {
                                f.repeats = group.iter().map(|p| p.display().to_string()).collect();
                            }
                            (f, reference::reference_digest(t.ts, &t.r_d), same)
                        },
                    ));
                }
            });
        }
    });
    let read = results
        .into_iter()
        .map(|r| r.expect("every file was read"))
        .collect::<Result<Vec<_>>>()?;
    let reference = read[0].1.clone();
    let (iterations, checks) = read.into_iter().map(|(f, d, s)| (f, (d, s))).unzip();
    let run = RunReport {
        dir: dir.display().to_string(),
        iterations,
        reference,
    };
    Ok((run, checks))
}

/// The warnings of a run read by [`read_run`]: repeats without spread,
/// iterations that follow another reference than the first.
fn run_warnings(run: &RunReport, read: &[(String, bool)]) -> Vec<String> {
    let mut warnings = Vec::new();
    for (it, (digest, same)) in run.iterations.iter().zip(read) {
        if *same {
            warnings.push(format!(
                "{}: iteration {}: its {} repeats ({}) are identical, sample for sample: copies of one recording, not repeats; their average is that one trial, and their spread (the non-repetitive part) says nothing",
                run.dir,
                it.iteration,
                it.repeats.len(),
                it.repeats.join(", ")
            ));
        }
        if *digest != run.reference {
            warnings.push(format!(
                "{}: {} follows another reference r_d than {}: a new task within the run; its figures do not compare with iteration {}'s",
                run.dir, it.file, run.iterations[0].file, run.iterations[0].iteration
            ));
        }
    }
    warnings
}

/// The report of several folders, with the comparison when there are two or more.
pub fn report(dirs: &[PathBuf], reading: &Reading) -> Result<Report> {
    let mut runs = Vec::new();
    let mut warnings = Vec::new();
    for d in dirs {
        let (run, read) = read_run(d, reading)?;
        warnings.extend(run_warnings(&run, &read));
        runs.push(run);
    }
    let comparison = Comparison::new(&runs);
    Ok(Report {
        runs,
        comparison,
        warnings,
    })
}
