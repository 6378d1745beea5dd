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
        // What is cleared below must be ours: never through a link.
        for d in [out.join(STATE_DIR), out.join(STATE_DIR).join("tmp")] {
            refuse_link(&d)?;
        }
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
    /// Every destination is checked first ([`claim_table`]): a folder there
    /// that alfred-prep did not write stops the commit before anything moves.
    pub fn commit(mut self, tables: &[&str]) -> Result<(), IoError> {
        for table in tables {
            claim_table(&self.out, table)?;
        }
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
            claim_table(&self.out, table)?;
        }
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

/// An error when `path` is a symbolic link (nothing is written or removed
/// through one).
pub fn refuse_link(path: &Path) -> Result<(), IoError> {
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_symlink() => Err(IoError::Other {
            path: path.to_path_buf(),
            message: "is a symbolic link; alfred-prep never writes or removes through one \
                      (choose another --out or replace the link by a folder)"
                .into(),
        }),
        _ => Ok(()),
    }
}

/// Lexically normalised absolute path (`a/./b/../c` -> `a/c`), without
/// touching the file system (outputs may not exist yet).
pub fn normalize(base: &Path, p: &Path) -> PathBuf {
    let joined = if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    };
    let mut out = PathBuf::new();
    for c in joined.components() {
        match c {
            std::path::Component::CurDir => {}
            std::path::Component::ParentDir => {
                out.pop();
            }
            other => out.push(other.as_os_str()),
        }
    }
    out
}

/// `path` made absolute and with symbolic links resolved as far as it
/// exists (the rest appended, `.` and `..` applied), so two spellings of
/// one place compare equal.
fn resolved(path: &Path) -> PathBuf {
    let clean = normalize(&std::env::current_dir().unwrap_or_default(), path);
    let mut rest = Vec::new();
    let mut head = clean.as_path();
    loop {
        if let Ok(c) = head.canonicalize() {
            return rest.iter().rev().fold(c, |p, n| p.join(n));
        }
        match (head.parent(), head.file_name()) {
            (Some(parent), Some(name)) => {
                rest.push(name.to_os_string());
                head = parent;
            }
            _ => return clean,
        }
    }
}

/// Where `a` lies against `b`, both resolved (links followed as far as
/// they exist): the same place, strictly inside, or neither.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Overlap {
    /// The same file or folder.
    Same,
    /// `a` lies strictly inside `b`.
    Inside,
    /// `b` lies strictly inside `a`.
    Contains,
}

/// How `a` and `b` overlap, if they do.
pub fn overlap(a: &Path, b: &Path) -> Option<Overlap> {
    let (a, b) = (resolved(a), resolved(b));
    if a == b {
        Some(Overlap::Same)
    } else if a.starts_with(&b) {
        Some(Overlap::Inside)
    } else if b.starts_with(&a) {
        Some(Overlap::Contains)
    } else {
        None
    }
}

/// An error when the output `out` (given as `out_flag`) would land on one
/// of the command's inputs: the same file as an input file, or anywhere
/// inside an input folder. An input inside the output folder is fine (`labels
/// --panoramas OUT/panoramas`). Inputs that do not exist are skipped (their
/// own errors come when they are read).
pub fn refuse_onto_inputs(
    out_flag: &str,
    out: &Path,
    inputs: &[(&str, &Path)],
) -> Result<(), IoError> {
    let at = resolved(out);
    for (flag, input) in inputs {
        let Ok(meta) = std::fs::metadata(input) else {
            continue;
        };
        let inp = resolved(input);
        let hit = if meta.is_dir() {
            at.starts_with(&inp)
        } else {
            at == inp
        };
        if hit {
            let how = if meta.is_dir() && at != inp {
                format!("is inside {flag} {}", input.display())
            } else if meta.is_dir() {
                format!("is the {flag} folder")
            } else {
                format!("is the {flag} input file")
            };
            return Err(IoError::Other {
                path: out.to_path_buf(),
                message: format!(
                    "{out_flag} {how}; alfred-prep never writes onto its inputs: \
                     choose another {out_flag} (nothing was changed)"
                ),
            });
        }
    }
    Ok(())
}

/// `OUT/.state/owned/<table>`: written before a table folder is first put
/// in place, so a later run knows the folder is its own.
fn owned_marker(out: &Path, table: &str) -> PathBuf {
    out.join(STATE_DIR)
        .join("owned")
        .join(table.replace('/', "%2F"))
}

