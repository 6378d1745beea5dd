//! Scoring one rollout unit against its episode (contract §5).

use crate::alfred::traj::Episode;
use crate::eval::f1::{compute_exact, compute_f1};
use crate::eval::goal::{goal_conditions, Targets};
use crate::eval::rollout::{Mode, Rollout};
use crate::nav::NavOutcome;

pub use crate::schema::UnitScore;

/// Statuses of units left out without being bad input.
pub const NO_SUCCESS_GIVEN: &str = "no_success_given";
/// An annotation too short for the subgoal's instruction.
pub const NO_INSTRUCTION: &str = "no_instruction";
/// Goal mode without `final_state` or `goal_conditions`.
pub const NO_GOAL_STATE: &str = "no_goal_state";

/// success x min(1, expert / pl); 0 when pl is 0.
pub fn spl(success: bool, expert_pl: u32, pl: u32) -> f64 {
    if !success || pl == 0 {
        return 0.0;
    }
    (expert_pl as f64 / pl as f64).min(1.0)
}

/// The unit's row before scoring.
pub fn base_row(name: &str, split: &str, ep: &Episode, r: &Rollout) -> UnitScore {
    UnitScore {
        name: name.to_string(),
        split: split.to_string(),
        task_id: ep.task_id.clone(),
        task_type: ep.task_type.clone(),
        repeat_idx: r.repeat_idx as i32,
        mode: r.mode.as_str().to_string(),
        subgoal_idx: r.subgoal_idx.map(|k| k as i32),
        subgoal_type: r
            .subgoal_idx
            .and_then(|k| ep.subgoals.get(k))
            .map(|s| s.planner_action.clone()),
        status: "ok".into(),
        ..UnitScore::default()
    }
}

/// Checks that a record names a unit of this episode; the error is why not.
/// A unit that names a real part of its episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unit {
    /// The whole episode, teacher-forced.
    TeacherForced,
    /// The whole task, judged by goal conditions.
    Goal,
    /// Subgoal `k` (an evaluated one: not a `NoOp`).
    Subgoal(usize),
}

/// Why a unit cannot be scored.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UnitError {
    /// `repeat_idx` names no annotation.
    #[error("repeat_idx {repeat_idx} but episode {task_id} has {annotations} annotations")]
    NoAnnotation {
        /// Given.
        repeat_idx: usize,
        /// The episode.
        task_id: String,
        /// Its annotations.
        annotations: usize,
    },
    /// `subgoal_idx` names no subgoal.
    #[error("subgoal_idx {k} but episode {task_id} has {subgoals} subgoals")]
    NoSubgoal {
        /// Given.
        k: usize,
        /// The episode.
        task_id: String,
        /// Its subgoals.
        subgoals: usize,
    },
    /// The subgoal is a `NoOp`.
    #[error("subgoal {0} is a NoOp, never evaluated")]
    NoOp(usize),
    /// A final state, but the episode has no goal to judge it by.
    #[error("episode {0} has no pddl_params")]
    NoPddl(String),
    /// A task type with no goal conditions.
    #[error("unknown task type {0}")]
    UnknownTaskType(String),
}

/// The unit a record names, checked against its episode.
pub fn check_unit(ep: &Episode, r: &Rollout) -> Result<Unit, UnitError> {
    if r.repeat_idx >= ep.annotations.len() {
        return Err(UnitError::NoAnnotation {
            repeat_idx: r.repeat_idx,
            task_id: ep.task_id.clone(),
            annotations: ep.annotations.len(),
        });
    }
    match r.mode {
        Mode::TeacherForced => Ok(Unit::TeacherForced),
        Mode::Goal => Ok(Unit::Goal),
        Mode::Subgoal => {
            let k = r.subgoal_idx.unwrap_or(usize::MAX);
            match ep.subgoals.get(k) {
                None => Err(UnitError::NoSubgoal {
                    k,
                    task_id: ep.task_id.clone(),
                    subgoals: ep.subgoals.len(),
                }),
                Some(s) if s.discrete_action == "NoOp" => Err(UnitError::NoOp(k)),
                Some(_) => Ok(Unit::Subgoal(k)),
            }
        }
    }
}

