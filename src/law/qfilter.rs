//! The robustness filter `Q` of the learning update (`[learning]
//! q_cutoff_hz`): a zero-phase low-pass ([`ZeroPhaseLowPass`]) on the
//! learned feedforward (see `law` for the two forms).
//!
//! # Why a Q filter
//!
//! The norm-optimal update contracts where the learning model is right;
//! where the true plant's phase differs from the model's by more than 90
//! degrees (a mode the model does not have, an unmodelled delay) no choice
//! of the weights of eq. (5) makes it contract, and the error grows in that
//! band from trial to trial. The standard remedy is not to learn there:
//! a low-pass `Q` in the update, with its cutoff below the band where the
//! model is wrong (Bristow, Tharayil & Alleyne, "A survey of iterative
//! learning control", IEEE Control Systems Magazine 26(3), 2006, Section
//! "Robustness" / Q-filter design; Norrlöf & Gunnarsson, "Time and
//! frequency domain convergence properties in iterative learning control",
//! Int. J. Control 75(14), 2002, the frequency-domain condition
//! `|Q (1 - L P)| < 1`). It must be zero-phase: a causal low-pass delays
//! the update, which is a phase error of its own, exactly what `Q` is there
//! to avoid. On a finite trial a non-causal filter costs nothing (the whole
//! trial is at hand between trials).
//!
//! # Where it acts
//!
//! `law` applies it: by default on the whole learned signal (the
//! standard form, `f_{j+1} - f_b = Q (L_u f_j + L_e e_j - f_b)`, with `f_b`
//! the nominal feedforward `u = 0`, `r = r_d`), which contracts in the stop
//! band whatever the model's phase there; with `q_form = "increment"` on
//! the increment only, `f_{j+1} = f_j + Q Delta*`, which freezes the stop
//! band instead and lets a band where the model's phase is wrong by more
//! than 90 degrees grow slowly (`|1 - q (1 - mu)| > 1` for every `q > 0`
//! when `Re mu > 1`; `tests/production.rs` shows it over 200 trials). See
//! `law` for what each form gives up.
//!
//! Per channel: one cutoff for every channel of `f`, or one per channel
//! (`[u, r]` for MILC; DILC's one channel `u` takes the first). What is
//! written, and what the sidecar predicts, is after `Q`: the prediction is
//! `e_{j+1} = e_j - H (f_{j+1} - f_j)` through the model, and the cost of
//! eq. (5) is that of the written update.

use crate::error::{Error, Result};
use crate::lti::filter::ZeroPhaseLowPass;

/// `Q`: one zero-phase low-pass per input channel of the learning model.
#[derive(Debug, Clone, PartialEq)]
pub struct QFilter {
    channels: Vec<ZeroPhaseLowPass>,
}

impl QFilter {
    /// The filter for `inputs` channels at sample period `ts` from the
    /// cutoffs of `[learning] q_cutoff_hz` (one for all, or one per
    /// channel; a channel beyond the list takes the last).
    pub fn new(cutoffs_hz: &[f64], inputs: usize, ts: f64) -> Result<Self> {
        if cutoffs_hz.is_empty() {
            return Err(Error::Usage("q_cutoff_hz: no cutoff given".into()));
        }
        let channels = (0..inputs)
            .map(|i| ZeroPhaseLowPass::new(cutoffs_hz[i.min(cutoffs_hz.len() - 1)], ts))
            .collect::<Result<Vec<_>>>()?;
        Ok(QFilter { channels })
    }

    /// The cutoff (-3 dB) of each channel, Hz.
    pub fn cutoffs_hz(&self) -> Vec<f64> {
        self.channels.iter().map(|c| c.cutoff_hz()).collect()
    }

    /// `Q`'s frequency response on `channel` at `f_hz`: real, in [0, 1]
    /// (zero phase; see [`ZeroPhaseLowPass::gain`]). For the convergence
    /// factor of the filtered iteration, `f_{j+1} - f_j = Q Delta*`.
    pub fn gain(&self, channel: usize, f_hz: f64) -> f64 {
        self.channels[channel].gain(f_hz)
    }

    /// `Q Delta` per channel.
    pub fn apply(&self, delta: &[Vec<f64>]) -> Vec<Vec<f64>> {
        delta
            .iter()
            .zip(&self.channels)
            .map(|(d, q)| q.apply_increment(d))
            .collect()
    }

    /// Channel `i`'s filter.
    pub fn channel(&self, i: usize) -> &ZeroPhaseLowPass {
        &self.channels[i]
    }

    /// The sample period the filter was designed for, s.
    pub fn ts(&self) -> f64 {
        self.channels[0].ts()
    }
}
