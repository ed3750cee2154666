//! Issue 25: feedforward parameters in a basis of the reference
//! (`milc::law::basis`): the learned physics against the simulated plant's
//! truth, the parameters carried to other references, the controller
//! export's round trip, and the command line (`learn`, `init --params`,
//! `export params`).

use milc::config::AxisConfig;
use milc::io::{Feedforward, Trial};
use milc::law::basis::{self, Basis, BasisSection, Channel, Function, Parameter};
use milc::law::{LearningModel, Method, Solver, SolverKind};
use milc::sim::{SimulationConfig, Simulator};
use milc::trajectory::SCurveOptions;
use std::path::Path;

use super::common::{milc_cmd, rms, root};

/// A simulated axis with its learning model and basis.
pub(super) struct Axis {
    pub(super) cfg: AxisConfig,
    pub(super) sim: Simulator,
    pub(super) model: LearningModel,
    pub(super) basis: Basis,
}

fn section() -> BasisSection {
    use Function::*;
    BasisSection {
        u: vec![V, Visc, A, J, S, SignV, LeadSin, LeadCos],
        r: vec![V, A, J, SignV, Pos, LeadSin, LeadCos],
        sign_scale_mm_s: None,
        residual: false,
        // The simulated axes' lead error repeats every 10 mm (`[simulation.lead_error] period`).
        lead_period_mm: Some(10.0),
    }
}

pub(super) fn axis(file: &str) -> Axis {
    axis_with(file, &section())
}

fn axis_with(file: &str, section: &BasisSection) -> Axis {
    let path = root().join("configs").join(file);
    let cfg = AxisConfig::load(&path).unwrap();
    let sim = Simulator::new(
        &cfg,
        SimulationConfig::from_axis(&cfg, &path).unwrap(),
        &path,
    )
    .unwrap();
    let (blocks, model) = cfg.learning_model(&path, Method::Milc).unwrap();
    let basis = Basis::new(section, Method::Milc, &blocks.cv, cfg.ts(), 0, &path).unwrap();
    Axis {
        cfg,
        sim,
        model,
        basis,
    }
}

/// Play `ff` on the simulated axis: the recorded trial.
pub(super) fn play(a: &Axis, ff: &Feedforward, seed: u64) -> Trial {
    let rec = a.sim.run(&ff.r, &ff.u, None, seed, &mut |_| {}).unwrap();
    Trial {
        ts: ff.ts,
        r_d: ff.r_d.clone(),
        r: ff.r.clone(),
        u: ff.u.clone(),
        y_m: rec.y_m,
        y_t: rec.y_t,
        u_c: Some(rec.u_c),
        tau: Some(rec.tau),
    }
}

/// `trials` parameter updates from no feedforward on `r_d` (at rest at 0):
/// the last update's feedforward, the last trial played and its report.
fn learn_ff(
    a: &Axis,
    r_d: &[f64],
    trials: u32,
    seed: u64,
) -> (Feedforward, Trial, basis::BasisReport) {
    let ff = Feedforward {
        ts: a.cfg.ts(),
        r_d: r_d.to_vec(),
        r: r_d.to_vec(),
        u: vec![0.0; r_d.len()],
    };
    learn_from(a, ff, 0..trials, seed)
}

/// Parameter updates from `ff`, trials `js` (their noise seeds).
fn learn_from(
    a: &Axis,
    mut ff: Feedforward,
    js: std::ops::Range<u32>,
    seed: u64,
) -> (Feedforward, Trial, basis::BasisReport) {
    let solver = Solver::new(
        SolverKind::Riccati,
        &a.model.h,
        &a.model.weights,
        ff.r_d.len(),
    )
    .unwrap();
    let mut out: Option<(Trial, basis::BasisReport)> = None;
    for j in js {
        let t = play(a, &ff, milc::sim::trial_seed(seed, Some(j)));
        // The previous trial of the same reference, for the adaptive gain.
        let prev = out.as_ref().map(|(t, _)| t.clone());
        let (step, rep) = basis::learn_step(
            &a.basis,
            &a.model,
            SolverKind::Riccati,
            &solver,
            &t,
            0.0,
            None,
            prev.as_ref(),
        )
        .unwrap();
        ff = step.ff;
        out = Some((t, rep));
    }
    let (t, rep) = out.unwrap();
    (ff, t, rep)
}

