//! All integration tests in one binary (saves link time on small CI machines).

mod common;
mod ilc;
mod lti;
mod regression;
mod sim;
mod trajectory;
mod report;
