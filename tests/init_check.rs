//! `milc init` checks its own result (SPEC: RMS(P_z r_0 - r_d) <= 1e-6 of
//! the reference's span) and refuses, exit 2 and nothing written, when the
//! noncausal inverse cannot reproduce `r_d`.

use milc::io::{Feedforward, Reference};
use milc::plant::Blocks;
use milc::trajectory::SCurveOptions;

use crate::common::*;

fn move_5mm() -> SCurveOptions {
    SCurveOptions {
        step_mm: 5.0,
        steps: 1,
        dwell_s: 0.02,
        lead_in_s: 0.01,
        tail_s: 0.03,
        ..SCurveOptions::default()
    }
}

fn init_in(dir: &std::path::Path, r_d: Vec<f64>) -> assert_cmd::assert::Assert {
    let cfg = axis_x();
    let reference = Reference { ts: cfg.ts(), r_d };
    std::fs::write(dir.join("ref.csv"), reference.to_csv()).unwrap();
    std::fs::copy(root().join("configs/axis_x.toml"), dir.join("axis.toml")).unwrap();
    milc_cmd()
        .current_dir(dir)
        .args([
            "init",
            "--config",
            "axis.toml",
            "--reference",
            "ref.csv",
            "--out",
            "run",
        ])
        .assert()
}

/// The SPEC's figure, computed here from the written file and the model
/// (not from what init printed).
fn relative_miss(r_0: &Feedforward) -> f64 {
    let b = Blocks::from_config(&axis_x()).unwrap();
    let back = b.pz.forced_response(&[&r_0.r]).remove(0);
    let err: Vec<f64> = back.iter().zip(&r_0.r_d).map(|(a, b)| a - b).collect();
    let span = r_0.r_d.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
        - r_0.r_d.iter().cloned().fold(f64::INFINITY, f64::min);
    rms(&err) / span
}

#[test]
fn init_writes_an_inverse_that_meets_the_spec() {
    let dir = tempfile::tempdir().unwrap();
    let r_d = move_5mm().sample(axis_x().ts()).unwrap();
    let a = init_in(dir.path(), r_d).code(0);
    let out = String::from_utf8_lossy(&a.get_output().stdout).into_owned();
    assert!(out.contains("ok"), "{out}");
    let ff = Feedforward::read(&dir.path().join("run/ff_00.csv"), None).unwrap();
    // The regularised inverse (eps = 1e-14 against |P_z|^2 = 1 at DC) leaves
    // a residual ~eps times the reference: far below the SPEC's 1e-6.
    let miss = relative_miss(&ff);
    assert!(miss <= 1e-6, "RMS miss {miss:e} of the span");
}

/// The model starts at rest at 0 mm: a reference at absolute coordinates
/// (at rest at 100 mm, moving to 105 mm) cannot be reproduced from there;
/// the inverse's miss is about the offset itself (100 mm against a span of
/// 5 mm), far above 1e-6 of the span. Today's init wrote it, exit 0.
#[test]
fn init_refuses_a_reference_it_cannot_reproduce() {
    let dir = tempfile::tempdir().unwrap();
    let r_d: Vec<f64> = move_5mm()
        .sample(axis_x().ts())
        .unwrap()
        .iter()
        .map(|v| v + 100.0)
        .collect();
    let a = init_in(dir.path(), r_d).code(2);
    let err = String::from_utf8_lossy(&a.get_output().stderr).into_owned();
    assert!(err.contains("ref.csv"), "{err}");
    assert!(err.contains("RMS(P_z r_0 - r_d)"), "{err}");
    assert!(err.contains("at rest at 0 mm"), "the remedy: {err}");
    assert!(
        !dir.path().join("run/ff_00.csv").exists(),
        "nothing written"
    );
}
