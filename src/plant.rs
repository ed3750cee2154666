//! The feed drive and its commercial controller, as discrete blocks at `Ts`.
//!
//! - The two-mass drive of eq. (10): motor side `y_m` (rotary encoder as
//!   linear equivalent) and table side `y_t` (linear encoder) joined by a
//!   spring `k_s` and damper `c_s`, force input held over each sample (ZOH).
//! - `P_x`: force command -> the motor velocity the drive measures, the
//!   backward difference `v[k] = (y_m[k] - y_m[k-1]) / Ts` (SPEC physics).
//! - `P_z`: the exact map between the *sampled* motor and table positions,
//!   `P_z = G_t / G_m` with `G_m`, `G_t` the ZOH transfer functions force ->
//!   `y_m`, `y_t` (their common denominator cancels). It is biproper and, at
//!   4 kHz, non-minimum phase. Note the paper's eq. (12) denominator is a
//!   typo: it must read `m_T s^2 + (c_T + c_s) s + k_s`; and the sampled
//!   `P_z` is not the ZOH of eq. (12).
//! - `C_p = K_pp`, `C_v(z) = K_vp + K_vi Ts z/(z-1)`, `G_i = Ts z/(z-1)`
//!   and `P_M = C_v P_x / (1 + C_v P_x) G_i` (eqs. 40-42). Because `v` is
//!   the backward difference of `y_m`, `G_i` is its exact inverse and
//!   eq. (42) is exact: `P_M` maps the velocity command to `y_m`.

use nalgebra::{Complex, DMatrix};

use crate::error::{Error, Result};
use crate::lti::{polymul, StateSpace, TransferFunction};

mod params;
#[cfg(test)]
mod tests;
pub use params::{
    ControllerSection, PlantConfig, TfConfig, TwoMassParams, MAX_RATE_TS, MAX_TF_LEN, PARAM_MAX,
    PARAM_MIN,
};

