//! A drive's own trace export read as a trial, through the `[trace]`
//! mapping of the axis configuration (issue 13).
//!
//! A scope or trace tool writes its own layout: TwinCAT Scope exports a
//! tab-separated table after a block of `key<TAB>value` lines (record name,
//! start and end time, per-channel settings), the time in ms since the first
//! sample, and optionally an `EOF` line at the end; LinuxCNC's `halsampler`
//! prints one whitespace-separated line per sample, no header, the sample
//! number first with `-t`. Positions come in encoder counts or um, the trace
//! often runs at a multiple of the position-loop rate and starts before the
//! motion. [`TraceMapping`] describes such a layout (it belongs to `io`: it
//! says how a file is laid out, nothing about the control loop), and
//! [`read_trial`] turns a trace into the [`Trial`] milc learns from:
//!
//! 1. delimiter sniffed (tab, `;`, `,`, whitespace) unless given, the column
//!    row found (`header_row`, else the first line holding every mapped
//!    name), columns by name or 1-based field number, `value * scale + offset`
//!    into mm, mm/s, cmd and s;
//! 2. the trace period checked (uniform, no missing sample) and the trace
//!    decimated by the integer ratio to the controller's period;
//! 3. the trace cut to the played feedforward's span, by its time column
//!    (`start = "time"`) or by matching the recorded motor position against
//!    the played reference (the default, [`best_shift`]).
//!
//! Every refusal names the trace file, line and column.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::files::{Feedforward, Resolution, Trial};
use super::table::{text_quantum, MAX_ABS_VALUE};
use crate::error::{Error, Result};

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
    /// when mapped) against the played reference `r` (see [`best_shift`]).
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

    fn name(&self) -> String {
        match self {
            Delimiter::Whitespace => "blanks".into(),
            Delimiter::Char('\t') => "tab".into(),
            Delimiter::Char(c) => format!("{c:?}"),
        }
    }
}

/// The signals milc maps, in the order the config lists them.
const SIGNALS: [&str; 8] = ["y_m", "y_t", "r_d", "r", "u", "u_c", "tau", "x"];

