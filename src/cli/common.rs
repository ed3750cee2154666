//! What several subcommands share: loading the config with overrides,
//! choosing the output path, printing figures.

use std::path::Path;

use clap::ValueEnum;
use milc::config::AxisConfig;
use milc::ilc::{Method, SolverKind as Solver};

/// `--method` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    /// Multivariable ILC: learns [u; r] from [e_c; e_z] (eq. 27).
    Milc,
    /// Direct ILC: learns u from e_z only (App. B).
    Dilc,
}

impl From<MethodArg> for Method {
    fn from(m: MethodArg) -> Self {
        match m {
            MethodArg::Milc => Method::Milc,
            MethodArg::Dilc => Method::Dilc,
        }
    }
}

/// `--solver` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SolverArg {
    /// O(N) finite-horizon LQ (the default).
    Riccati,
    /// Dense lifted matrices, O(N^3): small N and checking only.
    Lifted,
}

impl From<SolverArg> for Solver {
    fn from(s: SolverArg) -> Self {
        match s {
            SolverArg::Riccati => Solver::Riccati,
            SolverArg::Lifted => Solver::Lifted,
        }
    }
}

/// `--format` values for commands that print a result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Default)]
pub enum FormatArg {
    #[default]
    Text,
    Json,
}

/// The config with the command line's overrides applied.
pub fn load_config(
    path: &Path,
    method: Option<MethodArg>,
    solver: Option<SolverArg>,
) -> milc::Result<AxisConfig> {
    let mut cfg = AxisConfig::load(path)?;
    if let Some(m) = method {
        cfg.learning.method = m.into();
    }
    if let Some(s) = solver {
        cfg.learning.solver = s.into();
    }
    Ok(cfg)
}
