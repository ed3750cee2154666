//! A recorded trial read with the feedforward it played, the same way for
//! every command that reads one (`learn`, `report`): through the
//! configuration's `[trace]` mapping when it has one (cut by the played
//! `ff_NN.csv`, matched against the motor position the model expects from
//! it), and with the played `r_d`, `r`, `u` taken over where the recording
//! holds them within its resolution (Section 4.1, Step 2: the update is
//! computed for the command that was played, which the feedforward file
//! holds to the last bit).

use std::path::{Path, PathBuf};

use crate::error::Result;
use crate::io::files::Resolution;
use crate::io::trace::{read_recorded, Played, TraceMapping, TraceReport};
use crate::io::{Feedforward, Trial};
use crate::iteration::align;
use crate::lti::StateSpace;

/// A trace export read as a trial.
#[derive(Debug, Clone)]
pub struct TracedTrial {
    pub trial: Trial,
    /// The resolution it recorded `r_d`, `r`, `u` to.
    pub resolution: Resolution,
    /// The `ff_NN.csv` beside it, when there is one.
    pub played: Option<(PathBuf, Feedforward)>,
    /// What reading the trace did (decimation, cut, its lines).
    pub report: TraceReport,
}

/// Read the trace export `path` through `m` at the controller period `ts`,
/// cut by the feedforward beside it (`played_ff_path`); `predictor` (`H_M`,
/// when known) gives the motor position the match is made against, which
/// has the position loop's lag that the played `r` has not.
pub fn read_traced(
    path: &Path,
    m: &TraceMapping,
    predictor: Option<&StateSpace>,
    ts: f64,
) -> Result<TracedTrial> {
    let ffp = crate::iteration::played_ff_path(path);
    let ff = ffp
        .as_ref()
        .map(|fp| Feedforward::read(fp, Some(ts)))
        .transpose()?;
    let y_m = match (&ff, predictor) {
        (Some(f), Some(h)) => align::expected_y_m(h, f),
        _ => None,
    };
    let played = ff.as_ref().map(|ff| Played {
        ff,
        y_m: y_m.as_deref(),
    });
    let (trial, resolution, report) = read_recorded(path, Some(m), ts, played)?;
    Ok(TracedTrial {
        trial,
        resolution,
        played: ffp.zip(ff),
        report: report.expect("read through a mapping"),
    })
}

/// Take the played `r_d`, `r`, `u` over into `trial` when it recorded
/// them within its resolution `res` (a trace in counts, a file rounded to
/// 0.1 um: the played values are the exact ones). A coarse recording that
/// does not match is refused here, at the trial's line (`trace`: its own
/// line, when read from a trace); a full-precision one is left as
/// recorded, for the iteration's check after alignment (which may explain
/// the mismatch as a delay).
pub fn adopt_played(
    trial: &mut Trial,
    path: &Path,
    (ff_path, ff): (&Path, &Feedforward),
    res: &Resolution,
    trace: Option<&TraceReport>,
) -> Result<()> {
    match trial.check_played_within(path, ff, ff_path, res) {
        Ok(()) => {
            trial.r_d.clone_from(&ff.r_d);
            trial.r.clone_from(&ff.r);
            trial.u.clone_from(&ff.u);
            Ok(())
        }
        Err(e) if res.is_coarse() => Err(match trace {
            Some(t) => t.relocate(e),
            None => e,
        }),
        Err(_) => Ok(()),
    }
}
