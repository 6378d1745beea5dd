//! Navigation without a simulator (contract §5): the walkable grid an
//! agent moves on, ALFRED's shortest-path success criterion as a lazily
//! grown distance field per (floor plan, target), and the replay of one
//! navigation unit.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashSet};

use crate::alfred::layout::Layout;
use crate::alfred::traj::GridGoal;
use crate::geometry::{Action, Pose};

pub mod policy;

/// ALFRED's SCENE_PADDING x 2: the graph spans the layout's box plus this.
pub const PADDING: i32 = 30;
/// ALFRED's `min_reach_distance`: success when fewer actions remain.
pub const MIN_REACH: u32 = 3;
/// Failed actions that end a unit.
pub const MAX_FAILS: u32 = 10;
/// Actions after which a unit ends.
pub const MAX_STEPS: usize = 1000;

// Edge weights, scaled by 10^4 so that path costs are exact integers:
// rotation 1, move into a reachable cell 1 + 1e-4, into any other 1e5; a
// path is cut at its first edge of weight >= 10.
const ROTATE: u64 = 10_000;
const MOVE: u64 = 10_001;
const HEAVY: u64 = 1_000_000_000;
const CUT: u64 = 100_000;

fn step(dir: usize) -> (i32, i32) {
    [(0, 1), (1, 0), (0, -1), (-1, 0)][dir]
}

/// The cost-to-target of every pose of ALFRED's navigation graph, grown
/// on demand (reverse Dijkstra from the target, stopped as soon as the
/// asked pose is settled), with the number of actions ALFRED counts: the
/// edges of a minimum-cost path before its first heavy edge (the smallest
/// such count over all minimum-cost paths).
pub struct DistanceField<'a> {
    layout: &'a Layout,
    x0: i32,
    z0: i32,
    w: i32,
    h: i32,
    target: Option<usize>,
    dist: Vec<u64>,
    count: Vec<u32>,
    settled: Vec<bool>,
    heap: BinaryHeap<Reverse<(u64, u32)>>,
}

impl<'a> DistanceField<'a> {
    /// A field towards `(gx, gz, dir)` on a floor plan's layout graph.
    pub fn new(layout: &'a Layout, target: (i32, i32, i32)) -> Self {
        let (minx, minz, maxx, maxz) = layout.bbox;
        let (x0, z0) = (minx - PADDING, minz - PADDING);
        let (w, h) = (maxx - minx + 1 + 2 * PADDING, maxz - minz + 1 + 2 * PADDING);
        let n = (w * h * 4) as usize;
        let mut f = DistanceField {
            layout,
            x0,
            z0,
            w,
            h,
            target: None,
            dist: vec![u64::MAX; n],
            count: vec![u32::MAX; n],
            settled: vec![false; n],
            heap: BinaryHeap::new(),
        };
        if let Some(t) = f.index(target.0, target.1, target.2) {
            f.target = Some(t);
            f.dist[t] = 0;
            f.count[t] = 0;
            f.heap.push(Reverse((0, t as u32)));
        }
        f
    }

    fn index(&self, gx: i32, gz: i32, dir: i32) -> Option<usize> {
        let (x, z) = (gx - self.x0, gz - self.z0);
        if x < 0 || z < 0 || x >= self.w || z >= self.h || !(0..4).contains(&dir) {
            return None;
        }
        Some(((z * self.w + x) * 4 + dir) as usize)
    }

    fn coords(&self, i: usize) -> (i32, i32, usize) {
        let dir = i % 4;
        let cell = (i / 4) as i32;
        (cell % self.w + self.x0, cell / self.w + self.z0, dir)
    }

    fn relax(&mut self, from: usize, m: usize, w: u64) {
        let nd = self.dist[m] + w;
        let cand = if w >= CUT { 0 } else { self.count[m] + 1 };
        if nd < self.dist[from] {
            self.dist[from] = nd;
            self.count[from] = cand;
            self.heap.push(Reverse((nd, from as u32)));
        } else if nd == self.dist[from] && cand < self.count[from] {
            self.count[from] = cand;
        }
    }

