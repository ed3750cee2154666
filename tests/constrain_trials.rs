//! `on_limit = "constrain"` over simulated trials (issue 24's must-shows):
//! a limit 30 % below the unconstrained update's predicted peak, learned
//! for 10 trials on the simulated axis (MILC, shipped weights, through
//! `milc learn`), each trial's realised signal within the limit but for
//! the model's own error of that trial (`|real - predicted|`: the
//! prediction is within the limit by construction, so any excess is the
//! model's). On the force command `max_tau_cmd` (also against `clip`'s
//! Euclidean projection) and on the drive limit `max_deflection_um`.

use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};
use milc::config::AxisConfig;
use milc::io::{Feedforward, Trial};
use milc::law::step::learn_step;
use milc::law::{LearningModel, Method, Solver, SolverKind};
use milc::limits::constrained;
use milc::lti::StateSpace;
use nalgebra::DMatrix;

use crate::common::*;
use crate::constrain::csc;
use crate::production::milc_ok;

/// The Euclidean projection of `delta` (stacked `[u; r]`) onto
/// `|tau0 + Ht Delta| <= lim`, by clarabel: what `clip` is (the nearest
/// feedforward in the signals' own units), for a limit clip cannot apply
/// itself.
fn euclidean_projection(delta: &[f64], ht: &DMatrix<f64>, tau0: &[f64], lim: f64) -> Vec<f64> {
    let nv = delta.len();
    let nr = ht.nrows();
    let mut a = DMatrix::zeros(2 * nr, nv);
    let mut b = vec![0.0; 2 * nr];
    for i in 0..nr {
        for j in 0..nv {
            a[(i, j)] = ht[(i, j)] / lim;
            a[(nr + i, j)] = -ht[(i, j)] / lim;
        }
        b[i] = 1.0 - tau0[i] / lim;
        b[nr + i] = 1.0 + tau0[i] / lim;
    }
    let p = csc(&DMatrix::identity(nv, nv), |i, j| i <= j);
    let q: Vec<f64> = delta.iter().map(|v| -v).collect();
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .build()
        .unwrap();
    let mut s = DefaultSolver::new(
        &p,
        &q,
        &csc(&a, |_, _| true),
        &b,
        &[NonnegativeConeT(2 * nr)],
        settings,
    )
    .unwrap();
    s.solve();
    assert!(
        matches!(s.solution.status, SolverStatus::Solved),
        "{:?}",
        s.solution.status
    );
    s.solution.x.clone()
}

/// The first trial on the simulated axis (init, simulate) and the
/// unconstrained update's `Delta = [du; dr]` on it (learn's coordinates).
struct First {
    dir: tempfile::TempDir,
    base: String,
    cfg: AxisConfig,
    n: usize,
    trial: Trial,
    local: Trial,
    model: LearningModel,
    du: Vec<f64>,
    dr: Vec<f64>,
}

fn first(n: usize) -> First {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let base = std::fs::read_to_string(root().join("configs/axis_x.toml")).unwrap();
    std::fs::write(d.join("plain.toml"), &base).unwrap();
    let cfg = axis_x();
    std::fs::write(d.join("ref.csv"), short_reference(&cfg, n).to_csv()).unwrap();
    let init = |c: &str| {
        milc_ok(
            d,
            &[
                "init",
                "--config",
                c,
                "--reference",
                "ref.csv",
                "--out",
                "run",
            ],
        )
    };
    init("plain.toml");
    milc_ok(
        d,
        &[
            "simulate",
            "-c",
            "plain.toml",
            "--ff",
            "run/ff_00.csv",
            "--out",
            "run/trial_00.csv",
        ],
    );
    let trial = Trial::read(&d.join("run/trial_00.csv"), Some(cfg.ts())).unwrap();
    let b = cfg.blocks().unwrap();
    let model = LearningModel::new(Method::Milc, &b, &cfg.learning).unwrap();
    let local = trial.clone().shifted(-trial.r_d[0]);
    let solver = Solver::new(SolverKind::Riccati, &model.h, &model.weights, n).unwrap();
    let step = learn_step(&model, SolverKind::Riccati, &solver, &local).unwrap();
    let du: Vec<f64> = step.ff.u.iter().zip(&local.u).map(|(a, b)| a - b).collect();
    let dr: Vec<f64> = step.ff.r.iter().zip(&local.r).map(|(a, b)| a - b).collect();
    First {
        dir,
        base,
        cfg,
        n,
        trial,
        local,
        model,
        du,
        dr,
    }
}

