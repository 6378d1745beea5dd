//! Slice layouts refined in the loop (atlas fit 8): each atlas asset's
//! slice layout, fitted from back-projections at the whole's depth, is
//! moved and stretched along the whole's cut as a whole, by the proxy's
//! own renderer: the candidate that draws train's first slice pickups of
//! that asset best (THOR's box centre inside, then IoU) is kept. A slice's
//! stored box is the part the other slices leave visible, so only drawing
//! them all, with the z-buffer, says where the layout lies.

use std::collections::BTreeMap;
use std::sync::Arc;

use rayon::prelude::*;

use crate::alfred::traj::Episode;
use crate::detect::oracle::OracleDetector;
use crate::detect::Detector;
use crate::geometry::Action;
use crate::geometry::{view_camera, Camera};
use crate::render::proxy::ProxyRenderer;
use crate::render::Renderer;
use crate::replay::replay;
use crate::scene::atlas::{mm, to_local, Atlas};
use crate::scene::sizes::SizeTable;
use crate::scene::state::{is_slice_id, slice_center, EpisodeScene, Placed};
use crate::scene::Scene;

/// Spacing scales tried, about the layout's middle depth.
const SCALES: [f64; 5] = [0.5, 0.75, 1.0, 1.5, 2.0];
/// Shifts along the cut tried, metres.
const SHIFTS: [f64; 5] = [-0.03, -0.015, 0.0, 0.015, 0.03];
/// Height shifts tried, metres.
const LIFTS: [f64; 3] = [-0.02, 0.0, 0.02];
/// How much better than the fitted layout (centres inside, plus half the
/// IoU summed) a candidate must draw train's pickups to replace it.
const MARGIN: f64 = 0.25;

/// One first pickup of a slice lying where its whole was cut, as the
/// proxy scene stands at that step.
#[derive(Clone)]
pub struct SliceView {
    /// Floor plan.
    pub plan: String,
    /// The whole's asset.
    pub asset: String,
    /// The scene before the pickup.
    pub scene: Scene,
    /// Objects of `scene` that are slices of the whole still in place,
    /// with their indices.
    pub slices: Vec<(usize, u32)>,
    /// The picked slice (an object of `scene`).
    pub target: usize,
    /// The whole's centre and yaw when cut.
    pub whole: ([f64; 3], f64),
    /// The pickup's camera.
    pub cam: Camera,
    /// THOR's box of the slice.
    pub bbox: [i32; 4],
}

/// The first pickups of slices in `ep` whose whole lay where the episode
/// started it and whose asset has a slice layout in the scene's atlas.
pub fn slice_views(ep: &Episode, initial: Scene, rules: &SizeTable) -> Vec<SliceView> {
    let Some(plan) = initial.atlas.clone() else {
        return Vec::new();
    };
    let (poses, _) = replay(ep);
    let mut walk = EpisodeScene::new(ep, initial, &poses, rules);
    let mut picked: std::collections::HashSet<String> = Default::default();
    let mut out = Vec::new();
    for it in &ep.interactions {
        let (Some(id), Some(bbox)) = (&it.object_id, it.bbox) else {
            continue;
        };
        if ep.low[it.t].action != Action::PickupObject || !is_slice_id(id) {
            continue;
        }
        if !picked.insert(id.clone()) {
            continue;
        }
        let state = walk.at(it.t);
        let whole_id = id.rsplit_once('|').map_or("", |w| w.0);
        let (Some(Placed::Slice { whole, .. }), Some(Placed::Initial)) =
            (state.placed(id), state.placed(whole_id))
        else {
            continue;
        };
        let Some(asset) = state.object(whole_id).and_then(|w| w.asset.clone()) else {
            continue;
        };
        if !plan.slices.contains_key(&asset) {
            continue;
        }
        let scene = state.scene().clone();
        let prefix = format!("{whole_id}|");
        let slices: Vec<(usize, u32)> = scene
            .objects
            .iter()
            .enumerate()
            .filter(|(_, o)| o.id.starts_with(&prefix) && !o.hidden)
            .filter_map(|(k, o)| match state.placed(&o.id) {
                Some(Placed::Slice { index, .. }) => Some((k, *index)),
                _ => None,
            })
            .collect();
        let Some(target) = scene.objects.iter().position(|o| &o.id == id) else {
            continue;
        };
        out.push(SliceView {
            plan: ep.floor_plan.clone(),
            asset,
            slices,
            target,
            whole: *whole,
            cam: view_camera(&poses[it.t], ep.init_y, 0),
            bbox,
            scene,
        });
    }
    out
}

