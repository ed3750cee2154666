//! Files in and out: CSV tables by header name, the axis configuration,
//! atomic writes and the iteration naming scheme.

pub mod atomic;
pub mod config;
pub mod export;
pub mod files;
pub mod model_file;
pub mod naming;
pub mod table;
pub mod trace;

pub use atomic::{write_all_atomic, write_atomic, Overwrite};
pub use config::AxisConfig;
pub use files::{Feedforward, Reference, Trial};
