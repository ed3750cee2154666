//! The simulated machine: a two-mass ball-screw axis (eq. 10) under the
//! commercial cascade of eqs. (40)-(42), as `milc simulate` plays it.
//!
//! # The discrete loop (exactly eq. 42)
//!
//! The true axis is continuous; the controller runs at `Ts` on what the
//! encoders *measure*. At every sample `k` (time `k Ts`):
//!
//! 1. measure `y_m[k]`, `y_t[k]` (true positions, the table's through the
//!    lead error, plus noise, then quantised to the encoder step);
//! 2. position loop (eq. 40): `u_c[k] = K_pp (r[k] - y_m[k])`;
//! 3. velocity command `v_c[k] = u_c[k] + u[k]` (`u` enters at the input of
//!    `P_M`, SPEC "Units");
//! 4. measured velocity, backward difference: `v[k] = (y_m[k] - y_m[k-1]) / Ts`
//!    with `y_m[-1] = y_m[0] = r(0)` (the axis starts at rest at `r(0)`), so that
//!    `G_i = Ts z/(z-1)` is its exact inverse;
//! 5. PI velocity loop (eq. 41) with the current error included,
//!    `e_v = v_c - v`, `F[k] = K_vp e_v + K_vi (xi + Ts e_v)`, `xi += Ts e_v`;
//!    plus the friction feedforward from the reference velocity (Section
//!    5.2) and, for identification records, the excitation `x[k]`;
//! 6. hold `F[k]` over `[k Ts, (k+1) Ts)` (zero-order hold, no extra delay;
//!    with `delay_samples = d`, the `[plant]`'s plus `[simulation]`'s, the axis gets `F[k-d]` instead, `F` = 0
//!    before the start) and integrate the physics to `(k+1) Ts`.
//!
//! With every effect off ([`SimulationConfig::ideal`]) the physics between
//! samples is linear and is stepped with its exact ZOH transition
//! (`StateSpace::c2d` of [`TwoMassParams::continuous`]); the loop above is
//! then precisely the one the learning model `H_M` of eq. (27) describes,
//! which `tests/sim.rs` checks to 1e-9. Otherwise (Coulomb friction, lead
//! error) fixed-step RK4 with [`SimulationConfig::substeps`] substeps.
//!
//! # Realism ([`config`])
//!
//! Parameter mismatch of the true axis against the nominal model, smooth
//! Coulomb friction on both masses (viscous friction is eq. 10's `c_M`,
//! `c_T`), the friction feedforward, a position-dependent lead error between
//! the screw and the nut, encoder quantisation and measurement noise.
//!
//! And what a real machine has beyond the two-mass model, off by default:
//! a third mass (a fixture on the table, [`config::ExtraMode`]) on its own
//! lightly damped spring, a computation/amplifier delay of whole samples
//! between the force command and the force, and a lead error that grows
//! from trial to trial ([`Simulator::at_trial`]). The state is then
//! `[y_m, y_t, y_f, v_m, v_t, v_f]` (`y_f`: the fixture; without the extra
//! mode its rows are zero and it never moves).

pub mod config;
pub mod disturbance;
pub mod excite;
pub mod rng;
pub mod summary;

pub use config::SimulationConfig;

use nalgebra::{DMatrix, DVector};

use crate::config::AxisConfig;
use crate::error::{Error, Result};
use crate::lti::StateSpace;
use crate::plant::{ControllerSection, PlantConfig, TwoMassParams};
use rng::Gaussian;

/// What the machine recorded in one run, all at the samples `k Ts`.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    /// Measured motor position (linear equivalent), mm.
    pub y_m: Vec<f64>,
    /// Measured table position, mm.
    pub y_t: Vec<f64>,
    /// Position-loop output `K_pp (r - y_m)`, mm/s.
    pub u_c: Vec<f64>,
    /// Force command `F` as held over the sample, cmd (includes friction
    /// feedforward and excitation).
    pub tau: Vec<f64>,
}

/// A simulated axis: the true physics, the controller, the realism.
#[derive(Debug, Clone)]
pub struct Simulator {
    ts: f64,
    ctl: ControllerSection,
    /// The true axis (nominal x mismatch).
    truth: TwoMassParams,
    sim: SimulationConfig,
    /// The fixture of the extra mode, `(m_f, k_f, c_f)`; the table body is
    /// `truth.m_table - m_f`.
    fixture: Option<(f64, f64, f64)>,
    /// Exact ZOH transition of the true linear physics over one sample.
    ad: DMatrix<f64>,
    bd: DVector<f64>,
    substeps: usize,
    /// The trial index `j` (the drift of the lead error).
    trial: u32,
    /// Where the axis stands at rest before the trial, mm (default `r(0)`).
    start_mm: Option<f64>,
}

