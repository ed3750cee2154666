//! The simulator's effects beyond the two-mass model (issue 10, item 1): an
//! extra mode (a fixture on the table), a computation delay, a lead error
//! that drifts from trial to trial, and the shipped flexible axis.

use milc::law::model::milc_model;
use milc::sim::config::ExtraMode;
use milc::sim::{SimulationConfig, Simulator};

use crate::common::*;

fn cfg_path(name: &str) -> std::path::PathBuf {
    root().join("configs").join(name)
}

/// The ideal axis with one effect switched on.
fn ideal_with(f: impl FnOnce(&mut SimulationConfig)) -> SimulationConfig {
    let mut s = SimulationConfig::ideal();
    f(&mut s);
    s
}

/// A smooth move and a velocity offset with content up to a few hundred Hz.
fn signals(n: usize, ts: f64) -> (Vec<f64>, Vec<f64>) {
    let r = raised_cosine(n, 2.0);
    let u = (0..n)
        .map(|k| {
            let t = k as f64 * ts;
            3.0 * (2.0 * std::f64::consts::PI * 40.0 * t).sin() * (-t * 8.0).exp()
        })
        .collect();
    (r, u)
}

/// The coupled modes against the closed form of an undamped three-mass
/// chain `m_M -k_s- m_B -k_f- m_f` (free-free): `w^2` are the roots of
/// `w^4 - w^2 (k_s/m_M + k_s/m_B + k_f/m_B + k_f/m_f) + k_s k_f (m_M + m_B + m_f) / (m_M m_B m_f)`.
/// Without the extra mode: the two-mass resonance `sqrt(k_s (m_M + m_T) / (m_M m_T))`.
#[test]
fn modes_match_the_three_mass_closed_form() {
    let cfg = axis_x();
    let path = cfg_path("axis_x.toml");
    let plain = Simulator::new(&cfg, SimulationConfig::ideal(), &path).unwrap();
    let w2 = plain.truth().resonance_rad_s() / (2.0 * std::f64::consts::PI);
    let m = plain.modes_hz();
    assert_eq!(m.len(), 1, "{m:?}");
    assert!((m[0] - w2).abs() < 1e-9 * w2, "{m:?} vs {w2}");

    let mode = ExtraMode {
        share: 0.15,
        frequency_hz: 300.0,
        damping_ratio: 0.03,
    };
    let sim = Simulator::new(&cfg, ideal_with(|s| s.extra_mode = Some(mode)), &path).unwrap();
    let p = sim.truth();
    let (mm, mf) = (p.m_motor, mode.share * p.m_table);
    let mb = p.m_table - mf;
    let kf = mf * (2.0 * std::f64::consts::PI * mode.frequency_hz).powi(2);
    let b = p.k_s / mm + p.k_s / mb + kf / mb + kf / mf;
    let c = p.k_s * kf * (mm + mb + mf) / (mm * mb * mf);
    let disc = (b * b - 4.0 * c).sqrt();
    let hz = |w2: f64| w2.sqrt() / (2.0 * std::f64::consts::PI);
    let expect = [hz((b - disc) / 2.0), hz((b + disc) / 2.0)];
    let m = sim.modes_hz();
    assert_eq!(m.len(), 2, "{m:?}");
    for (got, want) in m.iter().zip(expect) {
        // Eigenvalues of a well-conditioned 6x6: near machine precision.
        assert!((got - want).abs() < 1e-7 * want, "{m:?} vs {expect:?}");
    }
    // The fixture's mode lies above its clamped frequency (the table body
    // moves against it) and well above the two-mass resonance.
    assert!(m[1] > 300.0 && m[1] < 360.0, "{m:?}");
}

/// A stiff, well-damped fixture moves with the table: the axis is then the
/// two-mass one of the same total mass, i.e. the learning model, to within
/// `(f_loop / f_fixture)^2`-small terms. With the shipped 300 Hz fixture
/// it is not: the table reading differs by far more. So the extra mode is
/// what makes the difference, and the total mass is conserved.
#[test]
fn extra_mode_is_invisible_when_stiff_and_visible_at_300_hz() {
    let cfg = axis_x();
    let path = cfg_path("axis_x.toml");
    let ts = cfg.ts();
    let (r, u) = signals(3000, ts);
    let h = milc_model(&cfg.blocks().unwrap()).unwrap();
    let y_t_model = h.forced_response(&[&u, &r]).remove(1);
    let run = |mode: ExtraMode| {
        let sim = Simulator::new(&cfg, ideal_with(|s| s.extra_mode = Some(mode)), &path).unwrap();
        sim.run(&r, &u, None, 1, &mut |_| {}).unwrap().y_t
    };
    let stiff = run(ExtraMode {
        share: 0.15,
        frequency_hz: 20_000.0,
        damping_ratio: 0.7,
    });
    let soft = run(ExtraMode {
        share: 0.15,
        frequency_hz: 300.0,
        damping_ratio: 0.03,
    });
    // Table error against the model (the move itself is 2 mm; compare errors).
    let err = |y: &[f64]| -> Vec<f64> { y.iter().zip(&y_t_model).map(|(a, b)| a - b).collect() };
    let e_model: Vec<f64> = r.iter().zip(&y_t_model).map(|(a, b)| a - b).collect();
    let d_stiff = rms(&err(&stiff)) / rms(&e_model);
    let d_soft = rms(&err(&soft)) / rms(&e_model);
    // (300 Hz-ish content / 20 kHz)^2 ~ 2e-4 of the following error, and
    // the 40 Hz signal's (40/20000)^2 = 4e-6: 1e-3 leaves a margin.
    assert!(d_stiff < 1e-3, "stiff fixture: {d_stiff:e}");
    assert!(
        d_soft > 20.0 * d_stiff,
        "300 Hz fixture: {d_soft:e} vs {d_stiff:e}"
    );
}

