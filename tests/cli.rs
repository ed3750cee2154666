//! The command line through the real binary: exit statuses 0/1/2, nothing
//! lost (atomic outputs, `--force` the only way to replace a feedforward,
//! `learn` never writes a trial, byte-identical repeats), and the checks
//! of issue 6 end to end: the divergence guard, feedforward limits,
//! alignment and trial averaging.

use std::path::Path;

use milc::config::AxisConfig;
use milc::io::{Feedforward, Trial};

use crate::common::*;

const LEARN: [&str; 3] = ["trial_00.csv", "--config", "axis.toml"];

fn stdout_of(a: &assert_cmd::assert::Assert) -> String {
    String::from_utf8_lossy(&a.get_output().stdout).into_owned()
}

#[test]
fn exit_0_writes_ff_and_sidecar_and_nothing_else() {
    let dir = fixture("");
    let d = dir.path();
    let before = snapshot(d);
    learn_in(d, &LEARN).code(0);
    let after = snapshot(d);
    let new: Vec<&String> = after.keys().filter(|k| !before.contains_key(*k)).collect();
    assert_eq!(new, ["ff_01.csv", "ff_01.json"]);
    for (k, v) in &before {
        assert_eq!(&after[k], v, "{k} changed");
    }
    let ff = Feedforward::read(&d.join("ff_01.csv"), Some(axis_x().ts())).unwrap();
    assert_eq!(ff.len(), 400);
    let side: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("ff_01.json")).unwrap()).unwrap();
    assert_eq!(side["iteration"], 1);
    assert!(side["predicted"]["rms_e_z_um"].as_f64().unwrap() >= 0.0);
}

#[test]
fn exit_2_for_usage_errors_and_nothing_written() {
    let dir = fixture("");
    let d = dir.path();
    let before = snapshot(d);
    // Neither --config nor --model, and no run configuration (axis.toml)
    // in the trial's folder: a usage error that says what to pass.
    let bare = fixture("");
    std::fs::remove_file(bare.path().join("axis.toml")).unwrap();
    let a = learn_in(bare.path(), &["trial_00.csv"]).code(2);
    assert!(stderr_of(&a).contains("--config"), "{}", stderr_of(&a));
    // A missing trial file.
    let a = learn_in(d, &["trial_07.csv", "--config", "axis.toml"]).code(2);
    assert!(stderr_of(&a).contains("trial_07.csv"));
    // An output named like a recorded trial.
    let a = learn_in(
        d,
        &[
            "trial_00.csv",
            "--config",
            "axis.toml",
            "--out",
            "trial_01.csv",
        ],
    )
    .code(2);
    assert!(stderr_of(&a).contains("never written"), "{}", stderr_of(&a));
    // An output over an input, even with --force.
    for out in ["ff_00.csv", "axis.toml"] {
        let a = learn_in(
            d,
            &[
                "trial_00.csv",
                "--config",
                "axis.toml",
                "--out",
                out,
                "--force",
            ],
        )
        .code(2);
        assert!(
            stderr_of(&a).contains("is an input of this"),
            "{}",
            stderr_of(&a)
        );
    }
    // A trial not named trial_NN.csv, without --out.
    std::fs::copy(d.join("trial_00.csv"), d.join("run.csv")).unwrap();
    let before_run = snapshot(d);
    let a = learn_in(d, &["run.csv", "--config", "axis.toml"]).code(2);
    assert!(stderr_of(&a).contains("--out"));
    assert_eq!(snapshot(d), before_run);
    std::fs::remove_file(d.join("run.csv")).unwrap();
    assert_eq!(snapshot(d), before);
}

#[test]
fn a_folder_where_the_output_goes_is_refused_and_leaves_no_file() {
    let dir = fixture("");
    let d = dir.path();
    // The output path is a folder: refused as bad usage before any work
    // (issue 15: exit 2, not a failed rename with exit 1), even with --force.
    std::fs::create_dir(d.join("ff_01.csv")).unwrap();
    let before = snapshot(d);
    let a = learn_in(d, &["trial_00.csv", "--config", "axis.toml", "--force"]).code(2);
    assert!(stderr_of(&a).contains("ff_01.csv"), "{}", stderr_of(&a));
    assert!(!stderr_of(&a).contains("panicked"));
    assert_eq!(snapshot(d), before, "no sidecar, no temporary file");
    assert_no_temp_files(d);
}

