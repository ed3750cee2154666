//! A commissioning engineer's run (issue 22): encoder offsets refused, the
//! run remembers its method, settings change mid-run while a model change
//! is refused by key, one flag one meaning.
//!
//! Every run here is `milc init` on the shipped axis and the 800-sample
//! test reference, trials played by `milc simulate` (the simulated axis
//! with its default realism: noise, quantisation, mismatch).

use std::path::Path;

use milc::io::{Feedforward, Trial};

use crate::common::{milc_cmd, root, snapshot, stderr_of};

const TS: f64 = 2.5e-4;

/// `milc` in `dir` with `args`.
fn milc_in(dir: &Path, args: &[&str]) -> assert_cmd::assert::Assert {
    milc_cmd().current_dir(dir).args(args).assert()
}

/// A run folder `dir/run` of `config` (extra `init` arguments `init`) with
/// trial_00.csv played.
fn run_folder(config: &Path, init: &[&str]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let refp = root().join("tests/data/reference/axis_x/ref.csv");
    let mut args = vec![
        "init",
        "--config",
        config.to_str().unwrap(),
        "--reference",
        refp.to_str().unwrap(),
        "--out",
        "run",
    ];
    args.extend_from_slice(init);
    milc_in(dir.path(), &args).code(0);
    play(&dir.path().join("run"), 0);
    dir
}

/// `milc simulate --ff ff_NN.csv --out trial_NN.csv` in the run folder.
fn play(run: &Path, nn: u32) {
    let (ff, trial) = (format!("ff_{nn:02}.csv"), format!("trial_{nn:02}.csv"));
    milc_in(run, &["simulate", "--ff", &ff, "--out", &trial]).code(0);
}

/// Learn trial_NN and play ff_{NN+1}, `n` times from trial_00.
fn iterate(run: &Path, n: u32) {
    for nn in 0..n {
        milc_in(run, &["learn", &format!("trial_{nn:02}.csv")]).code(0);
        play(run, nn + 1);
    }
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn shipped() -> std::path::PathBuf {
    root().join("configs/axis_x.toml")
}

/// Largest difference of two feedforwards' `r` and `u`, relative to their
/// largest magnitude.
fn ff_rel_diff(a: &Path, b: &Path) -> f64 {
    let (a, b) = (
        Feedforward::read(a, Some(TS)).unwrap(),
        Feedforward::read(b, Some(TS)).unwrap(),
    );
    let mut d: f64 = 0.0;
    let mut s: f64 = 0.0;
    for (x, y) in [(&a.r, &b.r), (&a.u, &b.u)] {
        for (p, q) in x.iter().zip(y) {
            d = d.max((p - q).abs());
            s = s.max(q.abs());
        }
    }
    d / s
}

/// Must show 1: a trace whose `y_m` carries an absolute encoder's position
/// (+100 mm, and +15 mm) is refused with exit 2 naming y_m and the offset,
/// writing nothing; with --align it learns the feedforward the trial without
/// the offset learns.
#[test]
fn an_encoder_offset_is_refused_and_align_learns_as_without_it() {
    let dir = run_folder(&shipped(), &[]);
    let run = dir.path().join("run");
    milc_in(
        &run,
        &["learn", "trial_00.csv", "--align", "--out", "clean.csv"],
    )
    .code(0);
    let clean = Trial::read(&run.join("trial_00.csv"), Some(TS)).unwrap();
    for offset in [100.0, 15.0] {
        let mut t = clean.clone();
        t.y_m.iter_mut().for_each(|y| *y += offset);
        std::fs::write(run.join("trial_00.csv"), t.to_csv()).unwrap();
        let before = snapshot(&run);
        let a = milc_in(&run, &["learn", "trial_00.csv"]).code(2);
        let e = stderr_of(&a);
        assert!(e.contains("y_m (motor encoder) is offset by"), "{e}");
        // The figure said is the offset within the rest window's noise
        // (the simulated encoder's quantisation, well below 1 um).
        let said: f64 = e
            .split("offset by ")
            .nth(1)
            .and_then(|s| s.split(" mm").next())
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("no figure in: {e}"));
        assert!((said - offset).abs() < 1e-3, "{said} vs {offset}: {e}");
        assert!(e.contains("--align") && e.contains("[trace] y_m"), "{e}");
        assert_eq!(snapshot(&run), before, "a refusal writes nothing");
        let out = format!("off_{offset}.csv");
        milc_in(&run, &["learn", "trial_00.csv", "--align", "--out", &out]).code(0);
        // The correction is the offset in whole micrometres, exactly `offset`:
        // what differs from the clean trial is the rounding of y + offset - offset
        // (<= 2^-52 * 100 mm = 2e-14 mm on positions of ~100 mm at most), which
        // the linear update carries into the feedforward far below 1e-9.
        let d = ff_rel_diff(&run.join(&out), &run.join("clean.csv"));
        assert!(d <= 1e-9, "offset {offset}: relative difference {d:e}");
    }
}

