//! `traj_data.json`: the episode model the stages use and its validation
//! from the wire fields (contract §1). The wire reader is `wire`, the
//! rejection taxonomy `reject`.

mod reject;
mod wire;

pub use reject::{Reason, Rejection};

use self::wire::{need, read_traj};
use super::json::{self, JsonError};
use crate::geometry::{Action, Pose, HORIZON_MAX, HORIZON_MIN};

/// `pddl_params`: the task's target object types (goal-condition checks).
/// Read leniently: only the goal evaluation needs it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PddlParams {
    /// `object_target`.
    pub object_target: String,
    /// `parent_target`.
    pub parent_target: String,
    /// `toggle_target`.
    pub toggle_target: String,
    /// `mrecep_target`.
    pub mrecep_target: String,
    /// `object_sliced`.
    pub object_sliced: bool,
}

/// One entry of `scene.object_poses`.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectPose {
    /// `objectName` (`Type_hash`; not unique).
    pub object_name: String,
    /// Position in metres.
    pub position: [f64; 3],
    /// Rotation in degrees (x, y, z).
    pub rotation: [f64; 3],
}

/// The THOR objects a low action names, and ALFRED's stored box of the
/// target (interaction actions only).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Interaction {
    /// Index of the low action.
    pub t: usize,
    /// `api_action.objectId`.
    pub object_id: Option<String>,
    /// `api_action.receptacleObjectId` (PutObject).
    pub receptacle_id: Option<String>,
    /// `discrete_action.args.bbox`, inclusive corners `[x1, y1, x2, y2]`.
    pub bbox: Option<[i32; 4]>,
}

/// A planner goal `loc|gx|gz|dir|horizon`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GridGoal {
    /// Grid x.
    pub gx: i32,
    /// Grid z.
    pub gz: i32,
    /// rotation / 90.
    pub dir: i32,
    /// Camera horizon in degrees.
    pub horizon: i32,
}

impl GridGoal {
    /// Parses `loc|gx|gz|dir|horizon`.
    pub fn parse(s: &str) -> Option<GridGoal> {
        let mut it = s.split('|');
        if it.next()? != "loc" {
            return None;
        }
        let mut num = || it.next()?.trim().parse::<i32>().ok();
        let goal = GridGoal {
            gx: num()?,
            gz: num()?,
            dir: num()?,
            horizon: num()?,
        };
        if !(0..4).contains(&goal.dir) {
            return None;
        }
        Some(goal)
    }

    /// Whether the goal lies within [`MAX_COORD`] of the origin.
    pub fn in_range(&self) -> bool {
        let max = (MAX_COORD / crate::geometry::GRID) as i32;
        self.gx.abs() <= max && self.gz.abs() <= max
    }

    /// True when a pose stands exactly on this goal.
    pub fn matches(&self, p: &Pose) -> bool {
        p.gx == self.gx && p.gz == self.gz && p.dir() == self.dir && p.horizon == self.horizon
    }
}

/// One subgoal of `plan.high_pddl` (the trailing `End` excluded).
#[derive(Debug, Clone, PartialEq)]
pub struct Subgoal {
    /// `planner_action.action`, e.g. `GotoLocation`.
    pub planner_action: String,
    /// `discrete_action.action`, e.g. `GotoLocation` or `NoOp`.
    pub discrete_action: String,
    /// The planner's target pose, present for `GotoLocation`.
    pub location: Option<GridGoal>,
}

impl Subgoal {
    /// Navigation subgoals are `GotoLocation`.
    pub fn is_nav(&self) -> bool {
        self.planner_action == "GotoLocation"
    }
}

/// One expert low-level action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LowAction {
    /// The discrete action.
    pub action: Action,
    /// Index of its subgoal.
    pub high_idx: usize,
}

/// One Turk annotation (`repeat_idx` is its index).
#[derive(Debug, Clone, PartialEq)]
pub struct Annotation {
    /// Per-subgoal instructions.
    pub high_descs: Vec<String>,
    /// The goal statement.
    pub task_desc: String,
}

