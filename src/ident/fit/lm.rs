//! The two-mass fit by Levenberg-Marquardt on the log FRF (the parameters
//! in log form, the delay as a parameter or a grid), its bounds and errors.

use super::*;

pub(super) fn to_theta(p: &TwoMassParams) -> DVector<f64> {
    DVector::from_vec(vec![
        p.m_motor.ln(),
        p.m_table.ln(),
        p.k_s.ln(),
        p.c_s.ln(),
        p.c_motor.ln(),
        p.c_table.ln(),
    ])
}

/// Delay of `P_x` in samples: the 7th entry of `theta`, when fitted.
pub(super) fn delay_of(t: &DVector<f64>) -> f64 {
    if t.len() > 6 {
        t[6]
    } else {
        0.0
    }
}

/// A pure delay `e^{-j w tau}` applied to model values at `omega`.
pub fn delayed(v: &mut [Complex<f64>], omega: &[f64], delay_s: f64) {
    if delay_s != 0.0 {
        for (x, w) in v.iter_mut().zip(omega) {
            *x *= Complex::from_polar(1.0, -w * delay_s);
        }
    }
}

/// Range of the fitted delay, samples: an advance of up to 2 samples
/// (a current sampled later than the encoder, an averaging converter) to a
/// lag of 20 (converter, bus and computation delays of a drive).
pub const DELAY_RANGE_SAMPLES: (f64, f64) = (-2.0, 20.0);

pub(super) fn from_theta(t: &DVector<f64>) -> TwoMassParams {
    TwoMassParams {
        m_motor: t[0].exp(),
        m_table: t[1].exp(),
        k_s: t[2].exp(),
        c_s: t[3].exp(),
        c_motor: t[4].exp(),
        c_table: t[5].exp(),
        delay_samples: 0,
    }
}

/// The joint log-error problem of the two-mass fit.
pub(super) struct TwoMassProblem<'a> {
    px: &'a Frf,
    pz: &'a Frf,
    w_px: Vec<f64>,
    w_pz: Vec<f64>,
    omega_px: Vec<f64>,
    omega_pz: Vec<f64>,
    ts: f64,
    theta: DVector<f64>,
    /// Box on `theta` around the start (e^±25): keeps a vanishing damping
    /// from running to `ln 0`.
    lo: DVector<f64>,
    hi: DVector<f64>,
}

impl TwoMassProblem<'_> {
    fn residuals_at(&self, theta: &DVector<f64>) -> Option<DVector<f64>> {
        let p = from_theta(theta);
        let (mut a, b) = two_mass_frf_at(&p, self.ts, &self.omega_px, &self.omega_pz).ok()?;
        delayed(&mut a, &self.omega_px, delay_of(theta) * self.ts);
        let n1 = self.px.len();
        let n2 = self.pz.len();
        let mut r = DVector::zeros(2 * (n1 + n2));
        for k in 0..n1 {
            let l = (a[k] / self.px.value[k]).ln();
            r[2 * k] = self.w_px[k] * l.re;
            r[2 * k + 1] = self.w_px[k] * l.im;
        }
        for k in 0..n2 {
            let l = (b[k] / self.pz.value[k]).ln();
            r[2 * (n1 + k)] = self.w_pz[k] * l.re;
            r[2 * (n1 + k) + 1] = self.w_pz[k] * l.im;
        }
        if r.iter().all(|v| v.is_finite()) {
            Some(r)
        } else {
            None
        }
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for TwoMassProblem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.theta = x.zip_zip_map(&self.lo, &self.hi, |v, l, h| v.clamp(l, h));
    }

    fn params(&self) -> DVector<f64> {
        self.theta.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        self.residuals_at(&self.theta)
    }

    /// Central differences in `theta` (relative steps in the parameters).
    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let h = 1e-6;
        let r0 = self.residuals()?;
        let mut j = DMatrix::zeros(r0.len(), self.theta.len());
        for i in 0..self.theta.len() {
            let mut tp = self.theta.clone();
            tp[i] += h;
            let mut tm = self.theta.clone();
            tm[i] -= h;
            let rp = self.residuals_at(&tp)?;
            let rm = self.residuals_at(&tm)?;
            j.set_column(i, &((rp - rm) / (2.0 * h)));
        }
        Some(j)
    }
}

/// The result of the two-mass fit.
#[derive(Debug, Clone)]
pub struct TwoMassFit {
    pub params: TwoMassParams,
    /// Where the optimiser started (read off the FRFs).
    pub start: TwoMassParams,
    pub px_error: FitError,
    pub pz_error: FitError,
    /// The fitted pure delay of `P_x`, s (0 when not fitted).
    pub delay_s: f64,
    /// Parameters whose optimum sits at the optimiser's box (`e^±25`
    /// around the start): the data do not determine them (see
    /// [`bound_meaning`]).
    pub at_bound: Vec<(&'static str, Bound)>,
    /// The weighted least-squares cost at the optimum.
    pub cost: f64,
    /// Model evaluations the optimiser used.
    pub evaluations: usize,
}

/// Which side of its box a parameter ended on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Bound {
    Lower,
    Upper,
}

