//! The simulated machine (`milc::sim`) against the learning model, and its
//! realism settings.

use milc::law::model::milc_model;
use milc::sim::{config::MOTOR_ENCODER_MM, SimulationConfig, Simulator};
use milc::trajectory::SCurveOptions;

use crate::common::*;

fn short_move() -> SCurveOptions {
    SCurveOptions {
        step_mm: 5.0,
        steps: 1,
        dwell_s: 0.05,
        lead_in_s: 0.01,
        tail_s: 0.05,
        ..SCurveOptions::default()
    }
}

/// With every effect off, the simulated `y_m`, `y_t` are the learning
/// model's prediction `H_M [u; r]` (eq. 27): same discrete loop, same ZOH.
#[test]
fn ideal_simulation_equals_learning_model() {
    let cfg = axis_x();
    let ts = cfg.ts();
    let r_d = short_move().sample(ts).unwrap();
    let n = r_d.len();
    // A corrected reference and an offset that are not trivially related to r_d.
    let r: Vec<f64> = r_d
        .iter()
        .enumerate()
        .map(|(k, v)| v * 1.01 + 0.02 * (k as f64 * ts * 37.0).sin())
        .collect();
    let u: Vec<f64> = (0..n)
        .map(|k| {
            5.0 * (k as f64 * ts * 2.0 * std::f64::consts::PI * 60.0).sin()
                * (-(k as f64) * ts * 3.0).exp()
        })
        .collect();
    let sim = Simulator::new(
        &cfg,
        SimulationConfig::ideal(),
        std::path::Path::new("axis_x.toml"),
    )
    .unwrap();
    let rec = sim.run(&r, &u, None, 1, &mut |_| {}).unwrap();
    let h = milc_model(&cfg.blocks().unwrap()).unwrap();
    let out = h.forced_response(&[&u, &r]);
    let ym_model: Vec<f64> = out[0].iter().zip(&r).map(|(e, r)| e + r).collect();
    let dm = rel_diff(&rec.y_m, &ym_model);
    let dt = rel_diff(&rec.y_t, &out[1]);
    assert!(dm < 1e-9, "y_m: relative difference {dm:e}");
    assert!(dt < 1e-9, "y_t: relative difference {dt:e}");
    // And the feedback effort is K_pp (r - y_m) = -K_pp (first output of H_M).
    let uc_model: Vec<f64> = out[0].iter().map(|e| -cfg.controller.kpp * e).collect();
    let du = rel_diff(&rec.u_c, &uc_model);
    assert!(du < 1e-9, "u_c: relative difference {du:e}");
}

/// The realistic default is not the linear model: quantised to the motor
/// encoder's step, and off the model's prediction by more than the 1e-9
/// above (mismatch, friction), yet still close (a few per cent of the
/// following error), and repeatable from its seed.
#[test]
fn default_realism_is_quantised_repeatable_and_near_the_model() {
    let cfg = axis_x();
    let ts = cfg.ts();
    let r = short_move().sample(ts).unwrap();
    let u = vec![0.0; r.len()];
    let path = std::path::Path::new("axis_x.toml");
    let sim = Simulator::new(&cfg, SimulationConfig::from_axis(&cfg, path).unwrap(), path).unwrap();
    let a = sim.run(&r, &u, None, 5, &mut |_| {}).unwrap();
    let b = sim.run(&r, &u, None, 5, &mut |_| {}).unwrap();
    assert_eq!(a, b, "same seed, same trial");
    let c = sim.run(&r, &u, None, 6, &mut |_| {}).unwrap();
    assert_ne!(a.y_m, c.y_m, "another seed, other noise");
    for &y in &a.y_m {
        let q = y / MOTOR_ENCODER_MM;
        assert!(
            (q - q.round()).abs() < 1e-6,
            "y_m = {y} is not a multiple of the encoder step"
        );
    }
    let h = milc_model(&cfg.blocks().unwrap()).unwrap();
    let out = h.forced_response(&[&u, &r]);
    let e_sim: Vec<f64> = r.iter().zip(&a.y_m).map(|(r, y)| r - y).collect();
    let e_model: Vec<f64> = out[0].iter().map(|e| -e).collect();
    let d = rel_diff(&e_sim, &e_model);
    // The floor is what quantisation alone can explain: an error uniform on
    // +-q/2 has RMS q/sqrt(12); the default's mismatch and friction must
    // move the following error by clearly more (10x), or the "realistic"
    // default is quantisation only.
    let quant = MOTOR_ENCODER_MM / 12f64.sqrt() / rms(&e_model);
    assert!(
        d > 10.0 * quant && d < 0.2,
        "following error off the nominal model by {d:.2e} (quantisation alone {quant:.2e})"
    );
}