    /// Settles nodes until `node` is final.
    fn settle(&mut self, node: usize) {
        while !self.settled[node] {
            let Some(Reverse((d, m))) = self.heap.pop() else {
                return;
            };
            let m = m as usize;
            if self.settled[m] || d != self.dist[m] {
                continue;
            }
            self.settled[m] = true;
            let (gx, gz, dir) = self.coords(m);
            // Forward edges into m: the two rotations that end facing `dir`,
            // and a move from the cell behind m (weighted by m's cell).
            for from_dir in [(dir + 1) % 4, (dir + 3) % 4] {
                let from = self.index(gx, gz, from_dir as i32).expect("same cell");
                if !self.settled[from] {
                    self.relax(from, m, ROTATE);
                }
            }
            let (dx, dz) = step(dir);
            if let Some(from) = self.index(gx - dx, gz - dz, dir as i32) {
                if !self.settled[from] {
                    let w = if self.layout.cells.contains(&(gx, gz)) {
                        MOVE
                    } else {
                        HEAVY
                    };
                    self.relax(from, m, w);
                }
            }
        }
    }

    /// The number of actions ALFRED's shortest path from `pose` to the
    /// target counts (moves and turns before the cut, plus looks to reach
    /// `goal_horizon`), or `None` when the pose is outside the graph.
    pub fn actions(&mut self, pose: &Pose, goal_horizon: i32) -> Option<u32> {
        self.target?;
        let node = self.index(pose.gx, pose.gz, pose.dir())?;
        self.settle(node);
        if !self.settled[node] {
            return None;
        }
        Some(self.count[node] + (pose.horizon - goal_horizon).unsigned_abs() / 15)
    }

    /// ALFRED's success test: fewer than [`MIN_REACH`] actions remain.
    pub fn reached(&mut self, pose: &Pose, goal_horizon: i32) -> bool {
        self.actions(pose, goal_horizon)
            .is_some_and(|n| n < MIN_REACH)
    }
}

/// How a navigation unit went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NavOutcome {
    /// Reached the target by ALFRED's criterion.
    pub success: bool,
    /// Actions executed up to and including the success step (1 for an
    /// immediate-stop success); all executed actions for a failure.
    pub pl: u32,
    /// Failed actions.
    pub fails: u32,
}

/// One navigation unit as it is walked, action by action: the pose on the
/// walkable grid, the failed and executed actions, and ALFRED's success
/// test after every navigation action (failed ones included). Interaction
/// actions fail and leave the pose; the tenth failure or the 1000th action
/// ends the unit. `eval` replays stored actions through it and `navigate`
/// steps it while the agent acts, so both judge a unit alike.
pub struct Walker<'w> {
    /// Where the agent stands.
    pub pose: Pose,
    walkable: &'w HashSet<(i32, i32)>,
    goal: GridGoal,
    fails: u32,
    executed: u32,
}

/// What one action did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Step {
    /// The action succeeded (a move into a walkable cell, a turn, a look
    /// within [-30, 60]).
    pub ok: bool,
    /// The unit ended with this action.
    pub end: Option<NavOutcome>,
}

impl<'w> Walker<'w> {
    /// A unit starting at `start` towards `goal`.
    pub fn new(start: Pose, walkable: &'w HashSet<(i32, i32)>, goal: GridGoal) -> Self {
        Walker {
            pose: start,
            walkable,
            goal,
            fails: 0,
            executed: 0,
        }
    }

    /// Actions executed so far (failed ones included).
    pub fn executed(&self) -> u32 {
        self.executed
    }

    /// Applies one action.
    pub fn act(&mut self, a: Action, field: &mut DistanceField) -> Step {
        self.executed += 1;
        let next = match a {
            Action::MoveAhead => Action::MoveAhead
                .apply(self.pose)
                .filter(|p| self.walkable.contains(&(p.gx, p.gz))),
            a if a.is_navigation() => a.apply(self.pose),
            _ => None,
        };
        let ok = next.is_some();
        match next {
            Some(p) => self.pose = p,
            None => {
                self.fails += 1;
                if self.fails >= MAX_FAILS {
                    return Step {
                        ok,
                        end: Some(self.outcome(false)),
                    };
                }
            }
        }
        let end = if a.is_navigation() && field.reached(&self.pose, self.goal.horizon) {
            Some(self.outcome(true))
        } else if self.executed as usize >= MAX_STEPS {
            Some(self.outcome(false))
        } else {
            None
        };
        Step { ok, end }
    }

    fn outcome(&self, success: bool) -> NavOutcome {
        NavOutcome {
            success,
            pl: self.executed,
            fails: self.fails,
        }
    }

    /// The outcome of a unit that stops here (`<<stop>>`, or its actions
    /// ran out): a failure, but for an immediate stop on the episode's
    /// first subgoal, which is scored at its start pose.
    pub fn stop(&self, first_subgoal: bool, field: &mut DistanceField) -> NavOutcome {
        if self.executed == 0 {
            let success = first_subgoal && field.reached(&self.pose, self.goal.horizon);
            return NavOutcome {
                success,
                pl: u32::from(success),
                fails: 0,
            };
        }
        self.outcome(false)
    }
}

