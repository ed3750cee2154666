//! Norm-optimal iterative learning control: the learning models (`H_D`,
//! App. B; `H_M`, eq. 27 / Lemma 1), the weights of eq. (5), the exact
//! minimiser by two routes (dense [`lifted`], eqs. 7-8; O(N) [`riccati`]),
//! the update step on trial data ([`update`]) and the noncausal inverse
//! `r_0 = P_z^{-1} r_d` ([`inverse`]).

pub mod align;
pub mod basis;
pub mod budget;
pub mod constrain;
pub mod constrained;
pub mod convergence;
pub mod dare;
pub mod guard;
pub mod inverse;
pub mod iteration;
pub mod law;
pub mod lifted;
pub mod limits;
pub mod model;
pub mod model_file;
pub mod nonrepeating;
pub mod plausibility;
pub mod projection;
pub mod qfilter;
pub mod recorded;
pub mod recording_delay;
pub mod riccati;
pub mod settings;
pub mod step;
pub mod update;

pub use model::{LearningModel, Weights};
pub use settings::{LearningSection, Method, QForm, Solver as SolverKind, Weight};
pub use update::{Solution, Solver};
