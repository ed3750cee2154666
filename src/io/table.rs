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
    /// over the bytes with no per-cell UTF-8 check. Appends the rows of
    /// `body` (which starts on line `chunk.next_line` and holds no `"`) to
    /// `chunk`; `None` at the first thing it does not read as a good number
    /// (the csv path then reports it), with `chunk` then half-filled.
    fn parse_plain_into(&self, chunk: &mut Chunk, body: &[u8]) -> Option<()> {
        // Valid UTF-8 once for the whole piece: every cell is then a `str`.
        std::str::from_utf8(body).ok()?;
        let mut slot = vec![usize::MAX; self.n_fields];
        for (c, &fi) in self.field_index.iter().enumerate() {
            slot[fi] = c;
        }
        let mut line = chunk.next_line;
        let (mut start, mut fi) = (0usize, 0usize);
        // One scan of the bytes: a `,` ends a cell, a `\n` a cell and a row.
        for (i, &b) in body
            .iter()
            .enumerate()
            .chain(std::iter::once((body.len(), &b'\n')))
        {
            if b != b',' && b != b'\n' {
                continue;
            }
            let mut cell = &body[start..i];
            start = i + 1;
            if b == b'\n' {
                cell = cell.strip_suffix(b"\r").unwrap_or(cell);
                if fi == 0 && cell.is_empty() {
                    // A blank line (also the end of a piece ending in `\n`).
                    line += usize::from(i < body.len());
                    continue;
                }
            }
            let c = *slot.get(fi)?;
            fi += 1;
            if c != usize::MAX {
                let cell = trim_blanks(cell);
                if cell.is_empty() && self.gap[c] {
                    chunk.data[c].push(f64::NAN);
                } else {
                    // SAFETY: `body` was checked to be UTF-8 above, and a cell is
                    // cut at ASCII bytes (`,`, `\n`, `\r`, blanks), which are
                    // always character boundaries: the cell is UTF-8 too.
                    let text = unsafe { std::str::from_utf8_unchecked(cell) };
                    let v: f64 = text.parse().ok()?;
                    if !(v.is_finite() && v.abs() <= MAX_ABS_VALUE) {
                        return None;
                    }
                    if v != 0.0 {
                        chunk.min_exp[c] = chunk.min_exp[c].min(quantum_exp(cell));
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
                line += usize::from(i < body.len());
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
mod stream {
    use std::fs::File;
    use std::io::{Read, Seek, SeekFrom};
    use std::path::Path;

    use super::{line_end_after, Chunk, Columns, Table};

    /// Files smaller than this are read whole (the blocks would save
    /// nothing worth a second open).
    pub(super) const STREAM_FROM: u64 = 8 << 20;
    /// Bytes read at a time by each thread.
    const BLOCK: usize = 4 << 20;

    /// The table, read in blocks; `None` for anything else (a small file,
    /// a header this does not take, quotes, a bad cell, an I/O error): the
    /// whole-file reader then reads it and names what is wrong.
    pub(super) fn read(
        path: &Path,
        required: &[&str],
        optional: &[&str],
        gaps: &[&str],
    ) -> Option<Table> {
        let mut f = File::open(path).ok()?;
        let meta = f.metadata().ok()?;
        if !meta.is_file() || meta.len() < STREAM_FROM {
            return None;
        }
        let len = usize::try_from(meta.len()).ok()?;
        let mut head = vec![0u8; BLOCK.min(len)];
        f.read_exact(&mut head).ok()?;
        let cols = Columns::from_header(&head, path, required, optional, gaps).ok()?;
        // The csv reader stops at the header's line end; the rows start
        // after it. It must lie inside the first block.
        // (The csv reader's position is past an `\n` that ends the header,
        // but short of the `\n` of an `\r\n`.)
        let mut start = cols.body_start;
        let mut body_line = cols.body_line;
        if start == 0 || head.get(start - 1) != Some(&b'\n') {
            start += usize::from(head.get(start) == Some(&b'\r'));
            if head.get(start) != Some(&b'\n') {
                return None;
            }
            start += 1;
            body_line += 1;
        }
        if start >= head.len() {
            return None;
        }
        // Rows per byte from the first block, for the columns' capacity.
        let sample = &head[start..];
        let rows_in_sample = sample.iter().filter(|&&b| b == b'\n').count().max(1);
        let per_row = sample.len() as f64 / rows_in_sample as f64;
        let rows_of = |bytes: usize| (bytes as f64 / per_row * 1.02) as usize + 64;
        let mid = start + (len - start) / 2;
        let split = line_end_at(&mut f, mid, len)?;
        let (ra, rb) = std::thread::scope(|sc| {
            let h = sc.spawn(|| range(&cols, path, split, len, 1, rows_of(len - split)));
            // The first half's columns hold the whole table's rows, so that
            // the second half is appended without growing them.
            let ra = range(&cols, path, start, split, body_line, rows_of(len - start));
            (ra, h.join().ok().flatten())
        });
        let (ra, rb) = (ra?, rb?);
        let b_line = ra.next_line;
        let chunk = ra.append(rb.moved_by(b_line - 1));
        cols.finish(chunk, required).ok()
    }

    /// The offset just after the first line end at or after `from` (or the
    /// file's end).
    fn line_end_at(f: &mut File, from: usize, len: usize) -> Option<usize> {
        let mut buf = vec![0u8; 1 << 16];
        let mut at = from;
        while at < len {
            f.seek(SeekFrom::Start(at as u64)).ok()?;
            let n = f.read(&mut buf).ok()?;
            if n == 0 {
                break;
            }
            if let Some(e) = line_end_after(&buf[..n], 0) {
                return Some(at + e);
            }
            at += n;
        }
        Some(len)
    }

    /// The rows of bytes `from..to` of the file (both on line starts), the
    /// first on line `first_line`, read in blocks cut at line ends.
    fn range(
        cols: &Columns,
        path: &Path,
        from: usize,
        to: usize,
        first_line: usize,
        capacity: usize,
    ) -> Option<Chunk> {
        let mut f = File::open(path).ok()?;
        f.seek(SeekFrom::Start(from as u64)).ok()?;
        let mut chunk = Chunk::new(cols.names.len(), capacity, first_line);
        let mut buf: Vec<u8> = Vec::with_capacity(BLOCK + (1 << 16));
        let mut left = to - from;
        while left > 0 || !buf.is_empty() {
            let kept = buf.len();
            let want = BLOCK.min(left);
            buf.resize(kept + want, 0);
            f.read_exact(&mut buf[kept..]).ok()?;
            left -= want;
            // Parse up to the last line end (all of it at the range's end).
            let cut = if left == 0 {
                buf.len()
            } else {
                match buf.iter().rposition(|&b| b == b'\n') {
                    Some(i) => i + 1,
                    None => continue,
                }
            };
            if buf[..cut].contains(&b'"') {
                return None;
            }
            cols.parse_plain_into(&mut chunk, &buf[..cut])?;
            buf.drain(..cut);
        }
        Some(chunk)
    }
}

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

/// A cell's text cut to a readable length for a message (a 5 MB cell is
/// not echoed whole).
fn shorten(s: &str) -> String {
    const MAX: usize = 40;
    if s.chars().count() <= MAX {
        s.to_string()
    } else {
        let head: String = s.chars().take(MAX).collect();
        format!("{head}... ({} characters)", s.chars().count())
    }
}

/// A number's value and the exponent `q` of its text's resolution `10^q`
/// ([`text_quantum`]) from a trimmed cell, in one look at its bytes; `None`
/// when it is not a number.
fn parse_cell(field: &[u8]) -> Option<(f64, i32)> {
    let v = std::str::from_utf8(field).ok()?.parse::<f64>().ok()?;
    Some((v, quantum_exp(field)))
}

/// A cell without the blanks a csv reader keeps in it (space, tab, form
/// feed): `\r` and `\n` end rows and never stand in a cell.
fn trim_blanks(cell: &[u8]) -> &[u8] {
    let blank = |b: &u8| matches!(b, b' ' | b'\t' | b'\x0c');
    let a = cell.iter().position(|b| !blank(b)).unwrap_or(cell.len());
    let z = cell.iter().rposition(|b| !blank(b)).map_or(a, |z| z + 1);
    &cell[a..z]
}

/// The exponent `q` of [`text_quantum`]'s `10^q` for trimmed text.
fn quantum_exp(s: &[u8]) -> i32 {
    let (mant, exp) = match s.iter().position(|&b| b == b'e' || b == b'E') {
        Some(i) => (
            &s[..i],
            std::str::from_utf8(&s[i + 1..])
                .ok()
                .and_then(|e| e.parse::<i32>().ok())
                .unwrap_or(0),
        ),
        None => (s, 0),
    };
    let decimals = mant
        .iter()
        .position(|&b| b == b'.')
        .map_or(0, |i| mant.len() - i - 1) as i32;
    exp.saturating_sub(decimals)
}

/// The step a number's text resolves: `10^-d` for `d` decimals (with an
/// exponent, `10^(e-d)`), 1 for an integer. `"0.1235"` -> 1e-4, `"12"` -> 1,
/// `"1.5e-3"` -> 1e-4. Used to allow a recording the precision it was
/// written with (a trace in counts, a trial rounded to 0.1 um).
pub fn text_quantum(s: &str) -> f64 {
    10f64.powi(quantum_exp(s.trim().as_bytes()))
}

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

#[cfg(test)]
mod tests {
    //! The fast path and the two-thread split must read exactly what the
    //! csv crate reads (values bit for bit, resolutions, line numbers, the
    //! first error), on the text shapes that real files take.
    use super::*;
    use proptest::prelude::*;

    /// Fields 3, 0 and 2 of 4 read as `a`, `b` and the gap column `g`.
    fn columns() -> Columns<'static> {
        let names: Vec<String> = ["a", "b", "g"].iter().map(|s| s.to_string()).collect();
        Columns {
            path: Path::new("x.csv"),
            gap: names.iter().map(|n| n == "g").collect(),
            names,
            field_index: vec![3, 0, 2],
            n_fields: 4,
            body_start: 0,
            body_line: 2,
        }
    }

    fn plain(cols: &Columns, body: &[u8], line: usize) -> Option<Chunk> {
        let mut c = Chunk::new(cols.names.len(), 0, line);
        cols.parse_plain_into(&mut c, body).map(|_| c)
    }

    fn same(a: &Chunk, b: &Chunk) -> std::result::Result<(), TestCaseError> {
        prop_assert_eq!(a.data.len(), b.data.len());
        for (x, y) in a.data.iter().zip(&b.data) {
            let bits = |v: &Vec<f64>| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(bits(x), bits(y));
        }
        prop_assert_eq!(a.rows, b.rows);
        prop_assert_eq!(&a.min_exp, &b.min_exp);
        prop_assert_eq!(a.first_line, b.first_line);
        prop_assert_eq!(&a.lines, &b.lines);
        prop_assert_eq!(a.next_line, b.next_line);
        Ok(())
    }

    /// A cell as recorders write it: ryu digits, fixed decimals, exponents,
    /// integers, signs, zeros, surrounding blanks; and in the gap column an
    /// empty cell.
    fn cell() -> impl Strategy<Value = String> {
        prop_oneof![
            any::<f64>()
                .prop_filter("sane", |v| v.is_finite() && v.abs() <= 1e9)
                .prop_map(|v| ryu::Buffer::new().format_finite(v).to_string()),
            (-1e4f64..1e4, 0usize..8).prop_map(|(v, d)| format!("{v:.d$}")),
            (-9.99f64..9.99, -12i32..6).prop_map(|(m, e)| format!("{m:.3}e{e}")),
            (-1000i64..1000).prop_map(|v| v.to_string()),
            Just("0".to_string()),
            Just("-0.0".to_string()),
            (-100.0f64..100.0).prop_map(|v| format!("  {v}\t")),
        ]
    }

    /// A whole body: rows of 4 fields, line ends `\n` or `\r\n`, some blank
    /// lines, with or without a final line end.
    fn body() -> impl Strategy<Value = String> {
        (
            prop::collection::vec(
                (prop::collection::vec(cell(), 4), 0u8..10, any::<bool>()),
                1..60,
            ),
            any::<bool>(),
        )
            .prop_map(|(rows, last_end)| {
                let mut s = String::new();
                let n = rows.len();
                for (k, (cells, blank, crlf)) in rows.into_iter().enumerate() {
                    let mut cells = cells;
                    if blank == 1 {
                        cells[2] = String::new(); // the gap column's empty cell
                    }
                    s.push_str(&cells.join(","));
                    let end = if crlf { "\r\n" } else { "\n" };
                    if k + 1 < n || last_end {
                        s.push_str(end);
                    }
                    if blank == 0 && k + 1 < n {
                        s.push_str(end); // a blank line
                    }
                }
                s
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(400))]

        #[test]
        fn fast_path_and_split_read_what_csv_reads(body in body(), line0 in 2usize..5) {
            let cols = columns();
            let reference = cols.parse_csv_rows(body.as_bytes(), line0).unwrap();
            let fast = plain(&cols, body.as_bytes(), line0);
            prop_assert!(fast.is_some(), "the fast path gave up on good text {body:?}");
            same(&fast.unwrap(), &reference)?;
            // Split at the middle whatever the size.
            let split = cols.parse_body(body.as_bytes(), line0, 0).unwrap();
            same(&split, &reference)?;
        }

        #[test]
        fn a_bad_cell_is_reported_where_csv_reports_it(
            body in body(), at in 0usize..10_000, bad in prop_oneof![
                Just("1.2.3"), Just("nan"), Just("inf"), Just("2e9"), Just("1,5"), Just("\"1\""),
                Just("12 mm"), Just("\r7"), Just("")
            ]
        ) {
            let cols = columns();
            // Replace one cell of the first column read (field 3 or 0).
            let mut rows: Vec<String> = body.split('\n').map(str::to_string).collect();
            let k = at % rows.len();
            if rows[k].trim().is_empty() {
                return Ok(());
            }
            let mut cells: Vec<String> = rows[k].split(',').map(str::to_string).collect();
            cells[0] = bad.to_string();
            rows[k] = cells.join(",");
            let text = rows.join("\n");
            let reference = cols.parse_csv_rows(text.as_bytes(), 2).map(|_| ()).map_err(|e| e.to_string());
            let split = cols.parse_body(text.as_bytes(), 2, 0).map(|_| ()).map_err(|e| e.to_string());
            let whole = cols.parse_rows(text.as_bytes(), 2, text.contains('"')).map(|_| ()).map_err(|e| e.to_string());
            prop_assert_eq!(&whole, &reference);
            prop_assert_eq!(&split, &reference);
        }
    }

    #[test]
    fn a_bad_cell_after_blank_lines_names_its_own_line() {
        // Header on line 1, a row on 2, blank lines 3-4 (one CRLF), the bad
        // cell on line 5, field 4. The csv crate's own count says 3.
        let text = b"t,a,b,g\n0,0,0,0\n\n\r\n0,0,0,x\n";
        for quoted in [false, true] {
            let mut t = text.to_vec();
            if quoted {
                t.extend_from_slice(b"\"1\",2,3,4\n"); // forces the csv path
            }
            let e = parse_csv(&t, Path::new("x.csv"), &["t", "a", "b", "g"], &[]).unwrap_err();
            assert!(e.to_string().starts_with("x.csv:5:4:"), "{e}");
        }
    }

    /// A body of `rows` rows in the shapes of [`body`], deterministic.
    fn big_text(rows: usize, bad_at: Option<usize>, header_end: &str) -> String {
        let mut s = format!("b,x,g,a{header_end}");
        let mut z: u64 = 0x2545F4914F6CDD1D;
        for k in 0..rows {
            z ^= z << 13;
            z ^= z >> 7;
            z ^= z << 17;
            let v = (z % 2_000_000) as f64 / 1000.0 - 1000.0;
            let a = if Some(k) == bad_at {
                "12 mm".to_string()
            } else {
                format!("{v:e}")
            };
            let g = if z % 7 == 0 {
                String::new()
            } else {
                format!("{:.4}", v / 3.0)
            };
            s.push_str(&format!("{},{},{g}, {a}", v / 7.0, k));
            s.push_str(if z % 3 == 0 { "\r\n" } else { "\n" });
            if z % 1001 == 0 {
                s.push('\n'); // a blank line now and then
            }
        }
        s
    }

    #[test]
    fn a_large_file_read_in_blocks_reads_as_the_whole_text() {
        // 10 MB: two threads, several blocks each, above the streaming size.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("big.csv");
        let (req, opt, gaps) = (&["a", "b"][..], &["g", "none"][..], &["g"][..]);
        for header_end in ["\n", "\r\n"] {
            let text = big_text(300_000, None, header_end);
            assert!(text.len() as u64 > stream::STREAM_FROM);
            std::fs::write(&path, &text).unwrap();
            let streamed = stream::read(&path, req, opt, gaps).expect("read in blocks");
            let whole = parse_csv_with_gaps(text.as_bytes(), &path, req, opt, gaps).unwrap();
            assert_eq!(streamed.len(), 300_000);
            assert_eq!(streamed.len(), whole.len());
            for name in ["a", "b", "g"] {
                let bits = |t: &Table| t.col(name).iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert!(bits(&streamed) == bits(&whole), "column {name} differs");
                assert_eq!(streamed.quantum(name), whole.quantum(name));
            }
            for k in (0..300_000).step_by(997).chain([299_999]) {
                assert_eq!(streamed.line_of_row(k), whole.line_of_row(k), "row {k}");
            }
            // The blank lines are in the count: the last row is below line 300001.
            assert!(whole.line_of_row(299_999) > 300_001);
        }

        // A bad cell far down: the block reader gives up, the whole-file
        // reader names the cell, as it does for the text in memory.
        let text = big_text(300_000, Some(250_000), "\n");
        std::fs::write(&path, &text).unwrap();
        assert!(stream::read(&path, req, opt, gaps).is_none());
        let e = read_csv_with_gaps(&path, req, opt, gaps)
            .unwrap_err()
            .to_string();
        let want = parse_csv_with_gaps(text.as_bytes(), &path, req, opt, gaps)
            .unwrap_err()
            .to_string();
        assert_eq!(e, want);
        assert!(e.contains(":4: (a): expected a number"), "{e}");
    }

    #[test]
    fn text_quantum_from_its_text() {
        // The step a cell's text resolves, by its decimals and exponent.
        assert_eq!(text_quantum("0.1235"), 1e-4);
        assert_eq!(text_quantum("12"), 1.0);
        assert_eq!(text_quantum("1.5e-3"), 1e-4);
        assert_eq!(text_quantum(" -2.50E+2 "), 1.0);
    }
}