/// A limited signal: its measured value on a trial and the model's change
/// for an update `(du, dr)` (`z_{j+1} = z_j + H_z Delta`, learn's prediction).
struct Signal {
    measured: Box<dyn Fn(&Trial) -> Vec<f64>>,
    change: Box<dyn Fn(&[f64], &[f64]) -> Vec<f64>>,
}

impl Signal {
    fn predicted(&self, t: &Trial, du: &[f64], dr: &[f64]) -> Vec<f64> {
        let c = (self.change)(du, dr);
        (self.measured)(t)
            .iter()
            .zip(&c)
            .map(|(a, b)| a + b)
            .collect()
    }

    /// A signal of a state-space model of the update's channels.
    fn of(measured: impl Fn(&Trial) -> Vec<f64> + 'static, model: StateSpace, scale: f64) -> Self {
        Signal {
            measured: Box::new(measured),
            change: Box::new(move |du, dr| {
                let y = model.forced_response(&[du, dr]).remove(0);
                y.iter().map(|v| v * scale).collect()
            }),
        }
    }
}

/// Ten trials learned with `[limits] on_limit = "constrain"` and `key =
/// lim` on the simulated axis from `f`'s first trial: every written
/// feedforward's prediction within the limit, every realised trial within
/// it but for the model's error, the solve warm-started once a binding set
/// is recorded; `on_first` sees the first update's sidecar.
fn ten_trials(f: &First, key: &str, lim: f64, sig: &Signal, on_first: impl Fn(&serde_json::Value)) {
    let d = f.dir.path();
    let ts = f.cfg.ts();
    let text = format!(
        "{}\n[limits]\non_limit = \"constrain\"\n{key} = {lim}\n",
        f.base
    );
    std::fs::write(d.join("axis.toml"), &text).unwrap();
    // The run with the limit: its ff_00 is the same (init has no trial to limit).
    std::fs::remove_dir_all(d.join("run")).unwrap();
    milc_ok(
        d,
        &[
            "init",
            "--config",
            "axis.toml",
            "--reference",
            "ref.csv",
            "--out",
            "run",
        ],
    );
    std::fs::write(d.join("run/trial_00.csv"), f.trial.to_csv()).unwrap();
    let sidecar = |i: usize| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(d.join(format!("run/ff_{i:02}.json"))).unwrap())
            .unwrap()
    };
    let mut prev_pred: Option<Vec<f64>> = None;
    for j in 0..=10 {
        let tr = format!("run/trial_{j:02}.csv");
        if j > 0 {
            let ff = format!("run/ff_{j:02}.csv");
            milc_ok(
                d,
                &["simulate", "-c", "axis.toml", "--ff", &ff, "--out", &tr],
            );
            let real = (sig.measured)(&Trial::read(&d.join(&tr), Some(ts)).unwrap());
            let pred = prev_pred.take().unwrap();
            let model_err = real
                .iter()
                .zip(&pred)
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            let excess = max_abs(&real) - lim;
            eprintln!(
                "trial {j}: max {key} {:.4} (limit {lim:.4}), model error {model_err:.4}",
                max_abs(&real)
            );
            assert!(
                excess <= model_err,
                "trial {j}: {key} exceeds the limit by {excess} > the model's error {model_err}"
            );
        }
        if j == 10 {
            break;
        }
        milc_ok(d, &["learn", &tr, "--config", "axis.toml"]);
        // From the second learn on, the solve starts from the played
        // feedforward's sidecar when that recorded a binding set.
        if j >= 1 {
            let (before, now) = (sidecar(j), sidecar(j + 1));
            let (b, c) = (
                &before["limits"]["constrained"],
                &now["limits"]["constrained"],
            );
            let bound = b["limits"].as_array().is_some_and(|l| {
                l.iter()
                    .any(|x| x["windows"].as_array().is_some_and(|w| !w.is_empty()))
            });
            eprintln!(
                "learn {j}: {} {} rounds {} CG, warm_started {}",
                c["method"], c["iterations"], c["cg_steps"], c["warm_started"]
            );
            if bound && c["unconstrained_feasible"] == false {
                assert_eq!(c["warm_started"], true, "learn {j}: {c}");
            }
        }
        let t = Trial::read(&d.join(&tr), Some(ts)).unwrap();
        let ff = Feedforward::read(&d.join(format!("run/ff_{:02}.csv", j + 1)), Some(ts)).unwrap();
        let du: Vec<f64> = ff.u.iter().zip(&t.u).map(|(a, b)| a - b).collect();
        let dr: Vec<f64> = ff.r.iter().zip(&t.r).map(|(a, b)| a - b).collect();
        let pred = sig.predicted(&t, &du, &dr);
        assert!(
            max_abs(&pred) <= lim * (1.0 + 1e-8),
            "trial {j}: the written feedforward's predicted {key} {} exceeds {lim}",
            max_abs(&pred)
        );
        if j == 0 {
            let c = &sidecar(1)["limits"]["constrained"];
            assert_eq!(c["unconstrained_feasible"], false);
            eprintln!("kkt {}", c["kkt"]);
            for key in ["stationarity", "primal_feasibility", "complementarity"] {
                let v = c["kkt"][key].as_f64().unwrap();
                assert!(v < 1e-8, "{key} = {v}");
            }
            let w = &c["limits"][0]["windows"];
            assert!(
                w.as_array().is_some_and(|w| !w.is_empty()),
                "the limit binds somewhere: {c}"
            );
            on_first(&sidecar(1));
        }
        prev_pred = Some(pred);
    }
}

