//! Alignment of a recorded trial with what was played: a constant delay
//! and constant encoder offsets.
//!
//! ILC compares sample `k` of the error with sample `k` of the feedforward;
//! a recording that starts a few samples late (a trigger delay) or whose
//! encoders' zeros differ (the table encoder referenced elsewhere than the
//! motor's) makes the update learn a shift or a step that is not there.
//! Both are constant, so both are cheap to find:
//!
//! - **delay of the recording**: the recorded `r` against the `r` of the
//!   feedforward that was played (`ff_NN.csv` beside `trial_NN.csv`);
//! - **delay of each encoder, on its own**: the recorded `y_m` against the
//!   model's prediction from the recorded `[u; r]` (`H_M`'s first output
//!   plus `r`), and the recorded `y_t` against `H_M`'s second output: a
//!   table scale with a latency the motor encoder has not (or the other way
//!   round) is found, and only that encoder is shifted;
//! - **offsets**: `y_m` and `y_t` against the model's prediction over the
//!   first samples (up to [`OFFSET_SAMPLES`]) in which the predicted motion
//!   stays below [`REST_MM`]: there the axis has hardly moved, and even a
//!   wrong model predicts it to a fraction of that (without a model: against
//!   `r_d[0]` at the first sample, the rest position).
//!
//! A delay is the integer lag `d` minimising the variance of
//! `recorded[k + d] - reference[k]` over the overlap (the cross-correlation
//! peak, made insensitive to an offset), searched up to [`MAX_LAG`] samples
//! for the recording and [`MAX_ENCODER_LAG`] for the encoders; it is
//! reported when the minimum lies inside the range and cuts the variance at
//! `d = 0` by [`RECORDING_GAIN`] or [`ENCODER_GAIN`]. An offset is
//! reported above [`OFFSET_MM`]. The corrected trial has the recorded
//! signals shifted by their delays (holding the edge value) and the offsets
//! subtracted.
//!
//! A negative encoder lag (the encoder *leads* the model's prediction) is
//! not a delay: no bus makes a measurement arrive before its cause. It is a
//! phase error of the model (up to a sample: the ZOH's half-sample and
//! rounding), and shifting data to hide it would teach the update a wrong
//! model. It is reported, never corrected; beyond [`MAX_ACAUSAL_LAG`]
//! samples `--align` refuses ([`Alignment::check_causal`]) with the figure.

use serde::{Deserialize, Serialize};

use crate::io::{Feedforward, Trial};
use crate::lti::StateSpace;

/// Largest recording delay searched, samples (50 ms at 4 kHz).
pub const MAX_LAG: usize = 200;

/// The recorded `r` is the played `r`: at the right lag the difference is
/// quantisation only, so the variance must drop a hundredfold.
pub const RECORDING_GAIN: f64 = 100.0;

/// Largest encoder delay searched, samples: bus and filter latencies are a
/// few samples. A model that is off also looks like a lag (it misplaces the
/// phase); bounding the search and demanding an interior minimum keeps such
/// a model from passing for an encoder delay.
pub const MAX_ENCODER_LAG: usize = 10;

/// The variance of `y_m` against the prediction must drop fourfold.
pub const ENCODER_GAIN: f64 = 4.0;

/// A lead of an encoder over the model's prediction up to this many samples
/// is a model's phase error within what sampling explains (reported, not
/// corrected); beyond it `--align` refuses.
pub const MAX_ACAUSAL_LAG: i64 = 1;

/// Longest stretch of samples the delay search looks at (see [`estimate_delay`]).
pub const WINDOW: usize = 1 << 14;

/// Smallest offset reported (and corrected), mm: 1 um.
pub const OFFSET_MM: f64 = 1e-3;

/// Offset beyond which `learn` refuses a trial it is not asked to align,
/// mm: 5 um, a few steps of a coarse (1 um) encoder and far beyond the
/// rest window's noise (the mean of up to [`OFFSET_SAMPLES`] quantised
/// samples). An absolute encoder's raw position (+100 mm) would otherwise
/// go straight into the feedforward (issue 22): the update reads it as a
/// tracking error of that size.
pub const REFUSE_OFFSET_MM: f64 = 5e-3;

/// An offset as it is corrected: in whole micrometres ([`OFFSET_MM`], the
/// smallest reported). What is left below half a micrometre is the rest
/// window's noise, not an offset; rounding it away makes a trial with an
/// absolute encoder's offset learn the same feedforward as the trial
/// without it (the recorded values differ by exactly that many um).
pub fn correction_mm(offset_mm: f64) -> f64 {
    (offset_mm / OFFSET_MM).round() / (1.0 / OFFSET_MM).round()
}