/// [`learn_ff`]'s parameter values, last trial and report.
pub(super) fn learn(
    a: &Axis,
    r_d: &[f64],
    trials: u32,
    seed: u64,
) -> (Vec<f64>, Trial, basis::BasisReport) {
    let (_, t, rep) = learn_ff(a, r_d, trials, seed);
    let theta = rep.theta.iter().map(|p| p.value).collect();
    (theta, t, rep)
}

/// The simulated plant's truth in cmd units: `m_M + m_T` and `m_T / k_s`.
fn truth(a: &Axis) -> (f64, f64) {
    let t = *a.sim.truth();
    (t.m_motor + t.m_table, t.m_table / t.k_s)
}

fn value(rep: &basis::BasisReport, ch: Channel, f: Function) -> f64 {
    rep.theta
        .iter()
        .find(|p| p.channel == ch && p.name == f)
        .unwrap()
        .value
}

/// Must-show 1. Four trials from no feedforward on the README's reference,
/// ten noise seeds, on the shipped axis and on the realistic one (the same
/// machine written out, with limits): the learned `u.a` within 1 % of the
/// true `m_M + m_T` and `r.a` within 5 % of the true `m_T / k_s` (the
/// issue's tolerances; the true axis is the nominal one times the
/// simulator's mismatch, 1.2 % lighter and 9 % less deflected than the
/// model, so the model's own values would fail both). The update's regressors come
/// from the model, so its noise is variance only; the physical check's
/// come from the encoders, and there plain LS is biased (attenuated by the
/// differentiated encoder noise) where the IV is not: its deflection error,
/// averaged over the seeds, must be below LS's.
#[test]
fn learned_mass_and_deflection_match_the_plant_over_ten_seeds() {
    for file in ["axis_x.toml", "axis_x_realistic.toml"] {
        let a = axis(file);
        let (m, d) = truth(&a);
        let r_d = SCurveOptions::default().sample(a.cfg.ts()).unwrap();
        let (mut iv_err, mut ls_err) = (0.0, 0.0);
        println!("{file}: true m_M + m_T = {m:.6e} cmd s^2/mm, m_T/k_s = {d:.6e} s^2");
        for seed in 1..=10u64 {
            let (_, _, rep) = learn(&a, &r_d, 4, seed);
            let em = value(&rep, Channel::U, Function::A) / m - 1.0;
            let ed = value(&rep, Channel::R, Function::A) / d - 1.0;
            let ph = rep.physical.as_ref().unwrap();
            let defl = ph.data.iter().find(|e| e.unit == "s^2").unwrap();
            let mass = ph.data.iter().find(|e| e.unit != "s^2").unwrap();
            let (di, dl) = (defl.instrumental / d - 1.0, defl.least_squares / d - 1.0);
            let (mi, ml) = (mass.instrumental / m - 1.0, mass.least_squares / m - 1.0);
            println!(
                "  seed {seed:2}: learned mass {:+.3} %, deflection {:+.3} % | from the trial: deflection IV {:+.3} % LS {:+.3} %, mass IV {:+.3} % LS {:+.3} %",
                100.0 * em, 100.0 * ed, 100.0 * di, 100.0 * dl, 100.0 * mi, 100.0 * ml
            );
            assert!(
                em.abs() <= 0.01,
                "{file} seed {seed}: learned mass off by {:.3} %",
                100.0 * em
            );
            assert!(
                ed.abs() <= 0.05,
                "{file} seed {seed}: learned deflection off by {:.3} %",
                100.0 * ed
            );
            assert!(
                di.abs() <= 0.05 && mi.abs() <= 0.01,
                "{file} seed {seed}: IV {di} {mi}"
            );
            iv_err += di.abs();
            ls_err += dl.abs();
        }
        println!(
            "  mean |error| of the deflection from the trial: IV {:.3} %, plain LS {:.3} %",
            10.0 * iv_err,
            10.0 * ls_err
        );
        assert!(iv_err < ls_err, "{file}: IV {iv_err} not below LS {ls_err}");
        // With the table's friction and the lead error in the regression
        // (they were missing: -1.2 % before) the IV has no bias left above
        // its noise: 0.5 % is the mean |error| the seeds' spread allows.
        assert!(
            iv_err / 10.0 <= 0.005,
            "{file}: IV deflection off by {:.3} % on average",
            10.0 * iv_err
        );
    }
}

