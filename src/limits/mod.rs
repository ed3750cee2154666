//! Feedforward limits (`[limits]` in the axis configuration), checked by
//! `milc learn` on the new feedforward before it is written.
//!
//! The feedforward goes onto a real drive: a velocity-command offset beyond
//! what the amplifier can follow, or a corrected reference `r` that wanders
//! far from `r_d` or moves faster than the axis may, can break a tool or a
//! part. The learning law knows nothing of these bounds, so they are checked
//! here, after the update. By default a violation refuses the result (with
//! the worst sample, its time, value and limit); `on_limit = "clip"` writes
//! instead the feasible feedforward nearest to the learned one (`u` clamped,
//! `r` projected: [`crate::limits::projection`]) and reports how far it moved.
//!
//! Velocity and acceleration are those of `r` as the drive takes it: the
//! setpoint path `y` of the P position loop, `r` through the lag
//! `K_pp / (s + K_pp)` from rest at `r_d[0]` (see [`crate::limits::projection`]
//! for why), as backward differences at `Ts` (`v[k] = (y[k] - y[k-1]) / Ts`,
//! `a[k] = (v[k] - v[k-1]) / Ts`). Without the loop gain (a model file) the
//! differences are of `r` itself.

pub mod constrain;
pub mod constrained;
pub mod drive;
pub mod projection;

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::io::{Feedforward, Trial};
use crate::law::model::LearningModel;
use crate::law::Method;
use crate::limits::projection::{RateLimits, SetpointPath};
use crate::metrics::ErrorFigures;

/// What `learn` does when the new feedforward exceeds a limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnLimit {
    /// Refuse to write the feedforward (the default: nothing unsafe is written).
    #[default]
    Refuse,
    /// Write the Euclidean projection of the update onto the limits (per
    /// channel, least squares in the signal's own units: `u` clamped, `r`
    /// projected), not the best feedforward within them.
    Clip,
    /// Write the minimiser of the norm-optimal cost within the limits
    /// (`limits::constrained`: an interior-point method, O(N)).
    Constrain,
}

/// `[limits]`: every limit is optional; an absent limit is not checked.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// Max |u|, the velocity-command offset, mm/s.
    pub max_u_mm_s: Option<f64>,
    /// Max |r - r_d|, how far the corrected reference may leave the desired one, mm.
    pub max_r_dev_mm: Option<f64>,
    /// Max |dr/dt| (backward difference), mm/s.
    pub max_r_vel_mm_s: Option<f64>,
    /// Max |d^2r/dt^2| (second backward difference), mm/s^2.
    pub max_r_acc_mm_s2: Option<f64>,
    /// Max |u_k - u_{k-1}| / Ts, the rate of `u` (from rest), mm/s^2;
    /// with `on_limit = "constrain"` only.
    pub max_du_mm_s2: Option<f64>,
    /// Max |tau|, the velocity controller's force command (the unit of the
    /// trial's `tau` column), predicted by the model from the trial's
    /// `tau`; with `on_limit = "constrain"` only.
    pub max_tau_cmd: Option<f64>,
    /// Max |d y_m / dt| (backward difference of the model's predicted
    /// motor position), mm/s; with `on_limit = "constrain"` only
    /// ([`crate::limits::drive`]).
    pub max_motor_vel_mm_s: Option<f64>,
    /// Max |d^2 y_m / dt^2| (second backward difference), mm/s^2; constrain only.
    pub max_motor_acc_mm_s2: Option<f64>,
    /// Max |u_c + u|, the total velocity command (position-loop output
    /// plus the offset), mm/s; constrain only (needs the trial's `u_c`).
    pub max_vcmd_mm_s: Option<f64>,
    /// Max |y_m - y_t|, the motor-table deflection, um; constrain only.
    pub max_deflection_um: Option<f64>,
    /// `"refuse"` (default), `"clip"` or `"constrain"`.
    #[serde(default)]
    pub on_limit: OnLimit,
    /// The position-loop gain `K_pp` (1/s, `[controller] kpp`) whose lag
    /// the rate limits are judged through; not a `[limits]` key.
    #[serde(skip)]
    pub position_loop_gain_per_s: Option<f64>,
}

