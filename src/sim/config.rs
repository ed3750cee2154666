//! The `[simulation]` section of an axis configuration: how the simulated
//! machine differs from the ideal linear model the learning uses.
//!
//! Realism is **on by default**: a config without `[simulation]` (such as
//! the shipped `configs/axis_x.toml`, which the SPEC fixes verbatim) gets the
//! defaults below, chosen to look like a real ball-screw axis of the paper's
//! kind (Section 5.1), not to reproduce its numbers. `ideal = true` turns
//! every effect off, which gives back exactly the linear loop of eqs.
//! (10), (40)-(42) (see `configs/axis_x_ideal.toml`).
//!
//! ```toml
//! [simulation]
//! seed = 1              # noise seed (the trial index is mixed in, see `sim`)
//! substeps = 8          # RK4 substeps per sample when the physics is nonlinear
//! ideal = false         # true: no mismatch, friction, lead error, quantisation, noise
//!
//! [simulation.mismatch] # true axis = nominal x factor (eq. 10 parameters)
//! m_motor = 1.03
//! m_table = 0.96
//! k_s = 1.05
//! c_s = 1.3
//! c_motor = 1.2
//! c_table = 1.2
//!
//! [simulation.friction] # smooth Coulomb friction F_c tanh(v / v_s), cmd
//! coulomb_motor = 0.03
//! coulomb_table = 0.02
//! velocity_scale = 0.5  # v_s, mm/s
//! feedforward = 0.9     # the paper's look-up table from the reference velocity: share of the true friction (0 = off)
//!
//! [simulation.lead_error] # nut position = y_m + a sin(2 pi y_m / p) + slope y_m
//! amplitude = 1.5e-3    # mm
//! period = 10.0         # mm (one screw pitch)
//! slope = 2.0e-5        # mm/mm (cumulative lead error, 20 um/m)
//!
//! [simulation.encoder]  # quantisation step, mm (0 = off)
//! motor = 8.276e-5      # 52 urad/pulse at 10 mm pitch: 52e-6 * 10 / (2 pi)
//! table = 2.5e-4        # 0.25 um linear scale
//!
//! [simulation.noise]    # white Gaussian measurement noise, standard deviation, mm
//! motor = 2.0e-5
//! table = 5.0e-5
//! table_low = 0.0       # trial-varying table disturbance, RMS mm (0 = off)
//! table_low_hz = 10.0   # its first-order low-pass corner, Hz
//! # table_low_band_hz = [1.0, 30.0]  # instead: band-limited to [lo, hi] Hz
//! ```
//!
//! Three effects the learning model does not know, off by default (see
//! `configs/axis_x_flexible.toml`):
//!
//! ```toml
//! [simulation]
//! delay_samples = 1     # computation/amplifier delay of the force command, whole samples
//!
//! [simulation.extra_mode] # a share of the table mass on a lightly damped spring (a fixture)
//! share = 0.15          # of the true table mass; the table encoder reads the rest (the table body)
//! frequency_hz = 300.0  # sqrt(k_f / m_f) / 2 pi: the fixture ringing on a table held still
//! damping_ratio = 0.03
//!
//! [simulation.lead_error]
//! growth_per_trial = 0.02 # trial j plays (1 + j growth) times the lead error (a warming screw)
//! ```
//!
//! An open-loop identification run (a stage driven by its force command
//! alone, as a lab identifies it before any loop is tuned), off by default:
//!
//! ```toml
//! [simulation]
//! open_loop = true      # the cascade is off: the force is the excitation (+ force_offset)
//! force_offset = 0.002  # a constant force-command offset, cmd (an amplifier's offset): the stage drifts
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::config::AxisConfig;
use crate::error::{Error, Result};
use crate::plant::TwoMassParams;

/// Motor encoder step: 52 urad per pulse on a 10 mm pitch screw, in mm (Section 5.1).
pub const MOTOR_ENCODER_MM: f64 = 52e-6 * 10.0 / (2.0 * std::f64::consts::PI);
/// Linear scale step: 0.25 um, in mm (Section 5.1).
pub const TABLE_ENCODER_MM: f64 = 2.5e-4;

