//! A trace's text read through its mapping: the delimiter sniffed, the
//! column row found, every mapped cell a number in milc's units, the time
//! or sample column checked; still at the trace's own rate.

use std::path::Path;

use super::mapping::{ColumnRef, Delimiter, TraceMapping, SIGNALS};
use crate::error::{Error, Result};
use crate::io::table::{text_quantum, MAX_ABS_VALUE};

/// One column read from the trace, in milc's units.
#[derive(Debug, Clone)]
pub(super) struct Column {
    pub(super) values: Vec<f64>,
    /// 0-based field.
    pub(super) field: usize,
    /// The step the file's text resolves, in milc's units (`scale * 10^-decimals`).
    pub(super) quantum: f64,
}

/// A trace read through its mapping, still at the trace's own rate.
#[derive(Debug, Clone)]
pub struct TraceTable {
    /// The mapped signals (`y_m`, `y_t` always; the others when mapped).
    pub(super) signals: Vec<(&'static str, Column)>,
    /// The time column in seconds, when mapped.
    pub(super) time: Option<Column>,
    /// The trace period (s) from the time column; `None`: the controller's.
    pub period: Option<f64>,
    /// File line of every sample.
    pub(super) lines: Vec<usize>,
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

    pub(super) fn column(&self, name: &str) -> Option<&Column> {
        self.signals.iter().find(|s| s.0 == name).map(|s| &s.1)
    }

    /// The 1-based field of every signal read, the time column as `t`.
    pub(super) fn fields(&self) -> Vec<(String, usize)> {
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
    // Fields a data line has: the column row's, else the last line's.
    let expected_fields = match header {
        Some(_) => header_fields.len(),
        None => lines
            .iter()
            .rev()
            .map(|l| l.trim())
            .find(|l| !l.is_empty() && !l.starts_with('#') && *l != "EOF")
            .map_or(0, |l| delim.split(l).len()),
    };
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
                let foreign = (f.len() != expected_fields)
                    .then(|| foreign_delimiter(line, &delim, expected_fields))
                    .flatten();
                let msg = if let Some(other) = foreign {
                    // One `;` line in a tab trace was "a number with a unit" (issue 23).
                    format!(
                        "the line is {}-separated, the trace {}-separated: it has {} field(s) split at {}, {expected_fields} split at {} (a line from another tool, or an edit?); write it {}-separated or remove it",
                        other.name(),
                        delim.name(),
                        f.len(),
                        delim.name(),
                        other.name(),
                        delim.name()
                    )
                } else if fi >= f.len() {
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

/// The delimiter other than `delim` that splits `line` into the trace's
/// `expected` fields, if one does: the line was written by another tool.
fn foreign_delimiter(line: &str, delim: &Delimiter, expected: usize) -> Option<Delimiter> {
    [
        Delimiter::Char('\t'),
        Delimiter::Char(';'),
        Delimiter::Char(','),
        Delimiter::Whitespace,
    ]
    .into_iter()
    .find(|d| d != delim && expected > 1 && d.split(line).len() == expected)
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
