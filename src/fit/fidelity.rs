//! Fitting the proxy's box sizes from ALFRED's own interaction boxes, and
//! measuring the proxy's fidelity against THOR's boxes (contract §4).
//!
//! Every interaction action stores THOR's box of its target at a known
//! agent pose, and the target's position is in its object id, so the box's
//! pixel size times the target's depth over the focal length is a metric
//! size. The table holds the median per class.

use std::collections::{BTreeMap, HashSet};

use crate::alfred::object_id::parse_object_id;
use crate::alfred::traj::Episode;
use crate::detect::{Detection, Detector};
use crate::geometry::{Action, Camera};
use crate::render::Renderer;
use crate::replay::replay;
use crate::scene::sizes::{median, SizeTable};
use crate::scene::state::{
    place, slice_center, Anchor, EpisodeScene, Height, Placed, PutContext, PutRule, SliceRule, Spot,
};
use crate::scene::{class_of, Scene};

/// Version of the fitting method, recorded in the table.
pub const FIT_VERSION: u32 = 4;

use crate::geometry::view_camera;

/// The interaction target whose box ALFRED stores: the receptacle for
/// PutObject, otherwise the object.
pub fn target_of(ep: &Episode, i: &crate::alfred::traj::Interaction) -> Option<String> {
    if ep.low[i.t].action == Action::PutObject {
        i.receptacle_id.clone()
    } else {
        i.object_id.clone()
    }
}

/// Samples of one class: metric widths and heights from boxes inside the
/// image, the same from boxes cut by its border (lower bounds), and the
/// height of the box centre above the id position.
#[derive(Debug, Clone, Default)]
pub struct ClassSamples {
    /// Widths of whole boxes.
    pub w: Vec<f64>,
    /// Heights of whole boxes.
    pub h: Vec<f64>,
    /// Widths of border-cut boxes.
    pub w_cut: Vec<f64>,
    /// Heights of border-cut boxes.
    pub h_cut: Vec<f64>,
    /// Centre height above the id position (whole boxes).
    pub dy: Vec<f64>,
}

/// Metric size samples per class from one episode.
pub fn size_samples(ep: &Episode, out: &mut BTreeMap<String, ClassSamples>) {
    let (poses, _) = replay(ep);
    for it in &ep.interactions {
        let (Some(bbox), Some(target)) = (it.bbox, target_of(ep, it)) else {
            continue;
        };
        let Some((_, x, y, z)) = parse_object_id(&target) else {
            continue;
        };
        let [x1, y1, x2, y2] = bbox;
        if x2 < x1 || y2 < y1 {
            continue;
        }
        let cam = view_camera(&poses[it.t], ep.init_y, 0);
        let c = cam.to_camera([x, y, z]);
        if c[2] < 0.2 {
            continue;
        }
        let e = out.entry(class_of(&target)).or_default();
        let w = (x2 - x1 + 1) as f64 * c[2] / cam.f;
        let h = (y2 - y1 + 1) as f64 * c[2] / cam.f;
        // Boxes cut by the image border understate the size.
        if x1 <= 0 || y1 <= 0 || x2 >= 299 || y2 >= 299 {
            e.w_cut.push(w);
            e.h_cut.push(h);
            continue;
        }
        e.w.push(w);
        e.h.push(h);
        // Centre of the box above the projected position, in metres at that
        // depth, along the camera's up axis (close to vertical at ALFRED's horizons).
        let (_, v_pos) = cam.project_camera(c);
        let v_centre = (y1 + y2 + 1) as f64 / 2.0;
        e.dy.push((v_pos - v_centre) * c[2] / cam.f);
    }
}