/// The validated content of a `traj_data.json` with an expert plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// ALFRED's `task_id` (validated `[A-Za-z0-9_-]+`).
    pub task_id: String,
    /// ALFRED's task type.
    pub task_type: String,
    /// `scene.floor_plan`, e.g. `FloorPlan8`.
    pub floor_plan: String,
    /// `scene.init_action` on the grid.
    pub init: Pose,
    /// `scene.init_action.y`, the agent's height.
    pub init_y: f64,
    /// Subgoals without the trailing `End`.
    pub subgoals: Vec<Subgoal>,
    /// Whether `high_pddl` ended with `End` (about 1 in 6 does not).
    pub has_end: bool,
    /// The expert's low-level actions.
    pub low: Vec<LowAction>,
    /// The Turk annotations.
    pub annotations: Vec<Annotation>,
    /// `pddl_params`, when present and well-typed.
    pub pddl: Option<PddlParams>,
    /// `scene.object_poses`, or what is wrong with it (only the panoramas
    /// need it, so a bad value does not reject the episode).
    pub object_poses: Option<Result<Vec<ObjectPose>, String>>,
    /// The objects named by low actions, with ALFRED's stored boxes.
    pub interactions: Vec<Interaction>,
}

/// What a `traj_data.json` holds, once parsed.
#[derive(Debug, Clone, PartialEq)]
pub enum Parsed {
    /// A full episode with an expert plan.
    Episode(Box<Episode>),
    /// A test-split episode without a plan (an expected skip).
    NoPlan {
        /// The `task_id`.
        task_id: String,
        /// `scene.floor_plan`.
        floor_plan: String,
        /// Number of annotations.
        n_annotations: usize,
    },
}

impl Parsed {
    /// The episode's task id.
    pub fn task_id(&self) -> &str {
        match self {
            Parsed::Episode(e) => &e.task_id,
            Parsed::NoPlan { task_id, .. } => task_id,
        }
    }
}

