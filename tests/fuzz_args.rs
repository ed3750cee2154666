//! Issue 23's property tests over the numeric arguments that set a size or
//! a written number and over the write plan, 10 000 cases in all (more
//! with `MILC_FUZZ_SCALE`): the excitation (`simulate --excite --period-s
//! --periods --f-min --f-max --amplitude`, 4 000), the export (`--rate
//! --counts --scale --delimiter`, 3 000), the trajectory (`--step-mm
//! --steps --v-max --a-max --jerk --dwell --lead-in --tail`, 1 000) and
//! the write plan (inputs and outputs by every kind of name, 2 000).
//!
//! None may panic or hang: every case runs under a time budget
//! ([`CASE_BUDGET`]) and fails, naming its inputs, when it overruns. The
//! cases are drawn at random on every run (a fixed seed once hid a hang:
//! `--excite prbs --f-max 1e-300` held one bit for usize::MAX samples);
//! `MILC_FUZZ_SEED=<u64>` replays one sequence. Whatever is accepted must
//! be what it claims: a record that fits the memory this process may take,
//! a signal of the asked length within its amplitude, count cells that are
//! 64-bit integers within half a count of the value, rows that split into
//! their columns, a trajectory that is accepted exactly when its true
//! length (between closed-form bounds) fits, outputs written exactly when
//! an independent model of the plan's rules allows them. Library calls on
//! small data: about 10 s in all.

use std::path::{Path, PathBuf};
use std::time::Duration;

use milc::export::{export, ExportSpec};
use milc::io::export::{Column, Layout, Target};
use milc::io::{Feedforward, WritePlan};
use milc::sim::excite::{
    ExcitationKind, ExcitationSpec, MAX_RECORD_SAMPLES, RECORD_BYTES_PER_SAMPLE,
};
use milc::trajectory::{SCurveOptions, MAX_SAMPLES};
use proptest::prelude::*;
use proptest::test_runner::RngSeed;

/// The longest a case may take. The slowest legitimate case here
/// generates at most 4 000 samples of a multisine of at most 2 000 lines
/// (8e6 cosines, well under 0.1 s); a hang never ends. 5 s leaves room for
/// a CI machine whose cores are shared with other test threads.
const CASE_BUDGET: Duration = Duration::from_secs(5);

fn config(n: u32) -> ProptestConfig {
    let scale: u32 = std::env::var("MILC_FUZZ_SCALE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let seed = std::env::var("MILC_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .map_or(RngSeed::Random, RngSeed::Fixed);
    ProptestConfig {
        cases: n * scale,
        failure_persistence: None,
        max_shrink_iters: 100,
        rng_seed: seed,
        ..ProptestConfig::default()
    }
}

/// `f()` on its own thread, waited for at most [`CASE_BUDGET`]: a case
/// that overruns fails (its thread is left behind; the failure ends the
/// test) instead of hanging the test binary.
fn within<T: Send + 'static>(
    what: String,
    f: impl FnOnce() -> T + Send + 'static,
) -> Result<T, TestCaseError> {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    match rx.recv_timeout(CASE_BUDGET) {
        Ok(v) => Ok(v),
        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => Err(TestCaseError::fail(format!(
            "{what}: still running after {CASE_BUDGET:?} (a hang)"
        ))),
        Err(e) => Err(TestCaseError::fail(format!("{what}: panicked ({e})"))),
    }
}

/// Any f64, with the values an attack tries most weighted up.
fn number() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>(),
        prop::sample::select(vec![
            0.0,
            -0.0,
            1e-300,
            1e-20,
            1e300,
            f64::MAX,
            f64::MIN_POSITIVE,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            -1.0,
        ]),
        (-6.0f64..6.0).prop_map(|e| 10f64.powf(e)),
    ]
}

fn count() -> impl Strategy<Value = usize> {
    prop_oneof![
        0usize..20,
        any::<usize>(),
        prop::sample::select(vec![usize::MAX, 100_000_000, 1_000_000]),
    ]
}

fn kind() -> impl Strategy<Value = ExcitationKind> {
    prop::sample::select(vec![
        ExcitationKind::Multisine,
        ExcitationKind::Prbs,
        ExcitationKind::Chirp,
        ExcitationKind::OddOdd,
    ])
}

/// 64 samples at 4 kHz, positions of up to 10 mm, velocities of 100 mm/s.
fn small_ff() -> Feedforward {
    let n = 64;
    let s = |a: f64| {
        (0..n)
            .map(|k| a * (k as f64 * 0.1).sin())
            .collect::<Vec<_>>()
    };
    Feedforward {
        ts: 2.5e-4,
        r_d: s(10.0),
        r: s(10.0),
        u: s(100.0),
    }
}