/// The sidecar's excitation report (`basis.excitation`): on the README's
/// reference (one cruise speed) the weakest combination is the split of the
/// deflection between `r.v` and `r.sign_v` (they trade: opposite signs), the
/// estimation limit of `tests/basis_transfer.rs`. Independent of the report's
/// own arithmetic: the whitened, unit-diagonal Gram matrix has trace
/// `n_theta`, so its eigenvalues average 1 and the smallest singular value
/// is at most 1; and a second, slow move (30 mm/s) appended to the same
/// reference separates `v` from `sign(v)` over a whole cruise, so the
/// smallest singular value must rise (measured 0.185 -> 0.268; 1.2x leaves
/// room for another basis order of the same physics).
#[test]
fn the_sidecar_names_the_combination_one_cruise_speed_does_not_excite() {
    let a = axis("axis_x.toml");
    let ts = a.cfg.ts();
    let readme = SCurveOptions::default().sample(ts).unwrap();
    let slow = SCurveOptions {
        steps: 1,
        v_max: 30.0,
        ..Default::default()
    }
    .sample(ts)
    .unwrap();
    let two: Vec<f64> = readme.iter().chain(&slow).copied().collect();
    let excitation = |r: &[f64]| {
        let z = vec![0.0; r.len()];
        basis::update(&a.basis, &a.model, r, 0.0, &[&z, r], &[&z, &z])
            .unwrap()
            .excitation
    };
    let one = excitation(&readme);
    let w = &one.weakest[0];
    println!(
        "README's reference: condition {:.2}, weakest {:?}",
        one.condition, w
    );
    assert_eq!(one.weakest.len(), 2);
    assert!((w.singular_value - one.smallest_singular_value).abs() <= 1e-15);
    assert!(one.smallest_singular_value > 0.0 && one.smallest_singular_value <= 1.0);
    let c = |n: &str| {
        w.components
            .iter()
            .find(|(m, _)| m == n)
            .map_or(0.0, |x| x.1)
    };
    assert!(
        c("r.v").abs() >= 0.4 && c("r.sign_v").abs() >= 0.4 && c("r.v") * c("r.sign_v") < 0.0,
        "{w:?}"
    );
    let both = excitation(&two);
    println!(
        "with a slow move: condition {:.2}, weakest {:?}",
        both.condition, both.weakest[0]
    );
    assert!(
        both.smallest_singular_value >= 1.2 * one.smallest_singular_value,
        "{} vs {}",
        both.smallest_singular_value,
        one.smallest_singular_value
    );
}

/// The discrete scheme: central differences are exact on a polynomial of
/// the derivative's order + 1 (here a quartic: `s` is exact, the others to
/// rounding), and a force column through `C_v` (the blocks' own, an
/// independent implementation) gives back the force at the hold's midpoint.
#[test]
fn derivatives_are_exact_on_polynomials_and_force_columns_invert_the_pi() {
    let ts = 2.5e-4;
    let n = 200;
    let t: Vec<f64> = (0..n).map(|k| k as f64 * ts).collect();
    // Order o is exact on t^(o+1) (the error terms are h^2 x^(o+2) / c):
    // d^o/dt^o t^(o+1) = (o+1)! t.
    for o in 1..=4usize {
        let x: Vec<f64> = t.iter().map(|t| t.powi(o as i32 + 1)).collect();
        let fact: f64 = (1..=o + 1).map(|i| i as f64).product();
        let d = basis::derivative(&x, o, ts);
        for k in 2..n - 2 {
            let want = fact * t[k];
            // Rounding: each value carries ~(o + 2) eps |x| (k Ts and its
            // power rounded), the difference's weights sum to <= 16, over Ts^o.
            let tol = 1e-12 * want.abs()
                + 16.0 * (o as f64 + 2.0) * f64::EPSILON * x[k + 2].abs() / ts.powi(o as i32);
            assert!(
                (d[k] - want).abs() <= tol,
                "order {o} at {k}: {} vs {want}",
                d[k]
            );
        }
    }
    let a = axis("axis_x.toml");
    let blocks = a.cfg.blocks().unwrap();
    let r_d = SCurveOptions::default().sample(a.cfg.ts()).unwrap();
    let cols = a.basis.columns(&r_d, 0.0);
    let i = cols
        .params
        .iter()
        .position(|p| *p == (Channel::U, Function::A))
        .unwrap();
    let f = blocks.cv.forced_response(&[&cols.cols[i][0]]).remove(0);
    let acc = basis::derivative(&r_d, 2, a.cfg.ts());
    let peak = acc.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for k in 0..r_d.len() - 1 {
        let mid = 0.5 * (acc[k] + acc[k + 1]);
        assert!(
            (f[k] - mid).abs() <= 1e-9 * peak,
            "sample {k}: {} vs {mid}",
            f[k]
        );
    }
}

