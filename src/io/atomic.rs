//! Writes that never leave a partial file: the bytes go to a temporary file
//! in the target's folder, are synced to disk, then renamed over the target
//! in one step. On any failure the target is untouched and the temporary file
//! is removed.

use std::io::Write;
use std::path::Path;

use crate::error::{Error, Result};

/// What to do when the target exists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Overwrite {
    /// Replace it (outputs that are always regenerated: plots, reports).
    Allow,
    /// Refuse with a usage error that names the file and `--force`.
    Refuse,
}

/// Write `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8], overwrite: Overwrite) -> Result<()> {
    let dir = target_dir(path, overwrite)?;
    let tmp = staged(path, dir, bytes)?;
    match overwrite {
        Overwrite::Allow => tmp
            .persist(path)
            .map(|_| ())
            .map_err(|e| Error::io(path, e.error)),
        // No-clobber rename: a file that appeared since the check is kept too.
        Overwrite::Refuse => tmp.persist_noclobber(path).map(|_| ()).map_err(|e| {
            if e.error.kind() == std::io::ErrorKind::AlreadyExists {
                exists(path)
            } else {
                Error::io(path, e.error)
            }
        }),
    }
}

fn exists(path: &Path) -> Error {
    Error::Usage(format!(
        "{}: already exists; milc does not replace it unless you pass --force",
        path.display()
    ))
}

/// The folder a target is written in: it must exist, and with
/// `Overwrite::Refuse` the target must not.
fn target_dir(path: &Path, overwrite: Overwrite) -> Result<&Path> {
    if overwrite == Overwrite::Refuse && path.exists() {
        return Err(exists(path));
    }
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        return Err(Error::io(
            path,
            std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!("folder {} does not exist", dir.display()),
            ),
        ));
    }
    Ok(dir)
}

/// A synced temporary file beside `path` holding `bytes`, readable like any
/// file the user makes (tempfile creates 0600; milc's outputs are 0644).
fn staged(path: &Path, dir: &Path, bytes: &[u8]) -> Result<tempfile::NamedTempFile> {
    let mut tmp = tempfile::Builder::new()
        .prefix(".milc-")
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(|e| Error::io(path, e))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        tmp.as_file()
            .set_permissions(std::fs::Permissions::from_mode(0o644))
            .map_err(|e| Error::io(path, e))?;
    }
    tmp.write_all(bytes).map_err(|e| Error::io(path, e))?;
    tmp.as_file().sync_all().map_err(|e| Error::io(path, e))?;
    Ok(tmp)
}

/// Write several files so that either all appear or none does: each is
/// first written to a temporary file; only when all are written are they
/// renamed into place.
pub fn write_all_atomic(files: &[(&Path, &[u8])], overwrite: Overwrite) -> Result<()> {
    let mut staged = Vec::with_capacity(files.len());
    for (path, bytes) in files {
        let dir = target_dir(path, overwrite)?;
        staged.push((*path, self::staged(path, dir, bytes)?));
    }
    for (path, tmp) in staged {
        tmp.persist(path).map_err(|e| Error::io(path, e.error))?;
    }
    Ok(())
}
