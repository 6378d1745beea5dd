//! The wire reader: the fields of `traj_data.json` the stages read, pulled
//! from the text as found there (types checked, values not yet validated).
//! Fields no stage reads (`images`, the RLE `mask`s, most of `api_action`)
//! are skipped by [`crate::alfred::json::Reader`] without building values,
//! while the whole file is still checked against the JSON grammar.

use super::{Annotation, ObjectPose, PddlParams};
use crate::alfred::json::{self, JsonError, Kind, Reader};

/// The fields of `traj_data.json` the stages read, as found in the file.
#[derive(Default)]
pub(super) struct RawTraj {
    pub(super) task_id: Option<String>,
    pub(super) task_type: Option<String>,
    pub(super) floor_plan: Option<String>,
    pub(super) init: Option<RawInit>,
    pub(super) plan: Option<RawPlan>,
    pub(super) anns: Option<Vec<Annotation>>,
    pub(super) pddl: Option<PddlParams>,
    pub(super) object_poses: Option<Result<Vec<ObjectPose>, String>>,
}

#[derive(Default)]
pub(super) struct RawInit {
    pub(super) x: Option<f64>,
    pub(super) y: Option<f64>,
    pub(super) z: Option<f64>,
    pub(super) rotation: Option<f64>,
    pub(super) horizon: Option<f64>,
}

#[derive(Default)]
pub(super) struct RawPlan {
    pub(super) high_pddl: Option<Vec<RawHigh>>,
    pub(super) low_actions: Option<Vec<RawLow>>,
}

#[derive(Default)]
pub(super) struct RawHigh {
    pub(super) discrete_action: Option<String>,
    pub(super) planner_action: Option<String>,
    pub(super) location: Option<String>,
}

pub(super) struct RawLow {
    pub(super) high_idx: i64,
    /// The action, or the unknown name it had.
    pub(super) action: Result<super::Action, String>,
    pub(super) object_id: Option<String>,
    pub(super) receptacle_id: Option<String>,
    pub(super) bbox: Option<[i32; 4]>,
}

fn xyz(r: &mut Reader, what: &str) -> json::Result<[f64; 3]> {
    let mut v = [None; 3];
    r.object(what, |r, k| {
        let i = match k {
            b"x" => 0,
            b"y" => 1,
            b"z" => 2,
            _ => return r.skip(),
        };
        v[i] = Some(r.f64(what)?);
        Ok(())
    })?;
    match v {
        [Some(x), Some(y), Some(z)] => Ok([x, y, z]),
        _ => Err(missing(&format!("{what}.x/y/z"))),
    }
}

/// `scene.object_poses`; without `names` (the lite parse, which only checks
/// the coordinates) the names are checked to be strings but not kept.
fn object_poses(r: &mut Reader, names: bool) -> json::Result<Vec<ObjectPose>> {
    let mut out = Vec::new();
    r.array("scene.object_poses", |r, i| {
        let (mut name, mut pos, mut rot) = (None, None, None);
        r.object("scene.object_poses[]", |r, k| {
            match k {
                b"objectName" if names => name = Some(r.string("scene.object_poses[].objectName")?),
                b"objectName" => {
                    r.check_string("scene.object_poses[].objectName")?;
                    name = Some(String::new());
                }
                b"position" => pos = Some(xyz(r, "scene.object_poses[].position")?),
                b"rotation" => rot = Some(xyz(r, "scene.object_poses[].rotation")?),
                _ => r.skip()?,
            }
            Ok(())
        })?;
        let (Some(object_name), Some(position)) = (name, pos) else {
            return Err(missing(&format!(
                "scene.object_poses[{i}].objectName or .position"
            )));
        };
        out.push(ObjectPose {
            object_name,
            position,
            rotation: rot.unwrap_or([0.0; 3]),
        });
        Ok(())
    })?;
    Ok(out)
}

fn missing(field: &str) -> JsonError {
    JsonError::Type {
        msg: format!("missing field `{field}`"),
    }
}

pub(super) fn need<T>(v: Option<T>, field: &str) -> json::Result<T> {
    v.ok_or_else(|| missing(field))
}

/// Reads an object that holds only an `action` string we need.
fn action_of(r: &mut Reader, what: &str) -> json::Result<(Option<String>, Option<String>)> {
    let mut action = None;
    let mut location = None;
    r.object(what, |r, k| match k {
        b"action" => {
            action = Some(r.string(what)?);
            Ok(())
        }
        b"location" => {
            location = r.opt_string(what)?;
            Ok(())
        }
        _ => r.skip(),
    })?;
    Ok((action, location))
}

