//! A drive's own trace export read as a trial, through the `[trace]`
//! mapping of the axis configuration (issue 13).
//!
//! A scope or trace tool writes its own layout: TwinCAT Scope exports a
//! tab-separated table after a block of `key<TAB>value` lines (record name,
//! start and end time, per-channel settings), the time in ms since the first
//! sample, and optionally an `EOF` line at the end; LinuxCNC's `halsampler`
//! prints one whitespace-separated line per sample, no header, the sample
//! number first with `-t`. Positions come in encoder counts or um, the trace
//! often runs at a multiple of the position-loop rate and starts before the
//! motion. [`TraceMapping`] describes such a layout (it belongs to `io`: it
//! says how a file is laid out, nothing about the control loop), and
//! [`read_trial`] turns a trace into the [`Trial`](crate::io::Trial) milc learns from:
//!
//! 1. delimiter sniffed (tab, `;`, `,`, whitespace) unless given, the column
//!    row found (`header_row`, else the first line holding every mapped
//!    name), columns by name or 1-based field number, `value * scale + offset`
//!    into mm, mm/s, cmd and s;
//! 2. the trace period checked (uniform, no missing sample) and the trace
//!    decimated by the integer ratio to the controller's period;
//! 3. the trace cut to the played feedforward's span, by its time column
//!    (`start = "time"`) or by matching the recorded motor position against
//!    the played reference (the default, [`best_shift`]).
//!
//! Every refusal names the trace file, line and column.
//!
//! The module by concern: `mapping` (the `[trace]` section and the
//! delimiter), `parse` (a trace's text to its mapped columns at the
//! trace's rate), `trial` (decimation, the cut to the played span, the
//! start match), `report` (what the reading did, for the sidecar, and
//! errors moved to the trace's own lines).

mod mapping;
mod parse;
mod report;
mod trial;

pub use mapping::{Channel, ColumnRef, Delimiter, Start, TraceMapping};
pub use parse::{parse_trace, TraceTable};
pub use report::{relocate, TraceReport};
pub use trial::{
    best_shift, read_recorded, read_trial, read_whole, trial_from_trace, Played, WholeTrace,
};