/// The whole `[simulation]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimulationConfig {
    /// Base seed of the measurement noise.
    pub seed: u64,
    /// RK4 substeps per sample (raised automatically when friction is stiff).
    pub substeps: usize,
    /// Turn every effect off: the exact linear loop.
    pub ideal: bool,
    /// Computation and amplifier delay: the force computed at sample `k`
    /// acts on the axis over `[(k+d) Ts, (k+d+1) Ts)`. A delay the learning
    /// model lacks turns its phase by `-d w Ts`.
    pub delay_samples: usize,
    /// The cascade switched off: the force command is the excitation
    /// `x` plus [`SimulationConfig::force_offset`] (no position or
    /// velocity loop, no friction feedforward). Open loop, nothing holds
    /// the axis: a force offset or friction makes it drift.
    pub open_loop: bool,
    /// A constant added to the force command, cmd: the offset of an
    /// amplifier or a DAC. In closed loop the velocity integrator takes
    /// it out; in open loop it accelerates the axis until viscous friction
    /// balances it (a drift of `force_offset / (c_M + c_T)` mm/s).
    pub force_offset: f64,
    /// A mode the two-mass model lacks (absent: none).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub extra_mode: Option<ExtraMode>,
    pub mismatch: Mismatch,
    pub friction: Friction,
    pub lead_error: LeadError,
    pub encoder: Encoder,
    pub noise: Noise,
}

/// Relative factors: the true axis's eq. (10) parameters over the nominal ones.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Mismatch {
    pub m_motor: f64,
    pub m_table: f64,
    pub k_s: f64,
    pub c_s: f64,
    pub c_motor: f64,
    pub c_table: f64,
}

/// Coulomb friction on each mass, smoothed by `tanh(v / velocity_scale)`
/// (the viscous part is eq. 10's `c_motor`, `c_table`, times the mismatch).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Friction {
    /// Coulomb level on the motor side (bearings, nut), cmd.
    pub coulomb_motor: f64,
    /// Coulomb level on the table side (guideways), cmd.
    pub coulomb_table: f64,
    /// Velocity below which friction is smoothed to zero, mm/s.
    pub velocity_scale: f64,
    /// Friction feedforward from the reference velocity (the paper's
    /// look-up table, Section 5.2), as a share of the true friction; 0 = off.
    pub feedforward: f64,
}

/// The ball screw's lead error: the nut (and with it the spring's motor-side
/// end) sits at `y_m + g_j (amplitude sin(2 pi y_m / period) + slope y_m)`,
/// `g_j = 1 + growth_per_trial j` in trial `j`: a repeating disturbance that
/// drifts from trial to trial (a screw warming up grows in length, and its
/// error with it), so that the error learned in trial `j` is not quite the
/// one met in trial `j + 1`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LeadError {
    pub amplitude: f64,
    pub period: f64,
    pub slope: f64,
    /// Relative growth per trial (0 = the same lead error in every trial).
    pub growth_per_trial: f64,
}

/// A mode beyond the two-mass model: a share of the table's mass (a
/// fixture, a workpiece, a tool carriage) hangs on a spring `k_f` with
/// damper `c_f` on the table body. The table encoder reads the table body.
/// At low frequency the two move together and the axis is the two-mass one
/// of the same total mass; near the fixture's frequency the table body is
/// shaken by it, with a phase the learning model does not predict.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExtraMode {
    /// Share of the true table mass on the spring, `m_f = share m_T`
    /// (0 < share < 1); the table body keeps `(1 - share) m_T`.
    pub share: f64,
    /// `sqrt(k_f / m_f) / 2 pi`, Hz: the fixture's frequency on a table
    /// held still. On the free axis the mode sits a little higher (the
    /// table body moves against it): [`crate::sim::Simulator::modes_hz`].
    pub frequency_hz: f64,
    /// `c_f / (2 sqrt(k_f m_f))`.
    pub damping_ratio: f64,
}

/// Encoder quantisation steps, mm; 0 turns it off.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Encoder {
    pub motor: f64,
    pub table: f64,
}

/// Measurement noise standard deviations, mm; 0 turns it off.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Noise {
    pub motor: f64,
    pub table: f64,
    /// A low-frequency disturbance in the table's measured position, RMS
    /// mm, new in every trial: floor vibration, a neighbour machine,
    /// thermal drift between the table encoder's scale and the spindle.
    /// The loop closes on the motor encoder and does not see it; it is a
    /// non-repeating error learning must not take up. 0: off.
    pub table_low: f64,
    /// Its corner frequency, Hz: white noise through a first-order low-pass
    /// (flat from DC: a drift as much as a vibration).
    pub table_low_hz: f64,
    /// Instead of `table_low_hz`: the band `[lo, hi]` Hz the disturbance
    /// lies in (second-order Butterworth high-pass at `lo` and low-pass at
    /// `hi`, scaled to RMS `table_low`): floor vibration and a neighbour
    /// machine from 1 to 30 Hz, with no DC drift.
    pub table_low_band_hz: Option<[f64; 2]>,
}

