//! The folder lock of a [`WritePlan`](super::WritePlan): `flock` on
//! `.milc.lock`, never through a link.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use super::{file_id, kind_of, LOCK_NAME};
use crate::error::{Error, Result};

/// An advisory lock on `<dir>/.milc.lock`, held while the plan lives; the
/// file holds the holder's pid and is removed on release. The lock file is
/// never opened through a link (issue 23: `ln -s trial_00.csv .milc.lock`
/// once had the pid written into the trial): a symbolic link, a second name
/// of another file (a hard link) or anything but a regular file is refused.
#[derive(Debug)]
pub(super) struct FolderLock {
    pub(super) dir: PathBuf,
    path: PathBuf,
    file: File,
}

/// `.milc.lock` opened without following a link: `None` when it vanished
/// or appeared meanwhile (try again).
fn open_lock(path: &Path) -> Result<Option<File>> {
    let mut o = std::fs::OpenOptions::new();
    o.read(true).write(true);
    let r = match std::fs::symlink_metadata(path) {
        Ok(m) => {
            check_lock_file(path, &m)?;
            o.open(path)
        }
        // O_CREAT | O_EXCL: fails on any existing name, a dangling link included.
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => o.create_new(true).open(path),
        Err(e) => return Err(Error::io(path, e)),
    };
    match r {
        Ok(f) => Ok(Some(f)),
        Err(e)
            if matches!(
                e.kind(),
                std::io::ErrorKind::NotFound | std::io::ErrorKind::AlreadyExists
            ) =>
        {
            Ok(None)
        }
        Err(e) => Err(Error::io(path, e)),
    }
}

/// The lock file is a regular file with one name.
fn check_lock_file(path: &Path, m: &std::fs::Metadata) -> Result<()> {
    #[cfg(unix)]
    let links = {
        use std::os::unix::fs::MetadataExt;
        m.nlink()
    };
    #[cfg(not(unix))]
    let links = 1;
    let what = if !m.file_type().is_file() {
        kind_of(m).to_string()
    } else if links > 1 {
        format!("a file with {links} names (a hard link)")
    } else {
        return Ok(());
    };
    Err(Error::Usage(format!(
        "{}: milc's folder lock is {what}; milc never writes through it (it could be another file): remove {} and run again",
        path.display(),
        path.display()
    )))
}

impl FolderLock {
    pub(super) fn acquire(dir: &Path) -> Result<FolderLock> {
        let path = dir.join(LOCK_NAME);
        // A holder removes the file while it still holds the lock; a file
        // we locked after its removal is not the one others see: retry.
        for _ in 0..100 {
            let Some(file) = open_lock(&path)? else {
                continue;
            };
            match file.try_lock() {
                Ok(()) => {}
                Err(std::fs::TryLockError::WouldBlock) => {
                    let holder = std::fs::read_to_string(&path).unwrap_or_default();
                    let holder = holder.trim();
                    return Err(Error::Usage(format!(
                        "{}: another milc run{} is writing in this folder; wait until it has finished (two runs writing the same files cannot both win)",
                        dir.display(),
                        if holder.is_empty() || holder.len() > 20 {
                            String::new()
                        } else {
                            format!(" (pid {holder})")
                        }
                    )));
                }
                Err(std::fs::TryLockError::Error(e)) => return Err(Error::io(&path, e)),
            }
            let now = match std::fs::symlink_metadata(&path) {
                Ok(m) => m,
                Err(_) => continue,
            };
            check_lock_file(&path, &now)?;
            let same = match file.metadata() {
                Ok(a) => file_id(&a) == file_id(&now),
                _ => false,
            };
            if !same {
                continue;
            }
            let mut f = &file;
            let _ = file.set_len(0);
            let _ = write!(f, "{}", std::process::id());
            let _ = f.flush();
            return Ok(FolderLock {
                dir: dir.to_path_buf(),
                path,
                file,
            });
        }
        Err(Error::io(
            &path,
            std::io::Error::other("cannot take the folder lock"),
        ))
    }
}

impl Drop for FolderLock {
    fn drop(&mut self) {
        // Removed while still locked, so no one else holds a lock on it.
        let _ = std::fs::remove_file(&self.path);
        let _ = self.file.unlock();
    }
}