/// Replays a unit's actions from `start` on the walkable grid ([`Walker`]):
/// the outcome and the poses visited (entry t before action t, the last
/// where the unit ended). With no actions, only the episode's first
/// subgoal is scored, at its start pose.
pub fn replay_nav_unit(
    start: Pose,
    actions: &[Action],
    first_subgoal: bool,
    walkable: &HashSet<(i32, i32)>,
    field: &mut DistanceField,
    goal: &GridGoal,
) -> (NavOutcome, Vec<Pose>) {
    let mut w = Walker::new(start, walkable, *goal);
    let mut poses = vec![start];
    for &a in actions {
        let step = w.act(a, field);
        poses.push(w.pose);
        if let Some(end) = step.end {
            return (end, poses);
        }
    }
    (w.stop(first_subgoal, field), poses)
}

/// The walkable grid of one floor plan: `layout.npy`, plus every cell an
/// expert stands on in the data tree, plus any `--grid` cells.
pub fn walkable(
    layout: &Layout,
    extra: impl IntoIterator<Item = (i32, i32)>,
) -> HashSet<(i32, i32)> {
    let mut cells = layout.cells.clone();
    cells.extend(extra);
    cells
}

/// Extra walkable cells per floor plan (a `--grid FILE`).
pub type ExtraCells = std::collections::HashMap<String, Vec<(i32, i32)>>;

/// Why a `--grid` file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum GridError {
    /// It cannot be read (or is larger than the cap).
    #[error("{}: {source}", path.display())]
    Read {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        source: crate::alfred::source::ReadError,
    },
    /// It is not the expected JSON.
    #[error("{}: expected {{\"FloorPlanN\": [[gx, gz], ...]}}: {source}", path.display())]
    Json {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        source: serde_json::Error,
    },
}