/// A delay of `d` samples: the axis's response to a force excitation
/// starting at sample `k0` begins exactly `d` samples later, and until it
/// moves the loop's command is the excitation alone (nothing is fed back
/// before the axis moves).
#[test]
fn delay_shifts_the_first_response_by_whole_samples() {
    let cfg = axis_x();
    let path = cfg_path("axis_x.toml");
    let n = 400;
    let k0 = 50;
    let x: Vec<f64> = (0..n).map(|k| if k >= k0 { 0.1 } else { 0.0 }).collect();
    let zeros = vec![0.0; n];
    let first_move = |d: usize| {
        let sim = Simulator::new(&cfg, ideal_with(|s| s.delay_samples = d), &path).unwrap();
        let rec = sim.run(&zeros, &zeros, Some(&x), 1, &mut |_| {}).unwrap();
        let k = rec.y_m.iter().position(|v| *v != 0.0).unwrap();
        (k, rec)
    };
    let (k_0, _) = first_move(0);
    // ZOH: the force held over [k0, k0+1) moves y_m at k0 + 1.
    assert_eq!(k_0, k0 + 1);
    for d in [1usize, 3] {
        let (k_d, rec) = first_move(d);
        assert_eq!(k_d, k0 + 1 + d, "delay {d}");
        // Until the axis moves, the command is the excitation alone in both runs.
        assert_eq!(rec.tau[..k_d], x[..k_d]);
    }
}

/// The lead error grows by `growth_per_trial` each trial: trial 5 at 2 %
/// per trial plays 1.1 times trial 0's, and `simulate` takes the trial
/// index from `ff_NN.csv` (or `--trial`).
#[test]
fn lead_error_drifts_with_the_trial_index() {
    let cfg = axis_x();
    let path = cfg_path("axis_x.toml");
    let mut s = SimulationConfig::ideal();
    s.lead_error.amplitude = 1.5e-3;
    s.lead_error.slope = 2e-5;
    s.lead_error.growth_per_trial = 0.02;
    let sim = Simulator::new(&cfg, s, &path).unwrap();
    let y = 3.7;
    let d0 = sim.lead_error(y);
    let d5 = sim.clone().at_trial(5).lead_error(y);
    assert!(d0.abs() > 1e-4);
    assert!((d5 / d0 - 1.1).abs() < 1e-12, "{d5} / {d0}");

    // Through the CLI: ff_05.csv is trial 5, the same as --trial 5, not as --trial 0.
    let d = tempfile::tempdir().unwrap();
    let cfg_file = d.path().join("axis.toml");
    let text = std::fs::read_to_string(cfg_path("axis_x.toml")).unwrap()
        + "\n[simulation]\nideal = false\n[simulation.noise]\nmotor = 0.0\ntable = 0.0\n[simulation.lead_error]\ngrowth_per_trial = 0.05\n";
    std::fs::write(&cfg_file, text).unwrap();
    let ts = cfg.ts();
    let r_d = raised_cosine(800, 20.0);
    let ff = milc::io::Feedforward {
        ts,
        r_d: r_d.clone(),
        r: r_d,
        u: vec![0.0; 800],
    };
    std::fs::write(d.path().join("ff_05.csv"), ff.to_csv()).unwrap();
    std::fs::write(d.path().join("plain.csv"), ff.to_csv()).unwrap();
    let sim_cli = |ffn: &str, out: &str, extra: &[&str]| {
        milc_cmd()
            .current_dir(d.path())
            .args([
                "simulate",
                "--config",
                "axis.toml",
                "--ff",
                ffn,
                "--out",
                out,
                "--seed",
                "3",
            ])
            .args(extra)
            .assert()
            .success();
        milc::io::Trial::read(&d.path().join(out), Some(ts)).unwrap()
    };
    let by_name = sim_cli("ff_05.csv", "a.csv", &[]);
    let by_option = sim_cli("plain.csv", "b.csv", &["--trial", "5"]);
    let first = sim_cli("plain.csv", "c.csv", &["--trial", "0"]);
    assert_eq!(by_name.y_t, by_option.y_t);
    assert_ne!(by_name.y_t, first.y_t);
}

/// The shipped flexible axis parses, is the realistic axis plus the three
/// effects, and its fixture mode lies a few hundred Hz up.
#[test]
fn shipped_flexible_config() {
    let p = cfg_path("axis_x_flexible.toml");
    let cfg = milc::config::AxisConfig::load(&p).unwrap();
    let s = SimulationConfig::from_axis(&cfg, &p).unwrap();
    let pr = cfg_path("axis_x_realistic.toml");
    let real = milc::config::AxisConfig::load(&pr).unwrap();
    let base = SimulationConfig::from_axis(&real, &pr).unwrap();
    assert_eq!(
        (&cfg.plant, &cfg.controller),
        (&real.plant, &real.controller)
    );
    assert_eq!(s.delay_samples, 1);
    assert!(s.lead_error.growth_per_trial > 0.0);
    let mode = s.extra_mode.expect("an extra mode");
    assert_eq!(
        SimulationConfig {
            delay_samples: 0,
            extra_mode: None,
            lead_error: base.lead_error,
            ..s.clone()
        },
        base
    );
    let sim = Simulator::new(&cfg, s, &p).unwrap();
    let m = sim.modes_hz();
    assert!(mode.share >= 0.1 && mode.share <= 0.2);
    assert!(m[1] > 200.0 && m[1] < 500.0, "{m:?}");
}
