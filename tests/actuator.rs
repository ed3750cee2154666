//! The actuator figures (`milc::actuator`): the FFT band split against
//! closed forms, `learn`'s sidecar against a plain DFT of the trial file,
//! and `report`'s columns growing when a feedforward carries injected
//! high-frequency noise.

use std::f64::consts::PI;
use std::path::Path;

use milc::actuator::{rms_above, ActuatorFigures, FIXED_EDGE_HZ};

use crate::common::{axis_x, json_of, milc_cmd, rms, root, white_noise};

const TS: f64 = 2.5e-4;

/// `A cos(2 pi m (k - c) / N)`, `c = (N - 1) / 2`: exactly on bin `m`, and,
/// being even about the middle with zero mean, orthogonal to a line, so
/// that the detrending leaves it unchanged.
fn centred_cosine(n: usize, m: usize, a: f64) -> Vec<f64> {
    let c = (n as f64 - 1.0) / 2.0;
    (0..n)
        .map(|k| a * (2.0 * PI * m as f64 * (k as f64 - c) / n as f64).cos())
        .collect()
}

fn add(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x + y).collect()
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs().max(1e-12)
}

#[test]
fn two_sinusoids_on_exact_bins_split_in_closed_form() {
    // N Ts = 1 s: bin m is m Hz.
    let n = 4000;
    let (a1, a2) = (3.0, 0.7);
    let low = centred_cosine(n, 20, a1);
    let high = centred_cosine(n, 300, a2);
    let x = add(&low, &high);
    let want = a2 / 2f64.sqrt();
    let bw = axis_x().blocks().unwrap().position_bandwidth_hz().unwrap();
    assert!(20.0 < bw && bw < 300.0, "{bw}");
    for f_b in [bw, FIXED_EDGE_HZ, 21.0, 299.5] {
        let got = rms_above(&x, TS, f_b);
        assert!(close(got, want, 1e-10), "f_b {f_b}: {got} vs {want}");
    }
    // Below both: the whole signal; a bin exactly at f_b counts as above; beyond both: nothing.
    let both = (a1 * a1 + a2 * a2).sqrt() / 2f64.sqrt();
    assert!(close(rms_above(&x, TS, 10.0), both, 1e-10));
    assert!(close(rms_above(&x, TS, 300.0), want, 1e-10));
    assert!(rms_above(&x, TS, 300.5) < 1e-10 * want);
    assert_eq!(rms_above(&x, TS, 0.6 / TS), 0.0, "beyond Nyquist");
    // The same through the figures of a "trial": tau = x, u = 10 x.
    let u: Vec<f64> = x.iter().map(|v| 10.0 * v).collect();
    let f = ActuatorFigures::of(&u, Some(&x), TS, Some(bw));
    assert!(close(f.tau_rms_above_bw.unwrap(), want, 1e-10));
    assert!(close(f.tau_rms_above_200hz.unwrap(), want, 1e-10));
    assert!(close(f.u_rms_above_bw.unwrap(), 10.0 * want, 1e-10));
    assert!(close(f.rms_tau.unwrap(), both, 1e-10));
    // Both peaks sit at the middle, half a sample from the nearest samples.
    let peak = a1 * (PI * 20.0 / n as f64).cos() + a2 * (PI * 300.0 / n as f64).cos();
    assert!(
        close(f.max_tau.unwrap(), peak, 1e-12),
        "{:?} vs {peak}",
        f.max_tau
    );
    assert!(close(f.rms_u, 10.0 * both, 1e-10));
    let none = ActuatorFigures::of(&u, None, TS, None);
    assert_eq!((none.rms_tau, none.u_rms_above_bw), (None, None));
}

/// The FFT route (one-sided, weights 1 for DC and Nyquist, 2 between)
/// against the plain two-sided DFT, on random signals of even length (with
/// a Nyquist bin) and odd length (without), at edges from 0 to Nyquist.
#[test]
fn fft_route_equals_a_plain_dft_for_even_and_odd_lengths() {
    for (n, seed) in [(512, 21), (301, 22)] {
        let x: Vec<f64> = white_noise(n, 1.0, seed)
            .iter()
            .enumerate()
            .map(|(k, v)| v + 3.0 + 0.01 * k as f64)
            .collect();
        let nyquist = 0.5 / TS;
        for f_b in [0.0, 13.0, 200.0, 1234.5, nyquist - 1e-6, nyquist] {
            let (got, want) = (rms_above(&x, TS, f_b), dft_rms_above(&x, TS, f_b));
            assert!(
                (got - want).abs() <= 1e-10 * rms(&x),
                "N {n}, f_b {f_b}: {got} vs {want}"
            );
        }
    }
}