/// A move of a layout in the whole's frame: heights raised by `lift`,
/// depths stretched by `scale` about `middle` and shifted by `shift`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Move {
    middle: f64,
    scale: f64,
    shift: f64,
    lift: f64,
}

impl Move {
    fn apply(&self, o: [f64; 3]) -> [f64; 3] {
        [
            o[0],
            o[1] + self.lift,
            self.middle + self.scale * (o[2] - self.middle) + self.shift,
        ]
    }
}

/// How well the views are drawn with their slices moved by `m`: centres
/// inside THOR's box, plus half the IoU, summed. A slice moves where its
/// place comes from the layout: every slice of a layout of two or more
/// (their line), only the layout's own of a single one (the others follow
/// the class rule).
fn score(views: &[&SliceView], layout: &BTreeMap<u32, [f64; 3]>, m: &Move) -> f64 {
    let mut total = 0.0;
    for v in views {
        let mut scene = v.scene.clone();
        let (c, yaw) = v.whole;
        for &(k, i) in &v.slices {
            if layout.len() < 2 && !layout.contains_key(&i) {
                continue;
            }
            let p = scene.objects[k].center;
            let local = to_local([p[0] - c[0], p[1] - c[1], p[2] - c[2]], yaw);
            scene.objects[k].center = slice_center(m.apply(local), c, yaw);
        }
        let frame = ProxyRenderer.render(&scene, &v.cam, false);
        let dets = OracleDetector.detect(&scene, &frame);
        let id = &scene.objects[v.target].id;
        if let Some(d) = dets.iter().find(|d| &d.object_id == id) {
            let (inside, iou) = super::fidelity::judge_box(d.corners(), v.bbox);
            total += f64::from(u8::from(inside)) + 0.5 * iou;
        }
    }
    total
}