/// The table from the samples: median width and height per class (depth =
/// width) from whole boxes; a class with fewer than `min_samples` whole
/// boxes uses the median of all its boxes (cut ones are lower bounds, so
/// this leans small) when it has `min_samples` in all, else the default.
pub fn fit(
    samples: BTreeMap<String, ClassSamples>,
    min_samples: usize,
    source: String,
) -> SizeTable {
    let r = |v: f64| (v * 1000.0).round() / 1000.0;
    let mut classes = BTreeMap::new();
    let mut offsets = BTreeMap::new();
    let (mut all_w, mut all_h) = (Vec::new(), Vec::new());
    for (class, mut s) in samples {
        let (mut w, mut h) = if s.w.len() >= min_samples {
            (s.w.clone(), s.h.clone())
        } else {
            (
                s.w.iter().chain(&s.w_cut).copied().collect(),
                s.h.iter().chain(&s.h_cut).copied().collect::<Vec<_>>(),
            )
        };
        if w.len() < min_samples {
            continue;
        }
        let (mw, mh) = (median(&mut w), median(&mut h));
        all_w.push(mw);
        all_h.push(mh);
        classes.insert(class.clone(), [r(mw), r(mh), r(mw)]);
        if s.dy.len() >= min_samples {
            offsets.insert(class, r(median(&mut s.dy)));
        }
    }
    let default = if all_w.is_empty() {
        [0.3, 0.3, 0.3]
    } else {
        let (w, h) = (median(&mut all_w), median(&mut all_h));
        [r(w), r(h), r(w)]
    };
    SizeTable {
        version: FIT_VERSION,
        source,
        default,
        classes,
        offsets,
        ..SizeTable::empty()
    }
}

/// One refinement pass: renders the fitted boxes at the fit split's
/// interaction frames and divides each class's width (and depth) and height
/// by the median ratio of the proxy's box to THOR's. A box drawn in 3-D
/// shows its top face as well as its front, so sizes read straight off
/// THOR's 2-D boxes draw too large; this is measured, not assumed. Only
/// boxes clear of the image border on both sides count; ratios are clamped
/// to [0.5, 2] per pass; surfaces and basins (drawn as slabs) keep their
/// height.
pub fn refine(mut table: SizeTable, samples: &[FidelitySample], min_samples: usize) -> SizeTable {
    let clear = |b: [i32; 4]| b[0] > 0 && b[1] > 0 && b[2] < 299 && b[3] < 299;
    let mut ratios: BTreeMap<&str, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    for s in samples.iter().filter(|s| s.kind == FIRST) {
        let Some(p) = s.proxy else { continue };
        if !clear(p) || !clear(s.thor) {
            continue;
        }
        let dim = |b: [i32; 4]| (((b[2] - b[0] + 1) as f64), ((b[3] - b[1] + 1) as f64));
        let ((pw, ph), (tw, th)) = (dim(p), dim(s.thor));
        let e = ratios.entry(&s.class).or_default();
        e.0.push(pw / tw);
        e.1.push(ph / th);
    }
    let r = |v: f64| (v * 1000.0).round() / 1000.0;
    for (class, (mut rw, mut rh)) in ratios {
        if rw.len() < min_samples {
            continue;
        }
        let Some(size) = table.classes.get_mut(class) else {
            continue;
        };
        let kw = median(&mut rw).clamp(0.5, 2.0);
        let kh = median(&mut rh).clamp(0.5, 2.0);
        size[0] = r(size[0] / kw);
        size[2] = r(size[2] / kw);
        let slab = crate::scene::SURFACES.contains(&class) || crate::scene::BASINS.contains(&class);
        if !slab {
            size[1] = r(size[1] / kh);
        }
    }
    table
}

/// One fidelity measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct FidelitySample {
    /// Which interactions the sample measures: [`FIRST`] or one of the
    /// state kinds of contract §4 ([`STATE_KINDS`]).
    pub kind: &'static str,
    /// Target class.
    pub class: String,
    /// IoU of the proxy box with THOR's (0 when not detected).
    pub iou: f64,
    /// The proxy box centre lies inside THOR's box.
    pub centre_inside: bool,
    /// The proxy detected the target at all.
    pub detected: bool,
    /// No fit episode interacted with the same entity from this pose.
    pub new_pose: bool,
    /// The episode, step and target id.
    pub place: (String, usize, String),
    /// THOR's stored box.
    pub thor: [i32; 4],
    /// The proxy's box of the target, if detected.
    pub proxy: Option<[i32; 4]>,
}

