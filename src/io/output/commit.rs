//! The steps of a [`WritePlan`](super::WritePlan)'s commit: each output
//! staged as a synced temporary beside its target, the files it replaces
//! kept as hard-linked backups, a journal naming them all, the renames; and
//! the recovery that finishes or undoes a dead run's commit from its
//! journal.

use std::collections::BTreeSet;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use super::{exists, file_id, FileId};
use crate::error::{Error, Result};
use crate::io::naming::folder_of;

/// The test hook of the rollback: with `MILC_FAULT_AFTER_RENAMES=N` in
/// the environment, the commit's rename number `N + 1` (and every later
/// one) fails as a full disk or a vanished folder would make it fail, after
/// `N` renames succeeded. It is read only here, in the commit step, so that
/// the integration tests can prove through the real binary that a failed
/// rename restores every file already replaced (both or neither). Unset (or
/// not a number) it does nothing.
pub const FAULT_HOOK: &str = "MILC_FAULT_AFTER_RENAMES";

pub(super) fn injected_fault_after() -> Option<usize> {
    std::env::var(FAULT_HOOK).ok()?.trim().parse().ok()
}

/// `.milc-<pid>-` : the prefix of this process's temporaries.
fn own_prefix() -> String {
    format!(".milc-{}-", std::process::id())
}

/// One output on its way: the synced temporary, and the backup of the file
/// it replaces.
pub(super) struct Staged {
    target: PathBuf,
    tmp: Option<tempfile::NamedTempFile>,
    tmp_path: PathBuf,
    id: Option<FileId>,
    backup: Option<PathBuf>,
    renamed: bool,
}

impl Staged {
    /// A temporary beside `target` holding `bytes`, readable like any file
    /// the user makes (tempfile creates 0600; milc's outputs are 0644); the
    /// commit syncs it ([`sync_staged`]).
    pub(super) fn new(target: &Path, bytes: &[u8]) -> Result<Self> {
        let dir = folder_of(target);
        let mut tmp = tempfile::Builder::new()
            .prefix(&own_prefix())
            .suffix(".tmp")
            .tempfile_in(dir)
            .map_err(|e| Error::io(target, e))?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            tmp.as_file()
                .set_permissions(std::fs::Permissions::from_mode(0o644))
                .map_err(|e| Error::io(target, e))?;
        }
        super::direct::write_all(tmp.as_file_mut(), bytes).map_err(|e| Error::io(target, e))?;
        let id = tmp.as_file().metadata().ok().and_then(|m| file_id(&m));
        Ok(Staged {
            target: target.to_path_buf(),
            tmp_path: tmp.path().to_path_buf(),
            tmp: Some(tmp),
            id,
            backup: None,
            renamed: false,
        })
    }

    /// Keep the file this output replaces under a temporary name (a hard
    /// link: no copy, and the target stays in place until the rename).
    pub(super) fn backup(&mut self) -> Result<()> {
        if std::fs::symlink_metadata(&self.target).is_err() {
            return Ok(());
        }
        let dir = folder_of(&self.target);
        for k in 0..100u32 {
            let name = dir.join(format!("{}b{k}-{}.tmp", own_prefix(), rand_suffix()));
            match std::fs::hard_link(&self.target, &name) {
                Ok(()) => {
                    self.backup = Some(name);
                    return Ok(());
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(_) => {
                    // A file system without hard links: a copy serves.
                    std::fs::copy(&self.target, &name).map_err(|e| Error::io(&self.target, e))?;
                    self.backup = Some(name);
                    return Ok(());
                }
            }
        }
        Err(Error::io(
            &self.target,
            std::io::Error::other("cannot name a backup file"),
        ))
    }

    pub(super) fn rename(&mut self, force: bool) -> Result<()> {
        let tmp = self.tmp.take().expect("renamed once");
        let r = if force {
            tmp.persist(&self.target)
        } else {
            tmp.persist_noclobber(&self.target)
        };
        match r {
            Ok(_) => {
                self.renamed = true;
                Ok(())
            }
            Err(e) => {
                let err = if e.error.kind() == std::io::ErrorKind::AlreadyExists {
                    exists(&self.target)
                } else {
                    Error::io(&self.target, e.error)
                };
                // Dropping the temporary removes it.
                drop(e.file);
                Err(err)
            }
        }
    }

    /// The failure [`FAULT_HOOK`] injects in place of this rename (the
    /// temporary is removed, as after a real failure).
    pub(super) fn injected_fault(&mut self, n: usize) -> Error {
        drop(self.tmp.take());
        Error::io(
            &self.target,
            std::io::Error::other(format!(
                "rename failed ({FAULT_HOOK}={n}: a failure injected after {n} rename(s), for testing)"
            )),
        )
    }

    /// Take a rename back: the backup returns, or the new file goes.
    pub(super) fn undo(&mut self) {
        if !self.renamed {
            return;
        }
        match &self.backup {
            Some(b) => {
                let _ = std::fs::rename(b, &self.target);
                self.backup = None;
            }
            None => {
                let _ = std::fs::remove_file(&self.target);
            }
        }
        self.renamed = false;
    }

    pub(super) fn drop_backup(&self) {
        if let Some(b) = &self.backup {
            let _ = std::fs::remove_file(b);
        }
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        // An un-renamed temporary is removed by NamedTempFile's own drop;
        // a backup kept after a failed undo is left for `recover`.
        if !self.renamed {
            if let Some(b) = self.backup.take() {
                let _ = std::fs::remove_file(b);
            }
        }
    }
}

