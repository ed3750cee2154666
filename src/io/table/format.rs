//! Writing tables: CSV text from columns, and the check that what is
//! written reads back.

use std::path::Path;

use super::MAX_ABS_VALUE;
use crate::error::{Error, Result};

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
/// representation that reads back to the same `f64` (ryu's text), so that
/// the same inputs always give byte-identical files.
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
    let mut fast = zmij::Buffer::new();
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
                out.extend_from_slice(shortest(&mut fast, &mut buf, v).as_bytes());
            }
        }
        out.push(b'\n');
    }
}

/// The shortest text of a finite non-zero `v` that reads back to it, as
/// ryu writes it. Within `|v| <= 1e9` (every value milc writes, see
/// [`check_writable`]) zmij (Schubfach, dtolnay's port of V. Zverovich's
/// Zmij) gives the same digits and the same text at about twice ryu's
/// speed (issue 21: formatting was a sixth of a 1e6-sample `learn`);
/// beyond it zmij writes `e+N` where ryu writes `eN`, so ryu does.
pub(super) fn shortest<'a>(
    fast: &'a mut zmij::Buffer,
    buf: &'a mut ryu::Buffer,
    v: f64,
) -> &'a str {
    if v.abs() <= MAX_ABS_VALUE {
        fast.format_finite(v)
    } else {
        buf.format_finite(v)
    }
}

/// The time column `t_k = k Ts`.
pub fn time_column(n: usize, ts: f64) -> Vec<f64> {
    (0..n).map(|k| k as f64 * ts).collect()
}