#[test]
fn only_force_replaces_an_existing_feedforward() {
    let dir = fixture("");
    let d = dir.path();
    std::fs::write(d.join("ff_01.csv"), b"old\n").unwrap();
    let a = learn_in(d, &LEARN).code(2);
    assert!(stderr_of(&a).contains("--overwrite"));
    assert_eq!(std::fs::read(d.join("ff_01.csv")).unwrap(), b"old\n");
    assert!(!d.join("ff_01.json").exists());
    // An existing sidecar alone also blocks.
    std::fs::remove_file(d.join("ff_01.csv")).unwrap();
    std::fs::write(d.join("ff_01.json"), b"{}").unwrap();
    learn_in(d, &LEARN).code(2);
    assert!(!d.join("ff_01.csv").exists());
    // --force replaces both.
    learn_in(d, &["trial_00.csv", "--config", "axis.toml", "--force"]).code(0);
    assert!(Feedforward::read(&d.join("ff_01.csv"), None).is_ok());
    assert_ne!(std::fs::read(d.join("ff_01.json")).unwrap(), b"{}");
    assert_no_temp_files(d);
    // init too.
    std::fs::write(d.join("ff_00.csv"), b"keep\n").unwrap();
    let init = |force: bool| {
        let mut c = milc_cmd();
        c.current_dir(d).args([
            "init",
            "--config",
            "axis.toml",
            "--reference",
            "ref.csv",
            "--out",
            ".",
        ]);
        if force {
            c.arg("--force");
        }
        c.assert()
    };
    init(false).code(2);
    assert_eq!(std::fs::read(d.join("ff_00.csv")).unwrap(), b"keep\n");
    // --out is a folder, never a file (not even with --force).
    let before = snapshot(d);
    let a = milc_cmd()
        .current_dir(d)
        .args(["init", "--config", "axis.toml", "--reference", "ref.csv"])
        .args(["--out", "trial_00.csv", "--force"])
        .assert()
        .code(2);
    assert!(stderr_of(&a).contains("folder"), "{}", stderr_of(&a));
    assert_eq!(snapshot(d), before);
    init(true).code(0);
    assert_ne!(std::fs::read(d.join("ff_00.csv")).unwrap(), b"keep\n");
}

#[test]
fn learning_twice_gives_identical_bytes() {
    let a = fixture("");
    let b = fixture("");
    learn_in(a.path(), &LEARN).success();
    learn_in(b.path(), &LEARN).success();
    for f in ["ff_01.csv", "ff_01.json"] {
        assert_eq!(
            std::fs::read(a.path().join(f)).unwrap(),
            std::fs::read(b.path().join(f)).unwrap(),
            "{f} differs between two runs on the same inputs"
        );
    }
    // And again in the same folder with --force: the same bytes.
    let first = std::fs::read(a.path().join("ff_01.csv")).unwrap();
    learn_in(
        a.path(),
        &["trial_00.csv", "--config", "axis.toml", "--force"],
    )
    .success();
    assert_eq!(std::fs::read(a.path().join("ff_01.csv")).unwrap(), first);
}

/// `extra` TOML appended to the shipped axis, parsed.
fn config_with(text: &str, path: &Path) -> AxisConfig {
    std::fs::write(path, text).unwrap();
    AxisConfig::load(path).unwrap()
}

/// Run `iterations` learn steps through the CLI in `dir` with the config
/// `learn_cfg`, each trial played on the nominal linear axis `plant`.
/// Returns the RMS e_z (um) of each trial and the last learn's assert.
fn iterate(
    dir: &Path,
    learn_cfg: &str,
    plant: &AxisConfig,
    iterations: usize,
    force: bool,
) -> (Vec<f64>, Option<assert_cmd::assert::Assert>) {
    let mut rms_um = Vec::new();
    for j in 0..iterations {
        let ff = Feedforward::read(&dir.join(format!("ff_{j:02}.csv")), None).unwrap();
        let trial = play_linear(plant, &ff);
        rms_um.push(rms(&trial.e_z()) * 1e3);
        let name = format!("trial_{j:02}.csv");
        std::fs::write(dir.join(&name), trial.to_csv()).unwrap();
        let out = milc_cmd()
            .current_dir(dir)
            .args(["learn", &name, "--config", learn_cfg])
            .args(force.then_some("--override-guard"))
            .output()
            .unwrap();
        if !out.status.success() {
            return (rms_um, Some(assert_cmd::assert::Assert::new(out)));
        }
    }
    (rms_um, None)
}

