//! Expert replay, goal poses and goal angles (contract §3). Pure
//! functions of an [`Episode`].

use crate::alfred::traj::Episode;
use crate::geometry::{wrap_deg, Pose};

/// Replays the expert's low actions from `init_action`: one pose per action
/// (the pose before it). Returns the poses and the final pose.
pub fn replay(ep: &Episode) -> (Vec<Pose>, Pose) {
    let mut pose = ep.init;
    let mut poses = Vec::with_capacity(ep.low.len());
    for a in &ep.low {
        poses.push(pose);
        // A look beyond [-30, 60] fails and leaves the pose (a project rule).
        if let Some(next) = a.action.apply(pose) {
            pose = next;
        }
    }
    (poses, pose)
}

/// The goal pose of every subgoal: the pose after the last low action of
/// that subgoal (for a subgoal without actions, the pose reached before it).
pub fn goal_poses(ep: &Episode, poses: &[Pose], final_pose: Pose) -> Vec<Pose> {
    let mut goals = vec![ep.init; ep.subgoals.len()];
    let mut last = ep.init;
    let mut t = 0;
    for (k, goal) in goals.iter_mut().enumerate() {
        while t < ep.low.len() && ep.low[t].high_idx <= k {
            t += 1;
            last = poses.get(t).copied().unwrap_or(final_pose);
        }
        *goal = last;
    }
    goals
}

/// Number of navigation subgoals whose replayed goal pose differs from the
/// planner's `location`.
pub fn location_mismatches(ep: &Episode, goals: &[Pose]) -> usize {
    ep.subgoals
        .iter()
        .zip(goals)
        .filter(|(s, g)| s.is_nav() && s.location.is_some_and(|loc| !loc.matches(g)))
        .count()
}

/// The ground-truth goal direction from a pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoalAngle {
    /// Angle from the heading to the goal in (-180, 180], positive = right.
    pub rel_deg: f64,
    /// sin(rel).
    pub sin: f64,
    /// cos(rel).
    pub cos: f64,
    /// Euclidean distance in metres.
    pub dist: f64,
}

/// Goal angle of a pose towards a goal pose: the bearing `atan2(dx, dz)`
/// (or the goal's own rotation when standing on it) relative to the heading.
pub fn goal_angle(pose: &Pose, goal: &Pose) -> GoalAngle {
    let dx = goal.x() - pose.x();
    let dz = goal.z() - pose.z();
    let dist = dx.hypot(dz);
    let bearing = if dist > 1e-6 {
        dx.atan2(dz).to_degrees()
    } else {
        goal.rotation as f64
    };
    let rel = wrap_deg(bearing - pose.rotation as f64);
    let r = rel.to_radians();
    GoalAngle {
        rel_deg: rel,
        sin: r.sin(),
        cos: r.cos(),
        dist,
    }
}