/// Must show 2: `init --method dilc` then a plain `learn` runs DILC (the
/// sidecar says so), and `learn --method milc` in that run exits 2.
#[test]
fn the_run_remembers_the_method_init_was_given() {
    let dir = run_folder(&shipped(), &["--method", "dilc"]);
    let run = dir.path().join("run");
    let a = milc_in(&run, &["learn", "trial_00.csv"]).code(0);
    assert!(
        stderr_of(&a).contains("the run's method: dilc"),
        "{}",
        stderr_of(&a)
    );
    assert_eq!(json(&run.join("ff_01.json"))["method"], "dilc");
    assert_eq!(
        json(&run.join("ff_00.json"))["command_line"]["method"],
        "dilc"
    );
    // The run's copy of the config says it too (the shipped one says milc).
    let copy = std::fs::read_to_string(run.join("axis.toml")).unwrap();
    assert!(copy.contains("method = \"dilc\""), "{copy}");
    let before = snapshot(&run);
    let a = milc_in(
        &run,
        &[
            "learn",
            "trial_00.csv",
            "--method",
            "milc",
            "--out",
            "m.csv",
        ],
    )
    .code(2);
    let e = stderr_of(&a);
    assert!(
        e.contains("--method milc") && e.contains("milc init --method milc"),
        "{e}"
    );
    assert_eq!(snapshot(&run), before);
    // The same method as the run's is no conflict.
    milc_in(
        &run,
        &[
            "learn",
            "trial_00.csv",
            "--method",
            "dilc",
            "--out",
            "d.csv",
        ],
    )
    .code(0);
    assert_eq!(
        std::fs::read(run.join("d.csv")).unwrap(),
        std::fs::read(run.join("ff_01.csv")).unwrap()
    );
}

/// Replace `from` by `to` once in the run's axis.toml.
fn edit_config(run: &Path, from: &str, to: &str) {
    let p = run.join("axis.toml");
    let text = std::fs::read_to_string(&p).unwrap();
    assert!(text.contains(from), "{from} in {text}");
    std::fs::write(&p, text.replacen(from, to, 1)).unwrap();
}

