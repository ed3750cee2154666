//! The plant and controller sections of the axis configuration
//! (SPEC "Axis configuration (TOML)"): their types and the checks a type
//! cannot express, beside the physics that uses them.
//!
//! Besides signs, every number must lie in a sane range ([`PARAM_MAX`],
//! [`PARAM_MIN`]), and the two-mass modes must be representable at the
//! sample rate ([`MAX_RATE_TS`]): absurd values (a mass of 1e-300, a
//! stiffness of 1e300) are unit errors, and would overflow the
//! discretisation into infinities on which the eigenvalue routines never
//! converge.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{num, Error, Result};

/// stiffness, damping, transfer-function coefficients), in the config's units.
pub const PARAM_MAX: f64 = 1e9;
/// Smallest value of a parameter that must be positive (gains, masses, stiffness).
pub const PARAM_MIN: f64 = 1e-15;
/// Largest two-mass mode rate (resonance, damping) times `Ts`.
pub const MAX_RATE_TS: f64 = 1e3;
/// Most coefficients of a transfer function.
pub const MAX_TF_LEN: usize = 32;

/// The commercial controller of eqs. (40)-(41): `C_p = kpp`,
/// `C_v(z) = kvp + kvi Ts z/(z-1)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSection {
    /// Position loop gain, 1/s.
    pub kpp: f64,
    /// Velocity loop proportional gain, cmd/(mm/s).
    pub kvp: f64,
    /// Velocity loop integral gain, cmd/mm.
    pub kvi: f64,
}

/// The plant, in one of three forms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum PlantConfig {
    /// Physical two-mass parameters of eq. (10), discretised by ZOH.
    TwoMass(TwoMassParams),
    /// A ball-screw drive from its datasheet (SI units), converted to the
    /// two-mass values in cmd units ([`PhysicalParams::two_mass`]).
    Physical(PhysicalParams),
    /// Discrete transfer functions in descending powers of z.
    TransferFunctions {
        /// Force command -> backward-difference motor velocity.
        px: TfConfig,
        /// Sampled motor position -> sampled table position.
        pz: TfConfig,
    },
}

/// Eq. (10): masses in cmd s^2/mm, stiffness in cmd/mm, damping in cmd s/mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TwoMassParams {
    pub m_motor: f64,
    pub m_table: f64,
    pub k_s: f64,
    pub c_s: f64,
    pub c_motor: f64,
    pub c_table: f64,
    /// Whole samples between the force command and the force acting on the
    /// axis (converter, bus and computation delays): `P_x` gets a factor
    /// `z^-d` (`P_z = G_t / G_m` does not change: the delay cancels). The
    /// model, the learning and the simulator all carry it. Default 0;
    /// `milc identify` writes what it fitted.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub delay_samples: usize,
}

fn is_zero(v: &usize) -> bool {
    *v == 0
}

/// Largest `delay_samples` of a two-mass plant: each sample is a state of
/// the learning model; a drive's delays are a few to twenty samples.
pub const MAX_DELAY_SAMPLES: usize = 1000;

/// `[plant] kind = "physical"`: a rotary motor driving a ball screw, the
/// table on the nut, in the units of a datasheet. The two masses of eq.
/// (10) are the motor side (rotor and screw inertia, reflected through the
/// lead) and the table; the spring is the axial stiffness of screw, nut and
/// bearings in series; positions are the table's travel in mm and the
/// force is in the drive's command units (cmd, e.g. A of torque current).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhysicalParams {
    /// Table (with workpiece and fixture) moved by the nut, kg.
    pub table_mass_kg: f64,
    /// Motor rotor inertia, kg m^2.
    pub rotor_inertia_kg_m2: f64,
    /// Screw (and coupling) inertia, kg m^2, counted on the motor side.
    pub screw_inertia_kg_m2: f64,
    /// Screw lead: table travel per motor revolution, mm.
    pub screw_lead_mm: f64,
    /// Axial stiffness between motor and table (screw, nut, bearings in series), N/um.
    pub axial_stiffness_n_per_um: f64,
    /// Damping of that spring, N s/m.
    #[serde(default)]
    pub axial_damping_n_s_per_m: f64,
    /// Viscous friction of motor and screw bearings, N m s/rad.
    #[serde(default)]
    pub motor_damping_n_m_s_per_rad: f64,
    /// Viscous friction of the table's guides, N s/m.
    #[serde(default)]
    pub table_damping_n_s_per_m: f64,
    /// Motor torque per unit of the drive's command, N m per cmd (the
    /// torque constant in N m/A when the command is a current in A).
    pub torque_constant_n_m_per_cmd: f64,
    /// The force path's delay in whole samples, as in the two-mass form.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub delay_samples: usize,
}

