//! One output path for every command: a [`WritePlan`] names every file a
//! command will write before anything is written, is checked as a whole,
//! and is committed both-or-neither.
//!
//! The promises (issue 15), and how each is kept:
//!
//! * **Nothing is clobbered.** An output that exists is refused unless the
//!   command was given `--overwrite`; an output that *is an input* of the same
//!   command (same canonical path, or same file identity `(dev, inode)`:
//!   a hard link, a symlink, `./x` vs `x`) is refused even with `--overwrite`;
//!   a recorded trial `trial_*.csv` is never written except by the
//!   recorder itself ([`WritePlan::recording`]); only regular files are
//!   ever replaced (a folder, FIFO, device or symlink is refused).
//! * **Both or neither.** Every file is first written to a temporary in its
//!   target's folder and synced; replaced files are kept as hard-linked
//!   backups; a journal names them all; then the temporaries are renamed
//!   into place, without `--overwrite` by a no-clobber rename (`renameat2
//!   (RENAME_NOREPLACE)` or `link` + `unlink`, through
//!   `tempfile::NamedTempFile::persist_noclobber`), so a file that appeared
//!   meanwhile is never replaced. Should a rename fail, the files already
//!   renamed are taken back and the backups restored. The folders are
//!   fsynced after the renames (POSIX: a rename is durable only once its
//!   directory is synced).
//! * **Two runs cannot both win.** [`WritePlan::check`] takes an advisory
//!   lock (`flock`, `File::try_lock`) on `.milc.lock` in every output
//!   folder and holds it until the plan is dropped; a second run refuses
//!   with exit status 2 and the pid of the holder.
//! * **Crashes leave nothing behind for long.** Temporaries, backups and
//!   journals are named `.milc-<pid>-<random>.tmp` / `.journal`; the next
//!   run in that folder finds those whose process is gone, finishes or
//!   undoes the interrupted commit from its journal (so a kill between two
//!   renames does not leave a mixed pair), removes them, and says so.
//!
//! The module knows no domain: it moves bytes to names.
//!
//! The plan itself is here; the commit's steps (temporaries, backups, the
//! journal and the recovery after a dead run) are in `commit`, the folder
//! lock in `lock`.

mod commit;
mod direct;
mod lock;

pub use commit::FAULT_HOOK;
use commit::{
    dead_journals, injected_fault_after, recover, sync_folders, sync_staged, Journal, Staged,
};
use lock::FolderLock;

use std::collections::BTreeSet;
use std::path::{Component, Path, PathBuf};

use super::naming::folder_of;
use crate::error::{Error, Result};

/// The name of the lock file in an output folder.
pub const LOCK_NAME: &str = ".milc.lock";

/// A file the plan will write.
#[derive(Debug, Clone)]
struct Output {
    path: PathBuf,
    /// A recorded trial (`milc simulate`): may carry a `trial_*` name.
    recording: bool,
}

/// An input, as found when it was registered.
#[derive(Debug, Clone)]
struct Input {
    path: PathBuf,
    canonical: Option<PathBuf>,
    id: Option<FileId>,
}

/// `(device, inode)`: two names of one file have the same.
type FileId = (u64, u64);

#[cfg(unix)]
fn file_id(m: &std::fs::Metadata) -> Option<FileId> {
    use std::os::unix::fs::MetadataExt;
    Some((m.dev(), m.ino()))
}

#[cfg(not(unix))]
fn file_id(_: &std::fs::Metadata) -> Option<FileId> {
    None
}

/// Every file a command writes, checked as a whole and written
/// both-or-neither. Register the inputs and outputs, [`check`](Self::check)
/// before the work (it takes the folder locks), [`commit`](Self::commit)
/// the bytes after it.
#[derive(Debug)]
pub struct WritePlan {
    force: bool,
    inputs: Vec<Input>,
    outputs: Vec<Output>,
    folders: Vec<PathBuf>,
    created: Vec<PathBuf>,
    locks: Vec<FolderLock>,
    committed: bool,
}

impl WritePlan {
    /// A plan; `force`: the command's `--overwrite` (existing outputs may be
    /// replaced; inputs and recorded trials still may not).
    pub fn new(force: bool) -> Self {
        WritePlan {
            force,
            inputs: vec![],
            outputs: vec![],
            folders: vec![],
            created: vec![],
            locks: vec![],
            committed: false,
        }
    }

    /// A file the command reads: it is never written by this plan.
    pub fn input(&mut self, path: impl AsRef<Path>) -> &mut Self {
        let path = path.as_ref().to_path_buf();
        let canonical = path.canonicalize().ok();
        let id = std::fs::metadata(&path).ok().and_then(|m| file_id(&m));
        self.inputs.push(Input {
            path,
            canonical,
            id,
        });
        self
    }

    /// A file the command writes.
    pub fn output(&mut self, path: impl Into<PathBuf>) -> &mut Self {
        self.outputs.push(Output {
            path: path.into(),
            recording: false,
        });
        self
    }

