//! A user's first day on a real machine (issue 14): a reference at absolute
//! coordinates, a reference without rest at its edges, and the unit and
//! sign slips of a first recording, each caught before any update.

use std::path::{Path, PathBuf};

use milc::io::{Feedforward, Reference, Trial};

use crate::common::*;

/// `milc trajectory` of a short move (0 -> `step` mm and back, 1001 samples
/// at 4 kHz, as trials/ uses), shifted by `origin` mm.
pub(crate) fn reference(dir: &Path, name: &str, step: f64, origin: f64) -> PathBuf {
    let raw = dir.join(format!("{name}.raw.csv"));
    let cfg = root().join("configs/axis_x.toml");
    milc_cmd()
        .args(["trajectory", "-c", cfg.to_str().unwrap(), "--steps", "1"])
        .args([
            "--step-mm",
            &step.to_string(),
            "--dwell",
            "0.02",
            "--lead-in",
            "0.01",
            "--tail",
            "0.06",
        ])
        .arg("--out")
        .arg(&raw)
        .assert()
        .code(0);
    let mut r = Reference::read(&raw, None).unwrap();
    r.r_d.iter_mut().for_each(|v| *v += origin);
    let p = dir.join(format!("{name}.csv"));
    std::fs::write(&p, r.to_csv()).unwrap();
    p
}

/// `init` then `iterations` rounds of simulate + learn in `run`; the RMS
/// e_z of every trial, um.
pub(crate) fn run_loop(config: &Path, refp: &Path, run: &Path, iterations: usize) -> Vec<f64> {
    milc_cmd()
        .args([
            "init",
            "-c",
            config.to_str().unwrap(),
            "--reference",
            refp.to_str().unwrap(),
        ])
        .arg("--out")
        .arg(run)
        .assert()
        .code(0);
    let mut rms = Vec::new();
    for j in 0..=iterations {
        let ff = run.join(format!("ff_{j:02}.csv"));
        let trial = run.join(format!("trial_{j:02}.csv"));
        milc_cmd()
            .arg("simulate")
            .arg("--ff")
            .arg(&ff)
            .arg("--out")
            .arg(&trial)
            .assert()
            .code(0);
        let t = Trial::read(&trial, None).unwrap();
        rms.push(milc::metrics::rms(&t.e_z()) * 1e3);
        if j < iterations {
            let a = milc_cmd().arg("learn").arg(&trial).assert();
            let out = a.get_output();
            assert!(
                out.status.success(),
                "learn {}: {}",
                trial.display(),
                String::from_utf8_lossy(&out.stderr)
            );
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(!err.contains("plausibility"), "{err}");
        }
    }
    rms
}

#[test]
fn absolute_coordinates_learn_as_from_zero() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = root().join("configs/axis_x.toml");
    // The lead error's pitch is 10 mm: at 100 mm its sine has the phase it
    // has at 0, so the two runs differ only by where the axis stands.
    let r0 = reference(d, "ref0", 20.0, 0.0);
    let r100 = reference(d, "ref100", 20.0, 100.0);
    let at0 = run_loop(&cfg, &r0, &d.join("run0"), 10);
    let at100 = run_loop(&cfg, &r100, &d.join("run100"), 10);
    // The first feedforward stays near r_d: the inverse corrects the
    // table's lag (um), it does not step from 0 to 100 mm.
    let ff = Feedforward::read(&d.join("run100/ff_00.csv"), None).unwrap();
    let worst =
        ff.r.iter()
            .zip(&ff.r_d)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
    assert!(worst < 1.0, "|r_0 - r_d| up to {worst} mm");
    let side: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("run100/ff_01.json")).unwrap()).unwrap();
    assert_eq!(side["origin_mm"], 100.0);
    // Learning converges as from 0: the same error after 10 iterations
    // within 10 % (the runs differ by the lead error's slope term, 2 um
    // over 100 mm, and quantisation at other positions).
    let (a, b) = (at0[10], at100[10]);
    assert!(at0[10] < 0.01 * at0[0], "the loop converges: {at0:?}");
    assert!(
        (a - b).abs() <= 0.1 * a,
        "RMS e_z(10): {a} um from 0, {b} um from 100 mm"
    );
}

#[test]
fn a_reference_that_starts_moving_is_refused() {
    // (A move that ends in its last sample is handled, one that ends moving
    // is refused: tests/one_way.rs.)
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = root().join("configs/axis_x.toml");
    let full = Reference::read(&reference(d, "full", 20.0, 0.0), None).unwrap();
    let p = d.join("cut.csv");
    // A reference that starts in the middle of its motion.
    let mid = full.r_d.iter().position(|&v| v > 10.0).unwrap();
    let moving = Reference {
        ts: full.ts,
        r_d: full.r_d[mid..].to_vec(),
    };
    std::fs::write(&p, moving.to_csv()).unwrap();
    let msg = init_refused(&cfg, &p, &d.join("mid"));
    assert!(msg.contains("start at rest"), "{msg}");
}

