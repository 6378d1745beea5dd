//! Goal conditions per task type, ported from ALFRED `env/tasks.py`, over
//! the final THOR object metadata stored with a rollout.

use std::collections::HashSet;

/// One object of THOR's metadata, with the fields the checks read.
#[derive(Debug, Clone, PartialEq, Default, serde::Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct ThorObject {
    /// THOR objectId.
    pub object_id: String,
    /// Can be picked up.
    pub pickupable: bool,
    /// Is a receptacle.
    pub receptacle: bool,
    /// Can be toggled.
    pub toggleable: bool,
    /// Objects inside, or None (the field is required; its value may be
    /// null).
    #[serde(deserialize_with = "required_nullable")]
    pub receptacle_object_ids: Option<Vec<String>>,
    /// Receptacles holding it, or None (required, may be null).
    #[serde(deserialize_with = "required_nullable")]
    pub parent_receptacles: Option<Vec<String>>,
    /// Toggled on.
    pub is_toggled: bool,
    /// Visible to the agent.
    pub visible: bool,
}

/// A field that must be present but may be `null` (serde reads a missing
/// `Option` as `None` unless the field has its own deserializer).
fn required_nullable<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<Option<Vec<String>>, D::Error> {
    serde::Deserialize::deserialize(d)
}

/// The final state of an episode.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FinalState {
    /// `metadata.objects`.
    pub objects: Vec<ThorObject>,
    /// `metadata.inventoryObjects[].objectId`.
    pub inventory: Vec<String>,
    /// Objects ALFRED's ThorEnv saw heated.
    pub heated: HashSet<String>,
    /// Objects seen cooled.
    pub cooled: HashSet<String>,
    /// Objects seen cleaned.
    pub cleaned: HashSet<String>,
}

/// `pddl_params` of an episode.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Targets {
    /// `object_target` (+ `Sliced` when `object_sliced`).
    pub object: String,
    /// `parent_target`.
    pub parent: String,
    /// `toggle_target`.
    pub toggle: String,
    /// `mrecep_target`.
    pub mrecep: String,
}

#[derive(Clone, Copy)]
enum Prop {
    Pickupable,
    Receptacle,
    Toggleable,
}

/// ALFRED `get_objects_with_name_and_prop`: substring of the objectId.
fn with_name_and_prop<'a>(name: &str, prop: Prop, s: &'a FinalState) -> Vec<&'a ThorObject> {
    s.objects
        .iter()
        .filter(|o| {
            o.object_id.contains(name)
                && match prop {
                    Prop::Pickupable => o.pickupable,
                    Prop::Receptacle => o.receptacle,
                    Prop::Toggleable => o.toggleable,
                }
        })
        .collect()
}

fn inside(r: &ThorObject, id: &str) -> bool {
    r.receptacle_object_ids
        .as_ref()
        .is_some_and(|ids| ids.iter().any(|x| x == id))
}

