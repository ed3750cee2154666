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
    read_csv_with_gaps(path, required, optional, &[])
}

/// Parse CSV bytes; `path` is only used in messages.
pub fn parse_csv(bytes: &[u8], path: &Path, required: &[&str], optional: &[&str]) -> Result<Table> {
    parse_csv_with_gaps(bytes, path, required, optional, &[])
}

/// Read a CSV file whose columns named in `gaps` may hold empty cells
/// ("not estimated"), read as NaN; every other cell must be a number.
///
/// A large file is read in blocks, never whole (a 1e6-sample trial is 90 MB
/// of text and 48 MB of numbers: holding both doubled learn's memory), its
/// two halves on two threads; anything the block reader does not take as
/// plain numbers (quotes, a bad cell) is read again whole by
/// [`parse_csv_with_gaps`], which names the error.
pub fn read_csv_with_gaps(
    path: &Path,
    required: &[&str],
    optional: &[&str],
    gaps: &[&str],
) -> Result<Table> {
    if let Some(t) = stream::read(path, required, optional, gaps) {
        return Ok(t);
    }
    let bytes = super::read::read_input(path)?;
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
    let cols = Columns::from_header(bytes, path, required, optional, gaps)?;
    let body = &bytes[cols.body_start.min(bytes.len())..];
    let chunk = cols.parse_body(body, cols.body_line, PARALLEL_PARSE_BYTES)?;
    cols.finish(chunk, required)
}

/// A body at least this large is parsed on two threads (about 10^5 rows of
/// a trial): below it the thread costs more than it saves.
const PARALLEL_PARSE_BYTES: usize = 4 << 20;

/// The header of a table: which fields are read, and where the body starts.
struct Columns<'a> {
    path: &'a Path,
    names: Vec<String>,
    /// 0-based field number of each column read.
    field_index: Vec<usize>,
    /// Per column read: may it hold empty cells (NaN)?
    gap: Vec<bool>,
    /// Fields in the header: every row must have as many.
    n_fields: usize,
    /// Byte offset of the first row in the text given (a BOM included).
    body_start: usize,
    /// Line of the first row's first byte.
    body_line: usize,
}

/// Rows parsed from one piece of a body.
struct Chunk {
    data: Vec<Vec<f64>>,
    rows: usize,
    /// Per column: the smallest exponent `q` of a non-zero cell's text
    /// resolution `10^q` ([`text_quantum`]); `i32::MAX` when none.
    min_exp: Vec<i32>,
    /// Line of the first row (0 if none).
    first_line: usize,
    /// Lines of every row, kept only when they are not consecutive.
    lines: Option<Vec<usize>>,
    /// The line just after the piece (its first line plus its line ends).
    next_line: usize,
}

impl Chunk {
    fn new(columns: usize, capacity: usize, first_line: usize) -> Chunk {
        Chunk {
            data: (0..columns).map(|_| Vec::with_capacity(capacity)).collect(),
            rows: 0,
            min_exp: vec![i32::MAX; columns],
            first_line: 0,
            lines: None,
            next_line: first_line,
        }
    }

    /// Count a row on `line`, keeping every row's line once one is skipped.
    fn row_at(&mut self, line: usize) {
        match &mut self.lines {
            Some(l) => l.push(line),
            None if self.rows > 0 && line != self.first_line + self.rows => {
                let mut l: Vec<usize> = (0..self.rows).map(|k| self.first_line + k).collect();
                l.push(line);
                self.lines = Some(l);
            }
            None => {}
        }
        if self.rows == 0 {
            self.first_line = line;
        }
        self.rows += 1;
    }

    /// The same rows, `by` lines further down the file.
    fn moved_by(mut self, by: usize) -> Chunk {
        self.first_line += by;
        if let Some(l) = &mut self.lines {
            l.iter_mut().for_each(|x| *x += by);
        }
        self.next_line += by;
        self
    }