impl FidelitySample {
    /// A CSV line: kind,task_id,t,target,class,thor x1..y2,proxy x1..y2,iou,centre_inside,new_pose.
    pub fn csv_line(&self) -> String {
        let b = |r: [i32; 4]| format!("{},{},{},{}", r[0], r[1], r[2], r[3]);
        format!(
            "{},{},{},{},{},{},{},{:.4},{},{}\n",
            self.kind,
            self.place.0,
            self.place.1,
            self.place.2,
            self.class,
            b(self.thor),
            self.proxy.map_or(",,,".to_string(), b),
            self.iou,
            self.centre_inside,
            self.new_pose
        )
    }

    /// The CSV header of [`FidelitySample::csv_line`].
    pub const CSV_HEADER: &'static str =
        "kind,task_id,t,target,class,thor_x1,thor_y1,thor_x2,thor_y2,proxy_x1,proxy_y1,proxy_x2,proxy_y2,iou,centre_inside,new_pose\n";
}

/// IoU of two boxes with inclusive pixel corners.
pub fn iou(a: [i32; 4], b: [i32; 4]) -> f64 {
    let area = |r: [i32; 4]| ((r[2] - r[0] + 1).max(0) * (r[3] - r[1] + 1).max(0)) as f64;
    let inter = [
        a[0].max(b[0]),
        a[1].max(b[1]),
        a[2].min(b[2]),
        a[3].min(b[3]),
    ];
    let i = if inter[2] < inter[0] || inter[3] < inter[1] {
        0.0
    } else {
        area(inter)
    };
    let u = area(a) + area(b) - i;
    if u > 0.0 {
        i / u
    } else {
        0.0
    }
}

/// The first interaction with a target never moved (contract §4, fidelity protocol).
pub const FIRST: &str = "first_interaction";
/// The state kinds of contract §4 ("Fidelity of the state").
pub const STATE_KINDS: [&str; 3] = ["pickup_moved", "pickup_slice", "open_recep"];

/// The (floor plan, entity, pose) keys of every interaction of an
/// episode: what "new pose" is judged against (contract §4; the entity is
/// the asset of a movable object, else the object id).
pub fn pose_keys(ep: &Episode) -> Vec<PoseKey> {
    let (poses, _) = replay(ep);
    ep.interactions
        .iter()
        .filter_map(|it| {
            let t = target_of(ep, it)?;
            Some((
                ep.floor_plan.clone(),
                crate::fit::atlas::entity_of(ep, &t),
                poses[it.t],
            ))
        })
        .collect()
}

/// An interaction's (floor plan, entity, pose).
pub type PoseKey = (String, String, crate::geometry::Pose);

