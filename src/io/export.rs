//! A feedforward in the form a controller plays (`milc export`, issue 13).
//!
//! - `halstreamer`: LinuxCNC's `halstreamer(1)` reads one line per servo
//!   period, the values separated by blanks in the order of the streamer's
//!   pins (config string `ff`: two floats); milc writes `r` then `u`.
//! - `table`: columns of one's choice (`t`, `k`, `r_d`, `r`, `u`), a
//!   delimiter, a header row or none; what PLC tables and drive memories load.
//!
//! Units: a file value times its `scale` is milc's (mm, mm/s, s), as in
//! `[trace]`; `counts` makes a column fixed-point, the integer nearest to
//! `value / count`, and the largest rounding error is reported (in um for
//! positions, mm/s for `u`): at most half a count by construction.

use serde::Serialize;

use super::files::Feedforward;
use crate::error::{Error, Result};

/// The output's form.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Target {
    Halstreamer,
    Table,
}

/// A column of the exported table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Column {
    /// Time, s (times the scale's inverse).
    #[serde(rename = "t")]
    T,
    /// Sample number from 0.
    #[serde(rename = "k")]
    K,
    #[serde(rename = "r_d")]
    RD,
    #[serde(rename = "r")]
    R,
    #[serde(rename = "u")]
    U,
}

impl Column {
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s.trim() {
            "t" => Column::T,
            "k" => Column::K,
            "r_d" => Column::RD,
            "r" => Column::R,
            "u" => Column::U,
            _ => return None,
        })
    }

    pub fn name(&self) -> &'static str {
        match self {
            Column::T => "t",
            Column::K => "k",
            Column::RD => "r_d",
            Column::R => "r",
            Column::U => "u",
        }
    }

    fn values<'a>(&self, ff: &'a Feedforward) -> Option<&'a [f64]> {
        match self {
            Column::RD => Some(&ff.r_d),
            Column::R => Some(&ff.r),
            Column::U => Some(&ff.u),
            Column::T | Column::K => None,
        }
    }
}

/// How to lay the feedforward out.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    pub target: Target,
    pub columns: Vec<Column>,
    pub delimiter: String,
    pub header: bool,
    /// Per column: file value * scale = milc's value (default 1).
    pub scale: Vec<(Column, f64)>,
    /// Per column: fixed-point count (mm or mm/s per integer step).
    pub counts: Vec<(Column, f64)>,
}

impl Layout {
    /// `halstreamer`: `r u` per line, blank-separated, no header.
    pub fn halstreamer(scale: Vec<(Column, f64)>, counts: Vec<(Column, f64)>) -> Self {
        Layout {
            target: Target::Halstreamer,
            columns: vec![Column::R, Column::U],
            delimiter: " ".into(),
            header: false,
            scale,
            counts,
        }
    }

    fn scale_of(&self, c: Column) -> f64 {
        self.scale.iter().find(|s| s.0 == c).map_or(1.0, |s| s.1)
    }

    fn count_of(&self, c: Column) -> Option<f64> {
        self.counts.iter().find(|s| s.0 == c).map(|s| s.1)
    }

    /// The checks a type cannot express (messages name the option).
    pub fn check(&self) -> Result<()> {
        if self.columns.is_empty() {
            return Err(Error::Usage("--columns: name at least one column".into()));
        }
        for (c, v) in self.scale.iter().chain(&self.counts) {
            if !(v.is_finite() && *v > 0.0) {
                return Err(Error::Usage(format!(
                    "{}={v}: a scale or count must be a positive finite number",
                    c.name()
                )));
            }
        }
        for (c, _) in &self.counts {
            if matches!(c, Column::T | Column::K) {
                return Err(Error::Usage(format!(
                    "--counts {}: only r_d, r and u are rounded to counts",
                    c.name()
                )));
            }
            if !self.columns.contains(c) {
                return Err(Error::Usage(format!(
                    "--counts {}: the column is not exported (--columns {})",
                    c.name(),
                    self.columns
                        .iter()
                        .map(|c| c.name())
                        .collect::<Vec<_>>()
                        .join(",")
                )));
            }
        }
        // One character that cannot occur in a number (digits, sign,
        // point, exponent) or a line: else the rows cannot be split (issue 23).
        let mut chars = self.delimiter.chars();
        let ok = match (chars.next(), chars.next()) {
            (Some(c), None) => {
                !(c.is_ascii_alphanumeric()
                    || "+-.\"\n\r".contains(c)
                    || (c.is_control() && c != '\t'))
            }
            _ => false,
        };
        if !ok {
            return Err(Error::Usage(format!(
                "--delimiter {:?}: must be one character that is not part of a number or a line (not a digit, letter, sign or point), e.g. , ; | tab space",
                self.delimiter
            )));
        }
        Ok(())
    }
}