/// The names of `theta`'s entries, as in the `[plant]` section.
pub const PARAM_NAMES: [&str; 7] = [
    "m_motor", "m_table", "k_s", "c_s", "c_motor", "c_table", "delay",
];

/// What a parameter at its bound means for the model, in plain words.
pub fn bound_meaning(name: &str, b: Bound) -> &'static str {
    match (name, b) {
        ("c_s", Bound::Lower) => "no damping in the coupling: the fit puts all damping to ground (c_motor, c_table); the resonance's damping is not the spring's",
        ("c_motor", Bound::Lower) | ("c_table", Bound::Lower) => "no viscous friction to ground on that side is visible in the band: the damping sits in the coupling",
        ("delay", _) => "the phase asks for a delay outside -2..20 samples: check the record's time alignment (tau against the encoders)",
        ("m_motor", _) | ("m_table", _) | ("k_s", _) => "a mass or the stiffness ran away: the FRFs do not show a two-mass shape in the band (units: the masses absorb the input's unit, e.g. A s^2/rad when tau is a current)",
        _ => "the data do not determine it: its value is arbitrary",
    }
}

/// Fit eq. (10)'s parameters to the measured `P_x` and `P_z` (module doc),
/// with a pure delay of `P_x` when `fit_delay`.
/// Runs from the FRF-based start and from starts with a third and three
/// times its damping, keeps the lowest cost.
pub fn fit_two_mass(px: &Frf, pz: &Frf, ts: f64) -> Result<TwoMassFit> {
    fit_two_mass_delay(px, pz, ts, false)
}

/// The whole-sample delay of `P_x` in [`DELAY_RANGE_SAMPLES`] that best
/// explains its phase, and the two-mass start read off `P_x` with that
/// delay taken out: for each `d` the start of [`initial_two_mass`] (its
/// masses and stiffness come from the magnitude, which no delay moves)
/// against `P_x e^{j w d Ts}`, scored by the weighted log error. A
/// gradient fit started at 0 sees the phase only modulo 2 pi: from
/// `|d| w Ts > pi` at the top line on, it settles on a wrong branch
/// (3 and 4 samples came back as -2 and -1.08 at 4 kHz with lines to
/// 1 kHz). On the grid, a whole sample off turns the top line by `w Ts`
/// (90 degrees at a quarter of the sample rate), so the nearest whole
/// sample wins; the optimiser then refines the fraction from there.
pub fn delay_grid(px: &Frf, ts: f64) -> Result<(i32, TwoMassParams)> {
    let omega = px.omega_rad_s();
    let mut best: Option<(f64, i32, TwoMassParams)> = None;
    let (lo, hi) = (DELAY_RANGE_SAMPLES.0 as i32, DELAY_RANGE_SAMPLES.1 as i32);
    for d in lo..=hi {
        let mut g = px.clone();
        delayed(&mut g.value, &omega, -(d as f64) * ts);
        let Ok(s) = initial_two_mass(&g, ts) else {
            continue;
        };
        let Ok((m, _)) = two_mass_frf_at(&s, ts, &omega, &[]) else {
            continue;
        };
        let c = log_cost(&g, &m);
        if c.is_finite() && best.as_ref().is_none_or(|b| c < b.0) {
            best = Some((c, d, s));
        }
    }
    match best {
        Some((_, d, s)) => Ok((d, s)),
        None => Ok((0, initial_two_mass(px, ts)?)),
    }
}