#[test]
fn the_guard_trips_on_a_diverging_loop_and_not_on_a_healthy_one() {
    // Healthy: the model is the plant.
    let dir = fixture("");
    let d = dir.path();
    let plant = AxisConfig::load(&d.join("axis.toml")).unwrap();
    let (rms_ok, fail) = iterate(d, "axis.toml", &plant, 4, false);
    assert!(
        fail.is_none(),
        "the guard tripped on a healthy loop: {rms_ok:?}"
    );
    assert!(rms_ok[3] < rms_ok[0], "{rms_ok:?}");

    // Diverging: w_s = 0, tiny w_r, and a model whose plant gain is off by 2
    // (masses halved: the model's P_x is twice the machine's).
    let dir = fixture("");
    let d = dir.path();
    let text = std::fs::read_to_string(d.join("axis.toml"))
        .unwrap()
        .replace("m_motor = 1.0e-4", "m_motor = 0.5e-4")
        .replace("m_table = 1.5e-4", "m_table = 0.75e-4")
        .replace("ws = 20.0", "ws = 0.0")
        .replace("wr = 1.0e-4", "wr = 1.0e-9");
    config_with(&text, &d.join("wrong.toml"));
    let (rms_bad, fail) = iterate(d, "wrong.toml", &plant, 8, false);
    let fail = fail.unwrap_or_else(|| panic!("the guard never tripped: {rms_bad:?}"));
    let err = stderr_of(&fail);
    assert_eq!(fail.get_output().status.code(), Some(2), "{err}");
    assert!(err.contains("diverging"), "{err}");
    assert!(
        err.contains("[learning") && !err.contains("raise w_s"),
        "{err}"
    );
    assert!(!err.contains("panicked"));
    // The refusal wrote nothing for the trial it refused.
    let last = rms_bad.len() - 1;
    assert!(!d.join(format!("ff_{:02}.csv", last + 1)).exists());
    // --override-guard learns anyway; forced on, the loop grows trial after trial.
    let dir = fixture("");
    let d = dir.path();
    config_with(&text, &d.join("wrong.toml"));
    let (rms_forced, fail) = iterate(d, "wrong.toml", &plant, 8, true);
    assert!(fail.is_none());
    for j in 2..rms_forced.len() {
        assert!(rms_forced[j] > rms_forced[j - 1], "{rms_forced:?}");
    }
    assert!(rms_forced[7] > 10.0 * rms_forced[1], "{rms_forced:?}");
    let side: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("ff_05.json")).unwrap()).unwrap();
    assert_eq!(side["guard"]["overridden"], true);
    // Without the sidecar's prediction, the previous trial alone trips it.
    std::fs::remove_file(d.join("ff_03.json")).unwrap();
    let a = learn_in(
        d,
        &["trial_03.csv", "--config", "wrong.toml", "--out", "x.csv"],
    )
    .code(2);
    let err = stderr_of(&a);
    assert!(
        err.contains("of the previous trial") && err.contains("trial_02.csv"),
        "{err}"
    );
    assert!(!d.join("x.csv").exists());
}

#[test]
fn the_guard_lets_the_shipped_simulated_loop_through() {
    // trials/: the nonlinear simulated axis (friction, noise), learned with
    // the shipped config: its measured errors miss the model's predictions
    // by 20x while converging, which is no divergence.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for e in std::fs::read_dir(root().join("trials")).unwrap().flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        // Keep what learn reads: trials, the ff played in each, and
        // ff_01.json (the sidecar of the first update).
        if name.starts_with("trial_") || name.ends_with(".csv") || name == "ff_01.json" {
            std::fs::copy(e.path(), d.join(&name)).unwrap();
        }
    }
    let cfg = root().join("configs/axis_x.toml");
    let cfg = cfg.to_str().unwrap();
    for j in 1..3 {
        let _ = std::fs::remove_file(d.join(format!("ff_{:02}.csv", j + 1)));
        let a = learn_in(d, &[&format!("trial_{j:02}.csv"), "--config", cfg]);
        let a = a.success();
        assert!(
            stdout_of(&a).contains("guard ok: RMS e_z"),
            "{}",
            stdout_of(&a)
        );
    }
}