/// Whether an earlier run's manifest lists files under `OUT/<table>/`
/// (outputs of runs from before the ownership markers).
fn listed_in_manifest(out: &Path, table: &str) -> bool {
    let Ok(m) = super::manifest::read(out) else {
        return false;
    };
    let prefix = format!("{table}/");
    m["stages"].as_object().is_some_and(|stages| {
        stages.values().any(|st| {
            st["outputs"].as_array().is_some_and(|o| {
                o.iter()
                    .any(|f| f["path"].as_str().is_some_and(|p| p.starts_with(&prefix)))
            })
        })
    })
}

/// Whether `OUT/<table>/` is a folder alfred-prep wrote (its marker, or an
/// earlier manifest listing files in it).
pub fn owns_table(out: &Path, table: &str) -> bool {
    let dest = out.join(table);
    std::fs::symlink_metadata(&dest).is_ok_and(|m| m.is_dir())
        && (owned_marker(out, table).exists() || listed_in_manifest(out, table))
}

/// Claims `OUT/<table>/` for this stage's commit: a table folder that does
/// not exist yet, or that alfred-prep wrote (its marker, or an earlier
/// manifest listing files in it). Anything else there, a symbolic link
/// included, is an error that names it, and nothing is touched.
pub fn claim_table(out: &Path, table: &str) -> Result<(), IoError> {
    let dest = out.join(table);
    refuse_link(&dest)?;
    let marker = owned_marker(out, table);
    match std::fs::symlink_metadata(&dest) {
        Err(_) => {}
        Ok(m) if m.is_dir() && (marker.exists() || listed_in_manifest(out, table)) => {
            // The folder is replaced whole: a file in it that alfred-prep
            // does not write there (a user's notes) stops the commit.
            if let Some(f) = files_under(&dest)?
                .into_iter()
                .find(|f| !(f.ends_with(".parquet") || f.ends_with(".mcap")))
            {
                return Err(IoError::Other {
                    path: dest.join(&f),
                    message: format!(
                        "was not written by alfred-prep, and {} is replaced whole: move the \
                         file out of it (nothing was changed)",
                        dest.display()
                    ),
                });
            }
        }
        Ok(_) => {
            return Err(IoError::Other {
                path: dest,
                message: format!(
                    "exists and was not written by alfred-prep (no record of it under {}); \
                     move it away or choose another --out: nothing was changed",
                    out.join(STATE_DIR).display()
                ),
            })
        }
    }
    if let Some(parent) = marker.parent() {
        std::fs::create_dir_all(parent).map_err(|e| IoError::file(parent, e))?;
    }
    std::fs::write(&marker, b"").map_err(|e| IoError::file(&marker, e))
}

/// Whether `path` lies inside a table folder alfred-prep owns (an
/// `OUT/<table>/` of some output folder above it): a file a user names as
/// an output there would be lost at that table's next commit, or would
/// replace one of its files.
pub fn inside_owned_table(path: &Path) -> Option<PathBuf> {
    let abs = resolved(path);
    let mut child = abs.as_path();
    while let Some(parent) = child.parent() {
        if let Some(name) = child.file_name() {
            let table = name.to_string_lossy();
            if child != abs && owns_table(parent, &table) {
                return Some(child.to_path_buf());
            }
        }
        child = parent;
    }
    None
}

/// Whether `path` is a file another alfred-prep output claims (the dataset
/// card, eval's metrics: an ownership marker in its folder's `.state/`).
pub fn claimed_file(path: &Path) -> bool {
    let abs = resolved(path);
    match (abs.parent(), abs.file_name()) {
        (Some(dir), Some(name)) => owned_marker(dir, &name.to_string_lossy()).is_file(),
        _ => false,
    }
}

/// Claims the file `OUT/<name>` (the dataset card's): true when it does
/// not exist yet or alfred-prep wrote it (its marker); false when a file of
/// the user's, or a link, is there (the caller leaves it alone).
pub fn claim_file(out: &Path, name: &str) -> Result<bool, IoError> {
    let dest = out.join(name);
    let marker = owned_marker(out, name);
    match std::fs::symlink_metadata(&dest) {
        Err(_) => {}
        Ok(m) if m.is_file() && marker.exists() => return Ok(true),
        Ok(_) => return Ok(false),
    }
    if let Some(parent) = marker.parent() {
        std::fs::create_dir_all(parent).map_err(|e| IoError::file(parent, e))?;
    }
    std::fs::write(&marker, b"").map_err(|e| IoError::file(&marker, e))?;
    Ok(true)
}

