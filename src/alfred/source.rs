//! The episode source: walks a json_2.1.0 tree in a deterministic order
//! (split, then path) and reads episodes in parallel, in order.

use std::borrow::Cow;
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

/// The episode files of a tree, in path order, held compactly: a task
/// folder's name once for all its trials and each trial folder's name
/// once: 0.5 MB for the whole release (7,726 episodes), where a path and
/// two names per episode took 1.8 MB. [`EpisodeList::get`] makes an
/// episode's [`EpisodeRef`] when it is read.
#[derive(Debug, Clone, Default)]
pub struct EpisodeList {
    root: PathBuf,
    /// Each split listed and the index of its first episode.
    splits: Vec<(String, usize)>,
    /// The folder names, as the file system spells them, one after another.
    names: Vec<u8>,
    /// Per episode, where its task folder's name (empty in the test
    /// splits, whose trials lie directly under the split) and its trial
    /// folder's name lie in `names`.
    entries: Vec<Entry>,
}

#[derive(Debug, Clone, Copy)]
struct Entry {
    task: (u32, u32),
    trial: (u32, u32),
}

impl EpisodeList {
    /// The number of episodes.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether there is none.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The `i`-th episode (panics past the end).
    pub fn get(&self, i: usize) -> EpisodeRef {
        use std::os::unix::ffi::OsStrExt;
        let e = self.entries[i];
        let at = self.splits.partition_point(|(_, first)| *first <= i);
        let split = &self.splits[at - 1].0;
        let name = |range| std::ffi::OsStr::from_bytes(self.name_bytes(range));
        let mut path = self.root.join(split);
        if e.task.1 > e.task.0 {
            path.push(name(e.task));
        }
        path.push(name(e.trial));
        path.push("traj_data.json");
        EpisodeRef {
            split: split.clone(),
            trial: EpisodeSet::trial(self, i).into_owned(),
            path,
        }
    }

    /// A folder name's bytes, by where it lies in `names`.
    fn name_bytes(&self, (a, b): (u32, u32)) -> &[u8] {
        &self.names[a as usize..b as usize]
    }

    /// Every episode, in order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = EpisodeRef> + '_ {
        (0..self.len()).map(|i| self.get(i))
    }

    /// Adds a folder name; where it lies in `names`.
    fn name(&mut self, dir: &Path) -> (u32, u32) {
        use std::os::unix::ffi::OsStrExt;
        let bytes = dir.file_name().map_or(&[][..], |n| n.as_bytes());
        let start = self.names.len();
        self.names.extend_from_slice(bytes);
        let at = |n: usize| u32::try_from(n).expect("episode list under 4 GB of names");
        (at(start), at(self.names.len()))
    }
}

/// Episodes by index: an [`EpisodeList`], or a slice of [`EpisodeRef`]s
/// (a subset a stage picked).
pub trait EpisodeSet: Sync {
    /// The number of episodes.
    fn count(&self) -> usize;
    /// The `i`-th episode.
    fn episode(&self, i: usize) -> EpisodeRef;
    /// The `i`-th episode's trial folder name (lossy UTF-8), without
    /// making its path.
    fn trial(&self, i: usize) -> Cow<'_, str>;
}

impl EpisodeSet for EpisodeList {
    fn count(&self) -> usize {
        self.len()
    }
    fn episode(&self, i: usize) -> EpisodeRef {
        self.get(i)
    }
    fn trial(&self, i: usize) -> Cow<'_, str> {
        String::from_utf8_lossy(self.name_bytes(self.entries[i].trial))
    }
}

impl EpisodeSet for [EpisodeRef] {
    fn count(&self) -> usize {
        self.len()
    }
    fn episode(&self, i: usize) -> EpisodeRef {
        self[i].clone()
    }
    fn trial(&self, i: usize) -> Cow<'_, str> {
        Cow::Borrowed(&self[i].trial)
    }
}

