//! Stored rollouts: JSON Lines, one record per evaluated unit
//! (`schemas/rollout.schema.json`), and ALFRED's leaderboard JSON.

use serde_json::{json, Map, Value};

use super::goal::{FinalState, ThorObject};
use crate::geometry::Action;

/// ALFRED's stop token, which ends a predicted action sequence.
pub const STOP: &str = "<<stop>>";

/// Evaluation mode of a unit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub enum Mode {
    /// Whole-episode action prediction with expert inputs (action F1).
    TeacherForced,
    /// One subgoal from the expert's pose at its start.
    #[default]
    Subgoal,
    /// The whole task, judged by goal conditions.
    Goal,
}

impl Mode {
    /// The name used in rollouts and `per_unit.mode`.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::TeacherForced => "teacher_forced",
            Mode::Subgoal => "subgoal",
            Mode::Goal => "goal",
        }
    }

    /// Parses a mode name.
    pub fn parse(s: &str) -> Option<Mode> {
        [Mode::TeacherForced, Mode::Subgoal, Mode::Goal]
            .into_iter()
            .find(|m| m.as_str() == s)
    }
}

/// One rollout record.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Rollout {
    /// Episode.
    pub task_id: String,
    /// Annotation index.
    pub repeat_idx: usize,
    /// Mode.
    pub mode: Mode,
    /// Subgoal index (subgoal mode).
    pub subgoal_idx: Option<usize>,
    /// Actions up to (not including) the first `<<stop>>`.
    pub actions: Vec<Action>,
    /// Stored success (non-navigation subgoals).
    pub success: Option<bool>,
    /// Final THOR metadata (goal mode) with the heated/cooled/cleaned sets.
    pub final_state: Option<FinalState>,
    /// Given goal conditions `[met, total]` (goal mode).
    pub goal_conditions: Option<(u32, u32)>,
    /// The agent's estimate of the goal angle, `[sin, cos]`, at each
    /// observation it answered (subgoal mode, from `navigate`): entry t is
    /// for the pose before action t; empty when none was given.
    pub goal_pred: Vec<Option<[f64; 2]>>,
}

/// A rollout line as it is written (`schemas/rollout.schema.json`); other
/// fields are ignored.
#[derive(Debug, serde::Deserialize)]
#[serde(expecting = "a rollout record (a JSON object)")]
struct Line {
    task_id: String,
    repeat_idx: usize,
    mode: String,
    #[serde(default)]
    subgoal_idx: Option<usize>,
    actions: Vec<String>,
    #[serde(default)]
    success: Option<bool>,
    #[serde(default)]
    final_state: Option<WireFinalState>,
    #[serde(default)]
    goal_conditions: Option<(u64, u64)>,
    #[serde(default)]
    heated: Option<Vec<String>>,
    #[serde(default)]
    cooled: Option<Vec<String>>,
    #[serde(default)]
    cleaned: Option<Vec<String>>,
    #[serde(default)]
    goal_pred: Option<Vec<Option<[f64; 2]>>>,
}

/// `final_state`: THOR's metadata subset.
#[derive(Debug, serde::Deserialize)]
#[serde(rename_all = "camelCase")]
struct WireFinalState {
    objects: Vec<ThorObject>,
    inventory_objects: Vec<InventoryObject>,
}

/// `final_state.inventoryObjects[]`.
#[derive(Debug, serde::Deserialize)]
#[serde(rename_all = "camelCase")]
struct InventoryObject {
    object_id: String,
}

