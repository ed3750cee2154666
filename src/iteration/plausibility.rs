//! Plausibility of a recorded trial before any update: the unit and sign
//! slips a first day on a machine brings (`y_t` in um, `y_m` in rad, an
//! encoder counting the other way), caught with the likely cause and the
//! fix, instead of learning a feedforward of metres from them.
//!
//! The checks use what holds on every healthy loop, whatever the model:
//! the position loop makes `y_m` follow `r`, and the table follows the motor
//! (`P_z` has DC gain 1). Over a trial that moves, the least-squares slope
//! of `y_m` on `r`, and of `y_t` on `r_d`, is therefore 1 up to the
//! dynamic lag: a few per cent on a move at the loop's limits (the first,
//! unlearned trial of the shipped axis: 0.99). A unit slip gives a slope of
//! 1000 (um), 1/1000, `2 pi / pitch` (rad); a sign slip gives -1. The band
//! [`SLOPE_MIN`]..[`SLOPE_MAX`] lies far from both. A slope is taken with an
//! intercept, so an encoder offset (which `--align` handles) does not count.

use std::path::Path;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::io::Trial;

/// Smallest plausible slope of an encoder on its reference.
pub const SLOPE_MIN: f64 = 0.8;
/// Largest plausible slope of an encoder on its reference.
pub const SLOPE_MAX: f64 = 1.25;
/// Largest `MAX |e_z|` as a share of the move's span: a table error larger
/// than the move itself is no tracking error.
pub const MAX_ERROR_SPAN: f64 = 1.0;
/// Below this span of `r_d` (mm) the trial does not move enough to judge
/// the encoders' units from it; the check is skipped and said so.
pub const MIN_SPAN_MM: f64 = 1e-3;

/// What the plausibility checks found on one trial.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Plausibility {
    /// Least-squares slope of `y_m` on `r` (1 on a healthy loop).
    pub slope_y_m_on_r: Option<f64>,
    /// Least-squares slope of `y_t` on `r_d` (1 on a healthy loop).
    pub slope_y_t_on_r_d: Option<f64>,
    /// `MAX |e_z|` over the span of `r_d`.
    pub max_e_z_over_span: Option<f64>,
    /// Why a check was skipped, if one was.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub skipped: Option<String>,
}

/// Slope of `y` on `x` with an intercept; `None` when `x` does not vary.
fn slope(x: &[f64], y: &[f64]) -> Option<f64> {
    let n = x.len() as f64;
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
    }
    (sxx > 0.0).then(|| sxy / sxx)
}

/// The likely cause of an implausible slope `b` of `what` on its reference.
fn cause(what: &str, b: f64) -> String {
    let near = |v: f64| (b / v - 1.0).abs() < 0.2;
    if b < 0.0 && near(-1.0) {
        format!("{what} counts the other way (slope {b:.3}): its sign is flipped; negate {what} (the encoder's direction or the trace's scale)")
    } else if b < 0.0 {
        format!("{what} runs against its reference (slope {b:.4}): a flipped sign, and its units look wrong too; check the encoder's direction and scale")
    } else if near(1000.0) {
        format!(
            "{what} looks like um, not mm (slope {b:.1}): divide it by 1000 (the encoder's scale)"
        )
    } else if near(1e-3) {
        format!("{what} looks like m, not mm (slope {b:.3e}): multiply it by 1000")
    } else if b < 1.0 {
        format!(
            "{what} moves {b:.4} times its reference: wrong units (rad for a rotary encoder? the motor side must be \
             the linear equivalent, angle * pitch / (2 pi) in mm), or a wrong encoder scale"
        )
    } else {
        format!(
            "{what} moves {b:.4} times its reference: wrong units (counts, um, rad?) or a wrong encoder scale; \
             positions are in mm, the motor side as the linear equivalent angle * pitch / (2 pi)"
        )
    }
}

/// Check one trial; refuse (exit 2) with the likely cause and the fix.
pub fn check(trial: &Trial, path: &Path) -> Result<Plausibility> {
    let span = trial.r_d.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
        - trial.r_d.iter().cloned().fold(f64::INFINITY, f64::min);
    if !(span >= MIN_SPAN_MM) {
        return Ok(Plausibility {
            slope_y_m_on_r: None,
            slope_y_t_on_r_d: None,
            max_e_z_over_span: None,
            skipped: Some(format!(
                "r_d spans {span:.3e} mm (< {MIN_SPAN_MM} mm): too little motion to check the encoders' units and signs"
            )),
        });
    }
    let bm = slope(&trial.r, &trial.y_m);
    let bt = slope(&trial.r_d, &trial.y_t);
    let max_e = trial
        .r_d
        .iter()
        .zip(&trial.y_t)
        .map(|(r, y)| (r - y).abs())
        .fold(0.0, f64::max);
    let found = Plausibility {
        slope_y_m_on_r: bm,
        slope_y_t_on_r_d: bt,
        max_e_z_over_span: Some(max_e / span),
        skipped: None,
    };
    let bad = |b: Option<f64>| b.is_some_and(|b| !(SLOPE_MIN..=SLOPE_MAX).contains(&b));
    let mut why = Vec::new();
    if bad(bm) {
        why.push(cause("y_m", bm.unwrap_or(f64::NAN)));
    }
    if bad(bt) {
        why.push(cause("y_t", bt.unwrap_or(f64::NAN)));
    }
    if why.is_empty() && max_e > MAX_ERROR_SPAN * span {
        let e0 = trial.r_d[0] - trial.y_t[0];
        let what = if e0.abs() > 0.5 * max_e {
            format!(
                "y_t stands {e0:.4} mm off r_d before the motion: a zero-point offset of the table encoder; \
                 pass --align to remove encoder offsets, or zero the encoder"
            )
        } else {
            "the table error is larger than the move itself: check that y_t is the table's position in mm \
             and that the trial played this reference"
                .to_string()
        };
        why.push(format!(
            "MAX |e_z| = {max_e:.4} mm on a {span:.4} mm move; {what}"
        ));
    }
    if why.is_empty() {
        return Ok(found);
    }
    Err(Error::Usage(format!(
        "{}: not plausible as a trial, nothing was learned: {}",
        path.display(),
        why.join("; ")
    )))
}