impl TraceMapping {
    fn channel(&self, name: &str) -> Option<&Channel> {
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

/// One column read from the trace, in milc's units.
#[derive(Debug, Clone)]
struct Column {
    values: Vec<f64>,
    /// 0-based field.
    field: usize,
    /// The step the file's text resolves, in milc's units (`scale * 10^-decimals`).
    quantum: f64,
}

/// A trace read through its mapping, still at the trace's own rate.
#[derive(Debug, Clone)]
pub struct TraceTable {
    /// The mapped signals (`y_m`, `y_t` always; the others when mapped).
    signals: Vec<(&'static str, Column)>,
    /// The time column in seconds, when mapped.
    time: Option<Column>,
    /// The trace period (s) from the time column; `None`: the controller's.
    pub period: Option<f64>,
    /// File line of every sample.
    lines: Vec<usize>,
}

impl TraceTable {
    pub fn len(&self) -> usize {
        self.lines.len()
    }

    pub fn is_empty(&self) -> bool {
        self.lines.is_empty()
    }

    /// A mapped signal, milc's units, at the trace rate.
    pub fn signal(&self, name: &str) -> Option<&[f64]> {
        self.column(name).map(|c| c.values.as_slice())
    }

    fn column(&self, name: &str) -> Option<&Column> {
        self.signals.iter().find(|s| s.0 == name).map(|s| &s.1)
    }

    /// The 1-based field of every signal read, the time column as `t`.
    fn fields(&self) -> Vec<(String, usize)> {
        let mut f: Vec<(String, usize)> = self
            .signals
            .iter()
            .map(|(n, c)| (n.to_string(), c.field + 1))
            .collect();
        if let Some(t) = &self.time {
            f.push(("t".into(), t.field + 1));
        }
        f
    }
}

/// Pick the delimiter under which most of the last 20 lines of the file
/// (the data) have the same number of fields as the last, more than one:
/// tab, `;`, `,`, then blanks, in that order (a `;` file with decimal
/// commas is `;`-separated, not `,`).
fn sniff(lines: &[&str]) -> Option<Delimiter> {
    let data: Vec<&str> = lines
        .iter()
        .rev()
        .map(|l| l.trim())
        .filter(|l| !l.is_empty() && !l.starts_with('#') && *l != "EOF")
        .take(20)
        .collect();
    if data.is_empty() {
        return None;
    }
    [
        Delimiter::Char('\t'),
        Delimiter::Char(';'),
        Delimiter::Char(','),
        Delimiter::Whitespace,
    ]
    .into_iter()
    .find(|d| {
        // Most of the last lines (a short file's header block is among
        // them) have the last line's number of fields, more than one.
        let n = d.split(data[0]).len();
        n > 1 && 2 * data.iter().filter(|l| d.split(l).len() == n).count() > data.len()
    })
}

/// A number of the trace, or the reason it is none.
fn number(s: &str) -> std::result::Result<f64, String> {
    if s.is_empty() {
        return Err("missing sample: the cell is empty (a dropped sample or a channel that stopped recording); re-record or cut the trace before this line".into());
    }
    if let Ok(v) = s.parse::<f64>() {
        return Ok(v);
    }
    let digits_comma = s.contains(',')
        && s.trim_start_matches(['-', '+'])
            .chars()
            .all(|c| c.is_ascii_digit() || c == ',' || c == '.');
    if digits_comma {
        return Err(format!(
            "found {s:?}: a decimal comma; milc reads a `.` decimal point: export the trace with `.` (TwinCAT Scope: the CSV export's number format; or set the PC's region to English)"
        ));
    }
    let lead: String = s
        .chars()
        .take_while(|c| c.is_ascii_digit() || matches!(c, '.' | '-' | '+' | 'e' | 'E'))
        .collect();
    if !lead.is_empty() && lead.parse::<f64>().is_ok() {
        return Err(format!(
            "found {s:?}: a number with a unit; cells must be plain numbers: give the unit by the channel's scale"
        ));
    }
    Err(format!("expected a number, found {s:?}"))
}

/// Parse a trace's bytes through `m`; `path` is only used in messages.
pub fn parse_trace(bytes: &[u8], path: &Path, m: &TraceMapping) -> Result<TraceTable> {
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    let text = std::str::from_utf8(bytes).map_err(|e| {
        let line = bytes[..e.valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count()
            + 1;
        Error::input(
            path,
            line,
            0,
            "invalid UTF-8 text: is this a binary trace? export it as text (CSV)",
        )
    })?;
    let lines: Vec<&str> = text.lines().collect();
    if lines.iter().all(|l| l.trim().is_empty()) {
        return Err(Error::input(path, 1, 0, "the trace is empty"));
    }
    let delim = match &m.delimiter {
        Some(d) => Delimiter::parse(d).expect("checked with the config"),
        None => sniff(&lines).ok_or_else(|| {
            Error::input(
                path,
                lines.len(),
                0,
                "cannot tell the delimiter (tab, `;`, `,` or blanks give no constant number of fields in the last lines): set [trace] delimiter",
            )
        })?,
    };
    // The names the mapping asks for.
    let mut wanted: Vec<(&'static str, &ColumnRef)> = Vec::new();
    if let Some(t) = &m.time {
        wanted.push(("time", &t.column));
    }
    if let Some(s) = &m.sample {
        wanted.push(("sample", s));
    }
    for s in SIGNALS {
        if let Some(c) = m.channel(s) {
            wanted.push((s, &c.column));
        }
    }
    let names: Vec<&str> = wanted
        .iter()
        .filter_map(|(_, c)| match c {
            ColumnRef::Name(n) => Some(n.as_str()),
            ColumnRef::Number(_) => None,
        })
        .collect();
    let matches = |field: &str, name: &str| field == name || field.eq_ignore_ascii_case(name);
    // The header line (0-based index), if any.
    let header: Option<usize> = if let Some(h) = &m.header_row {
        let found = lines.iter().position(|l| {
            let l = l.trim_start().trim_start_matches('"');
            l.starts_with(h.as_str())
        });
        Some(found.ok_or_else(|| {
            Error::input(
                path,
                1,
                0,
                format!("no line starts with header_row = {h:?}: check [trace] header_row against the trace's column row"),
            )
        })?)
    } else if !names.is_empty() {
        let found = lines.iter().position(|l| {
            let f = delim.split(l);
            names.iter().all(|n| f.iter().any(|x| matches(x, n)))
        });
        match found {
            Some(i) => Some(i),
            None => {
                // The last line before the numbers is the likeliest column row: say what it holds.
                let first_num = lines
                    .iter()
                    .position(|l| {
                        let f = delim.split(l);
                        !f.is_empty() && f.iter().all(|x| x.parse::<f64>().is_ok())
                    })
                    .unwrap_or(lines.len());
                let cand = (0..first_num).rev().find(|&i| !lines[i].trim().is_empty());
                return Err(missing_name_error(path, &delim, &lines, cand, &names));
            }
        }
    } else {
        None
    };
    // Resolve each wanted column to a field.
    let header_fields: Vec<&str> = header.map(|i| delim.split(lines[i])).unwrap_or_default();
    let mut fields: Vec<usize> = Vec::with_capacity(wanted.len());
    for (what, c) in &wanted {
        let f = match c {
            ColumnRef::Number(k) => k - 1,
            ColumnRef::Name(n) => header_fields
                .iter()
                .position(|x| *x == n.as_str())
                .or_else(|| header_fields.iter().position(|x| matches(x, n)))
                .ok_or_else(|| {
                    let _ = what;
                    missing_name_error(path, &delim, &lines, header, &[n.as_str()])
                })?,
        };
        fields.push(f);
    }
    // The data rows.
    let start = header.map_or(0, |i| i + 1);
    let mut values: Vec<Vec<f64>> = vec![Vec::with_capacity(lines.len()); wanted.len()];
    let mut quanta = vec![f64::INFINITY; wanted.len()];
    let mut row_lines = Vec::with_capacity(lines.len());
    for (i, line) in lines.iter().enumerate().skip(start) {
        let tl = line.trim();
        if tl.is_empty() || (header.is_none() && tl.starts_with('#')) {
            continue;
        }
        if tl == "EOF" {
            break;
        }
        let lineno = i + 1;
        let f = delim.split(line);
        for (c, (&fi, (what, col))) in fields.iter().zip(&wanted).enumerate() {
            let cell = f.get(fi).copied().unwrap_or("");
            let raw = number(cell).map_err(|msg| {
                let msg = if fi >= f.len() {
                    format!(
                        "missing sample: the line has {} fields ({}-separated), {what} ({col}) is field {}; re-record or cut the trace before this line",
                        f.len(),
                        delim.name(),
                        fi + 1
                    )
                } else {
                    msg
                };
                Error::input(path, lineno, fi + 1, format!("({what}, column {col}): {msg}"))
            })?;
            let (scale, offset) = match *what {
                "time" => m.time.as_ref().map_or((1.0, 0.0), |t| (t.scale, t.offset)),
                "sample" => (1.0, 0.0),
                s => m.channel(s).map_or((1.0, 0.0), |ch| (ch.scale, ch.offset)),
            };
            let v = raw * scale + offset;
            if !v.is_finite() || v.abs() > MAX_ABS_VALUE {
                return Err(Error::input(
                    path,
                    lineno,
                    fi + 1,
                    format!(
                        "({what}, column {col}): value {cell:?} (scaled: {v:e}) is not finite or beyond |value| <= {MAX_ABS_VALUE:e}: a corrupt cell or a wrong scale"
                    ),
                ));
            }
            if raw != 0.0 {
                // The finest step of the column's text (see `Table::quantum`).
                quanta[c] = quanta[c].min(text_quantum(cell) * scale.abs());
            }
            values[c].push(v);
        }
        row_lines.push(lineno);
    }
    let n = row_lines.len();
    if n < 2 {
        return Err(Error::input(
            path,
            start + 1,
            0,
            format!("the trace has {n} data rows; it needs at least 2"),
        ));
    }
    let mut signals = Vec::new();
    let mut time = None;
    let mut sample = None;
    for (c, v) in values.into_iter().enumerate() {
        let col = Column {
            values: v,
            field: fields[c],
            quantum: if quanta[c].is_finite() {
                quanta[c]
            } else {
                0.0
            },
        };
        match wanted[c].0 {
            "time" => time = Some(col),
            "sample" => sample = Some(col),
            s => signals.push((s, col)),
        }
    }
    let period = match &time {
        Some(t) => Some(check_time(
            path,
            t,
            &row_lines,
            &m.time.as_ref().expect("mapped").column,
        )?),
        None => None,
    };
    if let (Some(s), Some(name)) = (&sample, &m.sample) {
        for k in 1..n {
            let step = s.values[k] - s.values[k - 1];
            if step != 1.0 {
                let what = if step > 1.0 {
                    format!("missing samples: the sample number jumps from {} to {}; the trace lost {} samples (an overrun of the trace buffer?): re-record", s.values[k - 1], s.values[k], step - 1.0)
                } else {
                    format!(
                        "the sample number goes from {} to {}: it must count up by 1",
                        s.values[k - 1],
                        s.values[k]
                    )
                };
                return Err(Error::input(
                    path,
                    row_lines[k],
                    s.field + 1,
                    format!("(sample, column {name}): {what}"),
                ));
            }
        }
    }
    Ok(TraceTable {
        signals,
        time,
        period,
        lines: row_lines,
    })
}

/// The error for a mapped name that no header line holds, with the nearest
/// field (a unit in the header text, a different case) as the hint.
fn missing_name_error(
    path: &Path,
    delim: &Delimiter,
    lines: &[&str],
    header: Option<usize>,
    names: &[&str],
) -> Error {
    let Some(h) = header else {
        return Error::input(
            path,
            1,
            0,
            format!("no line holds the mapped columns {names:?}: check the names in [trace] against the trace's column row"),
        );
    };
    let fields = delim.split(lines[h]);
    for n in names {
        if fields.iter().any(|x| *x == *n || x.eq_ignore_ascii_case(n)) {
            continue;
        }
        let ln = n.to_ascii_lowercase();
        if let Some((i, f)) = fields.iter().enumerate().find(|(_, f)| {
            let lf = f.to_ascii_lowercase();
            lf.starts_with(&ln)
                && lf[ln.len()..]
                    .trim_start()
                    .starts_with(['[', '(', '/', 'i'])
        }) {
            return Error::input(
                path,
                h + 1,
                i + 1,
                format!(
                    "column {n:?} is not in the header, but {f:?} is: the header text carries the unit; write column = {f:?} in [trace] and give the unit by the scale"
                ),
            );
        }
        return Error::input(
            path,
            h + 1,
            0,
            format!(
                "column {n:?} is not in the column row ({}-separated); it has {fields:?}: fix the name in [trace] (or its delimiter, or header_row)",
                delim.name()
            ),
        );
    }
    Error::input(
        path,
        h + 1,
        0,
        format!("the column row does not hold {names:?}"),
    )
}

/// Check the time column: increasing, no gap, uniform within the text's
/// resolution. Returns the period (s): the mean step over the whole trace,
/// which averages the rounding of printed timestamps out.
fn check_time(path: &Path, t: &Column, lines: &[usize], name: &ColumnRef) -> Result<f64> {
    let v = &t.values;
    let n = v.len();
    let col = t.field + 1;
    let dt = (v[n - 1] - v[0]) / (n - 1) as f64;
    let at = |k: usize, msg: String| {
        Error::input(path, lines[k], col, format!("(time, column {name}): {msg}"))
    };
    if !(dt > 0.0) {
        return Err(at(1, "time must increase".into()));
    }
    for k in 1..n {
        let step = v[k] - v[k - 1];
        if step <= 0.0 {
            return Err(at(
                k,
                format!(
                    "time must increase, found {} s after {} s: a duplicated or out-of-order line?",
                    v[k],
                    v[k - 1]
                ),
            ));
        }
        if step > 1.5 * dt {
            return Err(at(
                k,
                format!(
                    "missing samples: time jumps from {} s to {} s, {:.1} sample periods of {} s; the trace lost samples: re-record",
                    v[k - 1],
                    v[k],
                    step / dt,
                    dt
                ),
            ));
        }
    }
    // Printed timestamps are rounded to their last digit: allow that, and 1e-6 of a period.
    let tol = 1e-6 * dt + t.quantum;
    for (k, &tk) in v.iter().enumerate() {
        let want = v[0] + k as f64 * dt;
        if (tk - want).abs() > tol {
            return Err(at(
                k,
                format!("time is not uniform: expected {want} s, found {tk} s (period {dt} s); milc needs an equidistant trace"),
            ));
        }
    }
    Ok(dt)
}

/// What reading a trace did: decimation and cut, for the sidecar.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TraceReport {
    pub file: String,
    /// The trace's own rate.
    pub trace_rate_hz: f64,
    /// Every `decimation`-th trace sample is a controller sample.
    pub decimation: usize,
    pub start: Start,
    /// With `start = "match"`: what was matched: the recorded `r` against
    /// the played one (exact), else the recorded `y_m` against the model's
    /// (lag-free), else against the played `r` (biased by the loop's lag).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub matched_on: Option<String>,
    /// Trace samples before the feedforward's first sample (cut away): how far the start moved.
    pub start_shift_samples: usize,
    /// The same in seconds.
    pub start_shift_s: f64,
    /// Trace samples after the feedforward's last sample (cut away).
    pub cut_after_samples: usize,
    /// With `start = "match"`: RMS of the matched signal minus `r` at the
    /// chosen start, less its mean, um (the tracking error, if on `y_m`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub match_rms_um: Option<f64>,
    /// Signals taken from the played `ff_NN.csv` (not recorded in the trace).
    pub from_feedforward: Vec<String>,
    /// The resolution of the recorded `r_d`, `r`, `u` (0: from the feedforward).
    pub resolution: Resolution,
    /// The trace file's own line of each controller sample of the trial
    /// (after the header block, every `decimation`-th from the start), so
    /// that a finding at sample `k` names the line the user can open.
    #[serde(skip)]
    pub sample_lines: Vec<usize>,
    /// The 1-based field of each signal read from the trace (and `t` for the time column).
    #[serde(skip)]
    pub fields: Vec<(String, usize)>,
}

impl TraceReport {
    /// An error found in the trial read from this trace, placed by milc's
    /// own layout (`io::files::row_line(k)`: one header row, one line per
    /// controller sample), moved to the trace's own line of sample `k`, and
    /// to the field of the signal it names (`(r): ...`), where the trace
    /// holds that signal. Other errors pass unchanged.
    pub fn relocate(&self, e: Error) -> Error {
        match e {
            Error::Input { loc, msg } if loc.path == Path::new(&self.file) => {
                let first = super::files::row_line(0);
                let Some(k) = loc.line.checked_sub(first) else {
                    return Error::Input { loc, msg };
                };
                let line = match self.sample_lines.get(k) {
                    Some(&l) => l,
                    // One past the end (a length finding): the line after the last sample.
                    None => self.sample_lines.last().map_or(loc.line, |l| l + 1),
                };
                let signal = msg
                    .strip_prefix('(')
                    .and_then(|m| m.split_once(')'))
                    .map(|(name, _)| name);
                let column = signal
                    .and_then(|s| self.fields.iter().find(|(n, _)| n == s))
                    .map_or(loc.column, |(_, f)| *f);
                Error::input(&loc.path, line, column, msg)
            }
            Error::Refused { context, inner } => Error::Refused {
                context,
                inner: Box::new(self.relocate(*inner)),
            },
            e => e,
        }
    }
}

/// [`TraceReport::relocate`] by whichever of `traces` read the file the error names.
pub fn relocate(e: Error, traces: &[TraceReport]) -> Error {
    let file = match &e {
        Error::Input { loc, .. } => Some(loc.path.clone()),
        Error::Refused { inner, .. } => match inner.as_ref() {
            Error::Input { loc, .. } => Some(loc.path.clone()),
            _ => None,
        },
        _ => None,
    };
    match file.and_then(|f| traces.iter().find(|t| Path::new(&t.file) == f)) {
        Some(t) => t.relocate(e),
        None => e,
    }
}

/// What was played in a trial, for cutting its trace.
#[derive(Debug, Clone, Copy)]
pub struct Played<'a> {
    /// The `ff_NN.csv` played.
    pub ff: &'a Feedforward,
    /// The motor position the model expects from it (`iteration::align::expected_y_m`),
    /// when a model is at hand: the recorded `y_m` is matched against it.
    /// Without it, against the played `r`, which the position loop's lag biases.
    pub y_m: Option<&'a [f64]>,
}

/// Read `path` through `m` and make the trial at the controller period `ts`:
/// decimated, cut to the span of the feedforward `played` in it, with
/// `r_d`, `r`, `u` from that feedforward where the trace does not record them.
pub fn read_trial(
    path: &Path,
    m: &TraceMapping,
    ts: f64,
    played: Option<Played>,
) -> Result<(Trial, TraceReport)> {
    let bytes = super::read::read_input(path)?;
    let table = parse_trace(&bytes, path, m)?;
    trial_from_trace(&table, path, m, ts, played)
}

/// [`read_trial`] on a parsed trace.
pub fn trial_from_trace(
    tr: &TraceTable,
    path: &Path,
    m: &TraceMapping,
    ts: f64,
    played: Option<Played>,
) -> Result<(Trial, TraceReport)> {
    let expected_y_m = played.and_then(|p| p.y_m);
    let played = played.map(|p| p.ff);
    let n_tr = tr.len();
    let (dec, dt) = decimation(tr, path, ts)?;
    let tcol = tr.time.as_ref();
    let last_line = tr.lines[n_tr - 1];
    // The first trace sample of the feedforward.
    let (i0, matched_on, match_rms) = match m.start {
        Start::Time => {
            let t = tcol.expect("start = time needs a time column (checked)");
            let i0f = -t.values[0] / dt;
            let i0 = i0f.round();
            if i0 < 0.0 {
                return Err(Error::input(
                    path,
                    tr.lines[0],
                    t.field + 1,
                    format!(
                        "(time): the trace starts at t = {} s, after the feedforward's first sample (t = 0 with start = \"time\"): start the trace before the motion, or use start = \"match\"",
                        t.values[0]
                    ),
                ));
            }
            if (i0f - i0).abs() > 1e-3 + t.quantum / dt {
                return Err(Error::input(
                    path,
                    tr.lines[0],
                    t.field + 1,
                    format!(
                        "(time): t = 0 falls between two trace samples (the first is at {} s, period {dt} s): with start = \"time\" the trace clock must be the controller's; use start = \"match\"",
                        t.values[0]
                    ),
                ));
            }
            (i0 as usize, None, None)
        }
        Start::Match => {
            let ff = played.ok_or_else(|| {
                Error::Usage(format!(
                    "{}: start = \"match\" finds the motion by the played feedforward, and no ff_NN.csv is beside the trace: put it there, or record the controller's clock and use start = \"time\"",
                    path.display()
                ))
            })?;
            let y_m = tr.signal("y_m").expect("y_m is always mapped");
            let (on, x, target) = match (tr.signal("r"), expected_y_m) {
                (Some(r), _) => ("recorded r vs played r", r, ff.r.as_slice()),
                (None, Some(e)) if e.len() == ff.len() => ("y_m vs model y_m", y_m, e),
                _ => ("y_m vs played r", y_m, ff.r.as_slice()),
            };
            let need = dec * (ff.len().saturating_sub(1)) + 1;
            if ff.len() < 2 || n_tr < need {
                return Err(short_error(
                    path,
                    last_line,
                    n_tr,
                    dec,
                    dt,
                    ff.len(),
                    "in all",
                ));
            }
            let (s, rms) = best_shift(x, target, dec);
            (s, Some(on.to_string()), Some(rms * 1e3))
        }
    };
    if i0 >= n_tr {
        return Err(short_error(
            path,
            last_line,
            0,
            dec,
            dt,
            played.map_or(0, |f| f.len()),
            FROM_START,
        ));
    }
    let n = match played {
        Some(ff) => {
            if i0 + dec * (ff.len().saturating_sub(1)) >= n_tr {
                return Err(short_error(
                    path,
                    last_line,
                    n_tr - i0.min(n_tr),
                    dec,
                    dt,
                    ff.len(),
                    FROM_START,
                ));
            }
            ff.len()
        }
        None => (n_tr - 1 - i0) / dec + 1,
    };
    let pick = |v: &[f64]| -> Vec<f64> { (0..n).map(|k| v[i0 + dec * k]).collect() };
    let mut from_ff = Vec::new();
    let mut res = Resolution::default();
    let mut recorded_or_played = |name: &str,
                                  ff_col: Option<&Vec<f64>>,
                                  q: &mut f64|
     -> Result<Vec<f64>> {
        match tr.column(name) {
            Some(c) => {
                *q = c.quantum;
                Ok(pick(&c.values))
            }
            None => match ff_col {
                Some(v) => {
                    from_ff.push(name.to_string());
                    Ok(v.clone())
                }
                None => Err(Error::Usage(format!(
                    "{}: [trace] maps no `{name}` and no ff_NN.csv is beside the trace to take it from: map the column, or put the played feedforward beside the trial",
                    path.display()
                ))),
            },
        }
    };
    let r_d = recorded_or_played("r_d", played.map(|f| &f.r_d), &mut res.r_d)?;
    let r = recorded_or_played("r", played.map(|f| &f.r), &mut res.r)?;
    let u = recorded_or_played("u", played.map(|f| &f.u), &mut res.u)?;
    let trial = Trial {
        ts,
        r_d,
        r,
        u,
        y_m: pick(tr.signal("y_m").expect("mapped")),
        y_t: pick(tr.signal("y_t").expect("mapped")),
        u_c: tr.signal("u_c").map(pick),
        tau: tr.signal("tau").map(pick),
    };
    let report = TraceReport {
        file: path.display().to_string(),
        trace_rate_hz: 1.0 / dt,
        decimation: dec,
        start: m.start,
        matched_on,
        start_shift_samples: i0,
        start_shift_s: i0 as f64 * dt,
        cut_after_samples: n_tr - (i0 + dec * (n - 1)) - 1,
        match_rms_um: match_rms,
        from_feedforward: from_ff,
        resolution: res,
        sample_lines: (0..n).map(|k| tr.lines[i0 + dec * k]).collect(),
        fields: tr.fields(),
    };
    Ok((trial, report))
}

/// A trace read whole, decimated to the controller's samples: the record
/// of an experiment that played no feedforward (`milc identify`'s), so
/// there is nothing to cut it by and every sample from the first line on
/// is kept.
#[derive(Debug, Clone)]
pub struct WholeTrace {
    /// The signals asked for, in milc's units, at the controller's rate.
    signals: Vec<(&'static str, Vec<f64>)>,
    /// Every `decimation`-th trace sample is kept.
    pub decimation: usize,
    /// The trace's own rate, Hz.
    pub trace_rate_hz: f64,
    /// The trace file's line of each kept sample.
    pub sample_lines: Vec<usize>,
}

impl WholeTrace {
    /// A signal asked for, when the mapping has it.
    pub fn take(&mut self, name: &str) -> Option<Vec<f64>> {
        let i = self.signals.iter().position(|(n, _)| *n == name)?;
        Some(self.signals.swap_remove(i).1)
    }
}

/// Read `path` through `m` whole, decimated to the controller period `ts`,
/// with the signals `required` (each must be mapped: there is no played
/// feedforward to take them from, so a missing one is refused naming its
/// key) and those of `optional` that are mapped. `what` names the use in
/// messages (e.g. "an identification record").
pub fn read_whole(
    path: &Path,
    m: &TraceMapping,
    ts: f64,
    required: &[&str],
    optional: &[&str],
    what: &str,
) -> Result<WholeTrace> {
    for name in required {
        if m.channel(name).is_none() {
            return Err(Error::Usage(format!(
                "{}: read through [trace] as {what}, it needs `{name}`, and [trace] maps none (there is no played ff_NN.csv to take it from): add `{name} = {{ column = \"...\", scale = ... }}` to [trace]",
                path.display()
            )));
        }
    }
    let bytes = super::read::read_input(path)?;
    let tr = parse_trace(&bytes, path, m)?;
    let (dec, dt) = decimation(&tr, path, ts)?;
    let n = (tr.len() - 1) / dec + 1;
    let signals = required
        .iter()
        .chain(optional)
        .filter_map(|name| {
            let (key, c) = tr.signals.iter().find(|(n, _)| n == name)?;
            Some((*key, (0..n).map(|k| c.values[dec * k]).collect()))
        })
        .collect();
    Ok(WholeTrace {
        signals,
        decimation: dec,
        trace_rate_hz: 1.0 / dt,
        sample_lines: (0..n).map(|k| tr.lines[dec * k]).collect(),
    })
}

/// The integer ratio of the trace's rate to the controller's (`1 / ts`),
/// and the trace period; any other ratio is refused naming both rates.
/// The ratio is allowed to miss an integer by the time column's printed
/// resolution over the whole trace (and 1e-6 for the clocks' rounding).
fn decimation(tr: &TraceTable, path: &Path, ts: f64) -> Result<(usize, f64)> {
    let n_tr = tr.len();
    let dt = tr.period.unwrap_or(ts);
    let ratio = ts / dt;
    let dec = ratio.round();
    let tcol = tr.time.as_ref();
    let tol = 1e-6 + tcol.map_or(0.0, |t| 2.0 * t.quantum / ((n_tr - 1) as f64 * dt));
    if dec < 1.0 || (ratio - dec).abs() > tol * dec {
        return Err(Error::input(
            path,
            tr.lines[1],
            tcol.map_or(0, |t| t.field + 1),
            format!(
                "(time): the trace runs at {} Hz, the controller at {} Hz ([axis] sample_rate_hz): milc decimates a trace only at an integer multiple of the controller's rate; record at {} Hz or a multiple of it",
                1.0 / dt,
                1.0 / ts,
                1.0 / ts
            ),
        ));
    }
    Ok((dec as usize, dt))
}

const FROM_START: &str = "from the start of the motion on";

/// `have` trace samples (`whence`: counted from the located start, or "in
/// all" before a start is found) against the played feedforward's `n_ff`.
fn short_error(
    path: &Path,
    line: usize,
    have: usize,
    dec: usize,
    dt: f64,
    n_ff: usize,
    whence: &str,
) -> Error {
    Error::input(
        path,
        line,
        0,
        // One unit for both counts: the controller's samples (a trace at
        // twice the rate held "5995 samples" against "4328").
        format!(
            "the trace holds {} controller samples ({have} at the trace's {:.0} Hz, {:.6} s) {whence}, the played feedforward {n_ff} samples ({:.6} s): the trace ends before the motion does; record the whole trial",
            have / dec.max(1),
            1.0 / dt,
            have as f64 * dt,
            (n_ff as f64) * dec as f64 * dt
        ),
    )
}

/// The trace sample `s` where the played reference `r` starts: the shift
/// minimising `sum_k (x[s + m k] - r[k] - b)^2` over integer `s` and a
/// constant `b` (an encoder offset or homing position must not move the
/// cut). Returns `s` and the RMS of the residual there.
///
/// Matching `y_m` against `r` needs no model: `y_m` follows `r` up to the
/// tracking error `e_c` (eq. 25), and the criterion's minimum sits at the
/// true start as long as the lag-like part of `e_c` is below half a trace
/// period (the criterion grows like `(v dt)^2` per sample of shift at
/// velocity `v`, and `e_c` moves its minimum by `<e_c v> / <v^2> / dt`
/// samples). With a recorded `r` the match is exact.
///
/// The correlation term is computed for every shift by FFT (one per phase
/// of the decimation), the three best shifts are then evaluated directly
/// (the FFT's rounding is far below the criterion's step, and the direct
/// sum makes the choice exact).
pub fn best_shift(x: &[f64], r: &[f64], m: usize) -> (usize, f64) {
    let n = r.len();
    let last = x.len() - m * (n - 1); // shifts 0..last
    let mean_r = r.iter().sum::<f64>() / n as f64;
    let mean_x = x.iter().sum::<f64>() / x.len() as f64;
    let rc: Vec<f64> = r.iter().map(|v| v - mean_r).collect();
    let xc: Vec<f64> = x.iter().map(|v| v - mean_x).collect();
    let sr: f64 = rc.iter().sum();
    let srr: f64 = rc.iter().map(|v| v * v).sum();
    let mut crit = vec![f64::INFINITY; last];
    let mut planner = realfft::RealFftPlanner::<f64>::new();
    for p in 0..m.min(last) {
        let xp: Vec<f64> = xc[p..].iter().step_by(m).copied().collect();
        let lags = (last - p).div_ceil(m);
        if lags == 0 {
            continue;
        }
        let size = (xp.len() + n).next_power_of_two();
        let fwd = planner.plan_fft_forward(size);
        let inv = planner.plan_fft_inverse(size);
        let mut a = vec![0.0; size];
        a[..xp.len()].copy_from_slice(&xp);
        let mut b = vec![0.0; size];
        for (k, v) in rc.iter().enumerate() {
            b[(size - k) % size] = *v; // time-reversed: the product gives the correlation
        }
        let mut fa = fwd.make_output_vec();
        let mut fb = fwd.make_output_vec();
        fwd.process(&mut a, &mut fa).expect("fft sizes");
        fwd.process(&mut b, &mut fb).expect("fft sizes");
        for (x, y) in fa.iter_mut().zip(&fb) {
            *x *= y;
        }
        let mut c = inv.make_output_vec();
        inv.process(&mut fa, &mut c).expect("fft sizes");
        // Running sums of xp over the window of n samples.
        let (mut sx, mut sxx) = (0.0, 0.0);
        for v in &xp[..n] {
            sx += v;
            sxx += v * v;
        }
        for j in 0..lags {
            if j > 0 {
                let (o, i) = (xp[j - 1], xp[j + n - 1]);
                sx += i - o;
                sxx += i * i - o * o;
            }
            let cj = c[j] / size as f64;
            let e = sxx - 2.0 * cj + srr - (sx - sr).powi(2) / n as f64;
            crit[p + m * j] = e;
        }
    }
    let exact = |s: usize| -> f64 {
        let d: Vec<f64> = (0..n).map(|k| xc[s + m * k] - rc[k]).collect();
        let mean = d.iter().sum::<f64>() / n as f64;
        d.iter().map(|v| (v - mean).powi(2)).sum::<f64>()
    };
    let mut order: Vec<usize> = (0..last).collect();
    order.sort_by(|&a, &b| crit[a].total_cmp(&crit[b]));
    let (s, e) = order
        .iter()
        .take(3)
        .map(|&s| (s, exact(s)))
        .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
        .expect("at least one shift");
    (s, (e / n as f64).sqrt())
}

/// A recorded trial as `learn` reads it: through `mapping` when the config
/// has a `[trace]` section, else as milc's own CSV. Returns the trial, the
/// resolution it recorded `r_d`, `r`, `u` to (for
/// [`Trial::check_played_within`]), and what the trace reading did.
pub fn read_recorded(
    path: &Path,
    mapping: Option<&TraceMapping>,
    ts: f64,
    played: Option<Played>,
) -> Result<(Trial, Resolution, Option<TraceReport>)> {
    match mapping {
        Some(m) => {
            let (t, rep) = read_trial(path, m, ts, played)?;
            Ok((t, rep.resolution, Some(rep)))
        }
        None => {
            let (t, res) = Trial::read_with_resolution(path, Some(ts))?;
            Ok((t, res, None))
        }
    }
}
