//! All integration tests in one binary (saves link time on small CI machines).

mod common;
mod ident;
mod ilc;
mod lti;
mod regression;
mod report;
mod sim;
mod trajectory;