/// (met, total) goal conditions for a task type, or `None` for an unknown type.
pub fn goal_conditions(task_type: &str, t: &Targets, s: &FinalState) -> Option<(u32, u32)> {
    let sliced = t.object.contains("Sliced");
    let pickupables = with_name_and_prop(&t.object, Prop::Pickupable, s);
    let n_sliced = pickupables
        .iter()
        .filter(|p| p.object_id.contains("Sliced"))
        .count() as u32;
    let receptacles = || with_name_and_prop(&t.parent, Prop::Receptacle, s);
    let mut met = 0u32;
    let mut total: u32;
    let slice_check = |met: &mut u32, total: &mut u32| {
        if sliced {
            *total += 1;
            *met += u32::from(n_sliced >= 1);
        }
    };
    match task_type {
        "pick_and_place_simple" => {
            total = 1;
            slice_check(&mut met, &mut total);
            let recs = receptacles();
            if pickupables
                .iter()
                .any(|p| recs.iter().any(|r| inside(r, &p.object_id)))
            {
                met += 1;
            }
        }
        "pick_two_obj_and_place" => {
            total = 2;
            if sliced {
                total += 2;
                met += n_sliced.min(2);
            }
            let best = receptacles()
                .iter()
                .map(|r| {
                    pickupables
                        .iter()
                        .filter(|p| inside(r, &p.object_id))
                        .count() as u32
                })
                .max()
                .unwrap_or(0);
            met += best.min(2);
        }
        "look_at_obj_in_light" => {
            total = 2;
            slice_check(&mut met, &mut total);
            let toggles = with_name_and_prop(&t.toggle, Prop::Toggleable, s);
            if toggles.iter().any(|o| o.is_toggled && o.visible) {
                met += 1;
            }
            if s.inventory
                .first()
                .is_some_and(|id| pickupables.iter().any(|p| &p.object_id == id))
            {
                met += 1;
            }
        }
        "pick_heat_then_place_in_recep"
        | "pick_cool_then_place_in_recep"
        | "pick_clean_then_place_in_recep" => {
            total = 3;
            slice_check(&mut met, &mut total);
            let done = match task_type {
                "pick_heat_then_place_in_recep" => &s.heated,
                "pick_cool_then_place_in_recep" => &s.cooled,
                _ => &s.cleaned,
            };
            let recs = receptacles();
            let in_place: Vec<&str> = pickupables
                .iter()
                .flat_map(|p| {
                    recs.iter()
                        .filter(|r| inside(r, &p.object_id))
                        .map(|_| p.object_id.as_str())
                })
                .collect();
            let processed: Vec<&str> = pickupables
                .iter()
                .filter(|p| done.contains(&p.object_id))
                .map(|p| p.object_id.as_str())
                .collect();
            met += u32::from(!in_place.is_empty());
            met += u32::from(!processed.is_empty());
            met += u32::from(in_place.iter().any(|id| processed.contains(id)));
        }
        "pick_and_place_with_movable_recep" => {
            total = 3;
            slice_check(&mut met, &mut total);
            let recs = receptacles();
            let movables = with_name_and_prop(&t.mrecep, Prop::Pickupable, s);
            let pickup_in_place = pickupables
                .iter()
                .any(|p| movables.iter().any(|m| inside(m, &p.object_id)));
            let movable_in_place = movables
                .iter()
                .any(|m| recs.iter().any(|r| inside(r, &m.object_id)));
            met += u32::from(pickup_in_place);
            met += u32::from(movable_in_place);
            let stacked = movables.iter().any(|m| {
                let (Some(_), Some(parents)) = (&m.receptacle_object_ids, &m.parent_receptacles)
                else {
                    return false;
                };
                pickupables.iter().any(|p| inside(m, &p.object_id))
                    && recs
                        .iter()
                        .any(|r| parents.iter().any(|x| x == &r.object_id))
            });
            met += u32::from(stacked);
        }
        _ => return None,
    }
    Some((met, total))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obj(id: &str) -> ThorObject {
        ThorObject {
            object_id: id.into(),
            ..ThorObject::default()
        }
    }

    fn pick(id: &str) -> ThorObject {
        ThorObject {
            pickupable: true,
            ..obj(id)
        }
    }

    fn recep(id: &str, contents: &[&str]) -> ThorObject {
        ThorObject {
            receptacle: true,
            receptacle_object_ids: Some(contents.iter().map(|s| s.to_string()).collect()),
            ..obj(id)
        }
    }

    fn targets(object: &str, parent: &str) -> Targets {
        Targets {
            object: object.into(),
            parent: parent.into(),
            ..Targets::default()
        }
    }

    #[test]
    fn pick_and_place_by_substring() {
        let s = FinalState {
            objects: vec![
                pick("ButterKnife|1|2|3"),
                recep("Drawer|0|0|0", &["ButterKnife|1|2|3"]),
            ],
            ..FinalState::default()
        };
        // "Knife" matches ButterKnife: ALFRED's substring rule.
        assert_eq!(
            goal_conditions("pick_and_place_simple", &targets("Knife", "Drawer"), &s),
            Some((1, 1))
        );
        assert_eq!(
            goal_conditions("pick_and_place_simple", &targets("Knife", "Fridge"), &s),
            Some((0, 1))
        );
        // Sliced targets add a condition, met when a slice exists.
        let sliced = FinalState {
            objects: vec![
                pick("Apple|1|1|1|AppleSliced_1"),
                recep("Fridge|0|0|0", &["Apple|1|1|1|AppleSliced_1"]),
            ],
            ..FinalState::default()
        };
        assert_eq!(
            goal_conditions(
                "pick_and_place_simple",
                &targets("AppleSliced", "Fridge"),
                &sliced
            ),
            Some((2, 2))
        );
        assert_eq!(
            goal_conditions("no_such_task", &targets("A", "B"), &s),
            None
        );
    }

    #[test]
    fn pick_two_counts_the_best_receptacle() {
        let s = FinalState {
            objects: vec![
                pick("Pen|1"),
                pick("Pen|2"),
                pick("Pencil|3"),
                recep("Desk|0", &["Pen|1"]),
                recep("Box|9", &["Pen|2", "Pencil|3"]),
            ],
            ..FinalState::default()
        };
        // Box holds two matches ("Pen" also matches Pencil): min(2, 2).
        assert_eq!(
            goal_conditions("pick_two_obj_and_place", &targets("Pen", "Box"), &s),
            Some((2, 2))
        );
        assert_eq!(
            goal_conditions("pick_two_obj_and_place", &targets("Pen", "Desk"), &s),
            Some((1, 2))
        );
        assert_eq!(
            goal_conditions("pick_two_obj_and_place", &targets("Pen", "Sofa"), &s),
            Some((0, 2))
        );
    }

    #[test]
    fn look_at_needs_the_light_on_and_the_object_held() {
        let lamp = ThorObject {
            toggleable: true,
            is_toggled: true,
            visible: true,
            ..obj("DeskLamp|1")
        };
        let mut s = FinalState {
            objects: vec![pick("AlarmClock|2"), lamp],
            inventory: vec!["AlarmClock|2".into()],
            ..FinalState::default()
        };
        let t = Targets {
            object: "AlarmClock".into(),
            toggle: "DeskLamp".into(),
            ..Targets::default()
        };
        assert_eq!(
            goal_conditions("look_at_obj_in_light", &t, &s),
            Some((2, 2))
        );
        s.objects[1].visible = false;
        s.inventory.clear();
        assert_eq!(
            goal_conditions("look_at_obj_in_light", &t, &s),
            Some((0, 2))
        );
    }

    #[test]
    fn heat_cool_clean_need_the_same_object_processed_and_placed() {
        let mut s = FinalState {
            objects: vec![
                pick("Egg|1"),
                pick("Egg|2"),
                recep("GarbageCan|0", &["Egg|1"]),
            ],
            ..FinalState::default()
        };
        let t = targets("Egg", "GarbageCan");
        s.heated.insert("Egg|2".into());
        // Placed (Egg|1) and heated (Egg|2), but not the same egg: 2 of 3.
        assert_eq!(
            goal_conditions("pick_heat_then_place_in_recep", &t, &s),
            Some((2, 3))
        );
        s.heated.insert("Egg|1".into());
        assert_eq!(
            goal_conditions("pick_heat_then_place_in_recep", &t, &s),
            Some((3, 3))
        );
        // Cooling is a different set.
        assert_eq!(
            goal_conditions("pick_cool_then_place_in_recep", &t, &s),
            Some((1, 3))
        );
        s.cleaned.insert("Egg|1".into());
        assert_eq!(
            goal_conditions("pick_clean_then_place_in_recep", &t, &s),
            Some((3, 3))
        );
    }

    #[test]
    fn movable_receptacle_stack() {
        let pan = ThorObject {
            pickupable: true,
            receptacle: true,
            receptacle_object_ids: Some(vec!["Apple|1|AppleSliced_1".into()]),
            parent_receptacles: Some(vec!["CounterTop|5".into()]),
            ..obj("Pan|3")
        };
        let s = FinalState {
            objects: vec![
                pick("Apple|1|AppleSliced_1"),
                pan,
                recep("CounterTop|5", &["Pan|3"]),
            ],
            ..FinalState::default()
        };
        let t = Targets {
            object: "AppleSliced".into(),
            parent: "CounterTop".into(),
            mrecep: "Pan".into(),
            ..Targets::default()
        };
        assert_eq!(
            goal_conditions("pick_and_place_with_movable_recep", &t, &s),
            Some((4, 4))
        );
        let t2 = Targets {
            parent: "Fridge".into(),
            ..t
        };
        assert_eq!(
            goal_conditions("pick_and_place_with_movable_recep", &t2, &s),
            Some((2, 4))
        );
    }
}
