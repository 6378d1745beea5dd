//! The episode source: walks a json_2.1.0 tree in a deterministic order
//! (split, then path) and reads episodes in parallel, in order.

use std::path::{Path, PathBuf};

use super::traj::{self, Parsed, Reason, Rejection};

/// One `traj_data.json` found in the tree.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EpisodeRef {
    /// The split folder name, e.g. `valid_seen`.
    pub split: String,
    /// The trial folder name, e.g. `trial_T20190909_002950_338362`.
    pub trial: String,
    /// The path of the `traj_data.json` file.
    pub path: PathBuf,
}

/// Errors that stop a stage before it reads any episode.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The data root cannot be listed.
    #[error("cannot read data folder {path}")]
    Root {
        /// The folder.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// `--splits` was given but names no split (`--splits ""`): reading
    /// nothing would replace the tables with empty ones.
    #[error("--splits names no split: give one or more of {}, or leave --splits out for every split present", SPLITS.join(", "))]
    NoSplitGiven,
    /// A split asked for is not in the data root.
    #[error("split '{split}' not found under {root} (present: {present})")]
    MissingSplit {
        /// The split.
        split: String,
        /// The data root.
        root: PathBuf,
        /// The splits that are there.
        present: String,
    },
    /// The data root holds no ALFRED split folder.
    #[error(
        "{root} holds no ALFRED split folder ({}); found: {found}{hint}",
        SPLITS.join(", ")
    )]
    NoSplits {
        /// The data root.
        root: PathBuf,
        /// What is there instead.
        found: String,
        /// A guess at the mistake.
        hint: &'static str,
    },
}

/// ALFRED's split folder names (contract §1).
pub const SPLITS: [&str; 5] = [
    "train",
    "valid_seen",
    "valid_unseen",
    "tests_seen",
    "tests_unseen",
];

/// Whether a split is a test split (trials directly under it, no plans).
pub fn is_test_split(split: &str) -> bool {
    split.starts_with("tests_")
}

fn sorted_dirs(dir: &Path) -> std::io::Result<Vec<(String, PathBuf)>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') {
            continue;
        }
        // The entry's own type needs no stat; a symlink is followed.
        let is_dir = match entry.file_type() {
            Ok(t) if t.is_symlink() => entry.path().is_dir(),
            Ok(t) => t.is_dir(),
            Err(_) => false,
        };
        if is_dir {
            out.push((name, entry.path()));
        }
    }
    out.sort();
    Ok(out)
}

/// The ALFRED split folders present under a data root, sorted by name.
/// Other folders are not read; a root with none is an error that says
/// what it found (`--data` given one split's folder, for example).
pub fn present_splits(root: &Path) -> Result<Vec<String>, SourceError> {
    let dirs = sorted_dirs(root).map_err(|source| SourceError::Root {
        path: root.into(),
        source,
    })?;
    let names: Vec<String> = dirs.into_iter().map(|(n, _)| n).collect();
    let splits: Vec<String> = names
        .iter()
        .filter(|n| SPLITS.contains(&n.as_str()))
        .cloned()
        .collect();
    if splits.is_empty() {
        let looks_like_split = names
            .iter()
            .any(|n| n.contains('-') || n.starts_with("trial_"));
        let mut found: Vec<&str> = names.iter().map(String::as_str).take(5).collect();
        if names.len() > 5 {
            found.push("...");
        }
        return Err(SourceError::NoSplits {
            root: root.into(),
            found: if found.is_empty() {
                "no folders".into()
            } else {
                found.join(", ")
            },
            hint: if looks_like_split {
                " (these look like task or trial folders: pass the folder above the split)"
            } else {
                ""
            },
        });
    }
    Ok(splits)
}

/// `path` at its own length: a joined path's buffer doubles as it grows,
/// and the list holds one per episode.
fn exact(mut path: PathBuf) -> PathBuf {
    path.shrink_to_fit();
    path
}

/// Whether `path` names anything, a dangling symlink included.
fn exists_at_all(path: &Path) -> bool {
    std::fs::symlink_metadata(path).is_ok()
}