/// Every file under `dir`, as `/`-separated paths relative to it, sorted
/// (a link is listed as a file, never followed).
pub fn files_under(dir: &Path) -> Result<Vec<String>, IoError> {
    walk_files(dir, false)
}

/// Every file under `dir` as a sorted relative path, following symbolic
/// links to files and folders (an input tree read through a linked split
/// or task folder is fingerprinted by what the link points at); a link
/// that loops back to a folder already walked is listed, not followed.
pub fn input_files(dir: &Path) -> Result<Vec<String>, IoError> {
    walk_files(dir, true)
}

fn walk_files(dir: &Path, follow_links: bool) -> Result<Vec<String>, IoError> {
    let mut out = Vec::new();
    let mut seen = std::collections::HashSet::new();
    if let Ok(c) = dir.canonicalize() {
        seen.insert(c);
    }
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
            let path = entry.path();
            let descend = if follow_links {
                // metadata() follows links; a dangling link is a file.
                std::fs::metadata(&path).is_ok_and(|m| m.is_dir())
                    && path.canonicalize().is_ok_and(|c| seen.insert(c))
            } else {
                entry
                    .file_type()
                    .map_err(|e| IoError::file(&path, e))?
                    .is_dir()
            };
            if descend {
                stack.push((path, rel));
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

    fn stage_steps(out: &Path, file: &str) -> Result<(), IoError> {
        let s = Staging::new(out, "labels")?;
        std::fs::create_dir_all(s.table_dir("steps")).unwrap();
        std::fs::write(s.table_dir("steps").join(file), file.as_bytes()).unwrap();
        s.commit(&["steps"])
    }

    #[test]
    fn commit_replaces_only_own_tables() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path();
        std::fs::write(out.join("notes.txt"), b"mine").unwrap();
        stage_steps(out, "old.parquet").unwrap();
        // The second run replaces the folder the first one wrote.
        stage_steps(out, "new.parquet").unwrap();
        assert!(!out.join("steps/old.parquet").exists());
        assert_eq!(
            std::fs::read(out.join("steps/new.parquet")).unwrap(),
            b"new.parquet"
        );
        assert_eq!(std::fs::read(out.join("notes.txt")).unwrap(), b"mine");
        assert!(!out.join(".state/tmp/labels").exists());
    }

    #[test]
    fn a_table_folder_alfred_prep_did_not_write_is_left_alone() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path();
        std::fs::create_dir_all(out.join("steps")).unwrap();
        std::fs::write(out.join("steps/thesis.tex"), b"mine").unwrap();
        let e = stage_steps(out, "new.parquet").unwrap_err().to_string();
        assert!(e.contains("not written by alfred-prep"), "{e}");
        assert_eq!(
            std::fs::read(out.join("steps/thesis.tex")).unwrap(),
            b"mine"
        );
        assert!(!out.join("steps/new.parquet").exists());
        // A link where a table goes is refused too, and its target kept.
        let elsewhere = tempfile::tempdir().unwrap();
        std::fs::write(elsewhere.path().join("keep"), b"k").unwrap();
        let out2 = tempfile::tempdir().unwrap();
        std::os::unix::fs::symlink(elsewhere.path(), out2.path().join("steps")).unwrap();
        let e = stage_steps(out2.path(), "new.parquet")
            .unwrap_err()
            .to_string();
        assert!(e.contains("symbolic link"), "{e}");
        assert!(elsewhere.path().join("keep").exists());
    }

    #[test]
    fn state_through_a_link_is_refused() {
        let elsewhere = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(elsewhere.path().join("tmp/labels")).unwrap();
        std::fs::write(elsewhere.path().join("tmp/labels/keep"), b"k").unwrap();
        let out = tempfile::tempdir().unwrap();
        std::os::unix::fs::symlink(elsewhere.path(), out.path().join(STATE_DIR)).unwrap();
        assert!(Staging::new(out.path(), "labels").is_err());
        assert!(elsewhere.path().join("tmp/labels/keep").exists());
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