fn sample_params() -> Vec<Parameter> {
    let a = axis("axis_x.toml");
    let theta = [
        1.0003, 4.1e-4, 2.4712e-4, -2.3e-8, 5.8e-10, 4.1e-2, -1.5e-7, 2e-9, 1.1e-5, 6.43e-6,
        -8.0e-10, 8.9e-4, 2e-5, -1.5e-3, 1e-5,
    ];
    a.basis.named(&theta)
}

/// Must-show 3. Each family's file, read back and turned back through the
/// inverse of its formula, gives the learned parameters to 1e-9; the
/// values follow the documented formulas (SINUMERIK's inertia recomputed
/// here: `u.a K_t l / 2 pi`); every parameter is mapped or listed as not.
#[test]
fn export_round_trips_through_each_controller_formula() {
    use milc::controllers::{import, rows, text, Family, Units};
    let params = sample_params();
    let units = Units {
        amps_per_cmd: 2.5,
        nm_per_cmd: Some(0.62),
        lead_mm: Some(16.0),
    };
    for family in [
        Family::Generic,
        Family::Kollmorgen,
        Family::Linuxcnc,
        Family::Sinumerik,
    ] {
        let ex = rows(&params, family, &units).unwrap();
        let file = text(&ex);
        let back = import(&file, family, &units).unwrap();
        assert_eq!(back.len(), ex.rows.len(), "{family:?}:\n{file}");
        assert_eq!(
            ex.rows.len() + ex.not_mapped.len(),
            params.len(),
            "{family:?}"
        );
        assert!(back.len() >= if family == Family::Generic { 15 } else { 2 });
        for (ch, f, v) in back {
            let p = params
                .iter()
                .find(|p| p.channel == ch && p.name == f)
                .unwrap();
            assert!(
                (v - p.value).abs() <= 1e-9 * p.value.abs(),
                "{family:?} {f:?}: {v} vs {}",
                p.value
            );
        }
    }
    let sin = rows(&params, Family::Sinumerik, &units).unwrap();
    let j = sin
        .rows
        .iter()
        .find(|r| r.name.ends_with("AX_INERTIA"))
        .unwrap();
    let want = 2.4712e-4 * 0.62 * 16.0 / (2.0 * std::f64::consts::PI);
    assert!((j.value - want).abs() <= 1e-12 * want);
    let akd = rows(&params, Family::Kollmorgen, &units).unwrap();
    let acc = akd.rows.iter().find(|r| r.name == "IL.KACCFF").unwrap();
    assert!((acc.value - 2.4712e-4 * 2.5).abs() <= 1e-15);
    assert!(rows(&params, Family::Sinumerik, &Units::default()).is_err());
}

