//! Issue 11: `identify` says what its model leaves out (delay, unmodelled
//! modes, noise and nonlinear distortion) and claims nothing the data
//! cannot show. Real bench record and records of milc's own simulator.

use std::path::Path;

use serde_json::Value;

use crate::common;

pub(crate) fn identify_json(args: &[&str]) -> Value {
    common::json_of(
        common::milc_cmd()
            .arg("identify")
            .args(args)
            .args(["--format", "json"]),
    )
}

/// `milc identify` with `args`: its text report (stdout), after success.
pub(crate) fn identify_text(args: &[&std::ffi::OsStr]) -> String {
    let o = common::milc_cmd()
        .arg("identify")
        .args(args)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub(crate) fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// The real bench record (every line 11-250 Hz excited, 19 usable periods).
#[test]
fn real_record_reports_delay_unmodelled_mode_noise_and_checks_pz() {
    let rec = common::data_dir().join("twomass_multisine_a.csv");
    let j = identify_json(&[rec.to_str().unwrap()]);
    // The two modes as before the delay term (76.2 / 53.9 Hz), within 1 Hz.
    assert!(
        (f(&j["px"]["resonances_hz"][0]) - 76.2).abs() < 1.0,
        "{}",
        j["px"]
    );
    assert!(
        (f(&j["px"]["antiresonances_hz"][0]) - 53.9).abs() < 1.0,
        "{}",
        j["px"]
    );
    // The mode near 231-237 Hz that the two-mass model cannot describe.
    let um = j["unmodelled_modes_hz"].as_array().unwrap();
    assert!(
        um.iter().any(|v| (220.0..245.0).contains(&f(v))),
        "unmodelled {um:?}"
    );
    assert_eq!(um.len(), j["unmodelled_damping"].as_array().unwrap().len());
    // The delay is reported, in s and samples, consistently; the measured
    // phase leads the ZOH + backward-difference model by ~7 deg at 249 Hz,
    // i.e. a fraction of a sample: well inside +-1 sample.
    let d = f(&j["delay_s"]);
    assert!((f(&j["delay_samples"]) - d * 2500.0).abs() < 1e-9);
    assert!(d.abs() < 1.0 / 2500.0 && d != 0.0, "delay {d}");
    // Noise from the 19 periods, per signal: below the excited lines.
    for s in ["tau", "y_m", "y_t"] {
        let n = f(&j["noise_db"][s]);
        assert!(n < -20.0, "{s}: noise {n} dB");
    }
    // Every line excited: the design leaves no distortion lines.
    assert!(j["nonlinear_distortion"].is_null());
    // P_z's own resonance, fitted from P_z alone, agrees with P_x's
    // antiresonance within the mode's half-power bandwidth (zeta f ~ 1.4 Hz).
    let own = f(&j["pz"]["resonances_hz"][0]);
    let anti = f(&j["px"]["antiresonances_hz"][0]);
    assert!((own - anti).abs() < 1.4, "P_z {own} vs P_x anti {anti}");
    assert!((f(&j["pz"]["minus_px_antiresonance_hz"]) - (own - anti)).abs() < 1e-9);
    // The fit error is judged against the noise: 9 % against 0.3 % is model error.
    assert_eq!(j["judgement"]["px"]["explained"], Value::Bool(false));
}

/// With `--no-delay` the delay is 0 and the modes stay.
#[test]
fn no_delay_option_fits_none() {
    let rec = common::data_dir().join("twomass_multisine_a.csv");
    let j = identify_json(&[rec.to_str().unwrap(), "--no-delay"]);
    assert_eq!(f(&j["delay_s"]), 0.0);
    assert!((f(&j["px"]["resonances_hz"][0]) - 76.2).abs() < 1.0);
}

/// An axis config of the shipped axis with a `[simulation]` section; no
/// `[learning]` when `learning` is false.
fn axis_config(dir: &Path, name: &str, friction: f64, learning: bool) -> std::path::PathBuf {
    let shipped = std::fs::read_to_string(common::root().join("configs/axis_x.toml")).unwrap();
    let mut text = String::new();
    for line in shipped.lines() {
        if line.starts_with("[learning]") && !learning {
            break;
        }
        text.push_str(line);
        text.push('\n');
    }
    if learning {
        text.push_str(&format!(
            "\n[simulation]\nmismatch = {{ m_motor = 1.0, m_table = 1.0, k_s = 1.0, c_s = 1.0, c_motor = 1.0, c_table = 1.0 }}\n\
             friction = {{ coulomb_motor = {}, coulomb_table = {}, feedforward = 0.0 }}\n\
             lead_error = {{ amplitude = 0.0, slope = 0.0 }}\nencoder = {{ motor = 0.0, table = 0.0 }}\n\
             noise = {{ motor = 2.0e-5, table = 5.0e-5 }}\n",
            friction,
            friction * 2.0 / 3.0
        ));
    }
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn simulate(cfg: &Path, out: &Path, excite: &str, periods: usize) {
    let o = common::milc_cmd()
        .args(["simulate", "--config"])
        .arg(cfg)
        .args([
            "--excite", excite, "--f-min", "5", "--f-max", "600", "--period", "0.5",
        ])
        .args(["--periods", &periods.to_string(), "--out"])
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// Odd-odd random-phase multisine on the simulated axis: with Coulomb
/// friction (an odd nonlinearity) the non-excited odd lines rise above the
/// noise and the even ones do not; with friction off neither does. The
/// linear records show no unmodelled mode and no delay (the simulator has
/// neither).
#[test]
fn odd_odd_design_separates_friction_from_noise() {
    let dir = tempfile::tempdir().unwrap();
    for (name, fr) in [("lin", 0.0), ("fric", 0.3)] {
        let cfg = axis_config(dir.path(), &format!("{name}.toml"), fr, true);
        let rec = dir.path().join(format!("{name}.csv"));
        simulate(&cfg, &rec, "odd-odd", 8);
        let j = identify_json(&[rec.to_str().unwrap()]);
        let nd = &j["nonlinear_distortion"];
        for s in ["tau", "y_m", "y_t"] {
            let (odd, even) = (&nd[s]["odd_above_noise"], &nd[s]["even_above_noise"]);
            assert!(
                nd[s]["odd_db"].is_number() && nd[s]["even_db"].is_number(),
                "{nd}"
            );
            // Friction tanh(v / v_s) is odd: it puts nothing on even lines.
            assert_eq!(even, &Value::Bool(false), "{name} {s}: {nd}");
            assert_eq!(odd, &Value::Bool(fr > 0.0), "{name} {s}: {nd}");
            if fr > 0.0 {
                // Above the noise by far more than the 4-sigma test needs.
                let gap = f(&nd[s]["odd_db"]) - f(&j["noise_db"][s]);
                assert!(gap > 10.0, "{s}: odd lines only {gap} dB above the noise");
            }
        }
        if fr == 0.0 {
            assert!(
                j["unmodelled_modes_hz"].as_array().unwrap().is_empty(),
                "{}",
                j["unmodelled_modes_hz"]
            );
            // The exact linear loop: no delay beyond rounding (1 % of a sample).
            assert!(
                f(&j["delay_samples"]).abs() < 0.01,
                "{}",
                j["delay_samples"]
            );
        }
    }
}

/// Two periods recorded (one usable after the start-up period is
/// dropped): no coherence, standard deviation or noise is claimed, and a
/// config without `[learning]` is accepted.
#[test]
fn two_periods_claim_no_spread_and_config_needs_no_learning() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = axis_config(dir.path(), "sim.toml", 0.0, true);
    let rec = dir.path().join("two.csv");
    simulate(&cfg, &rec, "multisine", 2);
    let bare = axis_config(dir.path(), "bare.toml", 0.0, false);
    assert!(!std::fs::read_to_string(&bare)
        .unwrap()
        .contains("[learning]"));
    let j = identify_json(&[
        rec.to_str().unwrap(),
        "--period",
        "2000",
        "--config",
        bare.to_str().unwrap(),
    ]);
    assert_eq!(j["frf"]["blocks"], 1);
    assert!(j["frf"]["px_min_coherence"].is_null(), "{}", j["frf"]);
    assert!(j["noise_db"].is_null());
    assert!(j["fit"]["px"]["rel_rms_coh"].is_null());
    let w: Vec<&str> = j["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(w.iter().any(|s| s.contains("no coherence")), "{w:?}");
    // The fit still finds the modes (noise-light linear loop).
    assert!(j["px"]["resonances_hz"].as_array().unwrap().len() == 1);
}

/// The simulated flexible axis (`configs/axis_x_flexible.toml`: a fixture
/// mode and a one-sample delay the two-mass model lacks): `identify`
/// reports the extra mode within 2 % of the true axis's coupled mode
/// (`Simulator::modes_hz`, computed from the physics, not from the fit) and
/// the delay within 20 % of one sample; the realistic axis without them
/// shows a delay within 0.2 samples of zero.
#[test]
fn simulated_extra_mode_and_delay_are_found() {
    let dir = tempfile::tempdir().unwrap();
    let flex = common::root().join("configs/axis_x_flexible.toml");
    let cfg = milc::config::AxisConfig::load(&flex).unwrap();
    let sim_cfg = milc::sim::SimulationConfig::from_axis(&cfg, &flex).unwrap();
    let mode = milc::sim::Simulator::new(&cfg, sim_cfg, &flex)
        .unwrap()
        .modes_hz()[1];
    let rec = dir.path().join("flex.csv");
    let o = common::milc_cmd()
        .args(["simulate", "--excite", "multisine", "--periods", "6", "-c"])
        .arg(&flex)
        .arg("--out")
        .arg(&rec)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v = identify_json(&[rec.to_str().unwrap(), "-c", flex.to_str().unwrap()]);
    let modes: Vec<f64> = v["unmodelled_modes_hz"]
        .as_array()
        .unwrap()
        .iter()
        .map(f)
        .collect();
    assert!(
        modes.iter().any(|m| (m / mode - 1.0).abs() <= 0.02),
        "extra mode at {mode:.1} Hz, reported {modes:?}"
    );
    let d = f(&v["delay_samples"]);
    assert!((d - 1.0).abs() <= 0.2, "delay {d} samples, true 1");
    let real = common::root().join("configs/axis_x_realistic.toml");
    let rec = dir.path().join("real.csv");
    let o = common::milc_cmd()
        .args(["simulate", "--excite", "multisine", "--periods", "6", "-c"])
        .arg(&real)
        .arg("--out")
        .arg(&rec)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v = identify_json(&[rec.to_str().unwrap(), "-c", real.to_str().unwrap()]);
    let d = f(&v["delay_samples"]);
    assert!(d.abs() <= 0.2, "delay {d} samples on an axis without delay");
}

/// Issue 20: a record read without a configuration is in its own units
/// (the bench record: A and rad), and the text and the written `[plant]`
/// say so instead of offering it for pasting into an axis config (in
/// cmd and mm); with a configuration, cmd and mm.
#[test]
fn units_are_named_from_the_record_without_a_config() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("plant.toml");
    let bench = common::data_dir().join("twomass_multisine_a.csv");
    let text = identify_text(&[bench.as_os_str(), "-o".as_ref(), out.as_os_str()]);
    assert!(
        text.contains("units       as recorded: tau -> y_m"),
        "{text}"
    );
    let plant = std::fs::read_to_string(&out).unwrap();
    assert!(!plant.contains("paste into an axis config"), "{plant}");
    assert!(plant.contains("units as recorded"), "{plant}");
    // The written section still reads as a [plant] (same numbers).
    assert!(plant.contains("kind = \"two_mass\""), "{plant}");
    // A simulated record read through a config: milc's units. Four
    // periods (three used): with two, no coherence weighs the lines, the
    // table's lines near 1 kHz at its encoder floor make the fit "poor"
    // and no [plant] is offered (issue 27).
    let cfg = common::root().join("configs/axis_x.toml");
    let rec = dir.path().join("ms.csv");
    let s = common::milc_cmd()
        .args(["simulate", "--excite", "multisine", "--periods", "4", "-c"])
        .arg(&cfg)
        .arg("--out")
        .arg(&rec)
        .output()
        .unwrap();
    assert!(s.status.success());
    let text = identify_text(&[rec.as_os_str(), "-c".as_ref(), cfg.as_os_str()]);
    assert!(text.contains("units       cmd and mm"), "{text}");
    assert!(text.contains("paste into an axis config"), "{text}");
}
