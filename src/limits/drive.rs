//! The drive's own limits for `on_limit = "constrain"`: signals the
//! learning model predicts from the update, each built as an extra output
//! of the model (a state space from the update's channels, `u` or
//! `[u, r]`, to the signal's change; linear in `Delta`, appended to the
//! QP's states as `max_tau_cmd`'s force command is), judged as the
//! trial's measured signal plus that change (`z_{j+1} = z_j + H_z Delta`,
//! the errors' eq. 9 for another output):
//!
//! - `max_motor_vel_mm_s`, `max_motor_acc_mm_s2`: the motor position
//!   `y_m`'s first and second backward differences at `Ts`, from rest
//!   (`y_m = 0` before the first sample in the update's coordinates, the
//!   axis at rest at `r_d[0]`: the model's zero state);
//!   `y_m = (y_m - r) + r` from `H_M`'s first output (MILC), `H_m` (the
//!   DILC motor model, `r` fixed);
//! - `max_vcmd_mm_s`: the velocity command `u_c + u` with the P position
//!   loop `u_c = K_pp (r - y_m)` (eq. 40), so `Delta(u_c + u) = Delta u -
//!   K_pp Delta(y_m - r)`; the trial's `u_c` column is needed;
//! - `max_deflection_um`: `y_m - y_t` (the screw's and coupling's load),
//!   from both outputs of the model, in um.

use nalgebra::DMatrix;

use crate::error::{Error, Result};
use crate::io::Trial;
use crate::law::model::LearningModel;
use crate::law::Method;
use crate::lti::StateSpace;

/// One of the drive limits (module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Drive {
    MotorVel,
    MotorAcc,
    Vcmd,
    Deflection,
}

impl Drive {
    pub const ALL: [Drive; 4] = [
        Drive::MotorVel,
        Drive::MotorAcc,
        Drive::Vcmd,
        Drive::Deflection,
    ];

    /// The `[limits]` key.
    pub fn key(self) -> &'static str {
        match self {
            Drive::MotorVel => "limits.max_motor_vel_mm_s",
            Drive::MotorAcc => "limits.max_motor_acc_mm_s2",
            Drive::Vcmd => "limits.max_vcmd_mm_s",
            Drive::Deflection => "limits.max_deflection_um",
        }
    }

    /// The model's signal unit (mm, mm/s, mm/s^2) per unit of the key.
    pub fn unit(self) -> f64 {
        match self {
            Drive::Deflection => 1.0 / crate::metrics::UM_PER_MM,
            _ => 1.0,
        }
    }
}

/// Row `o` of a system: one output.
fn output(h: &StateSpace, o: usize) -> Result<StateSpace> {
    StateSpace::new(
        h.a.clone(),
        h.b.clone(),
        h.c.rows(o, 1).into_owned(),
        h.d.rows(o, 1).into_owned(),
        h.ts,
    )
}

/// `(1 - z^-1) / Ts`: the backward difference, from rest.
fn difference(ts: f64) -> Result<StateSpace> {
    let one = |v: f64| DMatrix::from_element(1, 1, v);
    StateSpace::new(one(0.0), one(1.0), one(-1.0 / ts), one(1.0 / ts), Some(ts))
}

/// The change of the motor position `y_m` from the update's channels.
fn motor_position(model: &LearningModel) -> Result<StateSpace> {
    let t = Some(model.ts());
    match model.method {
        // H_M's first output is y_m - r; y_m = that + r.
        Method::Milc => output(&model.h, 0)?.parallel(&StateSpace::gain(
            DMatrix::from_row_slice(1, 2, &[0.0, 1.0]),
            t,
        )),
        Method::Dilc => model.motor.clone().ok_or_else(|| {
            Error::Usage("the DILC model has no motor path (y_m) for the drive limits".into())
        }),
    }
}

/// The table position `y_t`'s change.
fn table_position(model: &LearningModel) -> Result<StateSpace> {
    match model.method {
        Method::Milc => output(&model.h, 1),
        Method::Dilc => output(&model.h, 0),
    }
}

/// The drive limit's model: the signal's change from the update's
/// channels (module doc); `kpp` the position-loop gain (1/s).
pub fn model_of(d: Drive, model: &LearningModel, kpp: Option<f64>) -> Result<StateSpace> {
    let ts = model.ts();
    let t = Some(ts);
    let m = model.h.n_inputs();
    match d {
        Drive::MotorVel => motor_position(model)?.series(&difference(ts)?),
        Drive::MotorAcc => motor_position(model)?
            .series(&difference(ts)?)?
            .series(&difference(ts)?),
        Drive::Vcmd => {
            let kpp = kpp.ok_or_else(|| {
                Error::Usage(format!(
                    "{} needs the position loop's gain (learn with --config, not a model file)",
                    d.key()
                ))
            })?;
            // Delta(u_c + u) = Delta u - K_pp Delta(y_m - r).
            let mut sel = vec![0.0; m];
            sel[0] = 1.0;
            let du = StateSpace::gain(DMatrix::from_row_slice(1, m, &sel), t);
            let err = match model.method {
                Method::Milc => output(&model.h, 0)?,
                Method::Dilc => motor_position(model)?,
            };
            du.parallel(&err.series(&StateSpace::scalar(-kpp, t))?)
        }
        Drive::Deflection => motor_position(model)?
            .parallel(&table_position(model)?.series(&StateSpace::scalar(-1.0, t))?),
    }
}

/// The trial's measured signal of the drive limit (model units), from rest.
pub fn measured(d: Drive, trial: &Trial) -> Result<Vec<f64>> {
    let ts = trial.ts;
    let diff = |y: &[f64]| -> Vec<f64> {
        (0..y.len())
            .map(|k| (y[k] - if k > 0 { y[k - 1] } else { 0.0 }) / ts)
            .collect()
    };
    Ok(match d {
        Drive::MotorVel => diff(&trial.y_m),
        Drive::MotorAcc => diff(&diff(&trial.y_m)),
        Drive::Vcmd => {
            let uc = trial.u_c.as_ref().ok_or_else(|| {
                Error::Usage(format!(
                    "{}: the trial has no u_c column (the position loop's output; the limit is on u_c + u)",
                    d.key()
                ))
            })?;
            uc.iter().zip(&trial.u).map(|(a, b)| a + b).collect()
        }
        Drive::Deflection => trial
            .y_m
            .iter()
            .zip(&trial.y_t)
            .map(|(a, b)| a - b)
            .collect(),
    })
}