/// Reads the fields the stages need from the whole text (`full`: also the
/// scene's objects and the interactions' boxes).
pub(super) fn read_traj(text: &[u8], full: bool) -> json::Result<RawTraj> {
    let mut r = Reader::new(text);
    let mut t = RawTraj::default();
    r.object("traj_data", |r, k| {
        match k {
            b"task_id" => t.task_id = Some(r.string("task_id")?),
            b"task_type" => t.task_type = Some(r.string("task_type")?),
            b"scene" => read_scene(r, &mut t, full)?,
            b"plan" if r.peek()? == Kind::Null => r.skip()?,
            b"plan" => t.plan = Some(read_plan(r, full)?),
            b"pddl_params" if r.peek()? == Kind::Object => t.pddl = Some(read_pddl(r)?),
            b"turk_annotations" => read_annotations(r, &mut t.anns)?,
            _ => r.skip()?,
        }
        Ok(())
    })?;
    r.end()?;
    Ok(t)
}

/// `scene`: the floor plan, the initial pose and the objects.
fn read_scene(r: &mut Reader, t: &mut RawTraj, full: bool) -> json::Result<()> {
    r.object("scene", |r, k| {
        match k {
            b"floor_plan" => t.floor_plan = Some(r.string("scene.floor_plan")?),
            b"object_poses" => {
                // Only the panoramas need it: a bad value is kept as an
                // error for them, not a rejection of the episode (its
                // coordinates are checked for every stage, and the lite
                // parse drops it after).
                let mark = r.mark();
                t.object_poses = Some(match object_poses(r, full) {
                    Ok(v) => Ok(v),
                    Err(e @ JsonError::Syntax { .. }) => return Err(e),
                    Err(JsonError::Type { msg }) => {
                        // The reader stopped inside the value: back to its
                        // start, and over it whole (its syntax checked).
                        r.rewind(mark);
                        r.skip()?;
                        Err(msg)
                    }
                });
            }
            b"init_action" => t.init = Some(read_init(r)?),
            _ => r.skip()?,
        }
        Ok(())
    })
}

/// `scene.init_action`.
fn read_init(r: &mut Reader) -> json::Result<RawInit> {
    let mut ia = RawInit::default();
    r.object("scene.init_action", |r, k| {
        let (slot, what) = match k {
            b"x" => (&mut ia.x, "scene.init_action.x"),
            b"y" => (&mut ia.y, "scene.init_action.y"),
            b"z" => (&mut ia.z, "scene.init_action.z"),
            b"rotation" => (&mut ia.rotation, "scene.init_action.rotation"),
            b"horizon" => (&mut ia.horizon, "scene.init_action.horizon"),
            _ => return r.skip(),
        };
        *slot = Some(r.f64(what)?);
        Ok(())
    })?;
    Ok(ia)
}

/// `plan`: the subgoals and the expert's low actions.
fn read_plan(r: &mut Reader, full: bool) -> json::Result<RawPlan> {
    let mut plan = RawPlan::default();
    r.object("plan", |r, k| {
        match k {
            b"high_pddl" => {
                let mut v = Vec::new();
                r.array("plan.high_pddl", |r, _| {
                    v.push(read_high(r)?);
                    Ok(())
                })?;
                plan.high_pddl = Some(v);
            }
            b"low_actions" => {
                let mut v = Vec::new();
                r.array("plan.low_actions", |r, t| {
                    v.push(read_low(r, t, full)?);
                    Ok(())
                })?;
                plan.low_actions = Some(v);
            }
            _ => r.skip()?,
        }
        Ok(())
    })?;
    Ok(plan)
}

/// One `plan.high_pddl[]`.
fn read_high(r: &mut Reader) -> json::Result<RawHigh> {
    let mut h = RawHigh::default();
    r.object("plan.high_pddl[]", |r, k| {
        match k {
            b"discrete_action" => {
                h.discrete_action = action_of(r, "plan.high_pddl[].discrete_action")?.0
            }
            b"planner_action" => {
                let (a, loc) = action_of(r, "plan.high_pddl[].planner_action")?;
                h.planner_action = a;
                h.location = loc;
            }
            _ => r.skip()?,
        }
        Ok(())
    })?;
    Ok(h)
}

