//! `milc learn trial_NN.csv [trial_NNb.csv ...] (--config C | --model M)`:
//! one norm-optimal update (eq. 29 for MILC, eq. 4 for DILC), writing
//! `ff_{NN+1}.csv` and its sidecar `ff_{NN+1}.json` beside the trial, both
//! or neither.
//!
//! Before the update: every trial is checked against the feedforward that
//! was played (`ff_NN.csv` beside it, when present), delays and encoder
//! offsets are detected (and with `--align` corrected), repeated trials are
//! averaged, and the divergence guard compares the measured error with the
//! previous prediction and the previous trial. After the update the
//! feedforward limits are checked. Any refusal writes nothing.
//!
//! Refusals of a computed result (a feedforward beyond `[limits]`, a
//! tripped divergence guard) exit with status 2, like bad input: nothing
//! failed at run time, and the remedy is a change of the inputs (weights,
//! limits, `on_limit = "clip"`, `--align`, or `--force` for the guard).
//! Status 1 stays reserved for failures of the machine running milc (I/O,
//! numerics), so a script can tell "fix your files or settings" (2) from
//! "something broke" (1).

use std::path::{Path, PathBuf};

use milc::ilc::align::{self, Alignment};
use milc::ilc::guard::{self, GuardConfig, GuardReport};
use milc::ilc::limits::{LimitReport, Limits};
use milc::ilc::step::learn_step;
use milc::ilc::Solver;
use milc::io::files::{average_trials, Averaging};
use milc::io::model_file::ModelFile;
use milc::io::trace::Played;
use milc::io::naming::{is_trial_name, next_ff_path, sidecar_path, trial_index};
use milc::io::{write_all_atomic, Feedforward, Overwrite, Trial};
use milc::lti::StateSpace;
use milc::Error;

use super::common::{load_config, FormatArg, MethodArg, SolverArg};

#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["config", "model"])))]
pub struct Args {
    /// The recorded trial (t, r_d, r, u, y_m, y_t), named trial_NN.csv; several
    /// repeated trials of one iteration (trial_03a.csv trial_03b.csv ...) are averaged.
    #[arg(required = true, num_args = 1..)]
    pub trial: Vec<PathBuf>,
    /// Axis configuration (TOML): the model is formed from it ([limits] and [guard] apply).
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// A model written by `milc build-model` (no [limits]; the guard uses its defaults).
    #[arg(long, short)]
    pub model: Option<PathBuf>,
    /// Override the config's [learning] method (with --config).
    #[arg(long, value_enum)]
    pub method: Option<MethodArg>,
    /// Override the solver.
    #[arg(long, value_enum)]
    pub solver: Option<SolverArg>,
    /// Where to write the next feedforward (default: ff_{NN+1}.csv beside the trial).
    #[arg(long, short)]
    pub out: Option<PathBuf>,
    /// Replace an existing feedforward file, and learn even when the divergence guard trips.
    #[arg(long)]
    pub force: bool,
    /// Correct a detected recording delay, encoder delay and encoder offsets before learning.
    #[arg(long)]
    pub align: bool,
    /// Output format of the summary.
    #[arg(long, value_enum, default_value_t = FormatArg::Text)]
    pub format: FormatArg,
}

/// The sidecar: the step's report (read back by the next run's guard), then
/// what the checks before and after the update found.
#[derive(serde::Serialize)]
struct Sidecar<'a> {
    #[serde(flatten)]
    report: &'a milc::ilc::step::StepReport,
    /// Per trial: detected delays and offsets, and whether they were corrected.
    alignment: &'a [Alignment],
    /// With several trials: their non-repetitive part.
    averaging: Option<&'a Averaging>,
    /// Per trial read through `[trace]`: decimation and how far the start moved.
    #[serde(skip_serializing_if = "<[_]>::is_empty")]
    trace: &'a [milc::io::trace::TraceReport],
    /// The divergence guard's comparisons.
    guard: &'a GuardReport,
    /// The feedforward limits' findings.
    limits: &'a LimitReport,
}

/// The feedforward `ff_NN.csv` played in `trial_NN[x].csv`, if it is beside it.
fn played_ff_path(trial: &Path) -> Option<PathBuf> {
    let (nn, width) = trial_index(trial)?;
    let p = trial.with_file_name(format!("ff_{nn:0width$}.csv"));
    p.is_file().then_some(p)
}

/// A configuration error at the line of its key in the config file (when
/// the config is at hand and the key is in it).
fn at_line(e: Error, config: Option<&Path>) -> Error {
    match config.and_then(|c| std::fs::read_to_string(c).ok()) {
        Some(text) => milc::io::config::with_line(e, &text),
        None => e,
    }
}

