//! The run folder (issue 9): `milc init` writes the axis configuration it
//! used into the run folder, `learn` finds it there, refuses it when it
//! changed within the run, and the learning iteration is a library use case
//! that gives the CLI's answer without a process.

use std::path::{Path, PathBuf};

use milc::config::AxisConfig;
use milc::io::{Feedforward, Trial};
use milc::iteration::{iterate, read_inputs, History, Recorded};
use milc::run::{resolve, ConfigSource, RUN_CONFIG};

use crate::common::*;

/// A copy of the shipped `trials/` folder (a run made by `milc init`).
fn trials_copy() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for e in std::fs::read_dir(root().join("trials")).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, dir.path().join(p.file_name().unwrap())).unwrap();
    }
    dir
}

fn read(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn shipped_trials_folder_knows_its_axis() {
    let d = root().join("trials");
    let shipped = AxisConfig::load(&root().join("configs/axis_x.toml")).unwrap();
    let run = AxisConfig::load(&d.join(RUN_CONFIG)).unwrap();
    assert_eq!(run.digest(), shipped.digest());
    let side: serde_json::Value = serde_json::from_slice(&read(&d.join("ff_00.json"))).unwrap();
    assert_eq!(side["kind"], "init");
    assert_eq!(side["config_digest"], shipped.digest());
}

#[test]
fn learn_in_a_run_folder_equals_learn_with_the_config() {
    let dir = trials_copy();
    let d = dir.path();
    let cfg = root().join("configs/axis_x.toml");
    let a = learn_in(d, &["trial_02.csv", "--out", "x.csv"]).code(0);
    assert!(
        stderr_of(&a).contains(RUN_CONFIG),
        "learn says which config it used: {}",
        stderr_of(&a)
    );
    learn_in(
        d,
        &[
            "trial_02.csv",
            "--out",
            "y.csv",
            "--config",
            cfg.to_str().unwrap(),
        ],
    )
    .code(0);
    assert_eq!(read(&d.join("x.csv")), read(&d.join("y.csv")));
    assert_eq!(read(&d.join("x.json")), read(&d.join("y.json")));
}

#[test]
fn an_edited_config_of_a_run_without_records_is_refused_unless_accepted() {
    let dir = trials_copy();
    let d = dir.path();
    let p = d.join(RUN_CONFIG);
    let text = std::fs::read_to_string(&p).unwrap();
    // A comment is no change of the axis.
    std::fs::write(&p, format!("# tuned on the machine\n{text}")).unwrap();
    learn_in(d, &["trial_02.csv", "--out", "c.csv"]).code(0);
    // A weight is.
    let edited = text.replacen("ws = 20.0", "ws = 40.0", 1);
    assert_ne!(edited, text, "the shipped config sets ws = 20.0");
    std::fs::write(&p, &edited).unwrap();
    let before = snapshot(d);
    let a = learn_in(d, &["trial_02.csv", "--out", "e.csv"]).code(2);
    let msg = stderr_of(&a);
    assert!(msg.contains("changed since the run started"), "{msg}");
    assert!(
        msg.contains("ff_00.json"),
        "names the sidecar it compared with: {msg}"
    );
    assert_eq!(snapshot(d), before, "a refusal writes nothing");
    learn_in(
        d,
        &["trial_02.csv", "--out", "e.csv", "--accept-changed-model"],
    )
    .code(0);
    // The explicit --config overrides the run's (with a warning).
    let cfg = root().join("configs/axis_x_ideal.toml");
    let a = learn_in(
        d,
        &[
            "trial_02.csv",
            "--out",
            "g.csv",
            "--config",
            cfg.to_str().unwrap(),
        ],
    )
    .code(0);
    assert!(
        stderr_of(&a).contains("not the model this run learned with"),
        "{}",
        stderr_of(&a)
    );
}

#[test]
fn init_writes_a_run_folder_that_learn_and_simulate_use() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let cfg = root().join("configs/axis_x.toml");
    let refp = root().join("tests/data/reference/axis_x/ref.csv");
    milc_cmd()
        .args([
            "init",
            "--config",
            cfg.to_str().unwrap(),
            "--reference",
            refp.to_str().unwrap(),
        ])
        .arg("--out")
        .arg(&run)
        .assert()
        .code(0);
    // The copy is byte for byte the config given.
    assert_eq!(read(&run.join(RUN_CONFIG)), read(&cfg));
    // simulate and learn need no --config in the run folder.
    milc_cmd()
        .args(["simulate", "--ideal", "--ff"])
        .arg(run.join("ff_00.csv"))
        .arg("--out")
        .arg(run.join("trial_00.csv"))
        .assert()
        .code(0);
    let a = milc_cmd()
        .arg("learn")
        .arg(run.join("trial_00.csv"))
        .assert()
        .code(0);
    assert!(run.join("ff_01.csv").is_file(), "{}", stderr_of(&a));
    // A second init into the same folder with another axis is refused.
    let other = root().join("configs/axis_x_ideal.toml");
    milc_cmd()
        .args([
            "init",
            "--force",
            "--config",
            other.to_str().unwrap(),
            "--reference",
            refp.to_str().unwrap(),
        ])
        .arg("--out")
        .arg(dir.path().join("other"))
        .assert()
        .code(0);
    let before = snapshot(&run);
    let a = milc_cmd()
        .args([
            "init",
            "--config",
            other.to_str().unwrap(),
            "--reference",
            refp.to_str().unwrap(),
        ])
        .arg("--out")
        .arg(&run)
        .assert()
        .code(2);
    assert!(stderr_of(&a).contains("already"), "{}", stderr_of(&a));
    assert_eq!(snapshot(&run), before);
}

