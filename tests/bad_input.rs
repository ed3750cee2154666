//! Bad input through the real binary (issue 6, item 1): every file of the
//! corpus `tests/data/bad/` (one bad thing each, listed with the place and
//! message expected in `tests/data/bad/expected.toml`), and the defects that
//! need two files (a trial against the feedforward it played, repeated
//! trials against each other). Each must give exit status 2, a message that
//! names the file and the line (or key), no panic, and leave the folder
//! exactly as it was.

use std::path::Path;

use serde::Deserialize;

use crate::common::*;

#[derive(Debug, Deserialize)]
struct Case {
    file: String,
    role: String,
    at: String,
    message: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Corpus {
    case: Vec<Case>,
}

/// The `[trace]` section the corpus' `trace_*` files are read with: a
/// TwinCAT-Scope-like export (tab, the column row after a header block,
/// time in ms, positions in counts).
const CORPUS_TRACE: &str = r#"
[trace]
header_row = "Time"
time = { column = "Time [ms]", scale = 1e-3 }
y_m = { column = "ENC1.ActPos", scale = 1e-4 }
y_t = { column = "SCALE.ActPos", scale = 5e-5 }
"#;

fn corpus_dir() -> std::path::PathBuf {
    root().join("tests/data/bad")
}

fn corpus() -> Corpus {
    let text = std::fs::read_to_string(corpus_dir().join("expected.toml")).unwrap();
    toml::from_str(&text).expect("tests/data/bad/expected.toml")
}

/// Copy the good fixture's files into a fresh folder.
fn fresh(base: &Path) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for name in ["axis.toml", "ref.csv", "ff_00.csv", "trial_00.csv"] {
        std::fs::copy(base.join(name), dir.path().join(name)).unwrap();
    }
    dir
}

/// Run `args` in `dir` and check the refusal: exit 2, `at: ` and `message`
/// on stderr, no panic, the folder unchanged.
fn assert_refused(dir: &Path, args: &[&str], at: &str, message: &str, what: &str) {
    let before = snapshot(dir);
    let out = milc_cmd().current_dir(dir).args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{what}: `milc {}` should exit 2; stderr: {stderr}",
        args.join(" ")
    );
    assert!(!stderr.contains("panicked"), "{what}: panic: {stderr}");
    assert!(
        stderr.contains(&format!("{at}: ")),
        "{what}: stderr should name {at:?}: {stderr}"
    );
    assert!(
        stderr.contains(message),
        "{what}: stderr should say {message:?}: {stderr}"
    );
    assert_eq!(
        snapshot(dir),
        before,
        "{what}: the folder changed although the command failed"
    );
}