/// The number of physical states: `[y_m, y_t, y_f, v_m, v_t, v_f]`.
const NX: usize = 6;

impl Simulator {
    /// The simulated axis of a configuration. Needs the physical form of the
    /// plant (`kind = "two_mass"`): a transfer-function plant has no physics
    /// to simulate.
    pub fn new(cfg: &AxisConfig, sim: SimulationConfig, path: &std::path::Path) -> Result<Self> {
        let nominal = match &cfg.plant {
            PlantConfig::TwoMass(p) => *p,
            PlantConfig::Physical(p) => p.two_mass(),
            PlantConfig::TransferFunctions { .. } => {
                return Err(Error::config(
                    path,
                    "plant.kind",
                    "simulate needs the physical form kind = \"two_mass\" (a transfer-function plant has no physics to simulate)",
                ))
            }
        };
        let ts = cfg.ts();
        let truth = sim.mismatch.apply(&nominal);
        let fixture = sim.extra_mode.map(|x| {
            let m_f = x.share * truth.m_table;
            let w = 2.0 * std::f64::consts::PI * x.frequency_hz;
            (m_f, m_f * w * w, 2.0 * x.damping_ratio * m_f * w)
        });
        let d = physics(&truth, fixture).c2d(ts)?;
        // Friction makes the ODE stiff near zero velocity: the slope
        // F_c / v_s against the smaller mass sets a time constant that one
        // RK4 substep must resolve (|lambda h| <= 1, well inside RK4's 2.78).
        let f = &sim.friction;
        let m_body = truth.m_table - fixture.map_or(0.0, |x| x.0);
        let slope =
            (f.coulomb_motor / truth.m_motor).max(f.coulomb_table / m_body) / f.velocity_scale;
        let substeps = sim.substeps.max((slope * ts).ceil() as usize);
        Ok(Simulator {
            ts,
            ctl: cfg.controller.clone(),
            truth,
            fixture,
            ad: d.a,
            bd: d.b.column(0).into_owned(),
            substeps,
            sim,
            trial: 0,
            start_mm: None,
        })
    }

    /// The same axis in trial `j` of a learning run (`ff_NN.csv` played
    /// in `trial_NN.csv`: `j = NN`): the lead error is `1 + j
    /// growth_per_trial` times trial 0's.
    pub fn at_trial(mut self, j: u32) -> Self {
        self.trial = j;
        self
    }

    /// The same axis standing at rest at `p` mm before the trial. A machine
    /// starts a repeated motion where the part program puts it, `r_d(0)`,
    /// whatever reference `r` the learned feedforward plays from its first
    /// sample on (MILC's `r(0)` differs from `r_d(0)` by what it learned).
    pub fn starting_at(mut self, p: f64) -> Self {
        self.start_mm = Some(p);
        self
    }

    /// The undamped natural frequencies of the true axis, Hz, ascending,
    /// without the rigid-body motion: the two-mass resonance, and with an
    /// extra mode the coupled fixture mode above it. What an FRF of this
    /// machine shows as resonances of `P_x`.
    pub fn modes_hz(&self) -> Vec<f64> {
        let mut undamped = physics(&self.truth, self.fixture);
        // Without damping the eigenvalues are +-j w exactly.
        let n = NX;
        for i in n / 2..n {
            for j in n / 2..n {
                undamped.a[(i, j)] = 0.0;
            }
        }
        let eig = undamped.a.complex_eigenvalues();
        // The rigid-body (and, without the fixture, its idle) eigenvalues
        // are 0 up to rounding.
        let scale = eig.iter().map(|z| z.norm()).fold(0.0, f64::max);
        let mut w: Vec<f64> = eig
            .iter()
            .filter(|z| z.im > 1e-6 * scale)
            .map(|z| z.im / (2.0 * std::f64::consts::PI))
            .collect();
        w.sort_by(|a, b| a.total_cmp(b));
        w
    }

    /// Sample period, s.
    pub fn ts(&self) -> f64 {
        self.ts
    }

    /// The true axis's parameters (nominal x mismatch).
    pub fn truth(&self) -> &TwoMassParams {
        &self.truth
    }

    /// The lead error `delta(y_m)`, mm: where the nut is against the screw
    /// angle (in this trial, see [`Simulator::at_trial`]).
    pub fn lead_error(&self, y_m: f64) -> f64 {
        let l = &self.sim.lead_error;
        let mut d = l.slope * y_m;
        if l.amplitude != 0.0 {
            d += l.amplitude * (2.0 * std::f64::consts::PI * y_m / l.period).sin();
        }
        d * (1.0 + l.growth_per_trial * f64::from(self.trial))
    }

    /// Smooth Coulomb friction force at velocity `v`.
    fn coulomb(level: f64, v: f64, vs: f64) -> f64 {
        if level == 0.0 {
            0.0
        } else {
            level * (v / vs).tanh()
        }
    }

