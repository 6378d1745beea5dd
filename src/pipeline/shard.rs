//! Sharding: `--shard I/N` gives a run a deterministic 1/N of the episodes
//! — a contiguous range of the sorted episode list, so the union of the N
//! shards in shard order is the unsharded dataset row for row, cut so that
//! each range holds 1/N of the episodes the stage keeps (after `--task`:
//! the paper's subset is one task type, all in one stretch of the list) —
//! and the "first task_id in path order wins" rule every episode stage
//! shares.

use std::collections::HashSet;

#[cfg(test)]
use crate::alfred::source::EpisodeRef;
use crate::alfred::source::{ordered_map_indexed, read_episode, EpisodeSet};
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
///
/// ALFRED names each trial folder after its task_id, so a claim costs a bit
/// of the episode list, not the id: an episode whose task_id is its folder's
/// name, a name no other folder of the list has, sets its bit. Every other
/// claim (an id that is not the folder's name, or a name two folders share)
/// keeps its id, and looks for an earlier folder of that name whose bit is
/// set (by the folder names' hashes, sorted). Memory holds 12 bytes and a
/// bit an episode (a set of the ids held about 50 bytes), and the ids of
/// the odd ones.
#[derive(Debug)]
pub struct FirstWins {
    /// Per episode of the list: it claimed its own folder's name.
    own: Vec<u64>,
    /// The hash of each episode's folder name and its index, sorted.
    names: Vec<(u64, u32)>,
    /// Folder names more than one episode of the list has.
    shared: HashSet<String>,
    /// The ids claimed otherwise.
    other: HashSet<String>,
}

impl FirstWins {
    /// The rule over the episodes of `all`, none claimed yet.
    pub fn new(all: &(impl EpisodeSet + ?Sized)) -> Self {
        // A hash two names have is compared by name.
        let mut names: Vec<(u64, u32)> = (0..all.count())
            .map(|i| (name_hash(&all.episode(i).trial), index(i)))
            .collect();
        names.sort_unstable();
        let mut shared = HashSet::new();
        for run in names.chunk_by(|a, b| a.0 == b.0).filter(|r| r.len() > 1) {
            let mut names: Vec<String> = run
                .iter()
                .map(|&(_, i)| all.episode(i as usize).trial)
                .collect();
            names.sort_unstable();
            for pair in names.windows(2).filter(|w| w[0] == w[1]) {
                shared.insert(pair[0].clone());
            }
        }
        FirstWins {
            own: vec![0; all.count().div_ceil(64)],
            names,
            shared,
            other: HashSet::new(),
        }
    }

    /// Episode `i` of `all` claims `task_id`; the rejection when an earlier
    /// episode holds it. Episodes claim in path order.
    pub fn claim(
        &mut self,
        all: &(impl EpisodeSet + ?Sized),
        i: usize,
        task_id: &str,
    ) -> Result<(), Rejection> {
        let duplicate = || Rejection {
            reason: Reason::DuplicateTaskId,
            detail: format!("task_id {task_id} was already read from an earlier episode"),
        };
        if self.other.contains(task_id) {
            return Err(duplicate());
        }
        let own = all.trial(i) == task_id && !self.shared.contains(task_id);
        if own {
            self.own[i / 64] |= 1 << (i % 64);
            return Ok(());
        }
        // An earlier episode of a folder named `task_id` that claimed it
        // (only one folder has that name, or it would be shared).
        let h = name_hash(task_id);
        let from = self.names.partition_point(|&(x, _)| x < h);
        let claimed = self.names[from..]
            .iter()
            .take_while(|&&(x, _)| x == h)
            .map(|&(_, j)| j as usize)
            .filter(|&j| j < i && self.own[j / 64] >> (j % 64) & 1 == 1)
            .any(|j| all.trial(j) == task_id);
        if claimed {
            return Err(duplicate());
        }
        self.other.insert(task_id.to_string());
        Ok(())
    }
}

/// The hash of a folder name (any fixed hash: equal names, equal hashes).
fn name_hash(name: &str) -> u64 {
    use std::hash::{BuildHasher, BuildHasherDefault, DefaultHasher};
    BuildHasherDefault::<DefaultHasher>::default().hash_one(name)
}

/// An episode's index as the rule stores it.
fn index(i: usize) -> u32 {
    u32::try_from(i).expect("fewer than 4 billion episodes")
}

/// The episodes a (possibly sharded) stage processes, and the task_ids the
/// episodes before them claim. A shard reads (validates) every episode file
/// once to learn which ones the stage keeps (`keeps` on a valid episode with
/// a plan) and the task ids before its range, so its range is balanced and a
/// duplicate whose first copy lies in an earlier shard is rejected exactly as
/// in an unsharded run.
pub fn select(
    all: &(impl EpisodeSet + ?Sized),
    shard: Option<Shard>,
    jobs: usize,
    cap: u64,
    keeps: &(dyn Fn(&Parsed) -> bool + Sync),
) -> (std::ops::Range<usize>, FirstWins) {
    let Some(shard) = shard else {
        return (0..all.count(), FirstWins::new(all));
    };
    let mut info: Vec<Option<(String, bool)>> = Vec::with_capacity(all.count());
    let _ = ordered_map_indexed(
        all.count(),
        jobs,
        64,
        |i| {
            read_episode(&all.episode(i), cap)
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
    let range = shard.range(&kept, all.count());
    let mut first = FirstWins::new(all);
    for (j, x) in info[..range.start].iter().enumerate() {
        if let Some((id, _)) = x {
            let _ = first.claim(all, j, id);
        }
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
        let episode = |trial: &str| EpisodeRef {
            split: "train".into(),
            trial: trial.into(),
            path: format!("train/t/{trial}/traj_data.json").into(),
        };
        // Folders a, b, c, d, b (a name two folders share), e, f.
        let all: Vec<EpisodeRef> = ["a", "b", "c", "d", "b", "e", "f"].map(episode).to_vec();
        let mut f = FirstWins::new(&all);
        let mut claim = |i: usize, id: &str| f.claim(&all, i, id).map_err(|e| e.reason);
        assert_eq!(claim(0, "a"), Ok(()));
        // Folder b claims its name, shared with the folder at 4.
        assert_eq!(claim(1, "b"), Ok(()));
        // Folder c claims a's id, which a holds as its own.
        assert_eq!(claim(2, "a"), Err(Reason::DuplicateTaskId));
        // Folder d claims e's id before e does: e is then the duplicate.
        assert_eq!(claim(3, "e"), Ok(()));
        assert_eq!(claim(4, "b"), Err(Reason::DuplicateTaskId));
        assert_eq!(claim(5, "e"), Err(Reason::DuplicateTaskId));
        assert_eq!(claim(6, "f"), Ok(()));
        // Every id the rule holds, as a set of strings would.
        let mut set = HashSet::new();
        let mut f = FirstWins::new(&all);
        for (i, id) in ["x", "b", "x", "c", "b", "a", "a"].iter().enumerate() {
            assert_eq!(f.claim(&all, i, id).is_ok(), set.insert(*id), "{i} {id}");
        }
    }
}