#[test]
fn limits_refuse_by_default_and_clip_on_request() {
    // A limit on u that the first update exceeds.
    let dir = fixture("\n[limits]\nmax_u_mm_s = 1.0\nmax_r_dev_mm = 0.05\n");
    let d = dir.path();
    let before = snapshot(d);
    let a = learn_in(d, &LEARN).code(2);
    let err = stderr_of(&a);
    assert!(err.contains("limits.max_u_mm_s"), "{err}");
    assert!(err.contains("worst at index"), "{err}");
    assert!(err.contains("on_limit"), "{err}");
    assert_eq!(snapshot(d), before);

    let dir = fixture("\n[limits]\nmax_u_mm_s = 1.0\nmax_r_dev_mm = 0.05\non_limit = \"clip\"\n");
    let d = dir.path();
    let a = learn_in(d, &LEARN).code(0);
    assert!(stdout_of(&a).contains("clipped"), "{}", stdout_of(&a));
    let ff = Feedforward::read(&d.join("ff_01.csv"), None).unwrap();
    assert!(max_abs(&ff.u) <= 1.0 + 1e-12);
    let dev: Vec<f64> = ff.r.iter().zip(&ff.r_d).map(|(r, d)| r - d).collect();
    assert!(max_abs(&dev) <= 0.05 + 1e-12);
    let side: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("ff_01.json")).unwrap()).unwrap();
    assert_eq!(side["limits"]["clipped"], true);
    // The sidecar predicts the clipped feedforward, not the unclipped
    // minimiser: played on the model itself, the next trial is what it says,
    // and the guard lets the next update through.
    let plant = AxisConfig::load(&d.join("axis.toml")).unwrap();
    let next = play_linear(&plant, &ff);
    let measured = rms(&next.e_z()) * 1e3;
    let predicted = side["predicted"]["rms_e_z_um"].as_f64().unwrap();
    assert!(
        (measured - predicted).abs() <= 1e-6 * measured,
        "measured {measured} um, predicted {predicted} um"
    );
    std::fs::write(d.join("trial_01.csv"), next.to_csv()).unwrap();
    learn_in(d, &["trial_01.csv", "--config", "axis.toml"]).success();
}

#[test]
fn align_detects_and_corrects_a_delay_and_an_offset() {
    let dir = fixture("");
    let d = dir.path();
    learn_in(d, &LEARN).success();
    let good = std::fs::read(d.join("ff_01.csv")).unwrap();
    std::fs::rename(d.join("ff_01.csv"), d.join("good.csv")).unwrap();
    std::fs::remove_file(d.join("ff_01.json")).unwrap();
    // Encoder signals recorded 3 samples late, the table encoder 20 um off.
    let t = Trial::read(&d.join("trial_00.csv"), None).unwrap();
    let mut late = t.clone();
    late.y_m = milc::iteration::align::shift(&t.y_m, -3);
    late.y_t = milc::iteration::align::shift(&t.y_t, -3)
        .iter()
        .map(|y| y + 0.020)
        .collect();
    std::fs::write(d.join("trial_00.csv"), late.to_csv()).unwrap();
    // Without --align: refused for the offset (issue 22: beyond a few
    // encoder steps it would go into the feedforward), naming what
    // alignment found, and nothing written.
    let a = learn_in(d, &LEARN).code(2);
    let err = stderr_of(&a);
    assert!(err.contains("motor encoder (y_m) delay 3 samples"), "{err}");
    assert!(err.contains("table encoder (y_t) delay 3 samples"), "{err}");
    assert!(
        err.contains("y_t (table encoder) is offset by +0.0200"),
        "{err}"
    );
    assert!(!d.join("ff_01.csv").exists());
    // With --align: corrected, and the update is the one from the clean
    // trial, but for the last samples (the shift pads 3 samples at the end by
    // holding the last value; the stiff weights react there).
    let a = learn_in(d, &["trial_00.csv", "--config", "axis.toml", "--align"]).success();
    assert!(stdout_of(&a).contains("(corrected)"), "{}", stdout_of(&a));
    let fixed = Feedforward::read(&d.join("ff_01.csv"), None).unwrap();
    let clean = Feedforward::parse(&good, Path::new("good.csv"), None).unwrap();
    let n = clean.len() - 20;
    let du: f64 = fixed.u[..n]
        .iter()
        .zip(&clean.u[..n])
        .fold(0.0, |m, (a, b)| m.max((a - b).abs()));
    let scale = max_abs(&clean.u);
    assert!(du < 0.01 * scale, "u differs by {du} of {scale}");

    // A whole recording shifted against the played ff_00.csv.
    let dir = fixture("");
    let d = dir.path();
    let mut shifted = Trial::read(&d.join("trial_00.csv"), None).unwrap();
    for v in [
        &mut shifted.r_d,
        &mut shifted.r,
        &mut shifted.u,
        &mut shifted.y_m,
        &mut shifted.y_t,
    ] {
        *v = milc::iteration::align::shift(v, 5);
    }
    std::fs::write(d.join("trial_00.csv"), shifted.to_csv()).unwrap();
    let a = learn_in(d, &LEARN).code(2);
    assert!(stderr_of(&a).contains("--align"), "{}", stderr_of(&a));
    let a = learn_in(d, &["trial_00.csv", "--config", "axis.toml", "--align"]).success();
    assert!(
        stdout_of(&a).contains("recording delay -5 samples"),
        "{}",
        stdout_of(&a)
    );
}