/// Why a rollout line is rejected.
#[derive(Debug, thiserror::Error)]
pub enum LineError {
    /// The line is not JSON.
    #[error("not JSON: {0}")]
    NotJson(serde_json::Error),
    /// JSON, but a field is missing or of the wrong type.
    #[error("{}{message}", if path.is_empty() || path == "." { String::new() } else { format!("at `{path}`: ") })]
    Field {
        /// Where (`final_state.objects[0]`; `.` for the record itself).
        path: String,
        /// What is wrong.
        message: String,
    },
    /// `mode` is not one of the three.
    #[error("unknown mode {0:?} (teacher_forced, subgoal, goal)")]
    UnknownMode(String),
    /// A subgoal-mode record without `subgoal_idx`.
    #[error("subgoal mode needs `subgoal_idx`")]
    NoSubgoalIdx,
    /// An action name that is not a low-level action.
    #[error("unknown action {name:?} at actions[{index}]")]
    UnknownAction {
        /// Its place in `actions`.
        index: usize,
        /// The name.
        name: String,
    },
    /// `goal_conditions` out of order or zero.
    #[error("`goal_conditions` [{met}, {total}] needs 0 <= met <= total, total > 0")]
    GoalConditions {
        /// Met.
        met: u64,
        /// Total.
        total: u64,
    },
    /// `goal_conditions` beyond what `per_unit` stores (int32).
    #[error("`goal_conditions` [{met}, {total}] is beyond the int32 range of per_unit")]
    GoalConditionsRange {
        /// Met.
        met: u64,
        /// Total.
        total: u64,
    },
}

/// Parses one JSON Lines record.
pub fn parse_line(line: &str) -> Result<Rollout, LineError> {
    let mut de = serde_json::Deserializer::from_str(line);
    let wire: Line = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        match inner.classify() {
            serde_json::error::Category::Data => LineError::Field {
                path,
                message: strip_position(&inner),
            },
            _ => LineError::NotJson(inner),
        }
    })?;
    de.end().map_err(LineError::NotJson)?;
    record(wire)
}

/// serde_json's message without its " at line 1 column N" (a rollout line
/// is one line; the field path says where).
fn strip_position(e: &serde_json::Error) -> String {
    let text = e.to_string();
    match text.rfind(" at line ") {
        Some(i) => text[..i].to_string(),
        None => text,
    }
}

/// A rollout record from its parsed line.
fn record(w: Line) -> Result<Rollout, LineError> {
    let mode = Mode::parse(&w.mode).ok_or(LineError::UnknownMode(w.mode))?;
    if mode == Mode::Subgoal && w.subgoal_idx.is_none() {
        return Err(LineError::NoSubgoalIdx);
    }
    let mut actions = Vec::new();
    for (index, name) in w.actions.into_iter().enumerate() {
        if name == STOP {
            break;
        }
        actions.push(Action::from_name(&name).ok_or(LineError::UnknownAction { index, name })?);
    }
    let goal_conditions = match w.goal_conditions {
        None => None,
        Some((met, total)) => {
            if met > total || total == 0 {
                return Err(LineError::GoalConditions { met, total });
            }
            // per_unit stores them as int32: larger counts are an error,
            // not a wrapped value.
            let fit = |v: u64| u32::try_from(v).ok().filter(|&x| x <= i32::MAX as u32);
            let (Some(m), Some(t)) = (fit(met), fit(total)) else {
                return Err(LineError::GoalConditionsRange { met, total });
            };
            Some((m, t))
        }
    };
    let set = |v: Option<Vec<String>>| v.unwrap_or_default().into_iter().collect();
    let final_state = w.final_state.map(|f| FinalState {
        objects: f.objects,
        inventory: f
            .inventory_objects
            .into_iter()
            .map(|o| o.object_id)
            .collect(),
        heated: set(w.heated),
        cooled: set(w.cooled),
        cleaned: set(w.cleaned),
    });
    Ok(Rollout {
        task_id: w.task_id,
        repeat_idx: w.repeat_idx,
        mode,
        subgoal_idx: w.subgoal_idx,
        actions,
        success: w.success,
        final_state,
        goal_conditions,
        goal_pred: w.goal_pred.unwrap_or_default(),
    })
}

/// One rollout as a JSON Lines record.
pub fn to_line(r: &Rollout) -> String {
    let mut o = Map::new();
    o.insert("task_id".into(), json!(r.task_id));
    o.insert("repeat_idx".into(), json!(r.repeat_idx));
    o.insert("mode".into(), json!(r.mode.as_str()));
    if let Some(k) = r.subgoal_idx {
        o.insert("subgoal_idx".into(), json!(k));
    }
    let names: Vec<&str> = r.actions.iter().map(|a| a.name()).chain([STOP]).collect();
    o.insert("actions".into(), json!(names));
    if let Some(s) = r.success {
        o.insert("success".into(), json!(s));
    }
    if r.goal_pred.iter().any(Option::is_some) {
        o.insert("goal_pred".into(), json!(r.goal_pred));
    }
    serde_json::to_string(&Value::Object(o)).expect("JSON serialises")
}