    /// This chunk's rows followed by `next`'s.
    fn append(mut self, next: Chunk) -> Chunk {
        if next.rows == 0 {
            self.next_line = next.next_line;
            return self;
        }
        if self.rows == 0 {
            return next;
        }
        let consecutive = self.lines.is_none()
            && next.lines.is_none()
            && next.first_line == self.first_line + self.rows;
        if !consecutive {
            let (first, rows) = (self.first_line, self.rows);
            let mut lines = self
                .lines
                .take()
                .unwrap_or_else(|| (0..rows).map(|k| first + k).collect());
            match next.lines {
                Some(l) => lines.extend(l),
                None => lines.extend((0..next.rows).map(|k| next.first_line + k)),
            }
            self.lines = Some(lines);
        }
        for (c, col) in next.data.into_iter().enumerate() {
            self.data[c].extend_from_slice(&col);
            self.min_exp[c] = self.min_exp[c].min(next.min_exp[c]);
        }
        self.rows += next.rows;
        self.next_line = next.next_line;
        self
    }
}

impl<'a> Columns<'a> {
    /// Read the header row of `bytes` (the file, or a first block of it
    /// holding the header): every column asked for present, no name twice.
    fn from_header(
        bytes: &[u8],
        path: &'a Path,
        required: &[&str],
        optional: &[&str],
        gaps: &[&str],
    ) -> Result<Columns<'a>> {
        let bom = if bytes.starts_with(b"\xEF\xBB\xBF") {
            3
        } else {
            0
        };
        let text = &bytes[bom..];
        if text.iter().all(|b| b.is_ascii_whitespace()) {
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
            .from_reader(text);
        let headers = rdr
            .byte_headers()
            .map_err(|e| csv_error(path, &e, 0))?
            .clone();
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
        let pos = rdr.position();
        Ok(Columns {
            path,
            gap: names.iter().map(|n| gaps.contains(&n.as_str())).collect(),
            names,
            field_index,
            n_fields: headers.len(),
            body_start: bom + pos.byte() as usize,
            body_line: pos.line() as usize,
        })
    }

    /// The table of the rows read, with the checks that need all of them.
    fn finish(self, mut chunk: Chunk, required: &[&str]) -> Result<Table> {
        if chunk.rows == 0 && !self.names.is_empty() {
            return Err(Error::input(
                self.path,
                2,
                0,
                format!("the file has a header but no data rows: expected one row per sample with the columns {required:?}"),
            ));
        }
        Ok(Table {
            path: self.path.to_path_buf(),
            names: self.names,
            first_data_line: chunk.first_line,
            row_lines: chunk.lines.take(),
            field_index: self.field_index,
            quanta: chunk
                .min_exp
                .iter()
                .map(|&q| if q == i32::MAX { 0.0 } else { 10f64.powi(q) })
                .collect(),
            data: chunk.data,
        })
    }

    /// The rows of the whole body (its first byte on line `body_line`), on
    /// two threads from `parallel_from` bytes. A quoted field could hold a
    /// line end, so a body with any `"` is read in one piece.
    fn parse_body(&self, body: &[u8], body_line: usize, parallel_from: usize) -> Result<Chunk> {
        let quoted = body.contains(&b'"');
        let split = if body.len() >= parallel_from && !quoted {
            line_end_after(body, body.len() / 2)
        } else {
            None
        };
        let Some(at) = split else {
            return self.parse_rows(body, body_line, quoted);
        };
        let (a, b) = body.split_at(at);
        let (ra, rb) = std::thread::scope(|sc| {
            let h = sc.spawn(|| self.parse_rows(b, 1, false));
            let ra = self.parse_rows(a, body_line, false);
            (ra, h.join().expect("CSV parser panicked"))
        });
        self.joined(ra, rb, b)
    }

    /// The first half's rows and the second's (read with its lines counted
    /// from 1, moved once the first half has told how many lines it holds).
    /// The first bad row in the file is the one reported: a second half's
    /// error is read again where it lies, for its line.
    fn joined(&self, ra: Result<Chunk>, rb: Result<Chunk>, b: &[u8]) -> Result<Chunk> {
        let ra = ra?;
        let b_line = ra.next_line;
        let rb = match rb {
            Ok(rb) => rb.moved_by(b_line - 1),
            Err(_) => self.parse_rows(b, b_line, false)?,
        };
        Ok(ra.append(rb))
    }

