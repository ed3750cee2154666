//! `on_limit = "constrain"` with TIGHT limits, against the dense QP
//! (tests/constrain.rs's clarabel oracle). The oracle tests there set each
//! limit at 0.7-0.9x the unconstrained update's peak, where a few short
//! windows bind; on the shipped axis `max_u_mm_s = 45` (the reference
//! peaks at 63 mm/s) binds on ~475 of 800 samples and `learn` exited 1
//! ("the interior-point method did not converge"): the conjugate
//! gradients of the exact solve on the binding set stalled, because the
//! multipliers of a long run of binding samples are smooth patterns along
//! which `J = H_A X^{-1} H_A'` is nearly singular (`exact::BOOST`). Here
//! each limit alone, from loose to 1/6 of its unconstrained peak, MILC and
//! DILC: `f` within 1e-6 relative of the dense QP's, the cost within 1e-9,
//! the KKT residuals below 1e-8 re-checked from the report
//! (`check_against_dense_on`, whose tolerances are argued there).

use milc::io::{Feedforward, Trial};
use milc::law::Method;
use milc::limits::{Limits, OnLimit};

use crate::common::*;
use crate::constrain::{check_against_dense, check_against_dense_on, peak};
use crate::constrain_single::{against_dense, Drive};

/// From loose (a few samples bind) to 1/6 of the unconstrained peak (most
/// of the move binds).
const FRACTIONS: [f64; 3] = [0.9, 0.4, 1.0 / 6.0];

/// The first `n` samples of the shipped axis's first trial on its
/// reference (N = 800, the nominal linear axis,
/// `tests/data/reference/axis_x/trial_00.csv`): the model is causal and
/// starts from rest, so a prefix is itself a trial. The dense QP costs
/// O(N^3) (about a minute at 800 under load, against 20 s per test).
fn shipped_trial(n: usize) -> Trial {
    let t = Trial::read(&reference_dir().join("axis_x/trial_00.csv"), None).unwrap();
    let cut = |v: &[f64]| v[..n].to_vec();
    Trial {
        ts: t.ts,
        r_d: cut(&t.r_d),
        r: cut(&t.r),
        u: cut(&t.u),
        y_m: cut(&t.y_m),
        y_t: cut(&t.y_t),
        u_c: t.u_c.as_deref().map(cut),
        tau: t.tau.as_deref().map(cut),
    }
}

fn constrain_only(set: impl FnOnce(&mut Limits)) -> Limits {
    let mut l = Limits {
        on_limit: OnLimit::Constrain,
        ..Default::default()
    };
    set(&mut l);
    l.through_position_loop(axis_x().controller.kpp)
}

/// `(1 - z^-1) / Ts` from rest.
fn diff(v: &[f64], ts: f64) -> Vec<f64> {
    (0..v.len())
        .map(|k| (v[k] - if k > 0 { v[k - 1] } else { 0.0 }) / ts)
        .collect()
}

/// The issue's reproduction through the library: `max_u_mm_s` on the
/// shipped axis's first learn, MILC, on the first 400 samples (the
/// acceleration half of the move, where `u` peaks).
#[test]
fn tight_max_u_on_the_shipped_axis_equals_dense_qp() {
    let cfg = axis_x();
    let trial = shipped_trial(400);
    for f in FRACTIONS {
        check_against_dense_on(&cfg, Method::Milc, &trial, |ff, _| {
            constrain_only(|l| l.max_u_mm_s = Some(f * peak(&ff.u)))
        });
    }
}

/// A run folder in `d` on the shipped axis with `limit` (one `[limits]`
/// line) under `on_limit = "constrain"`: `init` on the test reference and
/// the first trial simulated (`run/trial_00.csv`).
fn shipped_run(d: &std::path::Path, limit: &str) -> std::path::PathBuf {
    let cfg = std::fs::read_to_string(root().join("configs/axis_x.toml")).unwrap();
    std::fs::write(
        d.join("axis.toml"),
        format!("{cfg}\n[limits]\n{limit}\non_limit = \"constrain\"\n"),
    )
    .unwrap();
    let reference = reference_dir().join("axis_x/ref.csv");
    milc_cmd()
        .current_dir(d)
        .args(["init", "--config", "axis.toml", "--reference"])
        .arg(&reference)
        .args(["--out", "run"])
        .assert()
        .success();
    let run = d.join("run");
    milc_cmd()
        .current_dir(&run)
        .args(["simulate", "--ff", "ff_00.csv", "--out", "trial_00.csv"])
        .assert()
        .success();
    run
}