/// What a leaderboard file holds: per split, task ids and action counts;
/// problems as (entry, message).
#[derive(Debug, Default)]
pub struct Leaderboard {
    /// (split, task_id, number of actions).
    pub entries: Vec<(String, String, usize)>,
    /// Entries that are not `{task_id: [ {"action": ...}, ... ]}`.
    pub problems: Vec<(String, String)>,
}

/// ALFRED's leaderboard actions (API names).
const API_ACTIONS: [&str; 12] = [
    "MoveAhead",
    "RotateLeft",
    "RotateRight",
    "LookDown",
    "LookUp",
    "PickupObject",
    "PutObject",
    "OpenObject",
    "CloseObject",
    "ToggleObjectOn",
    "ToggleObjectOff",
    "SliceObject",
];

/// Reads ALFRED's leaderboard JSON `{"tests_seen": [{task_id: [api actions]}], …}`,
/// or `None` when the text is not one (then it is JSON Lines).
pub fn parse_leaderboard(text: &str) -> Option<Leaderboard> {
    let v: Value = serde_json::from_str(text).ok()?;
    let o = v.as_object()?;
    if !o
        .keys()
        .any(|k| k.starts_with("tests_") || k.starts_with("valid_"))
        || o.contains_key("task_id")
    {
        return None;
    }
    let mut lb = Leaderboard::default();
    for (split, list) in o {
        let Some(list) = list.as_array() else {
            lb.problems.push((
                split.clone(),
                "expected a list of {task_id: actions}".into(),
            ));
            continue;
        };
        for (i, item) in list.iter().enumerate() {
            let place = format!("{split}[{i}]");
            let Some(m) = item.as_object() else {
                lb.problems
                    .push((place, "expected {task_id: actions}".into()));
                continue;
            };
            for (task_id, acts) in m {
                let Some(acts) = acts.as_array() else {
                    lb.problems
                        .push((place.clone(), format!("{task_id}: actions must be a list")));
                    continue;
                };
                let bad = acts.iter().position(|a| {
                    !a.get("action")
                        .and_then(Value::as_str)
                        .is_some_and(|n| API_ACTIONS.contains(&n))
                });
                match bad {
                    Some(j) => lb.problems.push((
                        place.clone(),
                        format!("{task_id}: action {j} is not a known API action"),
                    )),
                    None => lb
                        .entries
                        .push((split.clone(), task_id.clone(), acts.len())),
                }
            }
        }
    }
    Some(lb)
}