/// Must show 3: settings that do not change the model (`q_cutoff_hz`,
/// `[limits]`) may change after trial 3, and the sidecar records them;
/// a changed `k_s` is refused naming `plant.k_s`.
#[test]
fn settings_change_mid_run_and_a_model_change_is_refused_by_key() {
    let dir = run_folder(&shipped(), &[]);
    let run = dir.path().join("run");
    iterate(&run, 3);
    edit_config(&run, "ws = 20.0", "ws = 20.0\nq_cutoff_hz = 600.0");
    std::fs::write(
        run.join("axis.toml"),
        std::fs::read_to_string(run.join("axis.toml")).unwrap()
            + "\n[limits]\nmax_u_mm_s = 5000.0\n",
    )
    .unwrap();
    let a = milc_in(&run, &["learn", "trial_03.csv"]).code(0);
    assert!(
        stderr_of(&a).contains("learning.q_cutoff_hz: (unset) -> 600.0"),
        "{}",
        stderr_of(&a)
    );
    let side = json(&run.join("ff_04.json"));
    assert_eq!(side["settings"]["learning"]["q_cutoff_hz"], 600.0);
    assert_eq!(side["settings"]["limits"]["max_u_mm_s"], 5000.0);
    let keys: Vec<&str> = side["settings_changed"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["key"].as_str().unwrap())
        .collect();
    assert_eq!(keys, ["learning.q_cutoff_hz", "limits.max_u_mm_s"]);
    assert!(side["settings_compared_with"]
        .as_str()
        .unwrap()
        .ends_with("ff_03.json"));
    // The report shows where they changed.
    let a = milc_in(&run, &["report", "."]).code(0);
    let out = String::from_utf8_lossy(&a.get_output().stdout).into_owned();
    assert!(
        out.contains("ff_04.json") && out.contains("learning.q_cutoff_hz: (unset) -> 600.0"),
        "{out}"
    );
    // A model key is refused, by name, and nothing is written.
    play(&run, 4);
    edit_config(&run, "k_s = 21.32", "k_s = 25.0");
    let before = snapshot(&run);
    let a = milc_in(&run, &["learn", "trial_04.csv"]).code(2);
    let e = stderr_of(&a);
    assert!(e.contains("plant.k_s: 21.32 -> 25.0"), "{e}");
    assert!(
        !e.contains("q_cutoff_hz"),
        "only the model's keys are blamed: {e}"
    );
    assert_eq!(snapshot(&run), before);
    // Accepted on the user's word, and recorded. (A Q filter added mid-run
    // drops what ff_03 had learned above the cutoff; the guard may refuse
    // trial_04 for it, so it is learned through too.)
    milc_in(
        &run,
        &[
            "learn",
            "trial_04.csv",
            "--accept-changed-model",
            "--override-guard",
        ],
    )
    .code(0);
    let o = json(&run.join("ff_05.json"))["overrides"].clone();
    // (Whether the guard also had to be overridden depends on its level
    // estimate; the model change is recorded either way.)
    let named = |flag: &str| {
        o.as_array().is_some_and(|a| {
            a.iter()
                .any(|x| x.as_str().is_some_and(|s| s.starts_with(flag)))
        })
    };
    assert!(named("--accept-changed-model"), "{o}");
}

/// trial_01 as ff_01 played it, but from sample 40 on (after the rest
/// window the offsets are estimated in) with three times trial_00's errors:
/// the divergence guard refuses it.
fn diverged_trial_01(run: &Path) {
    play(run, 1);
    let t0 = Trial::read(&run.join("trial_00.csv"), Some(TS)).unwrap();
    let mut t = Trial::read(&run.join("trial_01.csv"), Some(TS)).unwrap();
    let (ec, ez) = (t0.e_c(), t0.e_z());
    for k in 40..t.len() {
        t.y_m[k] = t.r[k] - 3.0 * ec[k];
        t.y_t[k] = t.r_d[k] - 3.0 * ez[k];
    }
    std::fs::write(run.join("trial_01.csv"), t.to_csv()).unwrap();
}

/// Must show 4: `--overwrite` (and its old name `--force`) on a trial that
/// trips the guard still exits 2 and writes nothing; `--override-guard`
/// learns and its sidecar says so.
#[test]
fn overwrite_never_silences_the_guard_override_guard_does_and_says_so() {
    let dir = run_folder(&shipped(), &[]);
    let run = dir.path().join("run");
    milc_in(&run, &["learn", "trial_00.csv"]).code(0);
    diverged_trial_01(&run);
    std::fs::write(run.join("ff_02.csv"), b"an older ff_02\n").unwrap();
    let before = snapshot(&run);
    for flag in ["--overwrite", "--force"] {
        let a = milc_in(&run, &["learn", "trial_01.csv", flag]).code(2);
        let e = stderr_of(&a);
        assert!(
            e.contains("refused") && e.contains("--override-guard"),
            "{flag}: {e}"
        );
        assert_eq!(snapshot(&run), before, "{flag}: nothing written");
        assert_eq!(
            e.matches("--force is --overwrite now").count(),
            usize::from(flag == "--force"),
            "{e}"
        );
    }
    // Without --overwrite the old ff_02.csv is not replaced, even through the guard.
    milc_in(&run, &["learn", "trial_01.csv", "--override-guard"]).code(2);
    assert_eq!(snapshot(&run), before);
    milc_in(
        &run,
        &["learn", "trial_01.csv", "--override-guard", "--overwrite"],
    )
    .code(0);
    let side = json(&run.join("ff_02.json"));
    assert_eq!(side["guard"]["verdict"], "overridden");
    assert!(
        side["overrides"][0]
            .as_str()
            .unwrap()
            .starts_with("--override-guard"),
        "{side}"
    );
}

