//! Which runs follow the same reference: the Table-1 form compares runs
//! only on one trajectory (the paper's Table 1 is DILC against MILC on the
//! one `r_d` of Fig. 8; an RMS error on a 5 mm move is no better than one
//! on a 50 mm move for being smaller), and a run whose reference changed
//! mid-run (a new `milc init` in the same folder) compares its iteration
//! 0 with a trial of another task.

use sha2::{Digest, Sha256};

/// A digest of a reference: SHA-256 of the sample period and the `r_d`
/// samples as f64 bits, the first 16 hex digits. Equal digests: the same
/// reference, sample for sample (a 64-bit prefix collides by chance with
/// probability ~2^-64 per pair, far below any other failure here).
pub fn reference_digest(ts: f64, r_d: &[f64]) -> String {
    let mut h = Sha256::new();
    h.update(ts.to_le_bytes());
    for v in r_d {
        h.update(v.to_le_bytes());
    }
    h.finalize()
        .iter()
        .take(8)
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The reference group of each run, numbered in order of first
/// appearance (runs with the same digest share a number).
pub fn groups<S: AsRef<str>>(digests: &[S]) -> Vec<usize> {
    let mut seen: Vec<&str> = Vec::new();
    digests
        .iter()
        .map(|d| {
            let d = d.as_ref();
            match seen.iter().position(|s| *s == d) {
                Some(i) => i,
                None => {
                    seen.push(d);
                    seen.len() - 1
                }
            }
        })
        .collect()
}

/// The name of group `i` in the tables: A, B, ..., Z, R27, R28, ...
pub fn group_name(i: usize) -> String {
    if i < 26 {
        ((b'A' + i as u8) as char).to_string()
    } else {
        format!("R{}", i + 1)
    }
}

/// The note under the Table-1 form when the runs follow more than one
/// reference (`None` when all follow one).
pub fn comparison_note(groups: &[usize]) -> Option<String> {
    let n = groups.iter().copied().max().map_or(0, |m| m + 1);
    if n <= 1 {
        return None;
    }
    let shared = (0..n).any(|g| groups.iter().filter(|&&x| x == g).count() > 1);
    Some(if shared {
        format!(
            "the runs follow {n} different references (column ref): * marks the best only among runs of the same reference"
        )
    } else {
        format!(
            "the runs follow {n} different references (column ref): no two are comparable, so none is marked best"
        )
    })
}