impl Default for SimulationConfig {
    fn default() -> Self {
        SimulationConfig {
            seed: 1,
            substeps: 8,
            ideal: false,
            delay_samples: 0,
            open_loop: false,
            force_offset: 0.0,
            extra_mode: None,
            mismatch: Mismatch::default(),
            friction: Friction::default(),
            lead_error: LeadError::default(),
            encoder: Encoder::default(),
            noise: Noise::default(),
        }
    }
}

impl Default for Mismatch {
    /// A model identified to within a few per cent (masses, stiffness) and
    /// a few tens of per cent (damping), as FRF fits usually are.
    fn default() -> Self {
        Mismatch {
            m_motor: 1.03,
            m_table: 0.96,
            k_s: 1.05,
            c_s: 1.3,
            c_motor: 1.2,
            c_table: 1.2,
        }
    }
}

impl Mismatch {
    /// No mismatch.
    pub const NONE: Mismatch = Mismatch {
        m_motor: 1.0,
        m_table: 1.0,
        k_s: 1.0,
        c_s: 1.0,
        c_motor: 1.0,
        c_table: 1.0,
    };

    /// The true axis's parameters.
    pub fn apply(&self, p: &TwoMassParams) -> TwoMassParams {
        TwoMassParams {
            m_motor: p.m_motor * self.m_motor,
            m_table: p.m_table * self.m_table,
            k_s: p.k_s * self.k_s,
            c_s: p.c_s * self.c_s,
            c_motor: p.c_motor * self.c_motor,
            c_table: p.c_table * self.c_table,
            delay_samples: p.delay_samples,
        }
    }
}

impl Default for Friction {
    /// About 1 % of the force a 0.5 g move takes on the shipped axis (2.5e-4 cmd s^2/mm x 5e3 mm/s^2 = 1.25 cmd).
    fn default() -> Self {
        Friction {
            coulomb_motor: 0.03,
            coulomb_table: 0.02,
            velocity_scale: 0.5,
            feedforward: 0.9,
        }
    }
}

impl Default for LeadError {
    /// A few um per pitch and 20 um/m cumulative: a ground screw of accuracy class 3-5.
    fn default() -> Self {
        LeadError {
            amplitude: 1.5e-3,
            period: 10.0,
            slope: 2.0e-5,
            growth_per_trial: 0.0,
        }
    }
}

impl Default for Encoder {
    /// The paper's encoders (Section 5.1).
    fn default() -> Self {
        Encoder {
            motor: MOTOR_ENCODER_MM,
            table: TABLE_ENCODER_MM,
        }
    }
}

impl Default for Noise {
    /// Small against the quantisation steps: electrical noise on the interpolated signals.
    fn default() -> Self {
        Noise {
            motor: 2.0e-5,
            table: 5.0e-5,
            table_low: 0.0,
            table_low_hz: 10.0,
            table_low_band_hz: None,
        }
    }
}

impl SimulationConfig {
    /// Every effect off: the simulated loop is then exactly the linear loop
    /// the learning model describes (the linear-consistency test).
    pub fn ideal() -> Self {
        SimulationConfig {
            seed: 1,
            substeps: 8,
            ideal: true,
            delay_samples: 0,
            open_loop: false,
            force_offset: 0.0,
            extra_mode: None,
            mismatch: Mismatch::NONE,
            friction: Friction {
                coulomb_motor: 0.0,
                coulomb_table: 0.0,
                velocity_scale: 0.5,
                feedforward: 0.0,
            },
            lead_error: LeadError {
                amplitude: 0.0,
                period: 10.0,
                slope: 0.0,
                growth_per_trial: 0.0,
            },
            encoder: Encoder {
                motor: 0.0,
                table: 0.0,
            },
            noise: Noise {
                motor: 0.0,
                table: 0.0,
                table_low: 0.0,
                table_low_hz: 10.0,
                table_low_band_hz: None,
            },
        }
    }