/// Same file (by canonical path when both exist).
fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let first = a.trial[0].clone();
    // The model, and with a config its limits, guard and the H_M predictor.
    let (model, kind, limits, guard_cfg, predictor, weights_file, trace_map) = match (&a.config, &a.model) {
        (Some(c), _) => {
            let cfg = load_config(c, a.method, a.solver)?;
            let (blocks, model) = milc::ilc::model::from_config(&cfg, c, cfg.learning.method)?;
            let limits = Limits::from_table(cfg.limits.as_ref(), c)?;
            let guard_cfg = GuardConfig::from_table(cfg.guard.as_ref(), c)?;
            let predictor = milc::ilc::model::milc_model(&blocks)?;
            (
                model,
                cfg.learning.solver,
                limits,
                guard_cfg,
                Some(predictor),
                c.clone(),
                cfg.trace.clone(),
            )
        }
        (None, Some(m)) => {
            if a.method.is_some() {
                return Err(Error::Usage(
                    "--method goes with --config; a model file has its method".into(),
                )
                .into());
            }
            let (model, solver) = ModelFile::load(m)?;
            let predictor: Option<StateSpace> =
                (model.method == milc::io::config::Method::Milc).then(|| model.h.clone());
            let kind = a.solver.map(Into::into).unwrap_or(solver);
            eprintln!(
                "milc: note: {}: a model file has no [limits] or [guard] section: no feedforward limits are checked, the guard uses its defaults; learn with --config to check them",
                m.display()
            );
            (
                model,
                kind,
                Limits::default(),
                GuardConfig::default(),
                predictor,
                m.clone(),
                None,
            )
        }
        (None, None) => unreachable!("clap requires --config or --model"),
    };

    // Names: one iteration, an output that is no input and no recorded trial.
    let iteration_of = |p: &Path| trial_index(p).map(|(nn, _)| nn);
    for p in &a.trial[1..] {
        if iteration_of(p) != iteration_of(&first) || iteration_of(p).is_none() {
            return Err(Error::Usage(format!(
                "{} and {}: trials averaged together must be repeats of one iteration, named trial_NNa.csv, trial_NNb.csv, ...",
                first.display(),
                p.display()
            ))
            .into());
        }
    }
    for (i, p) in a.trial.iter().enumerate() {
        if a.trial[..i].iter().any(|q| same_file(p, q)) {
            return Err(Error::Usage(format!(
                "{}: given twice; each repeated trial counts once in the average",
                p.display()
            ))
            .into());
        }
    }
    let played: Vec<Option<PathBuf>> = a.trial.iter().map(|p| played_ff_path(p)).collect();
    // Read first: a bad input file is reported at its line, whatever else is
    // wrong. Check each trial against what was played, align.
    let mut trials = Vec::with_capacity(a.trial.len());
    let mut alignments: Vec<Alignment> = Vec::new();
    let mut traces = Vec::new();
    for (p, ffp) in a.trial.iter().zip(&played) {
        let ts = model.ts();
        let (t, res, ff) = if let Some(tm) = &trace_map {
            // A trace is cut by the played feedforward: read that first.
            let ff = ffp.as_ref().map(|fp| Feedforward::read(fp, Some(ts))).transpose()?;
            let y_m = ff.as_ref().zip(predictor.as_ref()).and_then(|(f, h)| align::expected_y_m(h, f));
            let played = ff.as_ref().map(|ff| Played { ff, y_m: y_m.as_deref() });
            let (t, res, rep) = milc::io::trace::read_recorded(p, Some(tm), ts, played)?;
            traces.extend(rep);
            (t, res, ff)
        } else {
            // The trial and the feedforward it played are read side by side (two
            // cores; a million-sample trial is ~90 MB of text, its ff ~60 MB).
            let (t, ff) = std::thread::scope(|sc| {
                let ffh = ffp
                    .as_ref()
                    .map(|fp| sc.spawn(move || Feedforward::read(fp, Some(ts))));
                let t = Trial::read_with_resolution(p, Some(ts));
                let ff = ffh.map(|h| h.join().expect("feedforward reader panicked"));
                (t, ff)
            });
            let (t, res) = t?;
            (t, res, ff.transpose()?)
        };
        let (mut al, aligned) = align::analyse(&t, ff.as_ref(), predictor.as_ref());
        let t = if a.align {
            al.applied = true;
            aligned
        } else {
            t
        };
        if let (Some(ff), Some(fp)) = (&ff, ffp) {
            t.check_played_within(p, ff, fp, &res).map_err(|e| {
                if !a.align && al.recording_delay_samples.unwrap_or(0) != 0 {
                    anyhow::Error::new(e).context(format!(
                        "the recording of {} lags the feedforward by {} samples: pass --align to correct it",
                        p.display(),
                        al.recording_delay_samples.unwrap_or(0)
                    ))
                } else {
                    e.into()
                }
            })?;
        }
        if al.found_something() && !a.align {
            eprintln!(
                "milc: warning: {}: {}; pass --align to correct before learning",
                p.display(),
                al.describe()
            );
        }
        alignments.push(al);
        trials.push((p.clone(), t));
    }
    let (out, iteration) = match (&a.out, next_ff_path(&first)) {
        (Some(o), _) => (o.clone(), trial_index(&first).map(|(nn, _)| nn + 1)),
        (None, Some((p, nn))) => (p, Some(nn)),
        (None, None) => {
            return Err(Error::Usage(format!(
                "{}: cannot name the output: the trial is not called trial_NN.csv; pass --out",
                first.display()
            ))
            .into())
        }
    };
    let side = sidecar_path(&out);
    if is_trial_name(&out) || is_trial_name(&side) {
        return Err(Error::Usage(format!(
            "{}: refusing to write a feedforward over a trial_*.csv name (recorded trials are never written)",
            out.display()
        ))
        .into());
    }
    if side == out {
        return Err(Error::Usage(format!(
            "{}: the feedforward and its sidecar would be the same file; name the output *.csv",
            out.display()
        ))
        .into());
    }
    let inputs = a
        .trial
        .iter()
        .chain(played.iter().flatten())
        .chain(std::iter::once(&weights_file));
    for inp in inputs {
        if same_file(inp, &out) || same_file(inp, &side) {
            return Err(Error::Usage(format!(
                "{}: is an input of this run; milc does not write over its inputs, choose another --out",
                out.display()
            ))
            .into());
        }
    }
    if !a.force {
        for p in [&out, &side] {
            if p.exists() {
                return Err(Error::Usage(format!(
                    "{}: already exists; milc does not replace it unless you pass --force",
                    p.display()
                ))
                .into());
            }
        }
    }

    let (trial, averaging): (Trial, Option<Averaging>) = if trials.len() > 1 {
        let (t, av) = average_trials(&trials)?;
        (t, Some(av))
    } else {
        (trials.pop().map(|x| x.1).expect("one trial"), None)
    };

    // The divergence guard.
    let measured_rms = milc::metrics::rms(&trial.e_z()) * milc::metrics::UM_PER_MM;
    // The sidecar of the feedforward played in this trial holds its prediction.
    let prediction = match trial_index(&first) {
        Some((nn, width)) => {
            let prev_side = first.with_file_name(format!("ff_{nn:0width$}.json"));
            if prev_side.is_file() {
                let rep = guard::read_sidecar(&prev_side)?;
                if rep.method != model.method {
                    eprintln!(
                        "milc: warning: {} was computed with {:?}, this update uses {:?}: \
                         pass the same --method (or [learning] method) every iteration of a run",
                        prev_side.display(),
                        rep.method,
                        model.method
                    );
                }
                // A prediction for another length is of another task.
                (rep.samples == trial.len()).then_some((
                    prev_side,
                    rep.predicted.rms_e_z_um,
                    rep.measured.rms_e_z_um,
                ))
            } else {
                None
            }
        }
        None => None,
    };
    let prev_trials = guard::previous_trials(&first);
    let previous = if prev_trials.is_empty() {
        None
    } else {
        // Only a previous trial of the same task (length, r_d) is comparable:
        // after a new `milc init` the error may well grow.
        let mut s = 0.0;
        let mut same_task = true;
        for p in &prev_trials {
            let ff = match (&trace_map, played_ff_path(p)) {
                (Some(_), Some(fp)) => Some(Feedforward::read(&fp, Some(model.ts()))?),
                _ => None,
            };
            let y_m = ff.as_ref().zip(predictor.as_ref()).and_then(|(f, h)| align::expected_y_m(h, f));
            let played = ff.as_ref().map(|ff| Played { ff, y_m: y_m.as_deref() });
            let (t, _, _) =
                milc::io::trace::read_recorded(p, trace_map.as_ref(), model.ts(), played)?;
            same_task &= t.len() == trial.len()
                && milc::io::files::first_mismatch(&t.r_d, &trial.r_d).is_none();
            s += milc::metrics::rms(&t.e_z()) * milc::metrics::UM_PER_MM;
        }
        same_task.then(|| (prev_trials[0].clone(), s / prev_trials.len() as f64))
    };
    // Without the previous trial's file, the sidecar's record of it stands in.
    let previous = previous.or_else(|| prediction.as_ref().map(|(p, _, m)| (p.clone(), *m)));
    let mut guard_report: GuardReport = guard::evaluate(
        &guard_cfg,
        measured_rms,
        prediction.as_ref().map(|(p, v, _)| (p.as_path(), *v)),
        previous.as_ref().map(|(p, v)| (p.as_path(), *v)),
    );
    if guard_report.tripped() {
        if a.force {
            guard_report.overridden = true;
            eprintln!("milc: warning: the divergence guard tripped; learning anyway (--force)");
        } else {
            let e = guard::refusal(&guard_report, &first, &model.weights, &weights_file);
            let e = anyhow::Error::new(at_line(e, a.config.as_deref()));
            // An uncorrected delay or offset also makes the error "grow":
            // say so before the weights are blamed.
            if !a.align && alignments.iter().any(|al| al.found_something()) {
                return Err(e.context(
                    "a recording delay, encoder delay or encoder offset was detected and not corrected: \
                     try --align first; raise the weights only if the guard still trips",
                ));
            }
            return Err(e);
        }
    }

    // The update, then the limits.
    let solver = Solver::new(kind, &model.h, &model.weights, trial.len())?;
    let mut step = learn_step(&model, kind, &solver, &trial)?;
    step.report.iteration = iteration;
    step.report.trials = a.trial.iter().map(|p| p.display().to_string()).collect();
    let limit_report: LimitReport = limits
        .enforce(&mut step.ff, &weights_file)
        .map_err(|e| at_line(e, a.config.as_deref()))?;
    if limit_report.clipped {
        step.report.predicted = milc::ilc::limits::predicted_errors(&model, &trial, &step.ff);
    }

    let sidecar = Sidecar {
        report: &step.report,
        alignment: &alignments,
        trace: &traces,
        averaging: averaging.as_ref(),
        guard: &guard_report,
        limits: &limit_report,
    };
    let json = {
        let mut v = serde_json::to_vec_pretty(&sidecar)?;
        v.push(b'\n');
        v
    };
    let mode = if a.force {
        Overwrite::Allow
    } else {
        Overwrite::Refuse
    };
    // Both or neither: should the second rename fail after the first, a
    // feedforward that did not exist before is taken back.
    let existed = out.exists();
    if let Err(e) = write_all_atomic(&[(&out, &step.ff.to_csv()), (&side, &json)], mode) {
        if !existed && !side.exists() {
            let _ = std::fs::remove_file(&out);
        }
        return Err(e.into());
    }
    match a.format {
        FormatArg::Json => print!("{}", String::from_utf8_lossy(&json)),
        FormatArg::Text => {
            let (m, p) = (&step.report.measured, &step.report.predicted);
            println!(
                "{} ({:?}, {:?}, N = {}): wrote {} and {}",
                a.trial
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(" + "),
                model.method,
                kind,
                trial.len(),
                out.display(),
                side.display()
            );
            if let Some(av) = &averaging {
                println!(
                    "averaged {} trials: non-repetitive RMS e_z {:.4} um, e_c {:.4} um (about {:.4} um left in the average)",
                    av.trials.len(),
                    av.nonrepetitive_rms_e_z_um,
                    av.nonrepetitive_rms_e_c_um,
                    av.averaged_rms_e_z_um
                );
            }
            for (p, al) in a.trial.iter().zip(&alignments) {
                if al.found_something() || a.align {
                    println!(
                        "alignment of {}: {}{}",
                        p.display(),
                        al.describe(),
                        if al.applied { " (corrected)" } else { "" }
                    );
                }
            }
            for t in &traces {
                println!(
                    "trace {}: {} Hz, every {} sample(s) kept; start moved by {} trace samples ({:.6} s, {}), {} cut after the motion",
                    t.file,
                    t.trace_rate_hz,
                    t.decimation,
                    t.start_shift_samples,
                    t.start_shift_s,
                    match &t.matched_on {
                        Some(on) => format!("matching {on}"),
                        None => "by the time column".to_string(),
                    },
                    t.cut_after_samples
                );
            }
            for c in &guard_report.checks {
                println!(
                    "guard: RMS e_z {:.4} um vs {} {:.4} um ({}): ratio {:.3} (limit {})",
                    c.measured_rms_e_z_um,
                    c.against.replace('_', " "),
                    c.reference_rms_e_z_um,
                    c.file,
                    c.ratio,
                    guard_report.factor
                );
            }
            if limit_report.clipped {
                for v in &limit_report.violations {
                    println!(
                        "clipped {} sample(s) to {} = {} (indices {}..={}, worst {:.6e} at index {}, t = {:.6} s)",
                        v.samples, v.key, v.limit, v.first_index, v.last_index, v.worst_value, v.worst_index, v.worst_time_s
                    );
                }
            }
            println!("                 RMS e_z    MAX e_z    RMS e_c    MAX e_c   (um)");
            println!(
                "this trial   {:>10.4} {:>10.4} {:>10.4} {:>10.4}",
                m.rms_e_z_um, m.max_e_z_um, m.rms_e_c_um, m.max_e_c_um
            );
            println!(
                "predicted    {:>10.4} {:>10.4} {:>10.4} {:>10.4}",
                p.rms_e_z_um, p.max_e_z_um, p.rms_e_c_um, p.max_e_c_um
            );
        }
    }
    Ok(())
}