/// Lists every episode of the given splits (all present when `None`),
/// sorted by split then path: `<split>/<task>/<trial>/traj_data.json`, or
/// `<split>/<trial>/traj_data.json` in the test splits. Every trial folder
/// is listed, whatever its `traj_data.json` is (missing, a folder, a FIFO,
/// a dangling symlink): reading it then rejects it as `unreadable`.
pub fn list_episodes(
    root: &Path,
    splits: Option<&[String]>,
) -> Result<Vec<EpisodeRef>, SourceError> {
    if splits.is_some_and(<[String]>::is_empty) {
        return Err(SourceError::NoSplitGiven);
    }
    let present = present_splits(root)?;
    let others: Vec<String> = sorted_dirs(root)
        .map(|d| d.into_iter().map(|(n, _)| n).collect::<Vec<_>>())
        .unwrap_or_default()
        .into_iter()
        .filter(|n: &String| !SPLITS.contains(&n.as_str()))
        .collect();
    if !others.is_empty() {
        eprintln!(
            "alfred-prep: {}: not read (not ALFRED split folders: {}): {}",
            root.display(),
            SPLITS.join(", "),
            others.join(", ")
        );
    }
    let mut wanted: Vec<String> = match splits {
        Some(s) => {
            for split in s {
                if !present.contains(split) {
                    return Err(SourceError::MissingSplit {
                        split: split.clone(),
                        root: root.into(),
                        present: present.join(", "),
                    });
                }
            }
            s.to_vec()
        }
        None => present,
    };
    wanted.sort();
    wanted.dedup();
    let mut refs = Vec::new();
    for split in wanted {
        let split_dir = root.join(&split);
        let listing = |d: &Path| {
            sorted_dirs(d).map_err(|source| SourceError::Root {
                path: d.into(),
                source,
            })
        };
        for (name, dir) in listing(&split_dir)? {
            let direct = dir.join("traj_data.json");
            if is_test_split(&split) || exists_at_all(&direct) {
                refs.push(EpisodeRef {
                    split: split.clone(),
                    trial: name,
                    path: exact(direct),
                });
                continue;
            }
            for (trial, tdir) in listing(&dir)? {
                refs.push(EpisodeRef {
                    split: split.clone(),
                    trial,
                    path: exact(tdir.join("traj_data.json")),
                });
            }
        }
    }
    Ok(refs)
}

/// The default per-file cap in MB (the largest real episode is 0.86 MB).
pub const DEFAULT_MAX_FILE_MB: u64 = 64;

/// The cap in bytes of `--max-file-mb MB`.
pub fn cap_bytes(max_file_mb: u64) -> u64 {
    max_file_mb.saturating_mul(1 << 20)
}

/// Why an input file was not read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// It cannot be opened.
    #[error("cannot open: {0}")]
    Open(std::io::Error),
    /// Its metadata cannot be read.
    #[error("cannot stat: {0}")]
    Stat(std::io::Error),
    /// It is not a regular file (a folder, a FIFO, a socket, a device).
    #[error("not a regular file ({0})")]
    NotRegular(&'static str),
    /// Reading it failed.
    #[error("cannot read: {0}")]
    Read(std::io::Error),
    /// It is larger than the cap.
    #[error("{size} bytes, more than the {cap}-byte cap (--max-file-mb)")]
    TooLarge {
        /// Its size.
        size: u64,
        /// The cap.
        cap: u64,
    },
}

impl From<ReadError> for Rejection {
    fn from(e: ReadError) -> Rejection {
        let reason = match e {
            ReadError::Open(_)
            | ReadError::Stat(_)
            | ReadError::NotRegular(_)
            | ReadError::Read(_) => Reason::Unreadable,
            ReadError::TooLarge { .. } => Reason::TooLarge,
        };
        Rejection {
            reason,
            detail: e.to_string(),
        }
    }
}