/// With `on_limit = "constrain"` (where the guard judges before the
/// constrained solve instead of beside it, so a refusal does not wait for
/// the solve: a matter of time, not seen here) a diverged trial is refused
/// as under `clip` (the same verdict and advice; the
/// figures differ, since the two played other feedforwards), and nothing
/// is written; overridden, the constrained update runs and its sidecar says
/// so. The limit (10 mm/s on `u`, a sixth of the reference's 63 mm/s) binds.
#[test]
fn with_constrain_the_guard_refuses_as_with_clip() {
    let text = std::fs::read_to_string(shipped()).unwrap();
    for on_limit in ["clip", "constrain"] {
        let cfg = tempfile::tempdir().unwrap();
        let path = cfg.path().join("axis.toml");
        let limits = format!("\n[limits]\nmax_u_mm_s = 10.0\non_limit = \"{on_limit}\"\n");
        std::fs::write(&path, text.clone() + &limits).unwrap();
        let dir = run_folder(&path, &[]);
        let run = dir.path().join("run");
        milc_in(&run, &["learn", "trial_00.csv"]).code(0);
        diverged_trial_01(&run);
        let before = snapshot(&run);
        let e = stderr_of(&milc_in(&run, &["learn", "trial_01.csv"]).code(2));
        for words in [
            "refused: the loop is diverging",
            "nothing was written",
            "Pass --override-guard",
        ] {
            assert!(e.contains(words), "{on_limit}: {e}");
        }
        assert_eq!(snapshot(&run), before, "{on_limit}: nothing written");
        if on_limit == "constrain" {
            milc_in(&run, &["learn", "trial_01.csv", "--override-guard"]).code(0);
            let side = json(&run.join("ff_02.json"));
            assert!(side["limits"]["constrained"].is_object(), "{side}");
        }
    }
}

/// The way back: re-learning from trial NN with new settings moves the
/// later files aside (never deleted) and names them; the same step with
/// the same settings is recognised, not refused.
#[test]
fn relearn_moves_the_later_files_aside_and_a_repeat_is_recognised() {
    let dir = run_folder(&shipped(), &[]);
    let run = dir.path().join("run");
    iterate(&run, 2);
    let before = snapshot(&run);
    let a = milc_in(&run, &["learn", "trial_01.csv"]).code(0);
    let out = String::from_utf8_lossy(&a.get_output().stdout).into_owned();
    assert!(out.contains("already learned"), "{out}");
    assert_eq!(snapshot(&run), before, "recognised: nothing written");
    edit_config(&run, "ws = 20.0", "ws = 20.0\nq_cutoff_hz = 600.0");
    let before = snapshot(&run);
    let a = milc_in(&run, &["learn", "trial_01.csv"]).code(2);
    assert!(stderr_of(&a).contains("--relearn"), "{}", stderr_of(&a));
    assert_eq!(snapshot(&run), before);
    let a = milc_in(&run, &["learn", "trial_01.csv", "--relearn"]).code(0);
    let e = stderr_of(&a);
    for f in ["ff_02.csv", "ff_02.json", "trial_02.csv"] {
        assert!(e.contains(&format!("moved {f} to ")), "{f}: {e}");
        assert_eq!(
            std::fs::read(run.join("aside_01").join(f)).unwrap(),
            before[f],
            "{f} moved intact"
        );
    }
    assert!(!run.join("trial_02.csv").exists());
    assert_eq!(
        json(&run.join("ff_02.json"))["settings"]["learning"]["q_cutoff_hz"],
        600.0
    );
}

