//! `milc export`: a feedforward in the form the controller plays, at the
//! controller's cycle (issue 13). Resampling in [`crate::signal`], the
//! layout and fixed-point rounding in [`crate::io::export`].

use std::path::Path;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::io::export::{format, Column, Layout, Rounding, Target};
use crate::io::Feedforward;
use crate::signal::{content_above, resample_cubic, resampled_len};

/// Down-sampling is refused when a signal holds more than this fraction of
/// its RMS above the new Nyquist frequency (-60 dB): that part would fold
/// back onto lower frequencies, where the learned correction lives.
pub const ALIAS_FRACTION: f64 = 1e-3;

/// ...and more than this much in absolute terms (mm or mm/s): 1 nm or
/// 1 nm/s is below any drive's resolution, so a flat signal is not refused
/// for its rounding noise.
pub const ALIAS_FLOOR: f64 = 1e-6;

/// What to write.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportSpec {
    pub layout: Layout,
    /// Another cycle rate, Hz (default: the feedforward's).
    pub rate_hz: Option<f64>,
}

/// How the feedforward was moved to another cycle.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Resampling {
    pub from_hz: f64,
    pub to_hz: f64,
    pub method: &'static str,
    pub samples_before: usize,
}

/// What `export` wrote, for the summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExportReport {
    pub target: Target,
    pub samples: usize,
    pub rate_hz: f64,
    pub columns: Vec<Column>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub resampled: Option<Resampling>,
    /// Largest rounding error of the `--counts` columns.
    pub rounding: Rounding,
}

/// The exported file's bytes and the report; `path` (the feedforward's
/// file) only names it in messages.
/// Memory one exported sample takes, bytes: `r_d`, `r`, `u` resampled
/// (f64 each) and the text of its row (up to five numbers of up to 24
/// characters and their delimiters).
const EXPORT_BYTES_PER_SAMPLE: f64 = 3.0 * 8.0 + 5.0 * 25.0;

/// Refuse, with the estimate, an export at `to_hz` that would not fit in
/// the memory this process may take (issue 23: `--rate 1000000` on a
/// million-sample feedforward ran on to an abort under a 3 GB limit).
fn check_export_size(ff: &Feedforward, to_hz: f64, path: &Path) -> Result<()> {
    let n2 = ff.len() as f64 * ff.ts * to_hz;
    let bytes = n2 * EXPORT_BYTES_PER_SAMPLE;
    let avail = crate::law::budget::available_memory();
    if !(bytes <= crate::law::budget::MEMORY_SHARE * avail) {
        let gib = |b: f64| b / (1u64 << 30) as f64;
        return Err(Error::Usage(format!(
            "{}: --rate {to_hz} makes {n2:.3e} samples of {} s: about {:.1} GiB to resample and write, and this process has {:.1} GiB available; export at a lower --rate",
            path.display(),
            ff.len() as f64 * ff.ts,
            gib(bytes),
            gib(avail)
        )));
    }
    Ok(())
}

pub fn export(ff: &Feedforward, path: &Path, spec: &ExportSpec) -> Result<(Vec<u8>, ExportReport)> {
    spec.layout.check()?;
    let rate = 1.0 / ff.ts;
    if let Some(to) = spec.rate_hz {
        // Checked first: a NaN once compared "equal" to the rate and was
        // exported unresampled with exit 0 (issue 23).
        if !(to.is_finite() && (1.0..=1e6).contains(&to)) {
            return Err(Error::Usage(format!(
                "--rate {to}: must be between 1 Hz and 1 MHz"
            )));
        }
        check_export_size(ff, to, path)?;
    }
    let (ff2, resampled) = match spec.rate_hz {
        Some(to) if (to - rate).abs() > 1e-9 * rate => {
            if to < rate {
                let nyq = to / 2.0;
                for (name, x, unit) in [
                    ("r_d", &ff.r_d, "mm"),
                    ("r", &ff.r, "mm"),
                    ("u", &ff.u, "mm/s"),
                ] {
                    let (above, total) = content_above(x, ff.ts, nyq);
                    if above > ALIAS_FRACTION * total && above > ALIAS_FLOOR {
                        return Err(Error::Usage(format!(
                            "{}: {name} holds {above:.3e} {unit} RMS ({:.2} % of its RMS) between {nyq} Hz and {} Hz, above the Nyquist frequency of --rate {to}: resampling would alias it onto lower frequencies; export at {rate} Hz or a multiple, or learn with a lower [learning] q_cutoff_hz",
                            path.display(),
                            100.0 * above / total.max(f64::MIN_POSITIVE),
                            rate / 2.0
                        )));
                    }
                }
            }
            let ts2 = 1.0 / to;
            let n2 = resampled_len(ff.len(), ff.ts, ts2);
            let rs = |x: &[f64]| resample_cubic(x, ff.ts, ts2, n2);
            (
                Feedforward {
                    ts: ts2,
                    r_d: rs(&ff.r_d),
                    r: rs(&ff.r),
                    u: rs(&ff.u),
                },
                Some(Resampling {
                    from_hz: rate,
                    to_hz: to,
                    method: "cubic Hermite, Catmull-Rom tangents (through every original sample)",
                    samples_before: ff.len(),
                }),
            )
        }
        _ => (ff.clone(), None),
    };
    let (bytes, rounding) = format(&ff2, &spec.layout)?;
    Ok((
        bytes,
        ExportReport {
            target: spec.layout.target,
            samples: ff2.len(),
            rate_hz: 1.0 / ff2.ts,
            columns: spec.layout.columns.clone(),
            resampled,
            rounding,
        },
    ))
}