/// One limit's worst violation (or, after clipping, where it was clipped).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Violation {
    /// The TOML key of the limit, e.g. `limits.max_u_mm_s`.
    pub key: String,
    /// The limit's value.
    pub limit: f64,
    /// The worst sample (0-based index) and its time, s.
    pub worst_index: usize,
    pub worst_time_s: f64,
    /// The value at the worst sample (signed, in the limit's unit).
    pub worst_value: f64,
    /// How many samples exceed the limit.
    pub samples: usize,
    /// First and last offending sample (0-based).
    pub first_index: usize,
    pub last_index: usize,
}

impl Violation {
    fn describe(&self) -> String {
        format!(
            "{} = {}: exceeded at {} sample(s) between index {} and {}; worst at index {} (t = {:.6} s): {:.6e}",
            self.key,
            self.limit,
            self.samples,
            self.first_index,
            self.last_index,
            self.worst_index,
            self.worst_time_s,
            self.worst_value
        )
    }
}

/// What the limit check did.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LimitReport {
    /// `refuse` or `clip`.
    pub on_limit: OnLimit,
    /// The violations found in the computed feedforward (before clipping).
    pub violations: Vec<Violation>,
    /// True when the written feedforward was clipped (projected).
    pub clipped: bool,
    /// The `K_pp` (1/s) of the lag the rate limits were judged through
    /// (`None`: on `r` itself).
    #[serde(default)]
    pub position_loop_gain_per_s: Option<f64>,
    /// How far the projection moved the feedforward (with `clipped`).
    #[serde(default)]
    pub moved: Option<Moved>,
    /// With `on_limit = "constrain"`: where each limit binds, its
    /// multipliers and the KKT residuals (`limits::constrained`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub constrained: Option<crate::limits::constrained::ConstrainReport>,
}

/// How far the written feedforward is from the learned one, per channel.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Moved {
    pub u_rms_mm_s: f64,
    pub u_max_mm_s: f64,
    pub r_rms_um: f64,
    pub r_max_um: f64,
}

impl Moved {
    fn between(learned: &Feedforward, written: &Feedforward) -> Self {
        let d =
            |a: &[f64], b: &[f64]| -> Vec<f64> { a.iter().zip(b).map(|(x, y)| x - y).collect() };
        let (du, dr) = (d(&written.u, &learned.u), d(&written.r, &learned.r));
        let max = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let um = crate::metrics::UM_PER_MM;
        Moved {
            u_rms_mm_s: crate::metrics::rms(&du),
            u_max_mm_s: max(&du),
            r_rms_um: crate::metrics::rms(&dr) * um,
            r_max_um: max(&dr) * um,
        }
    }

    /// One line for people.
    pub fn describe(&self) -> String {
        format!(
            "the nearest feedforward within the limits moved u by RMS {:.4} MAX {:.4} mm/s and r by RMS {:.4} MAX {:.4} um",
            self.u_rms_mm_s, self.u_max_mm_s, self.r_rms_um, self.r_max_um
        )
    }
}

impl Limits {
    /// Parse and check the `[limits]` table of a configuration; `path` is
    /// only used in messages.
    pub fn from_table(table: Option<&toml::Table>, path: &Path) -> Result<Self> {
        let Some(t) = table else {
            return Ok(Limits::default());
        };
        let lim: Limits = toml::Value::Table(t.clone())
            .try_into()
            .map_err(|e: toml::de::Error| {
                Error::config(
                    path,
                    "limits",
                    format!(
                        "{}; the keys are max_u_mm_s, max_r_dev_mm, max_r_vel_mm_s, max_r_acc_mm_s2, max_du_mm_s2, max_tau_cmd, max_motor_vel_mm_s, max_motor_acc_mm_s2, max_vcmd_mm_s, max_deflection_um (positive numbers) and on_limit = \"refuse\", \"clip\" or \"constrain\"",
                        e.message().trim()
                    ),
                )
            })?;
        for (key, v) in lim.entries() {
            if let Some(v) = v {
                if !(v.is_finite() && v > 0.0) {
                    return Err(Error::config(
                        path,
                        key,
                        format!("must be a positive finite number, found {v}; remove the key to disable this limit"),
                    ));
                }
            }
        }
        // Each key is judged where its signal is known (module doc).
        let constrain = lim.on_limit == OnLimit::Constrain;
        for (key, v, needs_constrain) in [
            ("limits.max_du_mm_s2", lim.max_du_mm_s2, true),
            ("limits.max_tau_cmd", lim.max_tau_cmd, true),
            ("limits.max_motor_vel_mm_s", lim.max_motor_vel_mm_s, true),
            ("limits.max_motor_acc_mm_s2", lim.max_motor_acc_mm_s2, true),
            ("limits.max_vcmd_mm_s", lim.max_vcmd_mm_s, true),
            ("limits.max_deflection_um", lim.max_deflection_um, true),
            ("limits.max_r_vel_mm_s", lim.max_r_vel_mm_s, false),
            ("limits.max_r_acc_mm_s2", lim.max_r_acc_mm_s2, false),
        ] {
            if v.is_some() && needs_constrain != constrain {
                let msg = if needs_constrain {
                    "is judged on the model's prediction of the next trial: it needs on_limit = \"constrain\""
                } else {
                    "is judged on r through the position loop's lag, which on_limit = \"constrain\" does not model: use on_limit = \"refuse\" or \"clip\" with it, or max_r_dev_mm and max_tau_cmd with constrain"
                };
                return Err(Error::config(path, key, msg));
            }
        }
        Ok(lim)
    }