/// Closed-form bounds on one rest-to-rest step of length `d` under the
/// limits `v`, `a`, `j` (time-optimal jerk-limited motion): at least the
/// longest of `d / v` (velocity only), `2 sqrt(d / a)` (acceleration only)
/// and `4 (d / 2j)^(1/3)` (jerk only, four phases of `tau` with `d = 2 j
/// tau^3`); at most their sum with the acceleration and jerk terms
/// doubled: the acceleration-and-jerk profile takes `2 (v_p / a + a / j)`
/// with `v_p / a <= sqrt(d / a)` and `a / j <= (d / 2j)^(1/3)`, and a
/// velocity limit adds at most the cruise `d / v`.
fn step_bounds(d: f64, v: f64, a: f64, j: f64) -> (f64, f64) {
    let (tv, ta, tj) = (d / v, 2.0 * (d / a).sqrt(), 4.0 * (d / (2.0 * j)).cbrt());
    (tv.max(ta).max(tj), tv + 2.0 * ta + 2.0 * tj)
}

/// The pool of names a write plan case draws from, in a folder holding
/// `in.csv`, `old.csv`, `trial_00.csv`, `TRIAL_05.csv`, a folder `sub/`,
/// `link.csv -> in.csv` and `hard.csv` (a second name of `in.csv`).
const NAMES: [&str; 18] = [
    "new.csv",
    "old.csv",
    "in.csv",
    "./in.csv",
    "sub/../in.csv",
    "link.csv",
    "hard.csv",
    "trial_00.csv",
    "TRIAL_05.csv",
    "Trial_07.csv",
    "sub",
    "sub/",
    ".",
    "..",
    "",
    "missing/x.csv",
    "sub/new.csv",
    "new.json",
];

fn setup(d: &Path) {
    std::fs::write(d.join("in.csv"), "input\n").unwrap();
    std::fs::write(d.join("old.csv"), "old\n").unwrap();
    std::fs::write(d.join("trial_00.csv"), "trial\n").unwrap();
    std::fs::write(d.join("TRIAL_05.csv"), "trial 5\n").unwrap();
    std::fs::create_dir(d.join("sub")).unwrap();
    std::os::unix::fs::symlink("in.csv", d.join("link.csv")).unwrap();
    std::fs::hard_link(d.join("in.csv"), d.join("hard.csv")).unwrap();
}

/// Every entry under `d` (links not followed), with a regular file's bytes.
fn snapshot(d: &Path) -> Vec<(PathBuf, Option<Vec<u8>>)> {
    let mut out = vec![];
    let mut stack = vec![d.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap().flatten() {
            let p = e.path();
            let m = std::fs::symlink_metadata(&p).unwrap();
            if m.is_dir() {
                stack.push(p.clone());
                out.push((p, None));
            } else if m.is_file() {
                out.push((p.clone(), Some(std::fs::read(&p).unwrap())));
            } else {
                out.push((p, None));
            }
        }
    }
    out.sort();
    out
}

/// The plan's rules, modelled independently of `io::output`: why the
/// output `name` (of `names`, as `recording` or not) must be refused with
/// the registered `inputs`, or `None` when it may be written.
fn must_refuse(
    d: &Path,
    name: &str,
    recording: bool,
    names: &[&str],
    inputs: &[&str],
    force: bool,
) -> Option<&'static str> {
    let p = d.join(name);
    let last = Path::new(name).components().next_back();
    if name.is_empty()
        || name.ends_with('/')
        || matches!(
            last,
            None | Some(std::path::Component::CurDir | std::path::Component::ParentDir)
        )
    {
        return Some("names a folder");
    }
    let parent = p.parent().unwrap();
    if !parent.is_dir() {
        return Some("folder missing");
    }
    let key = |n: &str| {
        let q = d.join(n);
        let f = q.parent()?.canonicalize().ok()?;
        Some(f.join(q.file_name()?))
    };
    if names.iter().filter(|n| key(n) == key(name)).count() > 1 {
        return Some("named twice");
    }
    if !recording
        && Path::new(name).file_name().is_some_and(|f| {
            f.to_string_lossy()
                .to_ascii_lowercase()
                .starts_with("trial_")
        })
    {
        return Some("a trial name");
    }
    use std::os::unix::fs::MetadataExt;
    let ino = |q: &Path| std::fs::metadata(q).ok().map(|m| (m.dev(), m.ino()));
    for i in inputs {
        let ip = d.join(i);
        let same_path = ip.canonicalize().ok().is_some()
            && (ip.canonicalize().ok() == key(name)
                || ip.canonicalize().ok() == p.canonicalize().ok());
        // An input that does not exist yet is the same file by its name.
        let unborn = ip.canonicalize().is_err() && ip == p;
        if same_path || unborn || (ino(&ip).is_some() && ino(&ip) == ino(&p)) {
            return Some("an input");
        }
    }
    match std::fs::symlink_metadata(&p) {
        Ok(m) if !m.file_type().is_file() => Some("not a regular file"),
        Ok(_) if !force => Some("exists"),
        _ => None,
    }
}

