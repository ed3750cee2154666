//! `milc export` (issue 13): the feedforward in the forms controllers play,
//! read back the way the controller reads it (independent parsers here:
//! blank-separated floats for halstreamer, integers times the count for a
//! fixed-point table).

use std::path::Path;

use milc::io::Feedforward;

use crate::common::*;

fn export_in(dir: &Path, args: &[&str]) -> assert_cmd::assert::Assert {
    let mut c = milc_cmd();
    c.current_dir(dir).arg("export").args(args);
    c.assert()
}

/// A feedforward with a non-zero u (ff_00 of MILC has u = 0): ff_01 learned from the fixture.
fn learned(dir: &Path) -> Feedforward {
    learn_in(dir, &["trial_00.csv", "--config", "axis.toml"]).success();
    let ff = Feedforward::read(&dir.join("ff_01.csv"), None).unwrap();
    assert!(max_abs(&ff.u) > 1e-3, "the learned u is not trivial");
    ff
}

/// halstreamer: one line per sample, `r u`; read back (times the scale)
/// gives r and u to 1e-12: the text is the shortest round-trip form of
/// value / scale, so one rounding of the division and one of the product
/// remain (2 ulp, ~4e-16 relative).
#[test]
fn halstreamer_reads_back_to_1e_12() {
    let dir = fixture("");
    let d = dir.path();
    let ff = learned(d);
    export_in(
        d,
        &[
            "ff_01.csv",
            "--to",
            "halstreamer",
            "--out",
            "ff.hal",
            "--scale",
            "r=1e-3",
        ],
    )
    .success();
    let text = std::fs::read_to_string(d.join("ff.hal")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), ff.len(), "one line per sample, no header");
    for (k, l) in lines.iter().enumerate() {
        let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
        assert_eq!(v.len(), 2, "line {k}: {l}");
        let (r, u) = (v[0] * 1e-3, v[1]);
        assert!(
            (r - ff.r[k]).abs() <= 1e-12 * ff.r[k].abs().max(1.0),
            "r at {k}"
        );
        assert!(
            (u - ff.u[k]).abs() <= 1e-12 * ff.u[k].abs().max(1.0),
            "u at {k}"
        );
    }
    // An existing file is not replaced without --force.
    let before = std::fs::read(d.join("ff.hal")).unwrap();
    export_in(d, &["ff_01.csv", "--to", "halstreamer", "--out", "ff.hal"]).code(2);
    assert_eq!(std::fs::read(d.join("ff.hal")).unwrap(), before);
    export_in(
        d,
        &[
            "ff_01.csv",
            "--to",
            "halstreamer",
            "--out",
            "ff.hal",
            "--force",
        ],
    )
    .success();
    assert_no_temp_files(d);
}

/// A fixed-point table: integers of 1e-4 mm (r) and 1e-3 mm/s (u). The
/// reported largest rounding error is the one computed here from the
/// integers read back, and at most half a count.
#[test]
fn a_fixed_point_table_reports_its_rounding_error() {
    let dir = fixture("");
    let d = dir.path();
    let ff = learned(d);
    let out = export_in(
        d,
        &[
            "ff_01.csv",
            "--to",
            "table",
            "--columns",
            "k,r,u",
            "--delimiter",
            ";",
            "--counts",
            "r=1e-4,u=1e-3",
            "--out",
            "plc.csv",
            "--format",
            "json",
        ],
    )
    .success()
    .get_output()
    .stdout
    .clone();
    let rep: serde_json::Value = serde_json::from_slice(&out).unwrap();
    let text = std::fs::read_to_string(d.join("plc.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("k;r;u"));
    let (mut er, mut eu): (f64, f64) = (0.0, 0.0);
    for (k, l) in lines.enumerate() {
        let f: Vec<&str> = l.split(';').collect();
        assert_eq!(f[0].parse::<usize>().unwrap(), k);
        let r: i64 = f[1].parse().expect("an integer");
        let u: i64 = f[2].parse().expect("an integer");
        er = er.max((r as f64 * 1e-4 - ff.r[k]).abs());
        eu = eu.max((u as f64 * 1e-3 - ff.u[k]).abs());
    }
    let rep_r = rep["rounding"]["r_um"].as_f64().unwrap();
    let rep_u = rep["rounding"]["u_mm_s"].as_f64().unwrap();
    // Half a count, plus the rounding of the products (1e-12 is far above it).
    assert!(rep_r <= 0.05 + 1e-12, "{rep_r} um");
    assert!(rep_u <= 0.0005 + 1e-12, "{rep_u} mm/s");
    assert!(
        (er * 1e3 - rep_r).abs() < 1e-9,
        "read back {} um vs reported {rep_r}",
        er * 1e3
    );
    assert!(
        (eu - rep_u).abs() < 1e-12,
        "read back {eu} vs reported {rep_u}"
    );
}

/// --rate: up-sampling to 8 kHz keeps every original sample (the cubic
/// passes through them) and puts the new ones on a smooth signal within
/// the cubic's error, of order (w Ts)^3 of the amplitude.
#[test]
fn resampling_keeps_the_samples_and_interpolates_smoothly() {
    use milc::signal::{resample_cubic, resampled_len};
    let ts = 2.5e-4;
    let w = 2.0 * std::f64::consts::PI * 20.0;
    let x: Vec<f64> = (0..400).map(|k| (w * k as f64 * ts).sin()).collect();
    let n2 = resampled_len(x.len(), ts, ts / 2.0);
    assert_eq!(n2, 2 * x.len() - 1);
    let y = resample_cubic(&x, ts, ts / 2.0, n2);
    for k in 0..x.len() {
        assert_eq!(y[2 * k], x[k]);
    }
    let bound = (w * ts).powi(3);
    for (j, v) in y.iter().enumerate().skip(2).take(n2 - 4) {
        let exact = (w * j as f64 * ts / 2.0).sin();
        assert!(
            (v - exact).abs() < bound,
            "at {j}: {} > {bound}",
            (v - exact).abs()
        );
    }
}

/// Down-sampling to 2 kHz a feedforward whose u holds a 1.5 kHz part is
/// refused (it would fold onto 500 Hz); the smooth part alone is accepted.
#[test]
fn down_sampling_that_would_alias_is_refused() {
    let dir = fixture("");
    let d = dir.path();
    let mut ff = Feedforward::read(&d.join("ff_00.csv"), None).unwrap();
    std::fs::write(d.join("smooth.csv"), ff.to_csv()).unwrap();
    for (k, u) in ff.u.iter_mut().enumerate() {
        *u += 0.01 * (2.0 * std::f64::consts::PI * 1500.0 * k as f64 * ff.ts).sin();
    }
    std::fs::write(d.join("rough.csv"), ff.to_csv()).unwrap();
    let out = export_in(
        d,
        &[
            "rough.csv",
            "--to",
            "halstreamer",
            "--out",
            "a.hal",
            "--rate",
            "2000",
        ],
    )
    .code(2)
    .get_output()
    .stderr
    .clone();
    let msg = String::from_utf8_lossy(&out);
    assert!(msg.contains("(u)") || msg.contains("u holds"), "{msg}");
    assert!(msg.contains("alias"), "{msg}");
    assert!(!d.join("a.hal").exists());
    export_in(
        d,
        &[
            "smooth.csv",
            "--to",
            "halstreamer",
            "--out",
            "b.hal",
            "--rate",
            "2000",
        ],
    )
    .success();
    let n = std::fs::read_to_string(d.join("b.hal"))
        .unwrap()
        .lines()
        .count();
    assert_eq!(n, (ff.len() - 1) / 2 + 1);
}
