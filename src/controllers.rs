//! Learned basis parameters (`law::basis`) in the names, units and
//! formulas of a controller family's own feedforward (`milc export params`,
//! issue 25), and back ([`import`], for the round trip).
//!
//! milc's parameters are physical: `u.v` the velocity feedforward gain
//! (1), `u.visc`, `u.a`, `u.j`, `u.s` the force per velocity, acceleration,
//! jerk and snap (cmd s^n/mm), `u.sign_v` the Coulomb friction (cmd), `r.*`
//! the spring's deflection per derivative (s^n). A family takes the
//! subset it has a parameter for; the others are listed as not mapped (play
//! them from `ff_NN.csv`, or leave them out). Each row says its formula
//! and its source:
//!
//! - **generic**: every parameter, `channel,name,value,unit,meaning` (CSV).
//! - **kollmorgen** (AKD / AKD2G, the current loop's feedforward, Kollmorgen
//!   AKD parameter reference, `IL.FF`: "IL.FF = IL.KACCFF * Acceleration
//!   Command + VL.KVFF * Velocity Command + IL.FRICTION"): `VL.KVFF = u.v`,
//!   `IL.KACCFF = u.a * A`, `IL.FRICTION = u.sign_v * A`, with `A` =
//!   `--amps-per-cmd` (Arms per cmd; 1 when cmd is the current command in
//!   Arms) and the drive in linear units of mm (`UNIT.ACCLINEAR` mm/s^2).
//! - **linuxcnc** (a cascade of two `pid` components, LinuxCNC `pid(9)`:
//!   "output = Pgain*error + ... + FF0*command + FF1*command' + FF2*command''
//!   + FF3*command'''"): the position pid (`pid.p`, command = position, output =
//!   velocity command mm/s) `FF1 = u.v`; the velocity pid (`pid.v`, command =
//!   velocity command, output = cmd) `FF0 = u.visc`, `FF1 = u.a`, `FF2 = u.j`,
//!   `FF3 = u.s` (the velocity command's derivatives are `a`, `j`, `s`; its
//!   feedback part `u_c` vanishes as the feedforward is right).
//! - **sinumerik** (840D sl machine data, SINUMERIK list manual): MD32610
//!   `VELO_FFW_WEIGHT = u.v`, MD32650 `AX_INERTIA = u.a K_t l / (2 pi)`
//!   (kg m^2, the torque feedforward's inertia) with `K_t` = `--nm-per-cmd`
//!   (N m per cmd) and `l` = `--lead-mm` (mm per motor revolution);
//!   enable it with MD32620 `FFW_MODE` = 3 or 4 (speed and torque
//!   feedforward).

use serde::Serialize;

use crate::error::{num, Error, Result};
use crate::law::basis::{Channel, Function, Parameter};

/// A controller family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    Generic,
    Kollmorgen,
    Linuxcnc,
    Sinumerik,
}

/// The unit conversions a family needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Units {
    /// Arms per cmd (Kollmorgen).
    pub amps_per_cmd: f64,
    /// N m per cmd (SINUMERIK).
    pub nm_per_cmd: Option<f64>,
    /// Screw lead, mm per revolution (SINUMERIK).
    pub lead_mm: Option<f64>,
}

impl Default for Units {
    fn default() -> Self {
        Units {
            amps_per_cmd: 1.0,
            nm_per_cmd: None,
            lead_mm: None,
        }
    }
}

/// One exported value.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    /// The controller's name for it.
    pub name: String,
    pub value: f64,
    pub unit: String,
    /// How it follows from milc's parameter.
    pub formula: String,
    pub source: String,
    /// milc's parameter it comes from, `channel.name`.
    pub from: String,
    /// `value = factor * theta`.
    #[serde(skip)]
    factor: f64,
    #[serde(skip)]
    param: (Channel, Function),
}

/// What `export params` wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamsExport {
    pub family: Family,
    pub rows: Vec<Row>,
    /// milc's parameters the family has no parameter for.
    pub not_mapped: Vec<String>,
}

fn key(ch: Channel, f: Function) -> String {
    format!("{}.{}", ch.name(), f.name())
}

/// The map of a family: `(param, name, unit, factor, formula, source)`.
type Map = Vec<(
    (Channel, Function),
    &'static str,
    &'static str,
    f64,
    String,
    &'static str,
)>;

