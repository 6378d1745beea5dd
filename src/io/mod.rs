//! Files at the edges: Parquet shards, the manifest, staged output folders.

pub mod draw;
pub mod manifest;
pub mod one_group;
pub mod outdir;
pub mod parquet;
pub mod shard;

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
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| IoError::file(dir, e))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    // The temporary file is created new (a stale one of an earlier process
    // with this PID is removed first, never followed if it is a link) and
    // removed again whenever the write or the rename fails (a full disk),
    // so nothing is left beside the outputs.
    let write = |tmp: &Path| -> Result<(), IoError> {
        let open = || {
            std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(tmp)
        };
        let mut f = match open() {
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                std::fs::remove_file(tmp).map_err(|e| IoError::file(tmp, e))?;
                open()
            }
            r => r,
        }
        .map_err(|e| IoError::file(tmp, e))?;
        let done = f.write_all(bytes).and_then(|()| f.sync_all());
        if let Err(e) = done {
            drop(f);
            let _ = std::fs::remove_file(tmp);
            return Err(IoError::file(tmp, e));
        }
        Ok(())
    };
    let put = |tmp: &Path| -> Result<(), std::io::Error> {
        std::fs::rename(tmp, path).inspect_err(|_| {
            let _ = std::fs::remove_file(tmp);
        })
    };
    let tmp_name = format!(".{name}.tmp-{}", std::process::id());
    if let Some(t) = tmp_dir {
        std::fs::create_dir_all(t).map_err(|e| IoError::file(t, e))?;
        let tmp = t.join(&tmp_name);
        write(&tmp)?;
        match put(&tmp) {
            Ok(()) => return Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::CrossesDevices => {}
            Err(e) => return Err(IoError::file(path, e)),
        }
    }
    let tmp = dir.join(&tmp_name);
    write(&tmp)?;
    put(&tmp).map_err(|e| IoError::file(path, e))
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
}