/// Scores a teacher-forced unit: action F1 and exact match against the
/// expert's low actions.
pub fn score_teacher_forced(row: &mut UnitScore, ep: &Episode, r: &Rollout) {
    let gold: Vec<&str> = ep.low.iter().map(|a| a.action.name()).collect();
    let pred: Vec<&str> = r.actions.iter().map(|a| a.name()).collect();
    let (g, p) = (gold.join(" "), pred.join(" "));
    row.f1 = Some(compute_f1(&g, &p));
    row.exact = Some(compute_exact(&g, &p));
}

/// Expert actions of subgoal `k`.
pub fn expert_pl(ep: &Episode, k: usize) -> u32 {
    ep.low.iter().filter(|a| a.high_idx == k).count() as u32
}

/// Fills a navigation unit's row from its replay outcome.
pub fn fill_nav(row: &mut UnitScore, expert: u32, o: &NavOutcome) {
    row.success = Some(o.success);
    row.pl = Some(o.pl as i32);
    row.expert_pl = Some(expert as i32);
    row.spl = Some(spl(o.success, expert, o.pl));
}

/// The agent's goal-angle errors (contract §5, closed loop): at each pose
/// it visited for which it gave `goal_pred[t]`, |wrap(atan2(sin, cos) -
/// rel_t)| in degrees against the true goal angle towards `goal` (the
/// subgoal's end pose); the unit's median goes to `goal_err_deg`.
pub fn fill_goal_error(
    row: &mut UnitScore,
    goal_pred: &[Option<[f64; 2]>],
    visited: &[crate::geometry::Pose],
    goal: &crate::geometry::Pose,
) {
    let errs: Vec<f64> = goal_pred
        .iter()
        .zip(visited)
        .filter_map(|(p, pose)| {
            let [s, c] = (*p)?;
            let truth = crate::replay::goal_angle(pose, goal).rel_deg;
            Some(crate::geometry::wrap_deg(s.atan2(c).to_degrees() - truth).abs())
        })
        .collect();
    if !errs.is_empty() {
        row.goal_err_deg = Some(median(&errs));
    }
    row.goal_errs = errs;
}

/// The median of a non-empty list (the mean of the middle two for an even
/// count).
pub fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}

/// Scores a non-navigation subgoal unit from its stored `success`.
pub fn score_other_subgoal(row: &mut UnitScore, ep: &Episode, r: &Rollout, k: usize) {
    let expert = expert_pl(ep, k);
    row.expert_pl = Some(expert as i32);
    match r.success {
        Some(s) => {
            let pl = r.actions.len().max(1) as u32;
            row.success = Some(s);
            row.pl = Some(pl as i32);
            row.spl = Some(spl(s, expert, pl));
        }
        None => row.status = NO_SUCCESS_GIVEN.into(),
    }
}

/// The goal targets of an episode (`XSliced` when `object_sliced`).
pub fn targets(ep: &Episode) -> Option<Targets> {
    let p = ep.pddl.as_ref()?;
    let mut object = p.object_target.clone();
    if p.object_sliced {
        object.push_str("Sliced");
    }
    Some(Targets {
        object,
        parent: p.parent_target.clone(),
        toggle: p.toggle_target.clone(),
        mrecep: p.mrecep_target.clone(),
    })
}

/// Scores a goal unit from its final state (or given counts).
pub fn score_goal(row: &mut UnitScore, ep: &Episode, r: &Rollout) -> Result<(), UnitError> {
    let counts = match (&r.final_state, r.goal_conditions) {
        (Some(state), _) => {
            let t = targets(ep).ok_or_else(|| UnitError::NoPddl(ep.task_id.clone()))?;
            Some(
                goal_conditions(&ep.task_type, &t, state)
                    .ok_or_else(|| UnitError::UnknownTaskType(ep.task_type.clone()))?,
            )
        }
        (None, Some(gc)) => Some(gc),
        (None, None) => None,
    };
    let Some((met, total)) = counts else {
        row.status = NO_GOAL_STATE.into();
        return Ok(());
    };
    let t = r.actions.len() as u32;
    let l = ep.low.len() as u32;
    let success = met == total;
    row.success = Some(success);
    row.gc_met = Some(met as i32);
    row.gc_total = Some(total as i32);
    row.pl = Some(t as i32);
    row.expert_pl = Some(l as i32);
    row.spl = Some(spl(success, l, t));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spl_is_capped_and_zero_for_failures() {
        assert_eq!(spl(true, 10, 5), 1.0);
        assert_eq!(spl(true, 5, 10), 0.5);
        assert_eq!(spl(false, 5, 5), 0.0);
        assert_eq!(spl(true, 5, 0), 0.0);
    }
}