    /// Parse the rows of `body` (no header), whose first byte is on line
    /// `first_line` of the file: by the plain-number fast path when it
    /// reads the whole piece, else (a bad cell, a quote, a lone `\r`) by
    /// the csv crate, whose reading is the reference and names the error.
    /// `quoted`: the piece holds a `"` (only the csv crate reads quotes).
    fn parse_rows(&self, body: &[u8], first_line: usize, quoted: bool) -> Result<Chunk> {
        if !quoted {
            let mut chunk = Chunk::new(self.names.len(), body.len() / 48, first_line);
            if self.parse_plain_into(&mut chunk, body).is_some() {
                return Ok(chunk);
            }
        }
        self.parse_csv_rows(body, first_line)
    }

    /// The fast path for the files milc and drives write: unquoted numbers,
    /// rows ended by `\n` or `\r\n`, blank lines skipped; exactly the csv
    /// crate's reading of such text (RFC 4180 without quotes), in one pass
    /// over the bytes with no UTF-8 check (a cell [`parse_number`] reads
    /// plainly is ASCII; any other is checked by the general parse, and
    /// the fields not read are not looked at, as by the csv crate's byte
    /// records). Appends the rows of
    /// `body` (which starts on line `chunk.next_line` and holds no `"`) to
    /// `chunk`; `None` at the first thing it does not read as a good number
    /// (the csv path then reports it), with `chunk` then half-filled.
    fn parse_plain_into(&self, chunk: &mut Chunk, body: &[u8]) -> Option<()> {
        let mut slot = vec![usize::MAX; self.n_fields];
        for (c, &fi) in self.field_index.iter().enumerate() {
            slot[fi] = c;
        }
        let mut line = chunk.next_line;
        let (mut start, mut fi) = (0usize, 0usize);
        let n = body.len();
        // One scan of the bytes: a `,` ends a cell, a `\n` a cell and a
        // row, and so does the body's end. A cell read starts with its
        // number: the number's scan finds the cell's end ([`read_number`]).
        loop {
            let wanted = slot.get(fi).copied().unwrap_or(usize::MAX);
            let (i, parsed) = match (wanted != usize::MAX)
                .then(|| read_number(&body[start..]))
                .flatten()
            {
                Some((v, q, sep)) => (start + sep, Some((v, q))),
                None => {
                    let mut i = start;
                    while i < n && body[i] != b',' && body[i] != b'\n' {
                        i += 1;
                    }
                    (i, None)
                }
            };
            let b = if i < n { body[i] } else { b'\n' };
            let mut cell = &body[start..i];
            start = i + 1;
            if b == b'\n' {
                cell = cell.strip_suffix(b"\r").unwrap_or(cell);
                if fi == 0 && cell.is_empty() {
                    // A blank line (also the end of a piece ending in `\n`).
                    if i >= n {
                        break;
                    }
                    line += 1;
                    continue;
                }
            }
            let c = *slot.get(fi)?;
            fi += 1;
            if c != usize::MAX {
                let cell = trim_blanks(cell);
                if parsed.is_none() && cell.is_empty() && self.gap[c] {
                    chunk.data[c].push(f64::NAN);
                } else {
                    let (v, q) = match parsed {
                        Some(p) => p,
                        None => parse_number(cell)?,
                    };
                    if !(v.is_finite() && v.abs() <= MAX_ABS_VALUE) {
                        return None;
                    }
                    if v != 0.0 {
                        chunk.min_exp[c] = chunk.min_exp[c].min(q);
                    }
                    chunk.data[c].push(v);
                }
            }
            if b == b'\n' {
                if fi != self.n_fields {
                    return None;
                }
                fi = 0;
                chunk.row_at(line);
                if i >= n {
                    break;
                }
                line += 1;
            }
        }
        chunk.next_line = line;
        Some(())
    }

