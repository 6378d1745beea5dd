//! Staged output folders. A stage writes its tables under
//! `OUT/.state/tmp/<stage>/` and, once every file is complete, swaps each
//! table folder into `OUT/<table>/`. It never touches other stages' folders
//! or foreign files in `OUT`.

use std::path::{Path, PathBuf};

use super::IoError;

/// The folder under `OUT` for fingerprints, locks and temporary files.
pub const STATE_DIR: &str = ".state";

/// A stage's staging area.
pub struct Staging {
    out: PathBuf,
    root: PathBuf,
    committed: bool,
}

impl Staging {
    /// Creates (after clearing what a killed earlier run of the same stage
    /// left) `OUT/.state/tmp/<stage>/`.
    pub fn new(out: &Path, stage: &str) -> Result<Self, IoError> {
        let root = out.join(STATE_DIR).join("tmp").join(stage);
        if root.exists() {
            std::fs::remove_dir_all(&root).map_err(|e| IoError::file(&root, e))?;
        }
        std::fs::create_dir_all(&root).map_err(|e| IoError::file(&root, e))?;
        Ok(Staging {
            out: out.to_path_buf(),
            root,
            committed: false,
        })
    }

    /// The staging folder of a table (created on demand by its writer).
    pub fn table_dir(&self, table: &str) -> PathBuf {
        self.root.join(table)
    }

    /// Moves every staged table folder into place, replacing the old one.
    pub fn commit(mut self, tables: &[&str]) -> Result<(), IoError> {
        let trash = self.root.join(".trash");
        std::fs::create_dir_all(&trash).map_err(|e| IoError::file(&trash, e))?;
        for table in tables {
            let staged = self.table_dir(table);
            let dest = self.out.join(table);
            if dest.exists() {
                let old = trash.join(table);
                std::fs::rename(&dest, &old).map_err(|e| IoError::file(&dest, e))?;
            }
            if let Some(parent) = dest.parent() {
                std::fs::create_dir_all(parent).map_err(|e| IoError::file(parent, e))?;
            }
            std::fs::rename(&staged, &dest).map_err(|e| IoError::file(&dest, e))?;
        }
        self.finish()
    }

    /// Moves staged files (directly under the staging folder) to `OUT/<name>`,
    /// replacing the old ones.
    pub fn commit_files(mut self, names: &[&str]) -> Result<(), IoError> {
        for name in names {
            let dest = self.out.join(name);
            let staged = self.root.join(name);
            std::fs::rename(&staged, &dest).map_err(|e| IoError::file(&dest, e))?;
        }
        self.finish()
    }

    /// Moves every file of each staged table folder into `OUT/<table>/`,
    /// after deleting the files there (paths relative to the table folder)
    /// for which `remove` says so; other files are kept. This is how one
    /// shard of a sharded run replaces its own files beside the others'.
    pub fn commit_merge(
        mut self,
        tables: &[&str],
        remove: &dyn Fn(&str, &str) -> bool,
    ) -> Result<(), IoError> {
        for table in tables {
            let dest = self.out.join(table);
            std::fs::create_dir_all(&dest).map_err(|e| IoError::file(&dest, e))?;
            for rel in files_under(&dest)? {
                if remove(table, &rel) {
                    let p = dest.join(&rel);
                    std::fs::remove_file(&p).map_err(|e| IoError::file(&p, e))?;
                }
            }
            let staged = self.table_dir(table);
            if !staged.exists() {
                continue;
            }
            for rel in files_under(&staged)? {
                let to = dest.join(&rel);
                if let Some(parent) = to.parent() {
                    std::fs::create_dir_all(parent).map_err(|e| IoError::file(parent, e))?;
                }
                std::fs::rename(staged.join(&rel), &to).map_err(|e| IoError::file(&to, e))?;
            }
        }
        self.finish()
    }

    fn finish(&mut self) -> Result<(), IoError> {
        std::fs::remove_dir_all(&self.root).map_err(|e| IoError::file(&self.root, e))?;
        self.committed = true;
        Ok(())
    }
}

/// Every file under `dir`, as `/`-separated paths relative to it, sorted.
pub fn files_under(dir: &Path) -> Result<Vec<String>, IoError> {
    let mut out = Vec::new();
    let mut stack = vec![(dir.to_path_buf(), String::new())];
    while let Some((d, prefix)) = stack.pop() {
        let entries = std::fs::read_dir(&d).map_err(|e| IoError::file(&d, e))?;
        for entry in entries {
            let entry = entry.map_err(|e| IoError::file(&d, e))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            let rel = if prefix.is_empty() {
                name
            } else {
                format!("{prefix}/{name}")
            };
            let ft = entry
                .file_type()
                .map_err(|e| IoError::file(&entry.path(), e))?;
            if ft.is_dir() {
                stack.push((entry.path(), rel));
            } else {
                out.push(rel);
            }
        }
    }
    out.sort();
    Ok(out)
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.root);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commit_replaces_only_own_tables() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path();
        std::fs::create_dir_all(out.join("steps")).unwrap();
        std::fs::write(out.join("steps/old.parquet"), b"old").unwrap();
        std::fs::write(out.join("notes.txt"), b"mine").unwrap();
        let s = Staging::new(out, "labels").unwrap();
        std::fs::create_dir_all(s.table_dir("steps")).unwrap();
        std::fs::write(s.table_dir("steps").join("new.parquet"), b"new").unwrap();
        s.commit(&["steps"]).unwrap();
        assert!(!out.join("steps/old.parquet").exists());
        assert_eq!(
            std::fs::read(out.join("steps/new.parquet")).unwrap(),
            b"new"
        );
        assert_eq!(std::fs::read(out.join("notes.txt")).unwrap(), b"mine");
        assert!(!out.join(".state/tmp/labels").exists());
    }

    #[test]
    fn dropped_staging_leaves_outputs_alone() {
        let d = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(d.path().join("steps")).unwrap();
        {
            let s = Staging::new(d.path(), "labels").unwrap();
            std::fs::create_dir_all(s.table_dir("steps")).unwrap();
        }
        assert!(d.path().join("steps").exists());
        assert!(!d.path().join(".state/tmp/labels").exists());
    }
}
