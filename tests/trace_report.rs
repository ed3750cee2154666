//! Issue 13: `report` and `identify` read a recorded file through
//! `[trace]` as `learn` does, and a finding in a trace names the trace's
//! own line (after its header block, before decimation). The TwinCAT-Scope
//! fixture is `trace::twincat_export` (its format notes are there).

use std::path::Path;

use milc::io::{Feedforward, Trial};

use crate::common::*;
use crate::trace::{quantised, twincat_export, TWINCAT_TRACE};

/// Relative agreement of two figures: `|a - b| <= tol |b|` (exact zeros agree).
fn agree(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * b.abs()
}

/// `milc report . --format json` in `dir` (the run's axis.toml is read).
fn report_json(dir: &Path) -> serde_json::Value {
    json_of(
        milc_cmd()
            .current_dir(dir)
            .args(["report", ".", "--format", "json"]),
    )
}

/// Two folders of one run of two iterations: `native` holds the trials as
/// milc's CSV (quantised to the encoders' counts, as a drive records them),
/// `traced` the same trials as TwinCAT-Scope exports (5 header lines, ms,
/// counts, twice the controller's rate, starting early and running late)
/// with `[trace]` in its axis.toml. Both hold the same ff_00 and ff_01.
fn two_folders() -> (tempfile::TempDir, tempfile::TempDir) {
    let native = fixture("");
    let nd = native.path();
    let cfg = axis_x();
    let t0 = quantised(&Trial::read(&nd.join("trial_00.csv"), Some(cfg.ts())).unwrap());
    std::fs::write(nd.join("trial_00.csv"), t0.to_csv()).unwrap();
    learn_in(nd, &["trial_00.csv", "--config", "axis.toml"]).success();
    let ff1 = Feedforward::read(&nd.join("ff_01.csv"), None).unwrap();
    let t1 = quantised(&play_linear(&cfg, &ff1));
    std::fs::write(nd.join("trial_01.csv"), t1.to_csv()).unwrap();

    let traced = fixture(TWINCAT_TRACE);
    let td = traced.path();
    for f in ["ff_00.csv", "ff_01.csv", "ff_01.json"] {
        std::fs::copy(nd.join(f), td.join(f)).unwrap();
    }
    std::fs::write(td.join("trial_00.csv"), twincat_export(&t0, 100, 37)).unwrap();
    std::fs::write(td.join("trial_01.csv"), twincat_export(&t1, 7, 3)).unwrap();
    (native, traced)
}

/// The brief's item 1 for `report`: every figure of every iteration of the
/// traced run equals the native run's to 1e-9 relative, and the text
/// report is the same. The decimated, cut trace holds the same doubles as
/// the native file (integer counts times the same scale), r_d, r, u come
/// from the played ff, which the native trial holds to the last bit: the
/// figures are the same computation, and 1e-9 leaves room only for the
/// order of summation. Without [trace] applied, the report reads no
/// `r_d` column in the export and refuses (or, with the header skipped,
/// would average 2x as many samples): it failed before.
#[test]
fn a_twincat_scope_run_reports_the_figures_of_the_native_run() {
    let (native, traced) = two_folders();
    let a = report_json(native.path());
    let b = report_json(traced.path());
    let (ia, ib) = (&a["runs"][0]["iterations"], &b["runs"][0]["iterations"]);
    assert_eq!(ia.as_array().unwrap().len(), 2, "{a}");
    assert_eq!(ib.as_array().unwrap().len(), 2, "{b}");
    for j in 0..2 {
        assert_eq!(ia[j]["samples"], ib[j]["samples"], "iteration {j}");
        for key in [
            "rms_e_z_um",
            "max_e_z_um",
            "rms_e_c_um",
            "max_e_c_um",
            "rms_u_c",
        ] {
            let (x, y) = (ia[j][key].as_f64().unwrap(), ib[j][key].as_f64().unwrap());
            assert!(
                agree(y, x, 1e-9),
                "iteration {j} {key}: traced {y} native {x}"
            );
        }
        // Not trivially equal: the run learned (e_z of ff_01 differs from ff_00's).
        assert!(ia[j]["rms_e_z_um"].as_f64().unwrap() > 0.0);
    }
    assert_ne!(ia[0]["rms_e_z_um"], ia[1]["rms_e_z_um"]);
    let text = |d: &Path| {
        let o = milc_cmd()
            .current_dir(d)
            .args(["report", "."])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8(o.stdout).unwrap()
    };
    assert_eq!(text(traced.path()), text(native.path()));
    // The figures are drawn from the same signals (a plot reads the trials again).
    milc_cmd()
        .current_dir(traced.path())
        .args(["report", ".", "--plot", "figs.svg"])
        .assert()
        .success();
}

