//! Learning models in state space, zero initial state of every block.
//!
//! - DILC (App. B, Lemma A1): `H_D = S P_M P_z`, input `u`, output `y_t`;
//!   the error is `e_z = r_d - y_t` and `r = r_d` throughout.
//! - MILC (eq. 27, Lemma 1): input `f = [u; r]`, output `[y_m - r; y_t]`,
//!   `H_M = [[P_M S, -S], [P_M P_z S, C_p P_M P_z S]]`, so that
//!   `e = [e_c; e_z] = [0; r_d] - H_M f` (eq. 28).
//!
//! Both are composed from the blocks with `series`/`feedback`/stacking, not
//! written out as in Lemma 1: that way a biproper `P_z` (`D_z != 0`, as the
//! sampled two-mass `P_z` is) carries its `D_z` terms into `C` and `D`
//! without special cases.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::law::qfilter::QFilter;
use crate::law::settings::{LearningSection, Method};
use crate::law::Law;
use crate::lti::StateSpace;
use crate::plant::Blocks;

/// Diagonal weights of eq. (5), one value per channel:
/// `W_q = blockdiag(q_i I_N)`, `W_r = blockdiag(r_i I_N)`, `W_s = blockdiag(s_i I_N)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Weights {
    /// On the error `e_{j+1}`, per output channel.
    pub q: Vec<f64>,
    /// On the change `f_{j+1} - f_j`, per input channel.
    pub r: Vec<f64>,
    /// On the size `f_{j+1}`, per input channel.
    pub s: Vec<f64>,
}

impl Weights {
    /// The weights of a method. MILC: `wq` on `[e_c, e_z]`, `wr`/`ws` on
    /// `[u, r]`. DILC has one error (the table's) and one input (`u`): it
    /// takes `wq`'s table entry and `wr`'s, `ws`'s `u` entry.
    pub fn for_method(method: Method, l: &LearningSection) -> Self {
        match method {
            Method::Milc => Weights {
                q: vec![l.wq.channel(0), l.wq.channel(1)],
                r: vec![l.wr.channel(0), l.wr.channel(1)],
                s: vec![l.ws.channel(0), l.ws.channel(1)],
            },
            Method::Dilc => Weights {
                q: vec![l.wq.channel(1)],
                r: vec![l.wr.channel(0)],
                s: vec![l.ws.channel(0)],
            },
        }
    }
}

/// A learning model: the system `H` and the weights of its update.
#[derive(Debug, Clone, PartialEq)]
pub struct LearningModel {
    pub method: Method,
    /// `H_M` (MILC) or `H_D` (DILC).
    pub h: StateSpace,
    /// DILC only: `P_M S`, `u -> y_m`, to predict the motor error `e_c`,
    /// which `H_D` does not see.
    pub motor: Option<StateSpace>,
    pub weights: Weights,
    /// The robustness filter, if any (where it acts: `law.form`).
    pub q: Option<QFilter>,
    /// Q's form and the learning gain (`law`).
    pub law: Law,
    /// MILC: `P_z`, for the standard form's nominal feedforward
    /// `r_0 = P_z^{-1} r_d` (`law`); kept in the model file; `None`
    /// for DILC and from an older model file, where `r_d` stands in.
    pub pz: Option<StateSpace>,
}

impl LearningModel {
    pub fn new(method: Method, blocks: &Blocks, learning: &LearningSection) -> Result<Self> {
        let (h, motor) = match method {
            Method::Milc => (milc_model(blocks)?, None),
            Method::Dilc => (dilc_model(blocks)?, Some(blocks.pm_s()?)),
        };
        let q = match learning.q_cutoff_hz {
            Some(c) => Some(QFilter::new(
                &[c.channel(0), c.channel(1)][..h.n_inputs()],
                h.n_inputs(),
                blocks.ts,
            )?),
            None => None,
        };
        Ok(LearningModel {
            method,
            h,
            motor,
            weights: Weights::for_method(method, learning),
            q,
            law: Law::new(method, learning),
            pz: (method == Method::Milc).then(|| blocks.pz.clone()),
        })
    }

    /// Sample period of the model, s.
    pub fn ts(&self) -> f64 {
        self.h.ts.unwrap_or(0.0)
    }

    /// A digest of everything the update depends on (method, matrices,
    /// weights, sample period): two sidecars with the same digest were
    /// computed with the same model.
    pub fn digest(&self) -> String {
        use sha2::{Digest, Sha256};
        let mut hasher = Sha256::new();
        hasher.update(format!("{:?}", self.method).as_bytes());
        hasher.update(self.ts().to_le_bytes());
        let sys = std::iter::once(&self.h).chain(self.motor.as_ref());
        for s in sys {
            for m in [&s.a, &s.b, &s.c, &s.d] {
                hasher.update((m.nrows() as u64).to_le_bytes());
                hasher.update((m.ncols() as u64).to_le_bytes());
                for v in m.iter() {
                    hasher.update(v.to_le_bytes());
                }
            }
        }
        for w in [&self.weights.q, &self.weights.r, &self.weights.s] {
            for v in w {
                hasher.update(v.to_le_bytes());
            }
        }
        // Only when there is one: models without Q keep their digests.
        if let Some(q) = &self.q {
            hasher.update(b"q_cutoff_hz");
            for v in q.cutoffs_hz() {
                hasher.update(v.to_le_bytes());
            }
        }
        // The law only when it is not the paper's: older digests stay.
        if self.law != Law::default() {
            hasher.update(format!("{:?}", self.law).as_bytes());
        }
        let out = hasher.finalize();
        out.iter().take(16).map(|b| format!("{b:02x}")).collect()
    }

    /// Names of the input channels (the columns of the feedforward).
    pub fn input_names(&self) -> &'static [&'static str] {
        match self.method {
            Method::Milc => &["u", "r"],
            Method::Dilc => &["u"],
        }
    }

    /// Names of the error channels.
    pub fn error_names(&self) -> &'static [&'static str] {
        match self.method {
            Method::Milc => &["e_c", "e_z"],
            Method::Dilc => &["e_z"],
        }
    }
}

/// `H_D = S P_M P_z`: `u -> y_t` (App. B).
pub fn dilc_model(b: &Blocks) -> Result<StateSpace> {
    b.pm_s()?.series(&b.pz)
}

/// `H_M` of eq. (27): `[u; r] -> [y_m - r; y_t]`.
pub fn milc_model(b: &Blocks) -> Result<StateSpace> {
    let t = Some(b.ts);
    // y_m = P_M S (u + C_p r): the loop sees u at the velocity command and r
    // through the position controller.
    let entry = StateSpace::scalar(1.0, t).hstack(&b.cp)?;
    let ym = entry.series(&b.pm_s()?)?;
    // [y_m; r]
    let ym_r = ym.vstack(&StateSpace::gain(
        DMatrix::from_row_slice(1, 2, &[0.0, 1.0]),
        t,
    ))?;
    // [y_m; r] -> [y_m - r; P_z y_m]
    let out = StateSpace::gain(DMatrix::from_row_slice(1, 2, &[1.0, -1.0]), t)
        .vstack(&b.pz.hstack(&StateSpace::gain(DMatrix::zeros(1, 1), t))?)?;
    ym_r.series(&out)
}
