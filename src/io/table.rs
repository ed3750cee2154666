//! CSV tables read by header name (SPEC "Files").
//!
//! One header row, comma separated, `.` decimal point, columns in any order,
//! extra columns ignored (and not even parsed: only the columns asked for are
//! converted, which keeps a million-row trial fast). A UTF-8 BOM and CRLF line
//! ends are accepted. Every error names the file, the line and the column
//! (1-based field number) and the column's name.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Largest magnitude accepted in any cell. Finite values such as 1e300 are
/// no feed-drive signal (1e9 mm is a thousand kilometres, 1e9 mm/s or cmd far
/// beyond any drive): they are a corrupt cell or a unit error, and would
/// overflow the update's squares to infinity. So they are refused, like NaN.
pub const MAX_ABS_VALUE: f64 = 1e9;

/// Columns of one CSV file, by name, all of the same length.
#[derive(Debug, Clone)]
pub struct Table {
    pub path: PathBuf,
    names: Vec<String>,
    data: Vec<Vec<f64>>,
    /// 0-based field number of each column in the file.
    field_index: Vec<usize>,
    /// Line number (1-based) of the first data row, for messages after reading.
    first_data_line: usize,
    /// The line of every data row, kept only when rows are not consecutive
    /// (blank lines between them, which the reader skips), so that messages
    /// after reading still point at the right line.
    row_lines: Option<Vec<usize>>,
    /// Per column: the step its text resolves (see [`text_quantum`]).
    quanta: Vec<f64>,
}

impl Table {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.data.first().map_or(0, |c| c.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// A column that was read, if the file has it.
    pub fn get(&self, name: &str) -> Option<&[f64]> {
        self.names
            .iter()
            .position(|n| n == name)
            .map(|i| self.data[i].as_slice())
    }

    /// A required column (present by construction when it was in `required`).
    pub fn col(&self, name: &str) -> &[f64] {
        self.get(name).unwrap_or_else(|| {
            panic!(
                "column {name} was not requested from {}",
                self.path.display()
            )
        })
    }

    /// Take a column out of the table (avoids a copy for large files).
    pub fn take(&mut self, name: &str) -> Option<Vec<f64>> {
        let i = self.names.iter().position(|n| n == name)?;
        Some(std::mem::take(&mut self.data[i]))
    }

    /// The line of data row `k` (0-based) in the file, for messages.
    pub fn line_of_row(&self, k: usize) -> usize {
        match &self.row_lines {
            Some(lines) => lines.get(k).copied().unwrap_or(0),
            None => self.first_data_line + k,
        }
    }

    /// Check that `t` starts at 0 and is uniform with period `ts`
    /// (1e-6 relative, SPEC). With `ts = None` the period is taken from the
    /// first step. Returns the period.
    pub fn check_time(&self, ts: Option<f64>) -> Result<f64> {
        let t = self.col("t");
        let col = self.column_number("t");
        let n = t.len();
        if n < 2 {
            return Err(Error::input(
                &self.path,
                self.line_of_row(0),
                col,
                format!("(t): need at least 2 samples to know the sample period, found {n}"),
            ));
        }
        let given = ts.is_some();
        let ts = ts.unwrap_or(t[1] - t[0]);
        if !(ts > 0.0) {
            return Err(Error::input(
                &self.path,
                self.line_of_row(1),
                col,
                "(t): time must increase".to_string(),
            ));
        }
        let tol = 1e-6;
        for (k, &tk) in t.iter().enumerate() {
            let want = k as f64 * ts;
            if (tk - want).abs() > tol * want.max(ts) {
                let what = if k == 0 {
                    format!("(t): time must start at 0, found {tk}; t is the time since the first sample")
                } else if tk <= t[k - 1] && given && self.time_resolution() > 0.5 * ts {
                    format!(
                        "(t): found {tk} after {}: t is written with too few decimals (to {} s) to resolve the sample period {ts} s; write t with more decimals (milc writes every digit)",
                        t[k - 1],
                        self.time_resolution()
                    )
                } else if tk <= t[k - 1] {
                    format!(
                        "(t): time must increase, found {tk} after {}: a duplicated or out-of-order row?",
                        t[k - 1]
                    )
                } else if k == 1 && given && ((tk / ts) / 1000.0 - 1.0).abs() < 1e-3 {
                    format!(
                        "(t): the sample period is {tk} where the config says {ts} s: t looks like milliseconds; write t in seconds (or read the file through [trace] with time = {{ column = \"...\", scale = 1e-3 }})"
                    )
                } else if k == 1 && given {
                    format!(
                        "(t): the sample period is {tk} s ({} Hz) but the config says {ts} s (sample_rate_hz = {}; with --model: the model's ts): record at the configured rate or fix [axis] sample_rate_hz",
                        1.0 / tk,
                        1.0 / ts
                    )
                } else {
                    let step = tk - t[k - 1];
                    format!(
                        "(t): time is not uniform with period {ts} s ({} Hz): expected {want}, found {tk} (step {step} s)",
                        1.0 / ts
                    )
                };
                return Err(Error::input(&self.path, self.line_of_row(k), col, what));
            }
        }
        Ok(ts)
    }

    /// The resolution of a column's text: the finest [`text_quantum`] of
    /// its non-zero cells (a cell `1.2` in a column rounded to 4 decimals
    /// just happens to lie on a coarser grid); 0 for a column not read or
    /// all zero. A trial written with 4 decimals of mm records `r` to
    /// 0.1 um, one from milc (ryu) to the last bit.
    pub fn quantum(&self, name: &str) -> f64 {
        self.names
            .iter()
            .position(|n| n == name)
            .map_or(0.0, |i| self.quanta[i])
    }

    /// The resolution of the time column's text (0 if unknown).
    fn time_resolution(&self) -> f64 {
        self.quantum("t")
    }

    /// 1-based field number of a column in the file (0 if unknown).
    pub fn column_number(&self, name: &str) -> usize {
        self.names
            .iter()
            .position(|n| n == name)
            .map_or(0, |i| self.field_index[i] + 1)
    }
}

/// Read the columns `required` (an error if absent) and `optional` of a CSV file.
pub fn read_csv(path: &Path, required: &[&str], optional: &[&str]) -> Result<Table> {
    let bytes = super::read::read_input(path)?;
    parse_csv(&bytes, path, required, optional)
}

/// Parse CSV bytes; `path` is only used in messages.
pub fn parse_csv(bytes: &[u8], path: &Path, required: &[&str], optional: &[&str]) -> Result<Table> {
    parse_csv_with_gaps(bytes, path, required, optional, &[])
}

/// Read a CSV file whose columns named in `gaps` may hold empty cells
/// ("not estimated"), read as NaN; every other cell must be a number.
pub fn read_csv_with_gaps(
    path: &Path,
    required: &[&str],
    optional: &[&str],
    gaps: &[&str],
) -> Result<Table> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_csv_with_gaps(&bytes, path, required, optional, gaps)
}