#[test]
fn every_corpus_file_is_refused_naming_file_and_line() {
    let c = corpus();
    // Every file of the corpus is a case (none is silently untested).
    let mut files: Vec<String> = std::fs::read_dir(corpus_dir())
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n != "expected.toml")
        .collect();
    files.sort();
    let mut listed: Vec<String> = c.case.iter().map(|k| k.file.clone()).collect();
    listed.sort();
    assert_eq!(files, listed, "tests/data/bad/ and expected.toml disagree");

    let base = fixture("");
    for case in &c.case {
        let dir = fresh(base.path());
        let d = dir.path();
        let src = corpus_dir().join(&case.file);
        let name = case.file.as_str();
        let what = format!("{} ({})", case.file, case.role);
        match case.role.as_str() {
            "trial" => {
                std::fs::copy(&src, d.join("trial_00.csv")).unwrap();
                let args = ["learn", "trial_00.csv", "--config", "axis.toml"];
                assert_refused(d, &args, &case.at, &case.message, &what);
                // Under its own name (not trial_NN.csv, no --out): the bad
                // content is still what is reported, at its line.
                std::fs::copy(&src, d.join(name)).unwrap();
                let args = ["learn", name, "--config", "axis.toml"];
                let at = case.at.replace("trial_00.csv", name);
                assert_refused(d, &args, &at, &case.message, &what);
            }
            "trace" => {
                let cfg = std::fs::read_to_string(d.join("axis.toml")).unwrap() + CORPUS_TRACE;
                std::fs::write(d.join("axis.toml"), cfg).unwrap();
                std::fs::copy(&src, d.join("trial_00.csv")).unwrap();
                let args = ["learn", "trial_00.csv", "--config", "axis.toml"];
                assert_refused(d, &args, &case.at, &case.message, &what);
            }
            "ff" => {
                std::fs::copy(&src, d.join("ff_00.csv")).unwrap();
                let args = ["learn", "trial_00.csv", "--config", "axis.toml"];
                assert_refused(d, &args, &case.at, &case.message, &what);
            }
            "sidecar" => {
                std::fs::copy(&src, d.join("ff_00.json")).unwrap();
                let args = ["learn", "trial_00.csv", "--config", "axis.toml"];
                assert_refused(d, &args, &case.at, &case.message, &what);
            }
            "reference" => {
                std::fs::copy(&src, d.join(name)).unwrap();
                let args = [
                    "init",
                    "--config",
                    "axis.toml",
                    "--reference",
                    name,
                    "--out",
                    "out",
                ];
                assert_refused(d, &args, &case.at, &case.message, &what);
                assert!(!d.join("out").exists(), "{what}: init created its folder");
            }
            "config" => {
                std::fs::copy(&src, d.join(name)).unwrap();
                let args = ["learn", "trial_00.csv", "--config", name];
                assert_refused(d, &args, &case.at, &case.message, &what);
                let args = ["build-model", "--config", name, "--out", "model.json"];
                assert_refused(d, &args, &case.at, &case.message, &what);
                let args = [
                    "init",
                    "--config",
                    name,
                    "--reference",
                    "ref.csv",
                    "--out",
                    ".",
                ];
                assert_refused(d, &args, &case.at, &case.message, &what);
            }
            "model" => {
                std::fs::copy(&src, d.join(name)).unwrap();
                let args = ["learn", "trial_00.csv", "--model", name];
                assert_refused(d, &args, &case.at, &case.message, &what);
            }
            "record" => {
                std::fs::copy(&src, d.join(name)).unwrap();
                let args = ["identify", name, "--out", "plant.toml"];
                assert_refused(d, &args, &case.at, &case.message, &what);
            }
            other => panic!("{what}: unknown role {other:?}"),
        }
    }
}

/// The good fixture's trial, edited by `edit`, written back.
fn edit_trial(dir: &Path, name: &str, edit: impl FnOnce(&mut milc::io::Trial)) {
    let cfg = axis_x();
    let mut t = milc::io::Trial::read(&dir.join("trial_00.csv"), Some(cfg.ts())).unwrap();
    edit(&mut t);
    std::fs::write(dir.join(name), t.to_csv()).unwrap();
}

#[test]
fn a_trial_that_did_not_play_its_feedforward_is_refused() {
    let base = fixture("");
    let learn = ["learn", "trial_00.csv", "--config", "axis.toml"];
    // r_d of the trial differs from ff_00.csv's r_d at sample 10 (line 12).
    let dir = fresh(base.path());
    edit_trial(dir.path(), "trial_00.csv", |t| t.r_d[10] += 0.01);
    assert_refused(
        dir.path(),
        &learn,
        "trial_00.csv:12",
        "(r_d): ",
        "r_d changed",
    );
    // r played differs (sample 50: line 52).
    let dir = fresh(base.path());
    edit_trial(dir.path(), "trial_00.csv", |t| t.r[50] += 1e-3);
    assert_refused(
        dir.path(),
        &learn,
        "trial_00.csv:52",
        "did not play this feedforward",
        "r changed",
    );
    // u played differs.
    let dir = fresh(base.path());
    edit_trial(dir.path(), "trial_00.csv", |t| t.u[7] = 0.5);
    assert_refused(dir.path(), &learn, "trial_00.csv:9", "(u): ", "u changed");
    // A shorter trial than its feedforward.
    let dir = fresh(base.path());
    edit_trial(dir.path(), "trial_00.csv", |t| {
        for v in [&mut t.r_d, &mut t.r, &mut t.u, &mut t.y_m, &mut t.y_t] {
            v.truncate(300);
        }
    });
    assert_refused(
        dir.path(),
        &learn,
        "trial_00.csv:302",
        "the trial has 300 samples but ff_00.csv",
        "length",
    );
}