    /// The section of `cfg` (defaults when absent), checked. `path` names
    /// the config file in messages.
    pub fn from_axis(cfg: &AxisConfig, path: &Path) -> Result<Self> {
        let sim = match &cfg.simulation {
            None => SimulationConfig::default(),
            Some(t) => Self::from_table(t, path)?,
        };
        sim.check(path)?;
        let nyquist = 0.5 * cfg.axis.sample_rate_hz;
        if let Some([_, hi]) = sim
            .noise
            .table_low_band_hz
            .filter(|b| b[1] >= 0.9 * nyquist)
        {
            return Err(Error::config(
                path,
                "simulation.noise.table_low_band_hz",
                format!(
                    "its upper edge {hi} Hz must lie below 0.9 x Nyquist = {:.0} Hz",
                    0.9 * nyquist
                ),
            ));
        }
        Ok(sim)
    }

    /// Parse a `[simulation]` table (unknown keys are errors that name them).
    pub fn from_table(t: &toml::Table, path: &Path) -> Result<Self> {
        check_keys(t, path)?;
        let sim: SimulationConfig =
            toml::Value::Table(t.clone())
                .try_into()
                .map_err(|e: toml::de::Error| {
                    Error::config(path, "simulation", e.message().trim().to_string())
                })?;
        Ok(if sim.ideal {
            SimulationConfig {
                seed: sim.seed,
                substeps: sim.substeps,
                open_loop: sim.open_loop,
                force_offset: sim.force_offset,
                ..SimulationConfig::ideal()
            }
        } else {
            sim
        })
    }

    /// True when the physics between samples is linear (no friction, no
    /// lead error), so that the exact ZOH transition can be used (the delay
    /// and the extra mode are linear).
    pub fn is_linear(&self) -> bool {
        self.friction.coulomb_motor == 0.0
            && self.friction.coulomb_table == 0.0
            && self.lead_error.amplitude == 0.0
            && self.lead_error.slope == 0.0
    }

    /// Values that make no physical sense, by key.
    pub fn check(&self, path: &Path) -> Result<()> {
        let pos = |key: &str, v: f64| -> Result<()> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::config(
                    path,
                    format!("simulation.{key}"),
                    format!("must be a positive finite number, found {v}"),
                ))
            }
        };
        let nonneg = |key: &str, v: f64| -> Result<()> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(Error::config(
                    path,
                    format!("simulation.{key}"),
                    format!("must be a finite number >= 0, found {v}"),
                ))
            }
        };
        let m = &self.mismatch;
        for (k, v) in [
            ("mismatch.m_motor", m.m_motor),
            ("mismatch.m_table", m.m_table),
            ("mismatch.k_s", m.k_s),
        ] {
            pos(k, v)?;
        }
        for (k, v) in [
            ("mismatch.c_s", m.c_s),
            ("mismatch.c_motor", m.c_motor),
            ("mismatch.c_table", m.c_table),
        ] {
            nonneg(k, v)?;
        }
        let f = &self.friction;
        nonneg("friction.coulomb_motor", f.coulomb_motor)?;
        nonneg("friction.coulomb_table", f.coulomb_table)?;
        pos("friction.velocity_scale", f.velocity_scale)?;
        if !(f.feedforward.is_finite() && (0.0..=2.0).contains(&f.feedforward)) {
            return Err(Error::config(
                path,
                "simulation.friction.feedforward",
                format!(
                    "must be a share of the true friction between 0 and 2, found {}",
                    f.feedforward
                ),
            ));
        }
        let l = &self.lead_error;
        nonneg("lead_error.amplitude", l.amplitude)?;
        pos("lead_error.period", l.period)?;
        if !l.slope.is_finite() || l.slope.abs() >= 0.01 {
            return Err(Error::config(
                path,
                "simulation.lead_error.slope",
                format!(
                    "must be a small finite ratio (|slope| < 0.01), found {}",
                    l.slope
                ),
            ));
        }
        if !(l.growth_per_trial.is_finite() && (0.0..=1.0).contains(&l.growth_per_trial)) {
            return Err(Error::config(
                path,
                "simulation.lead_error.growth_per_trial",
                format!(
                    "must be a share between 0 and 1 per trial, found {}",
                    l.growth_per_trial
                ),
            ));
        }
        if !self.force_offset.is_finite() {
            return Err(Error::config(
                path,
                "simulation.force_offset",
                format!("must be a finite number, cmd, found {}", self.force_offset),
            ));
        }
        if self.delay_samples > 1000 {
            return Err(Error::config(
                path,
                "simulation.delay_samples",
                format!(
                    "must be a whole number of samples between 0 and 1000, found {}",
                    self.delay_samples
                ),
            ));
        }
        if let Some(x) = &self.extra_mode {
            if !(x.share.is_finite() && x.share > 0.0 && x.share < 1.0) {
                return Err(Error::config(
                    path,
                    "simulation.extra_mode.share",
                    format!(
                        "must be a share of the table mass, 0 < share < 1, found {}",
                        x.share
                    ),
                ));
            }
            pos("extra_mode.frequency_hz", x.frequency_hz)?;
            if !(x.damping_ratio.is_finite() && (0.0..=2.0).contains(&x.damping_ratio)) {
                return Err(Error::config(
                    path,
                    "simulation.extra_mode.damping_ratio",
                    format!(
                        "must be a damping ratio between 0 and 2, found {}",
                        x.damping_ratio
                    ),
                ));
            }
        }
        nonneg("encoder.motor", self.encoder.motor)?;
        nonneg("encoder.table", self.encoder.table)?;
        nonneg("noise.motor", self.noise.motor)?;
        nonneg("noise.table", self.noise.table)?;
        nonneg("noise.table_low", self.noise.table_low)?;
        if !(self.noise.table_low_hz > 0.0 && self.noise.table_low_hz.is_finite()) {
            return Err(Error::config(
                path,
                "simulation.noise.table_low_hz",
                "must be a positive frequency, Hz",
            ));
        }
        if let Some([lo, hi]) = self.noise.table_low_band_hz {
            if !(lo > 0.0 && lo < hi && hi.is_finite()) {
                return Err(Error::config(
                    path,
                    "simulation.noise.table_low_band_hz",
                    format!("must be [lo, hi] Hz with 0 < lo < hi, found [{lo}, {hi}]"),
                ));
            }
        }
        if self.substeps == 0 || self.substeps > 10_000 {
            return Err(Error::config(
                path,
                "simulation.substeps",
                format!("must be between 1 and 10000, found {}", self.substeps),
            ));
        }
        Ok(())
    }
}

