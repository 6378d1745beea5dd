//! Every episode of a data tree read once: where each task id's file is
//! and the cells the experts stand on per floor plan (what a navigation
//! unit's walkable grid adds to `layout.npy`, contract §5). `eval` and
//! `navigate` both need the whole tree, whatever splits they score; they
//! keep what they need of it, not the episodes (a file a rollout names is
//! read again when it is scored).

use std::collections::{HashMap, HashSet, VecDeque};
use std::path::Path;
use std::sync::Arc;

use crate::alfred::source::{list_episodes, ordered_map_indexed, read_episode, EpisodeRef};
use crate::alfred::traj::{Episode, Parsed};
use crate::pipeline::StageError;
use crate::replay::replay;

/// Where every episode with a plan in the data tree is, by task id, and
/// the cells the experts stand on per floor plan.
pub struct EpisodeIndex {
    /// task_id -> its number (in the order the tree lists them) and its
    /// file (the first of a task_id wins).
    pub episodes: HashMap<String, (usize, EpisodeRef)>,
    /// floor plan -> cells stood on by any expert.
    pub expert_cells: HashMap<String, HashSet<(i32, i32)>>,
    cap: u64,
    /// The last episodes read again (rollouts name an episode many times
    /// in a row).
    recent: VecDeque<(String, Arc<Episode>)>,
}

/// What [`EpisodeIndex::episode`] finds: the split, the episode and its
/// number in the index.
pub type Found = (String, Arc<Episode>, usize);

/// Episodes [`EpisodeIndex::episode`] keeps at hand.
const RECENT: usize = 16;

/// Why an indexed episode could not be read again.
#[derive(Debug, thiserror::Error)]
#[error("{}: {detail} (it was a valid episode when this run indexed the tree)", path.display())]
pub struct Changed {
    /// The file.
    pub path: std::path::PathBuf,
    /// What is wrong now.
    pub detail: String,
}

impl EpisodeIndex {
    /// Whether the tree has an episode with this task id.
    pub fn contains(&self, task_id: &str) -> bool {
        self.episodes.contains_key(task_id)
    }

    /// The episodes indexed.
    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    /// Whether no episode was indexed.
    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    /// The split, the episode and the episode's number (`0..len()`) of a
    /// task id (`None` when the tree has none), read again from its file;
    /// an error when the file no longer holds it.
    pub fn episode(&mut self, task_id: &str) -> Option<Result<Found, Changed>> {
        let (n, r) = self.episodes.get(task_id)?;
        if let Some((_, ep)) = self.recent.iter().find(|(id, _)| id == task_id) {
            return Some(Ok((r.split.clone(), Arc::clone(ep), *n)));
        }
        let changed = |detail: String| Changed {
            path: r.path.clone(),
            detail,
        };
        let ep = match read_episode(r, self.cap) {
            Ok(Parsed::Episode(ep)) if ep.task_id == task_id => Arc::new(*ep),
            Ok(Parsed::Episode(ep)) => {
                return Some(Err(changed(format!("now holds task_id {}", ep.task_id))))
            }
            Ok(Parsed::NoPlan { .. }) => return Some(Err(changed("now has no plan".into()))),
            Err(e) => return Some(Err(changed(format!("{}: {}", e.reason.as_str(), e.detail)))),
        };
        if self.recent.len() == RECENT {
            self.recent.pop_front();
        }
        self.recent
            .push_back((task_id.to_string(), Arc::clone(&ep)));
        Some(Ok((r.split.clone(), ep, *n)))
    }
}

/// Reads every episode of `data` (all splits): the first of a task_id wins.
pub fn index_episodes(
    data: &Path,
    cap: u64,
    jobs: usize,
    progress: bool,
) -> Result<EpisodeIndex, StageError> {
    let refs = list_episodes(data, None)?;
    let pb = crate::pipeline::progress::bar(refs.len() as u64, "episodes", progress);
    let mut episodes = HashMap::new();
    let mut expert_cells: HashMap<String, HashSet<(i32, i32)>> = HashMap::new();
    let mut at = 0usize;
    ordered_map_indexed(
        refs.len(),
        jobs,
        64,
        |i| match read_episode(&refs.get(i), cap) {
            Ok(Parsed::Episode(ep)) => {
                let (poses, last) = replay(&ep);
                let cells: HashSet<(i32, i32)> =
                    poses.iter().chain([&last]).map(|p| (p.gx, p.gz)).collect();
                Some((ep.task_id, ep.floor_plan, cells))
            }
            _ => None,
        },
        |item| -> Result<(), StageError> {
            pb.inc(1);
            let r = refs.get(at);
            at += 1;
            if let Some((task_id, floor_plan, cells)) = item {
                expert_cells.entry(floor_plan).or_default().extend(cells);
                let n = episodes.len();
                episodes.entry(task_id).or_insert_with(|| (n, r));
            }
            Ok(())
        },
    )?;
    pb.finish_and_clear();
    Ok(EpisodeIndex {
        episodes,
        expert_cells,
        cap,
        recent: VecDeque::new(),
    })
}
