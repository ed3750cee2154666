//! All integration tests in one binary (saves link time on small CI machines).

mod alignment;
mod bad_input;
mod certify;
mod cli;
mod common;
mod convergence;
mod export;
mod first_day;
mod fuzz;
mod guard;
mod ident;
mod ident_honest;
mod ilc;
mod init_check;
mod limits;
mod lti;
mod regression;
mod report;
mod riccati_trust;
mod robust_q;
mod run_folder;
mod safe_writes;
mod sim;
mod sim_flexible;
mod trace;
mod trajectory;
