//! `scripts/bench.sh` runs this (`cargo bench --bench scale`): the speed
//! and memory of `milc learn` at scale, as whole processes, and of the two
//! solvers in process. A benchmark, not a test: it prints figures and
//! ratios and asserts nothing.
//!
//! 1. Trials of N = 4e3, 4e4, 4e5, 1e6 samples (2x2 MILC on
//!    `configs/axis_x.toml`): repeated raised-cosine moves played on the
//!    nominal linear axis (the learning model itself), written as CSV.
//! 2. `target/release/milc learn` on each, under `/usr/bin/time -v`:
//!    wall, user, peak RSS; the log-log slope of wall time against N.
//!    And at N = 1e6 the same with the robustness filter Q on, against off.
//! 3. In process, at N = 1000, 2000 (and 4000 with `--full`): the lifted
//!    solver against the Riccati one, times and the ratio, and the largest
//!    relative difference of the predicted errors.
//! 4. With `--baseline-bin BIN` (`scripts/bench.sh --baseline REV` builds
//!    it): learn of this build with the production law beside BIN, N =
//!    4e3, 4e4, 1e6 (1e7 with `--huge`): median wall, user, peak RSS, the
//!    ratio, and the share of read / checks / update / write in process.
//!    `--n N` runs that size alone (e.g. `--side-only --n 10000000`).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use milc::config::AxisConfig;
use milc::io::Trial;
use milc::law::Solver;
use milc::law::{Method, SolverKind as Kind};

#[path = "bench_moves.rs"]
mod bench_moves;
use bench_moves::moves;

fn make_trial(cfg: &AxisConfig, root: &Path, n: usize) -> (PathBuf, Trial) {
    let (blocks, model) = cfg
        .learning_model(Path::new("configs/axis_x.toml"), Method::Milc)
        .unwrap();
    let ts = cfg.ts();
    let r_d = moves(n, ts);
    let r = milc::law::inverse::inverse_reference(&blocks.pz, &r_d).unwrap();
    let u = vec![0.0; n];
    let y = model.h.forced_response(&[&u, &r]);
    let y_m: Vec<f64> = y[0].iter().zip(&r).map(|(a, b)| a + b).collect();
    let y_t = y[1].clone();
    let trial = Trial {
        ts,
        r_d,
        r,
        u,
        y_m,
        y_t,
        u_c: None,
        tau: None,
    };
    let dir = root.join(format!("n{n}"));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("trial_00.csv");
    std::fs::write(&path, trial.to_csv()).unwrap();
    // The feedforward that was played lies beside its trial, as in a user's
    // folder: `learn` reads it too, to check the trial against it.
    std::fs::write(dir.join("ff_00.csv"), trial.feedforward().to_csv()).unwrap();
    (path, trial)
}

/// `sync(1)`: every dirty page of the files the bench wrote reaches the disk.
fn sync_disk() {
    let _ = Command::new("sync").status();
}

struct Run {
    wall_s: f64,
    user_s: f64,
    rss_mb: f64,
}

fn learn_cmd_with(milc: &Path, trial: &Path, config: &Path) -> Command {
    let mut c = Command::new(milc);
    c.args([
        "learn",
        trial.to_str().unwrap(),
        "--config",
        config.to_str().unwrap(),
        overwrite_flag(milc),
    ]);
    c
}

/// The flag that replaces an existing output: `--overwrite` since issue 22,
/// `--force` in older builds (a baseline such as c7aa274).
fn overwrite_flag(milc: &Path) -> &'static str {
    let help = Command::new(milc)
        .args(["learn", "--help"])
        .output()
        .unwrap();
    if String::from_utf8_lossy(&help.stdout).contains("--overwrite") {
        "--overwrite"
    } else {
        "--force"
    }
}

