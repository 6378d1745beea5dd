//! One writer per output folder (contract §7) and the temporary files of stage
//! runs under `OUT/.state/tmp/`.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::io::outdir::{refuse_link, STATE_DIR};
use crate::io::shard::Shard;

/// How the stages of a run are split.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Mode {
    /// Every stage over every episode.
    Whole,
    /// The episode stages over one shard; the whole-dataset stages wait.
    Shard(Shard),
    /// The episode stages merged from N completed shards; then the rest.
    Merge(usize),
}

/// The temporary folder of one stage run.
pub fn state_tmp(out: &Path, stage: &str, qualifier: Option<&str>) -> PathBuf {
    let name = match qualifier {
        Some(q) => format!("{stage}.{q}-files"),
        None => format!("{stage}-files"),
    };
    out.join(STATE_DIR).join("tmp").join(name)
}

/// Removes what killed runs of this mode left in `.state/tmp/`: a shard
/// clears only its own files (the other shards may be running), a whole or
/// merge run everything but the shards'.
pub fn clear_leftovers(out: &Path, mode: Mode) -> anyhow::Result<()> {
    let dir = out.join(STATE_DIR).join("tmp");
    refuse_link(&out.join(STATE_DIR))?;
    refuse_link(&dir)?;
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Ok(());
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let mine = match mode {
            Mode::Shard(s) => name.contains(&s.suffix()),
            _ => !name.contains(".shard-"),
        };
        if mine {
            let p = e.path();
            // A link is removed as a link, never followed.
            let is_dir = std::fs::symlink_metadata(&p).is_ok_and(|m| m.is_dir());
            let r = if is_dir {
                std::fs::remove_dir_all(&p)
            } else {
                std::fs::remove_file(&p)
            };
            r.with_context(|| format!("cannot remove {}", p.display()))?;
        }
    }
    Ok(())
}

/// Takes the output folder for one writer (contract §7, "one writer per
/// output"): `${out}/.state/lock` exclusively for a whole run, a merge and
/// every direct command; shards of one run share it (they write disjoint
/// files), but never with shards of another count, and each shard runs
/// once (`lock.shard-I-of-N`). The locks die with the process.
pub fn lock_output(out: &Path, shard: Option<Shard>) -> anyhow::Result<Vec<std::fs::File>> {
    let dir = out.join(STATE_DIR);
    refuse_link(&dir)?;
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let open = |name: &str| -> anyhow::Result<std::fs::File> {
        let path = dir.join(name);
        std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .with_context(|| format!("cannot open {}", path.display()))
    };
    let busy = |what: String| {
        anyhow::anyhow!(
            "another alfred-prep run is writing {} ({what}); wait for it or stop it",
            out.display()
        )
    };
    let held = |r: Result<(), std::fs::TryLockError>, what: &dyn Fn() -> String| match r {
        Ok(()) => Ok(()),
        Err(std::fs::TryLockError::WouldBlock) => Err(busy(what())),
        Err(std::fs::TryLockError::Error(e)) => Err(anyhow::Error::new(e).context("cannot lock")),
    };
    let main = open("lock")?;
    let Some(s) = shard else {
        held(main.try_lock(), &|| "it holds .state/lock".into())?;
        return Ok(vec![main]);
    };
    held(main.try_lock_shared(), &|| {
        "a whole run, a merge or a direct command holds .state/lock".into()
    })?;
    let count_name = format!("lock.of-{:05}", s.count);
    let count = open(&count_name)?;
    held(count.try_lock_shared(), &|| {
        format!("it holds .state/{count_name}")
    })?;
    // Shards of another count would cut the episodes differently.
    let mut others: Vec<String> = std::fs::read_dir(&dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("lock.of-") && *n != count_name)
        .collect();
    others.sort();
    for other in others {
        let f = open(&other)?;
        held(f.try_lock(), &|| {
            format!("shards of another count hold .state/{other}")
        })?;
    }
    let mine_name = format!("lock.{}", s.suffix());
    let mine = open(&mine_name)?;
    held(mine.try_lock(), &|| {
        format!("shard {s} holds .state/{mine_name}")
    })?;
    Ok(vec![main, count, mine])
}