/// The command line end to end: `learn` with `[learning.basis]` writes
/// `theta` in the sidecar; `init --params` starts a run on another
/// reference from it (its config from the run folder) whose first trial,
/// with no learning, is within 1.5x the learned run's; `export params`
/// prints the family's lines; bad input is exit 2 naming the cause.
#[test]
fn learn_init_params_and_export_params_on_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut text = std::fs::read_to_string(root().join("configs/axis_x.toml")).unwrap();
    text += "\n[learning.basis]\nu = [\"v\", \"visc\", \"a\", \"j\", \"s\", \"sign_v\"]\nr = [\"v\", \"a\", \"j\", \"sign_v\", \"pos\", \"lead_sin\", \"lead_cos\"]\nlead_period_mm = 10.0\n";
    std::fs::write(d.join("ax.toml"), &text).unwrap();
    let run = |args: &[&str]| milc_cmd().current_dir(d).args(args).assert();
    run(&["trajectory", "--config", "ax.toml", "--out", "ref.csv"]).code(0);
    run(&[
        "trajectory",
        "--config",
        "ax.toml",
        "--step-mm",
        "5",
        "--steps",
        "2",
        "--v-max",
        "150",
        "--a-max",
        "8000",
        "--jerk",
        "8e5",
        "--out",
        "ref2.csv",
    ])
    .code(0);
    run(&[
        "init",
        "--config",
        "ax.toml",
        "--reference",
        "ref.csv",
        "--out",
        "run",
    ])
    .code(0);
    for j in ["00", "01", "02"] {
        run(&[
            "simulate",
            "--ff",
            &format!("run/ff_{j}.csv"),
            "--out",
            &format!("run/trial_{j}.csv"),
        ])
        .code(0);
        if j != "02" {
            run(&["learn", &format!("run/trial_{j}.csv")]).code(0);
        }
    }
    let side: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("run/ff_02.json")).unwrap()).unwrap();
    let theta = side["basis"]["theta"].as_array().unwrap();
    assert_eq!(theta.len(), 13);
    assert!(
        side["basis"].get("limited").is_none(),
        "no limit binds here"
    );
    assert_eq!(theta[2]["unit"], "cmd s^2/mm");
    let weakest = side["basis"]["excitation"]["weakest"].as_array().unwrap();
    assert_eq!(weakest.len(), 2, "{weakest:?}");
    run(&[
        "init",
        "--reference",
        "ref2.csv",
        "--params",
        "run/ff_02.json",
        "--out",
        "run2",
    ])
    .code(0);
    run(&[
        "simulate",
        "--ff",
        "run2/ff_00.csv",
        "--out",
        "run2/trial_00.csv",
    ])
    .code(0);
    // 150 mm/s is within 1.5x the trained 100 mm/s: no warning; the
    // trained speeds are in the sidecar and carried to init's.
    let init_side: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("run2/ff_00.json")).unwrap()).unwrap();
    assert!(
        init_side["basis"].get("warnings").is_none(),
        "{}",
        init_side["basis"]
    );
    assert_eq!(init_side["basis"]["trained"], side["basis"]["trained"]);
    let lo = side["basis"]["trained"]["move_speeds_mm_s"][0]
        .as_f64()
        .unwrap();
    assert!((lo - 100.0).abs() <= 1e-6, "{lo}");
    // 300 mm/s is not: a warning on stderr and in the sidecar, and still exit 0.
    run(&[
        "trajectory",
        "--config",
        "ax.toml",
        "--step-mm",
        "30",
        "--steps",
        "1",
        "--v-max",
        "300",
        "--out",
        "ref3.csv",
    ])
    .code(0);
    let out = run(&[
        "init",
        "--reference",
        "ref3.csv",
        "--params",
        "run/ff_02.json",
        "--out",
        "run4",
    ])
    .code(0);
    let said = String::from_utf8_lossy(&out.get_output().stderr).into_owned();
    assert!(
        said.contains("warning") && said.contains("300.0000 mm/s"),
        "{said}"
    );
    let w: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("run4/ff_00.json")).unwrap()).unwrap();
    assert_eq!(
        w["basis"]["warnings"].as_array().map(|a| a.len()),
        Some(1),
        "{}",
        w["basis"]
    );
    let ts = 1.0 / 4000.0;
    let e_new = rms(&Trial::read(&d.join("run2/trial_00.csv"), Some(ts))
        .unwrap()
        .e_z());
    let e_old = rms(&Trial::read(&d.join("run/trial_02.csv"), Some(ts))
        .unwrap()
        .e_z());
    assert!(e_new <= 1.5 * e_old, "{e_new} vs {e_old}");
    let out = run(&["export", "params", "run/ff_02.json", "--to", "linuxcnc"]).code(0);
    let s = String::from_utf8_lossy(&out.get_output().stdout).into_owned();
    assert!(
        s.contains("setp pid.v.FF1 ") && s.contains("not mapped"),
        "{s}"
    );
    // Bad input: no parameters in the sidecar; a force in the r channel.
    let e = run(&["export", "params", "run/ff_00.json", "--to", "generic"]).code(2);
    assert!(String::from_utf8_lossy(&e.get_output().stderr).contains("run/ff_00.json"));
    std::fs::write(
        d.join("bad.toml"),
        text.replace("r = [\"v\", \"a\",", "r = [\"visc\","),
    )
    .unwrap();
    let e = run(&[
        "init",
        "--config",
        "bad.toml",
        "--reference",
        "ref.csv",
        "--out",
        "run3",
    ])
    .code(2);
    let err = String::from_utf8_lossy(&e.get_output().stderr).into_owned();
    assert!(err.contains("learning.basis.r"), "{err}");
    assert!(!d.join("run3").exists());
    let _ = Path::new("");
}