    /// `dx/dt` of the nonlinear axis, state `[y_m, y_t, y_f, v_m, v_t, v_f]`.
    fn deriv(&self, x: &[f64; NX], force: f64) -> [f64; NX] {
        let p = &self.truth;
        let f = &self.sim.friction;
        let spring = p.k_s * (x[0] + self.lead_error(x[0]) - x[1]) + p.c_s * (x[3] - x[4]);
        let am = (force
            - p.c_motor * x[3]
            - Self::coulomb(f.coulomb_motor, x[3], f.velocity_scale)
            - spring)
            / p.m_motor;
        let (fixture, af, m_body) = match self.fixture {
            Some((m_f, k_f, c_f)) => {
                let ff = k_f * (x[1] - x[2]) + c_f * (x[4] - x[5]);
                (ff, ff / m_f, p.m_table - m_f)
            }
            None => (0.0, 0.0, p.m_table),
        };
        let at = (spring
            - fixture
            - p.c_table * x[4]
            - Self::coulomb(f.coulomb_table, x[4], f.velocity_scale))
            / m_body;
        [x[3], x[4], x[5], am, at, af]
    }

    /// Advance the true state over one sample with `force` held.
    fn step(&self, x: &mut [f64; NX], force: f64) {
        if self.sim.is_linear() {
            let mut n = [0.0; NX];
            for (i, ni) in n.iter_mut().enumerate() {
                let mut v = self.bd[i] * force;
                for (j, xj) in x.iter().enumerate() {
                    v += self.ad[(i, j)] * xj;
                }
                *ni = v;
            }
            *x = n;
            return;
        }
        let h = self.ts / self.substeps as f64;
        for _ in 0..self.substeps {
            let k1 = self.deriv(x, force);
            let k2 = self.deriv(&add(x, &k1, h / 2.0), force);
            let k3 = self.deriv(&add(x, &k2, h / 2.0), force);
            let k4 = self.deriv(&add(x, &k3, h), force);
            for i in 0..NX {
                x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
    }

    fn quantise(v: f64, q: f64) -> f64 {
        if q > 0.0 {
            (v / q).round() * q
        } else {
            v
        }
    }

    /// Play reference `r` and velocity-command offset `u` (equal lengths),
    /// with an optional force excitation `x`, from rest at `r(0)`. `seed` seeds
    /// the noise; `progress(k)` is called every 1024 samples.
    pub fn run(
        &self,
        r: &[f64],
        u: &[f64],
        x: Option<&[f64]>,
        seed: u64,
        progress: &mut dyn FnMut(usize),
    ) -> Result<Record> {
        let n = r.len();
        if u.len() != n || x.is_some_and(|x| x.len() != n) {
            return Err(Error::Usage(format!(
                "simulate: r has {n} samples, u {}{}: they must be equally long",
                u.len(),
                x.map_or(String::new(), |x| format!(", the excitation {}", x.len()))
            )));
        }
        let ts = self.ts;
        let (kpp, kvp, kvi) = (self.ctl.kpp, self.ctl.kvp, self.ctl.kvi);
        let enc = self.sim.encoder;
        let noise = self.sim.noise;
        let fr = self.sim.friction;
        let mut rng = Gaussian::new(seed);
        // The low-frequency table disturbance from its own stream, so that
        // switching it on leaves the other noise as it was.
        let mut low_rng = Gaussian::new(seed ^ 0x9e37_79b9_7f4a_7c15);
        let table_low = if noise.table_low > 0.0 {
            disturbance::table_low(
                noise.table_low,
                noise.table_low_hz,
                noise.table_low_band_hz,
                ts,
                n,
                &mut low_rng,
            )
        } else {
            vec![]
        };
        // At rest where the trial starts (`starting_at`, else `r(0)`; a
        // machine does not start at 0): every mass there, the springs relaxed.
        let p0 = self
            .start_mm
            .unwrap_or_else(|| r.first().copied().unwrap_or(0.0));
        let mut state = [0.0f64; NX];
        state[..3].fill(p0);
        // The commands still in the computation/amplifier pipeline.
        // The plant's own delay (the model knows it) and the one only the
        // simulated machine has.
        let delay = self.sim.delay_samples + self.truth.delay_samples;
        let mut pipeline = std::collections::VecDeque::from(vec![0.0; delay]);
        let mut xi = 0.0;
        let mut prev_ym = p0;
        let mut rec = Record {
            y_m: Vec::with_capacity(n),
            y_t: Vec::with_capacity(n),
            u_c: Vec::with_capacity(n),
            tau: Vec::with_capacity(n),
        };
        for k in 0..n {
            // 1. measure
            let mut ym = state[0];
            let mut yt = state[1];
            if noise.motor > 0.0 {
                ym += noise.motor * rng.normal();
            }
            if noise.table > 0.0 {
                yt += noise.table * rng.normal();
            }
            if let Some(d) = table_low.get(k) {
                yt += d;
            }
            let ym = Self::quantise(ym, enc.motor);
            let yt = Self::quantise(yt, enc.table);
            // 2.-5. the cascade (off in open loop: the force is the excitation)
            let (uc, mut force) = if self.sim.open_loop {
                (0.0, 0.0)
            } else {
                let uc = kpp * (r[k] - ym);
                let vc = uc + u[k];
                let v = (ym - prev_ym) / ts;
                prev_ym = ym;
                let ev = vc - v;
                let f = kvp * ev + kvi * (xi + ts * ev);
                xi += ts * ev;
                (uc, f)
            };
            force += self.sim.force_offset;
            if fr.feedforward > 0.0 && !self.sim.open_loop {
                // Look-up table on the reference velocity (central difference).
                let vr = (r[(k + 1).min(n - 1)] - r[k.saturating_sub(1)]) / (2.0 * ts);
                force += fr.feedforward
                    * (Self::coulomb(fr.coulomb_motor, vr, fr.velocity_scale)
                        + Self::coulomb(fr.coulomb_table, vr, fr.velocity_scale));
            }
            if let Some(x) = x {
                force += x[k];
            }
            rec.y_m.push(ym);
            rec.y_t.push(yt);
            rec.u_c.push(uc);
            rec.tau.push(force);
            // 6. hold and integrate (what reaches the axis: the command of d samples ago)
            let applied = if delay == 0 {
                force
            } else {
                pipeline.push_back(force);
                pipeline.pop_front().unwrap_or(0.0)
            };
            self.step(&mut state, applied);
            if !state.iter().all(|v| v.is_finite()) {
                return Err(Error::Numeric(format!(
                    "the simulated axis diverged at sample {k} (t = {} s)",
                    k as f64 * ts
                )));
            }
            if k % 1024 == 1023 {
                progress(k + 1);
            }
        }
        progress(n);
        Ok(rec)
    }
}

fn add(x: &[f64; NX], d: &[f64; NX], h: f64) -> [f64; NX] {
    std::array::from_fn(|i| x[i] + h * d[i])
}

/// The true axis's linear physics in continuous time, force -> `[y_m, y_t]`,
/// state `[y_m, y_t, y_f, v_m, v_t, v_f]`: eq. (10) with, when `fixture =
/// (m_f, k_f, c_f)` is given, the fixture's mass taken from the table and
/// hung on its own spring. Without a fixture the `y_f`, `v_f` rows are zero.
fn physics(p: &TwoMassParams, fixture: Option<(f64, f64, f64)>) -> StateSpace {
    let (m_f, k_f, c_f) = fixture.unwrap_or((0.0, 0.0, 0.0));
    let m_b = p.m_table - m_f;
    let (mm, k, c, cm, ct) = (p.m_motor, p.k_s, p.c_s, p.c_motor, p.c_table);
    let mut a = DMatrix::zeros(NX, NX);
    for i in 0..3 {
        a[(i, i + 3)] = 1.0;
    }
    // Motor: -k (y_m - y_t) - c (v_m - v_t) - c_M v_m.
    a[(3, 0)] = -k / mm;
    a[(3, 1)] = k / mm;
    a[(3, 3)] = -(cm + c) / mm;
    a[(3, 4)] = c / mm;
    // Table body: the screw's spring, the guideways, the fixture's spring.
    a[(4, 0)] = k / m_b;
    a[(4, 1)] = -(k + k_f) / m_b;
    a[(4, 2)] = k_f / m_b;
    a[(4, 3)] = c / m_b;
    a[(4, 4)] = -(ct + c + c_f) / m_b;
    a[(4, 5)] = c_f / m_b;
    if m_f > 0.0 {
        a[(5, 1)] = k_f / m_f;
        a[(5, 2)] = -k_f / m_f;
        a[(5, 4)] = c_f / m_f;
        a[(5, 5)] = -c_f / m_f;
    }
    let mut b = DMatrix::zeros(NX, 1);
    b[(3, 0)] = 1.0 / mm;
    let mut c_out = DMatrix::zeros(2, NX);
    c_out[(0, 0)] = 1.0;
    c_out[(1, 1)] = 1.0;
    StateSpace::new(a, b, c_out, DMatrix::zeros(2, 1), None).expect("6-state axis")
}

/// The noise seed of a trial: the base seed mixed with the iteration index
/// (from `trial_NN.csv`), so that each iteration of a loop sees fresh noise,
/// as a machine would, yet a rerun gives the same file.
pub fn trial_seed(base: u64, iteration: Option<u32>) -> u64 {
    match iteration {
        None => base,
        Some(i) => base ^ (u64::from(i) + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
    }
}
