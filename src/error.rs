//! The library's error type. Every variant knows whether it is the user's
//! input (exit status 2) or a failure at run time (exit status 1), and the
//! input variants carry the file, line and column they point at, so that the
//! CLI can print them in the compiler's style:
//! `trials/trial_03.csv:17:5 (y_t): expected a number, found "abc"`.

use std::fmt;
use std::path::{Path, PathBuf};

/// A place in an input file: 1-based line and column (column 0: whole line).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Location {
    pub path: PathBuf,
    pub line: usize,
    pub column: usize,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.line, self.column) {
            (0, _) => write!(f, "{}", self.path.display()),
            (l, 0) => write!(f, "{}:{}", self.path.display(), l),
            (l, c) => write!(f, "{}:{}:{}", self.path.display(), l, c),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Bad content in an input file (CSV, TOML or JSON), at a known place.
    #[error("{loc}: {msg}")]
    Input { loc: Location, msg: String },
    /// A configuration that parses but makes no sense (non-positive weight,
    /// unstable loop, wrong method for the model...). `key` is the TOML key.
    #[error("{path}: [{key}]: {msg}", path = path.display())]
    Config {
        path: PathBuf,
        key: String,
        msg: String,
    },
    /// Bad usage: arguments that contradict each other or files that do not
    /// belong together (lengths, sample periods, reference mismatch).
    #[error("{0}")]
    Usage(String),
    /// The model cannot be formed (algebraic loop, ill-posed feedback...).
    #[error("model: {0}")]
    Model(String),
    /// A numerical failure at run time (factorisation failed, non-finite result).
    #[error("numerical failure: {0}")]
    Numeric(String),
    /// The file system failed us (cannot read, cannot write, rename failed).
    /// (The OS error is part of the message, not a `source`: printed with
    /// its chain, it would otherwise appear twice.)
    #[error("{path}: {err}", path = path.display())]
    Io { path: PathBuf, err: std::io::Error },
    /// A refusal with what to try first: `context` is said before the cause,
    /// and the exit status is the cause's.
    #[error("{context}: {inner}")]
    Refused { context: String, inner: Box<Error> },
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Exit status for the CLI: 2 for bad usage or bad input, 1 for a runtime failure.
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::Input { .. } | Error::Config { .. } | Error::Usage(_) => 2,
            Error::Io { err, .. } if err.kind() == std::io::ErrorKind::NotFound => 2,
            Error::Io { .. } | Error::Model(_) | Error::Numeric(_) => 1,
            Error::Refused { inner, .. } => inner.exit_code(),
        }
    }

    /// An input error at `path:line:column`.
    pub fn input(path: &Path, line: usize, column: usize, msg: impl Into<String>) -> Self {
        Error::Input {
            loc: Location {
                path: path.to_path_buf(),
                line,
                column,
            },
            msg: msg.into(),
        }
    }

    /// A configuration error at a TOML key.
    pub fn config(path: &Path, key: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::Config {
            path: path.to_path_buf(),
            key: key.into(),
            msg: msg.into(),
        }
    }

    /// This error, with what to try first said before it.
    pub fn with_context(self, context: impl Into<String>) -> Self {
        Error::Refused {
            context: context.into(),
            inner: Box::new(self),
        }
    }

    pub fn io(path: &Path, err: std::io::Error) -> Self {
        Error::Io {
            path: path.to_path_buf(),
            err,
        }
    }
}

/// A number for a message: plain where that is short, else in e-notation.
pub fn num(v: f64) -> String {
    if v == 0.0 || !v.is_finite() || (1e-4..1e9).contains(&v.abs()) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}
