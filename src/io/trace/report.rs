//! What reading a trace did (decimation, cut, match), for the sidecar,
//! and errors found in the trial moved to the trace's own lines.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::mapping::Start;
use crate::error::Error;
use crate::io::files::Resolution;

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
                let first = crate::io::files::row_line(0);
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
