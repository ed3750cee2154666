//! Issue 23's leftovers, each a test that fails without its fix: the
//! fuzz hang (a PRBS bit held for usize::MAX samples), item 16 (identify
//! writes only a [plant] that loads) and item 17's three messages
//! (`start = "time"` on a trace whose clock is off, one line with another
//! delimiter, certify on a one-line FRF).

use std::path::Path;
use std::time::Duration;

use milc::io::trace::{self, TraceMapping};
use milc::io::{Feedforward, Trial};

use crate::attack2::measured_frf;
use crate::common::*;
use crate::safe_writes::expect;

fn mapping(section: &str) -> TraceMapping {
    let text = std::fs::read_to_string(root().join("configs/axis_x.toml")).unwrap() + section;
    let cfg = milc::config::AxisConfig::parse(&text, Path::new("axis.toml")).unwrap();
    cfg.trace.expect("the section has [trace]")
}

/// The fixture's trial as a tab trace `t y_m y_t` at the controller's
/// rate, `early` samples of rest before it, the time column from
/// `t0 + 0` in steps of `ts`.
fn tab_trace(t: &Trial, early: usize, t0: f64) -> String {
    let mut s = String::from("t\ty_m\ty_t\n");
    for i in 0..early + t.len() {
        let k = i.saturating_sub(early);
        s.push_str(&format!(
            "{}\t{}\t{}\n",
            t0 + i as f64 * t.ts,
            t.y_m[k],
            t.y_t[k]
        ));
    }
    s
}

fn section(offset: f64) -> String {
    format!(
        "\n[trace]\ndelimiter = \"\\t\"\ntime = {{ column = \"t\", offset = {offset:e} }}\ny_m = {{ column = \"y_m\" }}\ny_t = {{ column = \"y_t\" }}\nstart = \"time\"\n"
    )
}

/// Item 17: a scope started 25 ms (100 samples) before the feedforward,
/// its t = 0 at its own first row, read with start = "time", was cut
/// 25 ms early and refused as "wrong units". Now it is refused naming the
/// 25 ms and the offset; the offset it names reads the trial exactly (the
/// independent check: the same samples as the native trial).
#[test]
fn start_time_on_a_trace_whose_clock_is_off_names_the_offset() {
    let base = fixture("");
    let cfg = axis_x();
    let t = Trial::read(&base.path().join("trial_00.csv"), Some(cfg.ts())).unwrap();
    let ff = Feedforward::read(&base.path().join("ff_00.csv"), None).unwrap();
    let text = tab_trace(&t, 100, 0.0);
    let played = Some(trace::Played { ff: &ff, y_m: None });
    let read = |m: &TraceMapping| {
        let tab = trace::parse_trace(text.as_bytes(), Path::new("s.csv"), m).unwrap();
        trace::trial_from_trace(&tab, Path::new("s.csv"), m, cfg.ts(), played)
    };
    let e = read(&mapping(&section(0.0))).unwrap_err();
    let msg = e.to_string();
    assert_eq!(e.exit_code(), 2);
    // Line 102: the header, 100 rows of rest, then the feedforward's first sample.
    assert!(msg.starts_with("s.csv:102:1: "), "{msg}");
    assert!(
        msg.contains("25.0 ms before") && msg.contains("offset = -2.5e-2"),
        "{msg}"
    );
    assert!(!msg.contains("wrong units"), "{msg}");
    // The offset it names: t = 0 at the 101st row, the trial as recorded.
    let (got, rep) = read(&mapping(&section(-0.025))).unwrap();
    assert_eq!(rep.start_shift_samples, 100);
    assert_eq!(got.y_m, t.y_m);
    assert_eq!(got.y_t, t.y_t);
    // A trace whose clock is the controller's (negative times before the
    // motion) passes as before.
    let good = tab_trace(&t, 100, -100.0 * cfg.ts());
    let m = mapping(&section(0.0));
    let tab = trace::parse_trace(good.as_bytes(), Path::new("s.csv"), &m).unwrap();
    let (got, _) = trace::trial_from_trace(&tab, Path::new("s.csv"), &m, cfg.ts(), played).unwrap();
    assert_eq!(got.y_m, t.y_m);
}