/// The shipped axis with its `[plant]` section replaced by `plant`.
fn with_plant(plant: &str) -> String {
    let text = std::fs::read_to_string(shipped()).unwrap();
    let (a, rest) = text.split_once("[plant]").unwrap();
    let (_, b) = rest.split_once("[learning]").unwrap();
    format!("{a}{plant}\n[learning]{b}")
}

/// The manual's worked example (docs/guide.md, moved there from the
/// README by issue 26): its TOML block with `kind = "physical"`.
fn readme_physical_plant() -> String {
    let readme = std::fs::read_to_string(root().join("docs/guide.md")).unwrap();
    readme
        .split("```toml\n")
        .skip(1)
        .filter_map(|b| b.split_once("```").map(|(b, _)| b.to_string()))
        .find(|b| b.contains("kind = \"physical\""))
        .expect("a physical [plant] example in docs/guide.md")
}

/// Must show 5a: the README's datasheet example gives the shipped axis's
/// two-mass values to 1e-9 relative (the conversion is a few products of
/// exact decimal inputs: ~1e-16 is expected, 1e-9 is the issue's bar), and
/// `build-model` prints what it derived.
#[test]
fn the_readme_datasheet_example_is_the_shipped_axis() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("physical.toml");
    std::fs::write(&p, with_plant(&readme_physical_plant())).unwrap();
    let physical = milc::config::AxisConfig::load(&p).unwrap();
    assert!(matches!(
        physical.plant,
        milc::plant::PlantConfig::Physical(_)
    ));
    let got = physical.plant.two_mass().unwrap();
    let want = milc::config::AxisConfig::load(&shipped())
        .unwrap()
        .plant
        .two_mass()
        .unwrap();
    // Every field of eq. (10), by name (a field added later is compared too).
    let (got, want) = (
        serde_json::to_value(got).unwrap(),
        serde_json::to_value(want).unwrap(),
    );
    let want = want.as_object().unwrap();
    assert_eq!(want.len(), got.as_object().unwrap().len());
    for (k, b) in want {
        let (a, b) = (got[k].as_f64().unwrap(), b.as_f64().unwrap());
        assert!((a - b).abs() <= 1e-9 * b.abs(), "{k}: {a:e} vs {b:e}");
    }
    let a = milc_in(dir.path(), &["build-model", "--config", "physical.toml"]).code(0);
    let out = String::from_utf8_lossy(&a.get_output().stdout).into_owned();
    assert!(
        out.contains("[plant] physical") && out.contains("m_motor = 1.0000000000e-4"),
        "{out}"
    );
    // An impossible datasheet (no lead) is refused at its key.
    let bad =
        with_plant(&readme_physical_plant().replace("screw_lead_mm = 20.0", "screw_lead_mm = 0.0"));
    std::fs::write(&p, bad).unwrap();
    let a = milc_in(dir.path(), &["build-model", "--config", "physical.toml"]).code(2);
    assert!(
        stderr_of(&a).contains("plant.screw_lead_mm"),
        "{}",
        stderr_of(&a)
    );
}

/// Must show 5b: a physical config of another drive (a heavier table on a
/// 16 mm lead, another motor) learns 10 trials on the simulated axis (its
/// default realism: mismatch, friction, noise), and the error falls.
#[test]
fn a_physical_config_of_another_drive_learns_ten_trials() {
    let plant = r#"[plant]
kind = "physical"
table_mass_kg = 220.0
rotor_inertia_kg_m2 = 9.0e-4
screw_inertia_kg_m2 = 2.0e-4
screw_lead_mm = 16.0
axial_stiffness_n_per_um = 40.0
axial_damping_n_s_per_m = 3000.0
motor_damping_n_m_s_per_rad = 1.5e-3
table_damping_n_s_per_m = 250.0
torque_constant_n_m_per_cmd = 2.5
"#;
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("other.toml");
    std::fs::write(&p, with_plant(plant)).unwrap();
    let d = run_folder(&p, &[]);
    let run = d.path().join("run");
    iterate(&run, 10);
    let e = |nn: u32| {
        let t = Trial::read(&run.join(format!("trial_{nn:02}.csv")), Some(TS)).unwrap();
        crate::common::rms(&t.e_z())
    };
    let (first, last) = (e(0), e(10));
    // ff_00 inverts P_z only (u = 0): the first trial has the velocity
    // loop's lag, hundreds of um; learning must remove most of it.
    assert!(last < 0.01 * first, "RMS e_z {first:e} -> {last:e} mm");
}