/// `milc learn` at N = 1e6: the paper's plain update against the
/// production law (`law`: Q in the standard form at 150 Hz, with the
/// noise-aware gain) and against Q on the increment: best of `reps` runs
/// each, interleaved so that the machine's other load hits all alike. The
/// law adds the inverse `r_0 = P_z^{-1} r_d` (one Riccati pass on `P_z`),
/// two zero-phase passes per channel for Q, two for the pass-band error,
/// and one forced response of `H_M` for the prediction.
/// The shipped axis with the production law: Q in the standard form at
/// 150 Hz and the noise-aware gain.
fn write_law_config(root: &Path) -> PathBuf {
    let base = std::fs::read_to_string("configs/axis_x.toml").unwrap();
    let law = root.join("axis_x_law.toml");
    std::fs::create_dir_all(root).unwrap();
    std::fs::write(
        &law,
        base + "q_cutoff_hz = 150.0\nnoise_um = [0.003, 0.014]\naveraging_trials = 20.0\n",
    )
    .unwrap();
    law
}

fn time_q(milc: &Path, trial: &Path, root: &Path, reps: usize) {
    let base = std::fs::read_to_string("configs/axis_x.toml").unwrap();
    let law = write_law_config(root);
    let inc = root.join("axis_x_inc.toml");
    std::fs::write(&inc, base + "q_cutoff_hz = 150.0\nq_form = \"increment\"\n").unwrap();
    let mut best = [f64::INFINITY; 3];
    for _ in 0..reps {
        for (k, cfg) in [
            Path::new("configs/axis_x.toml"),
            law.as_path(),
            inc.as_path(),
        ]
        .into_iter()
        .enumerate()
        {
            let t0 = Instant::now();
            let o = learn_cmd_with(milc, trial, cfg).output().unwrap();
            best[k] = best[k].min(t0.elapsed().as_secs_f64());
            assert!(
                o.status.success(),
                "milc learn failed: {}",
                String::from_utf8_lossy(&o.stderr)
            );
        }
    }
    let [plain, law, inc] = best;
    println!(
        "milc learn, N = 1e6, plain / production law (Q standard 150 Hz + noise-aware gain) / Q on the increment: {plain:.4} / {law:.4} / {inc:.4} s wall (best of {reps}): law {:+.1} % (target <= +10 %), increment {:+.1} %",
        100.0 * (law / plain - 1.0),
        100.0 * (inc / plain - 1.0)
    );
}

/// Instructions of `milc learn` at N = 1e6, plain against the production
/// law, under `valgrind --tool=callgrind` (`scripts/bench.sh
/// --instructions`, ~3 min): a count, repeatable whatever else the machine
/// runs, where wall times on a shared machine move by +-10 %.
fn count_law(milc: &Path, trial: &Path, root: &Path) {
    let count = |cfg: &Path| -> Option<f64> {
        let out = root.join("callgrind.out");
        let o = Command::new("valgrind")
            .args(["--tool=callgrind"])
            .arg(format!("--callgrind-out-file={}", out.display()))
            .arg(milc)
            .arg("learn")
            .arg(trial)
            .arg("--config")
            .arg(cfg)
            .arg("--overwrite")
            .output()
            .ok()?;
        let err = String::from_utf8_lossy(&o.stderr);
        let line = err.lines().find(|l| l.contains("I   refs:"))?;
        line.split(':').nth(1)?.trim().replace(',', "").parse().ok()
    };
    let law = root.join("axis_x_law.toml");
    match (count(Path::new("configs/axis_x.toml")), count(&law)) {
        (Some(p), Some(l)) => println!(
            "milc learn, N = 1e6, instructions (callgrind): plain {:.3e} / production law {:.3e}: law {:+.1} % (target <= +10 %)",
            p,
            l,
            100.0 * (l / p - 1.0)
        ),
        _ => println!("milc learn instructions: valgrind not available"),
    }
}

