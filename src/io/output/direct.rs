//! A large output written around the page cache (`O_DIRECT`).
//!
//! Every output is fsynced before its rename (the power-loss promise in
//! docs/internals.md), so a buffered write of a large file pays twice: the
//! kernel first copies it into freshly allocated page-cache pages, then
//! writes them out. On the 2-core VMs milc is built and measured on, the
//! first copy into fresh pages was the largest single cost of `learn` at
//! N = 1e6 (24 % of its samples in `copy_folio_from_iter_atomic` for a
//! 67 MB `ff_NN.csv`; 64 MB written buffered took 0.4-1.7 s, through
//! `O_DIRECT` 0.05 s, fsync included). A direct write hands the device the
//! bytes from a small aligned buffer instead. The file's bytes, its size
//! and the fsync that follows are the same either way.
//!
//! `O_DIRECT` wants the memory, the file offset and the length aligned to
//! the device's logical block (512 B or 4 KiB): the bytes go through one
//! 4 KiB-aligned buffer of [`CHUNK`], and the last partial block is written
//! buffered. A file system that refuses `O_DIRECT` (tmpfs on older
//! kernels, some network file systems) gets the plain buffered write, from
//! where the direct one stopped.

use std::fs::File;
use std::io::Write;

/// Outputs this large or larger go around the page cache; smaller ones are
/// read back soon (`report`, the next `learn`) and cost little to cache.
const DIRECT_FROM: usize = 8 << 20;
/// The aligned buffer: large enough that the per-write cost is amortised,
/// small enough to stay in cache.
const CHUNK: usize = 4 << 20;
/// Alignment that satisfies every logical block size in use (512 B, 4 KiB).
const ALIGN: usize = 4096;

/// Write all of `bytes` to `file` (opened for writing, at offset 0).
pub(super) fn write_all(file: &mut File, bytes: &[u8]) -> std::io::Result<()> {
    let done = if bytes.len() >= DIRECT_FROM {
        imp::write_direct(file, bytes)
    } else {
        0
    };
    file.write_all(&bytes[done..])
}

#[cfg(target_os = "linux")]
mod imp {
    use super::{ALIGN, CHUNK};
    use std::alloc::{alloc, dealloc, Layout};
    use std::fs::File;
    use std::io::{Seek, SeekFrom, Write};
    use std::os::fd::AsRawFd;

    /// A `CHUNK`-byte buffer aligned to `ALIGN`, freed with its own layout.
    struct Aligned {
        ptr: *mut u8,
        layout: Layout,
    }

    impl Aligned {
        fn new() -> Option<Self> {
            let layout = Layout::from_size_align(CHUNK, ALIGN).ok()?;
            // SAFETY: the layout has a nonzero size.
            let ptr = unsafe { alloc(layout) };
            (!ptr.is_null()).then_some(Aligned { ptr, layout })
        }

        fn slice(&mut self) -> &mut [u8] {
            // SAFETY: `ptr` is valid for `layout.size()` bytes, owned here;
            // u8 has no invalid bit patterns and every byte is written by
            // `copy_from_slice` before it is read.
            unsafe { std::slice::from_raw_parts_mut(self.ptr, self.layout.size()) }
        }
    }

    impl Drop for Aligned {
        fn drop(&mut self) {
            // SAFETY: allocated by `alloc` with this very layout.
            unsafe { dealloc(self.ptr, self.layout) }
        }
    }

    fn set_direct(file: &File, on: bool) -> bool {
        let fd = file.as_raw_fd();
        // SAFETY: fcntl on an open descriptor we own; F_GETFL / F_SETFL
        // only read and set its status flags.
        unsafe {
            let flags = libc::fcntl(fd, libc::F_GETFL);
            if flags < 0 {
                return false;
            }
            let want = if on {
                flags | libc::O_DIRECT
            } else {
                flags & !libc::O_DIRECT
            };
            libc::fcntl(fd, libc::F_SETFL, want) == 0
        }
    }

    /// Writes whole aligned blocks of `bytes` directly and returns how many
    /// bytes it wrote (0 when the file system refuses `O_DIRECT`). The
    /// file is left in buffered mode.
    pub(super) fn write_direct(file: &mut File, bytes: &[u8]) -> usize {
        let whole = bytes.len() / ALIGN * ALIGN;
        let Some(mut buf) = Aligned::new() else {
            return 0;
        };
        if !set_direct(file, true) {
            return 0;
        }
        let mut done = 0;
        while done < whole {
            let n = CHUNK.min(whole - done);
            let b = &mut buf.slice()[..n];
            b.copy_from_slice(&bytes[done..done + n]);
            // A refusal here (EINVAL) writes nothing; an error of the disk
            // would come again from the buffered write, which reports it.
            if file.write_all(b).is_err() {
                break;
            }
            done += n;
        }
        // A failed write may have moved the offset part of a chunk: the
        // buffered write goes on from exactly `done`. Should O_DIRECT not
        // come off, that write fails at its unaligned offset and reports it.
        set_direct(file, false);
        match file.seek(SeekFrom::Start(done as u64)) {
            Ok(_) => done,
            Err(_) => 0,
        }
    }
}

#[cfg(not(target_os = "linux"))]
mod imp {
    pub(super) fn write_direct(_: &mut std::fs::File, _: &[u8]) -> usize {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The file holds exactly the bytes given, for lengths around the
    /// threshold, the chunk and the block (whole blocks, a partial last
    /// block, one byte over a chunk), whichever path the file system took.
    #[test]
    fn writes_exactly_the_bytes() {
        // Under target/, a disk file system (a tmpfs /tmp may refuse O_DIRECT).
        let dir = tempfile::tempdir_in(concat!(env!("CARGO_MANIFEST_DIR"), "/target")).unwrap();
        for len in [
            DIRECT_FROM - 1,
            DIRECT_FROM,
            DIRECT_FROM + 1,
            DIRECT_FROM + CHUNK + ALIGN - 1,
            3 * CHUNK + 17,
        ] {
            let bytes: Vec<u8> = (0..len).map(|i| (i * 131 % 251) as u8).collect();
            let path = dir.path().join("out.csv");
            let mut f = File::create(&path).unwrap();
            write_all(&mut f, &bytes).unwrap();
            f.sync_all().unwrap();
            drop(f);
            assert!(std::fs::read(&path).unwrap() == bytes, "length {len}");
        }
    }
}