/// The same axis with no encoder quantisation and no measurement noise
/// (mismatch, friction and lead error kept): the error left is what
/// repeats, all of it learnable.
fn make_quiet(a: &mut Axis, file: &str) {
    let path = root().join("configs").join(file);
    let mut simc = SimulationConfig::from_axis(&a.cfg, &path).unwrap();
    simc.encoder.motor = 0.0;
    simc.encoder.table = 0.0;
    simc.noise.motor = 0.0;
    simc.noise.table = 0.0;
    a.sim = Simulator::new(&a.cfg, simc, &path).unwrap();
}

/// Issue 25 item "basis plus residual": the basis learns first (4
/// trials), then `residual = true` adds the time-domain update on top for 4
/// more; against 8 trials of the basis alone on the same noise. On the axis
/// without encoder noise or quantisation the error left is repeating and
/// the residual must take 10 % or more of it off. With them, at the paper's
/// full step the residual also learns the noise (a time-domain update's
/// floor, the plain MILC's), which is only printed; with the production
/// law's adaptive gain (`averaging_trials = 20`, `tune`'s), which the
/// residual's step now goes through, it must not make e_z worse than the
/// basis alone beyond 5 % (the RMS of one trial varies by ~2 % between noise
/// seeds; it was +19 % at full step) and still lower the quiet axis's. And the split the sidecar reports adds up to the
/// written feedforward: `ff - (f_0 + Psi theta)` (theta as reported, its
/// columns rebuilt here) is the residual, whose RMS is the reported one, and
/// `Psi theta`'s RMS is the reported basis part. Both to 1e-9 relative:
/// the same sums in another order, rounding only.
#[test]
fn residual_on_top_of_the_basis_lowers_the_error_and_the_split_adds_up() {
    let mut sec = section();
    sec.residual = true;
    let r_d = SCurveOptions::default()
        .sample(axis("axis_x.toml").cfg.ts())
        .unwrap();
    let mut last = None;
    for (quiet, adaptive) in [(false, true), (true, true), (false, false), (true, false)] {
        let mut plain = axis("axis_x.toml");
        let mut with = axis_with("axis_x.toml", &sec);
        if quiet {
            make_quiet(&mut plain, "axis_x.toml");
            make_quiet(&mut with, "axis_x.toml");
        }
        if adaptive {
            with.model.law.adaptive = true;
            with.model.law.min_gain = 1.0 / 20.0;
        }
        let (ff4, _, _) = learn_ff(&plain, &r_d, 4, 7);
        let (ff_b, _, _) = learn_from(&plain, ff4.clone(), 4..8, 7);
        let (ff_r, _, rep) = learn_from(&with, ff4, 4..8, 7);
        let e_b = rms(&play(&plain, &ff_b, 99).e_z());
        let e_r = rms(&play(&with, &ff_r, 99).e_z());
        println!(
            "quiet {quiet}, adaptive gain {adaptive}: RMS e_z after 8 trials: basis alone {:.4} um, the last 4 with the residual {:.4} um",
            e_b * 1e3,
            e_r * 1e3
        );
        if adaptive && !quiet {
            assert!(
                e_r <= 1.05 * e_b,
                "the residual learned the noise: {e_r} vs {e_b}"
            );
        }
        if quiet {
            assert!(
                e_r < 0.9 * e_b,
                "the residual did not lower e_z: {e_r} vs {e_b}"
            );
        }
        last = Some((with, ff_r, rep));
    }
    let (with, ff_r, rep) = last.unwrap();
    let theta: Vec<f64> = rep.theta.iter().map(|p| p.value).collect();
    let part = with.basis.feedforward(&r_d, 0.0, &theta);
    let du: Vec<f64> = ff_r.u.iter().zip(&part.u).map(|(a, b)| a - b).collect();
    let dr: Vec<f64> = ff_r.r.iter().zip(&part.r).map(|(a, b)| a - b).collect();
    let pr: Vec<f64> = part.r.iter().zip(&r_d).map(|(a, b)| a - b).collect();
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1e-12);
    let res_u = rep.rms_residual_u_mm_s.unwrap();
    let res_r = rep.rms_residual_r_um.unwrap();
    assert!(
        res_u > 0.0 && res_r > 0.0,
        "no residual part: {res_u} {res_r}"
    );
    assert!(close(rms(&du), res_u), "{} vs {res_u}", rms(&du));
    assert!(
        close(rms(&dr) * 1e3, res_r),
        "{} vs {res_r}",
        rms(&dr) * 1e3
    );
    assert!(
        close(rms(&part.u), rep.rms_basis_u_mm_s),
        "{} vs {}",
        rms(&part.u),
        rep.rms_basis_u_mm_s
    );
    let br = rep.rms_basis_r_um.unwrap();
    assert!(close(rms(&pr) * 1e3, br), "{} vs {br}", rms(&pr) * 1e3);
}

