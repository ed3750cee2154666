//! A parsed trace made the trial milc learns from: decimated by the
//! integer ratio to the controller's period and cut to the played
//! feedforward's span (by the time column or by matching positions).

use std::path::Path;

use super::mapping::{Start, TraceMapping};
use super::parse::{parse_trace, TraceTable};
use super::report::TraceReport;
use crate::error::{Error, Result};
use crate::io::files::{Feedforward, Resolution, Trial};

/// What was played in a trial, for cutting its trace.
#[derive(Debug, Clone, Copy)]
pub struct Played<'a> {
    /// The `ff_NN.csv` played.
    pub ff: &'a Feedforward,
    /// The motor position the model expects from it (`iteration::align::expected_y_m`),
    /// when a model is at hand: the recorded `y_m` is matched against it.
    /// Without it, against the played `r`, which the position loop's lag biases.
    pub y_m: Option<&'a [f64]>,
}

/// Read `path` through `m` and make the trial at the controller period `ts`:
/// decimated, cut to the span of the feedforward `played` in it, with
/// `r_d`, `r`, `u` from that feedforward where the trace does not record them.
pub fn read_trial(
    path: &Path,
    m: &TraceMapping,
    ts: f64,
    played: Option<Played>,
) -> Result<(Trial, TraceReport)> {
    let bytes = crate::io::read::read_input(path)?;
    let table = parse_trace(&bytes, path, m)?;
    trial_from_trace(&table, path, m, ts, played)
}

/// What the start is matched on: the recorded `r` against the played one
/// (exact), else the recorded `y_m` against the model's (lag-free), else
/// against the played `r` (biased by the loop's lag).
fn match_signals<'a>(
    tr: &'a TraceTable,
    ff: &'a Feedforward,
    expected_y_m: Option<&'a [f64]>,
) -> (&'static str, &'a [f64], &'a [f64]) {
    let y_m = tr.signal("y_m").expect("y_m is always mapped");
    match (tr.signal("r"), expected_y_m) {
        (Some(r), _) => ("recorded r vs played r", r, ff.r.as_slice()),
        (None, Some(e)) if e.len() == ff.len() => ("y_m vs model y_m", y_m, e),
        _ => ("y_m vs played r", y_m, ff.r.as_slice()),
    }
}

/// The smallest disagreement between the time column and the matched
/// motion that `start = "time"` refuses, s, unless the match is on the
/// recorded `r` (exact: two trace samples). A match of `y_m` against the
/// played `r` is biased by the position loop's lag, at most about
/// `1 / kpp` (5 ms for a soft loop of 200 1/s), so a smaller offset cannot
/// be told from that lag.
const TIME_START_TOL_S: f64 = 5e-3;

/// With `start = "time"` the time column's `t = 0` is the feedforward's
/// first sample. A trace whose clock is not the controller's (a scope
/// started 25 ms early, its t = 0 at its own first row) was cut 25 ms
/// early and then refused as "wrong units" (issue 23). The recorded motion
/// is matched as with `start = "match"`; where the match is elsewhere, and
/// at least twice as good there as at `t = 0`, the trace is refused
/// naming the offset and the `offset` that fixes it.
#[allow(clippy::too_many_arguments)]
fn check_time_start(
    tr: &TraceTable,
    path: &Path,
    t: &super::parse::Column,
    dec: usize,
    dt: f64,
    i0: usize,
    ff: &Feedforward,
    expected_y_m: Option<&[f64]>,
) -> Result<()> {
    let n = ff.len();
    if n < 2 || tr.len() < dec * (n - 1) + 1 || i0 + dec * (n - 1) >= tr.len() {
        // Too short to match (or to cut at t = 0): the length check says so.
        return Ok(());
    }
    let (on, x, target) = match_signals(tr, ff, expected_y_m);
    let (s, rms_s) = best_shift(x, target, dec);
    let rms_0 = (shift_residual(x, target, dec, i0) / n as f64).sqrt();
    let off = (s as f64 - i0 as f64) * dt;
    let tol = if on.starts_with("recorded r") {
        2.0 * dt
    } else {
        TIME_START_TOL_S
    };
    if off.abs() < tol || !(rms_0 > 2.0 * rms_s) {
        return Ok(());
    }
    let ms = off.abs() * 1e3;
    let how = if off > 0.0 {
        format!(
            "the trace began {ms:.1} ms before the feedforward (its clock is not the controller's)"
        )
    } else {
        format!("the trace's t = 0 lies {ms:.1} ms after the feedforward's first sample (its clock is not the controller's)")
    };
    Err(Error::input(
        path,
        tr.lines[s],
        t.field + 1,
        format!(
            "(time): with start = \"time\" t = 0 is the played feedforward's first sample, but the recorded motion matches it ({on}) at t = {} s, {} trace samples {}: {how}; add offset = {:e} to [trace] time (s), or use start = \"match\" (residual {:.3} um RMS there, {:.3} um at t = 0)",
            t.values[s],
            s.abs_diff(i0),
            if off > 0.0 { "later" } else { "earlier" },
            -t.values[s],
            rms_s * 1e3,
            rms_0 * 1e3
        ),
    ))
}