/// Repeats of one iteration through [trace]: averaged as learn averages
/// them, and a repeat whose recorded `r` is not the played one is refused
/// at the trace's own line and the column of `r`.
#[test]
fn report_through_trace_averages_repeats_and_places_a_mismatch_at_the_trace_line() {
    let traced = fixture(&(TWINCAT_TRACE.to_string() + R_LINE));
    let td = traced.path();
    let cfg = axis_x();
    let t = quantised(&Trial::read(&td.join("trial_00.csv"), Some(cfg.ts())).unwrap());
    let ff = Feedforward::read(&td.join("ff_00.csv"), None).unwrap();
    let export = twincat_export(&t, 7, 3);
    let (good, _) = with_recorded_r(&export, &ff.r, 7, 0, 0.0);
    std::fs::write(td.join("trial_00.csv"), &good).unwrap();
    let before = report_json(td);
    // trial_00a, trial_00b: the same export twice: the figures of one.
    std::fs::remove_file(td.join("trial_00.csv")).unwrap();
    std::fs::write(td.join("trial_00a.csv"), &good).unwrap();
    std::fs::write(td.join("trial_00b.csv"), &good).unwrap();
    let after = report_json(td);
    let (x, y) = (
        before["runs"][0]["iterations"][0]["rms_e_z_um"]
            .as_f64()
            .unwrap(),
        after["runs"][0]["iterations"][0]["rms_e_z_um"]
            .as_f64()
            .unwrap(),
    );
    // The mean of two equal signals is the signal (x + x) / 2 = x exactly.
    assert_eq!(y, x);
    assert_eq!(
        after["runs"][0]["iterations"][0]["repeats"]
            .as_array()
            .unwrap()
            .len(),
        2
    );
    // A recorded r off by 1 um (ten counts) at controller sample 150 of
    // trial_00b: refused (r is recorded in counts of 0.1 um) at its line.
    let (bad, line) = with_recorded_r(&export, &ff.r, 7, 150, 1e-3);
    std::fs::write(td.join("trial_00b.csv"), bad).unwrap();
    let o = milc_cmd()
        .current_dir(td)
        .args(["report", "."])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    // The column row is line 6, trace sample i is line 7 + i; sample 150
    // at twice the rate, 7 samples late, is trace sample 307: line 314,
    // and `AX1.SetPos` is the 5th field.
    assert_eq!(line, 314);
    assert!(
        e.contains("trial_00b.csv:314:5") && e.contains("(r)"),
        "{e}"
    );
}

/// `[trace]` maps the recorded position command `r` too (in counts of 0.1 um).
const R_LINE: &str = "r = { column = \"AX1.SetPos\", scale = 1e-4 }\n";

/// `export` (a [`twincat_export`] text) with a 5th column `AX1.SetPos`: the
/// played `r` in counts of 1e-4 mm at the trace rate (the mean of its
/// neighbours between controller samples, as the positions), `early` trace
/// samples before the motion, with controller sample `k` moved by `bump`
/// mm. Returns the text and the file line of that sample.
fn with_recorded_r(export: &str, r: &[f64], early: usize, k: usize, bump: f64) -> (String, usize) {
    let n = r.len();
    let mut r = r.to_vec();
    r[k] += bump;
    let counts: Vec<f64> = r.iter().map(|v| (v / 1e-4).round()).collect();
    let mut out = String::new();
    let mut i = 0usize;
    let mut line_of_k = 0;
    for (lineno, l) in export.lines().enumerate() {
        let numeric = l
            .split('\t')
            .next()
            .is_some_and(|f| f.parse::<f64>().is_ok());
        if l.starts_with("Time") {
            out.push_str(&format!("{l}\tAX1.SetPos\n"));
        } else if numeric && l.split('\t').count() == 4 {
            let c = if i < early {
                counts[0]
            } else if i - early >= 2 * (n - 1) {
                counts[n - 1]
            } else {
                let j = i - early;
                if j.is_multiple_of(2) {
                    if j / 2 == k {
                        line_of_k = lineno + 1;
                    }
                    counts[j / 2]
                } else {
                    ((counts[j / 2] + counts[j / 2 + 1]) / 2.0).round()
                }
            };
            out.push_str(&format!("{l}\t{c}\n"));
            i += 1;
        } else {
            out.push_str(&format!("{l}\n"));
        }
    }
    (out, line_of_k)
}