fn stdout_of(a: &assert_cmd::assert::Assert) -> String {
    String::from_utf8_lossy(&a.get_output().stdout).into_owned()
}

/// Must show 6: `milc report` in a run folder reports it; `build-model`,
/// `certify` and `tune` there use its axis.toml (here with a Q filter the
/// shipped config has not, so that the two give different answers).
#[test]
fn report_certify_tune_and_build_model_in_a_run_folder_use_it() {
    use milc::ident::frf_file::frf_csv;
    let dir = run_folder(&shipped(), &[]);
    let run = dir.path().join("run");
    let plain = milc_in(&run, &["report"]).code(0);
    assert_eq!(
        stdout_of(&plain),
        stdout_of(&milc_in(&run, &["report", "."]).code(0))
    );
    assert!(
        stdout_of(&plain).contains("\n0   "),
        "iteration 0: {}",
        stdout_of(&plain)
    );
    edit_config(&run, "ws = 20.0", "ws = 20.0\nq_cutoff_hz = 300.0");
    // A measured FRF that is the nominal plant (lines every 4 Hz to 1 kHz).
    let cfg = milc::config::AxisConfig::load(&run.join("axis.toml")).unwrap();
    let f: Vec<f64> = (1..=250).map(|k| 4.0 * k as f64).collect();
    let w: Vec<f64> = f.iter().map(|v| 2.0 * std::f64::consts::PI * v).collect();
    let (px, pz) = milc::ident::fit::two_mass_frf(&cfg.plant.two_mass().unwrap(), TS, &w).unwrap();
    let frf = |v: Vec<nalgebra::Complex<f64>>| milc::ident::Frf {
        freq_hz: f.clone(),
        se: v.iter().map(|x| x.norm() * 0.01).collect(),
        value: v,
        coherence: vec![1.0; f.len()],
        std_rel: vec![0.01; f.len()],
    };
    let m = milc::ident::frf_file::MeasuredFrf::new(frf(px), frf(pz));
    std::fs::write(run.join("frf.csv"), frf_csv(&m)).unwrap();
    let other = shipped();
    for cmd in [vec!["certify", "--frf", "frf.csv"], vec!["build-model"]] {
        let own = milc_in(&run, &cmd).code(0);
        assert!(
            stderr_of(&own).contains("using the run's configuration axis.toml"),
            "{}",
            stderr_of(&own)
        );
        let given = milc_in(&run, &[&cmd[..], &["--config", "axis.toml"]].concat()).code(0);
        assert_eq!(stdout_of(&own), stdout_of(&given), "{cmd:?}");
        let shipped = milc_in(
            &run,
            &[&cmd[..], &["--config", other.to_str().unwrap()]].concat(),
        )
        .code(0);
        let s = stdout_of(&shipped).replace(other.to_str().unwrap(), "axis.toml");
        assert_ne!(stdout_of(&own), s, "{cmd:?}: the run's Q filter shows");
    }
    // tune takes the noise level from two trials of one feedforward.
    milc_in(
        &run,
        &[
            "simulate",
            "--ff",
            "ff_00.csv",
            "--trial",
            "1",
            "--out",
            "again.csv",
        ],
    )
    .code(0);
    let tune = [
        "tune",
        "--frf",
        "frf.csv",
        "--trial",
        "trial_00.csv",
        "--trial",
        "again.csv",
    ];
    milc_in(&run, &[&tune[..], &["--out", "t1.toml"]].concat()).code(0);
    milc_in(
        &run,
        &[&tune[..], &["--out", "t2.toml", "-c", "axis.toml"]].concat(),
    )
    .code(0);
    assert_eq!(
        std::fs::read(run.join("t1.toml")).unwrap(),
        std::fs::read(run.join("t2.toml")).unwrap()
    );
    // Outside a run folder, no config is a usage error naming --config.
    let a = milc_in(dir.path(), &["build-model"]).code(2);
    assert!(stderr_of(&a).contains("--config"), "{}", stderr_of(&a));
}