/// A ramp is all trend: without the detrending its wrap-around jump would
/// leak into every bin (a sawtooth: RMS ~ half the jump / sqrt 3).
#[test]
fn a_ramp_leaks_nothing_above_the_edge() {
    let n = 4000;
    let ramp: Vec<f64> = (0..n).map(|k| 50.0 + 0.02 * k as f64).collect();
    assert!(
        rms_above(&ramp, TS, 40.0) < 1e-9,
        "{}",
        rms_above(&ramp, TS, 40.0)
    );
    let x = add(&ramp, &centred_cosine(n, 300, 0.7));
    assert!(close(rms_above(&x, TS, 200.0), 0.7 / 2f64.sqrt(), 1e-9));
}

/// White noise of standard deviation sigma: above f_b lies the fraction
/// 1 - 2 f_b Ts of its power. The estimate from N samples has a relative
/// standard deviation of about 1 / sqrt(2 N (1 - 2 f_b Ts)) (chi-square of
/// N (1 - 2 f_b Ts) degrees of freedom, halved by the square root);
/// accepted within 4 of them.
#[test]
fn white_noise_above_the_edge_is_sigma_sqrt_1_minus_2_fb_ts() {
    let n = 16384;
    let sigma = 2.0;
    let bw = axis_x().blocks().unwrap().position_bandwidth_hz().unwrap();
    for (seed, f_b) in [(1, bw), (2, FIXED_EDGE_HZ), (3, 1000.0), (4, 1800.0)] {
        let x = white_noise(n, sigma, seed);
        let frac = 1.0 - 2.0 * f_b * TS;
        let want = sigma * frac.sqrt();
        let sd = 1.0 / (2.0 * n as f64 * frac).sqrt();
        let got = rms_above(&x, TS, f_b);
        assert!(
            close(got, want, 4.0 * sd),
            "f_b {f_b} Hz: {got} vs {want} (relative sd {sd})"
        );
    }
}

// ---- learn: the sidecar against a plain DFT of the files ----

/// Columns of a CSV file by name.
fn columns(path: &Path, names: &[&str]) -> Vec<Vec<f64>> {
    let mut r = csv::Reader::from_path(path).unwrap();
    let h = r.headers().unwrap().clone();
    let idx: Vec<usize> = names
        .iter()
        .map(|n| {
            h.iter()
                .position(|x| x == *n)
                .unwrap_or_else(|| panic!("{n}"))
        })
        .collect();
    let mut out = vec![Vec::new(); names.len()];
    for rec in r.records() {
        let rec = rec.unwrap();
        for (o, &i) in out.iter_mut().zip(&idx) {
            o.push(rec[i].parse::<f64>().unwrap());
        }
    }
    out
}

/// RMS above `f_b` by another route: the line fitted by the normal
/// equations in `k` (not centred), removed; then the two-sided DFT summed
/// directly, O(N^2), over the bins whose frequency `min(k, N - k) / (N Ts)`
/// is at least `f_b`; Parseval's 1 / N^2.
fn dft_rms_above(x: &[f64], ts: f64, f_b: f64) -> f64 {
    let n = x.len();
    let nf = n as f64;
    let (s1, sk, skk) = (
        nf,
        (0..n).map(|k| k as f64).sum::<f64>(),
        (0..n).map(|k| (k * k) as f64).sum::<f64>(),
    );
    let sy: f64 = x.iter().sum();
    let sky: f64 = x.iter().enumerate().map(|(k, v)| k as f64 * v).sum();
    let det = s1 * skk - sk * sk;
    let b = (s1 * sky - sk * sy) / det;
    let a = (sy - b * sk) / s1;
    let d: Vec<f64> = x
        .iter()
        .enumerate()
        .map(|(k, v)| v - a - b * k as f64)
        .collect();
    let mut p = 0.0;
    for m in 0..n {
        let f = m.min(n - m) as f64 / (nf * ts);
        if f < f_b {
            continue;
        }
        let (mut re, mut im) = (0.0, 0.0);
        for (k, v) in d.iter().enumerate() {
            // (m k) mod N keeps the angle small and exact.
            let ang = -2.0 * PI * ((m * k) % n) as f64 / nf;
            re += v * ang.cos();
            im += v * ang.sin();
        }
        p += re * re + im * im;
    }
    (p / (nf * nf)).sqrt()
}