/// The brief's item 2 through `learn`: a bad cell at a known line of a
/// trace with 5 header lines names that line and its column; a recorded
/// `r` that does not match the played one names the trace's line of that
/// sample (after the header block, at twice the rate, 100 samples early)
/// and the column of `r`, not the native row index (`k + 2`, column 0),
/// which it named before.
#[test]
fn a_finding_in_a_trace_names_the_trace_line_and_column() {
    let traced = fixture(&(TWINCAT_TRACE.to_string() + R_LINE));
    let td = traced.path();
    let cfg = axis_x();
    let t = quantised(&Trial::read(&td.join("trial_00.csv"), Some(cfg.ts())).unwrap());
    let ff = Feedforward::read(&td.join("ff_00.csv"), None).unwrap();
    let export = twincat_export(&t, 100, 37);
    // The untouched export with r recorded learns.
    let (good, _) = with_recorded_r(&export, &ff.r, 100, 0, 0.0);
    std::fs::write(td.join("trial_00.csv"), &good).unwrap();
    learn_in(
        td,
        &["trial_00.csv", "--config", "axis.toml", "--out", "ok.csv"],
    )
    .success();

    // A bad value: trace sample 250 (line 7 + 250) of ENC1.ActPos (field 2).
    let bad: String = good
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i + 1 == 257 {
                let mut f: Vec<&str> = l.split('\t').collect();
                f[1] = "12x";
                f.join("\t") + "\n"
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    std::fs::write(td.join("trial_00.csv"), bad).unwrap();
    let e = stderr_of(
        &learn_in(
            td,
            &["trial_00.csv", "--config", "axis.toml", "--out", "x.csv"],
        )
        .code(2),
    );
    assert!(e.contains("trial_00.csv:257:2"), "{e}");

    // A mismatch: controller sample 150 = trace sample 100 + 2 * 150.
    let (text, line) = with_recorded_r(&export, &ff.r, 100, 150, 1e-3);
    assert_eq!(line, 7 + 400);
    std::fs::write(td.join("trial_00.csv"), text).unwrap();
    let e = stderr_of(
        &learn_in(
            td,
            &["trial_00.csv", "--config", "axis.toml", "--out", "x.csv"],
        )
        .code(2),
    );
    assert!(e.contains("trial_00.csv:407:5") && e.contains("(r)"), "{e}");
    assert!(!td.join("x.csv").exists());
}

/// `[trace]` for `identify`: the bench record (`data/`) as a TwinCAT-like
/// export (5 header lines, time in ms, positions in counts of 1 urad,
/// currents in counts of 0.1 mA and 10 uA, at twice the rate) identifies
/// the same plant as the native record. Both files are written from the
/// same integer counts, so the decimated trace holds the same doubles;
/// the sample period is the config's `1/2500` in one, the mean step of the
/// `t` column in the other, which differ by rounding (~1e-16 relative):
/// 1e-9 relative bounds what that can move a fit that converges to 1e-12.
#[test]
fn identify_through_trace_finds_the_parameters_of_the_native_record() {
    let d = tempfile::tempdir().unwrap();
    let d = d.path();
    // Eight periods of the multisine (one period is 2500 samples, 1 s).
    let n = 8 * 2500;
    let text = std::fs::read_to_string(data_dir().join("twomass_multisine_a.csv")).unwrap();
    let rows: Vec<Vec<f64>> = text
        .lines()
        .skip(1)
        .take(n)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    // t, x, tau, y_m, y_t: counts and scales.
    let scales = [1e-5, 1e-4, 1e-6, 1e-6];
    let counts: Vec<[f64; 4]> = rows
        .iter()
        .map(|r| std::array::from_fn(|c| (r[c + 1] / scales[c]).round()))
        .collect();
    let mut native = String::from("t,x,tau,y_m,y_t\n");
    for (k, c) in counts.iter().enumerate() {
        native.push_str(&format!(
            "{},{},{},{},{}\n",
            k as f64 / 2500.0,
            c[0] * scales[0],
            c[1] * scales[1],
            c[2] * scales[2],
            c[3] * scales[3]
        ));
    }
    std::fs::write(d.join("rec.csv"), native).unwrap();
    let mut trace = String::from(
        "Name\tIdent\nFile\tC:\\TwinCAT\\Scope\\ident.svdx\nStartRecord\t0\nEndRecord\t0\nSampleTime[ms]\t0.2\n",
    );
    trace.push_str("Time [ms]\tDRV1.CurrentRef\tDRV1.Current\tENC1.ActPos\tENC2.ActPos\n");
    for i in 0..2 * (n - 1) + 1 {
        let c: [f64; 4] = if i.is_multiple_of(2) {
            counts[i / 2]
        } else {
            std::array::from_fn(|j| ((counts[i / 2][j] + counts[i / 2 + 1][j]) / 2.0).round())
        };
        trace.push_str(&format!(
            "{}\t{}\t{}\t{}\t{}\n",
            i as f64 * 0.2,
            c[0],
            c[1],
            c[2],
            c[3]
        ));
    }
    std::fs::write(d.join("rec_trace.txt"), trace).unwrap();
    let axis = std::fs::read_to_string(root().join("configs/axis_x.toml"))
        .unwrap()
        .replace("sample_rate_hz = 4000.0", "sample_rate_hz = 2500.0");
    std::fs::write(d.join("axis.toml"), &axis).unwrap();
    std::fs::write(
        d.join("axis_trace.toml"),
        axis.clone()
            + r#"
[trace]
header_row = "Time"
time = { column = "Time [ms]", scale = 1e-3 }
x   = { column = "DRV1.CurrentRef", scale = 1e-5 }
tau = { column = "DRV1.Current", scale = 1e-4 }
y_m = { column = "ENC1.ActPos", scale = 1e-6 }
y_t = { column = "ENC2.ActPos", scale = 1e-6 }
"#,
    )
    .unwrap();
    let id = |rec: &str, cfg: &str| {
        json_of(
            milc_cmd()
                .current_dir(d)
                .args(["identify", rec, "--config", cfg, "--format", "json"]),
        )
    };
    let a = id("rec.csv", "axis.toml");
    let b = id("rec_trace.txt", "axis_trace.toml");
    let pa = a["plant"].as_object().unwrap();
    let mut compared = 0;
    for (k, va) in pa {
        if let (Some(x), Some(y)) = (va.as_f64(), b["plant"][k].as_f64()) {
            assert!(agree(y, x, 1e-9), "{k}: trace {y}, native {x}");
            compared += 1;
        }
    }
    assert!(compared >= 6, "{a}");
    let (fa, fb) = (
        a["px"]["resonances_hz"][0].as_f64().unwrap(),
        b["px"]["resonances_hz"][0].as_f64().unwrap(),
    );
    assert!(
        agree(fb, fa, 1e-9) && (60.0..90.0).contains(&fa),
        "{fa} {fb}"
    );

    // Without tau mapped there is nothing to take it from: refused, naming it.
    let no_tau = std::fs::read_to_string(d.join("axis_trace.toml"))
        .unwrap()
        .replace("tau = { column = \"DRV1.Current\", scale = 1e-4 }\n", "");
    std::fs::write(d.join("axis_no_tau.toml"), no_tau).unwrap();
    let o = milc_cmd()
        .current_dir(d)
        .args(["identify", "rec_trace.txt", "--config", "axis_no_tau.toml"])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("rec_trace.txt") && e.contains("`tau`"), "{e}");
}
