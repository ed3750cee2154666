//! A user's first day (issue 14, items 5, 6, 8): a shifted recording gets
//! one cause and one fix with a sign that reads right; every command names
//! each file it wrote; `simulate` says what it recorded; `--period-s` is
//! seconds in both commands that take a period.

use std::path::Path;

use milc::io::Trial;
use milc::iteration::align::shift;

use crate::common::*;

/// The fixture's trial with its whole recording shifted: `d > 0` makes
/// `recorded[k] = played[k - d]` (it lags by `d`), `d < 0` leads.
fn shifted_recording(d: &Path, by: i64) {
    let mut t = Trial::read(&d.join("trial_00.csv"), None).unwrap();
    for v in [&mut t.r_d, &mut t.r, &mut t.u, &mut t.y_m, &mut t.y_t] {
        *v = shift(v, -by);
    }
    std::fs::write(d.join("trial_00.csv"), t.to_csv()).unwrap();
}

const LEARN: [&str; 3] = ["trial_00.csv", "-c", "axis.toml"];

#[test]
fn a_shifted_recording_has_one_cause_and_one_fix() {
    for (by, verb) in [(3, "lags"), (-3, "leads")] {
        let dir = fixture("");
        let d = dir.path();
        shifted_recording(d, by);
        let a = learn_in(d, &LEARN).code(2);
        let err = stderr_of(&a);
        assert!(
            err.contains(&format!("the recording {verb} the played feedforward")),
            "{by}: {err}"
        );
        assert!(err.contains("by 3 samples"), "{by}: {err}");
        assert!(err.contains("pass --align"), "{by}: {err}");
        // One cause: not the other fix, and no negative count to decode.
        assert!(!err.contains("milc init"), "{by}: {err}");
        assert!(!err.contains("-3 samples"), "{by}: {err}");
        assert!(!d.join("ff_01.csv").exists());
        // The fix it names works.
        learn_in(d, &["trial_00.csv", "-c", "axis.toml", "--align"]).code(0);
    }
    // A reference that really changed (and is shifted too): the delay does
    // not explain it, so the message is the reference's, not --align's.
    let dir = fixture("");
    let d = dir.path();
    let mut t = Trial::read(&d.join("trial_00.csv"), None).unwrap();
    let n = t.len();
    t.r_d.iter_mut().for_each(|v| *v *= 1.5);
    std::fs::write(d.join("trial_00.csv"), t.to_csv()).unwrap();
    shifted_recording(d, 3);
    let err = stderr_of(&learn_in(d, &LEARN).code(2));
    assert!(err.contains("milc init"), "{err}");
    assert!(!err.contains("pass --align to shift"), "{err}");
    assert!(n > 100);
}

#[test]
fn report_of_a_file_is_bad_usage() {
    let dir = fixture("");
    let a = milc_cmd()
        .arg("report")
        .arg(dir.path().join("trial_00.csv"))
        .assert()
        .code(2);
    let err = stderr_of(&a);
    assert!(
        err.contains("is a file") && err.contains("folders of runs"),
        "{err}"
    );
}

/// The `milc: wrote PATH (...)` lines of a command's stderr, as paths.
fn wrote(a: &assert_cmd::assert::Assert) -> Vec<String> {
    stderr_of(a)
        .lines()
        .filter_map(|l| l.strip_prefix("milc: wrote "))
        .map(|l| l.rsplit_once(" (").map_or(l, |p| p.0).to_string())
        .collect()
}