/// Reads a `--grid` file (JSON `{"FloorPlan8": [[gx, gz], ...], ...}`) of
/// at most `cap` bytes.
pub fn read_grid(path: &std::path::Path, cap: u64) -> Result<ExtraCells, GridError> {
    let parsed = crate::alfred::source::with_file_bytes(path, cap, |b| {
        serde_json::from_slice::<std::collections::HashMap<String, Vec<[i32; 2]>>>(b)
    })
    .map_err(|source| GridError::Read {
        path: path.to_path_buf(),
        source,
    })?
    .map_err(|source| GridError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(parsed
        .into_iter()
        .map(|(k, cells)| (k, cells.into_iter().map(|[x, z]| (x, z)).collect()))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A layout from a drawing: `.` reachable, `#` not; row 0 is the
    /// northernmost (largest z), column 0 is x = 0.
    fn drawn(rows: &[&str]) -> Layout {
        let n = rows.len() as i32;
        let mut cells = HashSet::new();
        for (r, row) in rows.iter().enumerate() {
            for (c, ch) in row.chars().enumerate() {
                if ch == '.' {
                    cells.insert((c as i32, n - 1 - r as i32));
                }
            }
        }
        let pts: Vec<(f64, f64)> = cells
            .iter()
            .map(|&(x, z)| (x as f64 * 0.25, z as f64 * 0.25))
            .collect();
        Layout::from_points(&pts).unwrap()
    }

    fn pose(gx: i32, gz: i32, rotation: i32, horizon: i32) -> Pose {
        Pose {
            gx,
            gz,
            rotation,
            horizon,
        }
    }

    #[test]
    fn straight_corridor_counts_moves_turns_and_looks() {
        // z = 0 row of five reachable cells; target at x = 4 facing east.
        let l = drawn(&["....."]);
        let mut f = DistanceField::new(&l, (4, 0, 1));
        assert_eq!(f.actions(&pose(4, 0, 90, 30), 30), Some(0));
        assert_eq!(f.actions(&pose(3, 0, 90, 30), 30), Some(1));
        // Facing north at x = 3: one turn right, one move.
        assert_eq!(f.actions(&pose(3, 0, 0, 30), 30), Some(2));
        // Facing west at x = 3: two turns and a move (the cheaper order).
        assert_eq!(f.actions(&pose(3, 0, 270, 30), 30), Some(3));
        assert_eq!(f.actions(&pose(0, 0, 90, 30), 30), Some(4));
        // Looks count |dh| / 15: from 0 to 30 is two more.
        assert_eq!(f.actions(&pose(3, 0, 90, 0), 30), Some(3));
        assert!(f.reached(&pose(3, 0, 0, 30), 30));
        assert!(f.reached(&pose(2, 0, 90, 30), 30));
        assert!(!f.reached(&pose(1, 0, 90, 30), 30));
        // Outside the padded box: no path, never success.
        assert_eq!(f.actions(&pose(100, 0, 90, 30), 30), None);
    }

    #[test]
    fn a_missing_cell_cuts_the_path() {
        // The corridor has a hole at x = 2: the shortest path must step into
        // it (cost 1e5), so ALFRED counts only the actions before that edge.
        let l = drawn(&["..#.."]);
        let mut f = DistanceField::new(&l, (4, 0, 1));
        // From x = 1 facing east the first edge enters the hole: 0 actions.
        assert_eq!(f.actions(&pose(1, 0, 90, 30), 30), Some(0));
        // From x = 0 facing east: one move, then the heavy edge.
        assert_eq!(f.actions(&pose(0, 0, 90, 30), 30), Some(1));
        // Beyond the hole, the ordinary count.
        assert_eq!(f.actions(&pose(3, 0, 90, 30), 30), Some(1));
    }

    #[test]
    fn detours_around_walls() {
        // A wall between start and target forces a detour through row 1.
        let l = drawn(&["...", ".#.", "..."]);
        // Target: (2, 1) facing north; start (0, 1) facing north.
        let mut f = DistanceField::new(&l, (2, 1, 0));
        // Up one, right, right two, right... : north, turn right, two moves,
        // turn right, one move south? No: the cheapest is N, R, E, E, R, S,
        // then two turns to face north = 1+1+2+1+1+2 = 8 vs the southern way.
        // Both ways are symmetric; the count is the same.
        assert_eq!(f.actions(&pose(0, 1, 0, 30), 30), Some(8));
    }

    #[test]
    fn unit_replay_rules() {
        use Action::*;
        let l = drawn(&["....."]);
        let walk = walkable(&l, []);
        let goal = GridGoal {
            gx: 4,
            gz: 0,
            dir: 1,
            horizon: 30,
        };
        let start = pose(0, 0, 90, 30);
        let run = |actions: &[Action], first: bool| {
            let mut f = DistanceField::new(&l, (4, 0, 1));
            replay_nav_unit(start, actions, first, &walk, &mut f, &goal).0
        };
        // Two moves leave two actions: success at step 2.
        assert_eq!(
            run(&[MoveAhead, MoveAhead, MoveAhead], false),
            NavOutcome {
                success: true,
                pl: 2,
                fails: 0
            }
        );
        // Moving north leaves the grid: every move fails; ten failures end it.
        let blocked = [
            RotateLeft, MoveAhead, MoveAhead, MoveAhead, MoveAhead, MoveAhead, MoveAhead,
            MoveAhead, MoveAhead, MoveAhead, MoveAhead, MoveAhead,
        ];
        assert_eq!(
            run(&blocked, false),
            NavOutcome {
                success: false,
                pl: 11,
                fails: 10
            }
        );
        // An interaction action fails and is never a success step.
        assert_eq!(
            run(&[MoveAhead, PickupObject, MoveAhead], false),
            NavOutcome {
                success: true,
                pl: 3,
                fails: 1
            }
        );
        // Immediate stop: scored at the start only for the first subgoal.
        let near = pose(3, 0, 90, 30);
        let mut f = DistanceField::new(&l, (4, 0, 1));
        assert!(
            replay_nav_unit(near, &[], true, &walk, &mut f, &goal)
                .0
                .success
        );
        assert_eq!(
            replay_nav_unit(near, &[], true, &walk, &mut f, &goal).0.pl,
            1
        );
        assert!(
            !replay_nav_unit(near, &[], false, &walk, &mut f, &goal)
                .0
                .success
        );
        // A look beyond 60 fails and leaves the horizon.
        let low = pose(2, 0, 90, 60);
        let mut f = DistanceField::new(&l, (4, 0, 1));
        let (o, poses) = replay_nav_unit(
            low,
            &[LookDown],
            false,
            &walk,
            &mut f,
            &GridGoal {
                horizon: 60,
                ..goal
            },
        );
        // The failed look keeps the pose: the walk stood at `low` twice.
        assert_eq!(poses, vec![low, low]);
        assert_eq!(
            o,
            NavOutcome {
                success: true,
                pl: 1,
                fails: 1
            }
        );
    }
}
