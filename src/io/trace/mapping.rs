//! The `[trace]` section: how a trace file is laid out (columns, scales,
//! delimiter, where the motion starts), and its checks.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::io::table::MAX_ABS_VALUE;

/// A column of the trace: its header name, or its 1-based field number
/// (for files without a header, like `halsampler`'s).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ColumnRef {
    Name(String),
    Number(usize),
}

impl std::fmt::Display for ColumnRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ColumnRef::Name(n) => write!(f, "{n:?}"),
            ColumnRef::Number(k) => write!(f, "field {k}"),
        }
    }
}

fn one() -> f64 {
    1.0
}

/// One mapped signal: milc's value is `file value * scale + offset`
/// (mm for positions, mm/s for `u` and `u_c`, cmd for `tau`, s for time).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Channel {
    pub column: ColumnRef,
    #[serde(default = "one")]
    pub scale: f64,
    #[serde(default)]
    pub offset: f64,
}

/// Where the played feedforward's `t = 0` lies in the trace.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Start {
    /// Found by matching the recorded motor position (or the recorded `r`,
    /// when mapped) against the played reference `r` (see [`best_shift`](super::best_shift)).
    #[default]
    Match,
    /// The time column is the controller's clock: trace time 0 is the
    /// feedforward's first sample.
    Time,
}

/// `[trace]`: how the machine's trace tool lays out a recorded trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TraceMapping {
    /// `"\t"`, `";"`, `","`, or `" "` for runs of blanks; sniffed when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delimiter: Option<String>,
    /// The column row is the first line that starts with this; lines before it are skipped.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub header_row: Option<String>,
    /// The time column, scaled to seconds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time: Option<Channel>,
    /// Or a sample-number column, at the controller's rate ([axis]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sample: Option<ColumnRef>,
    pub y_m: Channel,
    pub y_t: Channel,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r_d: Option<Channel>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r: Option<Channel>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub u: Option<Channel>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub u_c: Option<Channel>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau: Option<Channel>,
    /// The excitation of an identification record (`milc identify`'s `x`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x: Option<Channel>,
    #[serde(default)]
    pub start: Start,
}

/// A field delimiter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delimiter {
    Char(char),
    /// Runs of blanks (spaces or tabs), as `halsampler` prints.
    Whitespace,
}

impl Delimiter {
    /// From the config's text: one character, `" "` or `"whitespace"` for blanks.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            " " | "whitespace" | "space" => Some(Delimiter::Whitespace),
            "tab" | "\\t" => Some(Delimiter::Char('\t')),
            _ => {
                let mut c = s.chars();
                match (c.next(), c.next()) {
                    (Some(ch), None) => Some(Delimiter::Char(ch)),
                    _ => None,
                }
            }
        }
    }

    /// The fields of a line, trimmed and unquoted.
    pub fn split<'a>(&self, line: &'a str) -> Vec<&'a str> {
        let unq = |f: &'a str| {
            let f = f.trim();
            f.strip_prefix('"')
                .and_then(|g| g.strip_suffix('"'))
                .unwrap_or(f)
        };
        match self {
            Delimiter::Whitespace => line.split_whitespace().map(unq).collect(),
            Delimiter::Char(c) => line.split(*c).map(unq).collect(),
        }
    }

    pub(super) fn name(&self) -> String {
        match self {
            Delimiter::Whitespace => "blanks".into(),
            Delimiter::Char('\t') => "tab".into(),
            Delimiter::Char(c) => format!("{c:?}"),
        }
    }
}

/// The signals milc maps, in the order the config lists them.
pub(super) const SIGNALS: [&str; 8] = ["y_m", "y_t", "r_d", "r", "u", "u_c", "tau", "x"];

impl TraceMapping {
    pub(super) fn channel(&self, name: &str) -> Option<&Channel> {
        match name {
            "y_m" => Some(&self.y_m),
            "y_t" => Some(&self.y_t),
            "r_d" => self.r_d.as_ref(),
            "r" => self.r.as_ref(),
            "u" => self.u.as_ref(),
            "u_c" => self.u_c.as_ref(),
            "tau" => self.tau.as_ref(),
            "x" => self.x.as_ref(),
            _ => None,
        }
    }

    /// The checks a type cannot express; `path` is the config file.
    pub fn check(&self, path: &Path) -> Result<()> {
        if let Some(d) = &self.delimiter {
            if Delimiter::parse(d).is_none() {
                return Err(Error::config(
                    path,
                    "trace.delimiter",
                    format!(
                        "{d:?} is not one character; write \"\\t\", \";\", \",\" or \" \" (blanks)"
                    ),
                ));
            }
        }
        if self.time.is_some() && self.sample.is_some() {
            return Err(Error::config(
                path,
                "trace.sample",
                "give `time` or `sample`, not both",
            ));
        }
        if self.start == Start::Time && self.time.is_none() {
            return Err(Error::config(
                path,
                "trace.start",
                "start = \"time\" needs a `time` column; without one, use start = \"match\"",
            ));
        }
        let mut all: Vec<(String, &Channel)> = SIGNALS
            .iter()
            .filter_map(|s| self.channel(s).map(|c| (format!("trace.{s}"), c)))
            .collect();
        if let Some(t) = &self.time {
            all.push(("trace.time".into(), t));
        }
        for (key, c) in all {
            if !(c.scale.is_finite() && c.scale != 0.0 && c.scale.abs() <= 1e9) {
                return Err(Error::config(
                    path,
                    key,
                    format!("scale must be a finite non-zero number, found {}", c.scale),
                ));
            }
            if !(c.offset.is_finite() && c.offset.abs() <= MAX_ABS_VALUE) {
                return Err(Error::config(
                    path,
                    key,
                    format!("offset must be a finite number, found {}", c.offset),
                ));
            }
            if c.column == ColumnRef::Number(0) {
                return Err(Error::config(path, key, "field numbers count from 1"));
            }
        }
        Ok(())
    }
}
