//! Writes that never leave a partial file. The work is done by
//! [`super::output::WritePlan`] (checks, folder lock, temporaries, no-clobber
//! renames, backups, fsync); these two helpers are plans without inputs,
//! kept for callers that write one file or one pair.

use std::path::Path;

use super::output::WritePlan;
use crate::error::Result;

/// What to do when the target exists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Overwrite {
    /// Replace it (the command was given `--overwrite`).
    Allow,
    /// Refuse with a usage error that names the file and `--overwrite`.
    Refuse,
}

/// Write `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8], overwrite: Overwrite) -> Result<()> {
    write_all_atomic(&[(path, bytes)], overwrite)
}

/// Write several files so that either all appear or none does.
pub fn write_all_atomic(files: &[(&Path, &[u8])], overwrite: Overwrite) -> Result<()> {
    let mut plan = WritePlan::new(overwrite == Overwrite::Allow);
    for (p, _) in files {
        plan.output(*p);
    }
    let contents: Vec<&[u8]> = files.iter().map(|(_, b)| *b).collect();
    plan.commit(&contents)
}