/// The contract's fidelity protocols for one episode, the scene following the
/// expert: each interaction's kind (exclusive, in this order) is
/// `first_interaction` (a target without `Sliced` in its id, not picked up
/// earlier, not judged before), `pickup_moved` (PickupObject of an object
/// lying where the expert put it), `pickup_slice` (PickupObject of a slice
/// after a SliceObject); `open_recep` (PutObject into or CloseObject of a
/// receptacle the expert opened before) is judged besides. Each is the
/// proxy's view-0 detection of the target at that step against ALFRED's
/// stored box; `seen` marks the interactions whose pose no fit episode
/// used for the same entity (`new_pose`).
pub fn fidelity_samples(
    ep: &Episode,
    initial: Scene,
    table: &SizeTable,
    renderer: &dyn Renderer,
    detector: &dyn Detector,
    seen: Option<&HashSet<PoseKey>>,
) -> Vec<FidelitySample> {
    let (poses, _) = replay(ep);
    let mut walk = EpisodeScene::new(ep, initial, &poses, table);
    let mut judged: HashSet<String> = HashSet::new();
    let mut moved: HashSet<String> = HashSet::new();
    let mut placed: HashSet<String> = HashSet::new();
    let mut opened: HashSet<String> = HashSet::new();
    let mut held: Option<String> = None;
    let mut sliced = false;
    let mut out = Vec::new();
    for it in &ep.interactions {
        let action = ep.low[it.t].action;
        let target = target_of(ep, it);
        let mut kinds: Vec<&'static str> = Vec::new();
        if let (Some(t), Some(_)) = (&target, it.bbox) {
            if !t.contains("Sliced") && !moved.contains(t) && !judged.contains(t) {
                kinds.push(FIRST);
                judged.insert(t.clone());
            } else if action == Action::PickupObject && placed.contains(t) {
                kinds.push(STATE_KINDS[0]);
            } else if action == Action::PickupObject && t.contains("Sliced") && sliced {
                kinds.push(STATE_KINDS[1]);
            }
            if matches!(action, Action::PutObject | Action::CloseObject) && opened.contains(t) {
                kinds.push(STATE_KINDS[2]);
            }
        }
        if let (false, Some(t), Some(bbox)) = (kinds.is_empty(), &target, it.bbox) {
            let new_pose = seen.is_some_and(|s| {
                !s.contains(&(
                    ep.floor_plan.clone(),
                    crate::fit::atlas::entity_of(ep, t),
                    poses[it.t],
                ))
            });
            let scene = walk.at(it.t).scene();
            let cam = view_camera(&poses[it.t], ep.init_y, 0);
            let frame = renderer.render(scene, &cam, false);
            let dets = detector.detect(scene, &frame);
            let found: Option<&Detection> = dets.iter().find(|d| &d.object_id == t);
            let proxy = found.map(Detection::corners);
            let (centre_inside, iou) = proxy.map_or((false, 0.0), |p| judge_box(p, bbox));
            for kind in kinds {
                out.push(FidelitySample {
                    kind,
                    class: class_of(t),
                    iou,
                    centre_inside,
                    detected: proxy.is_some(),
                    new_pose,
                    place: (ep.task_id.clone(), it.t, t.clone()),
                    thor: bbox,
                    proxy,
                });
            }
        }
        match (action, &it.object_id) {
            (Action::PickupObject, Some(o)) => {
                moved.insert(o.clone());
                placed.remove(o);
                held = Some(o.clone());
            }
            (Action::PutObject, _) => {
                if let Some(o) = held.take() {
                    placed.insert(o);
                }
            }
            (Action::OpenObject, Some(o)) => {
                opened.insert(o.clone());
            }
            (Action::SliceObject, _) => sliced = true,
            _ => {}
        }
    }
    out
}

/// A proxy box against THOR's (both inclusive pixel corners): whether its
/// centre, `(x1 + x2 + 1) / 2`, lies inside THOR's box, and their IoU.
pub fn judge_box(proxy: [i32; 4], thor: [i32; 4]) -> (bool, f64) {
    let c = (
        (proxy[0] + proxy[2] + 1) as f64 / 2.0,
        (proxy[1] + proxy[3] + 1) as f64 / 2.0,
    );
    (centre_in(c, thor), iou(proxy, thor))
}

/// Whether a point (pixels, continuous) lies inside a box of inclusive
/// pixel corners. The box covers `[x1, x2 + 1) x [y1, y2 + 1)`, so its
/// right and bottom edges are outside (contract §4). A proxy box's centre,
/// `(x1 + x2 + 1) / 2`, often falls on them.
fn centre_in(c: (f64, f64), b: [i32; 4]) -> bool {
    c.0 >= b[0] as f64 && c.0 < (b[2] + 1) as f64 && c.1 >= b[1] as f64 && c.1 < (b[3] + 1) as f64
}

/// [`centre_in`] with the right and bottom edges inside: the objective of
/// the put-rule and slice-layout searches, whose projected centres are
/// continuous (an edge is hit exactly only by chance). The committed tables
/// were fitted with it; the report judges with [`centre_in`].
fn in_closed_box(c: (f64, f64), b: [i32; 4]) -> bool {
    c.0 >= b[0] as f64 && c.0 <= (b[2] + 1) as f64 && c.1 >= b[1] as f64 && c.1 <= (b[3] + 1) as f64
}

/// Navigation-step views (all eight per step), and those among them with
/// a detection of the object the agent holds (contract §4: there must be none).
pub fn held_detections(
    ep: &Episode,
    initial: Scene,
    table: &SizeTable,
    renderer: &dyn Renderer,
    detector: &dyn Detector,
) -> (usize, usize) {
    let (poses, _) = replay(ep);
    let mut walk = EpisodeScene::new(ep, initial, &poses, table);
    let (mut views, mut bad) = (0, 0);
    let mut frame = crate::render::Frame::empty(false);
    for (t, a) in ep.low.iter().enumerate() {
        if !ep.subgoals[a.high_idx].is_nav() {
            continue;
        }
        let state = walk.at(t);
        let Some(held) = state.held() else {
            views += 8;
            continue;
        };
        for view in 0..8 {
            let cam = view_camera(&poses[t], ep.init_y, view);
            renderer.render_into(state.scene(), &cam, false, &mut frame);
            views += 1;
            if detector
                .detect(state.scene(), &frame)
                .iter()
                .any(|d| d.object_id == held)
            {
                bad += 1;
            }
        }
    }
    (views, bad)
}

