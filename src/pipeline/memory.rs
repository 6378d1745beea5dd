//! glibc malloc's mmap threshold (`M_MMAP_THRESHOLD`): blocks of at least
//! this size are mapped on their own and given back to the system when
//! freed; smaller ones come from the heap, whose freed space a process
//! keeps. The binary fixes it at [`RUN`] for the whole run; a stage whose
//! workers spend far longer on an episode than on its buffers lowers it for
//! as long as it runs ([`Threshold::lowered`]). A threshold the user's
//! environment sets (`MALLOC_MMAP_THRESHOLD_`, `GLIBC_TUNABLES`) is left
//! alone, and so is every other allocator.
//!
//! glibc starts at 128 KiB but raises the threshold to the size of every
//! mapped block freed, up to 32 MiB, after which the Parquet writers'
//! growing page buffers (up to 16 MiB each) come from the heap and stay
//! there, fragmented, for the rest of the run: the longer the run, the
//! higher its resident peak. Fixed at 2 MiB, measured on the whole release
//! (2 cores): `labels --panoramas` peaks at 84 MB over every episode and 72
//! MB over the valid splits (102-104 and 78 MB with glibc's rule),
//! `panoramas` over the valid splits at 33 MB (37 MB), at the same speed;
//! `labels` and the outputs do not change. A lower threshold for the whole
//! run (1 MiB, 128 KiB) maps blocks that come and go with every episode and
//! makes `labels` slower; `panoramas` spends tens of milliseconds on an
//! episode's views for each block of that size, and runs at [`RENDER`].

use std::sync::atomic::{AtomicUsize, Ordering};

/// The threshold for a whole run, in bytes.
pub const RUN: usize = 2 << 20;

/// The threshold while the proxy renders (`panoramas`), in bytes: a
/// Parquet leaf's page buffers and an episode's file, a few hundred
/// kilobytes to a few megabytes, are given back when freed rather than left
/// in the heap at the size of the largest episode's. Measured over the 300
/// train episodes with the most tokens, peaks of 22.6 to 23.7 MB against
/// 23.6 to 23.9 MB at 2 MiB, at the same speed.
pub const RENDER: usize = 256 << 10;

/// What this process set, 0 before the first [`set`] or when the
/// environment decides.
static CURRENT: AtomicUsize = AtomicUsize::new(0);

/// Whether the user's environment sets the threshold.
fn user_set() -> bool {
    std::env::var_os("MALLOC_MMAP_THRESHOLD_").is_some()
        || std::env::var("GLIBC_TUNABLES").is_ok_and(|t| t.contains("mmap_threshold"))
}

/// Sets the threshold to `bytes` unless the environment sets it; returns
/// what it was (0: never set here). Call it while no other thread
/// allocates: at the start of the process, or of a stage, before its
/// workers start.
pub fn set(bytes: usize) -> usize {
    if user_set() {
        return 0;
    }
    let before = CURRENT.swap(bytes, Ordering::SeqCst);
    apply(bytes);
    before
}

/// The threshold this process set (0: none, or the environment's).
pub fn current() -> usize {
    CURRENT.load(Ordering::SeqCst)
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn apply(bytes: usize) {
    const M_MMAP_THRESHOLD: i32 = -3;
    extern "C" {
        fn mallopt(param: i32, value: i32) -> i32;
    }
    let value = i32::try_from(bytes).unwrap_or(i32::MAX);
    // SAFETY: mallopt only sets a glibc malloc parameter; callers set it
    // while no other thread allocates (see `set`).
    unsafe {
        mallopt(M_MMAP_THRESHOLD, value);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn apply(_bytes: usize) {}

/// A threshold set for a scope: the one before comes back when it drops.
pub struct Threshold {
    before: usize,
}

impl Threshold {
    /// Lowers the threshold to `bytes` (never raises it) until the guard
    /// drops.
    pub fn lowered(bytes: usize) -> Threshold {
        let now = current();
        if now == 0 || now <= bytes {
            return Threshold { before: 0 };
        }
        Threshold { before: set(bytes) }
    }
}

impl Drop for Threshold {
    fn drop(&mut self) {
        if self.before != 0 {
            set(self.before);
        }
    }
}
