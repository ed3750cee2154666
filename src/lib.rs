//! # milc — norm-optimal iterative learning control for flexible feed drives
//!
//! milc computes, between two trials of a repeated motion on a CNC feed
//! drive, the next trial's feedforward by the norm-optimal ILC of
//! *Multivariable Iterative Learning Control Design for Precision Control of
//! Flexible Feed Drives*:
//!
//! - **MILC** learns `f = [u; r]` (velocity-command offset and corrected
//!   reference) from both encoders, `e = [e_c; e_z]`, with the 2x2 learning
//!   model `H_M` of eq. (27) / Lemma 1, so that the motor-side feedback error
//!   and the table-side error can vanish together (Remark 3);
//! - **DILC** learns `u` from the table error alone with `H_D = S P_M P_z`
//!   (App. B), which fights the feedback loop (Proposition 1).
//!
//! The update minimises eq. (5) exactly (eqs. 7-8), either densely
//! ([`law::lifted`], O(N^3), for checking) or as a finite-horizon LQ problem
//! ([`law::riccati`], O(N)).
//!
//! Layout, one concept per folder:
//! - [`lti`]: discrete LTI systems (`StateSpace`, `series`, `feedback`,
//!   `c2d`, lifted matrices); [`plant`]: the two-mass drive and the
//!   cascaded loop (eqs. 10, 40-42);
//! - [`law`]: the learning law, a pure function of a trial's errors: the
//!   learning models, the weights of eq. (5), the exact update by two routes,
//!   the robustness filter and gain, convergence, the inverse
//!   `r_0 = P_z^{-1} r_d`, the basis-parameter update;
//! - [`limits`]: what the drive may be asked to play, and the update under
//!   those limits (clip, or the constrained optimum);
//! - [`iteration`]: everything around one trial on a machine: reading and
//!   checking the recording, alignment, plausibility, the divergence guard,
//!   and [`iteration::iterate`], which calls the law;
//! - [`ident`] identification from records; [`certify`] the robustness
//!   certificate; [`sim`] the simulator; [`report`] the reports and figures;
//! - [`io`]: files (it knows nothing of learning); [`export`]: a
//!   feedforward in a controller's own format.

pub mod actuator;
pub mod certify;
pub mod config;
pub mod controllers;
pub mod error;
pub mod export;
pub mod figure;
pub mod ident;
pub mod io;
pub mod iteration;
pub mod law;
pub mod limits;
pub mod lti;
pub mod metrics;
pub mod parallel;
pub mod plant;
pub mod report;
pub mod run;
pub mod signal;
pub mod sim;
pub mod trajectory;
pub mod tune;

pub use error::{Error, Result};