/// One observation of a moved or sliced object for fitting the state
/// rules: what the rule saw, and THOR's box of the object at a later step.
#[derive(Debug, Clone)]
pub enum RuleSample {
    /// An object the expert put onto a receptacle of `class`.
    Put {
        /// The receptacle class.
        class: String,
        /// What the put rule saw.
        ctx: PutContext,
        /// The view-0 camera of the later interaction.
        cam: Camera,
        /// THOR's box there.
        thor: [i32; 4],
    },
    /// A slice.
    Slice {
        /// The slice class.
        class: String,
        /// The slice index.
        index: u32,
        /// The whole object's centre and yaw.
        whole: ([f64; 3], f64),
        /// The view-0 camera of the later interaction.
        cam: Camera,
        /// THOR's box there.
        thor: [i32; 4],
    },
}

/// The rule samples of one episode under `table`'s present rules: every
/// interaction whose target lies where a put or a slice left it.
pub fn rule_samples(ep: &Episode, initial: Scene, table: &SizeTable) -> Vec<RuleSample> {
    let (poses, _) = replay(ep);
    let mut walk = EpisodeScene::new(ep, initial, &poses, table);
    let mut out = Vec::new();
    for it in &ep.interactions {
        let (Some(t), Some(thor)) = (target_of(ep, it), it.bbox) else {
            continue;
        };
        let state = walk.at(it.t);
        let cam = view_camera(&poses[it.t], ep.init_y, 0);
        match state.placed(&t) {
            Some(Placed::Put { class, ctx }) => out.push(RuleSample::Put {
                class: class.clone(),
                ctx: *ctx,
                cam,
                thor,
            }),
            Some(Placed::Slice {
                class,
                index,
                whole,
            }) => out.push(RuleSample::Slice {
                class: class.clone(),
                index: *index,
                whole: *whole,
                cam,
                thor,
            }),
            _ => {}
        }
    }
    out
}

/// How well a predicted centre matches THOR's box: inside it, and the
/// pixel distance to its centre (capped, so far misses do not dominate).
fn score_point(cam: &Camera, p: [f64; 3], b: [i32; 4]) -> (bool, f64) {
    let c = cam.to_camera(p);
    if c[2] < 0.05 {
        return (false, 150.0);
    }
    let (u, v) = cam.project_camera(c);
    let (bx, by) = (
        (b[0] + b[2] + 1) as f64 / 2.0,
        (b[1] + b[3] + 1) as f64 / 2.0,
    );
    (in_closed_box((u, v), b), (u - bx).hypot(v - by).min(150.0))
}

/// The candidate with the most predicted centres inside THOR's boxes, ties
/// broken by the smaller summed distance, then by the earlier candidate.
fn best<C: Copy + Send + Sync>(
    candidates: &[C],
    eval: impl Fn(C) -> (usize, f64) + Sync,
) -> Option<C> {
    use rayon::prelude::*;
    candidates
        .par_iter()
        .enumerate()
        .map(|(i, &c)| {
            let (n, d) = eval(c);
            (n, d, i, c)
        })
        .reduce_with(|a, b| {
            let better = b.0 > a.0 || (b.0 == a.0 && (b.1 < a.1 || (b.1 == a.1 && b.2 < a.2)));
            if better {
                b
            } else {
                a
            }
        })
        .map(|(_, _, _, c)| c)
}

/// The grid `lo, lo + step, ..., hi`, each value rounded to millimetres
/// (so grid values print and compare exactly).
fn grid_steps(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let n = ((hi - lo) / step).round() as i64;
    (0..=n)
        .map(|k| ((lo + k as f64 * step) * 1000.0).round() / 1000.0)
        .collect()
}

/// The fewest put samples of a receptacle class for fitting an [`Anchor`].
pub const ANCHOR_MIN_SAMPLES: usize = 100;

