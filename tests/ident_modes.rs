//! Issue 11, what it must show on simulated machines: no unmodelled mode
//! where the machine has none (encoder quantisation, friction and lead
//! error repeat with a periodic excitation and must not be read as a
//! mode), and an extra mode found on machines it was not tuned on. The
//! truth is the simulator's physics (`Simulator::modes_hz`, its
//! `delay_samples`), not a number `identify` printed.

use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::common;
use crate::ident_honest::{f, identify_json, identify_text};

/// `milc simulate --excite` with the CLI's defaults beside `extra`.
fn simulate(cfg: &Path, out: &Path, extra: &[&str]) {
    let o = common::milc_cmd()
        .arg("simulate")
        .arg("-c")
        .arg(cfg)
        .args(extra)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn modes(v: &Value) -> Vec<f64> {
    v["unmodelled_modes_hz"]
        .as_array()
        .unwrap()
        .iter()
        .map(f)
        .collect()
}

/// No unmodelled mode and no delay: the simulator has neither. The delay
/// bound 0.2 samples is the resolution the flexible axis's one-sample
/// delay is found with (within 20 %); a real misfit the delay term absorbs
/// on these axes (friction acting as a damper at small velocity, the
/// mismatch of the damping) is a phase of a degree or two at 1 kHz, a few
/// hundredths of a sample.
fn assert_clean(cfg: &Path, rec: &Path, what: &str) {
    let v = identify_json(&[rec.to_str().unwrap(), "-c", cfg.to_str().unwrap()]);
    assert!(
        modes(&v).is_empty(),
        "{what}: unmodelled modes {:?} (damping {}) on an axis without one",
        modes(&v),
        v["unmodelled_damping"]
    );
    let d = f(&v["delay_samples"]);
    assert!(
        d.abs() < 0.2,
        "{what}: delay {d} samples on an axis without delay"
    );
}

/// The shipped axis (no `[simulation]`: the simulator's realistic
/// defaults, 0.25 um table encoder). Before the floor of the non-excited
/// lines was counted, its default multisine record (2-1000 Hz, 5 periods)
/// gave an "unmodelled mode" near 960 Hz in `P_z`, where the table's
/// response is down at its quantisation floor.
#[test]
fn shipped_axis_shows_no_unmodelled_mode() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = common::root().join("configs/axis_x.toml");
    let rec = dir.path().join("ms.csv");
    simulate(&cfg, &rec, &["--excite", "multisine"]);
    assert_clean(&cfg, &rec, "axis_x multisine");
}

/// The realistic axis (its realism written out) with other designs and
/// period counts: Schroeder multisine, random-phase odd-odd (8 periods of
/// 0.5 s), PRBS over the whole band up to Nyquist (the old detector
/// reported 1479 and 1678 Hz on it).
#[test]
fn realistic_axis_shows_no_unmodelled_mode_with_any_design() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = common::root().join("configs/axis_x_realistic.toml");
    for (name, extra) in [
        ("multisine", vec!["--excite", "multisine", "--periods", "4"]),
        (
            "odd-odd",
            vec!["--excite", "odd-odd", "--periods", "8", "--period", "0.5"],
        ),
        ("prbs", vec!["--excite", "prbs"]),
    ] {
        let rec = dir.path().join(format!("{name}.csv"));
        simulate(&cfg, &rec, &extra);
        assert_clean(&cfg, &rec, name);
    }
}

/// The flexible axis with another fixture: `share` of the table mass at
/// `freq` (held table), damping `zeta`, `delay` samples, noise `noise_mm`
/// on both encoders (None: the config's).
fn machine(
    dir: &Path,
    share: f64,
    freq: f64,
    zeta: f64,
    delay: u32,
    noise_mm: Option<f64>,
) -> PathBuf {
    let flex =
        std::fs::read_to_string(common::root().join("configs/axis_x_flexible.toml")).unwrap();
    let mut in_noise = false;
    let text: String = flex
        .lines()
        .map(|l| {
            if l.starts_with('[') {
                in_noise = l.starts_with("[simulation.noise]");
            }
            let key = l.split('=').next().unwrap_or("").trim();
            match (key, noise_mm) {
                ("share", _) => format!("share = {share}"),
                ("frequency_hz", _) => format!("frequency_hz = {freq}"),
                ("damping_ratio", _) => format!("damping_ratio = {zeta}"),
                ("delay_samples", _) => format!("delay_samples = {delay}"),
                ("motor" | "table", Some(n)) if in_noise => format!("{key} = {n:e}"),
                _ => l.to_string(),
            }
        })
        .map(|l| l + "\n")
        .collect();
    let p = dir.join(format!("m{freq}.toml"));
    std::fs::write(&p, text).unwrap();
    p
}

/// The coupled fixture mode of the true axis, from its physics.
fn true_extra_mode(cfg: &Path) -> f64 {
    let axis = milc::config::AxisConfig::load(cfg).unwrap();
    let sim = milc::sim::SimulationConfig::from_axis(&axis, cfg).unwrap();
    let m = milc::sim::Simulator::new(&axis, sim, cfg)
        .unwrap()
        .modes_hz();
    assert_eq!(m.len(), 2, "{m:?}");
    m[1]
}