/// The shipped run folder up to trial_02 (without ff_03, so that learn writes it).
fn shipped_run_to_trial_02() -> tempfile::TempDir {
    let d = tempfile::tempdir().unwrap();
    for f in [
        "axis.toml",
        "ref.csv",
        "ff_00.csv",
        "ff_00.json",
        "ff_01.csv",
        "ff_01.json",
        "ff_02.csv",
        "ff_02.json",
        "trial_00.csv",
        "trial_01.csv",
        "trial_02.csv",
    ] {
        std::fs::copy(root().join("trials").join(f), d.path().join(f)).unwrap();
    }
    d
}

#[test]
fn learn_records_the_figures_a_plain_dft_of_the_files_gives() {
    let d = shipped_run_to_trial_02();
    let trial = d.path().join("trial_02.csv");
    let v = json_of(
        milc_cmd()
            .arg("learn")
            .arg(&trial)
            .args(["--format", "json"]),
    );
    let side: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.path().join("ff_03.json")).unwrap()).unwrap();
    assert_eq!(v["actuator"], side["actuator"], "stdout is the sidecar");
    let a = &side["actuator"]["trial"];
    let next = &side["actuator"]["next_ff"];
    let get = |o: &serde_json::Value, k: &str| {
        o[k].as_f64()
            .unwrap_or_else(|| panic!("{k} missing in {o}"))
    };
    // The band edge is the config's position-loop bandwidth (42.13 Hz).
    let bw = get(a, "bandwidth_hz");
    let want_bw = milc::config::AxisConfig::load(&d.path().join("axis.toml"))
        .unwrap()
        .blocks()
        .unwrap()
        .position_bandwidth_hz()
        .unwrap();
    assert_eq!(bw, want_bw);
    assert!((40.0..45.0).contains(&bw), "{bw}");
    let cols = columns(&trial, &["u", "tau"]);
    let (u, tau) = (&cols[0], &cols[1]);
    let ff = columns(&d.path().join("ff_03.csv"), &["u"]).remove(0);
    let checks = [
        ("trial rms_tau", get(a, "rms_tau"), rms(tau)),
        (
            "trial max_tau",
            get(a, "max_tau"),
            crate::common::max_abs(tau),
        ),
        (
            "trial tau > f_b",
            get(a, "tau_rms_above_bw"),
            dft_rms_above(tau, TS, bw),
        ),
        (
            "trial tau > 200 Hz",
            get(a, "tau_rms_above_200hz"),
            dft_rms_above(tau, TS, 200.0),
        ),
        ("trial rms_u", get(a, "rms_u"), rms(u)),
        (
            "trial u > f_b",
            get(a, "u_rms_above_bw"),
            dft_rms_above(u, TS, bw),
        ),
        (
            "next u > f_b",
            get(next, "u_rms_above_bw"),
            dft_rms_above(&ff, TS, bw),
        ),
        ("next rms_u", get(next, "rms_u"), rms(&ff)),
    ];
    for (what, got, want) in checks {
        assert!(
            close(got, want, 1e-8),
            "{what}: sidecar {got}, recomputed {want}"
        );
        assert!(want > 0.0, "{what}: a figure that could not fail");
    }
    assert!(next.get("rms_tau").is_none(), "a feedforward has no tau");
}

