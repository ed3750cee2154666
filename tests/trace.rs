//! `[trace]` (issue 13): a trial recorded by a drive's own trace tool,
//! read through the mapping, learns the same feedforward as the native
//! trial. The fixtures follow the formats' public documentation:
//!
//! - TwinCAT Scope's CSV export (Beckhoff Infosys, "Export to CSV"): rows
//!   separated by lines, columns by tabulator; first a block of
//!   `key<TAB>value` rows (Name, File, StartRecord, EndRecord, ...), then the
//!   column row and the table, the timestamp in ms since the first sample;
//!   optionally an `EOF` line at the end ("Include EOF-Tag").
//! - LinuxCNC `halsampler(1)`: one line per sample, the values separated
//!   by blanks in the order of the sampler's config string; with `-t` the
//!   sample number comes first. No header.

use std::path::Path;

use milc::io::trace::{self, TraceMapping};
use milc::io::{Feedforward, Trial};

use crate::common::*;

/// The `[trace]` section of the TwinCAT-like export below (the keys of the issue).
pub(crate) const TWINCAT_TRACE: &str = r#"
[trace]
delimiter = "\t"
header_row = "Time"
time = { column = "Time [ms]", scale = 1e-3 }
y_m  = { column = "ENC1.ActPos", scale = 1e-4 }
y_t  = { column = "SCALE.ActPos", scale = 5e-5 }
start = "match"
"#;

/// Encoder resolutions of the fixture, mm per count (the section's scales).
const Q_MOTOR: f64 = 1e-4;
const Q_TABLE: f64 = 5e-5;

/// The native trial quantised to the encoders' counts, as a drive records
/// it (so that the trace in counts and the native file hold the same numbers).
pub(crate) fn quantised(t: &Trial) -> Trial {
    let mut q = t.clone();
    q.y_m = t
        .y_m
        .iter()
        .map(|v| (v / Q_MOTOR).round() * Q_MOTOR)
        .collect();
    q.y_t = t
        .y_t
        .iter()
        .map(|v| (v / Q_TABLE).round() * Q_TABLE)
        .collect();
    q
}

/// `t` as a TwinCAT-Scope-like export: 5 header lines, the column row, time
/// in ms, positions in counts, at `2x` the controller rate, starting `early`
/// trace samples before the motion and running `late` samples past it,
/// an unmapped channel between, `EOF` at the end. The samples between two
/// controller samples are the mean of their neighbours (what a position
/// between two encoder readings shows); the axis rests before and after.
pub(crate) fn twincat_export(t: &Trial, early: usize, late: usize) -> String {
    let n = t.len();
    let cm: Vec<f64> = t.y_m.iter().map(|v| (v / Q_MOTOR).round()).collect();
    let ct: Vec<f64> = t.y_t.iter().map(|v| (v / Q_TABLE).round()).collect();
    let dt_ms = t.ts * 1e3 / 2.0;
    let mut s = String::new();
    s.push_str("Name\tScope01\n");
    s.push_str("File\tC:\\TwinCAT\\Scope\\axis_x_trial_00.svdx\n");
    s.push_str("StartRecord\t133867296000000000\tMonday, 14 December 2026\t10:00:00\n");
    s.push_str("EndRecord\t133867296120000000\tMonday, 14 December 2026\t10:00:12\n");
    s.push_str(&format!("SampleTime[ms]\t{dt_ms}\n"));
    s.push_str("Time [ms]\tENC1.ActPos\tDRV1.Torque\tSCALE.ActPos\n");
    let total = early + 2 * (n - 1) + 1 + late;
    for i in 0..total {
        let (m, tb) = if i < early {
            (cm[0], ct[0])
        } else if i - early >= 2 * (n - 1) {
            (cm[n - 1], ct[n - 1])
        } else {
            let j = i - early;
            if j.is_multiple_of(2) {
                (cm[j / 2], ct[j / 2])
            } else {
                let k = j / 2;
                (
                    ((cm[k] + cm[k + 1]) / 2.0).round(),
                    ((ct[k] + ct[k + 1]) / 2.0).round(),
                )
            }
        };
        s.push_str(&format!(
            "{}\t{m}\t{}\t{tb}\n",
            i as f64 * dt_ms,
            (i % 7) as f64 * 0.5
        ));
    }
    s.push_str("EOF\n");
    s
}

/// The fixture's native trial and the feedforward it played (the folder is kept alive).
fn native() -> (
    tempfile::TempDir,
    milc::config::AxisConfig,
    Trial,
    Feedforward,
) {
    let base = fixture("");
    let cfg = axis_x();
    let t = Trial::read(&base.path().join("trial_00.csv"), Some(cfg.ts())).unwrap();
    let ff = Feedforward::read(&base.path().join("ff_00.csv"), None).unwrap();
    (base, cfg, t, ff)
}