/// Most samples at the start over which offsets are estimated.
pub const OFFSET_SAMPLES: usize = 20;

/// Predicted motion (mm) below which the axis counts as still at rest.
pub const REST_MM: f64 = 1e-4;

/// What was found (and, with `applied`, corrected).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Alignment {
    /// The recorded `r` lags the played feedforward's `r` by this many
    /// samples (recorded[k + d] = played[k]); `None` without the ff file.
    pub recording_delay_samples: Option<i64>,
    /// The recorded `y_m` (motor encoder) lags the model's prediction by
    /// this many samples; `None` without a model that predicts `y_m` from
    /// `[u; r]`. Negative: it leads (not corrected, see the module).
    pub motor_encoder_delay_samples: Option<i64>,
    /// The same for `y_t` (table encoder), found on its own.
    pub table_encoder_delay_samples: Option<i64>,
    /// `y_m` offset (recorded minus expected), mm.
    pub offset_y_m_mm: f64,
    /// `y_t` offset (recorded minus expected), mm.
    pub offset_y_t_mm: f64,
    /// True when the corrections were applied (`--align`).
    pub applied: bool,
}

impl Alignment {
    /// True when anything worth correcting was found.
    pub fn found_something(&self) -> bool {
        self.recording_delay_samples.unwrap_or(0) != 0
            || self.motor_encoder_delay_samples.unwrap_or(0) != 0
            || self.table_encoder_delay_samples.unwrap_or(0) != 0
            || self.offset_y_m_mm.abs() > OFFSET_MM
            || self.offset_y_t_mm.abs() > OFFSET_MM
    }

    /// One line for people.
    pub fn describe(&self) -> String {
        let d = |v: Option<i64>| v.map_or("not checked".to_string(), |d| format!("{d} samples"));
        format!(
            "recording delay {}, motor encoder (y_m) delay {}, table encoder (y_t) delay {}, offsets y_m {:+.3} um, y_t {:+.3} um",
            d(self.recording_delay_samples),
            d(self.motor_encoder_delay_samples),
            d(self.table_encoder_delay_samples),
            self.offset_y_m_mm * 1e3,
            self.offset_y_t_mm * 1e3
        )
    }
}

impl Alignment {
    /// Refuse (exit 2) an encoder offset beyond [`REFUSE_OFFSET_MM`] of a
    /// trial learned without `--align`: name the encoder, the offset, and
    /// the two fixes (`--align`, or the `[trace]` offset of that signal;
    /// `trace` is the mapping the trial was read through, if any).
    pub fn check_offsets(
        &self,
        trial: &std::path::Path,
        trace: Option<&crate::io::trace::TraceMapping>,
    ) -> crate::error::Result<()> {
        for (name, what, off, ch) in [
            (
                "y_m",
                "motor encoder",
                self.offset_y_m_mm,
                trace.map(|t| &t.y_m),
            ),
            (
                "y_t",
                "table encoder",
                self.offset_y_t_mm,
                trace.map(|t| &t.y_t),
            ),
        ] {
            if off.abs() <= REFUSE_OFFSET_MM {
                continue;
            }
            let now = ch.map_or(0.0, |c| c.offset);
            return Err(crate::error::Error::Usage(format!(
                "{}: {name} ({what}) is offset by {off:+.6} mm from where the played reference puts it \
                 (at rest before the motion, against the model's prediction): an absolute encoder's position \
                 or a homing offset, which would be learned as a tracking error of that size; nothing was written. \
                 Pass --align to remove it, or set [trace] {name} = {{ ..., offset = {} }} so that the recording is relative \
                 (alignment found: {})",
                trial.display(),
                crate::error::num(now - correction_mm(off)),
                self.describe()
            )));
        }
        Ok(())
    }

    /// Refuse (exit 2) an encoder that leads the model's prediction by more
    /// than [`MAX_ACAUSAL_LAG`] samples: `--align` would have to shift
    /// data against causality to hide a model's phase error.
    pub fn check_causal(&self, trial: &std::path::Path) -> crate::error::Result<()> {
        for (name, d) in [
            ("motor encoder y_m", self.motor_encoder_delay_samples),
            ("table encoder y_t", self.table_encoder_delay_samples),
        ] {
            if let Some(d) = d.filter(|d| *d < -MAX_ACAUSAL_LAG) {
                return Err(crate::error::Error::Usage(format!(
                    "{}: the {name} leads the model's prediction by {} samples: no encoder delay explains a measurement                      before its cause, so --align does not shift it. The model's phase is off (check [plant] against                      a fresh identification, milc identify) or the recording's clock is; learn without --align only once that is understood",
                    trial.display(),
                    -d
                )));
            }
        }
        Ok(())
    }
}