/// [`fit_two_mass`] with the delay term (`delay_s` of the result), started
/// from [`delay_grid`]'s whole sample.
pub fn fit_two_mass_delay(px: &Frf, pz: &Frf, ts: f64, fit_delay: bool) -> Result<TwoMassFit> {
    let (d0, start) = if fit_delay {
        delay_grid(px, ts)?
    } else {
        (0, initial_two_mass(px, ts)?)
    };
    let variants = [(1.0, 1.0), (1.0 / 3.0, 1.0), (3.0, 1.0), (1.0, 0.1)];
    let mut best = run_lm(px, pz, ts, &start, d0, fit_delay, &variants);
    let mut start_used = start;
    // Several starts when the first does not fit: the line grid's own
    // peaks and dips (P_z's peak is the antiresonance), judged by the same
    // weighted cost.
    let poor = |b: &Option<LmBest>| {
        b.as_ref().is_none_or(|b| {
            let (ex, ez) = lm_errors(px, pz, ts, b);
            [ex, ez].iter().any(|e| e.poor())
        })
    };
    if poor(&best) {
        for (fa, fr) in grid_pairs(&line_grid(px, pz)) {
            let Ok(s) = two_mass_start(px, ts, fa, fr) else {
                continue;
            };
            let b = run_lm(px, pz, ts, &s, d0, fit_delay, &variants[..2]);
            if let Some(b) = b {
                if best.as_ref().is_none_or(|x| b.0 < x.0) {
                    best = Some(b);
                    start_used = s;
                }
            }
        }
    }
    let start = start_used;
    let (cost, theta, evaluations, lo, hi) = best
        .ok_or_else(|| Error::Numeric("two-mass fit: the optimiser found no finite cost".into()))?;
    let (omega_px, omega_pz) = (px.omega_rad_s(), pz.omega_rad_s());
    let params = from_theta(&theta);
    let delay_s = delay_of(&theta) * ts;
    // Within 1e-3 (in log units: 0.1 %) of the box: the optimiser pressed on it.
    let at_bound = (0..theta.len())
        .filter_map(|i| {
            let tol = 1e-3;
            if theta[i] <= lo[i] + tol {
                Some((PARAM_NAMES[i], Bound::Lower))
            } else if theta[i] >= hi[i] - tol {
                Some((PARAM_NAMES[i], Bound::Upper))
            } else {
                None
            }
        })
        .collect();
    let (mut a, b) = two_mass_frf_at(&params, ts, &omega_px, &omega_pz)?;
    delayed(&mut a, &omega_px, delay_s);
    Ok(TwoMassFit {
        params,
        start,
        px_error: FitError::new(px, &a),
        pz_error: FitError::new(pz, &b),
        delay_s,
        at_bound,
        cost,
        evaluations,
    })
}

/// The optimiser's best: cost, `theta`, evaluations, box.
pub(super) type LmBest = (f64, DVector<f64>, usize, DVector<f64>, DVector<f64>);

/// Levenberg–Marquardt from `start` (and the damping `variants` of it:
/// factors on `c_s` and on `c_motor`, `c_table`), the delay from `d0`
/// samples when fitted; the lowest finite cost.
pub(super) fn run_lm(
    px: &Frf,
    pz: &Frf,
    ts: f64,
    start: &TwoMassParams,
    d0: i32,
    fit_delay: bool,
    variants: &[(f64, f64)],
) -> Option<LmBest> {
    let (omega_px, omega_pz) = (px.omega_rad_s(), pz.omega_rad_s());
    let mut best: Option<LmBest> = None;
    for &(zs, cs) in variants {
        let mut s = *start;
        s.c_s *= zs;
        s.c_motor *= cs;
        s.c_table *= cs;
        let mut theta = to_theta(&s);
        let mut lo = theta.add_scalar(-25.0);
        let mut hi = theta.add_scalar(25.0);
        if fit_delay {
            theta = theta.push(d0 as f64);
            lo = lo.push(DELAY_RANGE_SAMPLES.0);
            hi = hi.push(DELAY_RANGE_SAMPLES.1);
        }
        let problem = TwoMassProblem {
            px,
            pz,
            w_px: line_weights(px),
            w_pz: line_weights(pz),
            omega_px: omega_px.clone(),
            omega_pz: omega_pz.clone(),
            ts,
            lo,
            hi,
            theta,
        };
        let (p, report) = LevenbergMarquardt::new()
            .with_patience(200)
            .minimize(problem);
        let cost = report.objective_function;
        if cost.is_finite() && best.as_ref().is_none_or(|b| cost < b.0) {
            best = Some((
                cost,
                p.theta.clone(),
                report.number_of_evaluations,
                p.lo.clone(),
                p.hi.clone(),
            ));
        }
    }
    best
}

/// The fit errors of `P_x` and `P_z` at an optimiser's result.
pub(super) fn lm_errors(px: &Frf, pz: &Frf, ts: f64, b: &LmBest) -> (FitError, FitError) {
    let p = from_theta(&b.1);
    let (omega_px, omega_pz) = (px.omega_rad_s(), pz.omega_rad_s());
    match two_mass_frf_at(&p, ts, &omega_px, &omega_pz) {
        Ok((mut a, m)) => {
            delayed(&mut a, &omega_px, delay_of(&b.1) * ts);
            (FitError::new(px, &a), FitError::new(pz, &m))
        }
        Err(_) => {
            let bad = FitError {
                rel_rms: f64::INFINITY,
                rel_rms_coh: f64::INFINITY,
                mag_rms_db: f64::INFINITY,
                phase_rms_deg: f64::INFINITY,
            };
            (bad, bad)
        }
    }
}
