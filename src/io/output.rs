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

use std::collections::BTreeSet;
use std::fs::File;
use std::io::Write;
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

/// The test hook of the rollback: with `MILC_FAULT_AFTER_RENAMES=N` in
/// the environment, the commit's rename number `N + 1` (and every later
/// one) fails as a full disk or a vanished folder would make it fail, after
/// `N` renames succeeded. It is read only here, in the commit step, so that
/// the integration tests can prove through the real binary that a failed
/// rename restores every file already replaced (both or neither). Unset (or
/// not a number) it does nothing.
pub const FAULT_HOOK: &str = "MILC_FAULT_AFTER_RENAMES";

fn injected_fault_after() -> Option<usize> {
    std::env::var(FAULT_HOOK).ok()?.trim().parse().ok()
}

/// `.milc-<pid>-` : the prefix of this process's temporaries.
fn own_prefix() -> String {
    format!(".milc-{}-", std::process::id())
}

/// One output on its way: the synced temporary, and the backup of the file
/// it replaces.
struct Staged {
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
    fn new(target: &Path, bytes: &[u8]) -> Result<Self> {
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
        tmp.write_all(bytes).map_err(|e| Error::io(target, e))?;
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
    fn backup(&mut self) -> Result<()> {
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

    fn rename(&mut self, force: bool) -> Result<()> {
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
    fn injected_fault(&mut self, n: usize) -> Error {
        drop(self.tmp.take());
        Error::io(
            &self.target,
            std::io::Error::other(format!(
                "rename failed ({FAULT_HOOK}={n}: a failure injected after {n} rename(s), for testing)"
            )),
        )
    }

    /// Take a rename back: the backup returns, or the new file goes.
    fn undo(&mut self) {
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

    fn drop_backup(&self) {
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
fn sync_staged(staged: &[Staged], journal: &Journal) -> Result<()> {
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

fn sync_folders(staged: &[Staged]) {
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

struct Journal {
    path: Option<PathBuf>,
    /// Open until the commit has synced it.
    file: Option<File>,
}

impl Journal {
    fn write(staged: &[Staged]) -> Result<Journal> {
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

    fn remove(&self) {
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
fn dead_journals(dir: &Path) -> Vec<PathBuf> {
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
fn recover(dir: &Path) {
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

/// An advisory lock on `<dir>/.milc.lock`, held while the plan lives; the
/// file holds the holder's pid and is removed on release. The lock file is
/// never opened through a link (issue 23: `ln -s trial_00.csv .milc.lock`
/// once had the pid written into the trial): a symbolic link, a second name
/// of another file (a hard link) or anything but a regular file is refused.
#[derive(Debug)]
struct FolderLock {
    dir: PathBuf,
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
    fn acquire(dir: &Path) -> Result<FolderLock> {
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