/// Unknown keys, named with their full path (`simulation.friction.colomb`),
/// before serde's message (which does not know the section).
fn check_keys(t: &toml::Table, path: &Path) -> Result<()> {
    const TOP: &[&str] = &[
        "seed",
        "substeps",
        "ideal",
        "delay_samples",
        "open_loop",
        "force_offset",
        "extra_mode",
        "mismatch",
        "friction",
        "lead_error",
        "encoder",
        "noise",
    ];
    const SUB: &[(&str, &[&str])] = &[
        (
            "mismatch",
            &["m_motor", "m_table", "k_s", "c_s", "c_motor", "c_table"],
        ),
        (
            "friction",
            &[
                "coulomb_motor",
                "coulomb_table",
                "velocity_scale",
                "feedforward",
            ],
        ),
        (
            "lead_error",
            &["amplitude", "period", "slope", "growth_per_trial"],
        ),
        ("extra_mode", &["share", "frequency_hz", "damping_ratio"]),
        ("encoder", &["motor", "table"]),
        (
            "noise",
            &[
                "motor",
                "table",
                "table_low",
                "table_low_hz",
                "table_low_band_hz",
            ],
        ),
    ];
    for (k, v) in t {
        if !TOP.contains(&k.as_str()) {
            return Err(Error::config(
                path,
                format!("simulation.{k}"),
                format!("unknown key; expected one of {}", TOP.join(", ")),
            ));
        }
        if let Some((_, keys)) = SUB.iter().find(|(s, _)| s == k) {
            let sub = v.as_table().ok_or_else(|| {
                Error::config(
                    path,
                    format!("simulation.{k}"),
                    "must be a table, e.g. [simulation.".to_string() + k + "]",
                )
            })?;
            for sk in sub.keys() {
                if !keys.contains(&sk.as_str()) {
                    return Err(Error::config(
                        path,
                        format!("simulation.{k}.{sk}"),
                        format!("unknown key; expected one of {}", keys.join(", ")),
                    ));
                }
            }
        }
    }
    Ok(())
}