/// Refines every slice layout of `atlas` the views cover (see the module
/// text). Deterministic: candidates are tried in a fixed order and a tie
/// keeps the earlier one.
pub fn refine_slices(atlas: &mut Atlas, views: &[SliceView]) {
    let mut by_asset: BTreeMap<(&str, &str), Vec<&SliceView>> = BTreeMap::new();
    for v in views {
        by_asset
            .entry((v.plan.as_str(), v.asset.as_str()))
            .or_default()
            .push(v);
    }
    let moves: Vec<((String, String), Move)> = by_asset
        .par_iter()
        .filter_map(|(&(plan, asset), views)| {
            let layout = atlas.plans.get(plan)?.slices.get(asset)?;
            let middle = layout.values().map(|o| o[2]).sum::<f64>() / layout.len() as f64;
            let identity = Move {
                middle,
                scale: 1.0,
                shift: 0.0,
                lift: 0.0,
            };
            let base = score(views, layout, &identity);
            let mut best = (base + MARGIN, identity);
            for &scale in &SCALES {
                for &shift in &SHIFTS {
                    for &lift in &LIFTS {
                        let m = Move {
                            middle,
                            scale,
                            shift,
                            lift,
                        };
                        if m == identity {
                            continue;
                        }
                        let s = score(views, layout, &m);
                        if s > best.0 {
                            best = (s, m);
                        }
                    }
                }
            }
            (best.1 != identity).then(|| ((plan.to_string(), asset.to_string()), best.1))
        })
        .collect();
    for ((plan, asset), m) in moves {
        let Some(p) = atlas.plans.get_mut(&plan) else {
            continue;
        };
        let p = Arc::make_mut(p);
        if let Some(layout) = p.slices.get_mut(&asset) {
            for o in layout.values_mut() {
                let n = m.apply(*o);
                *o = [mm(n[0]), mm(n[1]), mm(n[2])];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::atlas::PlanAtlas;
    use crate::scene::state::tests::object;

    const WHOLE: &str = "Bread|+00.00|+00.90|+01.00";

    /// A counter, and a loaf at (0, 0.9, 1) cut into four slices along z,
    /// `spacing` apart (objects 2 to 5).
    fn cut_loaf(spacing: f64) -> Scene {
        let mut objects = vec![object(
            "CounterTop|+00.00|+00.80|+01.00",
            [0.0, 0.8, 1.0],
            [0.5, 0.05, 0.4],
        )];
        let mut whole = object(WHOLE, [0.0, 0.9, 1.0], [0.06, 0.05, 0.1]);
        whole.hidden = true;
        whole.asset = Some("Bread_1".into());
        objects.push(whole);
        for i in 1..=4u32 {
            let z = 1.0 + (i as f64 - 2.5) * spacing;
            objects.push(object(
                &format!("{WHOLE}|BreadSliced_{i}"),
                [0.0, 0.9, z],
                [0.06, 0.05, 0.012],
            ));
        }
        Scene {
            objects,
            atlas: None,
        }
    }

    fn layout(spacing: f64) -> BTreeMap<u32, [f64; 3]> {
        (1..=4u32)
            .map(|i| (i, [0.0, 0.0, mm((i as f64 - 2.5) * spacing)]))
            .collect()
    }

    fn atlas_with(layout: BTreeMap<u32, [f64; 3]>) -> Atlas {
        let mut plan = PlanAtlas::default();
        plan.slices.insert("Bread_1".into(), layout);
        Atlas {
            version: crate::scene::atlas::ATLAS_VERSION,
            source: String::new(),
            plans: [("FloorPlan1".to_string(), Arc::new(plan))].into(),
        }
    }

    /// "THOR's" box of object `target`: the detector's box of it, drawn
    /// with the loaf cut `spacing` apart.
    fn truth(cam: &Camera, spacing: f64, target: usize) -> [i32; 4] {
        let scene = cut_loaf(spacing);
        let frame = ProxyRenderer.render(&scene, cam, false);
        OracleDetector
            .detect(&scene, &frame)
            .into_iter()
            .find(|d| d.object_id == scene.objects[target].id)
            .expect("the slice is seen")
            .corners()
    }

    /// Pickups of slices 1 and 4 from behind the cut, looking down along
    /// it, the scene drawn `drawn` apart, THOR's cut `cut` apart.
    fn views(drawn: f64, cut: f64) -> Vec<SliceView> {
        let cams = [
            Camera::new(0.0, 0.9, 0.25, 0.0, 45.0),
            Camera::new(0.25, 0.9, 0.25, 0.0, 45.0),
        ];
        cams.iter()
            .flat_map(|cam| {
                [2usize, 5].map(|target| SliceView {
                    plan: "FloorPlan1".into(),
                    asset: "Bread_1".into(),
                    scene: cut_loaf(drawn),
                    slices: (2..6).map(|k| (k, k as u32 - 1)).collect(),
                    target,
                    whole: ([0.0, 0.9, 1.0], 0.0),
                    cam: *cam,
                    bbox: truth(cam, cut, target),
                })
            })
            .collect()
    }

    fn stretched(scale: f64) -> Move {
        Move {
            middle: 0.0,
            scale,
            shift: 0.0,
            lift: 0.0,
        }
    }

    #[test]
    fn a_squeezed_layout_is_stretched_until_its_slices_are_drawn_where_thor_saw_them() {
        // Fitted 12 mm apart (their views back-projected at the loaf's
        // depth), cut 24 mm apart: the slices hide each other.
        let mut atlas = atlas_with(layout(0.012));
        let v = views(0.012, 0.024);
        refine_slices(&mut atlas, &v);
        assert_eq!(
            atlas.plans["FloorPlan1"].slices["Bread_1"],
            layout(0.024),
            "stretched twice, about the middle"
        );
        let all: Vec<&SliceView> = v.iter().collect();
        let (before, after) = (
            score(&all, &layout(0.012), &stretched(1.0)),
            score(&all, &layout(0.012), &stretched(2.0)),
        );
        assert!(after > before + 1.0, "{before} -> {after}");
    }

    #[test]
    fn a_layout_drawn_right_is_kept() {
        let mut atlas = atlas_with(layout(0.024));
        refine_slices(&mut atlas, &views(0.024, 0.024));
        assert_eq!(atlas.plans["FloorPlan1"].slices["Bread_1"], layout(0.024));
    }
}