impl PhysicalParams {
    /// Reflection of rotation into table travel: `2 pi / lead`, rad/m.
    fn rad_per_m(&self) -> f64 {
        2.0 * std::f64::consts::PI / (self.screw_lead_mm * 1e-3)
    }

    /// The force one cmd gives at the nut, N: `k_T 2 pi / lead`.
    pub fn newton_per_cmd(&self) -> f64 {
        self.torque_constant_n_m_per_cmd * self.rad_per_m()
    }

    /// Eq. (10)'s values in cmd units. With `g` = N per cmd and 1 mm =
    /// 1e-3 m: a mass `m` kg (`F = m a`, `a` in mm/s^2) is `m / (1000 g)`
    /// cmd s^2/mm; an inertia `J` is the mass `J (2 pi / lead)^2`; a
    /// stiffness `k` N/um (= 1e6 N/m) is `1000 k / g` cmd/mm; a damping `c`
    /// N s/m is `c / (1000 g)` cmd s/mm and a rotary one `b (2 pi/lead)^2`
    /// N s/m.
    pub fn two_mass(&self) -> TwoMassParams {
        let g = self.newton_per_cmd();
        let w2 = self.rad_per_m().powi(2);
        let per_cmd = |newton_units: f64| newton_units / (1e3 * g);
        TwoMassParams {
            m_motor: per_cmd((self.rotor_inertia_kg_m2 + self.screw_inertia_kg_m2) * w2),
            m_table: per_cmd(self.table_mass_kg),
            k_s: 1e3 * self.axial_stiffness_n_per_um / g,
            c_s: per_cmd(self.axial_damping_n_s_per_m),
            c_motor: per_cmd(self.motor_damping_n_m_s_per_rad * w2),
            c_table: per_cmd(self.table_damping_n_s_per_m),
            delay_samples: self.delay_samples,
        }
    }

    /// The inverse of [`two_mass`](Self::two_mass): two-mass values `t` in
    /// cmd units (an identification's) in this plant's physical form, with
    /// the lead and torque constant of `self` (the datasheet's conversion)
    /// and the motor-side inertia split between rotor and screw as in
    /// `self`. What `identify` writes for a config given physically.
    pub fn with_two_mass(&self, t: &TwoMassParams) -> PhysicalParams {
        let g = self.newton_per_cmd();
        let w2 = self.rad_per_m().powi(2);
        let newton = |per_cmd: f64| per_cmd * 1e3 * g;
        let inertia = newton(t.m_motor) / w2;
        let total = self.rotor_inertia_kg_m2 + self.screw_inertia_kg_m2;
        let rotor_share = if total > 0.0 {
            self.rotor_inertia_kg_m2 / total
        } else {
            1.0
        };
        PhysicalParams {
            table_mass_kg: newton(t.m_table),
            rotor_inertia_kg_m2: inertia * rotor_share,
            screw_inertia_kg_m2: inertia * (1.0 - rotor_share),
            axial_stiffness_n_per_um: t.k_s * g / 1e3,
            axial_damping_n_s_per_m: newton(t.c_s),
            motor_damping_n_m_s_per_rad: newton(t.c_motor) / w2,
            table_damping_n_s_per_m: newton(t.c_table),
            delay_samples: t.delay_samples,
            ..*self
        }
    }