/// Issue 25 item: with `on_limit = "clip"` the written feedforward is not
/// `f_0 + Psi theta`, and the sidecar says so (`basis.limited`, with how far
/// and where); without a binding limit it says nothing. The limit, 90 mm/s
/// on `u`, is below what the learned velocity feedforward needs on the
/// README's 100 mm/s reference (`u.v` ~ 1), so it binds for sure.
#[test]
fn a_clipped_basis_feedforward_is_flagged_in_the_sidecar() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut text = std::fs::read_to_string(root().join("configs/axis_x.toml")).unwrap();
    text += "\n[learning.basis]\nu = [\"v\", \"visc\", \"a\", \"j\", \"s\", \"sign_v\"]\nr = [\"v\", \"a\"]\n";
    let clipped = text.clone() + "\n[limits]\nmax_u_mm_s = 90.0\non_limit = \"clip\"\n";
    for (name, cfg, flagged) in [("free", &text, false), ("clip", &clipped, true)] {
        std::fs::write(d.join(format!("{name}.toml")), cfg).unwrap();
        let run = |args: &[&str]| milc_cmd().current_dir(d).args(args).assert();
        let reference = format!("{name}_ref.csv");
        run(&[
            "trajectory",
            "--config",
            &format!("{name}.toml"),
            "--out",
            &reference,
        ])
        .code(0);
        run(&[
            "init",
            "--config",
            &format!("{name}.toml"),
            "--reference",
            &reference,
            "--out",
            name,
        ])
        .code(0);
        run(&[
            "simulate",
            "--ff",
            &format!("{name}/ff_00.csv"),
            "--out",
            &format!("{name}/trial_00.csv"),
        ])
        .code(0);
        let out = run(&["learn", &format!("{name}/trial_00.csv")]).code(0);
        let side: serde_json::Value =
            serde_json::from_slice(&std::fs::read(d.join(format!("{name}/ff_01.json"))).unwrap())
                .unwrap();
        let lim = &side["basis"]["limited"];
        assert_eq!(!lim.is_null(), flagged, "{name}: {lim}");
        if flagged {
            let ff = Feedforward::read(&d.join("clip/ff_01.csv"), Some(1.0 / 4000.0)).unwrap();
            let top = ff.u.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(top <= 90.0 + 1e-9, "clip did not hold: {top}");
            assert!(lim["samples_changed"].as_u64().unwrap() > 0, "{lim}");
            // The written u is at most 90 where the update asked for more than that.
            assert!(lim["max_change_u_mm_s"].as_f64().unwrap() > 0.0, "{lim}");
            let said = String::from_utf8_lossy(&out.get_output().stdout).into_owned()
                + &String::from_utf8_lossy(&out.get_output().stderr);
            assert!(said.contains("not f_0 + Psi theta"), "{said}");
        }
    }
}
