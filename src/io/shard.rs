//! Shard `I/N` of a sorted list and the file names of its outputs
//! (`shard-00001-of-00004.part-…`, `expert.shard-00001-of-00004.jsonl`):
//! what a sharded run writes and what reading its files needs. Which
//! episodes a shard takes is `pipeline::shard`.

use std::ops::Range;
use std::path::Path;

/// Shard `index` of `count` (0-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Shard {
    /// This shard, `0..count`.
    pub index: usize,
    /// How many shards the episodes are split into.
    pub count: usize,
}

/// A `--shard` value that is not `I/N` with `0 <= I < N`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("shard '{0}': expected I/N with 0 <= I < N, for example 0/4")]
pub struct BadShard(pub String);

impl Shard {
    /// Parses `I/N` with `0 <= I < N`.
    pub fn parse(s: &str) -> Result<Shard, BadShard> {
        let bad = || BadShard(s.to_string());
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let index: usize = i.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
        if count == 0 || index >= count || count > 99_999 {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }

    /// This shard's part of `0..len` when the stage keeps the items at the
    /// sorted positions `kept`: shard I starts at kept item I*K/N (shard 0
    /// at 0) and ends where shard I+1 starts (the last at `len`), so every
    /// item is in exactly one shard, in order, and each shard holds 1/N of
    /// the kept items (the others go with the kept item after them).
    pub fn range(&self, kept: &[usize], len: usize) -> Range<usize> {
        let k = kept.len();
        let at = |i: usize| -> usize {
            if i == 0 {
                0
            } else if i >= self.count {
                len
            } else {
                let j = (i as u128 * k as u128 / self.count as u128) as usize;
                kept.get(j).copied().unwrap_or(len)
            }
        };
        at(self.index)..at(self.index + 1)
    }

    /// `shard-00001-of-00004`, the tag of this shard's files.
    pub fn suffix(&self) -> String {
        format!("shard-{:05}-of-{:05}", self.index, self.count)
    }

    /// `expert.jsonl` -> `expert.shard-00001-of-00004.jsonl`.
    pub fn file_name(&self, name: &str) -> String {
        match name.rfind('.') {
            Some(dot) if dot > 0 => format!("{}.{}{}", &name[..dot], self.suffix(), &name[dot..]),
            _ => format!("{name}.{}", self.suffix()),
        }
    }

    /// The same path with the shard suffix in its file name.
    pub fn path(&self, path: &Path) -> std::path::PathBuf {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        path.with_file_name(self.file_name(&name))
    }

    /// The shard a file name is tagged with (`shard-00001-of-00004.part-…`
    /// or `expert.shard-00001-of-00004.jsonl`), if any.
    pub fn of_file_name(name: &str) -> Option<Shard> {
        let at = if name.starts_with("shard-") {
            0
        } else {
            name.find(".shard-")? + 1
        };
        let rest = &name[at + "shard-".len()..];
        let (i, rest) = rest.split_once("-of-")?;
        let n = rest.get(..5)?;
        Some(Shard {
            index: i.parse().ok()?,
            count: n.parse().ok()?,
        })
    }
}

impl Shard {
    /// Whether this shard's commit deletes an existing table file: its own
    /// earlier files, and any file that is not a shard of the same count
    /// (an unsharded run's, or a run with another N), which would otherwise
    /// be read twice.
    pub fn replaces(&self, file: &str) -> bool {
        let name = file.rsplit('/').next().unwrap_or(file);
        match Shard::of_file_name(name) {
            Some(s) => s.count != self.count || s.index == self.index,
            None => true,
        }
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}