fn mapping(section: &str) -> TraceMapping {
    let text = std::fs::read_to_string(root().join("configs/axis_x.toml")).unwrap() + section;
    let cfg = milc::config::AxisConfig::parse(&text, Path::new("axis.toml")).unwrap();
    cfg.trace.expect("the section has [trace]")
}

/// The issue's "must show": a TwinCAT-like trace of the native trial,
/// learned through `[trace]` by the real binary, gives the same ff_01.csv
/// to 1e-9 relative, and the sidecar says how far the start moved.
#[test]
fn a_twincat_scope_export_learns_the_same_feedforward_as_the_native_trial() {
    let native = fixture("");
    let nd = native.path();
    let cfg = axis_x();
    let t = quantised(&Trial::read(&nd.join("trial_00.csv"), Some(cfg.ts())).unwrap());
    std::fs::write(nd.join("trial_00.csv"), t.to_csv()).unwrap();

    let traced = fixture(TWINCAT_TRACE);
    let td = traced.path();
    std::fs::copy(nd.join("ff_00.csv"), td.join("ff_00.csv")).unwrap();
    std::fs::write(td.join("trial_00.csv"), twincat_export(&t, 100, 37)).unwrap();

    learn_in(nd, &["trial_00.csv", "--config", "axis.toml"]).success();
    learn_in(td, &["trial_00.csv", "--config", "axis.toml"]).success();
    let a = Feedforward::read(&nd.join("ff_01.csv"), None).unwrap();
    let b = Feedforward::read(&td.join("ff_01.csv"), None).unwrap();
    // The decimated, cut trace holds the same numbers as the native file
    // (integer counts times the same scale give the same doubles), so the
    // update is the same computation: 1e-9 leaves room only for summation order.
    assert_eq!(a.len(), b.len());
    assert!(rel_diff(&b.r, &a.r) < 1e-9, "r: {}", rel_diff(&b.r, &a.r));
    assert!(rel_diff(&b.u, &a.u) < 1e-9, "u: {}", rel_diff(&b.u, &a.u));
    let side: serde_json::Value =
        serde_json::from_slice(&std::fs::read(td.join("ff_01.json")).unwrap()).unwrap();
    let tr = &side["trace"][0];
    assert_eq!(tr["decimation"], 2, "{tr}");
    assert_eq!(tr["start_shift_samples"], 100, "{tr}");
    assert_eq!(tr["cut_after_samples"], 37, "{tr}");
    assert!((tr["trace_rate_hz"].as_f64().unwrap() - 8000.0).abs() < 1e-6);
    assert!((tr["start_shift_s"].as_f64().unwrap() - 100.0 / 8000.0).abs() < 1e-12);
}

/// The same trace with the start moved: the cut follows it, sample by
/// sample at the trace rate (both phases of the decimation).
#[test]
fn the_match_finds_every_start_at_the_trace_rate() {
    let base = fixture("");
    let cfg = axis_x();
    let t = quantised(&Trial::read(&base.path().join("trial_00.csv"), Some(cfg.ts())).unwrap());
    let ff = Feedforward::read(&base.path().join("ff_00.csv"), None).unwrap();
    let m = mapping(TWINCAT_TRACE);
    // ff_00 has no velocity feedforward: y_m lags r by about 1/kpp (22
    // samples); the match is against the model's y_m, which has that lag.
    let b = cfg.blocks().unwrap();
    let h = milc::law::model::milc_model(&b).unwrap();
    let y_m = milc::iteration::align::expected_y_m(&h, &ff);
    for early in [0, 1, 7, 100, 333] {
        let text = twincat_export(&t, early, 5);
        let tab = trace::parse_trace(text.as_bytes(), Path::new("trace.csv"), &m).unwrap();
        let played = trace::Played {
            ff: &ff,
            y_m: y_m.as_deref(),
        };
        let (got, rep) =
            trace::trial_from_trace(&tab, Path::new("trace.csv"), &m, cfg.ts(), Some(played))
                .unwrap();
        assert_eq!(rep.start_shift_samples, early);
        assert_eq!(got.y_m, t.y_m);
        assert_eq!(got.y_t, t.y_t);
        assert_eq!(got.r, ff.r, "r comes from the played feedforward");
        assert_eq!(rep.from_feedforward, ["r_d", "r", "u"]);
    }
}