/// True for ALFRED task ids: `[A-Za-z0-9_-]+`.
pub fn valid_task_id(id: &str) -> bool {
    !id.is_empty()
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// Largest accepted |x| or |z| in metres.
pub const MAX_COORD: f64 = 100.0;

/// Checks a coordinate; `name` (the field's path) is formatted only for the
/// error, so a `format_args!` costs nothing on valid input.
fn check_coord(name: impl std::fmt::Display, v: f64) -> Result<(), Rejection> {
    if !v.is_finite() || v.abs() > MAX_COORD {
        return Err(Rejection::new(
            Reason::BadCoordinate,
            format!("{name} = {v} is not a finite coordinate within 100 m"),
        ));
    }
    Ok(())
}

/// Checks a rotation in degrees (exactly 0, 90, 180 or 270).
pub fn check_rotation(name: &str, r: f64) -> Result<i32, Rejection> {
    if [0.0, 90.0, 180.0, 270.0].contains(&r) {
        Ok(r as i32)
    } else {
        Err(Rejection::new(
            Reason::BadRotation,
            format!("{name} = {r} is not one of 0, 90, 180, 270"),
        ))
    }
}

/// Checks a horizon in degrees (a multiple of 15 in [-30, 60]).
pub fn check_horizon(name: &str, h: f64) -> Result<i32, Rejection> {
    let ok = h.is_finite()
        && h.fract() == 0.0
        && (h as i64) % 15 == 0
        && h >= HORIZON_MIN as f64
        && h <= HORIZON_MAX as f64;
    if ok {
        Ok(h as i32)
    } else {
        Err(Rejection::new(
            Reason::BadHorizon,
            format!("{name} = {h} is not a multiple of 15 in [-30, 60]"),
        ))
    }
}

/// A type error stops reading at the first bad field, which can hide
/// broken syntax further on: the whole text is then validated as plain JSON
/// to tell "not JSON" from "JSON with a bad field".
fn json_rejection(e: JsonError, text: &[u8]) -> Rejection {
    match e {
        JsonError::Syntax { .. } => Rejection::new(Reason::InvalidJson, e.to_string()),
        JsonError::Type { .. } => match json::validate(text) {
            Err(syntax) => Rejection::new(Reason::InvalidJson, syntax.to_string()),
            Ok(()) => Rejection::new(Reason::BadField, e.to_string()),
        },
    }
}

/// Parses and validates the bytes of one `traj_data.json`, reading what
/// the labels and the evaluation need (not the scene's objects: see
/// [`parse_full`]).
pub fn parse(bytes: &[u8]) -> Result<Parsed, Rejection> {
    parse_with(bytes, false)
}

/// Like [`parse`], and also reads `scene.object_poses` and the objects and
/// boxes of the interaction actions (for the panoramas and calibration).
pub fn parse_full(bytes: &[u8]) -> Result<Parsed, Rejection> {
    parse_with(bytes, true)
}

fn parse_with(bytes: &[u8], full: bool) -> Result<Parsed, Rejection> {
    // The reader checks UTF-8 inside strings and the grammar admits no other
    // non-ASCII byte, so a file read to its end is valid UTF-8. A file that
    // fails is checked whole first: one that is not UTF-8 is `invalid_utf8`
    // whatever else is wrong with it, as if checked before reading.
    let raw = read_traj(bytes, full).map_err(|e| match std::str::from_utf8(bytes) {
        Err(e) => Rejection::new(
            Reason::InvalidUtf8,
            format!("invalid UTF-8 at byte {}", e.valid_up_to()),
        ),
        Ok(_) => json_rejection(e, bytes),
    })?;
    // Read to its end, the file is JSON: from here a missing field is
    // `bad_field` without looking for broken syntax again.
    let bad_field = |e: JsonError| Rejection::new(Reason::BadField, e.to_string());
    let field = |v: Option<String>, name: &str| need(v, name).map_err(bad_field);
    let task_id = field(raw.task_id, "task_id")?;
    if !valid_task_id(&task_id) {
        return Err(Rejection::new(
            Reason::BadTaskId,
            format!("task_id {task_id:?} is not [A-Za-z0-9_-]+"),
        ));
    }
    let floor_plan = field(raw.floor_plan, "scene.floor_plan")?;
    let ia = need(raw.init, "scene.init_action").map_err(bad_field)?;
    let num = |v: Option<f64>, name: &str| need(v, name).map_err(bad_field);
    let (x, y, z) = (
        num(ia.x, "scene.init_action.x")?,
        num(ia.y, "scene.init_action.y")?,
        num(ia.z, "scene.init_action.z")?,
    );
    let (rot, hor) = (
        num(ia.rotation, "scene.init_action.rotation")?,
        num(ia.horizon, "scene.init_action.horizon")?,
    );
    let anns = need(raw.anns, "turk_annotations.anns").map_err(bad_field)?;
    check_coord("scene.init_action.x", x)?;
    check_coord("scene.init_action.y", y)?;
    check_coord("scene.init_action.z", z)?;
    let rotation = check_rotation("scene.init_action.rotation", rot)?;
    let horizon = check_horizon("scene.init_action.horizon", hor)?;
    let init = Pose {
        gx: crate::geometry::to_grid(x),
        gz: crate::geometry::to_grid(z),
        rotation,
        horizon,
    };
    let Some(plan) = raw.plan else {
        return Ok(Parsed::NoPlan {
            task_id,
            floor_plan,
            n_annotations: anns.len(),
        });
    };
    let task_type = field(raw.task_type, "task_type")?;
    let mut high = need(plan.high_pddl, "plan.high_pddl").map_err(bad_field)?;
    let low_actions = need(plan.low_actions, "plan.low_actions").map_err(bad_field)?;
    for (k, h) in high.iter().enumerate() {
        if h.planner_action.is_none() || h.discrete_action.is_none() {
            return Err(bad_field(JsonError::Type {
                msg: format!(
                    "plan.high_pddl[{k}]: missing planner_action.action or discrete_action.action"
                ),
            }));
        }
    }
    let has_end = high
        .last()
        .is_some_and(|h| h.planner_action.as_deref() == Some("End"));
    if has_end {
        high.pop();
    }
    let mut subgoals = Vec::with_capacity(high.len());
    for (k, h) in high.into_iter().enumerate() {
        let location = match &h.location {
            Some(s) => Some(GridGoal::parse(s).ok_or_else(|| {
                Rejection::new(
                    Reason::BadField,
                    format!("plan.high_pddl[{k}].planner_action.location {s:?} is not loc|gx|gz|dir|horizon"),
                )
            })?),
            None => None,
        };
        if let Some(g) = location.filter(|g| !g.in_range()) {
            return Err(Rejection::new(
                Reason::BadCoordinate,
                format!(
                    "plan.high_pddl[{k}].planner_action.location ({}, {}) is beyond 100 m",
                    g.gx, g.gz
                ),
            ));
        }
        let sub = Subgoal {
            planner_action: h.planner_action.unwrap_or_default(),
            discrete_action: h.discrete_action.unwrap_or_default(),
            location,
        };
        if sub.is_nav() && sub.location.is_none() {
            return Err(Rejection::new(
                Reason::BadField,
                format!("plan.high_pddl[{k}]: GotoLocation without planner_action.location"),
            ));
        }
        subgoals.push(sub);
    }
    let mut low = Vec::with_capacity(low_actions.len());
    let mut interactions = Vec::new();
    for (t, mut a) in low_actions.into_iter().enumerate() {
        if a.object_id.is_some() || a.bbox.is_some() {
            interactions.push(Interaction {
                t,
                object_id: a.object_id.take(),
                receptacle_id: a.receptacle_id.take(),
                bbox: a.bbox,
            });
        }
        let action = a.action.map_err(|name| {
            Rejection::new(
                Reason::UnknownAction,
                format!("plan.low_actions[{t}]: unknown action {name:?}"),
            )
        })?;
        if a.high_idx < 0 || a.high_idx as usize >= subgoals.len() {
            return Err(Rejection::new(
                Reason::HighIdxOutOfRange,
                format!(
                    "plan.low_actions[{t}].high_idx = {} but there are {} subgoals",
                    a.high_idx,
                    subgoals.len()
                ),
            ));
        }
        if let Some(prev) = low.last().map(|l: &LowAction| l.high_idx) {
            if (a.high_idx as usize) < prev {
                return Err(Rejection::new(
                    Reason::HighIdxOutOfRange,
                    format!(
                        "plan.low_actions[{t}].high_idx = {} decreases (the step before has {prev})",
                        a.high_idx
                    ),
                ));
            }
        }
        low.push(LowAction {
            action,
            high_idx: a.high_idx as usize,
        });
    }
    if let Some(Ok(poses)) = &raw.object_poses {
        for (i, p) in poses.iter().enumerate() {
            for (axis, v) in ["x", "y", "z"].iter().zip(p.position) {
                check_coord(format_args!("scene.object_poses[{i}].position.{axis}"), v)?;
            }
            if p.rotation.iter().any(|r| !r.is_finite()) {
                return Err(Rejection::new(
                    Reason::BadField,
                    format!("scene.object_poses[{i}].rotation is not finite"),
                ));
            }
        }
    }
    Ok(Parsed::Episode(Box::new(Episode {
        task_id,
        task_type,
        floor_plan,
        init,
        init_y: y,
        subgoals,
        has_end,
        low,
        annotations: anns,
        pddl: raw.pddl,
        object_poses: if full { raw.object_poses } else { None },
        interactions,
    })))
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn minimal(task_id: &str, low: &str, high: &str) -> String {
        format!(
            r#"{{"task_id": "{task_id}", "task_type": "pick_and_place_simple",
            "images": [{{"x": [1, 2, [3]]}}],
            "scene": {{"floor_plan": "FloorPlan1", "init_action": {{"x": -0.75, "y": 0.9, "z": 1.5, "rotation": 90, "horizon": 30}}}},
            "plan": {{"high_pddl": [{high}], "low_actions": [{low}]}},
            "turk_annotations": {{"anns": [{{"high_descs": ["go", "pick"], "task_desc": "do it"}}]}}}}"#
        )
    }

    const HIGH: &str = r#"{"discrete_action": {"action": "GotoLocation"}, "planner_action": {"action": "GotoLocation", "location": "loc|-2|6|1|30"}},
        {"discrete_action": {"action": "PickupObject"}, "planner_action": {"action": "PickupObject"}},
        {"discrete_action": {"action": "NoOp"}, "planner_action": {"action": "End"}}"#;
    const LOW: &str = r#"{"high_idx": 0, "discrete_action": {"action": "MoveAhead_25", "args": {"mask": [[1, 2]]}}},
        {"high_idx": 1, "discrete_action": {"action": "PickupObject"}}"#;

    #[test]
    fn parses_a_minimal_episode() {
        let Parsed::Episode(e) = parse(minimal("trial_1", LOW, HIGH).as_bytes()).unwrap() else {
            panic!("expected an episode")
        };
        assert_eq!(
            e.init,
            Pose {
                gx: -3,
                gz: 6,
                rotation: 90,
                horizon: 30
            }
        );
        assert!(e.has_end);
        assert_eq!(e.subgoals.len(), 2);
        assert_eq!(
            e.subgoals[0].location,
            Some(GridGoal {
                gx: -2,
                gz: 6,
                dir: 1,
                horizon: 30
            })
        );
        assert_eq!(
            e.low[1],
            LowAction {
                action: Action::PickupObject,
                high_idx: 1
            }
        );
    }

    fn reason(text: &str) -> Reason {
        parse(text.as_bytes()).unwrap_err().reason
    }

    #[test]
    fn rejections_name_their_reason() {
        let ok = minimal("trial_1", LOW, HIGH);
        assert_eq!(reason(&ok[..ok.len() - 10]), Reason::InvalidJson);
        assert_eq!(reason(&minimal("../x", LOW, HIGH)), Reason::BadTaskId);
        assert_eq!(
            reason(&minimal("t", &LOW.replace("MoveAhead_25", "Fly"), HIGH)),
            Reason::UnknownAction
        );
        assert_eq!(
            reason(&minimal(
                "t",
                &LOW.replace("\"high_idx\": 1", "\"high_idx\": 2"),
                HIGH
            )),
            Reason::HighIdxOutOfRange
        );
        assert_eq!(
            reason(&ok.replace("\"rotation\": 90", "\"rotation\": 45")),
            Reason::BadRotation
        );
        assert_eq!(
            reason(&ok.replace("\"horizon\": 30", "\"horizon\": 75")),
            Reason::BadHorizon
        );
        assert_eq!(
            reason(&ok.replace("\"horizon\": 30", "\"horizon\": 10")),
            Reason::BadHorizon
        );
        assert_eq!(
            reason(&ok.replace("\"x\": -0.75", "\"x\": 1e3")),
            Reason::BadCoordinate
        );
        assert_eq!(
            reason(&ok.replace("\"x\": -0.75", "\"x\": \"a\"")),
            Reason::BadField
        );
        assert_eq!(
            reason(&ok.replace("\"task_desc\"", "\"desc\"")),
            Reason::BadField
        );
        assert_eq!(
            reason(&ok.replace("loc|-2|6|1|30", "loc|-2|6")),
            Reason::BadField
        );
        let mut bad_utf8 = ok.clone().into_bytes();
        bad_utf8[40] = 0xff;
        assert_eq!(parse(&bad_utf8).unwrap_err().reason, Reason::InvalidUtf8);
        // UTF-8 is checked inside the strings the reader reads and those it
        // skips, outside strings by the grammar, and the message is the
        // whole-file check's, whatever else is wrong with the file.
        let with = |at: &str, bytes: &[u8]| {
            let (a, b) = ok.split_once(at).expect("marker");
            [a.as_bytes(), at.as_bytes(), bytes, b.as_bytes()].concat()
        };
        for bytes in [
            &b"\xff"[..],
            b"\xc0\x80",
            b"\xed\xa0\x80",
            b"\xe2\x82",
            b"\xf4\x90\x80\x80",
        ] {
            for at in [
                "\"do it",
                "\"x",
                "\"images\": [",
                "\"trial_1",
                "\"task_desc",
            ] {
                let text = with(at, bytes);
                let e = parse(&text).unwrap_err();
                let want = std::str::from_utf8(&text).unwrap_err().valid_up_to();
                assert_eq!(e.reason, Reason::InvalidUtf8, "{bytes:?} after {at}");
                assert_eq!(e.detail, format!("invalid UTF-8 at byte {want}"));
            }
        }
        for good in ["é", "€", "😀"] {
            for at in ["\"do it", "\"x"] {
                let text = with(at, good.as_bytes());
                assert!(parse(&text).is_ok(), "{good} after {at}");
            }
        }
        let deep = format!("{}{}", "[".repeat(200), "]".repeat(200));
        let nested = ok.replace("[{\"x\": [1, 2, [3]]}]", &deep);
        assert_eq!(reason(&nested), Reason::InvalidJson);
        // A whole file that is a deep array is not JSON to the parser either.
        assert_eq!(reason(&deep), Reason::InvalidJson);
        assert_eq!(reason("[1]"), Reason::BadField);
        // A field found missing after the whole file was read.
        let no_plan_list = ok.replace("\"high_pddl\"", "\"high\"");
        let e = parse(no_plan_list.as_bytes()).unwrap_err();
        assert_eq!(e.reason, Reason::BadField);
        assert_eq!(e.detail, "missing field `plan.high_pddl`");
        // A wrong type early does not hide broken syntax later.
        let broken = ok
            .replace("\"task_id\": \"trial_1\"", "\"task_id\": 5")
            .replace("\"do it\"}]}}", "\"do it\"}]}");
        assert_eq!(reason(&broken), Reason::InvalidJson);
    }

    #[test]
    fn full_parse_reads_scene_objects_and_boxes() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(
            "fixtures/alfred/valid_seen/pick_and_place_simple-SprayBottle-None-Toilet-418/trial_T20190906_190942_706186/traj_data.json",
        );
        let bytes = std::fs::read(path).unwrap();
        let Parsed::Episode(lite) = parse(&bytes).unwrap() else {
            panic!()
        };
        // The lite parse keeps the objects the actions name (for
        // `steps.held_object`), without boxes or the scene's poses.
        assert!(lite.object_poses.is_none());
        assert!(!lite.interactions.is_empty());
        assert!(lite.interactions.iter().all(|i| i.bbox.is_none()));
        let Parsed::Episode(e) = parse_full(&bytes).unwrap() else {
            panic!()
        };
        let poses = e.object_poses.as_ref().unwrap().as_ref().unwrap();
        assert!(!poses.is_empty());
        let pick = e
            .interactions
            .iter()
            .find(|i| e.low[i.t].action == Action::PickupObject)
            .unwrap();
        assert!(pick
            .object_id
            .as_deref()
            .unwrap()
            .starts_with("SprayBottle|"));
        let [x1, y1, x2, y2] = pick.bbox.unwrap();
        assert!(x1 <= x2 && y1 <= y2);
        let put = e
            .interactions
            .iter()
            .find(|i| e.low[i.t].action == Action::PutObject)
            .unwrap();
        assert!(put.receptacle_id.as_deref().unwrap().starts_with("Toilet|"));
    }

    #[test]
    fn lite_parse_checks_object_poses_without_keeping_names() {
        let with = |poses: &str| {
            minimal("trial_1", LOW, HIGH).replace(
                "\"horizon\": 30}",
                &format!("\"horizon\": 30}}, \"object_poses\": [{poses}]"),
            )
        };
        let good = with(r#"{"objectName": "Mug_1", "position": {"x": 1, "y": 2, "z": 3}}"#);
        let Parsed::Episode(e) = parse_full(good.as_bytes()).unwrap() else {
            panic!()
        };
        assert_eq!(e.object_poses.unwrap().unwrap()[0].object_name, "Mug_1");
        assert!(matches!(parse(good.as_bytes()), Ok(Parsed::Episode(_))));
        // A name that is not a string: an error kept for the panoramas
        // (which reject the episode), never a rejection of the parse, and
        // what follows it is still read.
        let bad = with(r#"{"objectName": 5, "position": {"x": 1, "y": 2, "z": 3}}"#);
        let Parsed::Episode(e) = parse_full(bad.as_bytes()).unwrap() else {
            panic!()
        };
        assert!(e.object_poses.unwrap().unwrap_err().contains("objectName"));
        assert_eq!(e.low.len(), 2);
        assert!(matches!(parse(bad.as_bytes()), Ok(Parsed::Episode(_))));
        // Both parses reject `text` for `reason`.
        let both_reject = |text: &str, reason: Reason| {
            assert_eq!(parse(text.as_bytes()).unwrap_err().reason, reason);
            assert_eq!(parse_full(text.as_bytes()).unwrap_err().reason, reason);
        };
        // Broken syntax inside it is still invalid JSON.
        both_reject(
            &with(r#"{"objectName": 5, "position": {"x": 1,, "y": 2}}"#),
            Reason::InvalidJson,
        );
        // A coordinate beyond f64 rejects the episode in both.
        both_reject(
            &with(r#"{"objectName": "Mug_1", "position": {"x": 1e400, "y": 2, "z": 3}}"#),
            Reason::BadCoordinate,
        );
    }

    #[test]
    fn no_plan_is_an_expected_skip() {
        let text = r#"{"task_id": "trial_T1", "scene": {"floor_plan": "FloorPlan5",
            "init_action": {"x": 0, "y": 0.9, "z": 0, "rotation": 0, "horizon": 30}},
            "turk_annotations": {"anns": [{"high_descs": [], "task_desc": "x"}]}}"#;
        assert_eq!(
            parse(text.as_bytes()).unwrap(),
            Parsed::NoPlan {
                task_id: "trial_T1".into(),
                floor_plan: "FloorPlan5".into(),
                n_annotations: 1
            }
        );
    }
}