#[test]
fn a_config_at_another_rate_than_the_trial_is_refused() {
    let base = fixture("");
    let dir = fresh(base.path());
    let text = std::fs::read_to_string(dir.path().join("axis.toml"))
        .unwrap()
        .replace("sample_rate_hz = 4000.0", "sample_rate_hz = 2000.0");
    std::fs::write(dir.path().join("axis.toml"), text).unwrap();
    assert_refused(
        dir.path(),
        &["learn", "trial_00.csv", "--config", "axis.toml"],
        "trial_00.csv:3:1",
        "sample_rate_hz = 2000",
        "rate",
    );
}

#[test]
fn repeated_trials_must_repeat_the_same_feedforward() {
    let base = fixture("");
    let dir = fresh(base.path());
    std::fs::remove_file(dir.path().join("ff_00.csv")).unwrap();
    edit_trial(dir.path(), "trial_00a.csv", |_| {});
    edit_trial(dir.path(), "trial_00b.csv", |t| t.u[20] = 0.3);
    assert_refused(
        dir.path(),
        &[
            "learn",
            "trial_00a.csv",
            "trial_00b.csv",
            "--config",
            "axis.toml",
            "--out",
            "ff_01.csv",
        ],
        "trial_00b.csv:22",
        "must repeat the same feedforward",
        "averaging",
    );
    // Trials of two iterations are not averaged.
    edit_trial(dir.path(), "trial_01.csv", |_| {});
    let out = milc_cmd()
        .current_dir(dir.path())
        .args([
            "learn",
            "trial_00a.csv",
            "trial_01.csv",
            "--config",
            "axis.toml",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("repeats of one iteration"));
}

#[test]
fn crlf_bom_and_extra_columns_are_accepted() {
    let base = fixture("");
    let dir = fresh(base.path());
    let d = dir.path();
    let text = std::fs::read_to_string(d.join("trial_00.csv")).unwrap();
    // Reorder nothing, add a column at the front and one at the end, CRLF, BOM.
    let mut out = String::from("\u{feff}");
    for (i, line) in text.lines().enumerate() {
        let (a, b) = if i == 0 {
            ("note", "extra")
        } else {
            ("x", "1.5")
        };
        out.push_str(&format!("{a},{line},{b}\r\n"));
    }
    std::fs::write(d.join("trial_00.csv"), out).unwrap();
    let cfg = std::fs::read_to_string(d.join("axis.toml")).unwrap();
    std::fs::write(
        d.join("axis.toml"),
        format!("\u{feff}{}", cfg.replace('\n', "\r\n")),
    )
    .unwrap();
    learn_in(d, &["trial_00.csv", "--config", "axis.toml"]).success();
    // The same numbers as from the plain file.
    let plain = fresh(base.path());
    learn_in(plain.path(), &["trial_00.csv", "--config", "axis.toml"]).success();
    assert_eq!(
        std::fs::read(d.join("ff_01.csv")).unwrap(),
        std::fs::read(plain.path().join("ff_01.csv")).unwrap()
    );
}

#[test]
fn an_edited_model_file_is_refused_by_its_digest() {
    let base = fixture("");
    let dir = fresh(base.path());
    let d = dir.path();
    milc_cmd()
        .current_dir(d)
        .args([
            "build-model",
            "--config",
            "axis.toml",
            "--out",
            "model.json",
        ])
        .args(["--samples", "50"])
        .assert()
        .success();
    // The model file works...
    learn_in(
        d,
        &["trial_00.csv", "--model", "model.json", "--out", "a.csv"],
    )
    .success();
    // ...and the same file with one number changed does not.
    let text = std::fs::read_to_string(d.join("model.json")).unwrap();
    let key = "\"ts\": ";
    let i = text.find(key).unwrap() + key.len();
    let j = i + text[i..].find([',', '\n']).unwrap();
    let edited = format!("{}0.0005{}", &text[..i], &text[j..]);
    assert_ne!(edited, text);
    std::fs::write(d.join("model.json"), edited).unwrap();
    assert_refused(
        d,
        &[
            "learn",
            "trial_00.csv",
            "--model",
            "model.json",
            "--out",
            "b.csv",
        ],
        "model.json",
        "[digest]: digest mismatch",
        "edited model",
    );
}
