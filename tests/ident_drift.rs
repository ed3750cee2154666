//! Issue 27: identify on open-loop stages that drift tens of mm over the
//! record, at low (10-20 Hz) and high (200-400 Hz) modes, and a stand-in
//! of the second real bench (1 kHz, force in V, encoders in mm, 0.2 Hz
//! lines to 20 Hz, 5 s period, 20 periods, open loop, a mode near
//! 11-12 Hz with `P_x`'s peak near 14 Hz, friction). The truth is the
//! simulated stage's physics (eq. 10's eigenvalues and `sqrt(k_s / m_T)`),
//! not a figure `identify` printed.

use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::common;
use crate::ident_honest::{f, identify_json};

/// The multisine of the low-frequency stages: 0.2 Hz to `f_max`, periods
/// of 5 s (0.2 Hz lines), a peak of 0.02 force-command units.
fn low_excite<'a>(f_max: &'a str, periods: &'a str) -> [&'a str; 10] {
    [
        "--f-min",
        "0.2",
        "--f-max",
        f_max,
        "--period-s",
        "5",
        "--periods",
        periods,
        "--amplitude",
        "0.02",
    ]
}

/// An open-loop stage of total mass `M = 4e-4` V s^2/mm (4 kg at 10 N/V)
/// with its antiresonance `fa` and resonance `fr` (Hz; eq. 10:
/// `fr^2 / fa^2 = M / m_M`, `k_s = m_T (2 pi fa)^2`), coupling damping
/// `zeta`, viscous friction `cv`, Coulomb friction `coulomb` with its
/// velocity scale `vs`, a force offset `off` (the drift), encoder step
/// `enc` and noise `noise`, mm; no mismatch (the truth is the config's).
#[derive(Clone, Copy)]
struct Stage {
    fs: f64,
    fa_fr: (f64, f64),
    zeta: f64,
    cv: (f64, f64),
    coulomb: (f64, f64, f64),
    off: f64,
    enc_noise: (f64, f64),
    delay: usize,
    seed: u64,
}

/// The low-frequency stage of the must-show: modes at 15 / 19 Hz, sampled
/// at 1 kHz, drifting on a force offset and Coulomb friction.
#[rustfmt::skip]
const LOW: Stage = Stage { fs: 1000.0, fa_fr: (15.0, 19.0), zeta: 0.03, cv: (1e-4, 3e-5),
    coulomb: (5e-4, 3e-4, 0.5), off: 3e-5, enc_noise: (1e-3, 2e-4), delay: 0, seed: 5 };

/// The high-frequency stage of the must-show: modes at 250 / 330 Hz,
/// sampled at 4 kHz.
#[rustfmt::skip]
const HIGH: Stage = Stage { fs: 4000.0, fa_fr: (250.0, 330.0), zeta: 0.02, cv: (2e-4, 1e-4),
    coulomb: (5e-3, 3e-3, 1.0), off: 6e-3, enc_noise: (1e-6, 2e-6), delay: 1, seed: 6 };

/// The stage's axis configuration (TOML).
fn stage(st: Stage) -> String {
    let Stage {
        fs,
        fa_fr: (fa, fr),
        zeta,
        cv,
        coulomb,
        off,
        enc_noise: (enc, noise),
        delay,
        seed,
    } = st;
    let tp = 2.0 * std::f64::consts::PI;
    let m = 4e-4;
    let mm = m * (fa / fr).powi(2);
    let mt = m - mm;
    let k = mt * (tp * fa).powi(2);
    let cs = 2.0 * zeta * (k * mm * mt / m).sqrt();
    format!(
        "[axis]\nname = \"S\"\nsample_rate_hz = {fs:?}\n\n\
         [controller]\nkpp = 20.0\nkvp = 0.002\nkvi = 0.02\n\n\
         [plant]\nkind = \"two_mass\"\nm_motor = {mm:e}\nm_table = {mt:e}\nk_s = {k:e}\nc_s = {cs:e}\n\
         c_motor = {:e}\nc_table = {:e}\n\n\
         [learning]\nmethod = \"milc\"\nwq = 1.0e12\nwr = 1.0e-4\nws = 20.0\n\n\
         [simulation]\nseed = {seed}\nopen_loop = true\nforce_offset = {off:e}\ndelay_samples = {delay}\n\n\
         [simulation.mismatch]\nm_motor = 1.0\nm_table = 1.0\nk_s = 1.0\nc_s = 1.0\nc_motor = 1.0\nc_table = 1.0\n\n\
         [simulation.friction]\ncoulomb_motor = {:e}\ncoulomb_table = {:e}\nvelocity_scale = {:?}\nfeedforward = 0.0\n\n\
         [simulation.lead_error]\namplitude = 0.0\nslope = 0.0\n\n\
         [simulation.encoder]\nmotor = {enc:e}\ntable = {enc:e}\n\n\
         [simulation.noise]\nmotor = {noise:e}\ntable = {noise:e}\n",
        cv.0, cv.1, coulomb.0, coulomb.1, coulomb.2
    )
}

