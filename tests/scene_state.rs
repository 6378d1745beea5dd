//! The proxy world follows the expert (contract §4, scene state) on the
//! fixture's stack_and_place episode: it picks up a pan (t = 15), puts it on
//! a counter (t = 25), picks up an apple (t = 26), puts it into the pan
//! (t = 27), picks up a knife (t = 33) and slices the apple (t = 37, the
//! last step).

mod common;

use std::collections::BTreeMap;

use arrow::array::{Array, AsArray};
use arrow::datatypes::{Int32Type, Int8Type};
use common::*;

const TASK: &str = "trial_T20190909_002950_338362";
const PAN: &str = "Pan|-01.08|+00.95|-01.53";
const APPLE: &str = "Apple|+01.41|+01.20|-01.00";
const KNIFE: &str = "Knife|+00.15|+00.95|-01.66";
const EPISODE: &str = "fixtures/alfred/valid_seen/pick_and_place_with_movable_recep-AppleSliced-Pan-CounterTop-8/trial_T20190909_002950_338362/traj_data.json";

/// (t, view) -> object id -> its box (x1, y1, x2, y2), for the episode.
type Boxes = BTreeMap<(i32, i8), BTreeMap<String, [i16; 4]>>;

fn boxes(pano: &arrow::array::RecordBatch) -> Boxes {
    let task = pano.column_by_name("task_id").unwrap().as_string::<i32>();
    let t = pano
        .column_by_name("t")
        .unwrap()
        .as_primitive::<Int32Type>();
    let view = pano
        .column_by_name("view")
        .unwrap()
        .as_primitive::<Int8Type>();
    let dets = pano.column_by_name("detections").unwrap().as_list::<i32>();
    let mut out = BTreeMap::new();
    for i in 0..pano.num_rows() {
        if task.value(i) != TASK {
            continue;
        }
        let d = dets.value(i);
        let s = d.as_struct();
        let ids = s.column_by_name("object_id").unwrap().as_string::<i32>();
        let c = |n: &str| {
            s.column_by_name(n)
                .unwrap()
                .as_primitive::<arrow::datatypes::Int16Type>()
                .clone()
        };
        let (x1, y1, x2, y2) = (c("x1"), c("y1"), c("x2"), c("y2"));
        let in_view = (0..s.len())
            .map(|k| {
                (
                    ids.value(k).to_string(),
                    [x1.value(k), y1.value(k), x2.value(k), y2.value(k)],
                )
            })
            .collect();
        out.insert((t.value(i), view.value(i)), in_view);
    }
    out
}

#[test]
fn held_placed_and_sliced_objects_follow_the_expert() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().to_str().unwrap();
    let (code, _, err) = run(&["panoramas", "-q", "--steps", "all", "--out", out]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = run(&["labels", "-q", "--out", out]);
    assert_eq!(code, 0, "{err}");

    // steps.held_object: what the agent holds before each step.
    let steps = concat(&read_table(&tmp.path().join("steps")));
    let task = steps.column_by_name("task_id").unwrap().as_string::<i32>();
    let st = steps
        .column_by_name("t")
        .unwrap()
        .as_primitive::<Int32Type>();
    let held_col = steps
        .column_by_name("held_object")
        .unwrap()
        .as_string::<i32>();
    let mut held: BTreeMap<i32, Option<String>> = BTreeMap::new();
    for i in 0..steps.num_rows() {
        if task.value(i) == TASK {
            let h = (!held_col.is_null(i)).then(|| held_col.value(i).to_string());
            held.insert(st.value(i), h);
        }
    }
    assert_eq!(held.len(), 38);
    let expect = |t: i32| match t {
        16..=25 => Some(PAN),
        27 => Some(APPLE),
        34..=37 => Some(KNIFE),
        _ => None,
    };
    for (t, h) in &held {
        assert_eq!(h.as_deref(), expect(*t), "held_object at t = {t}");
    }

    let pano = concat(&read_table(&tmp.path().join("panoramas")));
    let dets = boxes(&pano);
    let seen = |id: &str, ts: std::ops::RangeInclusive<i32>| {
        dets.iter()
            .filter(|((t, _), ids)| ts.contains(t) && ids.contains_key(id))
            .count()
    };
    // Before the pickup the pan is on the stove and seen; held, never.
    assert!(seen(PAN, 0..=15) > 0, "the pan is visible before t = 15");
    assert_eq!(seen(PAN, 16..=25), 0, "the held pan is not detected");
    // Every view of every step while something is held: never that object.
    let mut checked = 0;
    for ((t, _), ids) in &dets {
        if let Some(Some(h)) = held.get(t) {
            assert!(!ids.contains_key(h), "{h} detected at t = {t}");
            checked += 1;
        }
    }
    assert!(checked > 100, "{checked} views checked");
    // Put on the counter at t = 25: from t = 26 on it lies in front of the
    // agent, which put it down, and is seen straight away.
    assert!(
        dets[&(26, 0)].contains_key(PAN),
        "the pan is on the counter after the put: {:?}",
        dets[&(26, 0)]
    );
    // The apple: picked up at 26 (gone at 27), put into the pan at 27, back
    // from 28 on, in the pan; the knife held from 34.
    assert!(seen(APPLE, 0..=26) > 0);
    assert_eq!(seen(APPLE, 27..=27), 0);
    assert!(seen(APPLE, 28..=37) > 0, "the apple is in the pan");
    assert!(seen(KNIFE, 0..=33) > 0);
    assert_eq!(seen(KNIFE, 34..=37), 0);

    // The apple lies in the pan where the pan now is: their boxes in
    // view 0 at t = 28 overlap.
    let b = &dets[&(28, 0)];
    let (pan, apple) = (b[PAN], b[APPLE]);
    assert!(
        apple[0] <= pan[2] && pan[0] <= apple[2] && apple[1] <= pan[3] && pan[1] <= apple[3],
        "apple {apple:?} in pan {pan:?}"
    );
}