    /// A recorded trial the command writes (the recorder, `milc simulate`):
    /// the one kind of output that may be named `trial_*`.
    pub fn recording(&mut self, path: impl Into<PathBuf>) -> &mut Self {
        self.outputs.push(Output {
            path: path.into(),
            recording: true,
        });
        self
    }

    /// A folder the outputs go into that may be created (`init --out DIR`,
    /// `report --plot DIR`); created by [`check`](Self::check), removed
    /// again if it is still empty when the plan is dropped uncommitted.
    pub fn folder(&mut self, dir: impl Into<PathBuf>) -> &mut Self {
        self.folders.push(dir.into());
        self
    }

    /// The outputs, in the order they were registered.
    pub fn outputs(&self) -> Vec<&Path> {
        self.outputs.iter().map(|o| o.path.as_path()).collect()
    }

    /// Check the plan as a whole and lock its folders: call it before the
    /// work, so that a refusal costs nothing and a second run refuses at
    /// once. Also cleans up after dead runs in those folders.
    pub fn check(&mut self) -> Result<()> {
        for dir in self.folders.clone() {
            self.create_folder(&dir)?;
        }
        let mut names = BTreeSet::new();
        for o in &self.outputs {
            let dir = check_name(&o.path)?;
            let key = dir
                .canonicalize()
                .map(|d| d.join(o.path.file_name().unwrap_or_default()))
                .unwrap_or_else(|_| o.path.clone());
            if !names.insert(key) {
                return Err(Error::Usage(format!(
                    "{}: named twice among the outputs of this command",
                    o.path.display()
                )));
            }
        }
        self.lock()?;
        for o in &self.outputs {
            self.check_output(o)?;
        }
        Ok(())
    }

    /// Lock the output folders (and finish or undo a dead run's commit
    /// there), and repair a torn commit in the folder of any input
    /// registered so far: call it before the first input is read (issue 23:
    /// a concurrent `init --overwrite` cannot change the inputs under a
    /// learn, and a torn pair is never read). Idempotent; [`check`](Self::check)
    /// calls it.
    pub fn lock(&mut self) -> Result<()> {
        if self.locks.is_empty() {
            let dirs: BTreeSet<PathBuf> = self
                .outputs
                .iter()
                .filter_map(|o| folder_of(&o.path).canonicalize().ok())
                .collect();
            for d in dirs {
                let lock = FolderLock::acquire(&d)?;
                self.locks.push(lock);
                recover(&d);
            }
        }
        self.repair_inputs()
    }

    /// A folder an input lies in that holds a dead run's journal (a
    /// commit a kill interrupted) is repaired under its lock, taken
    /// briefly; if another run holds that lock the input may be torn and is
    /// refused. Folders the plan already locked were repaired by
    /// [`lock`](Self::lock).
    fn repair_inputs(&mut self) -> Result<()> {
        let locked: BTreeSet<PathBuf> = self.locks.iter().map(|l| l.dir.clone()).collect();
        let dirs: BTreeSet<PathBuf> = self
            .inputs
            .iter()
            .filter_map(|i| folder_of(&i.path).canonicalize().ok())
            .filter(|d| !locked.contains(d))
            .collect();
        for d in dirs {
            if dead_journals(&d).is_empty() {
                continue;
            }
            let _lock = FolderLock::acquire(&d)?;
            recover(&d);
        }
        // Identities as they are now (a repair may have changed a file).
        for i in &mut self.inputs {
            i.canonical = i.path.canonicalize().ok();
            i.id = std::fs::metadata(&i.path).ok().and_then(|m| file_id(&m));
        }
        Ok(())
    }

    fn create_folder(&mut self, dir: &Path) -> Result<()> {
        match std::fs::symlink_metadata(dir) {
            Ok(m) if m.is_dir() => Ok(()),
            Ok(_) => Err(Error::Usage(format!(
                "{}: is not a folder (the outputs go into it)",
                dir.display()
            ))),
            Err(_) => {
                // Create the missing ones, outermost first, and remember them.
                let mut missing = vec![];
                let mut d = dir.to_path_buf();
                while !d.as_os_str().is_empty() && !d.exists() {
                    missing.push(d.clone());
                    if !d.pop() {
                        break;
                    }
                }
                for m in missing.into_iter().rev() {
                    std::fs::create_dir(&m).map_err(|e| Error::io(&m, e))?;
                    self.created.push(m);
                }
                Ok(())
            }
        }
    }

