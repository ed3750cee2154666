//! All integration tests in one binary (saves link time on small CI machines).

mod bad_input;
mod cli;
mod common;
mod first_day;
mod fuzz;
mod ident;
mod ident_honest;
mod ilc;
mod lti;
mod regression;
mod report;
mod robust_q;
mod run_folder;
mod sim;
mod sim_flexible;
mod trajectory;
