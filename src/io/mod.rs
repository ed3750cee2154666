//! Files in and out: CSV tables by header name, TOML text with
//! `file:line:column` errors, atomic writes and the iteration naming scheme.
//! `io` knows no domain: it imports nothing of `plant`, `ilc`, `sim` or
//! `ident`; those parse their own sections through it.

pub mod atomic;
pub mod config;
pub mod export;
pub mod files;
pub mod naming;
pub mod output;
pub mod read;
pub mod table;
pub mod trace;

pub use atomic::{write_all_atomic, write_atomic, Overwrite};
pub use files::{Feedforward, Reference, Trial};
pub use output::WritePlan;