fn rand_suffix() -> String {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0),
    );
    format!("{:08x}", h.finish() as u32)
}

/// fsync every temporary and the journal, each once, on threads of their
/// own: the syncs wait together (a journaling file system commits them in
/// one transaction) instead of one after another. With the one folder sync
/// after the renames that is two waits per commit; before issue 21 each
/// file was synced in turn and the folder three times, six waits for a
/// pair, a third of a short `learn`'s wall time on a busy disk.
///
/// No folder sync before the renames: the file syncs commit the file
/// system's journal transaction that holds the creation of the
/// temporaries and of our journal (made before them), and a journaling
/// file system (ext4, XFS, btrfs) commits metadata in order, so no rename
/// can be durable without those names. On a file system that reorders
/// metadata a power loss between the renames could lose our journal; a
/// killed process cannot (its writes are in the page cache), which is
/// what `recover` and the rollback tests are about.
pub(super) fn sync_staged(staged: &[Staged], journal: &Journal) -> Result<()> {
    let mut files: Vec<(&File, &Path)> = staged
        .iter()
        .filter_map(|s| s.tmp.as_ref().map(|t| (t.as_file(), s.target.as_path())))
        .collect();
    if let (Some(f), Some(first)) = (&journal.file, staged.first()) {
        files.push((f, first.target.as_path()));
    }
    let sync = |(f, p): (&File, &Path)| f.sync_all().map_err(|e| Error::io(p, e));
    let Some((last, rest)) = files.split_last() else {
        return Ok(());
    };
    std::thread::scope(|sc| {
        let others: Vec<_> = rest.iter().map(|&fp| sc.spawn(move || sync(fp))).collect();
        let mine = sync(*last);
        others
            .into_iter()
            .map(|h| h.join().expect("fsync thread panicked"))
            .chain(std::iter::once(mine))
            .collect::<Result<Vec<()>>>()
            .map(|_| ())
    })
}

pub(super) fn sync_folders(staged: &[Staged]) {
    let dirs: BTreeSet<&Path> = staged.iter().map(|s| folder_of(&s.target)).collect();
    for d in dirs {
        if let Ok(f) = File::open(d) {
            let _ = f.sync_all();
        }
    }
}

/// What a commit is about to do, on disk: the next run finishes or undoes
/// it should this process die between the renames.
#[derive(serde::Serialize, serde::Deserialize)]
struct JournalEntry {
    target: PathBuf,
    temp: PathBuf,
    backup: Option<PathBuf>,
    dev: u64,
    ino: u64,
}

pub(super) struct Journal {
    path: Option<PathBuf>,
    /// Open until the commit has synced it.
    file: Option<File>,
}

impl Journal {
    pub(super) fn write(staged: &[Staged]) -> Result<Journal> {
        let Some(first) = staged.first() else {
            return Ok(Journal {
                path: None,
                file: None,
            });
        };
        let abs =
            |p: &Path| -> PathBuf { std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf()) };
        let entries: Vec<JournalEntry> = staged
            .iter()
            .map(|s| {
                let (dev, ino) = s.id.unwrap_or((0, 0));
                JournalEntry {
                    target: abs(&s.target),
                    temp: abs(&s.tmp_path),
                    backup: s.backup.as_deref().map(abs),
                    dev,
                    ino,
                }
            })
            .collect();
        let dir = folder_of(&first.target);
        let path = dir.join(format!("{}{}.journal", own_prefix(), rand_suffix()));
        let bytes = serde_json::to_vec(&entries).map_err(|e| Error::io(&path, e.into()))?;
        let mut f = File::create(&path).map_err(|e| Error::io(&first.target, e))?;
        f.write_all(&bytes)
            .map_err(|e| Error::io(&first.target, e))?;
        Ok(Journal {
            path: Some(path),
            file: Some(f),
        })
    }

    pub(super) fn remove(&self) {
        if let Some(p) = &self.path {
            let _ = std::fs::remove_file(p);
        }
    }
}