/// The JSON Schema of a rollout record (`schemas/rollout.schema.json`).
pub fn json_schema() -> Value {
    let strings = json!({"type": "array", "items": {"type": "string"}});
    let nullable_strings = json!({"type": ["array", "null"], "items": {"type": "string"}});
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "alfred-prep/rollout.schema.json",
        "title": "alfred-prep rollout record (one JSON object per line)",
        "type": "object",
        "required": ["task_id", "repeat_idx", "mode", "actions"],
        "properties": {
            "task_id": {"type": "string", "pattern": "^[A-Za-z0-9_-]+$"},
            "repeat_idx": {"type": "integer", "minimum": 0, "description": "annotation index"},
            "mode": {"enum": ["teacher_forced", "subgoal", "goal"]},
            "subgoal_idx": {"type": "integer", "minimum": 0, "description": "required in subgoal mode"},
            "actions": {
                "type": "array",
                "description": "low-level action names; everything from the first <<stop>> on is ignored",
                "items": {"enum": Action::ALL.iter().map(|a| a.name()).chain([STOP]).collect::<Vec<_>>()}
            },
            "success": {"type": "boolean", "description": "success of a non-navigation subgoal (from the simulator)"},
            "goal_conditions": {"type": "array", "items": {"type": "integer", "minimum": 0}, "minItems": 2, "maxItems": 2,
                "description": "[met, total], used in goal mode when final_state is absent"},
            "final_state": {
                "type": "object",
                "description": "THOR metadata at the end of the episode (goal mode)",
                "required": ["objects", "inventoryObjects"],
                "properties": {
                    "objects": {"type": "array", "items": {
                        "type": "object",
                        "required": ["objectId", "pickupable", "receptacle", "toggleable", "receptacleObjectIds", "parentReceptacles", "isToggled", "visible"],
                        "properties": {
                            "objectId": {"type": "string"},
                            "pickupable": {"type": "boolean"},
                            "receptacle": {"type": "boolean"},
                            "toggleable": {"type": "boolean"},
                            "receptacleObjectIds": nullable_strings,
                            "parentReceptacles": nullable_strings,
                            "isToggled": {"type": "boolean"},
                            "visible": {"type": "boolean"}
                        }
                    }},
                    "inventoryObjects": {"type": "array", "items": {"type": "object", "required": ["objectId"],
                        "properties": {"objectId": {"type": "string"}}}}
                }
            },
            "goal_pred": {"type": "array", "items": {"type": ["array", "null"], "items": {"type": "number"}, "minItems": 2, "maxItems": 2},
                "description": "navigate: the agent's [sin, cos] of the goal angle at each observation it answered (entry t: the pose before action t), null where it gave none"},
            "heated": strings.clone(),
            "cooled": strings.clone(),
            "cleaned": strings
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_records_and_cuts_at_stop() {
        let r = parse_line(
            r#"{"task_id": "t1", "repeat_idx": 2, "mode": "subgoal", "subgoal_idx": 0,
            "actions": ["MoveAhead_25", "<<stop>>", "LookUp_15"]}"#,
        )
        .unwrap();
        assert_eq!(r.actions, vec![Action::MoveAhead]);
        assert_eq!(
            (r.repeat_idx, r.subgoal_idx, r.mode),
            (2, Some(0), Mode::Subgoal)
        );
        assert_eq!(parse_line(&to_line(&r)).unwrap(), r);
    }

    #[test]
    fn rejects_bad_records_with_reasons() {
        let bad = |s: &str| parse_line(s).unwrap_err().to_string();
        assert!(bad("{").starts_with("not JSON"));
        assert!(
            bad(r#"{"task_id": "t", "repeat_idx": 0, "mode": "subgoal", "actions": []}"#)
                .contains("subgoal_idx")
        );
        assert!(
            bad(r#"{"task_id": "t", "repeat_idx": 0, "mode": "goal", "actions": ["Fly"]}"#)
                .contains("unknown action")
        );
        assert!(
            bad(r#"{"task_id": "t", "repeat_idx": -1, "mode": "goal", "actions": []}"#)
                .contains("repeat_idx")
        );
        assert!(
            bad(r#"{"task_id": "t", "repeat_idx": 0, "mode": "dance", "actions": []}"#)
                .contains("unknown mode")
        );
        assert!(bad(r#"{"task_id": "t", "repeat_idx": 0, "mode": "goal", "actions": [], "goal_conditions": [3, 2]}"#).contains("met <= total"));
        assert!(bad(r#"{"task_id": "t", "repeat_idx": 0, "mode": "goal", "actions": [], "goal_conditions": [1, 4294967297]}"#).contains("int32 range"));
        let no_field = r#"{"task_id": "t", "repeat_idx": 0, "mode": "goal", "actions": [],
            "final_state": {"objects": [{"objectId": "A"}], "inventoryObjects": []}}"#;
        assert!(bad(no_field).contains("pickupable"));
    }

    #[test]
    fn reads_a_leaderboard_file() {
        let lb = parse_leaderboard(
            r#"{"tests_seen": [{"trial_1": [{"action": "MoveAhead", "forceAction": true}]}],
            "tests_unseen": [{"trial_2": [{"action": "Dance"}]}]}"#,
        )
        .unwrap();
        assert_eq!(lb.entries, vec![("tests_seen".into(), "trial_1".into(), 1)]);
        assert_eq!(lb.problems.len(), 1);
        assert!(parse_leaderboard(r#"{"task_id": "x"}"#).is_none());
    }
}