/// The lag `d` (|d| < `max_lag`) minimising the variance of
/// `recorded[k + d] - reference[k]`, or 0 unless that minimum is inside the
/// search range (a minimum on its edge is a trend, not a delay) and divides
/// the variance at `d = 0` by more than `gain`.
pub fn estimate_delay(reference: &[f64], recorded: &[f64], max_lag: usize, gain: f64) -> i64 {
    let n = reference.len().min(recorded.len());
    if n < 8 {
        return 0;
    }
    if n > WINDOW {
        // A constant delay shows wherever the signal moves: search it in the
        // window around the fastest motion, which keeps the cost O(WINDOW)
        // per lag on a trial of any length.
        let fastest = (1..n)
            .max_by(|&a, &b| {
                let va = (reference[a] - reference[a - 1]).abs();
                let vb = (reference[b] - reference[b - 1]).abs();
                va.total_cmp(&vb)
            })
            .unwrap_or(0);
        let start = fastest.saturating_sub(WINDOW / 2).min(n - WINDOW);
        return estimate_delay(
            &reference[start..start + WINDOW],
            &recorded[start..start + WINDOW],
            max_lag,
            gain,
        );
    }
    let max_lag = max_lag.min(n / 4) as i64;
    // Over the overlap `k` in `[max(0, -d), min(n, n - d))`, as slices: no
    // bounds test per sample; the sums in four interleaved lanes, which the
    // compiler keeps in vector registers (one running sum is a chain of
    // dependent additions it may not reorder: issue 21 measured the search
    // at a tenth of a short `learn`). The lanes change the sums' rounding,
    // not which lag is best beyond the `gain` margin.
    let var_at = |d: i64| -> f64 {
        let lo = (-d).max(0) as usize;
        let hi = (n as i64 - d.max(0)) as usize;
        let rec = &recorded[(lo as i64 + d) as usize..(hi as i64 + d) as usize];
        let refs = &reference[lo..hi];
        let (mut s4, mut q4) = ([0.0f64; 4], [0.0f64; 4]);
        let (rc, rr) = (rec.chunks_exact(4), refs.chunks_exact(4));
        let (tail_x, tail_r) = (rc.remainder(), rr.remainder());
        for (x, r) in rc.zip(rr) {
            for j in 0..4 {
                let e = x[j] - r[j];
                s4[j] += e;
                q4[j] += e * e;
            }
        }
        let (mut s, mut s2) = (
            (s4[0] + s4[1]) + (s4[2] + s4[3]),
            (q4[0] + q4[1]) + (q4[2] + q4[3]),
        );
        for (x, r) in tail_x.iter().zip(tail_r) {
            let x = x - r;
            s += x;
            s2 += x * x;
        }
        let m = (hi - lo) as f64;
        let mean = s / m;
        (s2 / m - mean * mean).max(0.0)
    };
    let v0 = var_at(0);
    // Nothing beats a variance of 0 (every `var_at` is >= 0): the recorded
    // `r` that is the played one bit for bit ends the search here, its 2
    // `max_lag` other lags unlooked at (a tenth of a short `learn`'s
    // checks, issue 21); the answer is the search's.
    if v0 == 0.0 {
        return 0;
    }
    let (mut best, mut best_v) = (0i64, v0);
    for d in -max_lag..=max_lag {
        let v = var_at(d);
        if v < best_v {
            best = d;
            best_v = v;
        }
    }
    if best != 0 && best.abs() < max_lag && best_v * gain < v0 {
        best
    } else {
        0
    }
}

/// `out[k] = x[k + d]`, holding the first or last value beyond the ends.
pub fn shift(x: &[f64], d: i64) -> Vec<f64> {
    let n = x.len() as i64;
    if n == 0 {
        return vec![];
    }
    (0..n)
        .map(|k| x[(k + d).clamp(0, n - 1) as usize])
        .collect()
}

/// Shift the whole recording by `d` samples (a recording delay).
fn shift_all(trial: &mut Trial, d: i64) {
    if d == 0 {
        return;
    }
    for v in [
        &mut trial.y_m,
        &mut trial.y_t,
        &mut trial.r_d,
        &mut trial.r,
        &mut trial.u,
    ] {
        *v = shift(v, d);
    }
    trial.u_c = trial.u_c.as_ref().map(|v| shift(v, d));
    trial.tau = trial.tau.as_ref().map(|v| shift(v, d));
}

