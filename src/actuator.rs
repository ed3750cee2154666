//! What a trial asks of the actuator: the force command `tau` (cmd, when
//! the trial records it) and the velocity feedforward `u` (mm/s), their RMS,
//! MAX |.| and the RMS of their content above a band edge. On a drive,
//! high-frequency content in `u` and `tau` is current noise, heat, audible
//! noise and current-limit trips; none of it shows in the errors.
//!
//! The band split is one real FFT of the whole trial. Before it, the least
//! squares line (mean and trend) is removed: the DFT treats the trial as one
//! period, and a signal that ends elsewhere than it starts (a ramp-like `u`
//! during a move, an offset `tau` holding the axis against friction or
//! gravity) would have a jump at the wrap whose 1/f spectrum leaks into
//! every bin above the edge. The line is low-frequency content by
//! definition and is never counted above an edge. The RMS above `f_b` is
//! then, by Parseval, the RMS of the detrended signal with the bins below
//! `f_b` zeroed (bins at `k / (N Ts)`; a bin exactly at `f_b` counts as
//! above). The whole-signal RMS and MAX are of the signal as recorded.
//!
//! The band edges: the position loop's -3 dB bandwidth
//! ([`crate::plant::Blocks::position_bandwidth_hz`]), beyond which the loop
//! does not follow and content in the command is effort without effect on
//! the motion; and a fixed [`FIXED_EDGE_HZ`] = 200 Hz, the figure issue 19
//! quotes ("RMS tau above 200 Hz").

use serde::{Deserialize, Serialize};

use crate::metrics::{max_abs, rms};

/// The fixed band edge, Hz.
pub const FIXED_EDGE_HZ: f64 = 200.0;

/// The power of a signal per DFT bin, after removing its least-squares line.
#[derive(Debug, Clone)]
pub struct BandPower {
    /// Bin spacing `1 / (N Ts)`, Hz.
    df: f64,
    /// Per bin `k = 0..=N/2`: its share of the mean square (the two-sided
    /// power folded onto one side, so that the shares sum to the mean square
    /// of the detrended signal).
    power: Vec<f64>,
}

/// `v` less its least-squares line `a + b k`.
pub fn detrended(v: &[f64]) -> Vec<f64> {
    let n = v.len();
    if n < 2 {
        return vec![0.0; n];
    }
    let c = (n as f64 - 1.0) / 2.0;
    let mean = v.iter().sum::<f64>() / n as f64;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (k, x) in v.iter().enumerate() {
        let t = k as f64 - c;
        sxy += t * (x - mean);
        sxx += t * t;
    }
    let b = sxy / sxx;
    v.iter()
        .enumerate()
        .map(|(k, x)| x - mean - b * (k as f64 - c))
        .collect()
}

impl BandPower {
    /// The detrended signal's power per bin, sampled at `ts` (s).
    pub fn new(v: &[f64], ts: f64) -> Self {
        let n = v.len();
        if n < 3 {
            // A line through two points is the whole signal.
            return BandPower {
                df: 1.0 / (n.max(1) as f64 * ts),
                power: vec![0.0],
            };
        }
        let mut x = detrended(v);
        let fft = crate::signal::forward_fft(n);
        let mut spec = fft.make_output_vec();
        fft.process(&mut x, &mut spec)
            .expect("buffers of the planned length");
        let n2 = (n as f64) * (n as f64);
        let power = spec
            .iter()
            .enumerate()
            .map(|(k, c)| {
                // DC and (N even) Nyquist appear once in the two-sided sum, the others twice.
                let w = if k == 0 || (n.is_multiple_of(2) && k == n / 2) {
                    1.0
                } else {
                    2.0
                };
                w * c.norm_sqr() / n2
            })
            .collect();
        BandPower {
            df: 1.0 / (n as f64 * ts),
            power,
        }
    }

    /// RMS of the content at and above `f_hz` (0 at or beyond Nyquist).
    pub fn rms_above(&self, f_hz: f64) -> f64 {
        let first = (f_hz / self.df).ceil().max(0.0);
        if first >= self.power.len() as f64 {
            return 0.0;
        }
        self.power[first as usize..].iter().sum::<f64>().sqrt()
    }
}

/// RMS of `v` (sampled at `ts`) above `f_hz`, after removing its
/// least-squares line (see the module doc).
pub fn rms_above(v: &[f64], ts: f64, f_hz: f64) -> f64 {
    BandPower::new(v, ts).rms_above(f_hz)
}