    /// Judge the rate limits through the lag of a P position loop with gain
    /// `kpp` (1/s): what the drive takes (see [`crate::limits::projection`]).
    pub fn through_position_loop(self, kpp_per_s: f64) -> Self {
        Limits {
            position_loop_gain_per_s: Some(kpp_per_s),
            ..self
        }
    }

    fn setpoint_path(&self, ts: f64) -> SetpointPath {
        SetpointPath::new(self.position_loop_gain_per_s, ts)
    }

    /// True when no limit is set.
    pub fn is_empty(&self) -> bool {
        self.entries().iter().all(|(_, v)| v.is_none())
    }

    /// True when the update is the constrained optimum (`on_limit =
    /// "constrain"` with a limit set): the update then includes the
    /// constrained solve.
    pub fn constrains(&self) -> bool {
        self.on_limit == OnLimit::Constrain && !self.is_empty()
    }

    fn entries(&self) -> [(&'static str, Option<f64>); 10] {
        [
            ("limits.max_u_mm_s", self.max_u_mm_s),
            ("limits.max_r_dev_mm", self.max_r_dev_mm),
            ("limits.max_r_vel_mm_s", self.max_r_vel_mm_s),
            ("limits.max_r_acc_mm_s2", self.max_r_acc_mm_s2),
            ("limits.max_du_mm_s2", self.max_du_mm_s2),
            ("limits.max_tau_cmd", self.max_tau_cmd),
            ("limits.max_motor_vel_mm_s", self.max_motor_vel_mm_s),
            ("limits.max_motor_acc_mm_s2", self.max_motor_acc_mm_s2),
            ("limits.max_vcmd_mm_s", self.max_vcmd_mm_s),
            ("limits.max_deflection_um", self.max_deflection_um),
        ]
    }

    /// The value of a drive limit ([`drive::Drive`]).
    pub fn drive(&self, d: drive::Drive) -> Option<f64> {
        match d {
            drive::Drive::MotorVel => self.max_motor_vel_mm_s,
            drive::Drive::MotorAcc => self.max_motor_acc_mm_s2,
            drive::Drive::Vcmd => self.max_vcmd_mm_s,
            drive::Drive::Deflection => self.max_deflection_um,
        }
    }

    /// The violations of `ff`, worst sample per limit (empty: within limits).
    pub fn violations(&self, ff: &Feedforward) -> Vec<Violation> {
        let ts = ff.ts;
        let mut out = Vec::new();
        let dev: Vec<f64> = ff.r.iter().zip(&ff.r_d).map(|(r, d)| r - d).collect();
        let rest = ff.r_d.first().copied().unwrap_or(0.0);
        let (vel, acc) = self.setpoint_path(ts).rates(&ff.r, rest);
        let signals: [(&str, Option<f64>, &[f64]); 4] = [
            ("limits.max_u_mm_s", self.max_u_mm_s, &ff.u),
            ("limits.max_r_dev_mm", self.max_r_dev_mm, &dev),
            ("limits.max_r_vel_mm_s", self.max_r_vel_mm_s, &vel),
            ("limits.max_r_acc_mm_s2", self.max_r_acc_mm_s2, &acc),
        ];
        for (key, lim, sig) in signals {
            let Some(lim) = lim else { continue };
            if let Some(v) = worst(key, lim, sig, ts) {
                out.push(v);
            }
        }
        out
    }

    /// Check `ff`: within limits, or clipped (with `on_limit = "clip"`), or
    /// an error naming the config key, the worst sample and what to do.
    /// The error is a configuration error (exit status 2): the remedy is a
    /// change of the inputs (weights, limits), not of the machine.
    pub fn enforce(&self, ff: &mut Feedforward, config: &Path) -> Result<LimitReport> {
        let violations = self.violations(ff);
        let mut report = LimitReport {
            on_limit: self.on_limit,
            violations: violations.clone(),
            clipped: false,
            position_loop_gain_per_s: self.position_loop_gain_per_s,
            moved: None,
            constrained: None,
        };
        if violations.is_empty() {
            return Ok(report);
        }
        match self.on_limit {
            OnLimit::Refuse => {
                let key = violations[0].key.clone();
                let text: Vec<String> = violations.iter().map(|v| v.describe()).collect();
                Err(Error::config(
                    config,
                    key,
                    format!(
                        "the new feedforward exceeds the limits, nothing was written: {}. Raise the learning weights ws/wr to take a smaller step, relax the limit, or set [limits] on_limit = \"clip\"",
                        text.join("; ")
                    ),
                ))
            }
            // `milc init`'s ff_00 is no update (there is no cost to
            // minimise): with constrain it is clipped like clip does.
            OnLimit::Clip | OnLimit::Constrain => {
                let learned = ff.clone();
                self.project(ff).map_err(|e| match e {
                    Error::Usage(m) => Error::config(config, "limits", m),
                    e => e,
                })?;
                let left = self.violations(ff);
                if !left.is_empty() {
                    let text: Vec<String> = left.iter().map(|v| v.describe()).collect();
                    return Err(Error::config(
                        config,
                        left[0].key.clone(),
                        format!(
                            "clipping cannot satisfy all limits together (the rate limits pull r further than max_r_dev_mm allows), nothing was written: {}; relax one of the limits",
                            text.join("; ")
                        ),
                    ));
                }
                report.clipped = true;
                report.moved = Some(Moved::between(&learned, ff));
                Ok(report)
            }
        }
    }

    /// The feedforward within the limits nearest to `ff` (least squares per
    /// channel, in place): `u` clamped to ±max_u; `r` projected onto
    /// `|r - r_d| <= max_r_dev` and the setpoint path's velocity and
    /// acceleration limits ([`projection::project`]). An error when the
    /// limits on `r` admit no point.
    pub fn project(&self, ff: &mut Feedforward) -> Result<()> {
        if let Some(m) = self.max_u_mm_s {
            for u in &mut ff.u {
                *u = u.clamp(-m, m);
            }
        }
        let lim = RateLimits {
            dev: self.max_r_dev_mm,
            vel: self.max_r_vel_mm_s,
            acc: self.max_r_acc_mm_s2,
        };
        if lim.vel.is_none() && lim.acc.is_none() {
            // A box alone: the projection is the clamp.
            if let Some(m) = lim.dev {
                for (r, d) in ff.r.iter_mut().zip(&ff.r_d) {
                    *r = d + (*r - d).clamp(-m, m);
                }
            }
            return Ok(());
        }
        if self
            .violations(ff)
            .iter()
            .all(|v| v.key == "limits.max_u_mm_s")
        {
            return Ok(());
        }
        let p = projection::project(&ff.r, &ff.r_d, &self.setpoint_path(ff.ts), &lim)?;
        ff.r = p.r;
        Ok(())
    }
}

/// The model's prediction of the next trial's errors for a feedforward
/// `next` other than the minimiser (a clipped one): `e_{j+1} = e_j - H Delta`
/// (eq. 9) with `Delta = next - f_j`. The sidecar must hold the prediction of
/// what is actually written, or the divergence guard would compare the next
/// trial with a feedforward that was never played.
pub fn predicted_errors(model: &LearningModel, trial: &Trial, next: &Feedforward) -> ErrorFigures {
    let (pc, pz) = predicted_error_signals(model, trial, &next.u, &next.r);
    ErrorFigures::from_errors_mm(&pc, &pz)
}

/// The errors `[e_c, e_z]` (mm) the model predicts for playing `(u, r)`
/// after `trial` (eq. 9: `e - H (f_next - f_trial)`).
pub fn predicted_error_signals(
    model: &LearningModel,
    trial: &Trial,
    u: &[f64],
    r: &[f64],
) -> (Vec<f64>, Vec<f64>) {
    let diff = |a: &[f64], b: &[f64]| -> Vec<f64> { a.iter().zip(b).map(|(x, y)| x - y).collect() };
    let du = diff(u, &trial.u);
    let (e_c, e_z) = (trial.e_c(), trial.e_z());
    match model.method {
        Method::Milc => {
            let dr = diff(r, &trial.r);
            let y = model.h.forced_response(&[&du, &dr]);
            // H_M's outputs are [y_m - r; y_t], the errors [e_c; e_z] = [0; r_d] - H_M f.
            (diff(&e_c, &y[0]), diff(&e_z, &y[1]))
        }
        Method::Dilc => {
            let y = model.h.forced_response(&[&du]);
            let pc = match &model.motor {
                Some(m) => diff(&e_c, &m.forced_response(&[&du])[0]),
                None => e_c.clone(),
            };
            (pc, diff(&e_z, &y[0]))
        }
    }
}

/// The worst sample of `sig` beyond `lim` (with a relative slack of 1e-9,
/// so that a clipped signal passes its own check), if any.
fn worst(key: &str, lim: f64, sig: &[f64], ts: f64) -> Option<Violation> {
    let slack = lim * (1.0 + 1e-9);
    let mut v: Option<Violation> = None;
    for (k, &x) in sig.iter().enumerate() {
        if x.abs() <= slack {
            continue;
        }
        let e = v.get_or_insert(Violation {
            key: key.to_string(),
            limit: lim,
            worst_index: k,
            worst_time_s: k as f64 * ts,
            worst_value: x,
            samples: 0,
            first_index: k,
            last_index: k,
        });
        e.samples += 1;
        e.last_index = k;
        if x.abs() > e.worst_value.abs() {
            e.worst_index = k;
            e.worst_time_s = k as f64 * ts;
            e.worst_value = x;
        }
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ff() -> Feedforward {
        let n = 100;
        let ts = 1e-3;
        let r_d: Vec<f64> = (0..n).map(|k| (k as f64 * ts) * 10.0).collect();
        let mut r = r_d.clone();
        r[50] += 0.5;
        let mut u = vec![0.0; n];
        u[20] = -30.0;
        Feedforward { ts, r_d, r, u }
    }

    #[test]
    fn refuses_with_worst_sample_and_clips() {
        let lim = Limits {
            max_u_mm_s: Some(10.0),
            max_r_dev_mm: Some(0.1),
            ..Default::default()
        };
        let v = lim.violations(&ff());
        assert_eq!(v.len(), 2);
        assert_eq!(v[0].worst_index, 20);
        assert_eq!(v[0].worst_value, -30.0);
        assert_eq!(v[1].worst_index, 50);
        let mut f = ff();
        let e = lim.enforce(&mut f, Path::new("c.toml")).unwrap_err();
        assert!(e.to_string().contains("limits.max_u_mm_s"), "{e}");
        assert_eq!(f, ff(), "refusing leaves the feedforward alone");
        let clip = Limits {
            on_limit: OnLimit::Clip,
            ..lim
        };
        let rep = clip.enforce(&mut f, Path::new("c.toml")).unwrap();
        assert!(rep.clipped);
        assert_eq!(f.u[20], -10.0);
        assert!((f.r[50] - f.r_d[50] - 0.1).abs() < 1e-12);
        assert!(clip.violations(&f).is_empty());
    }

    #[test]
    fn rate_limiter_respects_velocity_and_acceleration() {
        let lim = Limits {
            max_r_vel_mm_s: Some(5.0),
            max_r_acc_mm_s2: Some(1000.0),
            on_limit: OnLimit::Clip,
            ..Default::default()
        };
        let mut f = ff();
        lim.project(&mut f).unwrap();
        assert!(lim.violations(&f).is_empty());
    }
}