/// [`read_trial`] on a parsed trace.
pub fn trial_from_trace(
    tr: &TraceTable,
    path: &Path,
    m: &TraceMapping,
    ts: f64,
    played: Option<Played>,
) -> Result<(Trial, TraceReport)> {
    let expected_y_m = played.and_then(|p| p.y_m);
    let played = played.map(|p| p.ff);
    let n_tr = tr.len();
    let (dec, dt) = decimation(tr, path, ts)?;
    let tcol = tr.time.as_ref();
    let last_line = tr.lines[n_tr - 1];
    // The first trace sample of the feedforward.
    let (i0, matched_on, match_rms) = match m.start {
        Start::Time => {
            let t = tcol.expect("start = time needs a time column (checked)");
            let i0f = -t.values[0] / dt;
            let i0 = i0f.round();
            if i0 < 0.0 {
                return Err(Error::input(
                    path,
                    tr.lines[0],
                    t.field + 1,
                    format!(
                        "(time): the trace starts at t = {} s, after the feedforward's first sample (t = 0 with start = \"time\"): start the trace before the motion, or use start = \"match\"",
                        t.values[0]
                    ),
                ));
            }
            if (i0f - i0).abs() > 1e-3 + t.quantum / dt {
                return Err(Error::input(
                    path,
                    tr.lines[0],
                    t.field + 1,
                    format!(
                        "(time): t = 0 falls between two trace samples (the first is at {} s, period {dt} s): with start = \"time\" the trace clock must be the controller's; use start = \"match\"",
                        t.values[0]
                    ),
                ));
            }
            if let Some(ff) = played {
                check_time_start(tr, path, t, dec, dt, i0 as usize, ff, expected_y_m)?;
            }
            (i0 as usize, None, None)
        }
        Start::Match => {
            let ff = played.ok_or_else(|| {
                Error::Usage(format!(
                    "{}: start = \"match\" finds the motion by the played feedforward, and no ff_NN.csv is beside the trace: put it there, or record the controller's clock and use start = \"time\"",
                    path.display()
                ))
            })?;
            let (on, x, target) = match_signals(tr, ff, expected_y_m);
            let need = dec * (ff.len().saturating_sub(1)) + 1;
            if ff.len() < 2 || n_tr < need {
                return Err(short_error(
                    path,
                    last_line,
                    n_tr,
                    dec,
                    dt,
                    ff.len(),
                    "in all",
                ));
            }
            let (s, rms) = best_shift(x, target, dec);
            (s, Some(on.to_string()), Some(rms * 1e3))
        }
    };
    if i0 >= n_tr {
        return Err(short_error(
            path,
            last_line,
            0,
            dec,
            dt,
            played.map_or(0, |f| f.len()),
            FROM_START,
        ));
    }
    let n = match played {
        Some(ff) => {
            if i0 + dec * (ff.len().saturating_sub(1)) >= n_tr {
                return Err(short_error(
                    path,
                    last_line,
                    n_tr - i0.min(n_tr),
                    dec,
                    dt,
                    ff.len(),
                    FROM_START,
                ));
            }
            ff.len()
        }
        None => (n_tr - 1 - i0) / dec + 1,
    };
    let pick = |v: &[f64]| -> Vec<f64> { (0..n).map(|k| v[i0 + dec * k]).collect() };
    let mut from_ff = Vec::new();
    let mut res = Resolution::default();
    let mut recorded_or_played = |name: &str,
                                  ff_col: Option<&Vec<f64>>,
                                  q: &mut f64|
     -> Result<Vec<f64>> {
        match tr.column(name) {
            Some(c) => {
                *q = c.quantum;
                Ok(pick(&c.values))
            }
            None => match ff_col {
                Some(v) => {
                    from_ff.push(name.to_string());
                    Ok(v.clone())
                }
                None => Err(Error::Usage(format!(
                    "{}: [trace] maps no `{name}` and no ff_NN.csv is beside the trace to take it from: map the column, or put the played feedforward beside the trial",
                    path.display()
                ))),
            },
        }
    };
    let r_d = recorded_or_played("r_d", played.map(|f| &f.r_d), &mut res.r_d)?;
    let r = recorded_or_played("r", played.map(|f| &f.r), &mut res.r)?;
    let u = recorded_or_played("u", played.map(|f| &f.u), &mut res.u)?;
    let trial = Trial {
        ts,
        r_d,
        r,
        u,
        y_m: pick(tr.signal("y_m").expect("mapped")),
        y_t: pick(tr.signal("y_t").expect("mapped")),
        u_c: tr.signal("u_c").map(pick),
        tau: tr.signal("tau").map(pick),
    };
    let report = TraceReport {
        file: path.display().to_string(),
        trace_rate_hz: 1.0 / dt,
        decimation: dec,
        start: m.start,
        matched_on,
        start_shift_samples: i0,
        start_shift_s: i0 as f64 * dt,
        cut_after_samples: n_tr - (i0 + dec * (n - 1)) - 1,
        match_rms_um: match_rms,
        from_feedforward: from_ff,
        resolution: res,
        sample_lines: (0..n).map(|k| tr.lines[i0 + dec * k]).collect(),
        fields: tr.fields(),
    };
    Ok((trial, report))
}