/// Issue 22, smaller item: `simulate --ff ref.csv` (a reference, not a
/// feedforward) is refused with exit 2 and points at `milc init`.
#[test]
fn simulating_a_reference_suggests_init() {
    let refp = root().join("tests/data/reference/axis_x/ref.csv");
    let dir = tempfile::tempdir().unwrap();
    let a = milc_in(
        dir.path(),
        &[
            "simulate",
            "-c",
            shipped().to_str().unwrap(),
            "--ff",
            refp.to_str().unwrap(),
            "--out",
            "t.csv",
        ],
    )
    .code(2);
    assert!(
        stderr_of(&a).contains("milc init --config C --reference"),
        "{}",
        stderr_of(&a)
    );
    assert!(!dir.path().join("t.csv").exists());
}

/// The learn summary's model row is the model's noise-free floor, labelled
/// so, and printed so that a floor of 1e-4 um is not "0.0000" (issue 22:
/// "predicted" read as a forecast and missed by 10-230x on early trials).
/// Its figures are the sidecar's `predicted` ones to the 4 digits printed.
#[test]
fn model_floor_row_is_labelled_and_not_rounded_to_zero() {
    let dir = run_folder(&shipped(), &[]);
    let run = dir.path().join("run");
    let out = milc_cmd()
        .current_dir(&run)
        .args(["learn", "trial_00.csv"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(!text.contains("\npredicted"), "{text}");
    let row = text
        .lines()
        .find(|l| l.starts_with("model floor  "))
        .unwrap_or_else(|| panic!("no model floor row in {text}"));
    let figs: Vec<f64> = row["model floor".len()..]
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    let side = json(&run.join("ff_01.json"));
    let p = &side["predicted"];
    for (got, key) in figs
        .iter()
        .zip(["rms_e_z_um", "max_e_z_um", "rms_e_c_um", "max_e_c_um"])
    {
        let want = p[key].as_f64().unwrap();
        assert!(want > 0.0, "{key}: {want}");
        // Half a unit of the last digit printed: 4 decimals for a figure
        // >= 1e-3 um, 4 significant digits (e-notation) below.
        let half_ulp = if want >= 1e-3 { 5e-5 } else { 5e-4 * want };
        assert!(
            (got - want).abs() <= half_ulp * (1.0 + 1e-9),
            "{key}: printed {got}, sidecar {want}"
        );
    }
    assert!(text.contains("not a forecast"), "{text}");
}

/// `trajectory` and `init` give one duration for one file: the last
/// sample's time, (N - 1) Ts (issue 22: 2.163 s and 2.164 s for one
/// reference). 8653 intervals of 0.25 ms end at 2.16325 s, where N Ts would
/// print 2.164 s.
#[test]
fn init_and_trajectory_say_one_duration() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = shipped();
    let cfg = cfg.to_str().unwrap();
    let run = |args: &[&str]| milc_cmd().current_dir(d).args(args).output().unwrap();
    let trajectory = |out: &str| {
        run(&[
            "trajectory",
            "--config",
            cfg,
            "--out",
            out,
            "--steps",
            "2",
            "--dwell",
            "0.2",
        ])
    };
    let init = |reference: &str, out: &str| {
        run(&[
            "init",
            "--config",
            cfg,
            "--reference",
            reference,
            "--out",
            out,
        ])
    };
    assert!(trajectory("ref.csv").status.success());
    let text = std::fs::read_to_string(d.join("ref.csv")).unwrap();
    let last_t: f64 = text
        .lines()
        .last()
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let want = format!("{last_t:.3} s");
    let (traj, first) = (trajectory("ref2.csv"), init("ref.csv", "run"));
    assert!(traj.status.success() && first.status.success());
    let both = [traj.stderr, traj.stdout, first.stdout].concat();
    let both = String::from_utf8_lossy(&both);
    assert_eq!(both.matches(&want).count(), 2, "both name {want}: {both}");
    // And a file whose N Ts rounds otherwise than (N - 1) Ts: the
    // reference padded with rest until it does (a last time of x.xxx25 s,
    // where N Ts = x.xxx5 s rounds up).
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let last = lines.last().unwrap().split(',').nth(1).unwrap().to_string();
    let differ =
        |n: usize| format!("{:.3}", n as f64 * TS) != format!("{:.3}", (n - 1) as f64 * TS);
    while !differ(lines.len() - 1) {
        let k = lines.len() - 1;
        lines.push(format!("{},{last}", k as f64 * TS));
    }
    let n = lines.len() - 1;
    std::fs::write(d.join("odd.csv"), lines.join("\n") + "\n").unwrap();
    let second = init("odd.csv", "run2");
    let out = String::from_utf8_lossy(&second.stdout);
    assert!(
        second.status.success(),
        "{}",
        String::from_utf8_lossy(&second.stderr)
    );
    let end = (n - 1) as f64 * TS;
    assert!(out.contains(&format!("{n} samples, {end:.3} s")), "{out}");
}

/// identify with a config given physically writes the `[plant]` back in
/// that form (issue 22, item 5): the datasheet's lead and torque constant
/// convert the fitted two-mass values back, so the written section's
/// two-mass values are the fit's, and on an ideal simulated record of the
/// README's physical axis it reads back the datasheet's table mass,
/// inertia and stiffness within the fit's accuracy (2 %: the noise-free
/// record of the exact model leaves only the fit's own error).
#[test]
fn identify_writes_a_physical_plant_back_for_a_physical_config() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let text = with_plant(&readme_physical_plant());
    std::fs::write(d.join("physical.toml"), &text).unwrap();
    milc_in(
        d,
        &[
            "simulate",
            "-c",
            "physical.toml",
            "--ideal",
            "--excite",
            "multisine",
            "--out",
            "rec.csv",
        ],
    )
    .code(0);
    milc_in(
        d,
        &[
            "identify",
            "rec.csv",
            "-c",
            "physical.toml",
            "--out",
            "plant.toml",
        ],
    )
    .code(0);
    let written = std::fs::read_to_string(d.join("plant.toml")).unwrap();
    assert!(written.contains("kind = \"physical\""), "{written}");
    let fitted = milc::config::AxisConfig::parse(&with_plant(&written), &d.join("x.toml")).unwrap();
    let given = milc::config::AxisConfig::parse(&text, &d.join("physical.toml")).unwrap();
    let (milc::plant::PlantConfig::Physical(f), milc::plant::PlantConfig::Physical(g)) =
        (&fitted.plant, &given.plant)
    else {
        panic!("both physical: {written}");
    };
    // The conversion is the datasheet's, exactly.
    assert_eq!(f.screw_lead_mm, g.screw_lead_mm);
    assert_eq!(f.torque_constant_n_m_per_cmd, g.torque_constant_n_m_per_cmd);
    let close = |a: f64, b: f64, what: &str| {
        assert!(
            (a - b).abs() <= 0.02 * b.abs(),
            "{what}: {a} vs {b}\n{written}"
        );
    };
    close(f.table_mass_kg, g.table_mass_kg, "table mass");
    close(
        f.rotor_inertia_kg_m2 + f.screw_inertia_kg_m2,
        g.rotor_inertia_kg_m2 + g.screw_inertia_kg_m2,
        "motor-side inertia",
    );
    close(
        f.axial_stiffness_n_per_um,
        g.axial_stiffness_n_per_um,
        "stiffness",
    );
    // The inverse of the datasheet conversion, on the fitted values.
    let back = g.with_two_mass(&f.two_mass()).two_mass();
    let t = f.two_mass();
    for (a, b) in [
        (back.m_motor, t.m_motor),
        (back.m_table, t.m_table),
        (back.k_s, t.k_s),
        (back.c_s, t.c_s),
    ] {
        assert!((a - b).abs() <= 1e-12 * b.abs().max(1e-300), "{a} vs {b}");
    }
}