/// Opens a regular file for reading without ever blocking (a FIFO is
/// refused, not waited on) and checks its size against `cap` bytes; returns
/// the file and its size at the check.
pub fn open_regular(path: &Path, cap: u64) -> Result<(std::fs::File, u64), ReadError> {
    use std::os::unix::fs::OpenOptionsExt;
    /// Linux's O_NONBLOCK: opening a FIFO returns at once.
    const O_NONBLOCK: i32 = 0o4000;
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(O_NONBLOCK)
        .open(path)
        .map_err(ReadError::Open)?;
    let meta = file.metadata().map_err(ReadError::Stat)?;
    if !meta.is_file() {
        let what = if meta.is_dir() {
            "a folder"
        } else {
            use std::os::unix::fs::FileTypeExt;
            let t = meta.file_type();
            if t.is_fifo() {
                "a FIFO"
            } else if t.is_socket() {
                "a socket"
            } else {
                "a device"
            }
        };
        return Err(ReadError::NotRegular(what));
    }
    if meta.len() > cap {
        return Err(ReadError::TooLarge {
            size: meta.len(),
            cap,
        });
    }
    Ok((file, meta.len()))
}

thread_local! {
    /// One read buffer per worker thread, reused across files: a fresh
    /// multi-megabyte buffer per file costs more in page faults than the
    /// parse itself.
    static READ_BUF: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Reads a whole regular file (at most `cap` bytes) into this thread's
/// reusable buffer and hands it to `f`.
pub fn with_file_bytes<R>(
    path: &Path,
    cap: u64,
    f: impl FnOnce(&[u8]) -> R,
) -> Result<R, ReadError> {
    let (mut file, size) = open_regular(path, cap)?;
    READ_BUF.with(|cell| {
        let mut buf = cell.borrow_mut();
        let bytes = read_capped(&mut file, size, cap, &mut buf)?;
        let out = f(&buf[bytes]);
        if buf.len() > 64 << 20 {
            *buf = Vec::new();
        }
        Ok(out)
    })
}

/// Where in the read buffer a file's bytes start: the kernel copies a file
/// into memory that is not 32-byte aligned at about a third of its speed
/// (measured on the whole json_2.1.0 from the page cache: 0.65 s of system
/// time at a malloc'd buffer's 16-byte offset, 0.21 s at 32 or 64).
const READ_ALIGN: usize = 64;

/// Reads `r` to its end into `buf` (whose length is kept as a zeroed,
/// reusable capacity) and returns where in it the bytes are: straight into
/// the buffer at its first [`READ_ALIGN`]-aligned byte, sized from `size`
/// (the stat's: one read and the one that finds the end, where
/// `read_to_end` would start at 8 KB and double). A source that holds more
/// than `size` (a file that grew after its stat) is still cut at `cap`:
/// more is `TooLarge`.
fn read_capped(
    r: &mut impl std::io::Read,
    size: u64,
    cap: u64,
    buf: &mut Vec<u8>,
) -> Result<std::ops::Range<usize>, ReadError> {
    let limit = usize::try_from(cap.saturating_add(1)).unwrap_or(usize::MAX);
    let want = usize::try_from(size)
        .unwrap_or(usize::MAX)
        .saturating_add(1)
        .min(limit);
    if buf.len() < want.saturating_add(READ_ALIGN) {
        buf.resize(want.saturating_add(READ_ALIGN), 0);
    }
    let start = match buf.as_ptr().align_offset(READ_ALIGN) {
        n if n < READ_ALIGN => n,
        _ => 0,
    };
    let mut filled = 0usize;
    loop {
        let room = (buf.len() - start).min(limit);
        if filled >= room {
            if filled >= limit {
                break;
            }
            let grown = (filled + 8192).max(room * 2).min(limit);
            buf.resize(start + grown, 0);
        }
        let end = start + (buf.len() - start).min(limit);
        match r.read(&mut buf[start + filled..end]) {
            Ok(0) => break,
            Ok(n) => filled += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(ReadError::Read(e)),
        }
    }
    if filled as u64 > cap {
        return Err(ReadError::TooLarge {
            size: filled as u64,
            cap,
        });
    }
    Ok(start..start + filled)
}

/// A train or valid episode must have a plan (contract §1); test episodes
/// without one are the expected `no_plan` skip.
fn check_plan(split: &str, parsed: Parsed) -> Result<Parsed, Rejection> {
    match parsed {
        Parsed::NoPlan { .. } if !is_test_split(split) => Err(Rejection::new(
            Reason::BadField,
            format!("missing field `plan`: only the test splits may lack an expert plan, and this is {split}"),
        )),
        p => Ok(p),
    }
}

/// Reads and parses one episode file of at most `cap` bytes.
pub fn read_episode(r: &EpisodeRef, cap: u64) -> Result<Parsed, Rejection> {
    check_plan(&r.split, with_file_bytes(&r.path, cap, traj::parse)??)
}

/// Reads and parses one episode file of at most `cap` bytes with its
/// scene objects and boxes.
pub fn read_episode_full(r: &EpisodeRef, cap: u64) -> Result<Parsed, Rejection> {
    check_plan(&r.split, with_file_bytes(&r.path, cap, traj::parse_full)??)
}

/// Maps `f` over `items` in parallel on `jobs` threads and hands the results
/// to `sink` in input order, a bounded batch at a time, so memory stays
/// bounded and the output order never depends on the thread count.
pub fn ordered_map<T, R, F, S, E>(items: &[T], jobs: usize, f: F, sink: S) -> Result<(), E>
where
    T: Sync,
    R: Send,
    F: Fn(&T) -> R + Sync + Send,
    S: FnMut(R) -> Result<(), E>,
    E: Send,
{
    ordered_map_batched(items, jobs, 64, f, sink)
}

/// [`ordered_map`] with at most `per_job * jobs` items in flight (being
/// worked on, or done and waiting for `sink`). No batch barrier: each
/// thread takes the next item as soon as it is done with one, and waits
/// only while its item would be `per_job * jobs` or more ahead of the one
/// `sink` waits for. Memory holds that window of results whatever the
/// number of items, and the order `sink` sees never depends on the
/// threads.
pub fn ordered_map_batched<T, R, F, S, E>(
    items: &[T],
    jobs: usize,
    per_job: usize,
    f: F,
    mut sink: S,
) -> Result<(), E>
where
    T: Sync,
    R: Send,
    F: Fn(&T) -> R + Sync + Send,
    S: FnMut(R) -> Result<(), E>,
    E: Send,
{
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    use std::sync::{Condvar, Mutex};
    let jobs = jobs.max(1);
    let window = per_job.max(1) * jobs;
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    // The index of the item `sink` waits for: a worker inside the window
    // goes on without a lock. The workers waiting for it to move are
    // counted under the mutex, where `sink` moves it, so it signals only
    // when one waits (each signal is a system call).
    let sunk = AtomicUsize::new(0);
    let waiting = (Mutex::new(0usize), Condvar::new());
    let halt = || {
        stop.store(true, Ordering::SeqCst);
        let _guard = waiting.0.lock().unwrap_or_else(|e| e.into_inner());
        waiting.1.notify_all();
    };
    /// Stops the workers when its thread unwinds (a panic in `f` or in
    /// `sink`), so none waits for an item or a writer that will never come.
    struct OnPanic<'h, H: Fn()>(&'h H);
    impl<H: Fn()> Drop for OnPanic<'_, H> {
        fn drop(&mut self) {
            if std::thread::panicking() {
                (self.0)();
            }
        }
    }
    let (tx, rx) = std::sync::mpsc::channel::<(usize, R)>();
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            let tx = tx.clone();
            let (next, stop, sunk, waiting, f, halt) = (&next, &stop, &sunk, &waiting, &f, &halt);
            scope.spawn(move || {
                let _guard = OnPanic(halt);
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= items.len() {
                        return;
                    }
                    if i >= sunk.load(Ordering::SeqCst) + window {
                        let mut n = waiting.0.lock().unwrap_or_else(|e| e.into_inner());
                        *n += 1;
                        while i >= sunk.load(Ordering::SeqCst) + window
                            && !stop.load(Ordering::SeqCst)
                        {
                            n = waiting.1.wait(n).unwrap_or_else(|e| e.into_inner());
                        }
                        *n -= 1;
                    }
                    if stop.load(Ordering::SeqCst) {
                        return;
                    }
                    if tx.send((i, f(&items[i]))).is_err() {
                        return;
                    }
                }
            });
        }
        drop(tx);
        // A panic in `sink` stops the workers too (the scope waits for them).
        let _guard = OnPanic(&halt);
        // Results come in any order: each waits here until those before it
        // have gone to `sink`.
        let mut done = std::collections::BTreeMap::new();
        let mut want = 0usize;
        for (i, r) in rx.iter() {
            done.insert(i, r);
            while let Some(r) = done.remove(&want) {
                want += 1;
                {
                    let n = waiting.0.lock().unwrap_or_else(|e| e.into_inner());
                    sunk.store(want, Ordering::SeqCst);
                    if *n > 0 {
                        waiting.1.notify_all();
                    }
                }
                if let Err(e) = sink(r) {
                    halt();
                    return Err(e);
                }
            }
        }
        Ok(())
    })
}

