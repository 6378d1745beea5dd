//! Sharding: `--shard I/N` gives a run a deterministic 1/N of the episodes
//! — a contiguous range of the sorted episode list, so the union of the N
//! shards in shard order is the unsharded dataset row for row, cut so that
//! each range holds 1/N of the episodes the stage keeps (after `--task`:
//! the paper's subset is one task type, all in one stretch of the list) —
//! and the "first task_id in path order wins" rule every episode stage
//! shares.

use std::collections::HashSet;

use crate::alfred::source::{ordered_map, read_episode, EpisodeRef};
use crate::alfred::traj::{Parsed, Reason, Rejection};

pub use crate::io::shard::Shard;

/// The staging folder name of a stage run: `labels`, or
/// `labels.shard-00001-of-00004`, so shards sharing an output root never
/// touch each other's temporary files.
pub fn stage_dir(stage: &str, shard: Option<Shard>) -> String {
    match shard {
        Some(s) => format!("{stage}.{}", s.suffix()),
        None => stage.to_string(),
    }
}

/// The "first episode of a task_id in path order wins" rule (contract §1): an
/// episode claims its task_id when its file is valid (whatever happens to it
/// afterwards: filtered, no plan, bad layout); a later valid episode with the
/// same task_id is `duplicate_task_id`.
#[derive(Debug, Default)]
pub struct FirstWins {
    seen: HashSet<String>,
}

impl FirstWins {
    /// Claims `task_id`; the rejection when an earlier episode holds it.
    pub fn claim(&mut self, task_id: &str) -> Result<(), Rejection> {
        if self.seen.insert(task_id.to_string()) {
            Ok(())
        } else {
            Err(Rejection {
                reason: Reason::DuplicateTaskId,
                detail: format!("task_id {task_id} was already read from an earlier episode"),
            })
        }
    }
}

/// The episodes a (possibly sharded) stage processes, and the task_ids the
/// episodes before them claim. A shard reads (validates) every episode file
/// once to learn which ones the stage keeps (`keeps` on a valid episode with
/// a plan) and the task ids before its range, so its range is balanced and a
/// duplicate whose first copy lies in an earlier shard is rejected exactly as
/// in an unsharded run.
pub fn select(
    all: &[EpisodeRef],
    shard: Option<Shard>,
    jobs: usize,
    cap: u64,
    keeps: &(dyn Fn(&Parsed) -> bool + Sync),
) -> (std::ops::Range<usize>, FirstWins) {
    let Some(shard) = shard else {
        return (0..all.len(), FirstWins::default());
    };
    let mut info: Vec<Option<(String, bool)>> = Vec::with_capacity(all.len());
    let _ = ordered_map(
        all,
        jobs,
        |r| {
            read_episode(r, cap)
                .ok()
                .map(|p| (p.task_id().to_string(), keeps(&p)))
        },
        |x| -> Result<(), ()> {
            info.push(x);
            Ok(())
        },
    );
    let kept: Vec<usize> = info
        .iter()
        .enumerate()
        .filter(|(_, x)| matches!(x, Some((_, true))))
        .map(|(i, _)| i)
        .collect();
    let range = shard.range(&kept, all.len());
    let mut first = FirstWins::default();
    for (id, _) in info[..range.start].iter().flatten() {
        let _ = first.claim(id);
    }
    (range, first)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_cover_every_episode_once_in_order_balanced_by_kept_ones() {
        for len in [0usize, 1, 2, 3, 7, 100, 7726] {
            // All kept, none, every third, one stretch in the middle.
            let patterns: Vec<Vec<usize>> = vec![
                (0..len).collect(),
                vec![],
                (0..len).step_by(3).collect(),
                (len / 3..len / 2).collect(),
            ];
            for kept in &patterns {
                for n in 1..=9 {
                    let mut next = 0;
                    for i in 0..n {
                        let r = Shard { index: i, count: n }.range(kept, len);
                        assert_eq!(r.start, next, "len {len} n {n} i {i}");
                        let mine = kept.iter().filter(|k| r.contains(k)).count();
                        assert!(mine <= kept.len().div_ceil(n), "len {len} n {n} i {i}");
                        next = r.end;
                    }
                    assert_eq!(next, len);
                }
            }
        }
        // Kept items in one stretch: the shards split that stretch.
        let kept: Vec<usize> = (40..60).collect();
        let r: Vec<_> = (0..4)
            .map(|i| Shard { index: i, count: 4 }.range(&kept, 100))
            .collect();
        assert_eq!(r, [0..45, 45..50, 50..55, 55..100]);
    }

    #[test]
    fn parses_and_names() {
        let s = Shard::parse("1/4").unwrap();
        assert_eq!(s, Shard { index: 1, count: 4 });
        assert_eq!(s.to_string(), "1/4");
        for bad in ["4/4", "1", "-1/4", "1/0", "a/b", ""] {
            assert!(Shard::parse(bad).is_err(), "{bad}");
        }
        assert_eq!(
            s.file_name("expert.jsonl"),
            "expert.shard-00001-of-00004.jsonl"
        );
        assert_eq!(s.file_name("rollouts"), "rollouts.shard-00001-of-00004");
        let name = format!("{}.part-00000-of-00002.parquet", s.suffix());
        assert_eq!(
            Shard::of_file_name("expert.shard-00001-of-00004.jsonl"),
            Some(s)
        );
        assert_eq!(Shard::of_file_name(&name), Some(s));
        assert_eq!(Shard::of_file_name("part-00000-of-00002.parquet"), None);
    }

    #[test]
    fn first_task_id_wins() {
        let mut f = FirstWins::default();
        assert!(f.claim("a").is_ok());
        assert!(f.claim("b").is_ok());
        let e = f.claim("a").unwrap_err();
        assert_eq!(e.reason, Reason::DuplicateTaskId);
    }
}