/// `milc init` of `refp` into `out`, which must refuse (exit 2); its stderr.
pub(crate) fn init_refused(cfg: &Path, refp: &Path, out: &Path) -> String {
    let a = milc_cmd()
        .arg("init")
        .arg("-c")
        .arg(cfg)
        .arg("--reference")
        .arg(refp)
        .arg("--out")
        .arg(out)
        .assert()
        .code(2);
    stderr_of(&a)
}

/// A copy of trials/ with trial_02.csv rewritten by `edit`; `learn` on it
/// must refuse (exit 2) naming `cause`, and write nothing.
fn refused(edit: impl Fn(&mut Trial), cause: &str) {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for e in std::fs::read_dir(root().join("trials")).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, d.join(p.file_name().unwrap())).unwrap();
    }
    let p = d.join("trial_02.csv");
    let mut t = Trial::read(&p, None).unwrap();
    edit(&mut t);
    std::fs::write(&p, t.to_csv()).unwrap();
    let before = snapshot(d);
    let a = learn_in(d, &["trial_02.csv", "--out", "next.csv"]).code(2);
    let msg = stderr_of(&a);
    assert!(msg.contains(cause), "expected {cause:?} in: {msg}");
    assert!(msg.contains("nothing was learned"), "{msg}");
    assert_eq!(snapshot(d), before, "a refusal writes nothing");
}

#[test]
fn unit_and_sign_slips_are_refused_before_any_update() {
    refused(
        |t| t.y_t.iter_mut().for_each(|v| *v *= 1000.0),
        "y_t looks like um",
    );
    // y_m in rad of a 10 mm pitch screw: angle = y * 2 pi / 10.
    refused(
        |t| {
            t.y_m
                .iter_mut()
                .for_each(|v| *v *= 2.0 * std::f64::consts::PI / 10.0)
        },
        "y_m moves 0.6283 times",
    );
    refused(
        |t| t.y_t.iter_mut().for_each(|v| *v = -*v),
        "y_t counts the other way",
    );
}

/// Thirty iterations of the shipped axis's simulated loop trip none of the
/// first-day checks (and no guard): the thresholds leave a healthy loop alone.
#[test]
fn thirty_healthy_iterations_pass_every_check() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = root().join("configs/axis_x.toml");
    let r = reference(d, "ref", 5.0, 0.0);
    let rms = run_loop(&cfg, &r, &d.join("run"), 30);
    let best = rms.iter().cloned().fold(f64::INFINITY, f64::min);
    assert!(rms[30] <= 1.5 * best, "no growth over 30 trials: {rms:?}");
}

/// Dense paths refuse before they allocate, with the estimate and the
/// O(N) alternative: exit 2, no abort (exit 134) in the allocator.
#[test]
fn dense_paths_refuse_with_the_estimate() {
    let cfg = root().join("configs/axis_x.toml");
    let a = milc_cmd()
        .args([
            "build-model",
            "-c",
            cfg.to_str().unwrap(),
            "--samples",
            "400000",
        ])
        .assert()
        .code(2);
    let msg = stderr_of(&a);
    assert!(msg.contains("GiB") && msg.contains("--samples"), "{msg}");
    let dir = tempfile::tempdir().unwrap();
    let n = 400_000;
    let z = vec![0.0; n];
    let t = Trial {
        ts: 2.5e-4,
        r_d: z.clone(),
        r: z.clone(),
        u: z.clone(),
        y_m: z.clone(),
        y_t: z,
        u_c: None,
        tau: None,
    };
    std::fs::write(dir.path().join("trial_00.csv"), t.to_csv()).unwrap();
    let a = learn_in(
        dir.path(),
        &[
            "trial_00.csv",
            "-c",
            cfg.to_str().unwrap(),
            "--solver",
            "lifted",
        ],
    )
    .code(2);
    let msg = stderr_of(&a);
    assert!(
        msg.contains("GiB") && msg.contains("--solver riccati"),
        "{msg}"
    );
    assert!(!dir.path().join("ff_01.csv").exists());
}

/// Messages that point at the cause: `t` in ms, and `t` written with too
/// few decimals to resolve the sample period.
#[test]
fn time_column_slips_are_named() {
    for (edit, cause) in [
        (1000.0, "looks like milliseconds"),
        (0.0, "too few decimals"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let t = Trial::read(&root().join("trials/trial_00.csv"), None).unwrap();
        let text = String::from_utf8(t.to_csv()).unwrap();
        let mut out = String::new();
        for (i, line) in text.lines().enumerate() {
            if i == 0 {
                out.push_str(line);
            } else {
                let (t0, rest) = line.split_once(',').unwrap();
                let v: f64 = t0.parse().unwrap();
                let cell = if edit > 0.0 {
                    format!("{}", v * edit)
                } else {
                    format!("{v:.3}")
                };
                out.push_str(&format!("{cell},{rest}"));
            }
            out.push('\n');
        }
        assert!(text.starts_with("t,"), "t is the first column");
        std::fs::write(dir.path().join("trial_00.csv"), out).unwrap();
        let cfg = root().join("configs/axis_x.toml");
        let a = learn_in(dir.path(), &["trial_00.csv", "-c", cfg.to_str().unwrap()]).code(2);
        assert!(stderr_of(&a).contains(cause), "{}", stderr_of(&a));
    }
}