/// [`parse_csv`], with empty cells allowed (as NaN) in the columns `gaps`.
pub fn parse_csv_with_gaps(
    bytes: &[u8],
    path: &Path,
    required: &[&str],
    optional: &[&str],
    gaps: &[&str],
) -> Result<Table> {
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    if bytes.iter().all(|b| b.is_ascii_whitespace()) {
        return Err(Error::input(
            path,
            1,
            0,
            format!("the file is empty: expected a header row with the columns {required:?} and data rows below it"),
        ));
    }
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(false)
        .from_reader(bytes);
    let headers = rdr.byte_headers().map_err(|e| csv_error(path, &e))?.clone();
    let header_names: Vec<String> = headers
        .iter()
        .map(|h| String::from_utf8_lossy(h).trim().to_string())
        .collect();
    // Duplicated names make "the column y_t" ambiguous: refuse them.
    for (i, h) in header_names.iter().enumerate() {
        if let Some(j) = header_names[..i].iter().position(|o| o == h) {
            if !h.is_empty() {
                return Err(Error::input(
                    path,
                    1,
                    i + 1,
                    format!(
                        "column {h:?} appears twice (fields {} and {}); rename or delete one of them",
                        j + 1,
                        i + 1
                    ),
                ));
            }
        }
    }
    let mut names = Vec::new();
    let mut field_index = Vec::new();
    for &want in required {
        match header_names.iter().position(|h| h == want) {
            Some(i) => {
                names.push(want.to_string());
                field_index.push(i);
            }
            None => {
                let hint = if header_names.len() == 1 && header_names[0].contains(';') {
                    "; the file looks separated by `;`: milc reads comma-separated files with a `.` decimal point"
                } else {
                    "; add the column or fix the header's spelling"
                };
                return Err(Error::input(
                    path,
                    1,
                    0,
                    format!(
                    "missing required column {want:?}; the header has {:?}, this file needs {:?}{hint}",
                    header_names, required
                ),
                ));
            }
        }
    }
    for &want in optional {
        if let Some(i) = header_names.iter().position(|h| h == want) {
            names.push(want.to_string());
            field_index.push(i);
        }
    }
    let mut data: Vec<Vec<f64>> = vec![Vec::with_capacity(bytes.len() / 64); names.len()];
    let mut record = csv::ByteRecord::new();
    let mut first_data_line = 0;
    let mut row_lines: Option<Vec<usize>> = None;
    let mut quanta = vec![f64::INFINITY; names.len()];
    loop {
        match rdr.read_byte_record(&mut record) {
            Ok(false) => break,
            Ok(true) => {}
            Err(e) => return Err(csv_error(path, &e)),
        }
        let line = record.position().map_or(0, |p| p.line() as usize);
        let rows = data.first().map_or(0, |c| c.len());
        match &mut row_lines {
            Some(lines) => lines.push(line),
            None if first_data_line != 0 && line != first_data_line + rows => {
                let mut lines: Vec<usize> = (0..rows).map(|k| first_data_line + k).collect();
                lines.push(line);
                row_lines = Some(lines);
            }
            None => {}
        }
        if first_data_line == 0 {
            first_data_line = line;
        }
        for (c, &fi) in field_index.iter().enumerate() {
            let field = &record[fi];
            if field.trim_ascii().is_empty() && gaps.contains(&names[c].as_str()) {
                data[c].push(f64::NAN);
                continue;
            }
            let v = parse_f64(field).ok_or_else(|| {
                let s = String::from_utf8_lossy(field);
                let msg = if s.trim().is_empty() {
                    format!("({}): empty cell, expected a number", names[c])
                } else {
                    format!(
                        "({}): expected a number, found {:?}; write plain numbers with a `.` decimal point, no units",
                        names[c], s
                    )
                };
                Error::input(path, line, fi + 1, msg)
            })?;
            if !v.is_finite() {
                return Err(Error::input(
                    path,
                    line,
                    fi + 1,
                    format!(
                        "({}): value must be finite, found {:?}; a recording with NaN or inf is broken (sensor dropout?): re-record or repair the samples",
                        names[c],
                        String::from_utf8_lossy(field)
                    ),
                ));
            }
            if v.abs() > MAX_ABS_VALUE {
                return Err(Error::input(
                    path,
                    line,
                    fi + 1,
                    format!(
                        "({}): value {v:e} is beyond the sane bound |value| <= {MAX_ABS_VALUE:e} (mm, mm/s, cmd): a corrupt cell or wrong units; fix or re-export the file",
                        names[c]
                    ),
                ));
            }
            if v != 0.0 {
                quanta[c] = quanta[c].min(text_quantum(std::str::from_utf8(field).unwrap_or("")));
            }
            data[c].push(v);
        }
    }
    if data.first().is_none_or(|c| c.is_empty()) && !names.is_empty() {
        return Err(Error::input(
            path,
            2,
            0,
            format!("the file has a header but no data rows: expected one row per sample with the columns {required:?}"),
        ));
    }
    Ok(Table {
        path: path.to_path_buf(),
        names,
        data,
        first_data_line,
        row_lines,
        field_index,
        quanta: quanta
            .into_iter()
            .map(|q| if q.is_finite() { q } else { 0.0 })
            .collect(),
    })
}

