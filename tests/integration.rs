//! All integration tests in one binary (saves link time on small CI machines).

mod bad_input;
mod cli;
mod common;
mod convergence;
mod first_day;
mod fuzz;
mod ident;
mod ident_honest;
mod ilc;
mod lti;
mod regression;
mod riccati_trust;
mod report;
mod run_folder;
mod safe_writes;
mod sim;
mod trajectory;