fn map(family: Family, units: &Units) -> Result<Map> {
    use Channel::U;
    use Function::*;
    const AKD: &str =
        "Kollmorgen AKD parameter reference, IL.FF / IL.KACCFF / VL.KVFF / IL.FRICTION";
    const LCNC: &str =
        "LinuxCNC pid(9): output += FF0*command + FF1*command' + FF2*command'' + FF3*command'''";
    const SIN: &str = "SINUMERIK 840D sl list manual (machine data), MD32610 / MD32650";
    Ok(match family {
        Family::Generic => vec![],
        Family::Kollmorgen => {
            let a = units.amps_per_cmd;
            if !(a.is_finite() && a > 0.0) {
                return Err(Error::Usage(format!(
                    "--amps-per-cmd {}: must be a positive number (Arms per cmd)",
                    num(a)
                )));
            }
            vec![
                ((U, V), "VL.KVFF", "1", 1.0, "u.v".into(), AKD),
                (
                    (U, A),
                    "IL.KACCFF",
                    "Arms/(mm/s^2)",
                    a,
                    format!("u.a * {a} Arms/cmd"),
                    AKD,
                ),
                (
                    (U, SignV),
                    "IL.FRICTION",
                    "Arms",
                    a,
                    format!("u.sign_v * {a} Arms/cmd"),
                    AKD,
                ),
            ]
        }
        Family::Linuxcnc => vec![
            (
                (U, V),
                "pid.p.FF1",
                "(mm/s)/(mm/s)",
                1.0,
                "u.v".into(),
                LCNC,
            ),
            (
                (U, Visc),
                "pid.v.FF0",
                "cmd/(mm/s)",
                1.0,
                "u.visc".into(),
                LCNC,
            ),
            ((U, A), "pid.v.FF1", "cmd/(mm/s^2)", 1.0, "u.a".into(), LCNC),
            ((U, J), "pid.v.FF2", "cmd/(mm/s^3)", 1.0, "u.j".into(), LCNC),
            ((U, S), "pid.v.FF3", "cmd/(mm/s^4)", 1.0, "u.s".into(), LCNC),
        ],
        Family::Sinumerik => {
            let (Some(kt), Some(l)) = (units.nm_per_cmd, units.lead_mm) else {
                return Err(Error::Usage(
                    "--to sinumerik needs --nm-per-cmd (the torque per cmd, N m) and --lead-mm (the screw lead): AX_INERTIA is a rotary inertia".into(),
                ));
            };
            for (what, v) in [("--nm-per-cmd", kt), ("--lead-mm", l)] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(Error::Usage(format!(
                        "{what} {}: must be a positive number",
                        num(v)
                    )));
                }
            }
            // cmd s^2/mm * N m/cmd * mm/rad = N m s^2/rad = kg m^2.
            let f = kt * l / (2.0 * std::f64::consts::PI);
            vec![
                (
                    (U, V),
                    "MD32610 VELO_FFW_WEIGHT",
                    "1",
                    1.0,
                    "u.v".into(),
                    SIN,
                ),
                (
                    (U, A),
                    "MD32650 AX_INERTIA",
                    "kg m^2",
                    f,
                    format!("u.a * {kt} N m/cmd * {l} mm / (2 pi)"),
                    SIN,
                ),
            ]
        }
    })
}

/// The rows of a family for learned parameters.
pub fn rows(params: &[Parameter], family: Family, units: &Units) -> Result<ParamsExport> {
    let m = map(family, units)?;
    if family == Family::Generic {
        return Ok(ParamsExport {
            family,
            rows: params
                .iter()
                .map(|p| Row {
                    name: key(p.channel, p.name),
                    value: p.value,
                    unit: p.unit.clone(),
                    formula: p.meaning.clone(),
                    source: "milc (law::basis)".into(),
                    from: key(p.channel, p.name),
                    factor: 1.0,
                    param: (p.channel, p.name),
                })
                .collect(),
            not_mapped: vec![],
        });
    }
    let mut rows = Vec::new();
    let mut not_mapped = Vec::new();
    for p in params {
        match m.iter().find(|e| e.0 == (p.channel, p.name)) {
            Some((param, name, unit, factor, formula, source)) => rows.push(Row {
                name: (*name).into(),
                value: p.value * factor,
                unit: (*unit).into(),
                formula: formula.clone(),
                source: (*source).into(),
                from: key(p.channel, p.name),
                factor: *factor,
                param: *param,
            }),
            None => not_mapped.push(key(p.channel, p.name)),
        }
    }
    Ok(ParamsExport {
        family,
        rows,
        not_mapped,
    })
}