/// The step a number's text resolves: `10^-d` for `d` decimals (with an
/// exponent, `10^(e-d)`), 1 for an integer. `"0.1235"` -> 1e-4, `"12"` -> 1,
/// `"1.5e-3"` -> 1e-4. Used to allow a recording the precision it was
/// written with (a trace in counts, a trial rounded to 0.1 um).
pub fn text_quantum(s: &str) -> f64 {
    let s = s.trim();
    let (mant, exp) = match s.find(['e', 'E']) {
        Some(i) => (&s[..i], s[i + 1..].parse::<i32>().unwrap_or(0)),
        None => (s, 0),
    };
    let decimals = mant.find('.').map_or(0, |i| mant.len() - i - 1) as i32;
    10f64.powi(exp - decimals)
}

/// A float from a CSV field, accepting surrounding spaces.
fn parse_f64(field: &[u8]) -> Option<f64> {
    let s = std::str::from_utf8(field).ok()?.trim();
    if s.is_empty() {
        return None;
    }
    s.parse::<f64>().ok()
}

fn csv_error(path: &Path, e: &csv::Error) -> Error {
    match e.kind() {
        csv::ErrorKind::UnequalLengths {
            pos,
            expected_len,
            len,
        } => {
            let line = pos.as_ref().map_or(0, |p| p.line() as usize);
            Error::input(
                path,
                line,
                0,
                format!(
                    "row has {len} fields, the header has {expected_len}: a truncated or malformed line (was the recording cut off?); complete or delete the line"
                ),
            )
        }
        csv::ErrorKind::Utf8 { pos, err } => {
            let line = pos.as_ref().map_or(0, |p| p.line() as usize);
            Error::input(path, line, err.field() + 1, "invalid UTF-8 text")
        }
        csv::ErrorKind::Io(err) => {
            Error::io(path, std::io::Error::new(err.kind(), err.to_string()))
        }
        _ => Error::input(path, 0, 0, e.to_string()),
    }
}

