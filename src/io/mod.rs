//! Files in and out: CSV tables by header name, the axis configuration,
//! atomic writes and the iteration naming scheme.

pub mod atomic;
pub mod config;
pub mod files;
pub mod model_file;
pub mod naming;
pub mod output;
pub mod table;

pub use atomic::{write_all_atomic, write_atomic, Overwrite};
pub use output::WritePlan;
pub use config::AxisConfig;
pub use files::{Feedforward, Reference, Trial};