    /// Positive masses, lead, stiffness and torque constant (an inertia may
    /// be 0, not both), dampings >= 0, each within [`PARAM_MAX`].
    pub fn check(&self, path: &Path) -> Result<()> {
        let pos = |key: &str, v: f64| in_range(path, key, v, PARAM_MIN);
        let nonneg = |key: &str, v: f64| in_range(path, key, v, 0.0);
        pos("plant.table_mass_kg", self.table_mass_kg)?;
        nonneg("plant.rotor_inertia_kg_m2", self.rotor_inertia_kg_m2)?;
        nonneg("plant.screw_inertia_kg_m2", self.screw_inertia_kg_m2)?;
        pos(
            "plant.rotor_inertia_kg_m2",
            self.rotor_inertia_kg_m2 + self.screw_inertia_kg_m2,
        )?;
        pos("plant.screw_lead_mm", self.screw_lead_mm)?;
        pos(
            "plant.axial_stiffness_n_per_um",
            self.axial_stiffness_n_per_um,
        )?;
        nonneg(
            "plant.axial_damping_n_s_per_m",
            self.axial_damping_n_s_per_m,
        )?;
        nonneg(
            "plant.motor_damping_n_m_s_per_rad",
            self.motor_damping_n_m_s_per_rad,
        )?;
        nonneg(
            "plant.table_damping_n_s_per_m",
            self.table_damping_n_s_per_m,
        )?;
        pos(
            "plant.torque_constant_n_m_per_cmd",
            self.torque_constant_n_m_per_cmd,
        )
    }
}

impl PlantConfig {
    /// A fitted plant in the form of `like` (a config's `[plant]`): a
    /// two-mass fit becomes physical when `like` is physical (its lead,
    /// torque constant and inertia split converting back); otherwise as
    /// fitted.
    pub fn in_form_of(&self, like: &PlantConfig) -> PlantConfig {
        match (self, like) {
            (PlantConfig::TwoMass(t), PlantConfig::Physical(p)) => {
                PlantConfig::Physical(p.with_two_mass(t))
            }
            _ => self.clone(),
        }
    }

    /// The two-mass values of eq. (10) in cmd units, when the plant is
    /// given physically (as such, or from a datasheet).
    pub fn two_mass(&self) -> Option<TwoMassParams> {
        match self {
            PlantConfig::TwoMass(p) => Some(*p),
            PlantConfig::Physical(p) => Some(p.two_mass()),
            PlantConfig::TransferFunctions { .. } => None,
        }
    }
}

/// A discrete transfer function, coefficients in descending powers of z.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TfConfig {
    pub num: Vec<f64>,
    pub den: Vec<f64>,
}

/// `v` is a finite number in `[lo, PARAM_MAX]`, else a config error at `key`.
fn in_range(path: &Path, key: &str, v: f64, lo: f64) -> Result<()> {
    if v.is_finite() && v >= lo && v <= PARAM_MAX {
        return Ok(());
    }
    let what = if lo > 0.0 {
        format!("a positive finite number between {PARAM_MIN:e} and {PARAM_MAX:e}")
    } else {
        format!("a finite number >= 0 and <= {PARAM_MAX:e}")
    };
    Err(Error::config(
        path,
        key,
        format!("must be {what}, found {}; check its units", num(v)),
    ))
}

impl ControllerSection {
    /// Positive gains (`kvi` may be 0: a P velocity loop).
    pub fn check(&self, path: &Path) -> Result<()> {
        in_range(path, "controller.kpp", self.kpp, PARAM_MIN)?;
        in_range(path, "controller.kvp", self.kvp, PARAM_MIN)?;
        in_range(path, "controller.kvi", self.kvi, 0.0)
    }
}

