//! The one line `milc simulate` prints about what it recorded: enough to
//! see at a glance whether the trial went as expected (its length, and the
//! table error `e_z = r_d - y_t` that the loop is meant to drive down,
//! paper Sec. 5.2), and where it went.

use std::path::Path;

use crate::io::Trial;
use crate::metrics::{max_abs, rms, UM_PER_MM};

/// `PATH: N samples (T s at F Hz), RMS e_z .. um, max |e_z| .. um`.
pub fn trial_summary(path: &Path, trial: &Trial) -> String {
    let e_z = trial.e_z();
    format!(
        "{}: {} samples ({:.3} s at {} Hz), RMS e_z {:.4} um, max |e_z| {:.4} um",
        path.display(),
        trial.len(),
        trial.len().saturating_sub(1) as f64 * trial.ts,
        (1.0 / trial.ts).round(),
        rms(&e_z) * UM_PER_MM,
        max_abs(&e_z) * UM_PER_MM
    )
}

/// `PATH: N samples (T s at F Hz), identification record, RMS tau .. cmd`
/// (no `r_d`: nothing to track; the excitation's size is what matters).
pub fn record_summary(path: &Path, ts: f64, tau: &[f64]) -> String {
    format!(
        "{}: {} samples ({:.3} s at {} Hz), identification record (t, tau, y_m, y_t, x), RMS tau {:.4} cmd, max |tau| {:.4} cmd",
        path.display(),
        tau.len(),
        tau.len().saturating_sub(1) as f64 * ts,
        (1.0 / ts).round(),
        rms(tau),
        max_abs(tau)
    )
}