#[test]
fn every_command_names_what_it_wrote_and_simulate_sums_up() {
    let d = tempfile::tempdir().unwrap();
    let p = |s: &str| d.path().join(s).display().to_string();
    let cfg = root().join("configs/axis_x.toml").display().to_string();
    let run = |args: &[&str]| milc_cmd().args(args).assert().code(0);
    let a = run(&[
        "trajectory",
        "-c",
        &cfg,
        "--out",
        &p("ref.csv"),
        "--steps",
        "1",
        "--step-mm",
        "2",
    ]);
    assert_eq!(wrote(&a), [p("ref.csv")]);
    let a = run(&[
        "init",
        "-c",
        &cfg,
        "--reference",
        &p("ref.csv"),
        "--out",
        &p("run"),
    ]);
    assert_eq!(
        wrote(&a),
        [p("run/ff_00.csv"), p("run/ff_00.json"), p("run/axis.toml")]
    );
    let a = run(&[
        "simulate",
        "--ff",
        &p("run/ff_00.csv"),
        "--out",
        &p("run/trial_00.csv"),
    ]);
    assert_eq!(wrote(&a), [p("run/trial_00.csv")]);
    // The summary: one line, its figures those of the file (an independent
    // reading of what was written), to the 4 decimals printed.
    let out = String::from_utf8_lossy(&a.get_output().stdout).into_owned();
    assert_eq!(out.lines().count(), 1, "{out}");
    let t = Trial::read(&d.path().join("run/trial_00.csv"), None).unwrap();
    let e_z = t.e_z();
    for want in [
        format!("{}: {} samples", p("run/trial_00.csv"), t.len()),
        format!("RMS e_z {:.4} um", rms(&e_z) * 1e3),
        format!("max |e_z| {:.4} um", max_abs(&e_z) * 1e3),
    ] {
        assert!(out.contains(&want), "{want}: {out}");
    }
    let a = run(&["learn", &p("run/trial_00.csv")]);
    assert_eq!(wrote(&a), [p("run/ff_01.csv"), p("run/ff_01.json")]);
    let a = run(&["report", &p("run"), "--plot", &p("fig.svg")]);
    assert_eq!(wrote(&a), [p("fig.svg")]);
    let a = run(&["build-model", "-c", &cfg, "--out", &p("model.json")]);
    assert_eq!(wrote(&a), [p("model.json")]);
    let a = run(&[
        "export",
        &p("run/ff_01.csv"),
        "--to",
        "halstreamer",
        "--out",
        &p("ff.hal"),
    ]);
    assert_eq!(wrote(&a), [p("ff.hal")]);
    let rec = data_dir()
        .join("twomass_multisine_a.csv")
        .display()
        .to_string();
    let a = run(&[
        "identify",
        &rec,
        "--plot",
        &p("bode.svg"),
        "--frf",
        &p("frf.csv"),
        "--out",
        &p("plant.toml"),
    ]);
    assert_eq!(wrote(&a), [p("bode.svg"), p("frf.csv"), p("plant.toml")]);
    let a = run(&[
        "certify",
        "-c",
        &cfg,
        "--frf",
        &p("frf.csv"),
        "--plot",
        &p("cert.svg"),
    ]);
    assert_eq!(wrote(&a), [p("cert.svg")]);
    // Each named file exists.
    for f in [
        "ref.csv",
        "run/ff_01.json",
        "fig.svg",
        "model.json",
        "ff.hal",
        "plant.toml",
        "cert.svg",
    ] {
        assert!(d.path().join(f).is_file(), "{f}");
    }
}

#[test]
fn period_s_is_seconds_in_simulate_and_identify() {
    let d = tempfile::tempdir().unwrap();
    let p = |s: &str| d.path().join(s);
    let cfg = root().join("configs/axis_x.toml");
    let sim = |flag: &str, out: &Path| {
        milc_cmd()
            .args([
                "simulate",
                "--excite",
                "multisine",
                "--f-max",
                "400",
                flag,
                "0.25",
                "--periods",
                "4",
                "-c",
            ])
            .arg(&cfg)
            .arg("--out")
            .arg(out)
            .assert()
            .code(0);
    };
    sim("--period-s", &p("a.csv"));
    // The old spelling, the same unit (seconds) and the same record.
    sim("--period", &p("b.csv"));
    assert_eq!(
        std::fs::read(p("a.csv")).unwrap(),
        std::fs::read(p("b.csv")).unwrap()
    );
    // identify reads the period in seconds too, and agrees with the old
    // samples spelling: 0.25 s at 4 kHz is 1000 samples.
    let ident = |args: &[&str]| {
        let mut c = milc_cmd();
        c.arg("identify")
            .arg(p("a.csv"))
            .args(args)
            .args(["--format", "json"]);
        json_of(&mut c)
    };
    let by_s = ident(&["--period-s", "0.25"]);
    let by_n = ident(&["--period", "1000"]);
    assert_eq!(by_s, by_n);
    assert!(by_s.to_string().contains("1000"), "{by_s}");
    // A period that is not a whole number of samples is bad usage.
    let a = milc_cmd()
        .arg("identify")
        .arg(p("a.csv"))
        .args(["--period-s", "0.00033"])
        .assert()
        .code(2);
    assert!(stderr_of(&a).contains("whole number"), "{}", stderr_of(&a));
    // Both helps say the unit, the old spelling, and show an example.
    for cmd in ["simulate", "identify"] {
        let h = milc_cmd().args([cmd, "--help"]).assert().code(0);
        let h = String::from_utf8_lossy(&h.get_output().stdout).into_owned();
        assert!(h.contains("--period-s <SECONDS>"), "{cmd}: {h}");
        assert!(h.contains("old --period"), "{cmd}: {h}");
        assert!(h.contains("Example"), "{cmd}: {h}");
    }
}

/// `-c` is `--config` wherever a subcommand takes one, and every
/// subcommand's help ends with an example.
#[test]
fn every_subcommand_has_an_example_and_c_for_config() {
    let h = milc_cmd().arg("--help").assert().code(0);
    let top = String::from_utf8_lossy(&h.get_output().stdout).into_owned();
    let subs: Vec<String> = top
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .filter(|s| s != "help")
        .collect();
    assert!(subs.len() >= 9, "{subs:?}");
    for s in &subs {
        let h = milc_cmd().args([s.as_str(), "--help"]).assert().code(0);
        let h = String::from_utf8_lossy(&h.get_output().stdout).into_owned();
        assert!(h.contains("Example"), "{s}: no example");
        assert!(
            h.contains(&format!("milc {s}")),
            "{s}: the example is not of {s}"
        );
        if h.contains("--config") {
            assert!(h.contains("-c, --config"), "{s}: --config without -c");
        }
    }
}