#[test]
fn repeated_trials_are_averaged_and_their_noise_reported() {
    let dir = fixture("");
    let d = dir.path();
    let t = Trial::read(&d.join("trial_00.csv"), None).unwrap();
    let mut g = rng(6);
    let noisy = |t: &Trial, g: &mut rand::rngs::StdRng| {
        use rand::Rng;
        let mut n = t.clone();
        for y in n.y_t.iter_mut().chain(n.y_m.iter_mut()) {
            *y += g.random_range(-1e-3..1e-3);
        }
        n
    };
    let (a, b) = (noisy(&t, &mut g), noisy(&t, &mut g));
    std::fs::write(d.join("trial_00a.csv"), a.to_csv()).unwrap();
    std::fs::write(d.join("trial_00b.csv"), b.to_csv()).unwrap();
    let out = learn_in(
        d,
        &[
            "trial_00a.csv",
            "trial_00b.csv",
            "--config",
            "axis.toml",
            "--format",
            "json",
        ],
    )
    .success();
    let side: serde_json::Value = serde_json::from_slice(&out.get_output().stdout).unwrap();
    let nonrep = side["averaging"]["nonrepetitive_rms_e_z_um"]
        .as_f64()
        .unwrap();
    // Uniform noise of +-1 um: sigma = 0.577 um; the deviation from the mean
    // of two has sigma / sqrt(2) = 0.41 um.
    assert!(
        (0.3..0.5).contains(&nonrep),
        "non-repetitive part {nonrep} um"
    );
    assert_eq!(side["trials"].as_array().unwrap().len(), 2);
    // The average is what was learned from.
    let mean_yt: Vec<f64> = a
        .y_t
        .iter()
        .zip(&b.y_t)
        .map(|(x, y)| (x + y) / 2.0)
        .collect();
    let mean_ez: Vec<f64> = t.r_d.iter().zip(&mean_yt).map(|(r, y)| r - y).collect();
    let measured = side["measured"]["rms_e_z_um"].as_f64().unwrap();
    assert!((measured - rms(&mean_ez) * 1e3).abs() < 1e-9 * measured.max(1.0));
}

#[test]
fn build_model_never_writes_over_a_trial_or_a_feedforward() {
    let dir = fixture("");
    let d = dir.path();
    let before = snapshot(d);
    for out in ["trial_00.csv", "ff_00.csv", "ff_01.json", "axis.toml"] {
        let a = milc_cmd()
            .current_dir(d)
            .args(["build-model", "--config", "axis.toml", "--out", out])
            .assert()
            .code(2);
        assert!(stderr_of(&a).contains("refusing"), "{}", stderr_of(&a));
    }
    assert_eq!(snapshot(d), before);
}