/// The file: one line per row in the family's own syntax, the unit,
/// formula and source in a comment; the unmapped parameters named at the end.
pub fn text(export: &ParamsExport) -> String {
    let mut s = String::new();
    if export.family == Family::Generic {
        s.push_str("channel,name,value,unit,meaning\n");
        for r in &export.rows {
            let (ch, name) = r.name.split_once('.').unwrap_or(("", &r.name));
            s.push_str(&format!(
                "{ch},{name},{:e},{},\"{}\"\n",
                r.value, r.unit, r.formula
            ));
        }
        return s;
    }
    let c = match export.family {
        Family::Linuxcnc => "#",
        Family::Sinumerik => ";",
        _ => "#",
    };
    for r in &export.rows {
        let line = match export.family {
            Family::Linuxcnc => format!("setp {} {:e}", r.name, r.value),
            Family::Sinumerik => {
                let md = r.name.split_whitespace().last().unwrap_or(&r.name);
                format!("$MA_{md}[AX1]={:e}", r.value)
            }
            _ => format!("{} {:e}", r.name, r.value),
        };
        s.push_str(&format!(
            "{line}   {c} {}: {} = {}; {}\n",
            r.unit, r.name, r.formula, r.source
        ));
    }
    if !export.not_mapped.is_empty() {
        s.push_str(&format!(
            "{c} not mapped (no such parameter in this family): {}\n",
            export.not_mapped.join(", ")
        ));
    }
    s
}

/// The controller's values read back from [`text`]'s file and turned back
/// into milc's parameters through the inverse of each formula (the round
/// trip of issue 25). Lines that are not a value (comments) are skipped.
pub fn import(text: &str, family: Family, units: &Units) -> Result<Vec<(Channel, Function, f64)>> {
    let m = map(family, units)?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let body = line.split(['#', ';']).next().unwrap_or("").trim();
        if body.is_empty() || body.starts_with("channel,") {
            continue;
        }
        let bad = |what: &str| Error::Usage(format!("line {}: {what}: {line:?}", i + 1));
        if family == Family::Generic {
            let f: Vec<&str> = body.splitn(4, ',').collect();
            if f.len() < 3 {
                return Err(bad("expected channel,name,value"));
            }
            let ch = match f[0] {
                "u" => Channel::U,
                "r" => Channel::R,
                _ => return Err(bad("channel must be u or r")),
            };
            let name: Function = serde_json::from_value(serde_json::Value::String(f[1].into()))
                .map_err(|_| bad("unknown function"))?;
            let v: f64 = f[2].trim().parse().map_err(|_| bad("not a number"))?;
            out.push((ch, name, v));
            continue;
        }
        let (name, value) = match family {
            Family::Linuxcnc => {
                let w: Vec<&str> = body.split_whitespace().collect();
                if w.len() != 3 || w[0] != "setp" {
                    return Err(bad("expected setp NAME VALUE"));
                }
                (w[1].to_string(), w[2])
            }
            Family::Sinumerik => {
                let (l, r) = body
                    .split_once('=')
                    .ok_or_else(|| bad("expected $MA_NAME[AX1]=VALUE"))?;
                let md = l.trim().trim_start_matches("$MA_");
                let md = md.split('[').next().unwrap_or(md);
                (md.to_string(), r.trim())
            }
            _ => {
                let mut w = body.split_whitespace();
                (w.next().unwrap_or("").to_string(), w.next().unwrap_or(""))
            }
        };
        let v: f64 = value.parse().map_err(|_| bad("not a number"))?;
        let e = m
            .iter()
            .find(|e| e.1 == name || e.1.split_whitespace().last() == Some(name.as_str()))
            .ok_or_else(|| bad("not a parameter of this family"))?;
        out.push((e.0 .0, e.0 .1, v / e.3));
    }
    Ok(out)
}

impl Row {
    /// milc's parameter and the factor `value = factor * theta`.
    pub fn formula_of(&self) -> ((Channel, Function), f64) {
        (self.param, self.factor)
    }
}