/// ALFRED's movable receptacles (`gen/constants.py`).
pub const MOVABLE_RECEPTACLES: [&str; 7] = ["Bowl", "Box", "Cup", "Mug", "Plate", "Pan", "Pot"];

/// Fits the put rules per receptacle class (classes with at least
/// `min_samples`) and the default rule over all put samples, by a grid
/// search that maximises the share of predicted centres inside THOR's box.
pub fn fit_put_rules(
    samples: &[RuleSample],
    min_samples: usize,
) -> (BTreeMap<String, PutRule>, PutRule) {
    type S<'a> = (&'a PutContext, &'a Camera, [i32; 4]);
    let mut by: BTreeMap<&str, Vec<S>> = BTreeMap::new();
    let mut all = Vec::new();
    for s in samples {
        if let RuleSample::Put {
            class,
            ctx,
            cam,
            thor,
        } = s
        {
            by.entry(class).or_default().push((ctx, cam, *thor));
            all.push((ctx, cam, *thor));
        }
    }
    let margins = [None, Some(0.0), Some(0.05), Some(0.1), Some(0.2)];
    let mut spots = vec![(Spot::Centre, None)];
    for m in margins.iter().flatten() {
        spots.push((Spot::Nearest, Some(*m)));
    }
    for forward in grid_steps(0.3, 1.0, 0.05) {
        for margin in margins {
            spots.push((Spot::Ahead(forward), margin));
        }
    }
    for less in grid_steps(-0.3, 0.5, 0.05) {
        for margin in margins {
            spots.push((Spot::Depth(less), margin));
        }
    }
    let mut grid = Vec::new();
    let heights = [
        (Height::Top, -1.6, 0.4),
        (Height::Eye, -1.6, 0.4),
        (Height::Agent, -1.6, 0.4),
        (Height::Floor, 0.0, 2.0),
        (Height::Pivot, -1.0, 1.0),
    ];
    for (height, lo, hi) in heights {
        for dy in grid_steps(lo, hi, 0.02) {
            for &(spot, margin) in &spots {
                grid.push(PutRule {
                    spot,
                    margin,
                    height,
                    dy,
                    anchor: None,
                    samples: 0,
                });
            }
        }
    }
    // On a surface (a counter, a table) or in a movable receptacle (a pan,
    // a plate: ALFRED's MOVABLE_RECEPTACLES) an object lies on or just in
    // the top: the height is taken from the top, within 0.1 m. The few,
    // noisy samples of these classes would otherwise trade height against
    // distance along the view ray, and a movable receptacle's height
    // changes with where it was put.
    let on_top: Vec<PutRule> = grid
        .iter()
        .filter(|r| r.height == Height::Top && r.dy.abs() <= 0.1 + 1e-9)
        .copied()
        .collect();
    // A rule's centres inside THOR's boxes, and their summed distance.
    let score = |v: &[S], rule: &PutRule| {
        v.iter().fold((0, 0.0), |(n, d), (ctx, cam, b)| {
            let (inside, dist) = score_point(cam, place(rule, ctx), *b);
            (n + inside as usize, d + dist)
        })
    };
    let fit = |v: &[S], grid: &[PutRule]| -> PutRule {
        let mut r = best(grid, |rule| score(v, &rule)).unwrap_or_default();
        r.samples = v.len();
        r
    };
    // Anchors in THOR's box of the receptacle at the put, on top of a
    // class's fitted rule: only for classes with many samples (a fridge, a
    // microwave, a sink), where the box is informative and the fit is not
    // chasing a handful of frames.
    let mut anchors = vec![None];
    for m in grid_steps(0.0, 100.0, 4.0) {
        anchors.push(Some(Anchor {
            margin: m,
            above_bottom: None,
        }));
        for k in grid_steps(0.0, 60.0, 3.0) {
            anchors.push(Some(Anchor {
                margin: m,
                above_bottom: Some(k),
            }));
        }
    }
    let anchor = |v: &[S], rule: PutRule| -> PutRule {
        if v.len() < ANCHOR_MIN_SAMPLES {
            return rule;
        }
        let with: Vec<PutRule> = anchors
            .iter()
            .map(|&anchor| PutRule { anchor, ..rule })
            .collect();
        best(&with, |rule| score(v, &rule)).unwrap_or(rule)
    };
    let rules = by
        .iter()
        .filter(|(_, v)| v.len() >= min_samples)
        .map(|(c, v)| {
            let surface = crate::scene::SURFACES.contains(c) || MOVABLE_RECEPTACLES.contains(c);
            let rule = fit(v, if surface { &on_top } else { &grid });
            (c.to_string(), anchor(v, rule))
        })
        .collect();
    let default = if all.is_empty() {
        PutRule::default()
    } else {
        fit(&all, &grid)
    };
    (rules, default)
}