/// `[start_t, end_t)` of every subgoal's low actions.
pub fn subgoal_spans(ep: &Episode) -> Vec<(usize, usize)> {
    let mut spans = Vec::with_capacity(ep.subgoals.len());
    let mut t = 0;
    for k in 0..ep.subgoals.len() {
        let start = t;
        while t < ep.low.len() && ep.low[t].high_idx <= k {
            t += 1;
        }
        spans.push((start, t));
    }
    spans
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::alfred::traj::{GridGoal, LowAction, Subgoal};
    use crate::geometry::Action;

    fn pose(gx: i32, gz: i32, rotation: i32) -> Pose {
        Pose {
            gx,
            gz,
            rotation,
            horizon: 30,
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn goal_ahead_right_left_behind() {
        // Facing north (+z); goal 1 m north: straight ahead.
        let a = goal_angle(&pose(0, 0, 0), &pose(0, 4, 0));
        assert!(close(a.rel_deg, 0.0) && close(a.cos, 1.0) && close(a.dist, 1.0));
        // Goal east while facing north: 90 degrees to the right.
        let r = goal_angle(&pose(0, 0, 0), &pose(2, 0, 0));
        assert!(close(r.rel_deg, 90.0) && close(r.sin, 1.0) && close(r.dist, 0.5));
        // Facing east, goal north: to the left.
        let l = goal_angle(&pose(0, 0, 90), &pose(0, 3, 0));
        assert!(close(l.rel_deg, -90.0) && close(l.sin, -1.0));
        // Facing north, goal south: behind is +180, not -180.
        let b = goal_angle(&pose(0, 0, 0), &pose(0, -1, 0));
        assert!(close(b.rel_deg, 180.0) && close(b.cos, -1.0) && close(b.sin, 0.0));
        // Facing west (270), goal north-east: bearing 45, rel = 45 - 270 = -225 -> 135.
        let d = goal_angle(&pose(0, 0, 270), &pose(1, 1, 0));
        assert!(close(d.rel_deg, 135.0));
        assert!(close(d.dist, 0.25 * 2f64.sqrt()));
    }

    #[test]
    fn at_the_goal_the_goal_rotation_decides() {
        // Standing on the goal facing north, the goal faces east: turn right.
        let a = goal_angle(&pose(3, 3, 0), &pose(3, 3, 90));
        assert!(close(a.rel_deg, 90.0) && close(a.dist, 0.0));
        // Facing 270, goal faces 0: rel = -270 -> 90.
        let b = goal_angle(&pose(3, 3, 270), &pose(3, 3, 0));
        assert!(close(b.rel_deg, 90.0));
    }

    fn episode(low: &[(Action, usize)]) -> Episode {
        let nav = Subgoal {
            planner_action: "GotoLocation".into(),
            discrete_action: "GotoLocation".into(),
            location: Some(GridGoal {
                gx: 1,
                gz: 1,
                dir: 1,
                horizon: 45,
            }),
        };
        let pick = Subgoal {
            planner_action: "PickupObject".into(),
            discrete_action: "PickupObject".into(),
            location: None,
        };
        Episode {
            task_id: "t".into(),
            task_type: "pick_and_place_simple".into(),
            floor_plan: "FloorPlan1".into(),
            init: pose(0, 0, 0),
            init_y: 0.9,
            subgoals: vec![nav, pick],
            has_end: true,
            low: low
                .iter()
                .map(|&(action, high_idx)| LowAction { action, high_idx })
                .collect(),
            annotations: vec![],
            pddl: None,
            object_poses: None,
            interactions: vec![],
        }
    }

    #[test]
    fn replay_goal_poses_and_spans() {
        use Action::*;
        let ep = episode(&[
            (MoveAhead, 0),
            (RotateRight, 0),
            (MoveAhead, 0),
            (LookDown, 0),
            (PickupObject, 1),
        ]);
        let (poses, last) = replay(&ep);
        assert_eq!(poses[0], pose(0, 0, 0));
        assert_eq!(poses[2], pose(0, 1, 90));
        assert_eq!(
            poses[4],
            Pose {
                gx: 1,
                gz: 1,
                rotation: 90,
                horizon: 45
            }
        );
        assert_eq!(last, poses[4]);
        let goals = goal_poses(&ep, &poses, last);
        assert_eq!(
            goals[0],
            Pose {
                gx: 1,
                gz: 1,
                rotation: 90,
                horizon: 45
            }
        );
        assert_eq!(location_mismatches(&ep, &goals), 0);
        assert_eq!(subgoal_spans(&ep), vec![(0, 4), (4, 5)]);

        // Without the look down the goal horizon differs from the planner's.
        let ep2 = episode(&[
            (MoveAhead, 0),
            (RotateRight, 0),
            (MoveAhead, 0),
            (PickupObject, 1),
        ]);
        let (p2, l2) = replay(&ep2);
        assert_eq!(location_mismatches(&ep2, &goal_poses(&ep2, &p2, l2)), 1);
    }
}
