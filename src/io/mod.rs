//! Files at the edges: Parquet shards, the manifest, staged output folders.

pub mod columnar;
pub mod draw;
pub mod manifest;
pub mod one_group;
pub mod outdir;
pub mod parquet;
pub mod shard;
pub mod spill;

use std::path::{Path, PathBuf};

/// An error writing or reading an output file, with the file it concerns.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// A filesystem error (the cause follows in the error chain).
    #[error("{path}")]
    File {
        /// The file or folder.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A Parquet or Arrow encoding error (the cause follows in the chain).
    #[error("{path}")]
    Parquet {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: ::parquet::errors::ParquetError,
    },
    /// The columns built for a table do not match its schema (the code
    /// drifted from `schema.rs`): a bug, reported, never a panic.
    #[error("table {table}: the columns built do not match its schema: {message}")]
    Schema {
        /// The table.
        table: String,
        /// Arrow's account of the mismatch.
        message: String,
    },
    /// Any other problem with a named file.
    #[error("{path}: {message}")]
    Other {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl IoError {
    /// Wraps a filesystem error with its path.
    pub fn file(path: &Path, source: std::io::Error) -> Self {
        IoError::File {
            path: path.to_path_buf(),
            source,
        }
    }

    /// Wraps a Parquet error with its path.
    pub fn parquet(path: &Path, source: ::parquet::errors::ParquetError) -> Self {
        IoError::Parquet {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Writes `bytes` to `path` through a temporary file in the same folder and
/// a rename, so readers never see a half-written file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), IoError> {
    write_atomic_in(path, bytes, None)
}

/// As [`write_atomic`], with the temporary file in `tmp_dir` (an output
/// root's `.state/tmp/`, so a killed run leaves nothing beside the outputs);
/// falls back to the file's own folder when `tmp_dir` is on another file
/// system.
pub fn write_atomic_in(path: &Path, bytes: &[u8], tmp_dir: Option<&Path>) -> Result<(), IoError> {
    use std::io::Write;
    let mut f = AtomicFile::create(path, tmp_dir)?;
    f.write_all(bytes).map_err(|e| IoError::file(&f.tmp, e))?;
    f.commit()
}

/// A file written in pieces that appears at its path whole or not at all:
/// written to a temporary file (in `tmp_dir` when given, else beside the
/// path), renamed over the path by [`AtomicFile::commit`], removed if it is
/// dropped before.
pub struct AtomicFile {
    path: PathBuf,
    tmp: PathBuf,
    file: Option<std::io::BufWriter<std::fs::File>>,
}

/// Creates `tmp` new: a stale one of an earlier process with this PID is
/// removed first, never followed if it is a link.
fn create_new(tmp: &Path) -> Result<std::fs::File, IoError> {
    let open = || {
        std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(tmp)
    };
    match open() {
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            std::fs::remove_file(tmp).map_err(|e| IoError::file(tmp, e))?;
            open()
        }
        r => r,
    }
    .map_err(|e| IoError::file(tmp, e))
}

impl AtomicFile {
    /// Starts the file at `path` (its folder is created).
    pub fn create(path: &Path, tmp_dir: Option<&Path>) -> Result<Self, IoError> {
        let dir = path.parent().unwrap_or(Path::new("."));
        std::fs::create_dir_all(dir).map_err(|e| IoError::file(dir, e))?;
        let tmp_dir = match tmp_dir {
            Some(t) => {
                std::fs::create_dir_all(t).map_err(|e| IoError::file(t, e))?;
                t
            }
            None => {
                Self::remove_stale(dir, path);
                dir
            }
        };
        let tmp = tmp_dir.join(Self::tmp_name(path));
        let file = create_new(&tmp)?;
        Ok(AtomicFile {
            path: path.to_path_buf(),
            tmp,
            file: Some(std::io::BufWriter::new(file)),
        })
    }

    /// Removes the temporary files of `path` that a process no longer
    /// running left beside it (killed before its commit): `.NAME.tmp-PID`
    /// with no `/proc/PID`. A link is removed as a link, never followed.
    /// Without a `/proc` (not Linux) no process can be told to be gone, so
    /// nothing is removed.
    fn remove_stale(dir: &Path, path: &Path) {
        let proc = Path::new("/proc");
        if !proc.join("self").exists() {
            return;
        }
        let prefix = Self::tmp_prefix(path);
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let file = e.file_name().to_string_lossy().into_owned();
            let Some(pid) = file.strip_prefix(&prefix) else {
                continue;
            };
            let dead = !pid.is_empty()
                && pid.bytes().all(|b| b.is_ascii_digit())
                && !proc.join(pid).exists();
            let is_dir = e.file_type().is_ok_and(|t| t.is_dir());
            if dead && !is_dir {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }

    /// `.NAME.tmp-`: what the temporary files of `path` start with.
    fn tmp_prefix(path: &Path) -> String {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        format!(".{name}.tmp-")
    }

    /// This process's temporary file name for `path`.
    fn tmp_name(path: &Path) -> String {
        format!("{}{}", Self::tmp_prefix(path), std::process::id())
    }

    /// Writes the rest to disk and renames the file over its path (through
    /// a copy beside the path when the temporary folder is on another file
    /// system). On an error nothing is left behind.
    pub fn commit(mut self) -> Result<(), IoError> {
        let file = self.file.take().expect("committed once");
        let done = file
            .into_inner()
            .map_err(|e| e.into_error())
            .and_then(|f| f.sync_all());
        if let Err(e) = done {
            let _ = std::fs::remove_file(&self.tmp);
            return Err(IoError::file(&self.tmp, e));
        }
        let renamed = std::fs::rename(&self.tmp, &self.path);
        match renamed {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::CrossesDevices => {
                let dir = self.path.parent().unwrap_or(Path::new("."));
                let beside = dir.join(Self::tmp_name(&self.path));
                let copied = create_new(&beside).and_then(|mut to| {
                    let mut from =
                        std::fs::File::open(&self.tmp).map_err(|e| IoError::file(&self.tmp, e))?;
                    std::io::copy(&mut from, &mut to)
                        .and_then(|_| to.sync_all())
                        .map_err(|e| IoError::file(&beside, e))
                });
                let _ = std::fs::remove_file(&self.tmp);
                let put = copied.and_then(|()| {
                    std::fs::rename(&beside, &self.path).map_err(|e| IoError::file(&self.path, e))
                });
                if put.is_err() {
                    let _ = std::fs::remove_file(&beside);
                }
                put
            }
            Err(e) => {
                let _ = std::fs::remove_file(&self.tmp);
                Err(IoError::file(&self.path, e))
            }
        }
    }
}

impl std::io::Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.file.as_mut().expect("not committed").write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file.as_mut().expect("not committed").flush()
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.file.take().is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// A file name made safe from any string: only `[A-Za-z0-9._-]`, never `..`.
pub fn sanitize_file_name(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let s = s.trim_start_matches('.').to_string();
    if s.is_empty() {
        "_".to_string()
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sanitized_names_cannot_escape() {
        assert_eq!(sanitize_file_name("trial_T2019-1"), "trial_T2019-1");
        assert_eq!(sanitize_file_name("../../etc/passwd"), "_.._etc_passwd");
        assert_eq!(sanitize_file_name(".."), "_");
        assert_eq!(sanitize_file_name(""), "_");
    }

    #[test]
    fn atomic_write_replaces() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a/b.json");
        write_atomic(&p, b"1").unwrap();
        write_atomic(&p, b"22").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"22");
        assert_eq!(std::fs::read_dir(d.path().join("a")).unwrap().count(), 1);
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn an_atomic_file_appears_whole_or_not_at_all() {
        use std::io::Write;
        let d = tempfile::tempdir().unwrap();
        let (p, tmp) = (d.path().join("out/r.jsonl"), d.path().join("tmp"));
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, "old\n").unwrap();
        // Dropped before the commit (an error on the way): the old file
        // stays, no temporary file is left.
        let mut f = AtomicFile::create(&p, Some(&tmp)).unwrap();
        f.write_all(b"half").unwrap();
        drop(f);
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "old\n");
        assert!(names(&tmp).is_empty());
        let mut f = AtomicFile::create(&p, Some(&tmp)).unwrap();
        for i in 0..10_000 {
            writeln!(f, "{i}").unwrap();
        }
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "old\n");
        f.commit().unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert_eq!(text.lines().count(), 10_000);
        assert!(names(&tmp).is_empty());
        assert_eq!(names(p.parent().unwrap()), ["r.jsonl"]);
    }

    /// What a killed writer left beside the path is removed by the next
    /// one; a running writer's file, another file's and a folder stay.
    #[test]
    fn an_atomic_file_clears_what_a_killed_writer_left() {
        use std::io::Write;
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("r.jsonl");
        // No process has PID 999999999 (Linux's limit is 4194304); PID 1
        // always runs.
        for stale in [
            ".r.jsonl.tmp-999999999",
            ".r.jsonl.tmp-1",
            ".q.jsonl.tmp-999999999",
        ] {
            std::fs::write(d.path().join(stale), "half").unwrap();
        }
        std::fs::create_dir(d.path().join(".r.jsonl.tmp-999999998")).unwrap();
        let mut f = AtomicFile::create(&p, None).unwrap();
        f.write_all(b"whole\n").unwrap();
        f.commit().unwrap();
        assert_eq!(
            names(d.path()),
            [
                ".q.jsonl.tmp-999999999",
                ".r.jsonl.tmp-1",
                ".r.jsonl.tmp-999999998",
                "r.jsonl"
            ]
        );
    }

    /// A temporary folder on another file system (a tmpfs, where the
    /// machine has one): the file is copied beside its path and renamed.
    #[test]
    fn an_atomic_file_crosses_file_systems() {
        use std::io::Write;
        let shm = Path::new("/dev/shm");
        if !shm.is_dir() {
            return;
        }
        let t = tempfile::tempdir_in(shm).unwrap();
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("r.jsonl");
        let mut f = AtomicFile::create(&p, Some(t.path())).unwrap();
        f.write_all(b"whole\n").unwrap();
        f.commit().unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "whole\n");
        assert!(names(t.path()).is_empty());
        assert_eq!(names(d.path()), ["r.jsonl"]);
    }
}