proptest! {
    #![proptest_config(config(4000))]

    /// Excitation sizes: refused or fitting; a small accepted one is the
    /// asked length and within its amplitude.
    #[test]
    fn excitation_arguments_never_panic(
        kind in kind(), period_s in number(), periods in count(),
        f_min in number(), f_max in number(), amplitude in number(),
    ) {
        let fs = 4000.0;
        let spec = ExcitationSpec { kind, amplitude, f_min_hz: f_min, f_max_hz: f_max, period_s, periods };
        if spec.check_size(fs).is_ok() {
            let total = (period_s * fs).round() * periods as f64;
            let avail = milc::law::budget::available_memory();
            prop_assert!(total * RECORD_BYTES_PER_SAMPLE <= 0.5 * avail && total <= MAX_RECORD_SAMPLES);
            // Generate only what is quick to check here (the size bound
            // itself is what keeps the big ones from running).
            if total <= 4_000.0 {
                let x = within(format!("{spec:?}"), move || spec.generate(fs))?;
                if let Ok(x) = x {
                    prop_assert_eq!(x.len() as f64, total);
                    let peak = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                    prop_assert!(peak <= amplitude * (1.0 + 1e-12), "peak {} > {}", peak, amplitude);
                }
            }
        }
    }
}

proptest! {
    #![proptest_config(config(3000))]

    /// Export arguments: an accepted table's count cells are 64-bit
    /// integers within half a count of the value, and every row splits
    /// into its columns at the delimiter.
    #[test]
    fn export_arguments_never_panic(
        q in number(), scale in number(), rate in prop::option::of(number()),
        delim in prop::sample::select(vec![",", ";", "\t", " ", "|", "1", ".", "-", "ab", "e", "", "\n", "é"]),
    ) {
        let ff = small_ff();
        let layout = Layout {
            target: Target::Table,
            columns: vec![Column::K, Column::R, Column::U],
            delimiter: delim.to_string(),
            header: false,
            scale: vec![(Column::U, scale)],
            counts: vec![(Column::R, q)],
        };
        // Rates that would resample to many samples are skipped (slow, not wrong).
        let rate = rate.filter(|r| !(r.abs() > 1e5));
        let spec = ExportSpec { layout, rate_hz: rate };
        let ff2 = ff.clone();
        let got = within(format!("{spec:?}"), move || {
            export(&ff2, Path::new("ff.csv"), &spec).map(|(b, _)| b).ok()
        })?;
        if let Some(bytes) = got {
            let text = String::from_utf8(bytes).unwrap();
            let resampled = rate.is_some_and(|r| (r - 4000.0).abs() > 4e-6);
            for (k, line) in text.lines().enumerate() {
                let cells: Vec<&str> = line.split(delim).collect();
                prop_assert_eq!(cells.len(), 3, "row {}: {:?}", k, line);
                let i: i64 = cells[1].parse().map_err(|e| TestCaseError::fail(format!("{e}: {line}")))?;
                let u: f64 = cells[2].parse().map_err(|e| TestCaseError::fail(format!("{e}: {line}")))?;
                prop_assert!(u.is_finite(), "row {}: {:?}", k, line);
                if !resampled {
                    let err = (i as f64 * q - ff.r[k]).abs();
                    prop_assert!(err <= 0.5 * q * (1.0 + 1e-9) + 1e-12 * ff.r[k].abs(), "row {}: {} counts of {} for {}", k, i, q, ff.r[k]);
                }
            }
        }
    }
}