/// The pid in a name `.milc-<pid>-...`.
fn pid_of(name: &str) -> Option<u32> {
    name.strip_prefix(".milc-")?.split('-').next()?.parse().ok()
}

/// Whether process `pid` is alive. Linux: `/proc/<pid>`; elsewhere we
/// cannot tell without libc and assume it is (nothing is removed).
fn alive(pid: u32) -> bool {
    if pid == std::process::id() {
        return true;
    }
    let proc = Path::new("/proc");
    if proc.join("self").exists() {
        proc.join(pid.to_string()).exists()
    } else {
        true
    }
}

/// The journals in `dir` of runs that are gone.
pub(super) fn dead_journals(dir: &Path) -> Vec<PathBuf> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return vec![];
    };
    rd.flatten()
        .filter(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            name.ends_with(".journal") && pid_of(&name).is_some_and(|p| !alive(p))
        })
        .map(|e| e.path())
        .collect()
}

/// Finish or undo the commits of dead runs in `dir` (from their journals),
/// remove their temporaries, and say so on stderr. Runs under the folder
/// lock, so no live milc is writing there.
pub(super) fn recover(dir: &Path) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    let mut journals = vec![];
    let mut temps = vec![];
    for e in rd.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let Some(pid) = pid_of(&name) else { continue };
        if alive(pid) {
            continue;
        }
        if name.ends_with(".journal") {
            journals.push((pid, e.path()));
        } else if name.ends_with(".tmp") {
            temps.push((pid, e.path()));
        }
    }
    let mut said = vec![];
    for (pid, j) in &journals {
        let entries: Vec<JournalEntry> = std::fs::read(j)
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok())
            .unwrap_or_default();
        let is_new = |e: &JournalEntry| {
            std::fs::metadata(&e.target)
                .ok()
                .and_then(|m| file_id(&m))
                .is_some_and(|id| id == (e.dev, e.ino))
        };
        let complete = !entries.is_empty() && entries.iter().all(is_new);
        if complete {
            for e in &entries {
                if let Some(b) = &e.backup {
                    let _ = std::fs::remove_file(b);
                }
            }
            said.push(format!(
                "a write of {} by run {pid} that ended between its last rename and its cleanup was complete",
                list(&entries)
            ));
        } else {
            let mut undone = false;
            for e in &entries {
                if is_new(e) {
                    undone = true;
                    match &e.backup {
                        Some(b) if b.exists() => {
                            let _ = std::fs::rename(b, &e.target);
                        }
                        _ => {
                            let _ = std::fs::remove_file(&e.target);
                        }
                    }
                } else if let Some(b) = &e.backup {
                    let _ = std::fs::remove_file(b);
                }
                let _ = std::fs::remove_file(&e.temp);
            }
            if undone {
                said.push(format!(
                    "run {pid} ended in the middle of writing {}: its partial write was undone (the files are as before it)",
                    list(&entries)
                ));
            }
        }
        let _ = std::fs::remove_file(j);
    }
    let mut removed = vec![];
    for (pid, t) in temps {
        if t.exists() && std::fs::remove_file(&t).is_ok() {
            removed.push(format!("{} (run {pid})", t.display()));
        }
    }
    if !removed.is_empty() {
        said.push(format!(
            "removed {} temporary file(s) left by runs that ended: {}",
            removed.len(),
            removed.join(", ")
        ));
    }
    if !said.is_empty() {
        if let Ok(d) = File::open(dir) {
            let _ = d.sync_all();
        }
        let mut err = std::io::stderr().lock();
        for s in said {
            let _ = writeln!(err, "milc: note: {}: {s}", dir.display());
        }
    }
}

fn list(entries: &[JournalEntry]) -> String {
    entries
        .iter()
        .map(|e| e.target.display().to_string())
        .collect::<Vec<_>>()
        .join(" and ")
}