/// The stage's modes from its physics: `(resonance, antiresonance)`, Hz.
fn truth(cfg: &Path) -> (f64, f64) {
    let axis = milc::config::AxisConfig::load(cfg).unwrap();
    let p = axis.plant.two_mass().unwrap();
    let m = milc::ident::fit::two_mass_modes(&p);
    (m.px_resonances[0].freq_hz, m.px_antiresonances[0].freq_hz)
}

/// Simulate the record (`milc simulate --excite multisine`) and return its
/// path and the motor encoder's excursion over it, mm.
fn record(dir: &Path, name: &str, cfg_text: &str, excite: &[&str]) -> (PathBuf, PathBuf, f64) {
    let cfg = dir.join(format!("{name}.toml"));
    std::fs::write(&cfg, cfg_text).unwrap();
    let rec = dir.join(format!("{name}.csv"));
    let o = common::milc_cmd()
        .args(["simulate", "--excite", "multisine", "-c"])
        .arg(&cfg)
        .args(excite)
        .arg("--out")
        .arg(&rec)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = milc::ident::Record::load(&rec).unwrap();
    let (lo, hi) = r
        .y_m
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    (cfg, rec, hi - lo)
}

fn first(v: &Value) -> f64 {
    f(&v[0])
}

fn poor_fit_warned(v: &Value) -> bool {
    v["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .any(|w| w.as_str().unwrap().contains("poor fit"))
}

/// The two-mass frequencies of `v` against the physics, relative.
fn errors(v: &Value, (fr, fa): (f64, f64)) -> [f64; 3] {
    [
        first(&v["px"]["resonances_hz"]) / fr - 1.0,
        first(&v["px"]["antiresonances_hz"]) / fa - 1.0,
        first(&v["pz"]["resonances_hz"]) / fa - 1.0,
    ]
}

/// Must show: open-loop stages with modes at 10-20 Hz and at 200-400 Hz,
/// drifting tens of mm (a force offset and Coulomb friction), give the
/// two-mass frequencies within 2 % of their physics, with the `[plant]`
/// offered. 2 %: the lines are 0.2 Hz (low) and 1 Hz (high) apart, and a
/// fit of a resonance of damping 0.02-0.03 on such lines places it to a
/// fraction of its half-power half-width (0.3-0.6 %); the rest of the 2 %
/// is left to friction, which shifts the best linear approximation at
/// this excitation level.
#[test]
fn drifting_open_loop_stages_low_and_high_modes_within_2_percent() {
    let dir = tempfile::tempdir().unwrap();
    let low = stage(LOW);
    let high = stage(HIGH);
    for (name, text, excite) in [
        ("low", low, low_excite("40", "12")),
        (
            "high",
            high,
            [
                "--f-min",
                "5",
                "--f-max",
                "800",
                "--period-s",
                "1",
                "--periods",
                "8",
                "--amplitude",
                "1",
            ],
        ),
    ] {
        let (cfg, rec, excursion) = record(dir.path(), name, &text, &excite);
        assert!(excursion > 10.0, "{name}: drift of only {excursion} mm");
        let v = identify_json(&[rec.to_str().unwrap()]);
        let e = errors(&v, truth(&cfg));
        assert!(
            e.iter().all(|e| e.abs() <= 0.02),
            "{name}: relative errors {e:?} (resonance, antiresonance, P_z's own)\n{}",
            v["warnings"]
        );
        assert_eq!(v["plant_offered"], true, "{name}: {}", v["warnings"]);
        assert!(!poor_fit_warned(&v), "{name}: {}", v["warnings"]);
    }
}

/// Drift is not noise: the same linear stage (no Coulomb friction, the
/// same noise seed) with and without a force offset that drifts it some
/// 30 mm. Once the trend is out, the two records differ only by the
/// drift, so their fitted frequencies agree to a small fraction of a line
/// (0.2 %, against 0.2 Hz lines at 15 Hz: 1.3 %), and the drifting
/// record's fit error is within 1.5 times the drift-free one's (both are
/// the noise's; before the trend was removed, a like record of an 11.6 /
/// 14 Hz stage drifting 340 mm had 7.6 times the drift-free error: a
/// velocity ramp leaks into every line of each period).
#[test]
fn a_drift_removed_is_not_noise() {
    let dir = tempfile::tempdir().unwrap();
    // The low stage without Coulomb friction, seed 7.
    let mk = |off: f64| {
        stage(Stage {
            cv: (5e-6, 5e-6),
            coulomb: (0.0, 0.0, 0.5),
            off,
            seed: 7,
            ..LOW
        })
    };
    let excite = low_excite("40", "12");
    let (_, still, ex0) = record(dir.path(), "still", &mk(0.0), &excite);
    let (_, drifting, ex1) = record(dir.path(), "drifting", &mk(1e-5), &excite);
    assert!(ex1 > ex0 + 20.0, "drift {ex1} mm against {ex0} mm");
    let a = identify_json(&[still.to_str().unwrap()]);
    let b = identify_json(&[drifting.to_str().unwrap()]);
    for key in [
        ("px", "resonances_hz"),
        ("px", "antiresonances_hz"),
        ("pz", "resonances_hz"),
    ] {
        let (x, y) = (first(&a[key.0][key.1]), first(&b[key.0][key.1]));
        assert!(
            (y / x - 1.0).abs() < 0.002,
            "{key:?}: {x} Hz still, {y} Hz drifting"
        );
    }
    let (ea, eb) = (f(&a["fit"]["px"]["rel_rms"]), f(&b["fit"]["px"]["rel_rms"]));
    assert!(
        eb <= 1.5 * ea,
        "P_x fit error {eb} drifting against {ea} still"
    );
}

/// Must show, on a stand-in of the second bench: four records of a 1 kHz
/// open-loop stage (force in V, encoders in mm with a 1 um step and
/// 0.2 um noise), 0.2 Hz lines 0.2-20 Hz, 5 s period, 20 periods, modes
/// placed like the line grid (`P_z`'s peak 11.0-12.0 Hz, `P_x`'s
/// 13.6-14.2 Hz), Coulomb friction of 2.5-5 % of the excitation's peak,
/// a force offset that drifts each record tens of mm, 0-2 samples of
/// delay. `identify REC --period-s 5` (no config: units as recorded):
/// `P_x`'s resonance and antiresonance and `P_z`'s resonance within 5 %
/// of the physics (the tolerance against its line grid), with no
/// poor-fit warning and the `[plant]` offered.
#[test]
fn stand_in_of_the_second_bench_is_identified() {
    let dir = tempfile::tempdir().unwrap();
    let excite = low_excite("20", "20");
    for (i, (fa, fr, fc, vs, off, d)) in [
        (11.6, 13.6, 5e-4, 0.5, 4e-5, 0),
        (12.0, 14.0, 1e-3, 1.0, 6e-5, 1),
        (11.4, 14.2, 8e-4, 2.0, 1e-4, 2),
        (11.0, 14.2, 1e-3, 0.3, 5e-5, 1),
    ]
    .into_iter()
    .enumerate()
    {
        let text = stage(Stage {
            fa_fr: (fa, fr),
            zeta: 0.04,
            coulomb: (fc, 0.5 * fc, vs),
            off,
            delay: d,
            seed: 11 + i as u64,
            ..LOW
        });
        let name = format!("bench2_{i}");
        let (cfg, rec, excursion) = record(dir.path(), &name, &text, &excite);
        assert!(excursion > 10.0, "{name}: drift of only {excursion} mm");
        let v = identify_json(&[rec.to_str().unwrap(), "--period-s", "5"]);
        let e = errors(&v, truth(&cfg));
        assert!(
            e.iter().all(|e| e.abs() <= 0.05),
            "{name}: relative errors {e:?}\n{}",
            v["warnings"]
        );
        assert!(!poor_fit_warned(&v), "{name}: {}", v["warnings"]);
        assert_eq!(v["plant_offered"], true, "{name}");
    }
}

/// When the fit stays poor, no `[plant]` is offered: a stage with a third
/// mode (40 % of the table mass at 16 Hz) that no two-mass model
/// describes. The text says what the lines show and prints the section
/// commented out; `-o` writes it commented out; `--force-plant` writes it.
#[test]
fn a_poor_fit_offers_no_plant_unless_forced() {
    let dir = tempfile::tempdir().unwrap();
    let mut text = stage(Stage {
        fa_fr: (11.6, 14.0),
        coulomb: (1e-3, 5e-4, 0.5),
        off: 4e-5,
        seed: 3,
        ..LOW
    });
    text.push_str(
        "\n[simulation.extra_mode]\nshare = 0.4\nfrequency_hz = 16.0\ndamping_ratio = 0.02\n",
    );
    let excite = low_excite("20", "10");
    let (_, rec, _) = record(dir.path(), "three", &text, &excite);
    let v = identify_json(&[rec.to_str().unwrap(), "--period-s", "5"]);
    assert!(poor_fit_warned(&v), "{}", v["warnings"]);
    assert_eq!(v["plant_offered"], false);
    assert!(!v["line_grid"]["px_peaks_hz"].as_array().unwrap().is_empty());
    let out = dir.path().join("plant.toml");
    let o = common::milc_cmd()
        .arg("identify")
        .arg(&rec)
        .args(["--period-s", "5", "-o"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success());
    let stdout = String::from_utf8_lossy(&o.stdout);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        !stdout.lines().any(|l| l.starts_with("[plant]")),
        "{stdout}"
    );
    assert!(stdout.contains("line grid   P_x peaks"), "{stdout}");
    assert!(stderr.contains("no [plant] offered"), "{stderr}");
    let written = std::fs::read_to_string(&out).unwrap();
    assert!(written.lines().all(|l| l.starts_with('#')), "{written}");
    let forced = dir.path().join("forced.toml");
    let o = common::milc_cmd()
        .arg("identify")
        .arg(&rec)
        .args(["--period-s", "5", "--force-plant", "-o"])
        .arg(&forced)
        .output()
        .unwrap();
    assert!(o.status.success());
    let written = std::fs::read_to_string(&forced).unwrap();
    assert!(written.lines().any(|l| l == "[plant]"), "{written}");
    assert!(written.contains("--force-plant"), "{written}");
}