#[test]
fn the_slices_replace_the_apple_after_the_slice() {
    use alfred_prep::alfred::traj::{parse_full, Parsed};
    use alfred_prep::detect::{oracle::OracleDetector, Detector};
    use alfred_prep::geometry::view_camera;
    use alfred_prep::render::{proxy::ProxyRenderer, Renderer};
    use alfred_prep::scene::sizes::SizeTable;
    use alfred_prep::scene::state::EpisodeScene;
    use alfred_prep::scene::{assemble, FloorPlans};

    let bytes = std::fs::read(root().join(EPISODE)).unwrap();
    let Parsed::Episode(ep) = parse_full(&bytes).unwrap() else {
        panic!("an episode with a plan")
    };
    let plans = FloorPlans::new(&root().join("fixtures/layouts"), 64 << 20);
    let fp = plans.get(&ep.floor_plan);
    let (layout, receptacles) = fp.as_ref().as_ref().unwrap();
    let sizes = SizeTable::embedded();
    let scene = assemble(&ep, receptacles, layout, &sizes, None).unwrap();
    // No slice exists before the slice.
    assert!(scene.objects.iter().all(|o| !o.id.contains("Sliced")));
    let (poses, _) = alfred_prep::replay::replay(&ep);
    let mut walk = EpisodeScene::new(&ep, scene, &poses, &sizes);
    let before = walk.at(37).scene().clone();
    let cam = view_camera(&poses[37], ep.init_y, 0);
    let ids_in = |scene: &alfred_prep::scene::Scene| -> Vec<String> {
        let frame = ProxyRenderer.render(scene, &cam, false);
        OracleDetector
            .detect(scene, &frame)
            .into_iter()
            .map(|d| d.object_id)
            .collect()
    };
    // At the slice the whole apple is what the agent sees.
    assert!(ids_in(&before).iter().any(|d| d == APPLE));
    // After it (state past the last step): the apple is gone, its slices
    // (the size table's count for AppleSliced) lie where it was, in the pan.
    let after = walk.at(38).scene().clone();
    let count = sizes.slice_rule("AppleSliced").unwrap().count;
    let slices: Vec<_> = after
        .objects
        .iter()
        .filter(|o| o.class == "AppleSliced" && !o.hidden)
        .collect();
    assert_eq!(slices.len(), count as usize);
    for (i, s) in slices.iter().enumerate() {
        assert_eq!(s.id, format!("{APPLE}|AppleSliced_{}", i + 1));
    }
    let apple = after.objects.iter().find(|o| o.id == APPLE).unwrap();
    assert!(apple.hidden);
    let seen = ids_in(&after);
    assert!(!seen.iter().any(|d| d == APPLE), "{seen:?}");
    assert!(
        seen.iter().any(|d| d.contains("AppleSliced")),
        "a slice is seen where the apple was: {seen:?}"
    );
    // The slices are in the pan (drawn over it), near where the apple was.
    let pan = after.objects.iter().position(|o| o.id == PAN).unwrap();
    for s in &slices {
        assert_eq!(s.container, apple.container);
        let d = (0..3)
            .map(|a| (s.center[a] - apple.center[a]).powi(2))
            .sum::<f64>();
        assert!(
            d.sqrt() < 0.3,
            "{} is {:.2} m from the apple",
            s.id,
            d.sqrt()
        );
    }
    assert_eq!(apple.container, Some(pan));
}