/// A trace read whole, decimated to the controller's samples: the record
/// of an experiment that played no feedforward (`milc identify`'s), so
/// there is nothing to cut it by and every sample from the first line on
/// is kept.
#[derive(Debug, Clone)]
pub struct WholeTrace {
    /// The signals asked for, in milc's units, at the controller's rate.
    signals: Vec<(&'static str, Vec<f64>)>,
    /// Every `decimation`-th trace sample is kept.
    pub decimation: usize,
    /// The trace's own rate, Hz.
    pub trace_rate_hz: f64,
    /// The trace file's line of each kept sample.
    pub sample_lines: Vec<usize>,
}

impl WholeTrace {
    /// A signal asked for, when the mapping has it.
    pub fn take(&mut self, name: &str) -> Option<Vec<f64>> {
        let i = self.signals.iter().position(|(n, _)| *n == name)?;
        Some(self.signals.swap_remove(i).1)
    }
}

/// Read `path` through `m` whole, decimated to the controller period `ts`,
/// with the signals `required` (each must be mapped: there is no played
/// feedforward to take them from, so a missing one is refused naming its
/// key) and those of `optional` that are mapped. `what` names the use in
/// messages (e.g. "an identification record").
pub fn read_whole(
    path: &Path,
    m: &TraceMapping,
    ts: f64,
    required: &[&str],
    optional: &[&str],
    what: &str,
) -> Result<WholeTrace> {
    for name in required {
        if m.channel(name).is_none() {
            return Err(Error::Usage(format!(
                "{}: read through [trace] as {what}, it needs `{name}`, and [trace] maps none (there is no played ff_NN.csv to take it from): add `{name} = {{ column = \"...\", scale = ... }}` to [trace]",
                path.display()
            )));
        }
    }
    let bytes = crate::io::read::read_input(path)?;
    let tr = parse_trace(&bytes, path, m)?;
    let (dec, dt) = decimation(&tr, path, ts)?;
    let n = (tr.len() - 1) / dec + 1;
    let signals = required
        .iter()
        .chain(optional)
        .filter_map(|name| {
            let (key, c) = tr.signals.iter().find(|(n, _)| n == name)?;
            Some((*key, (0..n).map(|k| c.values[dec * k]).collect()))
        })
        .collect();
    Ok(WholeTrace {
        signals,
        decimation: dec,
        trace_rate_hz: 1.0 / dt,
        sample_lines: (0..n).map(|k| tr.lines[dec * k]).collect(),
    })
}

/// The integer ratio of the trace's rate to the controller's (`1 / ts`),
/// and the trace period; any other ratio is refused naming both rates.
/// The ratio is allowed to miss an integer by the time column's printed
/// resolution over the whole trace (and 1e-6 for the clocks' rounding).
fn decimation(tr: &TraceTable, path: &Path, ts: f64) -> Result<(usize, f64)> {
    let n_tr = tr.len();
    let dt = tr.period.unwrap_or(ts);
    let ratio = ts / dt;
    let dec = ratio.round();
    let tcol = tr.time.as_ref();
    let tol = 1e-6 + tcol.map_or(0.0, |t| 2.0 * t.quantum / ((n_tr - 1) as f64 * dt));
    if dec < 1.0 || (ratio - dec).abs() > tol * dec {
        return Err(Error::input(
            path,
            tr.lines[1],
            tcol.map_or(0, |t| t.field + 1),
            format!(
                "(time): the trace runs at {} Hz, the controller at {} Hz ([axis] sample_rate_hz): milc decimates a trace only at an integer multiple of the controller's rate; record at {} Hz or a multiple of it",
                1.0 / dt,
                1.0 / ts,
                1.0 / ts
            ),
        ));
    }
    Ok((dec as usize, dt))
}

const FROM_START: &str = "from the start of the motion on";

/// `have` trace samples (`whence`: counted from the located start, or "in
/// all" before a start is found) against the played feedforward's `n_ff`.
fn short_error(
    path: &Path,
    line: usize,
    have: usize,
    dec: usize,
    dt: f64,
    n_ff: usize,
    whence: &str,
) -> Error {
    Error::input(
        path,
        line,
        0,
        // One unit for both counts: the controller's samples (a trace at
        // twice the rate held "5995 samples" against "4328").
        format!(
            "the trace holds {} controller samples ({have} at the trace's {:.0} Hz, {:.6} s) {whence}, the played feedforward {n_ff} samples ({:.6} s): the trace ends before the motion does; record the whole trial",
            have / dec.max(1),
            1.0 / dt,
            have as f64 * dt,
            (n_ff as f64) * dec as f64 * dt
        ),
    )
}

/// The trace sample `s` where the played reference `r` starts: the shift
/// minimising `sum_k (x[s + m k] - r[k] - b)^2` over integer `s` and a
/// constant `b` (an encoder offset or homing position must not move the
/// cut). Returns `s` and the RMS of the residual there.
///
/// Matching `y_m` against `r` needs no model: `y_m` follows `r` up to the
/// tracking error `e_c` (eq. 25), and the criterion's minimum sits at the
/// true start as long as the lag-like part of `e_c` is below half a trace
/// period (the criterion grows like `(v dt)^2` per sample of shift at
/// velocity `v`, and `e_c` moves its minimum by `<e_c v> / <v^2> / dt`
/// samples). With a recorded `r` the match is exact.
///
/// The correlation term is computed for every shift by FFT (one per phase
/// of the decimation), the three best shifts are then evaluated directly
/// (the FFT's rounding is far below the criterion's step, and the direct
/// sum makes the choice exact).
pub fn best_shift(x: &[f64], r: &[f64], m: usize) -> (usize, f64) {
    let n = r.len();
    let last = x.len() - m * (n - 1); // shifts 0..last
    let mean_r = r.iter().sum::<f64>() / n as f64;
    let mean_x = x.iter().sum::<f64>() / x.len() as f64;
    let rc: Vec<f64> = r.iter().map(|v| v - mean_r).collect();
    let xc: Vec<f64> = x.iter().map(|v| v - mean_x).collect();
    let sr: f64 = rc.iter().sum();
    let srr: f64 = rc.iter().map(|v| v * v).sum();
    let mut crit = vec![f64::INFINITY; last];
    let mut planner = realfft::RealFftPlanner::<f64>::new();
    for p in 0..m.min(last) {
        let xp: Vec<f64> = xc[p..].iter().step_by(m).copied().collect();
        let lags = (last - p).div_ceil(m);
        if lags == 0 {
            continue;
        }
        let size = (xp.len() + n).next_power_of_two();
        let fwd = planner.plan_fft_forward(size);
        let inv = planner.plan_fft_inverse(size);
        let mut a = vec![0.0; size];
        a[..xp.len()].copy_from_slice(&xp);
        let mut b = vec![0.0; size];
        for (k, v) in rc.iter().enumerate() {
            b[(size - k) % size] = *v; // time-reversed: the product gives the correlation
        }
        let mut fa = fwd.make_output_vec();
        let mut fb = fwd.make_output_vec();
        fwd.process(&mut a, &mut fa).expect("fft sizes");
        fwd.process(&mut b, &mut fb).expect("fft sizes");
        for (x, y) in fa.iter_mut().zip(&fb) {
            *x *= y;
        }
        let mut c = inv.make_output_vec();
        inv.process(&mut fa, &mut c).expect("fft sizes");
        // Running sums of xp over the window of n samples.
        let (mut sx, mut sxx) = (0.0, 0.0);
        for v in &xp[..n] {
            sx += v;
            sxx += v * v;
        }
        for j in 0..lags {
            if j > 0 {
                let (o, i) = (xp[j - 1], xp[j + n - 1]);
                sx += i - o;
                sxx += i * i - o * o;
            }
            let cj = c[j] / size as f64;
            let e = sxx - 2.0 * cj + srr - (sx - sr).powi(2) / n as f64;
            crit[p + m * j] = e;
        }
    }
    let exact = |s: usize| shift_residual(&xc, &rc, m, s);
    let mut order: Vec<usize> = (0..last).collect();
    order.sort_by(|&a, &b| crit[a].total_cmp(&crit[b]));
    let (s, e) = order
        .iter()
        .take(3)
        .map(|&s| (s, exact(s)))
        .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
        .expect("at least one shift");
    (s, (e / n as f64).sqrt())
}

/// `sum_k (x[s + m k] - r[k] - b)^2` at the best constant `b`: the
/// criterion of [`best_shift`] at shift `s`.
fn shift_residual(x: &[f64], r: &[f64], m: usize, s: usize) -> f64 {
    let n = r.len();
    let d: Vec<f64> = (0..n).map(|k| x[s + m * k] - r[k]).collect();
    let mean = d.iter().sum::<f64>() / n as f64;
    d.iter().map(|v| (v - mean).powi(2)).sum::<f64>()
}

/// A recorded trial as `learn` reads it: through `mapping` when the config
/// has a `[trace]` section, else as milc's own CSV. Returns the trial, the
/// resolution it recorded `r_d`, `r`, `u` to (for
/// [`Trial::check_played_within`]), and what the trace reading did.
pub fn read_recorded(
    path: &Path,
    mapping: Option<&TraceMapping>,
    ts: f64,
    played: Option<Played>,
) -> Result<(Trial, Resolution, Option<TraceReport>)> {
    match mapping {
        Some(m) => {
            let (t, rep) = read_trial(path, m, ts, played)?;
            Ok((t, rep.resolution, Some(rep)))
        }
        None => {
            let (t, res) = Trial::read_with_resolution(path, Some(ts))?;
            Ok((t, res, None))
        }
    }
}