/// `max_tau_cmd` 30 % below the unconstrained update's peak force
/// command: the constrained update predicts a lower RMS e_z than the
/// Euclidean projection onto the same limit (`clip`'s metric: eq. 5 is
/// minimised over the feasible set, the projection only lands in it), and
/// the limit holds over 10 simulated trials (module doc).
#[test]
fn tau_limit_beats_projection_and_holds_over_ten_trials() {
    let f = first(600);
    let n = f.n;
    let b = f.cfg.blocks().unwrap();
    let tm = constrained::tau_model(Method::Milc, &b).unwrap();
    let sig = Signal::of(|t: &Trial| t.tau.clone().unwrap(), tm.clone(), 1.0);
    let tau0 = f.trial.tau.clone().unwrap();
    let lim = 0.7 * max_abs(&sig.predicted(&f.trial, &f.du, &f.dr));
    // Clip's answer: the Euclidean projection of the unconstrained step.
    let delta: Vec<f64> = f.du.iter().chain(&f.dr).copied().collect();
    let proj = euclidean_projection(&delta, &tm.lifted(n), &tau0, lim);
    let hz = f.model.h.lifted(n);
    let y = &hz * nalgebra::DVector::from_column_slice(&proj);
    let ez: Vec<f64> = (0..n).map(|k| f.local.e_z()[k] - y[n + k]).collect();
    let clip_ez = rms(&ez) * 1e3;
    ten_trials(&f, "max_tau_cmd", lim, &sig, |side| {
        let ez = side["predicted"]["rms_e_z_um"].as_f64().unwrap();
        eprintln!(
            "predicted RMS e_z: constrain {ez:.4} um, Euclidean projection (clip) {clip_ez:.4} um"
        );
        assert!(
            ez < clip_ez,
            "constrain {ez} um is not below the projection's {clip_ez} um"
        );
    });
}

/// A drive limit: `max_deflection_um` (`y_m - y_t`, the screw's load) 30 %
/// below the unconstrained update's predicted peak, realised from the
/// simulated trials' recorded `y_m`, `y_t` (module doc).
#[test]
fn deflection_limit_holds_over_ten_trials() {
    let f = first(600);
    let b = f.cfg.blocks().unwrap();
    let h = milc::law::model::milc_model(&b).unwrap();
    // Delta(y_m - y_t) = Delta(y_m - r) + Delta r - Delta y_t, in um.
    let defl = StateSpace::new(
        h.a.clone(),
        h.b.clone(),
        DMatrix::from_fn(1, h.a.nrows(), |_, j| h.c[(0, j)] - h.c[(1, j)]),
        DMatrix::from_row_slice(
            1,
            2,
            &[h.d[(0, 0)] - h.d[(1, 0)], h.d[(0, 1)] - h.d[(1, 1)] + 1.0],
        ),
        h.ts,
    )
    .unwrap();
    let sig = Signal::of(
        |t: &Trial| {
            t.y_m
                .iter()
                .zip(&t.y_t)
                .map(|(a, b)| (a - b) * 1e3)
                .collect()
        },
        defl,
        1e3,
    );
    let lim = 0.7 * max_abs(&sig.predicted(&f.trial, &f.du, &f.dr));
    ten_trials(&f, "max_deflection_um", lim, &sig, |_| {});
}