/// Fits the slice rules: per slice class, the count (the highest index
/// seen) and the offset of each index with at least `min_samples` samples
/// (the others take the class's offset over all its samples), by a grid
/// search over offsets in the whole object's frame.
pub fn fit_slice_rules(samples: &[RuleSample], min_samples: usize) -> BTreeMap<String, SliceRule> {
    type S<'a> = (([f64; 3], f64), &'a Camera, [i32; 4]);
    let mut by: BTreeMap<&str, BTreeMap<u32, Vec<S>>> = BTreeMap::new();
    for s in samples {
        if let RuleSample::Slice {
            class,
            index,
            whole,
            cam,
            thor,
        } = s
        {
            by.entry(class)
                .or_default()
                .entry(*index)
                .or_default()
                .push((*whole, cam, *thor));
        }
    }
    let mut grid = Vec::new();
    for y in grid_steps(-0.15, 0.15, 0.01) {
        for x in grid_steps(-0.2, 0.2, 0.02) {
            for z in grid_steps(-0.2, 0.2, 0.01) {
                grid.push([x, y, z]);
            }
        }
    }
    let fit = |v: &[S]| -> [f64; 3] {
        best(&grid, |off| {
            v.iter().fold((0, 0.0), |(n, d), ((c, yaw), cam, b)| {
                let (inside, dist) = score_point(cam, slice_center(off, *c, *yaw), *b);
                (n + inside as usize, d + dist)
            })
        })
        .unwrap_or([0.0; 3])
    };
    let mut out = BTreeMap::new();
    for (class, per) in by {
        let pooled: Vec<S> = per.values().flatten().copied().collect();
        if pooled.len() < min_samples {
            continue;
        }
        let offsets = per
            .iter()
            .filter(|(_, v)| v.len() >= min_samples)
            .map(|(&i, v)| (i, fit(v)))
            .collect();
        out.insert(
            class.to_string(),
            SliceRule {
                count: per.keys().copied().max().unwrap_or(1),
                offsets,
                default: fit(&pooled),
            },
        );
    }
    out
}

/// The fidelity report as Markdown: the kinds side by side (first
/// interactions and contract §4's state kinds), the held-object check, then
/// first interactions per class.
pub fn fidelity_markdown(samples: &[FidelitySample], split: &str, held: (usize, usize)) -> String {
    let line = |name: &str, v: &[&FidelitySample]| format!("| {name} | {} |\n", figures(v));
    let of = |kind: &str| -> Vec<&FidelitySample> {
        samples.iter().filter(|s| s.kind == kind).collect()
    };
    let mut md = format!(
        "# Proxy fidelity on {split}\n\nProxy view 0 vs THOR's stored box at each interaction (contract §4), the scene following the expert.\n\n\
         | kind | targets | detected % | centre inside % | median IoU |\n|---|---|---|---|---|\n"
    );
    for kind in std::iter::once(FIRST).chain(STATE_KINDS) {
        let all = of(kind);
        md += &line(kind, &all);
        let new: Vec<&FidelitySample> = all.iter().copied().filter(|s| s.new_pose).collect();
        if !new.is_empty() {
            md += &line(&format!("{kind}, new pose"), &new);
        }
    }
    md += &format!(
        "\nViews at navigation steps with a detection of the object the agent holds: {} of {}.\n",
        held.1, held.0
    );
    let first = of(FIRST);
    let mut by: BTreeMap<&str, Vec<&FidelitySample>> = BTreeMap::new();
    for s in &first {
        by.entry(&s.class).or_default().push(s);
    }
    md += "\nFirst interaction with each target, per class.\n\n\
           | class | targets | detected % | centre inside % | median IoU |\n|---|---|---|---|---|\n";
    md += &line("**all**", &first);
    for (class, v) in &by {
        md += &line(class, v);
    }
    md
}