/// An unknown key in `[simulation]` is a config error naming the key.
#[test]
fn unknown_simulation_key_is_named() {
    let text = std::fs::read_to_string(root().join("configs/axis_x.toml")).unwrap()
        + "\n[simulation.friction]\ncolomb_motor = 0.1\n";
    let path = std::path::Path::new("bad.toml");
    let cfg = milc::config::AxisConfig::parse(&text, path).unwrap();
    let err = SimulationConfig::from_axis(&cfg, path).unwrap_err();
    assert_eq!(err.exit_code(), 2);
    let msg = err.to_string();
    assert!(msg.contains("simulation.friction.colomb_motor"), "{msg}");
    let text = std::fs::read_to_string(root().join("configs/axis_x.toml")).unwrap()
        + "\n[simulation.noise]\nmotor = -1.0\n";
    let cfg = milc::config::AxisConfig::parse(&text, path).unwrap();
    let msg = SimulationConfig::from_axis(&cfg, path)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("simulation.noise.motor"), "{msg}");
}

/// `configs/axis_x_realistic.toml` writes out exactly the defaults a config
/// without `[simulation]` gets; `configs/axis_x_ideal.toml` is the ideal axis.
#[test]
fn shipped_simulation_configs() {
    let p = root().join("configs/axis_x_realistic.toml");
    let cfg = milc::config::AxisConfig::load(&p).unwrap();
    let s = SimulationConfig::from_axis(&cfg, &p).unwrap();
    let d = SimulationConfig::default();
    assert!((s.encoder.motor - d.encoder.motor).abs() <= 1e-15 * d.encoder.motor);
    assert_eq!(
        SimulationConfig {
            encoder: d.encoder,
            ..s
        },
        d,
        "axis_x_realistic.toml and the code's defaults differ"
    );
    let p = root().join("configs/axis_x_ideal.toml");
    let cfg = milc::config::AxisConfig::load(&p).unwrap();
    assert_eq!(
        SimulationConfig::from_axis(&cfg, &p).unwrap(),
        SimulationConfig::ideal()
    );
    // The rest of both files is the shipped axis.
    let x = axis_x();
    assert_eq!(
        (cfg.plant, cfg.controller, cfg.learning),
        (x.plant, x.controller, x.learning)
    );
}

fn milc_cmd() -> assert_cmd::Command {
    assert_cmd::Command::cargo_bin("milc").unwrap()
}

/// `milc simulate` end to end: the trial has the SPEC's columns, its `u_c`
/// is `kpp (r - y_m)` of its own columns, `--ideal` gives the library's ideal
/// run, and a recorded trial is never replaced without `--force`.
/// A feedforward `r = r_d` (the short move), `u = 0`, written to `dir/name`.
fn write_plain_ff(
    dir: &std::path::Path,
    name: &str,
) -> (std::path::PathBuf, milc::io::Feedforward) {
    let ts = axis_x().ts();
    let r_d = short_move().sample(ts).unwrap();
    let ff = milc::io::Feedforward {
        ts,
        r_d: r_d.clone(),
        r: r_d.clone(),
        u: vec![0.0; r_d.len()],
    };
    let path = dir.join(name);
    std::fs::write(&path, ff.to_csv()).unwrap();
    (path, ff)
}

