//! Every episode of a data tree read once: the episodes by task id and
//! the cells the experts stand on per floor plan (what a navigation unit's
//! walkable grid adds to `layout.npy`, contract §5). `eval` and `navigate`
//! both need the whole tree, whatever splits they score.

use std::collections::{HashMap, HashSet};
use std::path::Path;

use crate::alfred::source::{list_episodes, ordered_map, read_episode};
use crate::alfred::traj::{Episode, Parsed};
use crate::pipeline::StageError;
use crate::replay::replay;

/// Every episode with a plan in the data tree, by task id, and the cells
/// the experts stand on per floor plan.
pub struct EpisodeIndex {
    /// task_id -> (split, episode).
    pub episodes: HashMap<String, (String, Episode)>,
    /// floor plan -> cells stood on by any expert.
    pub expert_cells: HashMap<String, HashSet<(i32, i32)>>,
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
    ordered_map(
        &refs,
        jobs,
        |r| match read_episode(r, cap) {
            Ok(Parsed::Episode(ep)) => {
                let (poses, last) = replay(&ep);
                let cells: HashSet<(i32, i32)> =
                    poses.iter().chain([&last]).map(|p| (p.gx, p.gz)).collect();
                Some((r.split.clone(), *ep, cells))
            }
            _ => None,
        },
        |item| -> Result<(), StageError> {
            pb.inc(1);
            if let Some((split, ep, cells)) = item {
                expert_cells
                    .entry(ep.floor_plan.clone())
                    .or_default()
                    .extend(cells);
                episodes.entry(ep.task_id.clone()).or_insert((split, ep));
            }
            Ok(())
        },
    )?;
    pb.finish_and_clear();
    Ok(EpisodeIndex {
        episodes,
        expert_cells,
    })
}