/// `targets | detected % | centre inside % | median IoU` of samples.
pub fn figures(v: &[&FidelitySample]) -> String {
    let n = v.len().max(1) as f64;
    let mut ious: Vec<f64> = v.iter().map(|s| s.iou).collect();
    let med = if ious.is_empty() {
        0.0
    } else {
        median(&mut ious)
    };
    format!(
        "{} | {:.1} | {:.1} | {:.3}",
        v.len(),
        100.0 * v.iter().filter(|s| s.detected).count() as f64 / n,
        100.0 * v.iter().filter(|s| s.centre_inside).count() as f64 / n,
        med
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(class: &str, thor: [i32; 4], proxy: [i32; 4]) -> FidelitySample {
        FidelitySample {
            kind: FIRST,
            class: class.into(),
            iou: iou(thor, proxy),
            centre_inside: true,
            detected: true,
            new_pose: false,
            place: ("t".into(), 0, class.into()),
            thor,
            proxy: Some(proxy),
        }
    }

    #[test]
    fn refinement_divides_sizes_by_the_drawn_to_thor_ratio() {
        let mut table = SizeTable {
            version: FIT_VERSION,
            source: String::new(),
            default: [0.3, 0.3, 0.3],
            classes: BTreeMap::from([
                ("Mug".to_string(), [0.2, 0.3, 0.2]),
                ("CounterTop".to_string(), [1.0, 0.06, 1.0]),
            ]),
            offsets: BTreeMap::new(),
            ..SizeTable::empty()
        };
        // Proxy boxes twice as wide and 1.5 times as tall as THOR's; one
        // border-cut sample that would say otherwise is ignored.
        let mut v = vec![sample("Mug", [100, 100, 109, 119], [95, 95, 114, 124]); 3];
        v.push(sample("Mug", [0, 100, 9, 119], [0, 100, 99, 299]));
        v.extend(vec![
            sample(
                "CounterTop",
                [50, 50, 99, 69],
                [25, 40, 124, 79]
            );
            3
        ]);
        table = refine(table, &v, 3);
        assert_eq!(table.classes["Mug"], [0.1, 0.2, 0.1]);
        // A surface keeps its slab height.
        assert_eq!(table.classes["CounterTop"], [0.5, 0.06, 0.5]);
        // Too few samples: unchanged.
        let t2 = refine(table.clone(), &v[..2], 3);
        assert_eq!(t2.classes["Mug"], [0.1, 0.2, 0.1]);
    }

    #[test]
    fn a_centre_on_the_right_or_bottom_edge_is_outside() {
        // [10, 19] covers the pixels 10..=19: x in [10, 20).
        let b = [10, 10, 19, 19];
        assert!(centre_in((10.0, 10.0), b));
        assert!(centre_in((19.9, 19.9), b));
        assert!(!centre_in((20.0, 15.0), b));
        assert!(!centre_in((15.0, 20.0), b));
        assert!(!centre_in((9.99, 15.0), b));
        // A proxy box [11, 28] has its centre (11 + 28 + 1) / 2 = 20 on the
        // edge: outside. The fit's objective counts it inside.
        assert!(!centre_in(((11 + 28 + 1) as f64 / 2.0, 15.0), b));
        assert!(in_closed_box(((11 + 28 + 1) as f64 / 2.0, 15.0), b));
    }

    #[test]
    fn iou_of_inclusive_boxes() {
        assert_eq!(iou([0, 0, 9, 9], [0, 0, 9, 9]), 1.0);
        // 10x10 and its right half: 50 / 100.
        assert_eq!(iou([0, 0, 9, 9], [5, 0, 9, 9]), 0.5);
        assert_eq!(iou([0, 0, 9, 9], [10, 10, 19, 19]), 0.0);
        // Sharing one pixel column: 10 / (100 + 100 - 10).
        assert!((iou([0, 0, 9, 9], [9, 0, 18, 9]) - 10.0 / 190.0).abs() < 1e-12);
    }
}
