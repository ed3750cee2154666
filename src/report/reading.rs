//! How `report` reads the trials of a run: milc's own CSV, or the
//! machine's trace exports through the configuration's `[trace]` mapping,
//! exactly as `learn` reads them (decimated, cut by the played `ff_NN.csv`
//! beside each trial, the played `r_d`, `r`, `u` taken over), so that a run
//! recorded with the drive's trace tool reports the figures `learn` learned
//! from.

use std::path::Path;

use crate::config::AxisConfig;
use crate::error::Result;
use crate::io::trace::{TraceMapping, TraceReport};
use crate::io::Trial;
use crate::iteration::recorded::{adopt_played, read_traced};
use crate::lti::StateSpace;

/// What the trials are read with.
#[derive(Debug, Clone, Default)]
pub struct Reading {
    /// The position-loop gain: `u_c = kpp (r - y_m)` (eq. 40) for trials
    /// without a `u_c` column.
    pub kpp: Option<f64>,
    /// `[trace]`: the trials are trace exports.
    pub trace: Option<TraceReading>,
    /// The position loop's -3 dB bandwidth, Hz: the band edge of the
    /// actuator figures (known with a configuration).
    pub bandwidth_hz: Option<f64>,
}

/// A `[trace]` mapping with what cutting a trace needs.
#[derive(Debug, Clone)]
pub struct TraceReading {
    pub mapping: TraceMapping,
    /// The controller's sample period, s (the trace is decimated to it).
    pub ts: f64,
    /// `H_M`: the motor position the played feedforward gives, which the
    /// recorded `y_m` is matched against to find the start (as `learn` does).
    pub predictor: Option<StateSpace>,
}

impl Reading {
    /// Only `kpp` (milc's own CSV files).
    pub fn with_kpp(kpp: Option<f64>) -> Self {
        Reading {
            kpp,
            trace: None,
            bandwidth_hz: None,
        }
    }

    /// From the run's configuration: its `kpp`, its position loop's
    /// bandwidth, and its `[trace]` when it has one.
    pub fn from_config(cfg: &AxisConfig) -> Result<Self> {
        // A plant that cannot be formed leaves the band edge unknown (the
        // error figures need no plant); a trace cannot be read without it.
        let blocks = cfg.blocks();
        let bandwidth_hz = blocks
            .as_ref()
            .ok()
            .and_then(|b| b.position_bandwidth_hz().ok());
        let trace = match &cfg.trace {
            Some(m) => Some(TraceReading {
                mapping: m.clone(),
                ts: cfg.ts(),
                predictor: Some(crate::law::model::milc_model(&blocks?)?),
            }),
            None => None,
        };
        Ok(Reading {
            kpp: Some(cfg.controller.kpp),
            trace,
            bandwidth_hz,
        })
    }
}

/// A trial read through `[trace]` as `learn` reads it; the report of the
/// reading places later findings at the trace's own lines.
pub(super) fn read_trial(path: &Path, t: &TraceReading) -> Result<(Trial, TraceReport)> {
    let mut tt = read_traced(path, &t.mapping, t.predictor.as_ref(), t.ts)?;
    if let Some((fp, ff)) = &tt.played {
        adopt_played(
            &mut tt.trial,
            path,
            (fp, ff),
            &tt.resolution,
            Some(&tt.report),
        )?;
    }
    Ok((tt.trial, tt.report))
}