#[test]
fn learn_prints_the_figures_and_says_when_tau_is_missing() {
    let d = shipped_run_to_trial_02();
    let out = milc_cmd()
        .arg("learn")
        .arg(d.path().join("trial_02.csv"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = String::from_utf8(out.stdout).unwrap();
    for want in [
        "tau (cmd)",
        "u (mm/s)",
        "next u (mm/s)",
        "RMS > 200 Hz",
        "f_b = 42.13 Hz",
    ] {
        assert!(s.contains(want), "{want} in:\n{s}");
    }
    // Without the tau column: the tau line is gone, and the text says why.
    let d = crate::common::fixture("");
    let out = milc_cmd()
        .arg("learn")
        .arg(d.path().join("trial_00.csv"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = String::from_utf8(out.stdout).unwrap();
    assert!(
        !s.contains("tau (cmd)") && s.contains("tau not recorded"),
        "{s}"
    );
    let side: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.path().join("ff_01.json")).unwrap()).unwrap();
    assert!(side["actuator"]["trial"].get("rms_tau").is_none());
    assert!(side["actuator"]["trial"]["u_rms_above_bw"]
        .as_f64()
        .is_some());
}

// ---- report: the columns grow with high-frequency noise in the feedforward ----

#[test]
fn report_columns_grow_when_the_feedforward_carries_noise() {
    let d = tempfile::tempdir().unwrap();
    let cfg = root().join("configs/axis_x.toml");
    let (refp, run) = (d.path().join("ref.csv"), d.path().join("run"));
    milc_cmd()
        .args([
            "trajectory",
            "--step-mm",
            "5",
            "--steps",
            "1",
            "--dwell",
            "0.02",
            "-c",
        ])
        .arg(&cfg)
        .arg("--out")
        .arg(&refp)
        .assert()
        .success();
    milc_cmd()
        .arg("init")
        .arg("-c")
        .arg(&cfg)
        .arg("--reference")
        .arg(&refp)
        .arg("--out")
        .arg(&run)
        .assert()
        .success();
    // ff_01: ff_00 with white noise of 2 mm/s on u (about 90 % of it above 200 Hz).
    let ff0 = milc::io::Feedforward::read(&run.join("ff_00.csv"), None).unwrap();
    let mut ff1 = ff0.clone();
    let noise = white_noise(ff1.len(), 2.0, 11);
    ff1.u = add(&ff1.u, &noise);
    std::fs::write(run.join("ff_01.csv"), ff1.to_csv()).unwrap();
    for nn in ["00", "01"] {
        // The same seed: the simulated axis's own noise is the same in both.
        milc_cmd()
            .arg("simulate")
            .arg("--ff")
            .arg(run.join(format!("ff_{nn}.csv")))
            .arg("--out")
            .arg(run.join(format!("trial_{nn}.csv")))
            .args(["--seed", "5", "--trial", "0"])
            .assert()
            .success();
    }
    let v = json_of(
        milc_cmd()
            .arg("report")
            .arg(&run)
            .args(["--format", "json"]),
    );
    let its = v["runs"][0]["iterations"].as_array().unwrap();
    let fig = |j: usize, k: &str| {
        its[j][k]
            .as_f64()
            .unwrap_or_else(|| panic!("{k} missing in {}", its[j]))
    };
    for k in ["tau_rms_above_200hz", "tau_rms_above_bw", "u_rms_above_bw"] {
        let (a, b) = (fig(0, k), fig(1, k));
        assert!(b > 3.0 * a && b > 0.0, "{k}: {a} -> {b}");
    }
    // u's content above f_b is the noise's (white: the fraction 1 - 2 f_b Ts
    // of 2 mm/s) and the clean feedforward's, in quadrature.
    let bw = fig(1, "bandwidth_hz");
    let want =
        (fig(0, "u_rms_above_bw").powi(2) + (2.0 * (1.0 - 2.0 * bw * TS).sqrt()).powi(2)).sqrt();
    assert!(
        close(fig(1, "u_rms_above_bw"), want, 0.1),
        "{} vs {want}",
        fig(1, "u_rms_above_bw")
    );
    // The text table has the columns, and iteration 1's tau>200Hz is the larger.
    let out = milc_cmd().arg("report").arg(&run).output().unwrap();
    let s = String::from_utf8(out.stdout).unwrap();
    let header: Vec<&str> = s
        .lines()
        .nth(1)
        .unwrap()
        .split("  ")
        .map(str::trim)
        .filter(|c| !c.is_empty())
        .collect();
    let col = header
        .iter()
        .position(|c| *c == "tau>200Hz cmd")
        .unwrap_or_else(|| panic!("{s}"));
    let cell = |j: usize| -> f64 {
        s.lines()
            .nth(3 + j)
            .unwrap()
            .split_whitespace()
            .nth(col)
            .unwrap()
            .parse()
            .unwrap()
    };
    assert!(cell(1) > 3.0 * cell(0), "{s}");
    assert!(s.contains("f_b = 42.13 Hz"), "{s}");
    // CSV: the same figure, full precision.
    let out = milc_cmd()
        .arg("report")
        .arg(&run)
        .args(["--format", "csv"])
        .output()
        .unwrap();
    let mut r = csv::Reader::from_reader(out.stdout.as_slice());
    let h = r.headers().unwrap().clone();
    let c = h.iter().position(|x| x == "tau_rms_above_200hz").unwrap();
    let rows: Vec<csv::StringRecord> = r.records().map(|x| x.unwrap()).collect();
    let v1: f64 = rows[1][c].parse().unwrap();
    assert!(close(v1, fig(1, "tau_rms_above_200hz"), 1e-12));
}