#[test]
fn resolve_prefers_the_given_config_and_names_the_source() {
    let dir = trials_copy();
    let d = dir.path();
    let r = resolve(None, d, false).unwrap();
    assert_eq!(r.source, ConfigSource::RunFolder);
    assert!(!r.changed_within_run);
    let given = root().join("configs/axis_x_ideal.toml");
    let r = resolve(Some(&given), d, false).unwrap();
    assert_eq!(r.source, ConfigSource::Given);
    assert!(r.changed_within_run, "the ideal axis is not the run's");
    let empty = tempfile::tempdir().unwrap();
    let e = resolve(None, empty.path(), false).unwrap_err();
    assert_eq!(e.exit_code(), 2);
}

/// The iteration without a process gives the CLI's bytes; the CLI is a
/// thin shell around it.
#[test]
fn iteration_use_case_gives_the_cli_answer() {
    let dir = trials_copy();
    let d = dir.path();
    learn_in(d, &["trial_02.csv", "--out", "cli.csv"]).code(0);
    let rc = resolve(None, d, false).unwrap();
    let settings = rc.learning_settings(None, None, false, false).unwrap();
    let trial = d.join("trial_02.csv");
    let (recorded, history) = read_inputs(std::slice::from_ref(&trial), rc.config.ts()).unwrap();
    assert!(
        recorded[0].played.is_some(),
        "ff_02.csv beside the trial is found"
    );
    assert!(
        history.previous_update.is_some(),
        "ff_02.json holds the prediction"
    );
    assert_eq!(history.previous_trials.len(), 1);
    let out = iterate(&settings, recorded, &history, Some(3)).unwrap();
    assert_eq!(out.ff.to_csv(), read(&d.join("cli.csv")));
    // The sidecar differs from the CLI's only in the trial's path as given.
    let ours: serde_json::Value = serde_json::from_slice(&out.sidecar_json()).unwrap();
    let cli: serde_json::Value = serde_json::from_slice(&read(&d.join("cli.json"))).unwrap();
    for k in [
        "predicted",
        "measured",
        "model_digest",
        "config_digest",
        "limits",
    ] {
        assert_eq!(ours[k], cli[k], "{k}");
    }
    // The guard's files are named as given (absolute here, relative there).
    // MILC: e_z and e_c, each against the prediction and the previous trial.
    assert_eq!(ours["guard"]["checks"].as_array().map(|c| c.len()), Some(4));
    for i in 0..4 {
        assert_eq!(
            ours["guard"]["checks"][i]["ratio"],
            cli["guard"]["checks"][i]["ratio"]
        );
    }
}

/// A trial whose error grew tenfold over the previous one is a typed
/// refusal (exit status 2, the guard's key), computed without a process.
#[test]
fn iteration_refuses_a_growing_error() {
    let cfg = axis_x();
    let path = root().join("configs/axis_x.toml");
    let rc = resolve(Some(&path), Path::new("."), false).unwrap();
    let settings = rc.learning_settings(None, None, false, false).unwrap();
    let reference = short_reference(&cfg, 400);
    let b = cfg.blocks().unwrap();
    let ff = milc::law::inverse::initial_feedforward(cfg.learning.method, &b, &reference).unwrap();
    let played: Trial = play_linear(&cfg, &ff);
    // The previous trial: the same task, with a tenth of this trial's error.
    let mut prev = played.clone();
    for (y, r) in prev.y_t.iter_mut().zip(&played.r_d) {
        *y = r - (r - *y) / 10.0;
    }
    let history = History {
        previous_update: None,
        previous_constrained: None,
        previous_trials: vec![(PathBuf::from("trial_00.csv"), prev)],
        recent_guards: vec![],
        warnings: vec![],
    };
    let rec = Recorded {
        path: PathBuf::from("trial_01.csv"),
        trial: played.clone(),
        played: Some((PathBuf::from("ff_01.csv"), ff.clone())),
    };
    let e = iterate(&settings, vec![rec.clone()], &history, Some(2)).unwrap_err();
    assert_eq!(e.exit_code(), 2);
    assert!(e.to_string().contains("diverging"), "{e}");
    // With --force the same iteration learns, and says the guard was overridden.
    let mut forced = settings.clone();
    forced.override_guard = true;
    let out = iterate(&forced, vec![rec], &history, Some(2)).unwrap();
    assert!(out.guard.overridden);
    let back = Feedforward::parse(&out.ff.to_csv(), Path::new("x.csv"), Some(cfg.ts()));
    assert!(back.is_ok());
}