proptest! {
    #![proptest_config(config(1000))]

    /// Trajectory arguments: accepted exactly when the true length fits.
    /// With every number sane, a trajectory whose upper bound (from
    /// [`step_bounds`]) is under 1e6 samples (a fiftieth of the cap) is accepted, finite,
    /// from rest to rest and within its reach; one whose lower bound is
    /// over twice the cap is refused. Between the two either is right.
    #[test]
    fn trajectory_arguments_never_panic(
        step_mm in number(), steps in prop_oneof![1usize..5, count()],
        v in number(), a in number(), j in number(),
        dwell in number(), lead_in in number(), tail in number(),
    ) {
        let ts = 2.5e-4;
        let o = SCurveOptions { step_mm, steps, v_max: v, a_max: a, jerk: j, dwell_s: dwell, lead_in_s: lead_in, tail_s: tail };
        let d = step_mm.abs();
        let sane = [v, a, j].iter().all(|x| x.is_finite() && *x > 0.0)
            && [dwell, lead_in, tail].iter().all(|x| x.is_finite() && *x >= 0.0)
            && d.is_finite() && d >= milc::trajectory::MIN_STEP_MM
            && steps >= 1 && steps as f64 * d <= 1e3;
        let (lo, hi) = step_bounds(d, v, a, j);
        let moves = 2.0 * steps as f64;
        let rest = lead_in + tail + (moves - 1.0) * dwell;
        let cap = MAX_SAMPLES as f64 * ts;
        // A sane trajectory of millions of samples is slow to make, not
        // wrong: only those up to 1e6 samples and those surely too long run.
        if sane && rest + moves * lo > 1e6 * ts && rest + moves * lo <= 2.0 * cap {
            return Ok(());
        }
        let got = within(format!("{o:?}"), move || o.sample(ts))?;
        if sane {
            if rest + moves * hi < 1e6 * ts {
                let r = got.map_err(|e| TestCaseError::fail(format!("refused a trajectory of at most {} s: {e}", rest + moves * hi)))?;
                let reach = steps as f64 * d;
                prop_assert!(r.iter().all(|x| x.is_finite() && x.abs() <= reach * (1.0 + 1e-9) + 1e-12));
                prop_assert!(r[0] == 0.0 && r.last().unwrap().abs() <= 1e-9 * reach, "ends at {}", r.last().unwrap());
                prop_assert!(r.len() as f64 * ts >= rest + moves * lo - 2.0 * ts);
            } else if rest + moves * lo > 2.0 * cap {
                prop_assert!(got.is_err());
            }
        } else if let Ok(r) = got {
            prop_assert!(r.iter().all(|x| x.is_finite()));
        }
    }
}

proptest! {
    #![proptest_config(config(2000))]

    /// The write plan over every kind of name: a commit succeeds exactly
    /// when the plan's rules (modelled in [`must_refuse`]) allow every
    /// output, then writes exactly the outputs' bytes and nothing else; a
    /// refusal leaves the folder byte for byte as it was, lock and
    /// temporaries included.
    #[test]
    fn the_write_plan_writes_exactly_what_its_rules_allow(
        force in any::<bool>(),
        inputs in prop::collection::vec(prop::sample::select(NAMES.to_vec()), 0..3),
        outputs in prop::collection::vec((prop::sample::select(NAMES.to_vec()), any::<bool>()), 1..4),
    ) {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().to_path_buf();
        setup(&d);
        let before = snapshot(&d);
        let names: Vec<&str> = outputs.iter().map(|o| o.0).collect();
        let expected: Vec<Option<&str>> = outputs
            .iter()
            .map(|(n, rec)| must_refuse(&d, n, *rec, &names, &inputs, force))
            .collect();
        let contents: Vec<Vec<u8>> = (0..outputs.len()).map(|i| format!("out {i}\n").into_bytes()).collect();
        let (d2, ins, outs, cs) = (d.clone(), inputs.clone(), outputs.clone(), contents.clone());
        let r = within(format!("inputs {inputs:?} outputs {outputs:?} force {force}"), move || {
            let mut plan = WritePlan::new(force);
            for i in &ins {
                plan.input(d2.join(i));
            }
            for (n, rec) in &outs {
                if *rec { plan.recording(d2.join(n)); } else { plan.output(d2.join(n)); }
            }
            plan.check()?;
            let refs: Vec<&[u8]> = cs.iter().map(|c| c.as_slice()).collect();
            plan.commit(&refs)
        })?;
        let after = snapshot(&d);
        match r {
            Ok(()) => {
                prop_assert!(expected.iter().all(|e| e.is_none()), "written although {:?}", expected);
                let written: Vec<PathBuf> = outputs.iter().map(|(n, _)| d.join(n).parent().unwrap().canonicalize().unwrap().join(Path::new(n).file_name().unwrap())).collect();
                for (k, w) in written.iter().enumerate() {
                    prop_assert_eq!(std::fs::read(w).unwrap(), contents[k].clone());
                }
                // Everything else as it was.
                let canon = |p: &PathBuf| p.parent().unwrap().canonicalize().unwrap().join(p.file_name().unwrap());
                let rest = |s: &[(PathBuf, Option<Vec<u8>>)]| s.iter().filter(|(p, _)| !written.contains(&canon(p))).cloned().collect::<Vec<_>>();
                prop_assert_eq!(rest(&before), rest(&after));
            }
            Err(e) => {
                prop_assert!(expected.iter().any(|x| x.is_some()), "refused although the rules allow it: {}", e);
                prop_assert_eq!(e.exit_code(), 2, "{}", e);
                prop_assert_eq!(&before, &after, "a refusal changed the folder: {}", e);
            }
        }
    }
}