/// Refuse to write what milc's own readers would reject (issue 15: a
/// 9.99e8 mm step through `init`, or `y_t = -1e9` through `learn`, wrote
/// files that the next command called corrupt): every value finite and
/// within [`MAX_ABS_VALUE`]. `what` names the file in the message.
pub fn check_writable(what: &Path, columns: &[(&str, &[f64])]) -> Result<()> {
    for (name, col) in columns {
        if let Some(k) = col
            .iter()
            .position(|v| !(v.is_finite() && v.abs() <= MAX_ABS_VALUE))
        {
            return Err(Error::Usage(format!(
                "{}: not written: sample {k} of {name} would be {:e}, beyond |value| <= {MAX_ABS_VALUE:e} that milc's readers accept (mm, mm/s, cmd); check the inputs' units and size",
                what.display(),
                col[k]
            )));
        }
    }
    Ok(())
}

/// Format columns as CSV text (header, then rows). Numbers use the shortest
/// representation that reads back to the same `f64` (ryu), so that the same
/// inputs always give byte-identical files.
///
/// Large tables are formatted in two halves on two threads (the rows are
/// independent); the bytes are the same as from one thread.
pub fn format_csv(columns: &[(&str, &[f64])]) -> Vec<u8> {
    let n = columns.first().map_or(0, |c| c.1.len());
    debug_assert!(columns.iter().all(|c| c.1.len() == n));
    let mut out = Vec::with_capacity(n * columns.len() * 22 + 64);
    for (i, (name, _)) in columns.iter().enumerate() {
        if i > 0 {
            out.push(b',');
        }
        out.extend_from_slice(name.as_bytes());
    }
    out.push(b'\n');
    if n < 100_000 {
        format_rows(columns, 0..n, &mut out);
        return out;
    }
    let half = n / 2;
    let second = std::thread::scope(|sc| {
        let h = sc.spawn(|| {
            let mut v = Vec::with_capacity((n - half) * columns.len() * 22);
            format_rows(columns, half..n, &mut v);
            v
        });
        format_rows(columns, 0..half, &mut out);
        h.join().expect("CSV formatter panicked")
    });
    out.extend_from_slice(&second);
    out
}

fn format_rows(columns: &[(&str, &[f64])], rows: std::ops::Range<usize>, out: &mut Vec<u8>) {
    let mut buf = ryu::Buffer::new();
    for k in rows {
        for (i, (_, col)) in columns.iter().enumerate() {
            if i > 0 {
                out.push(b',');
            }
            let v = col[k];
            if v.is_nan() {
                // An empty cell: "not estimated" (read back by `read_csv_with_gaps`).
            } else if v == 0.0 {
                out.extend_from_slice(b"0.0");
            } else {
                out.extend_from_slice(buf.format_finite(v).as_bytes());
            }
        }
        out.push(b'\n');
    }
}

/// The time column `t_k = k Ts`.
pub fn time_column(n: usize, ts: f64) -> Vec<f64> {
    (0..n).map(|k| k as f64 * ts).collect()
}