/// `name=value,name=value` (e.g. `r=1e-4,u=1e-3`); `what` names the option.
pub fn parse_assignments(s: &str, what: &str) -> Result<Vec<(Column, f64)>> {
    let bad = |p: &str| {
        Error::Usage(format!(
            "{what} {s:?}: expected NAME=VALUE[,NAME=VALUE...] with NAME one of t, r_d, r, u (e.g. r=1e-4,u=1e-3); {p:?} is not"
        ))
    };
    let mut out = Vec::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (k, v) = part.split_once('=').ok_or_else(|| bad(part))?;
        let c = Column::parse(k)
            .filter(|c| *c != Column::K)
            .ok_or_else(|| bad(part))?;
        let v: f64 = v.trim().parse().map_err(|_| bad(part))?;
        if out.iter().any(|(d, _)| *d == c) {
            return Err(Error::Usage(format!(
                "{what} {s:?}: {} is given twice; give each column once",
                c.name()
            )));
        }
        out.push((c, v));
    }
    Ok(out)
}

/// The largest rounding error of the fixed-point columns.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Rounding {
    /// `r_d`, um.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub r_d_um: Option<f64>,
    /// `r`, um.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub r_um: Option<f64>,
    /// `u`, mm/s.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub u_mm_s: Option<f64>,
}

/// The file's bytes and the rounding it did.
pub fn format(ff: &Feedforward, layout: &Layout) -> Result<(Vec<u8>, Rounding)> {
    layout.check()?;
    let n = ff.len();
    // Each column as text cells, computed once.
    let mut rounding = Rounding::default();
    let mut cells: Vec<Vec<String>> = Vec::with_capacity(layout.columns.len());
    let mut buf = ryu::Buffer::new();
    for &c in &layout.columns {
        let col: Vec<String> = match (c, c.values(ff), layout.count_of(c)) {
            (Column::K, _, _) => (0..n).map(|k| k.to_string()).collect(),
            (Column::T, _, _) => {
                let s = layout.scale_of(c);
                (0..n)
                    .map(|k| fmt_f64(&mut buf, k as f64 * ff.ts / s))
                    .collect()
            }
            (_, Some(v), Some(q)) => {
                let mut worst: f64 = 0.0;
                // Counts are 64-bit integers: a value beyond that range is
                // refused, never written saturated (issue 23: r=1e-20 wrote
                // i64::MAX with a "rounding error" of 4e-13 um).
                const I64_RANGE: f64 = 9.223_372_036_854_775_808e18;
                let mut out = Vec::with_capacity(v.len());
                for (k, x) in v.iter().enumerate() {
                    let i = (x / q).round();
                    if !(i > -I64_RANGE && i < I64_RANGE) {
                        return Err(Error::Usage(format!(
                            "--counts {}={q:e}: {} = {x} at sample {k} is {:e} counts, beyond the 64-bit integer range (+-9.22e18); choose a larger count",
                            c.name(),
                            c.name(),
                            x / q
                        )));
                    }
                    worst = worst.max((i * q - x).abs());
                    out.push(format!("{}", i as i64));
                }
                match c {
                    Column::RD => rounding.r_d_um = Some(worst * 1e3),
                    Column::R => rounding.r_um = Some(worst * 1e3),
                    _ => rounding.u_mm_s = Some(worst),
                }
                out
            }
            (_, Some(v), None) => {
                let s = layout.scale_of(c);
                // A scale so small the value overflows would write "inf".
                if let Some((k, x)) = v.iter().enumerate().find(|(_, x)| !(*x / s).is_finite()) {
                    return Err(Error::Usage(format!(
                        "--scale {}={s:e}: {} = {x} at sample {k} is beyond the largest number a file holds; choose a larger scale",
                        c.name(),
                        c.name()
                    )));
                }
                v.iter().map(|x| fmt_f64(&mut buf, x / s)).collect()
            }
            (_, None, _) => unreachable!("t and k have no values"),
        };
        cells.push(col);
    }
    let mut out = Vec::with_capacity(n * layout.columns.len() * 20 + 64);
    if layout.header {
        let names: Vec<&str> = layout.columns.iter().map(|c| c.name()).collect();
        out.extend_from_slice(names.join(&layout.delimiter).as_bytes());
        out.push(b'\n');
    }
    for k in 0..n {
        for (i, col) in cells.iter().enumerate() {
            if i > 0 {
                out.extend_from_slice(layout.delimiter.as_bytes());
            }
            out.extend_from_slice(col[k].as_bytes());
        }
        out.push(b'\n');
    }
    Ok((out, rounding))
}

/// Shortest text that reads back to the same double (ryu).
fn fmt_f64(buf: &mut ryu::Buffer, v: f64) -> String {
    if v == 0.0 {
        "0.0".into()
    } else {
        buf.format_finite(v).to_string()
    }
}
