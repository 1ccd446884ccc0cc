//! Per host, how many of its episodes the learner host's bridge handed to the learner and
//! how many it refused, in a file mapped into its memory: each count is stored as it
//! changes, so a replacement of a bridge that was killed reads it current to the episode
//! (the kernel keeps a shared mapping's pages when the process dies). A file written now
//! and then would lose what was handed over since its last write, and those episodes,
//! which the learner has, would then be counted as lost.
//!
//! One bridge writes the file; nobody else maps it while it runs.

use std::fs::{File, OpenOptions};
use std::os::fd::AsRawFd;
use std::path::Path;
use std::ptr::NonNull;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::BridgeError;

/// The file in the run's directory.
pub const FILE: &str = "bridge-receipts";
/// Host numbers the file has room for (the learner host numbers hosts from 1, one more
/// for every join): 1 MiB, most of it never written and so never on disk.
pub const MAX_HOSTS: u32 = 65_536;
/// Two counts of 8 bytes a host.
const BYTES: usize = MAX_HOSTS as usize * 2 * 8;

/// The mapped counts.
pub struct Receipts {
    counts: NonNull<AtomicU64>,
    _file: File,
}

impl Receipts {
    /// Map `dir/bridge-receipts`; `fresh` starts every count at 0, else the counts a
    /// dead bridge left are kept.
    pub fn open(dir: &Path, fresh: bool) -> Result<Self, BridgeError> {
        let path = dir.join(FILE);
        let io = |source| BridgeError::Io {
            action: format!("map {}", path.display()),
            source,
        };
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(fresh)
            .open(&path)
            .map_err(io)?;
        file.set_len(BYTES as u64).map_err(io)?;
        // SAFETY: a shared, read-write mapping of the whole file, which was just given its
        // length; the pointer is checked before use and unmapped only in `drop`.
        let mapped = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                BYTES,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                file.as_raw_fd(),
                0,
            )
        };
        if mapped == libc::MAP_FAILED {
            return Err(io(std::io::Error::last_os_error()));
        }
        let counts =
            NonNull::new(mapped.cast()).ok_or_else(|| io(std::io::ErrorKind::Other.into()))?;
        Ok(Self {
            counts,
            _file: file,
        })
    }

    /// Host `host`'s two counts; none for a number no host can have (a key on the
    /// network may name any number: the learner host admits none beyond `MAX_HOSTS`).
    fn cells(&self, host: u32) -> Option<[&AtomicU64; 2]> {
        if host >= MAX_HOSTS {
            return None;
        }
        // SAFETY: within the mapping (checked above), 8-byte aligned (a page-aligned
        // mapping of u64 pairs), and only ever accessed as atomics.
        let cell = |which: usize| unsafe { &*self.counts.as_ptr().add(host as usize * 2 + which) };
        Some([cell(0), cell(1)])
    }

    /// Store host `host`'s counts.
    pub fn record(&self, host: u32, received: u64, refused: u64) {
        if let Some([r, f]) = self.cells(host) {
            r.store(received, Ordering::Relaxed);
            f.store(refused, Ordering::Relaxed);
        }
    }

    /// Host `host`'s counts: (received, refused).
    pub fn of(&self, host: u32) -> (u64, u64) {
        self.cells(host).map_or((0, 0), |[r, f]| {
            (r.load(Ordering::Relaxed), f.load(Ordering::Relaxed))
        })
    }
}

impl Drop for Receipts {
    fn drop(&mut self) {
        // SAFETY: the mapping made in `open`, unmapped once; no reference outlives `self`.
        unsafe {
            libc::munmap(self.counts.as_ptr().cast(), BYTES);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_outlive_the_mapping_and_a_fresh_start_clears_them() {
        let dir = tempfile::tempdir().unwrap();
        let first = Receipts::open(dir.path(), true).unwrap();
        first.record(3, 17, 2);
        first.record(MAX_HOSTS - 1, 5, 0);
        drop(first);
        let again = Receipts::open(dir.path(), false).unwrap();
        assert_eq!(again.of(3), (17, 2));
        assert_eq!(again.of(MAX_HOSTS - 1), (5, 0));
        assert_eq!(again.of(1), (0, 0));
        // A number off the network beyond any host's is neither stored nor a fault.
        again.record(u32::MAX, 1, 1);
        assert_eq!(again.of(u32::MAX), (0, 0));
        drop(again);
        let fresh = Receipts::open(dir.path(), true).unwrap();
        assert_eq!(fresh.of(3), (0, 0));
    }
}
