//! `on_limit = "constrain"` against the dense QP (tests/constrain.rs's
//! oracle) on single limits alone and on the drive limits not covered
//! there: `max_u_mm_s` alone on MILC stalled at stationarity 6e-7 and
//! learn exited 1 (issue 24): the `r` channel's gradient, which the cost
//! weighs little, was judged against its own small terms and not against
//! the two sides it is the difference of (`Kkt::stationarity`).

use milc::config::AxisConfig;
use milc::io::Feedforward;
use milc::law::Method;
use milc::limits::{Limits, OnLimit};

use crate::common::*;
use crate::constrain::{check_against_dense, peak};

/// `(1 - z^-1) / Ts` from rest, as the drive limits' models.
fn diff(v: &[f64], ts: f64) -> Vec<f64> {
    (0..v.len())
        .map(|k| (v[k] - if k > 0 { v[k - 1] } else { 0.0 }) / ts)
        .collect()
}

/// The drive signals the unconstrained update `ff` would give on the
/// nominal linear axis (the learning model from rest: the first trial is
/// that axis's response, so `y_{j+1} = y_j + H Delta` is `ff`'s response).
pub(crate) struct Drive {
    pub(crate) vel: Vec<f64>,
    pub(crate) acc: Vec<f64>,
    pub(crate) vcmd: Vec<f64>,
    pub(crate) defl_um: Vec<f64>,
}

fn drive_of(cfg: &AxisConfig, ff: &Feedforward) -> Drive {
    let t = play_linear(cfg, ff);
    let kpp = cfg.controller.kpp;
    let vel = diff(&t.y_m, ff.ts);
    Drive {
        acc: diff(&vel, ff.ts),
        vel,
        vcmd: (0..t.len())
            .map(|k| kpp * (t.r[k] - t.y_m[k]) + t.u[k])
            .collect(),
        defl_um: t
            .y_m
            .iter()
            .zip(&t.y_t)
            .map(|(a, b)| (a - b) * 1e3)
            .collect(),
    }
}

/// The dense-oracle check with the limits `set` (from the unconstrained
/// update and its predicted drive signals), judged through the position loop.
pub(crate) fn against_dense(method: Method, set: impl Fn(&mut Limits, &Feedforward, &Drive)) {
    let cfg = axis_x();
    let kpp = cfg.controller.kpp;
    check_against_dense(&cfg, method, |ff, _| {
        let mut l = Limits {
            on_limit: OnLimit::Constrain,
            ..Default::default()
        };
        set(&mut l, ff, &drive_of(&cfg, ff));
        l.through_position_loop(kpp)
    });
}

#[test]
fn constrain_equals_dense_qp_milc_max_u_alone() {
    for f in [0.7, 0.9] {
        against_dense(Method::Milc, |l, ff, _| {
            l.max_u_mm_s = Some(f * peak(&ff.u))
        });
    }
}

#[test]
fn constrain_equals_dense_qp_dilc_max_u_alone() {
    against_dense(Method::Dilc, |l, ff, _| {
        l.max_u_mm_s = Some(0.7 * peak(&ff.u))
    });
}

/// The same bug class: the rate of `u` alone, also on the `u` channel only.
#[test]
fn constrain_equals_dense_qp_milc_max_du_alone() {
    against_dense(Method::Milc, |l, ff, _| {
        l.max_du_mm_s2 = Some(0.7 * peak(&diff(&ff.u, ff.ts)))
    });
}

#[test]
fn constrain_equals_dense_qp_milc_max_r_dev_alone() {
    against_dense(Method::Milc, |l, ff, _| {
        let dev: Vec<f64> = ff.r.iter().zip(&ff.r_d).map(|(a, b)| a - b).collect();
        l.max_r_dev_mm = Some(0.7 * peak(&dev))
    });
}

#[test]
fn constrain_equals_dense_qp_milc_motor_acc() {
    against_dense(Method::Milc, |l, _, d| {
        l.max_motor_acc_mm_s2 = Some(0.8 * peak(&d.acc))
    });
}

#[test]
fn constrain_equals_dense_qp_milc_vcmd() {
    against_dense(Method::Milc, |l, _, d| {
        l.max_vcmd_mm_s = Some(0.8 * peak(&d.vcmd))
    });
}

#[test]
fn constrain_equals_dense_qp_dilc_vcmd_and_motor_acc() {
    against_dense(Method::Dilc, |l, _, d| {
        l.max_vcmd_mm_s = Some(0.8 * peak(&d.vcmd));
        l.max_motor_acc_mm_s2 = Some(0.8 * peak(&d.acc));
    });
}

#[test]
fn constrain_equals_dense_qp_dilc_drive_limits() {
    against_dense(Method::Dilc, |l, _, d| {
        l.max_deflection_um = Some(0.7 * peak(&d.defl_um));
        l.max_motor_vel_mm_s = Some(0.9 * peak(&d.vel));
    });
}