/// One `plan.low_actions[t]`.
fn read_low(r: &mut Reader, t: usize, full: bool) -> json::Result<RawLow> {
    let mut high_idx = None;
    let mut action = None;
    let (mut object_id, mut receptacle_id, mut bbox) = (None, None, None);
    r.object("plan.low_actions[]", |r, k| {
        match k {
            b"high_idx" => high_idx = Some(r.i64("plan.low_actions[].high_idx")?),
            b"discrete_action" => r.object("plan.low_actions[].discrete_action", |r, k| {
                match k {
                    b"action" => {
                        let name = r.str("plan.low_actions[].discrete_action.action")?;
                        action =
                            Some(super::Action::from_name(&name).ok_or_else(|| name.into_owned()))
                    }
                    b"args" if full && r.peek()? == Kind::Object => {
                        if let Some(b) = read_bbox_args(r)? {
                            bbox = b;
                        }
                    }
                    _ => r.skip()?,
                }
                Ok(())
            })?,
            b"api_action" if r.peek()? == Kind::Object => r.object("api_action", |r, k| {
                match (k, r.peek()?) {
                    (b"objectId", Kind::String) => object_id = Some(r.string("objectId")?),
                    (b"receptacleObjectId", Kind::String) => {
                        receptacle_id = Some(r.string("receptacleObjectId")?)
                    }
                    _ => r.skip()?,
                }
                Ok(())
            })?,
            _ => r.skip()?,
        }
        Ok(())
    })?;
    let (Some(high_idx), Some(action)) = (high_idx, action) else {
        return Err(missing(&format!(
            "plan.low_actions[{t}].high_idx or .discrete_action.action"
        )));
    };
    Ok(RawLow {
        high_idx,
        action,
        object_id,
        receptacle_id,
        bbox,
    })
}

/// `discrete_action.args`: the stored box of the target when it is four
/// numbers, `Some(None)` when it is something else, `None` when there is
/// no `bbox` (read leniently: only the calibration uses it).
fn read_bbox_args(r: &mut Reader) -> json::Result<Option<Option<[i32; 4]>>> {
    let mut bbox = None;
    r.object("args", |r, k| {
        if k != b"bbox" || r.peek()? != Kind::Array {
            return r.skip();
        }
        let mut b = Vec::with_capacity(4);
        r.array("bbox", |r, _| {
            if r.peek()? != Kind::Number {
                return r.skip();
            }
            // Pixels: far outside the image is no box.
            let v = r.f64("bbox")?;
            if v.abs() <= 1e4 {
                b.push(v as i32);
            }
            Ok(())
        })?;
        bbox = Some(<[i32; 4]>::try_from(b).ok());
        Ok(())
    })?;
    Ok(bbox)
}

/// `pddl_params`, read leniently (only the goal evaluation needs it).
fn read_pddl(r: &mut Reader) -> json::Result<PddlParams> {
    let mut p = PddlParams::default();
    r.object("pddl_params", |r, k| {
        match (k, r.peek()?) {
            (b"object_sliced", Kind::Bool) => {
                p.object_sliced = r.bool("pddl_params.object_sliced")?
            }
            (_, Kind::String) => {
                let v = r.string("pddl_params")?;
                match k {
                    b"object_target" => p.object_target = v,
                    b"parent_target" => p.parent_target = v,
                    b"toggle_target" => p.toggle_target = v,
                    b"mrecep_target" => p.mrecep_target = v,
                    _ => {}
                }
            }
            _ => r.skip()?,
        }
        Ok(())
    })?;
    Ok(p)
}

/// `turk_annotations.anns` into `out` (left alone without `anns`).
fn read_annotations(r: &mut Reader, out: &mut Option<Vec<Annotation>>) -> json::Result<()> {
    r.object("turk_annotations", |r, k| {
        if k != b"anns" {
            return r.skip();
        }
        let mut anns = Vec::new();
        r.array("turk_annotations.anns", |r, _| {
            let mut descs = None;
            let mut task_desc = None;
            r.object("turk_annotations.anns[]", |r, k| {
                match k {
                    b"high_descs" => {
                        let mut v = Vec::new();
                        r.array("high_descs", |r, _| {
                            v.push(r.string("turk_annotations.anns[].high_descs[]")?);
                            Ok(())
                        })?;
                        descs = Some(v);
                    }
                    b"task_desc" => {
                        task_desc = Some(r.string("turk_annotations.anns[].task_desc")?)
                    }
                    _ => r.skip()?,
                }
                Ok(())
            })?;
            anns.push(Annotation {
                high_descs: need(descs, "turk_annotations.anns[].high_descs")?,
                task_desc: need(task_desc, "turk_annotations.anns[].task_desc")?,
            });
            Ok(())
        })?;
        *out = Some(anns);
        Ok(())
    })
}