impl EpisodeSet for Vec<EpisodeRef> {
    fn count(&self) -> usize {
        self.as_slice().count()
    }
    fn episode(&self, i: usize) -> EpisodeRef {
        self.as_slice().episode(i)
    }
    fn trial(&self, i: usize) -> Cow<'_, str> {
        self.as_slice().trial(i)
    }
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
pub fn list_episodes(root: &Path, splits: Option<&[String]>) -> Result<EpisodeList, SourceError> {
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
    let mut list = EpisodeList {
        root: root.to_path_buf(),
        ..EpisodeList::default()
    };
    for split in wanted {
        let split_dir = root.join(&split);
        let listing = |d: &Path| {
            sorted_dirs(d).map_err(|source| SourceError::Root {
                path: d.into(),
                source,
            })
        };
        list.splits.push((split.clone(), list.entries.len()));
        for (_, dir) in listing(&split_dir)? {
            if is_test_split(&split) || exists_at_all(&dir.join("traj_data.json")) {
                let trial = list.name(&dir);
                let none = (trial.0, trial.0);
                list.entries.push(Entry { task: none, trial });
                continue;
            }
            let trials = listing(&dir)?;
            if trials.is_empty() {
                continue;
            }
            let task = list.name(&dir);
            for (_, tdir) in trials {
                let trial = list.name(&tdir);
                list.entries.push(Entry { task, trial });
            }
        }
    }
    list.names.shrink_to_fit();
    list.entries.shrink_to_fit();
    Ok(list)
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

/// Frees this thread's read buffer (see [`with_file_bytes`]), for a worker
/// that spends far longer on an episode than reading it: a renderer's
/// buffer, as large as the largest file its thread has read, would
/// otherwise be held through every episode's views.
pub fn release_read_buffer() {
    READ_BUF.with(|cell| *cell.borrow_mut() = Vec::new());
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
        // To the size asked (a resize alone would double the buffer: a
        // thread's buffer is as large as the largest file it read).
        buf.reserve_exact(want.saturating_add(READ_ALIGN) - buf.len());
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
    sink: S,
) -> Result<(), E>
where
    T: Sync,
    R: Send,
    F: Fn(&T) -> R + Sync + Send,
    S: FnMut(R) -> Result<(), E>,
    E: Send,
{
    ordered_map_indexed(items.len(), jobs, per_job, |i| f(&items[i]), sink)
}

/// [`ordered_map_batched`] over the indices `0..n`: `f` is given an index
/// (a worker makes the item it stands for, so only the items in flight
/// are held).
pub fn ordered_map_indexed<R, F, S, E>(
    n: usize,
    jobs: usize,
    per_job: usize,
    f: F,
    mut sink: S,
) -> Result<(), E>
where
    R: Send,
    F: Fn(usize) -> R + Sync + Send,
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
                    if i >= n {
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
                    if tx.send((i, f(i))).is_err() {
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
/// result and what `join` gave it. The items are `item(0..n)`, made a
/// batch at a time. The work goes in batches of
/// `per_job * jobs` items on a pool of `jobs` threads, made by a producer
/// thread; a finished batch is handed over only when `sink` is done with
/// the one before (no batch waits in between), so what `join` hands out
/// and what the workers return is two batches at most, not the input: a
/// stage whose results are large takes a small batch.
#[allow(clippy::too_many_arguments)]
pub fn ordered_map_joined<T, I, A, B, R, F, G, H, S, E>(
    n: usize,
    item: I,
    jobs: usize,
    per_job: usize,
    first: F,
    mut join: G,
    then: H,
    mut sink: S,
) -> Result<(), E>
where
    T: Send + Sync,
    I: Fn(usize) -> T + Send,
    A: Send,
    B: Send,
    R: Send,
    F: Fn(&T) -> A + Sync + Send,
    G: FnMut(&A) -> B + Send,
    H: Fn(T, A, B) -> R + Sync + Send,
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
            for lo in (0..n).step_by(size) {
                let chunk: Vec<T> = (lo..n.min(lo + size)).map(&item).collect();
                let a: Vec<A> = pool.install(|| chunk.par_iter().map(&first).collect());
                let joined: Vec<(T, A, B)> = chunk
                    .into_iter()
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
    fn the_list_makes_each_episode_as_the_tree_names_it() {
        use std::os::unix::ffi::OsStrExt;
        let d = tempfile::tempdir().unwrap();
        let root = d.path().join("data");
        let odd = std::ffi::OsStr::from_bytes(b"trial_\xff");
        let trials = [
            root.join("train/task_b/trial_2"),
            root.join("train/task_b/trial_1"),
            root.join("train/task_a").join(odd),
            root.join("tests_seen/trial_9"),
            root.join("valid_seen/task_c/trial_3"),
        ];
        for t in &trials {
            std::fs::create_dir_all(t).unwrap();
        }
        // A task folder with no trial, and a split with no episode.
        std::fs::create_dir_all(root.join("train/task_empty")).unwrap();
        std::fs::create_dir_all(root.join("valid_unseen")).unwrap();
        let list = list_episodes(&root, None).unwrap();
        let got: Vec<EpisodeRef> = list.iter().collect();
        let want = |split: &str, t: &Path| EpisodeRef {
            split: split.into(),
            trial: t.file_name().unwrap().to_string_lossy().into_owned(),
            path: t.join("traj_data.json"),
        };
        assert_eq!(
            got,
            vec![
                want("tests_seen", &trials[3]),
                want("train", &trials[2]),
                want("train", &trials[1]),
                want("train", &trials[0]),
                want("valid_seen", &trials[4]),
            ]
        );
        assert_eq!(got[1].trial, "trial_\u{fffd}");
        assert_eq!(list.get(4), got[4]);
        let some = list_episodes(&root, Some(&["valid_seen".into(), "train".into()])).unwrap();
        assert_eq!(some.iter().collect::<Vec<_>>(), got[1..].to_vec());
        assert_eq!(EpisodeSet::count(&some), 4);
        assert_eq!(EpisodeSet::episode(&got[..], 2), got[2]);
        for (i, r) in got.iter().enumerate() {
            assert_eq!(list.trial(i), r.trial);
            assert_eq!(EpisodeSet::trial(&got, i), r.trial);
        }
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
                items.len(),
                |i| items[i],
                jobs,
                per_job,
                |x| x * 3,
                |a| {
                    seen += 1;
                    (*a, seen)
                },
                |x, a, (b, n)| {
                    assert_eq!(a, b);
                    (x, a, n)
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