/// Item 17: one `;`-separated line in a tab trace was "a number with a
/// unit"; now the message says the line's delimiter differs, at its line.
#[test]
fn a_line_with_another_delimiter_is_named() {
    let base = fixture("");
    let cfg = axis_x();
    let t = Trial::read(&base.path().join("trial_00.csv"), Some(cfg.ts())).unwrap();
    let mut lines: Vec<String> = tab_trace(&t, 0, 0.0).lines().map(String::from).collect();
    lines[50] = lines[50].replace('\t', ";");
    let text = lines.join("\n") + "\n";
    let m = mapping(&section(0.0).replace("delimiter = \"\\t\"\n", ""));
    let e = trace::parse_trace(text.as_bytes(), Path::new("s.csv"), &m).unwrap_err();
    let msg = e.to_string();
    assert!(msg.starts_with("s.csv:51:1: "), "{msg}");
    assert!(
        msg.contains("';'-separated, the trace tab-separated") && !msg.contains("unit"),
        "{msg}"
    );
}

/// Item 17: certify on a one-line FRF said "no filter needed"; it is now
/// refused (2) naming the file and the line, and writes no figure.
#[test]
fn certify_refuses_a_one_line_frf() {
    let dir = fixture("");
    let d = dir.path();
    measured_frf(d);
    let text = std::fs::read_to_string(d.join("frf.csv")).unwrap();
    let one: Vec<&str> = text.lines().take(2).collect();
    std::fs::write(d.join("one.csv"), one.join("\n") + "\n").unwrap();
    let e = expect(
        d,
        &[
            "certify",
            "-c",
            "axis.toml",
            "--frf",
            "one.csv",
            "--plot",
            "c.svg",
        ],
        2,
        "one line",
    );
    assert!(e.contains("one.csv") && e.contains("one line"), "{e}");
    assert!(!e.contains("no filter needed"), "{e}");
}

/// Item 16: `identify --orders 33/33,3/3 --out p.toml` wrote a [plant]
/// that build-model refuses (at most 32 coefficients). Orders beyond the
/// bound are refused at once, and a fit whose delay pushes it past the
/// bound (31/31 plus a fitted delay) is refused by the same check
/// build-model applies; nothing is written. The default orders still
/// write a [plant] that build-model takes (the other side of the check).
#[test]
fn identify_writes_only_a_plant_that_loads() {
    let dir = fixture("");
    let d = dir.path();
    measured_frf(d);
    let tf = ["identify", "rec.csv", "-c", "axis.toml", "--model", "tf"];
    for orders in ["33/33,3/3", "3/3,40/40"] {
        let mut args = tf.to_vec();
        args.extend(["--orders", orders, "--force-plant", "--out", "p.toml"]);
        let e = expect(d, &args, 2, orders);
        assert!(
            e.contains("--orders") && e.contains("32 coefficients"),
            "{orders}: {e}"
        );
    }
    let mut args = tf.to_vec();
    args.extend(["--orders", "31/31,3/3", "--force-plant", "--out", "p.toml"]);
    let e = expect(d, &args, 2, "31/31 with a delay");
    assert!(e.contains("--orders") && e.contains("[plant.px]"), "{e}");
    let mut args = tf.to_vec();
    args.extend(["--force-plant", "--out", "p.toml"]);
    milc_cmd().current_dir(d).args(&args).assert().success();
    let cfg = std::fs::read_to_string(d.join("axis.toml")).unwrap();
    let (head, rest) = cfg.split_once("[plant]").unwrap();
    let tail = &rest[rest.find("\n[").unwrap()..];
    let plant = std::fs::read_to_string(d.join("p.toml")).unwrap();
    std::fs::write(d.join("tf.toml"), format!("{head}{plant}{tail}")).unwrap();
    milc_cmd()
        .current_dir(d)
        .args(["build-model", "-c", "tf.toml", "--out", "m.json"])
        .timeout(Duration::from_secs(60))
        .assert()
        .success();
}

/// The fuzz target's hang: `--excite prbs --f-max 1e-300` held one bit
/// for usize::MAX samples and never ended. It is refused by name at once.
#[test]
fn a_prbs_slower_than_its_period_is_refused() {
    let dir = fixture("");
    let d = dir.path();
    for f_max in ["1e-300", "5"] {
        let e = expect(
            d,
            &[
                "simulate",
                "-c",
                "axis.toml",
                "--excite",
                "prbs",
                "--f-min",
                "0",
                "--f-max",
                f_max,
                "--period-s",
                "0.1",
                "--periods",
                "2",
                "--out",
                "id.csv",
            ],
            2,
            f_max,
        );
        assert!(
            e.contains(&format!("--f-max {f_max}")) && e.contains("PRBS"),
            "{e}"
        );
    }
}