/// The issue's reproduction through the CLI, at the limits it names: exit
/// 0 and the written `u` within its limit.
#[test]
fn tight_max_u_learn_on_the_shipped_axis_succeeds() {
    for lim in [55.0, 30.0, 10.0] {
        let dir = tempfile::tempdir().unwrap();
        let run = shipped_run(dir.path(), &format!("max_u_mm_s = {lim:?}"));
        let t0 = std::time::Instant::now();
        let a = milc_cmd()
            .current_dir(&run)
            .args(["learn", "trial_00.csv"])
            .assert();
        let err = stderr_of(&a);
        a.success();
        eprintln!("max_u_mm_s = {lim}: learn {:?}", t0.elapsed());
        let ff = Feedforward::read(&run.join("ff_01.csv"), None).unwrap();
        let top = peak(&ff.u);
        // Within the solver's primal tolerance (1e-10 of the limit; the
        // sidecar promises 1e-8): 55 read 55.000000000000895, 1.6e-14.
        assert!(
            top <= lim * (1.0 + 1e-10),
            "max |u| {top} beyond {lim}: {err}"
        );
        // The limit binds: the update is not the unconstrained one.
        assert!(top >= lim * (1.0 - 1e-9), "max |u| {top} well inside {lim}");
        // The sidecar's certificate (each residual relative, see the reference).
        let side: serde_json::Value =
            serde_json::from_slice(&std::fs::read(run.join("ff_01.json")).unwrap()).unwrap();
        let kkt = &side["limits"]["constrained"]["kkt"];
        for key in ["stationarity", "primal_feasibility", "complementarity"] {
            let v = kkt[key]
                .as_f64()
                .unwrap_or_else(|| panic!("kkt.{key}: {kkt}"));
            assert!(v < 1e-8, "max_u_mm_s = {lim}: kkt.{key} = {v:.3e}");
        }
    }
}

/// Joseph's form of the constrained pass's `P` update (the fallback when
/// `G` fails to factor, `MILC_RICCATI_JOSEPH=1` forces it: a separate
/// process, so no other test sees the variable) gives the plain form's
/// update, through the CLI, on a binding motor-velocity limit of the
/// shipped axis. The two are the same `P` in exact arithmetic; each run
/// ends at the solver's tolerances (KKT residuals below 1e-8, relative),
/// so the written feedforwards agree to 1e-6 of their peaks, far below
/// any step of the update (tens of mm/s) and far above rounding.
#[test]
fn josephs_form_writes_the_plain_forms_update() {
    let dir = tempfile::tempdir().unwrap();
    let run = shipped_run(dir.path(), "max_motor_vel_mm_s = 40.0");
    let learn = |joseph: bool, out: &str| {
        let mut c = milc_cmd();
        c.current_dir(&run)
            .args(["learn", "trial_00.csv", "--out", out]);
        if joseph {
            c.env("MILC_RICCATI_JOSEPH", "1");
        }
        c.assert().success();
        let side: serde_json::Value =
            serde_json::from_slice(&std::fs::read(run.join(out.replace(".csv", ".json"))).unwrap())
                .unwrap();
        let c = &side["limits"]["constrained"];
        assert!(c.is_object(), "no constrained solve: {side}");
        for key in ["stationarity", "primal_feasibility", "complementarity"] {
            let v = c["kkt"][key].as_f64().unwrap_or(f64::NAN);
            assert!(v < 1e-8, "joseph = {joseph}: kkt.{key} = {v:.3e}");
        }
        Feedforward::read(&run.join(out), None).unwrap()
    };
    let plain = learn(false, "ff_plain.csv");
    let joseph = learn(true, "ff_joseph.csv");
    for (name, a, b) in [("u", &plain.u, &joseph.u), ("r", &plain.r, &joseph.r)] {
        let scale = peak(a).max(peak(
            &plain
                .r_d
                .iter()
                .zip(a)
                .map(|(x, y)| y - x)
                .collect::<Vec<_>>(),
        ));
        let worst = a
            .iter()
            .zip(b.iter())
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(
            worst <= 1e-6 * scale,
            "{name}: forms differ by {worst:.3e} (peak {scale:.3e})"
        );
    }
}

