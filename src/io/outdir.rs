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
        let trash = self.out.join(STATE_DIR).join("trash");
        std::fs::create_dir_all(&trash).map_err(|e| IoError::file(&trash, e))?;
        for table in tables {
            let staged = self.table_dir(table);
            let dest = self.out.join(table);
            if dest.exists() {
                let old = trash.join(format!("{table}-{}", std::process::id()));
                if old.exists() {
                    std::fs::remove_dir_all(&old).map_err(|e| IoError::file(&old, e))?;
                }
                std::fs::rename(&dest, &old).map_err(|e| IoError::file(&dest, e))?;
            }
            if let Some(parent) = dest.parent() {
                std::fs::create_dir_all(parent).map_err(|e| IoError::file(parent, e))?;
            }
            std::fs::rename(&staged, &dest).map_err(|e| IoError::file(&dest, e))?;
        }
        std::fs::remove_dir_all(&trash).map_err(|e| IoError::file(&trash, e))?;
        std::fs::remove_dir_all(&self.root).map_err(|e| IoError::file(&self.root, e))?;
        self.committed = true;
        Ok(())
    }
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
