//! The one message for a recording shifted in time against the
//! feedforward it played (a trigger or buffer offset of the drive's
//! trace): the played-ff check then finds `r_d` "changed", which has
//! another cause (a new reference) and another fix (`milc init`). When the
//! delay [`crate::iteration::align`] found explains the whole difference, that is
//! the one cause said, with its one fix, `--align`.

use std::path::Path;

use crate::error::Error;
use crate::io::files::{first_mismatch, row_line};
use crate::io::{Feedforward, Trial};
use crate::iteration::align::shift;

/// Whether the recording, shifted back by `d` samples
/// (`recorded[k + d] = played[k]`, as `Alignment::recording_delay_samples`
/// counts), is the played `r_d`, `r` and `u` at every sample both cover
/// (the `|d|` samples the shift pads at one end are not compared).
pub fn delay_explains(trial: &Trial, played: &Feedforward, d: i64) -> bool {
    let n = trial.len().min(played.len());
    let pad = d.unsigned_abs() as usize;
    if d == 0 || pad >= n {
        return false;
    }
    // Compared where `k + d` is inside the recording.
    let (lo, hi) = if d > 0 { (0, n - pad) } else { (pad, n) };
    [
        (&trial.r_d, &played.r_d),
        (&trial.r, &played.r),
        (&trial.u, &played.u),
    ]
    .iter()
    .all(|(rec, ply)| first_mismatch(&shift(rec, d)[lo..hi], &ply[lo..hi]).is_none())
}

/// The refusal of a trial whose recording is shifted by `d` samples
/// against `ff_path` (exit 2, bad input): the sign said in words, the fix.
pub fn refusal(path: &Path, ff_path: &Path, trial: &Trial, played: &Feedforward, d: i64) -> Error {
    let n = d.unsigned_abs();
    let ms = n as f64 * trial.ts * 1e3;
    let (verb, how) = if d > 0 {
        ("lags", "late")
    } else {
        ("leads", "early")
    };
    // The first sample where the shift shows (the start of the motion).
    let k = [
        first_mismatch(&trial.r_d, &played.r_d),
        first_mismatch(&trial.r, &played.r),
        first_mismatch(&trial.u, &played.u),
    ]
    .into_iter()
    .flatten()
    .min()
    .unwrap_or(0);
    Error::input(
        path,
        row_line(k),
        0,
        format!(
            "the recording {verb} the played feedforward {} by {n} samples ({ms:.3} ms): its r_d, r and u are those of {}, {n} samples {how} (a trigger or trace-buffer offset of the recording): pass --align to shift it back before learning",
            ff_path.display(),
            ff_path.display(),
        ),
    )
}