    /// The rows of `body` as the csv crate reads them, with every check and
    /// its message.
    fn parse_csv_rows(&self, body: &[u8], first_line: usize) -> Result<Chunk> {
        let (path, names) = (self.path, &self.names);
        let mut rdr = csv::ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .from_reader(body);
        let mut chunk = Chunk::new(names.len(), body.len() / 64, first_line);
        let mut record = csv::ByteRecord::new();
        let mut at = LineCounter {
            byte: 0,
            line: first_line,
        };
        loop {
            match rdr.read_byte_record(&mut record) {
                Ok(false) => break,
                Ok(true) => {}
                Err(e) => return Err(csv_error(path, &e, first_line - 1)),
            }
            // The csv crate's own line count skips blank lines; the byte
            // offset is right, so the line is counted from it.
            let line = at.line_of(body, record.position().map_or(0, |p| p.byte() as usize));
            if record.len() != self.n_fields {
                return Err(Error::input(
                    path,
                    line,
                    0,
                    format!(
                        "row has {} fields, the header has {}: a truncated or malformed line (was the recording cut off?); complete or delete the line",
                        record.len(),
                        self.n_fields
                    ),
                ));
            }
            chunk.row_at(line);
            for (c, &fi) in self.field_index.iter().enumerate() {
                let field = record[fi].trim_ascii();
                if field.is_empty() && self.gap[c] {
                    chunk.data[c].push(f64::NAN);
                    continue;
                }
                let (v, q) = parse_cell(field).ok_or_else(|| {
                    let s = String::from_utf8_lossy(field);
                    let msg = if s.trim().is_empty() {
                        format!("({}): empty cell, expected a number", names[c])
                    } else {
                        format!(
                            "({}): expected a number, found {:?}; write plain numbers with a `.` decimal point, no units",
                            names[c],
                            shorten(&s)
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
                            shorten(&String::from_utf8_lossy(field))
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
                    chunk.min_exp[c] = chunk.min_exp[c].min(q);
                }
                chunk.data[c].push(v);
            }
        }
        chunk.next_line = at.line_of(body, body.len());
        Ok(chunk)
    }
}

/// The offset just after the first `\n` at or after `from`, if any.
fn line_end_after(body: &[u8], from: usize) -> Option<usize> {
    body.get(from..)?
        .iter()
        .position(|&b| b == b'\n')
        .map(|i| from + i + 1)
}

/// Reading a large file in blocks (see [`read_csv_with_gaps`]).
mod stream;

/// The line of a byte offset, counted forward (offsets only grow).
struct LineCounter {
    byte: usize,
    line: usize,
}

impl LineCounter {
    /// The line of the record that starts at or after `byte` (line ends
    /// before it skipped, as the reader skips blank lines): `\n`, `\r\n`
    /// and a lone `\r` each end one line.
    fn line_of(&mut self, body: &[u8], byte: usize) -> usize {
        let ends =
            |b: &[u8], k: usize| b[k] == b'\n' || (b[k] == b'\r' && b.get(k + 1) != Some(&b'\n'));
        while self.byte < byte.min(body.len()) {
            self.line += usize::from(ends(body, self.byte));
            self.byte += 1;
        }
        while self.byte < body.len() && matches!(body[self.byte], b'\n' | b'\r') {
            self.line += usize::from(ends(body, self.byte));
            self.byte += 1;
        }
        self.line
    }
}

mod cell;
pub use cell::text_quantum;
use cell::{parse_cell, parse_number, read_number, shorten, trim_blanks};

/// A csv error as an input error; `line_offset` is added to the reader's
/// line (a reader over a piece of the body counts from that piece's start).
fn csv_error(path: &Path, e: &csv::Error, line_offset: usize) -> Error {
    match e.kind() {
        csv::ErrorKind::UnequalLengths {
            pos,
            expected_len,
            len,
        } => {
            let line = pos.as_ref().map_or(0, |p| p.line() as usize + line_offset);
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
            let line = pos.as_ref().map_or(0, |p| p.line() as usize + line_offset);
            Error::input(path, line, err.field() + 1, "invalid UTF-8 text")
        }
        csv::ErrorKind::Io(err) => {
            Error::io(path, std::io::Error::new(err.kind(), err.to_string()))
        }
        _ => Error::input(path, 0, 0, e.to_string()),
    }
}

mod format;
pub use format::{check_writable, format_csv, time_column};

#[cfg(test)]
mod tests;