#[test]
fn tight_max_u_dilc_equals_dense_qp() {
    for f in FRACTIONS {
        check_against_dense(&axis_x(), Method::Dilc, |ff, _| {
            constrain_only(|l| l.max_u_mm_s = Some(f * peak(&ff.u)))
        });
    }
}

#[test]
fn tight_max_du_equals_dense_qp() {
    for method in [Method::Milc, Method::Dilc] {
        for f in FRACTIONS {
            check_against_dense(&axis_x(), method, |ff, _| {
                constrain_only(|l| l.max_du_mm_s2 = Some(f * peak(&diff(&ff.u, ff.ts))))
            });
        }
    }
}

#[test]
fn tight_max_r_dev_equals_dense_qp() {
    for f in FRACTIONS {
        check_against_dense(&axis_x(), Method::Milc, |ff, _| {
            let dev: Vec<f64> = ff.r.iter().zip(&ff.r_d).map(|(a, b)| a - b).collect();
            constrain_only(|l| l.max_r_dev_mm = Some(f * peak(&dev)))
        });
    }
}

#[test]
fn tight_max_tau_equals_dense_qp() {
    for method in [Method::Milc, Method::Dilc] {
        for f in FRACTIONS {
            check_against_dense(&axis_x(), method, |_, tau| {
                constrain_only(|l| l.max_tau_cmd = Some(f * peak(tau)))
            });
        }
    }
}

/// The drive limits, each alone (judged on the model's predicted signals,
/// through their appended limit models), MILC and DILC, from loose to 1/6
/// of the peak. MILC with `max_motor_vel_mm_s` at 0.4x (a limit on the
/// state alone: no `D` term) failed with "G = R_u + B'PB is not positive
/// definite": the interior-point weights `lambda / s` reach 1e17 on the
/// binding samples and the plain `P` update lost semidefiniteness by
/// cancellation (`riccati::joseph_update`), while the exact solve on the
/// binding set, which should have ended the iteration, had a penalty of
/// 1e-21 (`c'Pc` at rounding on the appended states) and stalled
/// (`exact::probe_penalties`). Each test: one limit, one method, three
/// dense QPs (N = 300), `check_against_dense`'s tolerances.
fn drive_limit_equals_dense_qp(method: Method, set: impl Fn(&mut Limits, f64, &Drive)) {
    for f in FRACTIONS {
        eprintln!("{method:?} at {f:.3} of the peak");
        against_dense(method, |l, _, d| set(l, f, d));
    }
}

#[test]
fn tight_motor_vel_milc_equals_dense_qp() {
    drive_limit_equals_dense_qp(Method::Milc, |l, f, d| {
        l.max_motor_vel_mm_s = Some(f * peak(&d.vel))
    });
}

#[test]
fn tight_motor_vel_dilc_equals_dense_qp() {
    drive_limit_equals_dense_qp(Method::Dilc, |l, f, d| {
        l.max_motor_vel_mm_s = Some(f * peak(&d.vel))
    });
}

#[test]
fn tight_motor_acc_milc_equals_dense_qp() {
    drive_limit_equals_dense_qp(Method::Milc, |l, f, d| {
        l.max_motor_acc_mm_s2 = Some(f * peak(&d.acc))
    });
}

#[test]
fn tight_motor_acc_dilc_equals_dense_qp() {
    drive_limit_equals_dense_qp(Method::Dilc, |l, f, d| {
        l.max_motor_acc_mm_s2 = Some(f * peak(&d.acc))
    });
}

#[test]
fn tight_deflection_milc_equals_dense_qp() {
    drive_limit_equals_dense_qp(Method::Milc, |l, f, d| {
        l.max_deflection_um = Some(f * peak(&d.defl_um))
    });
}

#[test]
fn tight_deflection_dilc_equals_dense_qp() {
    drive_limit_equals_dense_qp(Method::Dilc, |l, f, d| {
        l.max_deflection_um = Some(f * peak(&d.defl_um))
    });
}

/// `max_vcmd_mm_s` (`K_pp (r - y_m) + u`: the state and the input).
#[test]
fn tight_vcmd_milc_equals_dense_qp() {
    drive_limit_equals_dense_qp(Method::Milc, |l, f, d| {
        l.max_vcmd_mm_s = Some(f * peak(&d.vcmd))
    });
}

#[test]
fn tight_vcmd_dilc_equals_dense_qp() {
    drive_limit_equals_dense_qp(Method::Dilc, |l, f, d| {
        l.max_vcmd_mm_s = Some(f * peak(&d.vcmd))
    });
}