/// Two machines the detector was not developed on: a 450 Hz fixture of
/// 10 % of the table mass, a one-sample delay and the paper's 0.5 um
/// encoder noise (ten times the config's), Schroeder multisine; and a
/// 200 Hz fixture of 20 %, lighter damping, no delay, random-phase
/// odd-odd (4 Hz lines: its half-power band of ~9 Hz spans two). The mode
/// within 2 % of the physics (the fit of a lightly damped resonance on
/// 1-4 Hz lines is good to a fraction of its half-power band, ~1 %), the
/// delay within 20 % of a sample, and nothing else reported.
#[test]
fn unseen_machines_extra_mode_and_delay_are_found() {
    let dir = tempfile::tempdir().unwrap();
    for (share, freq, zeta, delay, noise, excite) in [
        (0.10, 450.0, 0.03, 1, Some(5.0e-4), "multisine"),
        (0.20, 200.0, 0.02, 0, None, "odd-odd"),
    ] {
        let cfg = machine(dir.path(), share, freq, zeta, delay, noise);
        let truth = true_extra_mode(&cfg);
        let rec = dir.path().join(format!("m{freq}.csv"));
        simulate(&cfg, &rec, &["--excite", excite, "--periods", "4"]);
        let v = identify_json(&[rec.to_str().unwrap(), "-c", cfg.to_str().unwrap()]);
        let found = modes(&v);
        assert!(
            found.len() == 1 && (found[0] / truth - 1.0).abs() <= 0.02,
            "{freq} Hz fixture: coupled mode {truth:.1} Hz, reported {found:?}"
        );
        // The coupled mode is mostly the fixture's motion (10-20 % of the
        // table mass on its own spring), so its modal damping is of the
        // fixture damper's order; the coupling's damping c_s adds a little.
        // Within a factor 2 of it, and reported beside the frequency.
        let z = v["unmodelled_damping"].as_array().unwrap();
        assert!(
            z.len() == 1 && (0.5 * zeta..=2.0 * zeta).contains(&f(&z[0])),
            "{freq} Hz fixture: damping {z:?}, fixture {zeta}"
        );
        let d = f(&v["delay_samples"]);
        assert!(
            (d - delay as f64).abs() <= 0.2,
            "{freq} Hz fixture: delay {d} samples, true {delay}"
        );
    }
}

/// A parameter at its bound is named with what it means, in the text and
/// in the JSON. On the realistic axis the fit puts all damping into the
/// coupling: `c_motor` and `c_table` end at the optimiser's lower bound
/// (e^-25 of their start, ~1e-15 against the true axis's 2.4e-4: the
/// friction and the coupling's damping cannot be told apart in the band).
#[test]
fn parameter_at_bound_is_named_with_its_meaning() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = common::root().join("configs/axis_x_realistic.toml");
    let rec = dir.path().join("ms.csv");
    simulate(&cfg, &rec, &["--excite", "multisine"]);
    let v = identify_json(&[rec.to_str().unwrap()]);
    let at = v["at_bound"].as_array().unwrap();
    let c_motor = at
        .iter()
        .find(|b| b["parameter"] == "c_motor")
        .unwrap_or_else(|| panic!("c_motor not reported at a bound: {at:?}"));
    assert_eq!(c_motor["bound"], "lower");
    assert!(
        c_motor["meaning"]
            .as_str()
            .unwrap()
            .contains("the damping sits in the coupling"),
        "{c_motor}"
    );
    // The reported value is at the bound indeed: far below anything physical.
    assert!(f(&v["plant"]["c_motor"]) < 1e-9, "{}", v["plant"]);
    // Each reported bound is also a warning, in the text output too.
    let o = common::milc_cmd()
        .arg("identify")
        .arg(&rec)
        .output()
        .unwrap();
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stderr);
    for b in at {
        let p = b["parameter"].as_str().unwrap();
        assert!(
            text.contains(&format!(
                "{p} at its lower bound: {}",
                b["meaning"].as_str().unwrap()
            )),
            "{p}: {text}"
        );
    }
}

/// Issue 20: a lightly damped mode among the distortion lines of an
/// odd-odd record (lines 1, 5, 9, ... Hz excited: 4 Hz apart). Fixtures of
/// 15 % of the table mass at 230 and 280 Hz with damping 0.01 couple to
/// modes near 251 and 305 Hz whose half-power half-width `z f` (about 3 Hz)
/// is narrower than the excited lines' spacing: the excited lines alone
/// do not resolve them (before, such a candidate was dropped), the
/// non-excited lines, 1 Hz apart, show their peak. Each found within 2 %
/// of the physics (the residual fit on lines 4 Hz apart places a peak of
/// half-width 3 Hz to a fraction of it, well under 1 %), with a damping
/// within a factor 2 of the fixture's, nothing else reported, and the
/// y_m distortion level printed.
#[test]
fn mode_among_the_distortion_lines_is_found() {
    let dir = tempfile::tempdir().unwrap();
    for freq in [230.0, 280.0] {
        let zeta = 0.01;
        let cfg = machine(dir.path(), 0.15, freq, zeta, 0, None);
        let truth = true_extra_mode(&cfg);
        assert!(zeta * truth < 4.0, "not narrower than the excited spacing");
        let rec = dir.path().join(format!("m{freq}.csv"));
        simulate(&cfg, &rec, &["--excite", "odd-odd", "--periods", "6"]);
        let v = identify_json(&[rec.to_str().unwrap(), "-c", cfg.to_str().unwrap()]);
        let found = modes(&v);
        assert!(
            found.len() == 1 && (found[0] / truth - 1.0).abs() <= 0.02,
            "{freq} Hz fixture: coupled mode {truth:.1} Hz, reported {found:?}"
        );
        let z = f(&v["unmodelled_damping"][0]);
        assert!((0.5 * zeta..=2.0 * zeta).contains(&z), "damping {z}");
        let text = identify_text(&[rec.as_os_str(), "-c".as_ref(), cfg.as_os_str()]);
        assert!(
            text.contains("distortion  y_m non-excited odd  lines"),
            "{text}"
        );
    }
}