/// `best_shift` against the brute force it replaces: every shift and
/// every offset, the direct least-squares sum (random data, so no structure
/// of the trajectory helps either).
#[test]
fn best_shift_is_the_brute_force_least_squares_shift() {
    use rand::Rng;
    let mut g = rng(13);
    for case in 0..20 {
        let n = g.random_range(5..60);
        let m = g.random_range(1..4);
        let extra = g.random_range(0..40);
        let x: Vec<f64> = (0..m * (n - 1) + 1 + extra)
            .map(|_| g.random_range(-1.0..1.0) * 100.0 + 500.0)
            .collect();
        let r: Vec<f64> = (0..n).map(|_| g.random_range(-1.0..1.0) * 100.0).collect();
        let brute = (0..=extra)
            .map(|s| {
                let d: Vec<f64> = (0..n).map(|k| x[s + m * k] - r[k]).collect();
                let mean = d.iter().sum::<f64>() / n as f64;
                (s, d.iter().map(|v| (v - mean).powi(2)).sum::<f64>())
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        let (s, rms) = trace::best_shift(&x, &r, m);
        assert_eq!(s, brute.0, "case {case}");
        assert!((rms - (brute.1 / n as f64).sqrt()).abs() < 1e-9 * rms.max(1.0));
    }
}

/// LinuxCNC `halsampler -t` layout: sample number, then the pins in the
/// order of the config string, blank-separated, no header, at the servo
/// rate; columns by field number, `sample` for the missing-sample check,
/// r recorded too (so the match is on r), positions in um.
#[test]
fn a_halsampler_record_is_read_by_field_numbers() {
    let (_base, cfg, t, ff) = native();
    let m = mapping(
        r#"
[trace]
sample = 1
r   = { column = 2, scale = 1e-3 }
y_m = { column = 3, scale = 1e-3 }
y_t = { column = 4, scale = 1e-3 }
"#,
    );
    let mut text = String::new();
    let early = 25;
    for i in 0..early + t.len() {
        let k = i.saturating_sub(early);
        text.push_str(&format!(
            "{} {:.4} {:.4}  {:.4}\n",
            1000 + i,
            t.r[k] * 1e3,
            t.y_m[k] * 1e3,
            t.y_t[k] * 1e3
        ));
    }
    let tab = trace::parse_trace(text.as_bytes(), Path::new("hal.txt"), &m).unwrap();
    let (got, rep) = trace::trial_from_trace(
        &tab,
        Path::new("hal.txt"),
        &m,
        cfg.ts(),
        Some(trace::Played { ff: &ff, y_m: None }),
    )
    .unwrap();
    assert_eq!(rep.start_shift_samples, early);
    assert_eq!(rep.matched_on.as_deref(), Some("recorded r vs played r"));
    assert_eq!(rep.decimation, 1);
    // Recorded to 1e-4 um = 1e-7 mm: the resolution the check allows.
    assert!(
        (rep.resolution.r - 1e-7).abs() < 1e-18,
        "{:?}",
        rep.resolution
    );
    // r printed with 4 decimals of um: within half of that of the played r...
    assert!(got
        .r
        .iter()
        .zip(&ff.r)
        .all(|(a, b)| (a - b).abs() <= 0.5e-7 + 1e-15));
    // ...and so accepted as a recording of it.
    got.check_played_within(
        Path::new("hal.txt"),
        &ff,
        Path::new("ff_00.csv"),
        &rep.resolution,
    )
    .unwrap();
    // A lost line (a FIFO overrun) is refused at its line, column 1.
    let lossy: String = text
        .lines()
        .enumerate()
        .filter(|(i, _)| *i != 60)
        .map(|(_, l)| format!("{l}\n"))
        .collect();
    let e = trace::parse_trace(lossy.as_bytes(), Path::new("hal.txt"), &m).unwrap_err();
    let msg = e.to_string();
    assert!(msg.starts_with("hal.txt:61:1: "), "{msg}");
    assert!(msg.contains("missing samples"), "{msg}");
}

/// `start = "time"`: the trace clock is the controller's, so t = 0 is the
/// first sample of the feedforward; a trace that starts earlier has
/// negative times. Header names like `t [s]` are mapped.
#[test]
fn start_time_cuts_at_trace_time_zero() {
    let (_base, cfg, t, ff) = native();
    let m = mapping(
        r#"
[trace]
time = { column = "t [s]" }
y_m = { column = "y_m [mm]" }
y_t = { column = "y_t [mm]" }
start = "time"
"#,
    );
    let early = 13;
    let mut text = String::from("t [s];y_m [mm];y_t [mm]\n");
    for i in 0..early + t.len() + 4 {
        let k = i.saturating_sub(early).min(t.len() - 1);
        text.push_str(&format!(
            "{};{};{}\n",
            (i as f64 - early as f64) * cfg.ts(),
            t.y_m[k],
            t.y_t[k]
        ));
    }
    let tab = trace::parse_trace(text.as_bytes(), Path::new("a.csv"), &m).unwrap();
    let (got, rep) = trace::trial_from_trace(
        &tab,
        Path::new("a.csv"),
        &m,
        cfg.ts(),
        Some(trace::Played { ff: &ff, y_m: None }),
    )
    .unwrap();
    assert_eq!(rep.start_shift_samples, early);
    assert_eq!(rep.cut_after_samples, 4);
    assert_eq!(got.y_m, t.y_m);
}

/// A trace at a rate that is no integer multiple of the controller's is
/// refused naming both rates.
#[test]
fn a_trace_at_a_non_integer_multiple_of_the_rate_is_refused() {
    let base = fixture("");
    let cfg = axis_x();
    let ff = Feedforward::read(&base.path().join("ff_00.csv"), None).unwrap();
    let m = mapping(TWINCAT_TRACE);
    let mut text = String::from("Time [ms]\tENC1.ActPos\tSCALE.ActPos\n");
    for i in 0..2000 {
        text.push_str(&format!("{}\t0\t0\n", i as f64 / 6.0)); // 6 kHz
    }
    let tab = trace::parse_trace(text.as_bytes(), Path::new("b.csv"), &m).unwrap();
    let e = trace::trial_from_trace(
        &tab,
        Path::new("b.csv"),
        &m,
        cfg.ts(),
        Some(trace::Played { ff: &ff, y_m: None }),
    )
    .unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("6000") && msg.contains("4000 Hz"), "{msg}");
    assert_eq!(e.exit_code(), 2);
}

/// The played-ff check allows the precision the trial records: a native
/// trial whose r_d, r, u are rounded to 0.1 um (4 decimals of mm) is a
/// recording of its ff_00.csv; the old check refused it ("the desired
/// trajectory changed ... start again with milc init"). A changed
/// trajectory (r_d off by 1 um, ten counts of that resolution) is still found.
#[test]
fn a_trial_rounded_to_a_tenth_of_a_micrometre_played_its_feedforward() {
    let base = fixture("");
    let d = base.path();
    let cfg = axis_x();
    let t = Trial::read(&d.join("trial_00.csv"), Some(cfg.ts())).unwrap();
    let rounded = |shift: f64| {
        let mut s = String::from("t,r_d,r,u,y_m,y_t\n");
        for k in 0..t.len() {
            let bump = if k == 200 { shift } else { 0.0 };
            s.push_str(&format!(
                "{},{:.4},{:.4},{:.4},{},{}\n",
                k as f64 * t.ts,
                t.r_d[k] + bump,
                t.r[k],
                t.u[k],
                t.y_m[k],
                t.y_t[k]
            ));
        }
        s
    };
    std::fs::write(d.join("trial_00.csv"), rounded(0.0)).unwrap();
    learn_in(d, &["trial_00.csv", "--config", "axis.toml"]).success();
    std::fs::write(d.join("trial_00.csv"), rounded(1e-3)).unwrap();
    let out = learn_in(d, &["trial_00.csv", "--config", "axis.toml", "--force"])
        .code(2)
        .get_output()
        .stderr
        .clone();
    let msg = String::from_utf8_lossy(&out);
    assert!(
        msg.contains("trial_00.csv:202") && msg.contains("(r_d)"),
        "{msg}"
    );
}

/// A trace at twice the controller's rate that ends early is reported in
/// one unit (issue 22: "5995 samples" of the trace against "4328" of the
/// feedforward): the controller samples it holds, beside its own count.
#[test]
fn a_short_decimated_trace_is_counted_in_controller_samples() {
    let (_base, _cfg, t, ff) = native();
    let traced = fixture(TWINCAT_TRACE);
    let td = traced.path();
    let full = twincat_export(&t, 100, 37);
    let lines: Vec<&str> = full.lines().collect();
    // The header block is 6 lines; keep 100 rest rows and 60 % of the motion.
    let keep = 6 + 100 + (2 * (t.len() - 1)) * 6 / 10;
    std::fs::write(td.join("trial_00.csv"), lines[..keep].join("\n") + "\n").unwrap();
    let a = learn_in(td, &["trial_00.csv", "--config", "axis.toml"]).code(2);
    let err = stderr_of(&a);
    let num = |before: &str| -> usize {
        let i = err
            .find(before)
            .unwrap_or_else(|| panic!("no '{before}' in {err}"));
        err[..i]
            .split_whitespace()
            .last()
            .unwrap()
            .trim_start_matches('(')
            .parse()
            .unwrap()
    };
    let ctrl = num(" controller samples");
    let trace = num(" at the trace's 8000 Hz");
    assert!(ctrl < ff.len(), "{err}");
    assert_eq!(ctrl, trace / 2, "{err}");
    // The trace's own count: too short to look for the start in, all its
    // data rows, said so.
    assert_eq!(trace, keep - 6, "{err}");
    let secs = format!("Hz, {:.6} s) in all", (keep - 6) as f64 / 8000.0);
    assert!(err.contains(&secs), "{err}");
    assert!(
        err.contains(&format!("the played feedforward {} samples", ff.len())),
        "{err}"
    );
    assert!(!td.join("ff_01.csv").exists());
}