impl TwoMassParams {
    /// Eq. (10) in continuous time, force -> `[y_m, y_t]`, state
    /// `[y_m, y_t, v_m, v_t]`.
    pub fn continuous(&self) -> StateSpace {
        let (mm, mt, k, c, cm, ct) = (
            self.m_motor,
            self.m_table,
            self.k_s,
            self.c_s,
            self.c_motor,
            self.c_table,
        );
        #[rustfmt::skip]
        let a = DMatrix::from_row_slice(4, 4, &[
            0.0, 0.0, 1.0, 0.0,
            0.0, 0.0, 0.0, 1.0,
            -k / mm, k / mm, -(cm + c) / mm, c / mm,
            k / mt, -k / mt, c / mt, -(ct + c) / mt,
        ]);
        let b = DMatrix::from_column_slice(4, 1, &[0.0, 0.0, 1.0 / mm, 0.0]);
        let c_out = DMatrix::from_row_slice(2, 4, &[1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
        StateSpace::new(a, b, c_out, DMatrix::zeros(2, 1), None).expect("4-state two-mass model")
    }

    /// Resonance `sqrt(k_s (m_M + m_T) / (m_M m_T))`, rad/s (undamped).
    pub fn resonance_rad_s(&self) -> f64 {
        (self.k_s * (self.m_motor + self.m_table) / (self.m_motor * self.m_table)).sqrt()
    }

    /// Anti-resonance of the motor side `sqrt(k_s / m_T)`, rad/s (undamped).
    pub fn antiresonance_rad_s(&self) -> f64 {
        (self.k_s / self.m_table).sqrt()
    }

    /// The discrete `P_x` and `P_z` at `ts` (see the module doc); `P_x`
    /// with the factor `z^-d` of [`TwoMassParams::delay_samples`].
    ///
    /// Built in relative coordinates `[y_m, d = y_t - y_m, v_m, v_t]`, where
    /// no state depends on `y_m`: after ZOH, `xi = [d, v_m, v_t]` evolves on
    /// its own and `y_m[k+1] = y_m[k] + w(xi_k, F_k)` with
    /// `W(z) = a' (zI - A_xi)^{-1} B_xi + b`. Then exactly
    /// `G_m = W / (z-1)`, `P_x = W / (Ts z)` (4 states, minimal) and
    /// `P_z = (W + (z-1) G_d) / W`, with no pole-zero cancellation done
    /// numerically.
    pub fn discrete_blocks(&self, ts: f64) -> Result<(StateSpace, TransferFunction)> {
        // eq. (10) in the coordinates x_rel = T x, T: [y_m, y_t, v_m, v_t] ->
        // [y_m, y_t - y_m, v_m, v_t]; the y_m column of T A T^-1 is then zero
        // exactly (forces depend on the deflection and the velocities only).
        let abs = self.continuous();
        #[rustfmt::skip]
        let t = DMatrix::from_row_slice(4, 4, &[
            1.0, 0.0, 0.0, 0.0,
            -1.0, 1.0, 0.0, 0.0,
            0.0, 0.0, 1.0, 0.0,
            0.0, 0.0, 0.0, 1.0,
        ]);
        #[rustfmt::skip]
        let t_inv = DMatrix::from_row_slice(4, 4, &[
            1.0, 0.0, 0.0, 0.0,
            1.0, 1.0, 0.0, 0.0,
            0.0, 0.0, 1.0, 0.0,
            0.0, 0.0, 0.0, 1.0,
        ]);
        let mut a = &t * &abs.a * &t_inv;
        a.column_mut(0).fill(0.0);
        let cont = StateSpace::new(
            a,
            &t * &abs.b,
            DMatrix::zeros(1, 4),
            DMatrix::zeros(1, 1),
            None,
        )?;
        let d = cont.c2d(ts)?;
        let a_xi = d.a.view((1, 1), (3, 3)).into_owned();
        let b_xi = d.b.view((1, 0), (3, 1)).into_owned();
        let w_c = d.a.view((0, 1), (1, 3)).into_owned();
        let w_d = d.b[(0, 0)];
        // P_x: state [xi; v], v[k+1] = w(xi_k, F_k) / ts, output v.
        let mut ax = DMatrix::zeros(4, 4);
        ax.view_mut((0, 0), (3, 3)).copy_from(&a_xi);
        ax.view_mut((3, 0), (1, 3)).copy_from(&(&w_c / ts));
        let mut bx = DMatrix::zeros(4, 1);
        bx.view_mut((0, 0), (3, 1)).copy_from(&b_xi);
        bx[(3, 0)] = w_d / ts;
        let cx = DMatrix::from_row_slice(1, 4, &[0.0, 0.0, 0.0, 1.0]);
        let px = StateSpace::new(ax, bx, cx, DMatrix::zeros(1, 1), Some(ts))?;
        let px = match self.delay_samples {
            0 => px,
            d => sample_delay(d, ts)?.series(&px)?,
        };
        // P_z from W and G_d over the common denominator det(zI - A_xi).
        let w_sys = StateSpace::new(
            a_xi.clone(),
            b_xi.clone(),
            w_c,
            DMatrix::from_element(1, 1, w_d),
            Some(ts),
        )?;
        let gd_sys = StateSpace::new(
            a_xi,
            b_xi,
            DMatrix::from_row_slice(1, 3, &[1.0, 0.0, 0.0]),
            DMatrix::zeros(1, 1),
            Some(ts),
        )?;
        let w_tf = TransferFunction::from_ss(&w_sys)?;
        let gd_tf = TransferFunction::from_ss_with_den(&gd_sys, &w_tf.den)?;
        let mut num = polymul(&[1.0, -1.0], &gd_tf.num);
        let wn = &w_tf.num;
        // Align degrees (both of degree 3 for the two-mass drive) and add.
        let len = num.len().max(wn.len());
        let mut sum = vec![0.0; len];
        for (i, v) in num.iter().enumerate() {
            sum[len - num.len() + i] += v;
        }
        for (i, v) in wn.iter().enumerate() {
            sum[len - wn.len() + i] += v;
        }
        num = sum;
        let lead = wn[0];
        let pz = TransferFunction::new(
            num.iter().map(|v| v / lead).collect(),
            wn.iter().map(|v| v / lead).collect(),
            Some(ts),
        )?;
        Ok((px, pz))
    }
}

/// `z^-d` as a state space: a shift register of `d` states, `q_1[k+1] =
/// u[k]`, `q_i[k+1] = q_{i-1}[k]`, output `q_d` (the force command of `d`
/// samples ago, as the simulator's pipeline plays it).
fn sample_delay(d: usize, ts: f64) -> Result<StateSpace> {
    let mut a = DMatrix::zeros(d, d);
    for i in 1..d {
        a[(i, i - 1)] = 1.0;
    }
    let mut b = DMatrix::zeros(d, 1);
    b[(0, 0)] = 1.0;
    let mut c = DMatrix::zeros(1, d);
    c[(0, d - 1)] = 1.0;
    StateSpace::new(a, b, c, DMatrix::zeros(1, 1), Some(ts))
}

/// The discrete blocks of the loop at one sample period (eqs. 40-42).
#[derive(Debug, Clone)]
pub struct Blocks {
    pub ts: f64,
    /// Force command -> backward-difference motor velocity.
    pub px: StateSpace,
    /// Sampled motor position -> sampled table position.
    pub pz: StateSpace,
    /// `P_z` as a transfer function (for its poles and zeros).
    pub pz_tf: TransferFunction,
    /// Position controller `C_p = K_pp`, eq. (40).
    pub cp: StateSpace,
    /// Velocity controller `C_v(z) = K_vp + K_vi Ts z/(z-1)`, eq. (41).
    pub cv: StateSpace,
    /// Backward integrator `G_i = Ts z/(z-1)`, eq. (41).
    pub gi: StateSpace,
    /// Velocity command -> sampled motor position, eq. (42).
    pub pm: StateSpace,
}

impl Blocks {
    /// The blocks of a plant and controller configuration at sample period `ts`.
    pub fn from_sections(
        plant: &PlantConfig,
        controller: &ControllerSection,
        ts: f64,
    ) -> Result<Self> {
        let (px, pz_tf) = match plant {
            PlantConfig::TwoMass(p) => p.discrete_blocks(ts)?,
            PlantConfig::Physical(p) => p.two_mass().discrete_blocks(ts)?,
            PlantConfig::TransferFunctions { px, pz } => (
                TransferFunction::new(px.num.clone(), px.den.clone(), Some(ts))?.to_ss()?,
                TransferFunction::new(pz.num.clone(), pz.den.clone(), Some(ts))?,
            ),
        };
        Self::new(ts, px, pz_tf, controller)
    }

    /// The blocks from a discrete `P_x`, `P_z` and the controller gains.
    pub fn new(
        ts: f64,
        px: StateSpace,
        pz_tf: TransferFunction,
        ctl: &ControllerSection,
    ) -> Result<Self> {
        let t = Some(ts);
        let cp = StateSpace::scalar(ctl.kpp, t);
        let cv = if ctl.kvi != 0.0 {
            // xi[k+1] = xi[k] + Ts e[k], out = K_vi (xi[k] + Ts e[k]) + K_vp e[k]
            StateSpace::new(
                DMatrix::from_element(1, 1, 1.0),
                DMatrix::from_element(1, 1, ts),
                DMatrix::from_element(1, 1, ctl.kvi),
                DMatrix::from_element(1, 1, ctl.kvp + ctl.kvi * ts),
                t,
            )?
        } else {
            StateSpace::scalar(ctl.kvp, t)
        };
        let gi = StateSpace::new(
            DMatrix::from_element(1, 1, 1.0),
            DMatrix::from_element(1, 1, ts),
            DMatrix::from_element(1, 1, 1.0),
            DMatrix::from_element(1, 1, ts),
            t,
        )?;
        let tv = cv
            .series(&px)?
            .feedback(&StateSpace::scalar(1.0, t), -1.0)?;
        let pm = tv.series(&gi)?;
        let pz = pz_tf.to_ss()?;
        Ok(Blocks {
            ts,
            px,
            pz,
            pz_tf,
            cp,
            cv,
            gi,
            pm,
        })
    }

    /// `S = 1 / (1 + C_p P_M)`: reference -> motor-side error.
    pub fn sensitivity(&self) -> Result<StateSpace> {
        StateSpace::scalar(1.0, Some(self.ts)).feedback(&self.pm.series(&self.cp)?, -1.0)
    }

    /// `T = C_p P_M S`: reference -> motor position (the position loop).
    pub fn position_loop(&self) -> Result<StateSpace> {
        self.cp
            .series(&self.pm)?
            .feedback(&StateSpace::scalar(1.0, Some(self.ts)), -1.0)
    }

    /// `P_M S`: velocity-command offset `u` -> motor position, loop closed.
    pub fn pm_s(&self) -> Result<StateSpace> {
        self.pm.feedback(&self.cp, -1.0)
    }

    /// The closed velocity loop `C_v P_x / (1 + C_v P_x)`.
    pub fn velocity_loop(&self) -> Result<StateSpace> {
        self.cv
            .series(&self.px)?
            .feedback(&StateSpace::scalar(1.0, Some(self.ts)), -1.0)
    }

    /// The position loop's -3 dB bandwidth, Hz: the lowest frequency where
    /// `|T|` falls below -3 dB. The first point below it on a log grid of
    /// 4000 steps from 1 mHz to Nyquist, then bisection between it and the
    /// grid point before.
    ///
    /// Most grid points lie far below the band edge where `|T|` is near 1;
    /// they are skipped where a bound proves them above -3 dB
    /// ([`ClearBelow`]), so the first point below is the grid's own, found
    /// in about a hundred evaluations instead of ~2900 (0.6 ms of a short
    /// `learn`, issue 21), and the result is the full scan's bit for bit.
    pub fn position_bandwidth_hz(&self) -> Result<f64> {
        let t = self.position_loop()?;
        let nyq = 0.5 / self.ts;
        let mut resp = t.siso_response_fn();
        let w_of = |f: f64| 2.0 * std::f64::consts::PI * f;
        let mut mag = |f: f64| resp(w_of(f)).norm();
        // -3 dB exactly, 10^(-3/20) (not 1/sqrt 2 = -3.01 dB).
        let lim = 10f64.powf(-3.0 / 20.0);
        let mut lo = 1e-3_f64;
        let m0 = mag(lo);
        if m0 < lim {
            return Err(Error::Model(
                "position loop has |T| < -3 dB already at 1 mHz".into(),
            ));
        }
        let steps = 4000;
        let ratio = (nyq / lo).powf(1.0 / steps as f64);
        // Where a bound proves the grid above -3 dB, up to `reach` Hz,
        // its points are skipped (only the multiplication that places the
        // grid is kept); the roots are checked at every evaluated point.
        let theta = |f: f64| w_of(f) * self.ts;
        let mut clear = ClearBelow::new(&t, lim);
        let mut reach_of = |f: f64, m: f64| {
            let ok = clear.as_mut().is_some_and(|c| c.consistent(theta(f), m));
            match clear.as_ref().filter(|_| ok) {
                Some(c) => c.reach(theta(f), m) / theta(1.0),
                None => {
                    clear = None;
                    0.0
                }
            }
        };
        let mut reach = reach_of(lo, m0);
        let mut hi = None;
        for _ in 0..steps {
            let f = lo * ratio;
            if f <= reach {
                lo = f;
                continue;
            }
            let m = mag(f);
            if m < lim {
                hi = Some(f);
                break;
            }
            reach = reach_of(f, m);
            lo = f;
        }
        let hi = hi.ok_or_else(|| Error::Model("position loop never drops below -3 dB".into()))?;
        Ok(bisect_edge(mag, lim, lo, hi))
    }

    /// Poles of the closed position loop (all must lie inside the unit circle).
    pub fn closed_loop_poles(&self) -> Result<Vec<Complex<f64>>> {
        Ok(self.position_loop()?.poles())
    }
}

/// Where `mag` falls below `lim` between `lo` (at or above) and `hi`
/// (below): 60 halvings, to the last bit of `f64`.
fn bisect_edge(mut mag: impl FnMut(f64) -> f64, lim: f64, mut lo: f64, mut hi: f64) -> f64 {
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if mag(mid) < lim {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    0.5 * (lo + hi)
}

/// A proof that `|T(e^{j theta})|` stays above a level `lim` past a point,
/// from the poles `p_i` and zeros `z_i` of `T`.
///
/// On the unit circle `log|T| = log|K| + sum log|e^{j theta} - z_i| - sum
/// log|e^{j theta} - p_i|`, and each term's slope in `theta` is at most
/// `1 / |e^{j theta} - a|`. Over `[theta_0, theta_0 + D]` the distance to
/// a root `a` shrinks by at most `D` (arc length bounds the chord), so with
/// `d_a` the distances at `theta_0` and `D <= min d_a / 4`, `log|T|` falls
/// by at most `D sum 1 / (d_a - D) <= (4/3) D sum 1/d_a`. `D` is taken so
/// that this is an eighth of the margin `log(|T(theta_0)| / lim)`: the
/// rest absorbs the roots' rounding (a root off by up to a quarter of its
/// distance still leaves the bound under half the margin) and the
/// evaluation's. The roots are checked against the evaluated `|T|` at
/// every anchor ([`Self::consistent`]); when they disagree the caller
/// evaluates every point.
struct ClearBelow {
    poles: Vec<Complex<f64>>,
    zeros: Vec<Complex<f64>>,
    /// `log |K|`, `log |T| - sum log |z - z_i| + sum log |z - p_i|` at the
    /// first anchor.
    log_gain: Option<f64>,
    lim: f64,
}

impl ClearBelow {
    /// The poles (eigenvalues of `A`) and zeros (the transfer function's
    /// numerator roots); `None` when either is not found.
    fn new(t: &crate::lti::StateSpace, lim: f64) -> Option<Self> {
        let poles = t.try_poles().ok()?;
        let zeros = TransferFunction::from_ss(t).ok()?.try_zeros().ok()?;
        let finite = |r: &Complex<f64>| r.re.is_finite() && r.im.is_finite();
        if !poles.iter().chain(&zeros).all(finite) {
            return None;
        }
        Some(ClearBelow {
            poles,
            zeros,
            log_gain: None,
            lim,
        })
    }

    /// The largest `theta` (rad per sample) up to which `|T| > lim` is
    /// proven from the anchor `theta_0` where `|T| = m`; `theta_0` itself
    /// when nothing is. The larger of two steps, each proof enough: the
    /// first-order one of the type doc, and a second-order one: with the
    /// exact slope `g_1` of `log|T|` at `theta_0` (from the roots) and each
    /// term's curvature at most `|a| / |e^{j theta} - a|^2` (`d^2/dtheta^2
    /// log|e^{j theta} - a| = Re(a z / (z - a)^2)`), over `D <= min d_a / 2`
    /// `log|T|` falls by at most `max(0, -g_1) D + 2 S D^2`, `S = sum |a| /
    /// d_a^2`; `D` makes that half the margin. Where `|T|` is flat (far
    /// below the band edge) this step is the longer by the square root.
    fn reach(&self, theta0: f64, m: f64) -> f64 {
        let margin = (m / self.lim).ln();
        // Below this the evaluation's own rounding matters: no skipping.
        if !(margin > 1e-6) {
            return theta0;
        }
        let z = Complex::from_polar(1.0, theta0);
        let (mut inv_sum, mut curv, mut slope, mut d_min) = (0.0f64, 0.0f64, 0.0f64, f64::INFINITY);
        let roots = self
            .zeros
            .iter()
            .map(|a| (a, 1.0))
            .chain(self.poles.iter().map(|a| (a, -1.0)));
        for (a, sign) in roots {
            let w = z - a;
            let d = w.norm();
            inv_sum += 1.0 / d;
            curv += a.norm() / (d * d);
            slope += sign * (Complex::<f64>::i() * z / w).re;
            d_min = d_min.min(d);
        }
        let first = (margin / (8.0 * (4.0 / 3.0) * inv_sum)).min(d_min / 4.0);
        let fall = (-slope).max(0.0);
        let second =
            (margin / (fall + (fall * fall + 4.0 * curv * margin).sqrt())).min(d_min / 2.0);
        let step = first.max(second);
        if step.is_finite() && step > 0.0 {
            theta0 + step
        } else {
            theta0
        }
    }

    /// Whether the roots describe `|T| = m` at `theta` (to 1e-6 relative,
    /// against the gain seen at the first anchor): the premise of
    /// [`Self::reach`].
    fn consistent(&mut self, theta: f64, m: f64) -> bool {
        let z = Complex::from_polar(1.0, theta);
        let num: f64 = self.zeros.iter().map(|a| (z - a).norm().ln()).sum();
        let den: f64 = self.poles.iter().map(|a| (z - a).norm().ln()).sum();
        let log_k = m.ln() - num + den;
        match self.log_gain {
            None => {
                self.log_gain = Some(log_k);
                log_k.is_finite()
            }
            Some(g) => (log_k - g).abs() < 1e-6,
        }
    }
}
