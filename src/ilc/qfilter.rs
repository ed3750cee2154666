//! The robustness filter `Q` of the learning update (`[learning]
//! q_cutoff_hz`): a zero-phase low-pass ([`ZeroPhaseLowPass`]) on the
//! increment of the feedforward,
//!
//! `f_{j+1} = f_j + Q Delta*_j`,
//!
//! where `Delta*_j` is the norm-optimal increment of eq. (5) (eqs. 7-8).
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
//! # Why on the increment, not on `f_{j+1}`
//!
//! The survey's form filters the whole next input, `f_{j+1} = Q (f_j + L
//! e_j)`. Here it filters only the change `Delta* = f_{j+1} - f_j`:
//!
//! - MILC's `f` holds the corrected reference `r`, which is the commanded
//!   move itself (`r_0 = P_z^{-1} r_d`, mm): a low-pass on `f_{j+1}` would
//!   cut the move's own high-frequency content in every trial and bias the
//!   converged error (the survey's "Q trades tracking for robustness");
//!   filtering the change leaves what the initial feedforward and earlier
//!   trials put there untouched;
//! - a feedforward that the update does not change comes out exactly
//!   unchanged (`Q 0 = 0`), so a converged loop stays converged and a
//!   constant is not filtered away at the edges;
//! - in the stop band learning stops instead of forgetting: the
//!   iteration's factor there tends to 1 (`f` no longer changes), so the
//!   growth at a wrongly modelled mode is scaled down by `Q`'s attenuation
//!   there (48 dB per octave above the cutoff) rather than removed. Over
//!   the tens of trials of a run, with the cutoff well below the mode, that
//!   is below the noise (`tests/robust_q.rs` runs 30 trials on
//!   `configs/axis_x_flexible.toml`); a cutoff close to the mode is not.
//!
//! Per channel: one cutoff for every channel of `f`, or one per channel
//! (`[u, r]` for MILC; DILC's one channel `u` takes the first). What is
//! written, and what the sidecar predicts, is after `Q`: the prediction is
//! `e_{j+1} = e_j - H (Q Delta*)` through the model, and the cost of eq. (5)
//! is that of the filtered update.

use crate::error::{Error, Result};
use crate::lti::filter::ZeroPhaseLowPass;
use crate::lti::StateSpace;

use super::model::Weights;
use super::update::{cost, Solution};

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

    /// The update as it is written: the solver's norm-optimal `sol` for
    /// the feedforward `f` and error `e`, with its increment filtered,
    /// `f_{j+1} = f + Q Delta*`, and the model `h`'s prediction of what
    /// that feedforward does, `e_{j+1} = e - h (Q Delta*)` (eq. 9), with
    /// the cost of eq. (5) for it.
    pub fn filter_update(
        &self,
        h: &StateSpace,
        w: &Weights,
        f: &[&[f64]],
        e: &[&[f64]],
        sol: Solution,
    ) -> Solution {
        let delta = self.apply(&sol.delta);
        let f_next: Vec<Vec<f64>> = f
            .iter()
            .zip(&delta)
            .map(|(f, d)| f.iter().zip(d).map(|(a, b)| a + b).collect())
            .collect();
        let inputs: Vec<&[f64]> = delta.iter().map(|d| d.as_slice()).collect();
        let dy = h.forced_response(&inputs);
        let e_pred: Vec<Vec<f64>> = e
            .iter()
            .zip(&dy)
            .map(|(e, d)| e.iter().zip(d).map(|(a, b)| a - b).collect())
            .collect();
        let cost = cost(w, &e_pred, &delta, &f_next);
        Solution {
            f_next,
            delta,
            e_pred,
            cost,
        }
    }
}