#[test]
fn simulate_cli_writes_a_trial_and_keeps_it() {
    let d = tempfile::tempdir().unwrap();
    let cfg_path = root().join("configs/axis_x.toml");
    let (ff_path, ff) = write_plain_ff(d.path(), "ff_00.csv");
    let cfg = axis_x();
    let (ts, r_d) = (ff.ts, ff.r_d.clone());
    let out = d.path().join("trial_00.csv");
    let args = |extra: &[&str]| {
        let mut v = vec![
            "simulate".to_string(),
            "--config".into(),
            cfg_path.display().to_string(),
            "--ff".into(),
            ff_path.display().to_string(),
            "--out".into(),
            out.display().to_string(),
        ];
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    milc_cmd().args(args(&["--ideal"])).assert().success();
    let trial = milc::io::Trial::read(&out, Some(ts)).unwrap();
    let sim = Simulator::new(&cfg, SimulationConfig::ideal(), &cfg_path).unwrap();
    let rec = sim.run(&ff.r, &ff.u, None, 1, &mut |_| {}).unwrap();
    assert_eq!(trial.y_m, rec.y_m);
    assert_eq!(trial.y_t, rec.y_t);
    assert_eq!(trial.r_d, r_d);
    let u_c = trial.u_c.clone().unwrap();
    for (k, uc) in u_c.iter().enumerate() {
        assert_eq!(
            *uc,
            cfg.controller.kpp * (trial.r[k] - trial.y_m[k]),
            "sample {k}"
        );
    }
    assert!(trial.tau.is_some());
    // Never overwrite a recorded trial...
    let before = std::fs::read(&out).unwrap();
    milc_cmd()
        .args(args(&[]))
        .assert()
        .code(2)
        .stderr(predicates::str::contains("--overwrite"));
    assert_eq!(std::fs::read(&out).unwrap(), before);
    // ...unless asked: the realistic axis then gives another trial.
    milc_cmd().args(args(&["--force"])).assert().success();
    assert_ne!(std::fs::read(&out).unwrap(), before);
}

/// `--excite` in closed loop on the ideal axis: the record's columns, a
/// periodic excitation of the asked peak, and superposition (twice the
/// excitation, twice the response), which only holds if `x` really enters
/// the linear loop at the force command.
#[test]
fn excitation_record_is_linear_on_the_ideal_axis() {
    let d = tempfile::tempdir().unwrap();
    let cfg_path = root().join("configs/axis_x_ideal.toml");
    let run = |amp: &str, name: &str| {
        let out = d.path().join(name);
        milc_cmd()
            .args([
                "simulate",
                "--config",
                cfg_path.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ])
            .args([
                "--excite",
                "multisine",
                "--amplitude",
                amp,
                "--period",
                "0.25",
                "--periods",
                "2",
            ])
            .assert()
            .success();
        milc::io::table::read_csv(&out, &["t", "tau", "y_m", "y_t", "x"], &[]).unwrap()
    };
    let a = run("0.2", "a.csv");
    let b = run("0.4", "b.csv");
    assert_eq!(a.len(), 2000);
    let x = a.col("x");
    assert!((max_abs(x) - 0.2).abs() < 1e-12);
    assert_eq!(&x[..1000], &x[1000..]);
    for c in ["tau", "y_m", "y_t"] {
        let twice: Vec<f64> = a.col(c).iter().map(|v| 2.0 * v).collect();
        let dd = rel_diff(b.col(c), &twice);
        assert!(dd < 1e-12, "{c}: {dd:e}");
        assert!(max_abs(a.col(c)) > 0.0, "{c} moved");
    }
}

/// Each iteration gets fresh noise (the NN of trial_NN.csv is in the seed),
/// and a rerun of the same iteration gives the same file.
#[test]
fn noise_seed_follows_the_iteration() {
    let d = tempfile::tempdir().unwrap();
    let cfg_path = root().join("configs/axis_x.toml");
    let (ff_path, _) = write_plain_ff(d.path(), "ff.csv");
    let sim = |name: &str| {
        let out = d.path().join(name);
        milc_cmd()
            .args([
                "simulate",
                "--config",
                cfg_path.to_str().unwrap(),
                "--ff",
                ff_path.to_str().unwrap(),
            ])
            .args(["--out", out.to_str().unwrap(), "--force"])
            .assert()
            .success();
        std::fs::read(out).unwrap()
    };
    let a = sim("trial_01.csv");
    let b = sim("trial_02.csv");
    assert_ne!(a, b);
    assert_eq!(sim("trial_01.csv"), a);
}

/// A transfer-function plant has no physics to simulate: a config error
/// naming `plant.kind` (exit 2).
#[test]
fn simulate_needs_a_two_mass_plant() {
    let d = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(root().join("configs/axis_x.toml")).unwrap();
    let start = text.find("[plant]").unwrap();
    let end = text.find("[learning]").unwrap();
    let tf = "[plant]\nkind = \"transfer_functions\"\npx = { num = [0.0, 1.0], den = [1.0, -0.5] }\npz = { num = [1.0], den = [1.0] }\n\n";
    let cfg = d.path().join("tf.toml");
    std::fs::write(&cfg, format!("{}{}{}", &text[..start], tf, &text[end..])).unwrap();
    milc_cmd()
        .args([
            "simulate",
            "--config",
            cfg.to_str().unwrap(),
            "--excite",
            "prbs",
            "--out",
        ])
        .arg(d.path().join("rec.csv"))
        .assert()
        .code(2)
        .stderr(predicates::str::contains("plant.kind"));
}

/// Item 7 of issue 12: the lead error's effect on `y_t` against its closed
/// form. With only the lead error on, the spring's motor-side end sits at
/// `y_m + delta(y_m)`, `delta = a sin(2 pi y_m / p) + slope y_m`. At a
/// constant 10 mm/s and p = 5 mm the sinusoid is at 2 Hz, far below the
/// table mode (~60 Hz), so the table follows the nut quasi-statically:
/// `y_t(with) - y_t(without) = delta(y_m)` up to the mode's dynamic gain
/// `(f/f_t)^2 ~ 1e-3` and the motor loop's reaction through the spring
/// (the motor loop rejects the extra force; its effect on `y_m` is bounded
/// below by checking `y_m` too). Tolerance: 3% of the lead error's size.
#[test]
fn lead_error_moves_the_table_by_its_closed_form() {
    use milc::sim::config::LeadError;
    let cfg = axis_x();
    let ts = cfg.ts();
    let path = std::path::Path::new("axis_x.toml");
    let v = 10.0; // mm/s
    let n = (1.5 / ts) as usize;
    // A smooth start (0.1 s raised-cosine velocity ramp), then constant v.
    let t_ramp = 0.1;
    let r: Vec<f64> = (0..n)
        .map(|k| {
            let t = k as f64 * ts;
            if t < t_ramp {
                v * (t / 2.0
                    - t_ramp / (2.0 * std::f64::consts::PI)
                        * (std::f64::consts::PI * t / t_ramp).sin())
            } else {
                v * (t - t_ramp / 2.0)
            }
        })
        .collect();
    let u = vec![0.0; n];
    let plain = Simulator::new(&cfg, SimulationConfig::ideal(), path).unwrap();
    let mut sc = SimulationConfig::ideal();
    sc.ideal = false;
    let (a, p, slope) = (2e-3, 5.0, 5e-4);
    sc.lead_error = LeadError {
        amplitude: a,
        period: p,
        slope,
        growth_per_trial: 0.0,
    };
    let with = Simulator::new(&cfg, sc, path).unwrap();
    let x = plain.run(&r, &u, None, 1, &mut |_| {}).unwrap();
    let y = with.run(&r, &u, None, 1, &mut |_| {}).unwrap();
    let start = (0.5 / ts) as usize; // after the ramp's transient
    let mut worst: f64 = 0.0;
    let mut size: f64 = 0.0;
    for k in start..n {
        let ym = y.y_m[k];
        let delta = a * (2.0 * std::f64::consts::PI * ym / p).sin() + slope * ym;
        worst = worst.max((y.y_t[k] - x.y_t[k] - delta).abs());
        size = size.max(delta.abs());
    }
    assert!(size > 5e-3, "the lead error is too small to test: {size}");
    assert!(
        worst < 0.03 * size,
        "y_t shift off delta(y_m) by {worst:.3e} of {size:.3e}"
    );
    // It does change y_t (a simulator ignoring it would give 0 shift).
    let shift = (start..n)
        .map(|k| (y.y_t[k] - x.y_t[k]).abs())
        .fold(0.0, f64::max);
    assert!(shift > 0.5 * size);
}
