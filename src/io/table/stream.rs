//! Reading a large file in blocks (see [`super::read_csv_with_gaps`]).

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