/// [`ordered_map`] with a sequential step in the middle: `first` runs in
/// parallel, then `join` sees each result in input order on one thread (a
/// merge join against a stream read in the same order: it may keep a
/// cursor), then `then` finishes each item in parallel with its first
/// result and what `join` gave it. The work goes in batches of
/// `per_job * jobs` items on a pool of `jobs` threads, made by a producer
/// thread; a finished batch is handed over only when `sink` is done with
/// the one before (no batch waits in between), so what `join` hands out
/// and what the workers return is two batches at most, not the input: a
/// stage whose results are large takes a small batch.
pub fn ordered_map_joined<T, A, B, R, F, G, H, S, E>(
    items: &[T],
    jobs: usize,
    per_job: usize,
    first: F,
    mut join: G,
    then: H,
    mut sink: S,
) -> Result<(), E>
where
    T: Sync,
    A: Send,
    B: Send,
    R: Send,
    F: Fn(&T) -> A + Sync + Send,
    G: FnMut(&A) -> B + Send,
    H: Fn(&T, A, B) -> R + Sync + Send,
    S: FnMut(R) -> Result<(), E>,
    E: Send,
{
    use rayon::prelude::*;
    let jobs = jobs.max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .expect("a rayon pool");
    let size = per_job.max(1) * jobs;
    let (tx, rx) = std::sync::mpsc::sync_channel::<Vec<R>>(0);
    std::thread::scope(|scope| {
        let pool = &pool;
        scope.spawn(move || {
            for chunk in items.chunks(size) {
                let a: Vec<A> = pool.install(|| chunk.par_iter().map(&first).collect());
                let joined: Vec<(&T, A, B)> = chunk
                    .iter()
                    .zip(a)
                    .map(|(t, a)| {
                        let b = join(&a);
                        (t, a, b)
                    })
                    .collect();
                let results = pool.install(|| {
                    joined
                        .into_par_iter()
                        .map(|(t, a, b)| then(t, a, b))
                        .collect()
                });
                if tx.send(results).is_err() {
                    return;
                }
            }
        });
        for results in rx {
            for r in results {
                sink(r)?;
            }
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A reader that hands out at most `n` bytes a call.
    struct Trickle<'a>(&'a [u8], usize);
    impl std::io::Read for Trickle<'_> {
        fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
            let n = out.len().min(self.1).min(self.0.len());
            out[..n].copy_from_slice(&self.0[..n]);
            self.0 = &self.0[n..];
            Ok(n)
        }
    }

    #[test]
    fn read_capped_reads_whole_through_a_reused_buffer_and_cuts_growth_at_the_cap() {
        let big: Vec<u8> = (0..100_000u32).map(|i| (i % 251) as u8).collect();
        let mut buf = Vec::new();
        let aligned = |buf: &[u8], r: &std::ops::Range<usize>| {
            assert_eq!(buf[r.start..].as_ptr() as usize % READ_ALIGN, 0, "{r:?}");
        };
        // The stat's size, in short reads; then a smaller file through the
        // same (larger) buffer; then one larger than its stat said.
        let r = read_capped(
            &mut Trickle(&big, 7_000),
            big.len() as u64,
            1 << 20,
            &mut buf,
        )
        .unwrap();
        assert_eq!(&buf[r.clone()], &big[..]);
        aligned(&buf, &r);
        let r = read_capped(&mut Trickle(b"{}", 64), 2, 1 << 20, &mut buf).unwrap();
        assert_eq!(&buf[r.clone()], b"{}");
        aligned(&buf, &r);
        let r = read_capped(&mut Trickle(&big, 1 << 20), 10, 1 << 20, &mut buf).unwrap();
        assert_eq!(&buf[r], &big[..]);
        // The same growth from a fresh buffer sized by the stat alone.
        let mut fresh = Vec::new();
        let r = read_capped(&mut Trickle(&big, 3_000), 10, 1 << 20, &mut fresh).unwrap();
        assert_eq!(&fresh[r], &big[..]);
        // A file that grew past the cap after its stat: cut at cap + 1.
        match read_capped(&mut Trickle(&big, 1 << 20), 10, 50_000, &mut buf) {
            Err(ReadError::TooLarge { size, cap }) => assert_eq!((size, cap), (50_001, 50_000)),
            other => panic!("{:?}", other.map(|_| ())),
        }
        // The cap exactly: read whole.
        let r = read_capped(&mut Trickle(&big, 1 << 20), 10, 100_000, &mut buf).unwrap();
        assert_eq!(r.len(), 100_000);
    }

    #[test]
    fn ordered_map_keeps_order() {
        let items: Vec<u32> = (0..1000).collect();
        for jobs in [1, 2, 4] {
            let mut out = Vec::new();
            ordered_map(
                &items,
                jobs,
                |x| x * 2,
                |r| {
                    out.push(r);
                    Ok::<(), ()>(())
                },
            )
            .unwrap();
            assert_eq!(out, items.iter().map(|x| x * 2).collect::<Vec<_>>());
        }
    }

    #[test]
    fn ordered_map_holds_a_window_of_results() {
        use std::sync::atomic::{AtomicUsize, Ordering};
        // A slow sink: unbounded workers would run hundreds of items ahead.
        let items: Vec<u32> = (0..400).collect();
        let (live, most) = (AtomicUsize::new(0), AtomicUsize::new(0));
        let mut out = Vec::new();
        ordered_map_batched(
            &items,
            3,
            2,
            |x| {
                let n = live.fetch_add(1, Ordering::SeqCst) + 1;
                most.fetch_max(n, Ordering::SeqCst);
                *x
            },
            |r| {
                live.fetch_sub(1, Ordering::SeqCst);
                if r % 20 == 0 {
                    std::thread::sleep(std::time::Duration::from_millis(2));
                }
                out.push(r);
                Ok::<(), ()>(())
            },
        )
        .unwrap();
        assert_eq!(out, items);
        // Six in the window, and the one the sink is given.
        let most = most.load(Ordering::SeqCst);
        assert!((2..=7).contains(&most), "{most} results in flight");
    }

    #[test]
    fn ordered_map_passes_a_panic_on_without_hanging() {
        let items: Vec<u32> = (0..1000).collect();
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            ordered_map_batched(
                &items,
                2,
                1,
                |x| {
                    assert!(*x != 50, "item 50");
                    *x
                },
                |_| Ok::<(), ()>(()),
            )
        }));
        assert!(r.is_err());
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            ordered_map_batched(
                &items,
                2,
                1,
                |x| *x,
                |x| {
                    assert!(x != 50, "sink at 50");
                    Ok::<(), ()>(())
                },
            )
        }));
        assert!(r.is_err());
    }

    #[test]
    fn ordered_map_joined_joins_in_order() {
        // The join keeps a running count (a cursor): it must see the first
        // half's results in input order, whatever the thread count.
        let items: Vec<u32> = (0..1000).collect();
        for (jobs, per_job) in [(1, 1), (2, 3), (4, 64)] {
            let mut seen = 0u32;
            let mut out = Vec::new();
            ordered_map_joined(
                &items,
                jobs,
                per_job,
                |x| x * 3,
                |a| {
                    seen += 1;
                    (*a, seen)
                },
                |x, a, (b, n)| {
                    assert_eq!(a, b);
                    (*x, a, n)
                },
                |r| {
                    out.push(r);
                    Ok::<(), ()>(())
                },
            )
            .unwrap();
            let want: Vec<_> = items.iter().map(|&x| (x, 3 * x, x + 1)).collect();
            assert_eq!(out, want, "jobs {jobs}, {per_job} a job");
        }
    }

    #[test]
    fn ordered_map_stops_on_sink_error() {
        let items: Vec<u32> = (0..10_000).collect();
        let mut seen = 0;
        let r = ordered_map(
            &items,
            2,
            |x| *x,
            |x| {
                seen += 1;
                if x == 100 {
                    Err("stop")
                } else {
                    Ok(())
                }
            },
        );
        assert_eq!(r, Err("stop"));
        assert_eq!(seen, 101);
    }
}