/// The model's motor position `y_m` over the whole of the played `ff`:
/// what a trace's recorded `y_m` is matched against to find where the
/// motion starts (`io::trace`). Against the played `r` itself, the match
/// would take the position loop's lag (`1/kpp` without velocity
/// feedforward: 22 samples at 4 kHz for the shipped axis) for a shift.
pub fn expected_y_m(predictor: &StateSpace, ff: &Feedforward) -> Option<Vec<f64>> {
    let t = Trial {
        ts: ff.ts,
        r_d: ff.r_d.clone(),
        r: ff.r.clone(),
        u: ff.u.clone(),
        y_m: Vec::new(),
        y_t: Vec::new(),
        u_c: None,
        tau: None,
    };
    predict(predictor, &t, ff.len()).map(|p| p.0)
}

/// The predicted `[y_m, y_t]` of `predictor` (`H_M`: `[u; r] -> [y_m - r; y_t]`).
/// The axis rests at `r_d[0]` before the trial, so the prediction is made
/// for the motion relative to that position (zero initial state of the
/// deviation) and shifted back: a trial that starts at 100 mm is not an
/// offset of 100 mm.
/// The model's `y_m`, `y_t` over the first `upto` samples (the response is
/// causal: the first samples need only the first inputs).
fn predict(predictor: &StateSpace, trial: &Trial, upto: usize) -> Option<(Vec<f64>, Vec<f64>)> {
    if predictor.n_inputs() != 2 || predictor.n_outputs() != 2 || trial.is_empty() {
        return None;
    }
    let upto = upto.min(trial.len());
    let base = trial.r_d[0];
    let r: Vec<f64> = trial.r[..upto].iter().map(|r| r - base).collect();
    let mut y = predictor.forced_response(&[&trial.u[..upto], &r]);
    let y_t: Vec<f64> = y.pop()?.iter().map(|y| y + base).collect();
    let y_m: Vec<f64> = y.pop()?.iter().zip(&trial.r).map(|(e, r)| e + r).collect();
    Some((y_m, y_t))
}

/// Find the delays and offsets of `trial`, and return the corrected trial
/// (used only with `--align`). `played` is the feedforward that was played
/// (when it is beside the trial); `predictor` is `H_M` (when known).
pub fn analyse(
    trial: &Trial,
    played: Option<&Feedforward>,
    predictor: Option<&StateSpace>,
) -> (Alignment, Trial) {
    let (a, t) = analyse_corrected(trial, played, predictor);
    (a, t.unwrap_or_else(|| trial.clone()))
}

