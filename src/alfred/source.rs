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
}

fn sorted_dirs(dir: &Path) -> std::io::Result<Vec<(String, PathBuf)>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') {
            continue;
        }
        if entry.path().is_dir() {
            out.push((name, entry.path()));
        }
    }
    out.sort();
    Ok(out)
}

/// The split folders present under a data root, sorted by name.
pub fn present_splits(root: &Path) -> Result<Vec<String>, SourceError> {
    let dirs = sorted_dirs(root).map_err(|source| SourceError::Root {
        path: root.into(),
        source,
    })?;
    Ok(dirs.into_iter().map(|(n, _)| n).collect())
}

/// Lists every episode of the given splits (all present when `None`),
/// sorted by split then path: `<split>/<task>/<trial>/traj_data.json`, or
/// `<split>/<trial>/traj_data.json` in the test splits.
pub fn list_episodes(
    root: &Path,
    splits: Option<&[String]>,
) -> Result<Vec<EpisodeRef>, SourceError> {
    let present = present_splits(root)?;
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
            if direct.is_file() {
                refs.push(EpisodeRef {
                    split: split.clone(),
                    trial: name,
                    path: direct,
                });
                continue;
            }
            for (trial, tdir) in listing(&dir)? {
                let file = tdir.join("traj_data.json");
                if file.is_file() {
                    refs.push(EpisodeRef {
                        split: split.clone(),
                        trial,
                        path: file,
                    });
                }
            }
        }
    }
    Ok(refs)
}

thread_local! {
    /// One read buffer per worker thread, reused across files: a fresh
    /// multi-megabyte buffer per file costs more in page faults than the
    /// parse itself.
    static READ_BUF: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Reads a whole file into this thread's reusable buffer and hands it to `f`.
pub fn with_file_bytes<R>(path: &Path, f: impl FnOnce(&[u8]) -> R) -> std::io::Result<R> {
    use std::io::Read;
    READ_BUF.with(|cell| {
        let mut buf = cell.borrow_mut();
        buf.clear();
        std::fs::File::open(path)?.read_to_end(&mut buf)?;
        let out = f(&buf);
        if buf.capacity() > 64 << 20 {
            *buf = Vec::new();
        }
        Ok(out)
    })
}

/// Reads and parses one episode file.
pub fn read_episode(r: &EpisodeRef) -> Result<Parsed, Rejection> {
    with_file_bytes(&r.path, traj::parse).map_err(|e| Rejection {
        reason: Reason::Unreadable,
        detail: e.to_string(),
    })?
}

/// Reads and parses one episode file with its scene objects and boxes.
pub fn read_episode_full(r: &EpisodeRef) -> Result<Parsed, Rejection> {
    with_file_bytes(&r.path, traj::parse_full).map_err(|e| Rejection {
        reason: Reason::Unreadable,
        detail: e.to_string(),
    })?
}

/// Maps `f` over `items` in parallel on `jobs` threads and hands the results
/// to `sink` in input order, a bounded batch at a time, so memory stays
/// bounded and the output order never depends on the thread count.
pub fn ordered_map<T, R, F, S, E>(items: &[T], jobs: usize, f: F, mut sink: S) -> Result<(), E>
where
    T: Sync,
    R: Send,
    F: Fn(&T) -> R + Sync + Send,
    S: FnMut(R) -> Result<(), E>,
    E: Send,
{
    use rayon::prelude::*;
    let jobs = jobs.max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .expect("a rayon pool");
    let batch = 64 * jobs;
    let (tx, rx) = std::sync::mpsc::sync_channel::<Vec<R>>(2);
    std::thread::scope(|scope| {
        let f = &f;
        let pool = &pool;
        scope.spawn(move || {
            for chunk in items.chunks(batch) {
                let results: Vec<R> = pool.install(|| chunk.par_iter().map(f).collect());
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