impl PlantConfig {
    /// Physical ranges of the two-mass parameters at sample period `ts`, or
    /// well-formed transfer functions.
    pub fn check(&self, path: &Path, ts: f64) -> Result<()> {
        let pos = |key: &str, v: f64| in_range(path, key, v, PARAM_MIN);
        let nonneg = |key: &str, v: f64| in_range(path, key, v, 0.0);
        match self {
            PlantConfig::Physical(ph) => {
                ph.check(path)?;
                // The derived values must make a drive at this rate too
                // (the keys named are the derived ones: the message says so).
                PlantConfig::TwoMass(ph.two_mass())
                    .check(path, ts)
                    .map_err(|e| match e {
                        Error::Config { .. } => Error::config(
                            path,
                            "plant",
                            format!("the two-mass values derived from the physical ones: {e}"),
                        ),
                        e => e,
                    })?;
            }
            PlantConfig::TwoMass(p) => {
                pos("plant.m_motor", p.m_motor)?;
                pos("plant.m_table", p.m_table)?;
                pos("plant.k_s", p.k_s)?;
                nonneg("plant.c_s", p.c_s)?;
                nonneg("plant.c_motor", p.c_motor)?;
                nonneg("plant.c_table", p.c_table)?;
                if p.delay_samples > MAX_DELAY_SAMPLES {
                    return Err(Error::config(
                        path,
                        "plant.delay_samples",
                        format!(
                            "must be at most {MAX_DELAY_SAMPLES} samples, found {}",
                            p.delay_samples
                        ),
                    ));
                }
                let w_res = (p.k_s * (p.m_motor + p.m_table) / (p.m_motor * p.m_table)).sqrt();
                let rates = [
                    (
                        "plant.k_s",
                        w_res,
                        "the resonance sqrt(k_s (m_motor + m_table) / (m_motor m_table))",
                    ),
                    (
                        "plant.c_s",
                        (p.c_s + p.c_motor) / p.m_motor,
                        "the motor-side damping rate (c_s + c_motor) / m_motor",
                    ),
                    (
                        "plant.c_s",
                        (p.c_s + p.c_table) / p.m_table,
                        "the table-side damping rate (c_s + c_table) / m_table",
                    ),
                ];
                for (key, r, what) in rates {
                    if r.is_nan() || r * ts > MAX_RATE_TS {
                        return Err(Error::config(
                            path,
                            key,
                            format!(
                                "{what} is {r:e} 1/s, {:e} times the sample rate: no drive samples that; check the units of the masses (cmd s^2/mm), k_s (cmd/mm) and the dampings (cmd s/mm)",
                                r * ts
                            ),
                        ));
                    }
                }
            }
            PlantConfig::TransferFunctions { px, pz } => {
                for (key, tf) in [("plant.px", px), ("plant.pz", pz)] {
                    if tf.den.is_empty() || tf.num.is_empty() {
                        return Err(Error::config(path, key, "num and den must not be empty"));
                    }
                    if tf.num.len() > MAX_TF_LEN || tf.den.len() > MAX_TF_LEN {
                        return Err(Error::config(
                            path,
                            key,
                            format!(
                                "at most {MAX_TF_LEN} coefficients (degree {}) are supported",
                                MAX_TF_LEN - 1
                            ),
                        ));
                    }
                    if tf
                        .num
                        .iter()
                        .chain(&tf.den)
                        .any(|v| !(v.is_finite() && v.abs() <= PARAM_MAX))
                    {
                        return Err(Error::config(
                            path,
                            key,
                            format!(
                                "coefficients must be finite numbers of magnitude <= {PARAM_MAX:e}"
                            ),
                        ));
                    }
                    if tf.den[0] == 0.0 {
                        return Err(Error::config(
                            path,
                            key,
                            "leading den coefficient must not be 0",
                        ));
                    }
                    let lead = tf
                        .num
                        .iter()
                        .position(|&v| v != 0.0)
                        .unwrap_or(tf.num.len());
                    if tf.num.len() - lead > tf.den.len() {
                        return Err(Error::config(
                            path,
                            key,
                            "improper transfer function: num has a higher degree than den",
                        ));
                    }
                }
            }
        }
        Ok(())
    }
}