/// `milc certify` and `milc tune` on the shipped axis's simulated
/// identification record (`simulate --excite multisine --period-s 2`: lines
/// every 0.5 Hz from 2 to 1000 Hz, about 2000 of them -> `identify --frf`),
/// best of `reps` each (issue 21: certify < 0.1 s, tune < 1 s).
fn time_certify_tune(milc: &Path, root: &Path, reps: usize) {
    let rec = root.join("id.csv");
    let frf = root.join("frf.csv");
    let run = |args: &[&std::ffi::OsStr]| {
        let o = Command::new(milc).args(args).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let os = |s: &str| std::ffi::OsString::from(s);
    run(&[
        &os("simulate"),
        &os("-c"),
        &os("configs/axis_x.toml"),
        &os("--excite"),
        &os("multisine"),
        &os("--period-s"),
        &os("2"),
        &os("--overwrite"),
        &os("--out"),
        rec.as_os_str(),
    ]);
    run(&[
        &os("identify"),
        rec.as_os_str(),
        &os("-c"),
        &os("configs/axis_x.toml"),
        &os("--overwrite"),
        &os("--frf"),
        frf.as_os_str(),
    ]);
    let lines = std::fs::read_to_string(&frf).unwrap().lines().count() - 1;
    let best_of = |args: &[&std::ffi::OsStr]| -> Option<f64> {
        let mut best = f64::INFINITY;
        for _ in 0..reps {
            let t0 = Instant::now();
            let o = Command::new(milc).args(args).output().unwrap();
            best = best.min(t0.elapsed().as_secs_f64());
            if !o.status.success() {
                println!(
                    "milc {:?}: failed: {}",
                    args[0],
                    String::from_utf8_lossy(&o.stderr)
                );
                return None;
            }
        }
        Some(best)
    };
    let cfg = os("configs/axis_x.toml");
    let certify = best_of(&[
        &os("certify"),
        &os("-c"),
        &cfg,
        &os("--frf"),
        frf.as_os_str(),
        &os("--format"),
        &os("json"),
    ]);
    let out = root.join("tuned.toml");
    let tune = best_of(&[
        &os("tune"),
        &os("-c"),
        &cfg,
        &os("--overwrite"),
        &os("--frf"),
        frf.as_os_str(),
        &os("--out"),
        out.as_os_str(),
    ]);
    if let (Some(c), Some(t)) = (certify, tune) {
        println!("milc certify / tune, shipped axis, {lines} measured lines, budget 1000 trials: {c:.3} / {t:.3} s wall (best of {reps}; targets < 0.1 / < 1 s)");
    }
}

/// The N = 1e7 trial and what learn wrote beside it (~1.4 GB) are
/// removed once timed: a rerun makes them again (`--keep` keeps them, to
/// profile one learn on them).
fn drop_huge(root: &Path) {
    if std::env::args().any(|a| a == "--keep") {
        return;
    }
    let _ = std::fs::remove_dir_all(root.join("n10000000"));
}

/// `milc learn` against what a careful user would script in numpy
/// (`scripts/bench_numpy.py`, run when `python3` with numpy is found): the
/// dense lifted update at N = 4000 and the same O(N) Riccati recursion as
/// a Python loop at N = 4e4, on the shipped axis's learning model (`milc
/// build-model`), held against the whole `learn` process at those N
/// (`t4000`, `t40000`, s; issue 21: >= 1000x and >= 100x). Without numpy
/// nothing is presented as measured.
fn against_numpy(milc: &Path, root: &Path, t4000: f64, t40000: f64) {
    let has_numpy = Command::new("python3")
        .args(["-c", "import numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_numpy {
        println!("vs numpy: not measured (no python3 with numpy here; `pip install numpy`, then scripts/bench.sh again)");
        return;
    }
    let model = root.join("model_axis_x.json");
    let o = Command::new(milc)
        .args([
            "build-model",
            "-c",
            "configs/axis_x.toml",
            "--overwrite",
            "--samples",
            "10",
            "-o",
        ])
        .arg(&model)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "milc build-model failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let o = Command::new("python3")
        .arg("scripts/bench_numpy.py")
        .arg("--model")
        .arg(&model)
        .args(["--lifted-n", "4000", "--riccati-n", "40000"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    let fig: Option<serde_json::Value> = text
        .lines()
        .last()
        .and_then(|l| serde_json::from_str(l).ok());
    match fig {
        Some(v) if o.status.success() => {
            let (l, r) = (
                v["lifted_s"].as_f64().unwrap_or(f64::NAN),
                v["riccati_s"].as_f64().unwrap_or(f64::NAN),
            );
            println!(
                "vs numpy {} (scripts/bench_numpy.py, measured now; lifted and Riccati scripts agree to {:.1e} at N = {}): dense lifted update {l:.2} s at N = 4000, whole learn {:.0}x faster (target >= 1000x); O(N) recursion in a Python loop {r:.2} s at N = 4e4, whole learn {:.0}x faster (target >= 100x)",
                v["numpy"].as_str().unwrap_or("?"),
                v["check_rel"].as_f64().unwrap_or(f64::NAN),
                v["check_n"],
                l / t4000,
                r / t40000
            );
        }
        _ => println!(
            "vs numpy: not measured (scripts/bench_numpy.py failed: {})",
            String::from_utf8_lossy(&o.stderr)
                .lines()
                .last()
                .unwrap_or("")
        ),
    }
}

/// Wall time: the best of `reps` direct runs (no wrapper), measured here.
/// User time and peak RSS: one run under `/usr/bin/time -v`.
fn time_learn(milc: &Path, trial: &Path, reps: usize) -> Run {
    time_learn_with(milc, trial, Path::new("configs/axis_x.toml"), reps)
}

fn time_learn_with(milc: &Path, trial: &Path, config: &Path, reps: usize) -> Run {
    let mut wall_s = f64::INFINITY;
    for _ in 0..reps {
        let t0 = Instant::now();
        let o = learn_cmd_with(milc, trial, config).output().unwrap();
        wall_s = wall_s.min(t0.elapsed().as_secs_f64());
        assert!(
            o.status.success(),
            "milc learn failed: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let (_, user_s, rss_mb) = timed(&learn_cmd_with(milc, trial, config));
    Run {
        wall_s,
        user_s,
        rss_mb,
    }
}

/// One whole-process figure: the fastest of `reps` runs (wall, and its
/// user time and peak RSS; each run under `/usr/bin/time -v`), and the
/// median wall. On a shared machine the other load only ever adds time, so
/// the fastest run is the one nearest the program's own cost.
struct Figure {
    wall_s: f64,
    user_s: f64,
    rss_mb: f64,
    median_s: f64,
}

fn timed(cmd: &Command) -> (f64, f64, f64) {
    let t0 = Instant::now();
    let o = Command::new("/usr/bin/time")
        .arg("-v")
        .arg(cmd.get_program())
        .args(cmd.get_args())
        .output()
        .expect("/usr/bin/time -v (apt-get install time)");
    let wall = t0.elapsed().as_secs_f64();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{:?} failed: {err}", cmd.get_program());
    let field = |key: &str| -> f64 {
        err.lines()
            .find_map(|l| l.trim().strip_prefix(key).map(|v| v.trim().to_string()))
            .and_then(|v| v.parse().ok())
            .unwrap_or(f64::NAN)
    };
    (
        wall,
        field("User time (seconds):"),
        field("Maximum resident set size (kbytes):") / 1024.0,
    )
}

/// The commands of `cmds` run `reps` times each, interleaved (so that the
/// machine's other load hits all alike); per command its fastest run and
/// median wall.
fn side_by_side(cmds: &[Command], reps: usize) -> Vec<Figure> {
    let mut runs: Vec<Vec<(f64, f64, f64)>> = vec![vec![]; cmds.len()];
    for _ in 0..reps {
        for (k, c) in cmds.iter().enumerate() {
            runs[k].push(timed(c));
        }
    }
    runs.into_iter()
        .map(|mut r| {
            r.sort_by(|a, b| a.0.total_cmp(&b.0));
            Figure {
                wall_s: r[0].0,
                user_s: r[0].1,
                rss_mb: r[0].2,
                median_s: r[r.len() / 2].0,
            }
        })
        .collect()
}

/// Where the wall time of one `learn` goes, in process (the library calls
/// the CLI makes, on the production-law config): reading the trial and its
/// played feedforward; the checks around the update (alignment,
/// plausibility, guard, limits, actuator figures: `iterate`'s wall less the
/// update's); the update itself (`learn_step_after` alone: inverse,
/// Riccati, law, prediction); formatting and writing the pair through the
/// write plan learn uses. Best of
/// `reps`. Shares of wall time, not of CPU: from N = 2000 the guard runs
/// beside the update (`milc::parallel`), so "checks" is what the checks add
/// to the wall, less than what they cost a core.
fn phases(trial: &Path, config: &Path, reps: usize) -> [f64; 4] {
    use milc::iteration::{iterate, read_inputs_for};
    let mut best = [f64::INFINITY; 4];
    let dir = trial.parent().unwrap();
    let rc = milc::run::resolve(Some(config), dir, true).unwrap();
    let s = rc.learning_settings(None, None, false, true).unwrap();
    for _ in 0..reps {
        let t0 = Instant::now();
        let (recorded, history, _) = read_inputs_for(&[trial.to_path_buf()], &s).unwrap();
        let read = t0.elapsed().as_secs_f64();
        let played = recorded[0].trial.clone();
        let t0 = Instant::now();
        let outcome = iterate(&s, recorded, &history, Some(1)).unwrap();
        let iterate_s = t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let solver = Solver::new(s.solver, &s.model.h, &s.model.weights, played.len()).unwrap();
        milc::law::step::learn_step_after(&s.model, s.solver, &solver, &played, None).unwrap();
        let update = t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let out = dir.join("ff_phases.csv");
        let json = dir.join("ff_phases.json");
        let ff = outcome.ff.checked_csv(&out).unwrap();
        // Through learn's own write plan (temporaries, fsyncs, renames).
        milc::io::write_all_atomic(
            &[(&out, &ff), (&json, &outcome.sidecar_json())],
            milc::io::Overwrite::Allow,
        )
        .unwrap();
        let write = t0.elapsed().as_secs_f64();
        let now = [read, (iterate_s - update).max(0.0), update, write];
        for k in 0..4 {
            best[k] = best[k].min(now[k]);
        }
    }
    best
}

/// `--baseline BIN`: `milc learn` of this build (production law, every
/// check) beside the baseline binary (the plain config: an older milc
/// knows no law), N = 4e3, 4e4, 1e6 (and 1e7 with `--huge`), with each
/// phase's share of this build's time.
fn against_baseline(
    cfg: &AxisConfig,
    milc: &Path,
    baseline: Option<&Path>,
    root: &Path,
    huge: bool,
    only: Option<usize>,
) {
    let law = root.join("axis_x_law.toml");
    let plain = Path::new("configs/axis_x.toml");
    println!();
    println!("milc learn, this build (production law: Q standard form 150 Hz, noise-aware gain, every check) beside the baseline (configs/axis_x.toml)");
    println!("(fastest of 7 interleaved runs, 5 for N = 1e6, 1 for 1e7, with its user time and peak RSS; ratio of the fastest runs, and of the medians; shares: of the wall in process, best of 3; checks = what they add beside the update)");
    println!(
        "{:>9} {:>9} {:>8} {:>8} | {:>9} {:>8} {:>8} | {:>6} {:>6} | {:>6} {:>6} {:>6} {:>6}",
        "N",
        "wall s",
        "user s",
        "RSS MB",
        "base s",
        "user s",
        "RSS MB",
        "ratio",
        "median",
        "read",
        "checks",
        "update",
        "write"
    );
    let mut sizes = vec![4_000usize, 40_000, 1_000_000];
    if huge {
        sizes.push(10_000_000);
    }
    if let Some(n) = only {
        sizes = vec![n];
    }
    let mut walls = vec![];
    for n in sizes {
        let (path, _) = make_trial(cfg, root, n);
        // A user's recorded trial has long reached the disk when they run
        // learn; the bench has just written it (1.2 GB at 1e7), and its
        // writeback would otherwise compete with learn's own fsyncs.
        sync_disk();
        let reps = match n {
            0..=99_999 => 7,
            100_000..=1_000_000 => 5,
            _ => 1,
        };
        let mut cmds = vec![learn_cmd_with(milc, &path, &law)];
        if let Some(b) = baseline {
            cmds.push(learn_cmd_with(b, &path, plain));
        }
        let f = side_by_side(&cmds, reps);
        let sh = phases(&path, &law, if n > 1_000_000 { 1 } else { 3 });
        let total: f64 = sh.iter().sum();
        let (bw, bu, br, ratio, med) = match f.get(1) {
            Some(b) => (
                format!("{:.4}", b.wall_s),
                format!("{:.3}", b.user_s),
                format!("{:.1}", b.rss_mb),
                format!("{:.2}", f[0].wall_s / b.wall_s),
                format!("{:.2}", f[0].median_s / b.median_s),
            ),
            None => ("-".into(), "-".into(), "-".into(), "-".into(), "-".into()),
        };
        println!(
            "{n:>9} {:>9.4} {:>8.3} {:>8.1} | {bw:>9} {bu:>8} {br:>8} | {ratio:>6} {med:>6} | {:>5.0}% {:>5.0}% {:>5.0}% {:>5.0}%",
            f[0].wall_s,
            f[0].user_s,
            f[0].rss_mb,
            100.0 * sh[0] / total,
            100.0 * sh[1] / total,
            100.0 * sh[2] / total,
            100.0 * sh[3] / total
        );
        walls.push((n, f[0].wall_s, f[0].rss_mb));
    }
    if let (Some(a), Some(b)) = (
        walls.iter().find(|w| w.0 == 1_000_000),
        walls.iter().find(|w| w.0 == 10_000_000),
    ) {
        println!(
            "N = 1e7 / N = 1e6 wall: {:.2} (linear: 10; target < 10); N = 1e7 peak RSS {:.0} MB (target <= 2048)",
            b.1 / a.1,
            b.2
        );
    }
    if baseline.is_none() {
        println!("(no baseline: scripts/bench.sh --baseline REV builds REV beside this build and runs it side by side)");
    }
}

fn main() {
    let full = std::env::args().any(|a| a == "--full");
    let args: Vec<String> = std::env::args().collect();
    let baseline = args
        .iter()
        .position(|a| a == "--baseline-bin")
        .and_then(|i| args.get(i + 1))
        .map(PathBuf::from);
    let huge = args.iter().any(|a| a == "--huge");
    // `--n N`: only that size (e.g. while profiling).
    let only = args
        .iter()
        .position(|a| a == "--n")
        .and_then(|i| args.get(i + 1))
        .map(|v| v.parse::<usize>().expect("--n takes a sample count"));
    let cfg = AxisConfig::load(Path::new("configs/axis_x.toml")).unwrap();
    let milc = PathBuf::from("target/release/milc");
    assert!(
        milc.exists(),
        "build the release binary first (scripts/bench.sh does)"
    );
    let root = PathBuf::from("target/bench");
    if args.iter().any(|a| a == "--side-only") {
        write_law_config(&root);
        against_baseline(&cfg, &milc, baseline.as_deref(), &root, huge, only);
        drop_huge(&root);
        time_certify_tune(&milc, &root, 5);
        return;
    }
    // `--certify`: only the certify / tune row; `--numpy`: only learn at
    // N = 4000, 4e4 against the numpy scripts.
    if args.iter().any(|a| a == "--certify") {
        time_certify_tune(&milc, &root, 5);
        return;
    }
    if args.iter().any(|a| a == "--numpy") {
        let t: Vec<f64> = [4_000usize, 40_000]
            .iter()
            .map(|&n| time_learn(&milc, &make_trial(&cfg, &root, n).0, 10).wall_s)
            .collect();
        println!(
            "milc learn, whole process, N = 4000 / 4e4: {:.4} / {:.4} s wall (best of 10)",
            t[0], t[1]
        );
        against_numpy(&milc, &root, t[0], t[1]);
        return;
    }
    if std::env::args().any(|a| a == "--constrained") {
        constrained(&cfg, &milc, &root, only);
        return;
    }
    println!("milc learn, whole process (read, update, write), 2x2 MILC on configs/axis_x.toml");
    println!("(wall: best of 10 direct runs, 5 for N >= 4e5; user and peak RSS: one run under /usr/bin/time -v)");
    println!(
        "{:>9} {:>10} {:>10} {:>10} {:>12}",
        "N", "wall s", "user s", "RSS MB", "file MB"
    );
    let mut rows = vec![];
    for n in [4_000usize, 40_000, 400_000, 1_000_000] {
        let (path, _) = make_trial(&cfg, &root, n);
        let mb = std::fs::metadata(&path).unwrap().len() as f64 / 1e6;
        let r = time_learn(&milc, &path, if n < 400_000 { 10 } else { 5 });
        println!(
            "{n:>9} {:>10.4} {:>10.4} {:>10.1} {:>12.1}",
            r.wall_s, r.user_s, r.rss_mb, mb
        );
        rows.push((n, r));
    }
    let (n1, w1) = (rows[1].0 as f64, rows[1].1.wall_s);
    let (n3, w3) = (rows[3].0 as f64, rows[3].1.wall_s);
    time_q(&milc, &root.join("n1000000/trial_00.csv"), &root, 5);
    against_baseline(&cfg, &milc, baseline.as_deref(), &root, huge, only);
    drop_huge(&root);
    time_certify_tune(&milc, &root, 5);
    if std::env::args().any(|a| a == "--instructions") {
        count_law(&milc, &root.join("n1000000/trial_00.csv"), &root);
    }
    println!(
        "log-log slope of wall time, N = 4e4 -> 1e6: {:.3}",
        (w3 / w1).ln() / (n3 / n1).ln()
    );
    against_numpy(&milc, &root, rows[0].1.wall_s, w1);

    // milc report over many iterations: 100 trials of N = 4e4.
    let rdir = root.join("report100");
    std::fs::create_dir_all(&rdir).unwrap();
    let src = root.join("n40000/trial_00.csv");
    for j in 0..100 {
        let dst = rdir.join(format!("trial_{j:02}.csv"));
        if !dst.exists() {
            std::fs::copy(&src, &dst).unwrap();
        }
    }
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        let t0 = Instant::now();
        let o = Command::new(&milc)
            .args(["report", rdir.to_str().unwrap(), "--format", "json"])
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "milc report failed: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        best = best.min(t0.elapsed().as_secs_f64());
    }
    println!("milc report, 100 trials of N = 4e4 (350 MB of CSV): {best:.3} s wall (best of 3; target <= 2 s)");

    println!();
    println!("in process: lifted (dense, eqs. 7-8) vs Riccati, prepare + solve, 2x2 MILC");
    println!(
        "{:>6} {:>12} {:>12} {:>10} {:>16} {:>18}",
        "N", "lifted s", "riccati s", "ratio", "rel d(e_pred)", "rel d(RMS/MAX um)"
    );
    let sizes: &[usize] = if full {
        &[1000, 2000, 4000]
    } else {
        &[1000, 2000]
    };
    for &n in sizes {
        let (_, trial) = make_trial(&cfg, &root, n);
        let (_, model) = cfg
            .learning_model(Path::new("configs/axis_x.toml"), Method::Milc)
            .unwrap();
        let (e_c, e_z) = (trial.e_c(), trial.e_z());
        let t0 = Instant::now();
        let sl = Solver::new(Kind::Lifted, &model.h, &model.weights, n).unwrap();
        let a = sl.solve(&[&trial.u, &trial.r], &[&e_c, &e_z]).unwrap();
        let tl = t0.elapsed().as_secs_f64();
        let reps = 20;
        let t0 = Instant::now();
        let mut b = None;
        for _ in 0..reps {
            let sr = Solver::new(Kind::Riccati, &model.h, &model.weights, n).unwrap();
            b = Some(sr.solve(&[&trial.u, &trial.r], &[&e_c, &e_z]).unwrap());
        }
        let tr = t0.elapsed().as_secs_f64() / reps as f64;
        let b = b.unwrap();
        let mut d: f64 = 0.0;
        for (x, y) in a.e_pred.iter().zip(&b.e_pred) {
            let num: f64 = x
                .iter()
                .zip(y)
                .map(|(p, q)| (p - q).powi(2))
                .sum::<f64>()
                .sqrt();
            let den: f64 = x.iter().map(|p| p * p).sum::<f64>().sqrt();
            d = d.max(num / den);
        }
        // The figures milc reports: RMS and MAX of the predicted e_c, e_z.
        let figs = |e: &[Vec<f64>]| milc::metrics::ErrorFigures::from_errors_mm(&e[0], &e[1]);
        let (fa, fb) = (figs(&a.e_pred), figs(&b.e_pred));
        let dfig = [
            (fa.rms_e_z_um, fb.rms_e_z_um),
            (fa.max_e_z_um, fb.max_e_z_um),
            (fa.rms_e_c_um, fb.rms_e_c_um),
            (fa.max_e_c_um, fb.max_e_c_um),
        ]
        .iter()
        .map(|(x, y)| (x - y).abs() / y.abs())
        .fold(0.0, f64::max);
        println!(
            "{n:>6} {tl:>12.3} {tr:>12.5} {:>10.0} {d:>16.2e} {dfig:>18.2e}",
            tl / tr
        );
    }
}

/// `scripts/bench.sh --constrained` (issue 24): `milc learn` with
/// `on_limit = "constrain"` at N = 1e5 and 1e6 (2x2 MILC on
/// `configs/axis_x.toml`, the trial's `tau` from the model), with
/// `max_u_mm_s` at 0.7 x and `max_tau_cmd` at 0.7 x the unconstrained
/// update's peaks, so that both bind: wall time (best of 3) and peak RSS,
/// against the unconstrained learn on the same trial.
fn constrained(cfg: &AxisConfig, milc: &Path, root: &Path, only: Option<usize>) {
    let b = cfg.blocks().unwrap();
    let tm = milc::limits::constrained::tau_model(Method::Milc, &b).unwrap();
    println!("milc learn with on_limit = \"constrain\" (max_u_mm_s, max_tau_cmd at 0.7 x the unconstrained peaks)");
    println!(
        "{:>9} {:>9} {:>13} {:>13} {:>8} {:>10} {:>26}",
        "N",
        "plain s",
        "constrain s",
        "constrain CPU",
        "RSS MB",
        "plain RSS",
        "method (iterations, CG)"
    );
    let sizes = only.map_or(vec![100_000usize, 1_000_000], |n| vec![n]);
    for n in sizes {
        let (path, mut trial) = make_trial(cfg, &root.join("constrained"), n);
        trial.tau = Some(tm.forced_response(&[&trial.u, &trial.r]).remove(0));
        std::fs::write(&path, trial.to_csv()).unwrap();
        let plain = time_learn(milc, &path, 1);
        let next =
            milc::io::Feedforward::read(&path.with_file_name("ff_01.csv"), Some(cfg.ts())).unwrap();
        let du: Vec<f64> = next.u.iter().zip(&trial.u).map(|(a, b)| a - b).collect();
        let dr: Vec<f64> = next.r.iter().zip(&trial.r).map(|(a, b)| a - b).collect();
        let dt = tm.forced_response(&[&du, &dr]).remove(0);
        let peak = |v: &mut dyn Iterator<Item = f64>| v.fold(0.0f64, |m, x| m.max(x.abs()));
        let tau_peak = peak(
            &mut trial
                .tau
                .as_ref()
                .unwrap()
                .iter()
                .zip(&dt)
                .map(|(a, b)| a + b),
        );
        let u_peak = peak(&mut next.u.iter().copied());
        let text = std::fs::read_to_string("configs/axis_x.toml").unwrap()
            + &format!(
                "\n[limits]\non_limit = \"constrain\"\nmax_u_mm_s = {}\nmax_tau_cmd = {}\n",
                0.7 * u_peak,
                0.7 * tau_peak
            );
        let c = root.join("constrained").join("axis.toml");
        std::fs::write(&c, text).unwrap();
        let r = time_learn_with(milc, &path, &c, if n < 1_000_000 { 3 } else { 1 });
        let side: serde_json::Value =
            serde_json::from_slice(&std::fs::read(path.with_file_name("ff_01.json")).unwrap())
                .unwrap();
        let k = &side["limits"]["constrained"];
        let how = format!("{} ({}, {})", k["method"], k["iterations"], k["cg_steps"]);
        println!(
            "{n:>9} {:>9.3} {:>13.3} {:>13.3} {:>8.1} {:>10.1} {how:>26}",
            plain.wall_s, r.wall_s, r.user_s, r.rss_mb, plain.rss_mb
        );
        println!(
            "{:>9} sidecar KKT: stationarity {}, primal {}, complementarity {}",
            "",
            k["kkt"]["stationarity"],
            k["kkt"]["primal_feasibility"],
            k["kkt"]["complementarity"]
        );
    }
    println!("targets: N = 1e5 <= 3 s (goal 1 s), N = 1e6 <= 60 s; RSS linear in N (CPU: user time of one run under /usr/bin/time; wall is inflated by the machine's other load)");
}