    fn check_output(&self, o: &Output) -> Result<()> {
        let p = &o.path;
        if !o.recording && super::naming::is_trial_name(p) {
            return Err(Error::Usage(format!(
                "{}: a trial_* name is a recorded trial, and milc writes recorded trials only by `milc simulate`; choose another name",
                p.display()
            )));
        }
        let meta = std::fs::symlink_metadata(p).ok();
        let canonical = folder_of(p)
            .canonicalize()
            .ok()
            .and_then(|d| p.file_name().map(|n| d.join(n)));
        // The file behind the name (a symlink followed), for the identity test.
        let target_id = std::fs::metadata(p).ok().and_then(|m| file_id(&m));
        let target_canonical = p.canonicalize().ok();
        for i in &self.inputs {
            let same_path = i.canonical.is_some()
                && (i.canonical == canonical || i.canonical == target_canonical);
            let same_file = i.id.is_some() && i.id == target_id;
            if same_path || same_file || (i.canonical.is_none() && i.path == *p) {
                return Err(Error::Usage(format!(
                    "{}: is an input of this command ({}); refusing to write over it (milc never writes over its inputs, even with --overwrite): choose another output",
                    p.display(),
                    i.path.display()
                )));
            }
        }
        if let Some(m) = meta {
            if !m.file_type().is_file() {
                return Err(Error::Usage(format!(
                    "{}: exists and is {}; milc replaces only regular files, even with --overwrite",
                    p.display(),
                    kind_of(&m)
                )));
            }
            if !self.force {
                return Err(exists(p));
            }
        }
        Ok(())
    }

    /// Write the outputs: `contents[i]` is the bytes of the i-th registered
    /// output. Both or neither: on any failure every output is as it was.
    pub fn commit(mut self, contents: &[&[u8]]) -> Result<()> {
        assert_eq!(
            contents.len(),
            self.outputs.len(),
            "one content per registered output"
        );
        self.check()?;
        let outputs = self.outputs.clone();
        let mut staged = Vec::with_capacity(outputs.len());
        for (o, bytes) in outputs.iter().zip(contents) {
            staged.push(Staged::new(&o.path, bytes)?);
        }
        // Backups of the files --overwrite replaces, then the journal that
        // lets the next run finish or undo a commit a crash interrupted.
        for s in &mut staged {
            s.backup()?;
        }
        let journal = Journal::write(&staged)?;
        // Every temporary and the journal durable before the first rename
        // (see [`sync_staged`]).
        if let Err(e) = sync_staged(&staged, &journal) {
            journal.remove();
            return Err(e);
        }
        let fault_after = injected_fault_after();
        let mut done: Vec<usize> = vec![];
        let mut failure = None;
        for (i, s) in staged.iter_mut().enumerate() {
            let renamed = match fault_after {
                Some(n) if i >= n => Err(s.injected_fault(n)),
                _ => s.rename(self.force),
            };
            match renamed {
                Ok(()) => done.push(i),
                Err(e) => {
                    failure = Some(e);
                    break;
                }
            }
        }
        if let Some(e) = failure {
            for &i in done.iter().rev() {
                staged[i].undo();
            }
            sync_folders(&staged);
            journal.remove();
            return Err(e);
        }
        // The renames durable before the command says it wrote the files.
        sync_folders(&staged);
        // The cleanup needs no sync of its own: should a crash lose it, the
        // next run finds this journal with every target in place, and
        // `recover` removes the backups and the journal.
        for s in &staged {
            s.drop_backup();
        }
        journal.remove();
        self.committed = true;
        Ok(())
    }
}

impl Drop for WritePlan {
    fn drop(&mut self) {
        // Locks first (their files live in the folders), then the folders
        // this plan created and left empty.
        self.locks.clear();
        if !self.committed {
            for d in self.created.iter().rev() {
                let _ = std::fs::remove_dir(d);
            }
        }
    }
}

fn exists(p: &Path) -> Error {
    Error::Usage(format!(
        "{}: already exists; milc does not replace it unless you pass --overwrite",
        p.display()
    ))
}

fn kind_of(m: &std::fs::Metadata) -> &'static str {
    let t = m.file_type();
    if t.is_dir() {
        return "a folder";
    }
    if t.is_symlink() {
        return "a symbolic link";
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_char_device() || t.is_block_device() {
            return "a device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    "not a regular file"
}

/// The output names a file in an existing folder: not a folder name
/// (`out/`, `..`), the folder exists.
fn check_name(p: &Path) -> Result<&Path> {
    let s = p.as_os_str().to_string_lossy();
    let names_folder = s.is_empty()
        || s.ends_with(std::path::MAIN_SEPARATOR)
        || s.ends_with('/')
        || matches!(
            p.components().next_back(),
            Some(Component::ParentDir | Component::CurDir | Component::RootDir)
        )
        || p.file_name().is_none();
    if names_folder {
        return Err(Error::Usage(format!(
            "{}: names a folder; the output must be a file name (e.g. {}out.csv)",
            p.display(),
            if s.ends_with('/') {
                s.to_string()
            } else {
                String::new()
            }
        )));
    }
    let dir = folder_of(p);
    match std::fs::metadata(dir) {
        Ok(m) if m.is_dir() => Ok(dir),
        Ok(_) => Err(Error::Usage(format!(
            "{}: {} is not a folder",
            p.display(),
            dir.display()
        ))),
        Err(_) => Err(Error::Usage(format!(
            "{}: folder {} does not exist; create it first",
            p.display(),
            dir.display()
        ))),
    }
}