/// [`analyse`], with the corrected trial `None` when nothing needs
/// correcting (the trial as it is): the copy is made only once a
/// correction is found (issue 21: the unconditional copy of every column
/// was 48 MB at N = 1e6, for a trial that `learn` without `--align` then
/// drops).
pub fn analyse_corrected(
    trial: &Trial,
    played: Option<&Feedforward>,
    predictor: Option<&StateSpace>,
) -> (Alignment, Option<Trial>) {
    let mut a = Alignment::default();
    let mut t = std::borrow::Cow::Borrowed(trial);
    if let Some(ff) = played.filter(|ff| ff.len() == trial.len()) {
        let d = estimate_delay(&ff.r, &trial.r, MAX_LAG, RECORDING_GAIN);
        a.recording_delay_samples = Some(d);
        if d != 0 {
            let t = t.to_mut();
            shift_all(t, d);
            // The recording's ends are padded: what was played is known exactly.
            t.r_d = ff.r_d.clone();
            t.r = ff.r.clone();
            t.u = ff.u.clone();
        }
    }
    // The encoder delay is searched from where the motion starts, over two
    // search windows: predicting the whole of a million-sample trial would
    // cost more than the update itself.
    let moves =
        t.r.iter()
            .position(|v| (v - t.r[0]).abs() > REST_MM)
            .unwrap_or(0);
    let upto = moves.saturating_add(2 * WINDOW).max(OFFSET_SAMPLES);
    let pred = predictor.and_then(|p| predict(p, &t, upto));
    if let Some((y_m_pred, y_t_pred)) = &pred {
        let m = y_m_pred.len();
        let dm = estimate_delay(y_m_pred, &t.y_m[..m], MAX_ENCODER_LAG, ENCODER_GAIN);
        let dt = estimate_delay(y_t_pred, &t.y_t[..m], MAX_ENCODER_LAG, ENCODER_GAIN);
        a.motor_encoder_delay_samples = Some(dm);
        a.table_encoder_delay_samples = Some(dt);
        // Only a delay (the encoder lags) is corrected, each encoder by its own.
        if dm > 0 {
            let y = shift(&t.y_m, dm);
            t.to_mut().y_m = y;
        }
        if dt > 0 {
            let y = shift(&t.y_t, dt);
            t.to_mut().y_t = y;
        }
    }
    // The prediction depends on `[u; r]` only, which the encoder shift left alone.
    // Only the samples before the predicted motion reaches 0.1 um count:
    // there a wrong model cannot pass for an offset.
    if !t.is_empty() {
        let mean =
            |y: &[f64], p: &[f64], k: usize| (0..k).map(|i| y[i] - p[i]).sum::<f64>() / k as f64;
        match &pred {
            Some((pm, pt)) => {
                let base = t.r_d[0];
                let k = (0..OFFSET_SAMPLES.min(t.len()))
                    .take_while(|&i| (pm[i] - base).abs().max((pt[i] - base).abs()) <= REST_MM)
                    .count()
                    .max(1);
                a.offset_y_m_mm = mean(&t.y_m, pm, k);
                a.offset_y_t_mm = mean(&t.y_t, pt, k);
            }
            None => {
                a.offset_y_m_mm = t.y_m[0] - t.r_d[0];
                a.offset_y_t_mm = t.y_t[0] - t.r_d[0];
            }
        }
    }
    if a.offset_y_m_mm.abs() > OFFSET_MM {
        let c = correction_mm(a.offset_y_m_mm);
        t.to_mut().y_m.iter_mut().for_each(|y| *y -= c);
    }
    if a.offset_y_t_mm.abs() > OFFSET_MM {
        let c = correction_mm(a.offset_y_t_mm);
        t.to_mut().y_t.iter_mut().for_each(|y| *y -= c);
    }
    let corrected = match t {
        std::borrow::Cow::Owned(t) => Some(t),
        std::borrow::Cow::Borrowed(_) => None,
    };
    (a, corrected)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trial_at_rest_away_from_zero_is_no_offset() {
        // A static "axis" y = r: any predictor with unit DC gain; here the
        // identity on r (output 0 is y_m - r = 0, output 1 is y_t = r).
        let h = StateSpace::gain(
            nalgebra::DMatrix::from_row_slice(2, 2, &[0.0, 0.0, 0.0, 1.0]),
            Some(1e-3),
        );
        let n = 50;
        let t = Trial {
            ts: 1e-3,
            r_d: vec![100.0; n],
            r: vec![100.0; n],
            u: vec![0.0; n],
            y_m: vec![100.0; n],
            y_t: vec![100.0; n],
            u_c: None,
            tau: None,
        };
        let (a, _) = analyse(&t, None, Some(&h));
        assert!(!a.found_something(), "{a:?}");
        let mut off = t.clone();
        off.y_t.iter_mut().for_each(|y| *y += 0.01);
        let (a, fixed) = analyse(&off, None, Some(&h));
        assert!((a.offset_y_t_mm - 0.01).abs() < 1e-12, "{a:?}");
        assert!((fixed.y_t[7] - 100.0).abs() < 1e-12);
    }

    #[test]
    fn finds_a_shift_of_a_smooth_move() {
        let n = 400;
        let x: Vec<f64> = (0..n)
            .map(|k| (1.0 - (k as f64 / n as f64 * std::f64::consts::TAU).cos()) * 5.0)
            .collect();
        let late = shift(&x, -7); // recorded[k] = x[k - 7]: the recording lags by 7
        assert_eq!(estimate_delay(&x, &late, MAX_LAG, RECORDING_GAIN), 7);
        // Beyond the search range: not a delay.
        assert_eq!(estimate_delay(&x, &late, 5, 4.0), 0);
        let offset: Vec<f64> = x.iter().map(|v| v + 0.3).collect();
        assert_eq!(estimate_delay(&x, &offset, MAX_LAG, RECORDING_GAIN), 0);
        // The played `r` recorded bit for bit: 0, even where a period of
        // the signal (50 samples here) matches as well (the search keeps
        // d = 0 on a tie, and the early end must too).
        let periodic: Vec<f64> = (0..n).map(|k| ((k % 50) as f64).sqrt()).collect();
        assert_eq!(
            estimate_delay(&periodic, &periodic, MAX_LAG, RECORDING_GAIN),
            0
        );
        // A long trial (searched in a window around the fastest motion).
        let n = 3 * WINDOW;
        let x: Vec<f64> = (0..n)
            .map(|k| ((k as f64 / n as f64) * 40.0).sin() + (k as f64 / n as f64))
            .collect();
        assert_eq!(
            estimate_delay(&x, &shift(&x, 11), MAX_LAG, RECORDING_GAIN),
            -11
        );
    }
}