/// The actuator figures of one trial, or of a feedforward (`u` only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActuatorFigures {
    /// The band edge `f_b`, Hz: the position loop's -3 dB bandwidth;
    /// absent when the plant is not known (a model file, a report without
    /// a configuration), and with it every `*_above_bw` figure.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bandwidth_hz: Option<f64>,
    /// RMS of the velocity feedforward `u`, mm/s.
    pub rms_u: f64,
    /// MAX |u|, mm/s.
    pub max_u: f64,
    /// RMS of `u` above `f_b`, mm/s.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub u_rms_above_bw: Option<f64>,
    /// RMS of `u` above 200 Hz, mm/s.
    pub u_rms_above_200hz: f64,
    /// RMS of the force command `tau`, cmd (when the trial records it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rms_tau: Option<f64>,
    /// MAX |tau|, cmd.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_tau: Option<f64>,
    /// RMS of `tau` above `f_b`, cmd.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tau_rms_above_bw: Option<f64>,
    /// RMS of `tau` above 200 Hz, cmd.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tau_rms_above_200hz: Option<f64>,
}

impl ActuatorFigures {
    /// The figures of `u` (mm/s) and, when recorded, `tau` (cmd), sampled
    /// at `ts`, with the band edge `bandwidth_hz` when known.
    pub fn of(u: &[f64], tau: Option<&[f64]>, ts: f64, bandwidth_hz: Option<f64>) -> Self {
        let pu = BandPower::new(u, ts);
        let pt = tau.map(|t| BandPower::new(t, ts));
        ActuatorFigures {
            bandwidth_hz,
            rms_u: rms(u),
            max_u: max_abs(u),
            u_rms_above_bw: bandwidth_hz.map(|f| pu.rms_above(f)),
            u_rms_above_200hz: pu.rms_above(FIXED_EDGE_HZ),
            rms_tau: tau.map(rms),
            max_tau: tau.map(max_abs),
            tau_rms_above_bw: pt
                .as_ref()
                .and_then(|p| bandwidth_hz.map(|f| p.rms_above(f))),
            tau_rms_above_200hz: pt.as_ref().map(|p| p.rms_above(FIXED_EDGE_HZ)),
        }
    }

    /// The figures of a trial.
    pub fn of_trial(t: &crate::io::Trial, bandwidth_hz: Option<f64>) -> Self {
        Self::of(&t.u, t.tau.as_deref(), t.ts, bandwidth_hz)
    }
}

/// What `milc learn` records of the actuator (sidecar key `actuator`): the
/// trial learned from, and the feedforward written for the next trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActuatorReport {
    /// The trial learned from (the average of repeats): its played `u` and
    /// recorded `tau`.
    pub trial: ActuatorFigures,
    /// The next feedforward `u_{j+1}` as written (no `tau`: that is the
    /// next trial's to record).
    pub next_ff: ActuatorFigures,
}

impl ActuatorReport {
    /// The report of a trial and the feedforward `u` learned from it.
    pub fn new(trial: &crate::io::Trial, next_u: &[f64], bandwidth_hz: Option<f64>) -> Self {
        ActuatorReport {
            trial: ActuatorFigures::of_trial(trial, bandwidth_hz),
            next_ff: ActuatorFigures::of(next_u, None, trial.ts, bandwidth_hz),
        }
    }

    /// The lines `milc learn` prints.
    pub fn text(&self) -> String {
        use std::fmt::Write;
        let fig = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
        let mut s = String::new();
        let mut row = |name: &str, c: [String; 4]| {
            let _ = writeln!(
                s,
                "{name:<14} {:>10} {:>10} {:>11} {:>13}",
                c[0], c[1], c[2], c[3]
            );
        };
        let t = &self.trial;
        row(
            "actuator",
            ["RMS", "MAX", "RMS > f_b", "RMS > 200 Hz"].map(String::from),
        );
        if t.rms_tau.is_some() {
            row(
                "tau (cmd)",
                [
                    fig(t.rms_tau),
                    fig(t.max_tau),
                    fig(t.tau_rms_above_bw),
                    fig(t.tau_rms_above_200hz),
                ],
            );
        }
        for (name, f) in [("u (mm/s)", t), ("next u (mm/s)", &self.next_ff)] {
            row(
                name,
                [
                    fig(Some(f.rms_u)),
                    fig(Some(f.max_u)),
                    fig(f.u_rms_above_bw),
                    fig(Some(f.u_rms_above_200hz)),
                ],
            );
        }
        let _ = writeln!(
            s,
            "f_b = {}{}",
            match t.bandwidth_hz {
                Some(f) => format!("{f:.2} Hz, the position loop's -3 dB bandwidth"),
                None => "unknown (a model file holds no plant; learn with --config)".to_string(),
            },
            if t.rms_tau.is_none() {
                "; tau not recorded in the trial"
            } else {
                ""
            }
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detrend_removes_a_line_exactly() {
        let v: Vec<f64> = (0..101).map(|k| 3.0 - 0.25 * k as f64).collect();
        assert!(detrended(&v).iter().all(|x| x.abs() < 1e-12));
        assert!(rms_above(&v, 2.5e-4, 10.0) < 1e-12);
    }

    #[test]
    fn short_signals_have_no_band_content() {
        assert_eq!(rms_above(&[], 1e-3, 1.0), 0.0);
        assert_eq!(rms_above(&[1.0, 2.0], 1e-3, 0.0), 0.0);
    }
}
