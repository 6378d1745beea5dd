//! Fitting the scene atlas (contract §4) from the train split: every
//! interaction stores THOR's box of its target from a known camera, so
//!
//! - a static object (its id is the same in every episode of its floor
//!   plan) gets the 3D box whose projections best match all of its stored
//!   boxes, the class-level box filling what the views leave open;
//! - a movable asset (`objectName`) gets half extents in its own frame and
//!   its centre's offset from its pivot, from its views in every episode at
//!   its known pose there (a multi-view fit);
//! - a receptacle gets spawn points: each later pickup of an object put in
//!   it, back-projected from that pickup's camera at the depth where the
//!   object's box best matches the stored box;
//! - a sliced asset gets each slice's offset from the whole, the same way.
//!
//! Boxes are fitted by minimising a robust reprojection loss (a stored box
//! is the visible part: occluded edges must not drag the fit) plus a prior
//! pulling towards the class-level box, by a deterministic pattern search.

use std::collections::{BTreeMap, HashMap, HashSet};

use crate::alfred::object_id::{object_id, parse_object_id};
use crate::alfred::traj::Episode;
use crate::geometry::{view_camera, Action, Camera, GRID, IMAGE_SIZE};
use crate::replay::replay;
use crate::scene::atlas::{
    is_elongated, mm, put_key, put_yaw_of, to_local, to_world, Atlas, Blocker, BoxFit, PlanAtlas,
    StaticFit, Trigger,
};
use crate::scene::sizes::{median, SizeTable};
use crate::scene::state::{blockers, is_slice_id, EpisodeScene, Placed};
use crate::scene::{segment_hits_box, Kind, Scene};

/// Version of the atlas fitting method, recorded in the atlas.
pub const FIT_VERSION: u32 = 10;

/// One stored box of an entity from a known camera; the entity's frame
/// there is `anchor` (its id position or pivot) turned by `yaw`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// The camera (view 0 of the interaction's pose).
    pub cam: Camera,
    /// THOR's box, inclusive corners.
    pub bbox: [i32; 4],
    /// The entity's reference point in this episode.
    pub anchor: [f64; 3],
    /// The entity's yaw in this episode, degrees.
    pub yaw: f64,
}

impl View {
    /// Where a box whose centre lies `off` from the anchor (the entity's
    /// frame) is in the world in this view's episode.
    fn centre(&self, off: [f64; 3]) -> [f64; 3] {
        let o = to_world(off, self.yaw);
        [
            self.anchor[0] + o[0],
            self.anchor[1] + o[1],
            self.anchor[2] + o[2],
        ]
    }
}

/// What one train episode tells the atlas.
#[derive(Debug, Clone)]
pub enum Observation {
    /// A static object (closed or open) seen at an interaction.
    Static {
        /// Object id.
        id: String,
        /// Open when seen.
        open: bool,
        /// The view.
        view: View,
        /// The class-level box (centre offset from the id, half extents).
        prior: ([f64; 3], [f64; 3]),
    },
    /// A movable asset at its initial pose.
    Asset {
        /// `objectName`.
        asset: String,
        /// The view.
        view: View,
        /// The class-level box in its frame.
        prior: ([f64; 3], [f64; 3]),
    },
    /// A later pickup of an object put into a static receptacle.
    Put {
        /// The receptacle id.
        receptacle: String,
        /// The put's key ([`put_key`]).
        key: String,
        /// The object's asset, if movable.
        asset: Option<String>,
        /// Its class-level half extents.
        half: [f64; 3],
        /// Its yaw in the receptacle ([`crate::scene::atlas::put_yaw`]).
        yaw: f64,
        /// The pickup's camera and box.
        cam: Camera,
        /// THOR's box at the pickup.
        bbox: [i32; 4],
        /// The agent's centre and camera at the put.
        agent: ([f64; 3], Camera),
        /// The other objects near the receptacle at the put (only for a
        /// receptacle of the [`TRIGGER_CLASSES`]: none else).
        others: Vec<Blocker>,
    },
    /// A movable object where the episode starts it (every entry of
    /// `object_poses`): what rests on a surface tells the surface's height.
    Rest {
        /// `objectName`.
        asset: String,
        /// Its pivot.
        pivot: [f64; 3],
        /// Its yaw, degrees.
        yaw: f64,
        /// The class-level box in its frame.
        prior: Prior,
    },
    /// A pickup of a slice of an asset sliced at its initial pose.
    Slice {
        /// The whole object's asset.
        asset: String,
        /// The slice index.
        index: u32,
        /// The whole object's pivot and yaw.
        whole: ([f64; 3], f64),
        /// The whole's class-level centre offset (its frame).
        whole_prior: [f64; 3],
        /// The slice's half extents.
        half: [f64; 3],
        /// The pickup's camera.
        cam: Camera,
        /// THOR's box.
        bbox: [i32; 4],
    },
}

/// An entity for the "new pose" index: the asset of a movable object,
/// else the object id (contract §4).
pub fn entity_of(ep: &Episode, id: &str) -> String {
    if let (Some((ty, x, y, z)), Some(Ok(poses))) = (parse_object_id(id), &ep.object_poses) {
        if id.split('|').count() == 4 {
            let mut best: Option<(f64, &str)> = None;
            for p in poses {
                let d = (p.position[0] - x).abs()
                    + (p.position[1] - y).abs()
                    + (p.position[2] - z).abs();
                let same = p.object_name.split('_').next() == Some(ty);
                if same && d < 0.05 && best.is_none_or(|b| d < b.0) {
                    best = Some((d, &p.object_name));
                }
            }
            if let Some((_, a)) = best {
                return format!("asset:{a}");
            }
        }
    }
    format!("id:{id}")
}

/// What one train episode tells the atlas, in the order of its
/// interactions. `initial` is its class-level scene, `rules` the class
/// rules the scene follows the expert with (where a put object lies is
/// known only through them, so only the interactions whose target lies
/// where the episode started it, or where a put or a slice left it, are
/// taken).
pub fn observations(ep: &Episode, initial: Scene, rules: &SizeTable) -> Vec<Observation> {
    let (poses, _) = replay(ep);
    let boxes: HashMap<String, ([f64; 3], [f64; 3])> = initial
        .objects
        .iter()
        .filter(|o| o.kind == Kind::Object)
        .map(|o| (o.id.clone(), (o.center, o.half)))
        .collect();
    let mut out = Vec::new();
    // Movable objects: id -> (asset, pivot, yaw, turned over about x or z);
    // and where each rests. A turned-over object's views are not of the
    // asset's upright frame, so the asset's fit leaves them out (the scene
    // turns the fitted box for it).
    let mut movable: HashMap<String, (String, [f64; 3], f64, bool)> = HashMap::new();
    if let Some(Ok(ps)) = &ep.object_poses {
        for p in ps {
            let ty = p.object_name.split('_').next().unwrap_or(&p.object_name);
            let id = object_id(ty, p.position[0], p.position[1], p.position[2]);
            if let Some((c, h)) = boxes.get(&id) {
                let d = [
                    c[0] - p.position[0],
                    c[1] - p.position[1],
                    c[2] - p.position[2],
                ];
                out.push(Observation::Rest {
                    asset: p.object_name.clone(),
                    pivot: p.position,
                    yaw: p.rotation[1],
                    prior: (to_local(d, p.rotation[1]), *h),
                });
            }
            let m = movable.entry(id).or_insert((
                p.object_name.clone(),
                p.position,
                p.rotation[1],
                false,
            ));
            m.3 |= crate::scene::tilt_of(p.rotation[0], p.rotation[2]).is_some();
        }
    }
    let mut walk = EpisodeScene::new(ep, initial, &poses, rules);
    let mut open: HashSet<String> = HashSet::new();
    // Objects lying where a put into a static receptacle left them.
    let mut put_in: HashMap<String, PutAt> = HashMap::new();
    // Whole objects sliced where the episode started them: id -> asset.
    let mut sliced: HashMap<String, String> = HashMap::new();
    let mut picked: HashSet<String> = HashSet::new();
    let mut held: Option<String> = None;
    for it in &ep.interactions {
        let action = ep.low[it.t].action;
        let target = if action == Action::PutObject {
            it.receptacle_id.clone()
        } else {
            it.object_id.clone()
        };
        // The target lies where the episode started it (for a SliceObject,
        // the whole object being sliced).
        let initial_place = target
            .as_ref()
            .is_some_and(|t| matches!(walk.at(it.t).placed(t), Some(Placed::Initial)));
        let bbox = it.bbox.filter(|b| b[2] >= b[0] && b[3] >= b[1]);
        if let (Some(t), Some(bbox)) = (&target, bbox) {
            let cam = view_camera(&poses[it.t], ep.init_y, 0);
            if let Some((asset, pivot, yaw, tilted)) = movable.get(t) {
                if initial_place && !picked.contains(t) {
                    if let (Some((c, h)), false) = (boxes.get(t), *tilted) {
                        let d = [c[0] - pivot[0], c[1] - pivot[1], c[2] - pivot[2]];
                        out.push(Observation::Asset {
                            asset: asset.clone(),
                            view: View {
                                cam,
                                bbox,
                                anchor: *pivot,
                                yaw: *yaw,
                            },
                            prior: (to_local(d, *yaw), *h),
                        });
                    }
                } else if let (Some(at), Action::PickupObject) = (put_in.get(t), action) {
                    if let Some((_, h)) = boxes.get(t) {
                        out.push(Observation::Put {
                            receptacle: at.receptacle.clone(),
                            key: at.key.clone(),
                            asset: Some(asset.clone()),
                            half: *h,
                            yaw: at.yaw,
                            cam,
                            bbox,
                            agent: at.agent,
                            others: at.others.clone(),
                        });
                    }
                }
            } else if is_slice_id(t) {
                let whole = t.rsplit_once('|').map(|(w, _)| w.to_string());
                let index = t.rsplit_once('_').and_then(|(_, n)| n.parse::<u32>().ok());
                let first = action == Action::PickupObject && !picked.contains(t);
                // A slice put into a static receptacle and picked up again:
                // a put like any other, back-projected with its class's box.
                // (An atlas scene draws a put slice with the box it was cut
                // with; back-projecting with that gave the same figures, so
                // the fit, and the atlas, stayed as they were.)
                if let (Some(at), Action::PickupObject, false) = (put_in.get(t), action, first) {
                    out.push(Observation::Put {
                        receptacle: at.receptacle.clone(),
                        key: at.key.clone(),
                        asset: None,
                        half: rules.half(&crate::scene::class_of(t)),
                        yaw: at.yaw,
                        cam,
                        bbox,
                        agent: at.agent,
                        others: at.others.clone(),
                    });
                }
                if let (Some(w), Some(index), true) = (whole, index, first) {
                    if let (Some(asset), Some((pivot, yaw)), Some((c, _))) = (
                        sliced.get(&w),
                        movable.get(&w).map(|m| (m.1, m.2)),
                        boxes.get(&w),
                    ) {
                        let d = [c[0] - pivot[0], c[1] - pivot[1], c[2] - pivot[2]];
                        out.push(Observation::Slice {
                            asset: asset.clone(),
                            index,
                            whole: (pivot, yaw),
                            whole_prior: to_local(d, yaw),
                            half: rules.half(&crate::scene::class_of(t)),
                            cam,
                            bbox,
                        });
                    }
                }
            } else if let Some((_, x, y, z)) = parse_object_id(t) {
                if let Some((c, h)) = boxes.get(t) {
                    out.push(Observation::Static {
                        id: t.clone(),
                        open: open.contains(t),
                        view: View {
                            cam,
                            bbox,
                            anchor: [x, y, z],
                            yaw: 0.0,
                        },
                        prior: ([c[0] - x, c[1] - y, c[2] - z], *h),
                    });
                }
            }
        }
        match (action, &it.object_id) {
            (Action::PickupObject, Some(o)) => {
                picked.insert(o.clone());
                put_in.remove(o);
                held = Some(o.clone());
            }
            (Action::PutObject, _) => {
                if let (Some(o), Some(r)) = (held.take(), &it.receptacle_id) {
                    // Spawn points are kept for static receptacles only (a
                    // movable one lies elsewhere in each episode).
                    if !movable.contains_key(r) {
                        let pose = &poses[it.t];
                        let key = put_key(r, pose, &crate::scene::class_of(&o));
                        let agent = (
                            [pose.x(), ep.init_y, pose.z()],
                            view_camera(pose, ep.init_y, 0),
                        );
                        // What may block the put: wanted only where a
                        // trigger floor is fitted.
                        let others = if is_trigger_class(r) {
                            blockers(walk.at(it.t).scene(), r, &o)
                        } else {
                            Vec::new()
                        };
                        put_in.insert(
                            o,
                            PutAt {
                                receptacle: r.clone(),
                                key,
                                agent,
                                others,
                                yaw: crate::scene::atlas::put_yaw(pose.rotation as f64),
                            },
                        );
                    }
                }
            }
            (Action::OpenObject, Some(o)) => {
                open.insert(o.clone());
            }
            (Action::CloseObject, Some(o)) => {
                open.remove(o);
            }
            (Action::SliceObject, Some(o)) => {
                if let (true, false, Some(m)) = (initial_place, picked.contains(o), movable.get(o))
                {
                    sliced.insert(o.clone(), m.0.clone());
                }
            }
            _ => {}
        }
    }
    out
}

/// Receptacle classes whose puts are replayed on a fitted trigger floor.
pub const TRIGGER_CLASSES: [&str; 3] = ["Fridge", "Microwave", "SinkBasin"];

/// Whether receptacle `r` is of one of the [`TRIGGER_CLASSES`].
fn is_trigger_class(r: &str) -> bool {
    TRIGGER_CLASSES.contains(&crate::scene::class_of(r).as_str())
}

/// Fewest puts a trigger floor is fitted from.
const TRIGGER_MIN_PUTS: usize = 3;

/// One train put a trigger floor is fitted to.
struct TriggerPut {
    agent: [f64; 3],
    put_cam: Camera,
    half: [f64; 3],
    others: Vec<Blocker>,
    cam: Camera,
    bbox: [i32; 4],
    /// The object's centre back-projected from the pickup at its size.
    seen: Option<[f64; 3]>,
}

/// How far (metres) a trigger floor may reach past its receptacle's fitted
/// box, on each side (the box is fitted to views and is not THOR's).
const TRIGGER_SLACK: f64 = 0.15;

/// Weight of the distance to the back-projected centre in a trigger fit.
const TRIGGER_SEEN_WEIGHT: f64 = 0.3;

impl TriggerPut {
    /// 0 when the replayed centre falls inside THOR's box at the pickup,
    /// else growing with its distance from the box, up to 1.
    fn cost(&self, t: &Trigger) -> f64 {
        let Some((c, _)) = t.place(self.agent, &self.put_cam, self.half, &self.others) else {
            return 1.0;
        };
        let Some((u, v)) = self.cam.project(c) else {
            return 1.0;
        };
        let b = rect_of(self.bbox);
        let d = (u - (b[0] + b[2]) / 2.0).hypot(v - (b[1] + b[3]) / 2.0);
        let size = (b[2] - b[0]).max(b[3] - b[1]);
        let seen = self.seen.map_or(0.0, |q| {
            let d = (0..3).map(|k| (q[k] - c[k]).powi(2)).sum::<f64>().sqrt();
            (d / 0.15).min(1.0)
        });
        (d / (0.5 * size + 5.0)).min(1.0) + TRIGGER_SEEN_WEIGHT * seen
    }
}

/// The trigger floor that best replays `puts`, within the footprint of the
/// receptacle's fitted box `within` (centre, half extents) widened by
/// [`TRIGGER_SLACK`]: a pattern
/// search from that footprint and from the extent of where the objects were
/// seen, at the median floor under them (back-projected at their sizes).
fn fit_trigger(puts: &[TriggerPut], within: ([f64; 3], [f64; 3])) -> Option<Trigger> {
    if puts.len() < TRIGGER_MIN_PUTS {
        return None;
    }
    let pts: Vec<([f64; 3], [f64; 3])> = puts
        .iter()
        .filter_map(|p| Some((p.seen?, p.half)))
        .collect();
    if pts.len() < TRIGGER_MIN_PUTS {
        return None;
    }
    let mut ys: Vec<f64> = pts.iter().map(|(c, h)| c[1] - h[1]).collect();
    let floor = median(&mut ys);
    let (wc, wh) = within;
    let lo = |k: usize| {
        pts.iter()
            .map(|(c, h)| c[k] - h[k])
            .fold(f64::INFINITY, f64::min)
            .max(wc[k] - wh[k])
    };
    let hi = |k: usize| {
        pts.iter()
            .map(|(c, h)| c[k] + h[k])
            .fold(f64::NEG_INFINITY, f64::max)
            .min(wc[k] + wh[k])
    };
    let seen = [
        (lo(0) + hi(0)) / 2.0,
        floor,
        (lo(2) + hi(2)) / 2.0,
        ((hi(0) - lo(0)) / 2.0).max(0.05),
        ((hi(2) - lo(2)) / 2.0).max(0.05),
    ];
    let whole = [wc[0], floor, wc[2], wh[0] * 0.9, wh[2] * 0.9];
    // Kept within the receptacle's footprint, give or take TRIGGER_SLACK.
    let clamp = |mut x: [f64; 5]| {
        for (k, h) in [(0usize, 3usize), (2, 4)] {
            let w = wh[k] + TRIGGER_SLACK;
            x[h] = x[h].clamp(0.02, w);
            let m = (w - x[h]).max(0.0);
            x[k] = x[k].clamp(wc[k] - m, wc[k] + m);
        }
        x
    };
    let trig = |x: &[f64; 5]| Trigger {
        centre: [x[0], x[1], x[2]],
        half: [x[3], x[4]],
        puts: puts.len() as u32,
    };
    let loss = |x: &[f64; 5]| puts.iter().map(|p| p.cost(&trig(x))).sum::<f64>();
    let mut found: Option<(f64, [f64; 5])> = None;
    for start in [whole, seen] {
        let mut x = clamp(start);
        let mut best = loss(&x);
        for step in [0.08, 0.04, 0.02, 0.01] {
            loop {
                let mut moved = false;
                for k in 0..5 {
                    for sign in [-1.0, 1.0] {
                        let mut y = x;
                        y[k] += sign * step;
                        let y = clamp(y);
                        let l = loss(&y);
                        if l < best - 1e-9 {
                            best = l;
                            x = y;
                            moved = true;
                        }
                    }
                }
                if !moved {
                    break;
                }
            }
        }
        if found.is_none_or(|f| best < f.0 - 1e-9) {
            found = Some((best, x));
        }
    }
    let t = trig(&found?.1);
    Some(Trigger {
        centre: t.centre.map(mm),
        half: t.half.map(mm),
        puts: t.puts,
    })
}

/// Where an object was put.
struct PutAt {
    /// The receptacle id.
    receptacle: String,
    /// The put's key ([`put_key`]).
    key: String,
    /// The agent's centre and camera at the put.
    agent: ([f64; 3], Camera),
    /// The other objects near the receptacle.
    others: Vec<Blocker>,
    /// The yaw the put gave the object ([`crate::scene::atlas::put_yaw`]).
    yaw: f64,
}

/// Corners of a box (centre, half extents, yaw) in camera coordinates.
fn camera_corners(cam: &Camera, c: [f64; 3], h: [f64; 3], yaw: f64) -> [[f64; 3]; 8] {
    crate::scene::box_corners(c, h, yaw).map(|p| cam.to_camera(p))
}

/// Near plane of the projection, metres.
const NEAR: f64 = 0.05;

/// The image rectangle `[left, top, right, bottom]` (continuous pixels,
/// clamped to the image) a box covers, `None` when it is behind the camera
/// or outside the image.
pub fn project_box(cam: &Camera, c: [f64; 3], h: [f64; 3], yaw: f64) -> Option<[f64; 4]> {
    let k = camera_corners(cam, c, h, yaw);
    let mut r = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    let mut add = |p: [f64; 3]| {
        let (u, v) = cam.project_camera(p);
        r[0] = r[0].min(u);
        r[1] = r[1].min(v);
        r[2] = r[2].max(u);
        r[3] = r[3].max(v);
    };
    for p in &k {
        if p[2] >= NEAR {
            add(*p);
        }
    }
    // Edges crossing the near plane.
    for a in 0..8usize {
        for bit in [1usize, 2, 4] {
            let b = a | bit;
            if b == a {
                continue;
            }
            let (p, q) = (k[a], k[b]);
            if (p[2] >= NEAR) != (q[2] >= NEAR) {
                let s = (NEAR - p[2]) / (q[2] - p[2]);
                add([p[0] + s * (q[0] - p[0]), p[1] + s * (q[1] - p[1]), NEAR]);
            }
        }
    }
    if !r[0].is_finite() {
        return None;
    }
    let n = IMAGE_SIZE;
    let r = [r[0].max(0.0), r[1].max(0.0), r[2].min(n), r[3].min(n)];
    (r[2] > r[0] && r[3] > r[1]).then_some(r)
}

/// The continuous rectangle of an inclusive box.
fn rect_of(b: [i32; 4]) -> [f64; 4] {
    [
        b[0] as f64,
        b[1] as f64,
        (b[2] + 1) as f64,
        (b[3] + 1) as f64,
    ]
}

/// IoU of two continuous rectangles.
fn rect_iou(a: [f64; 4], b: [f64; 4]) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let i = w * h;
    let u = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - i;
    if u > 0.0 {
        i / u
    } else {
        0.0
    }
}

/// Pixel scale of the robust loss.
const PIXEL_SCALE: f64 = 6.0;
/// Weight of the views against the prior.
const VIEW_WEIGHT: f64 = 4.0;
/// Prior spread of a centre offset, metres.
const PRIOR_OFFSET: f64 = 0.25;
/// Prior spread of a half extent, natural log.
const PRIOR_LOG_HALF: f64 = 0.5;

/// A box fit problem: views with weights, the prior box (offset, half),
/// and cells (x, z) the box must leave free when it stands on the floor.
pub struct Problem<'a> {
    /// Distinct views and how often each was stored.
    pub views: &'a [(View, u32)],
    /// Prior offset and half extents (the entity's frame).
    pub prior: ([f64; 3], [f64; 3]),
    /// Reachable cells near the object and the floor height (statics).
    pub free: Option<(&'a [(f64, f64)], f64)>,
    /// The prior's height is a placeholder (surfaces and basins are drawn
    /// as slabs at class level): the views settle it.
    pub loose_height: bool,
    /// The height is known (a surface's top from what rests on it): the
    /// centre's y offset and the half height, kept as they are.
    pub fixed_height: Option<(f64, f64)>,
    /// Lines of sight that must stay clear: from a camera to a point just
    /// short of an object it saw, and that object's centre (world metres;
    /// boxes of yaw 0). A box holding the object may hold the line too.
    pub sight: &'a [Sight],
    /// Also start from the size each of the first views' stored boxes has
    /// at the prior's depth (statics: a class box far from the object's
    /// own, such as a drawer's front where THOR draws the whole drawer).
    pub sized_starts: bool,
}

/// Parameters: offset (3) and ln half extents (3).
type Params = [f64; 6];

fn unpack(p: &Params) -> ([f64; 3], [f64; 3]) {
    ([p[0], p[1], p[2]], [p[3].exp(), p[4].exp(), p[5].exp()])
}

impl Problem<'_> {
    fn loss(&self, p: &Params) -> f64 {
        let (off, half) = unpack(p);
        let mut loss = 0.0;
        for (v, n) in self.views {
            let c = v.centre(off);
            let w = VIEW_WEIGHT * (1.0 + (*n as f64).ln());
            // The camera inside the box sees nothing sensible.
            let cc = v.cam.pos;
            let l = to_local([cc[0] - c[0], cc[1] - c[1], cc[2] - c[2]], v.yaw);
            if (0..3).all(|k| l[k].abs() < half[k] + 0.05) {
                loss += w * 50.0;
                continue;
            }
            match project_box(&v.cam, c, half, v.yaw) {
                None => loss += w * 4.0 * (1.0 + (IMAGE_SIZE / PIXEL_SCALE).powi(2)).ln(),
                Some(r) => {
                    let b = rect_of(v.bbox);
                    for k in 0..4 {
                        let e = (r[k] - b[k]) / PIXEL_SCALE;
                        loss += w * (1.0 + e * e).ln();
                    }
                }
            }
        }
        if let (Some((cells, floor_y)), Some((v, _))) = (self.free, self.views.first()) {
            let c = v.centre(off);
            // Nothing reaches below the floor.
            let below = floor_y - 0.02 - (c[1] - half[1]);
            if below > 0.0 {
                loss += 100.0 * below / 0.1;
            }
            if c[1] - half[1] < floor_y + 1.5 {
                for &(x, z) in cells {
                    let dx = (x - c[0]).abs() - half[0];
                    let dz = (z - c[2]).abs() - half[2];
                    let inside = dx.max(dz);
                    if inside < 0.15 {
                        loss += 20.0 * (0.15 - inside) / 0.15;
                    }
                }
            }
        }
        if let (false, Some((v, _))) = (self.sight.is_empty(), self.views.first()) {
            let c = [
                v.anchor[0] + off[0],
                v.anchor[1] + off[1],
                v.anchor[2] + off[2],
            ];
            let blocked = self
                .sight
                .iter()
                .filter(|(a, b, t)| {
                    segment_hits_box(*a, *b, c, half)
                        && (0..3).any(|k| (t[k] - c[k]).abs() > half[k])
                })
                .count();
            loss += SIGHT_WEIGHT * blocked as f64;
        }
        if self.fixed_height.is_some() {
            // A surface known by its top lies around its id position: the
            // footprint holds it (a thin slab slides along the rays else).
            for k in [0, 2] {
                let out = off[k].abs() - half[k];
                if out > 0.0 {
                    loss += (out / 0.05).powi(2);
                }
            }
        }
        for k in 0..3 {
            let (so, sh) = if k == 1 && self.loose_height {
                (3.0 * PRIOR_OFFSET, 3.0 * PRIOR_LOG_HALF)
            } else {
                (PRIOR_OFFSET, PRIOR_LOG_HALF)
            };
            loss += ((off[k] - self.prior.0[k]) / so).powi(2);
            loss += ((p[3 + k] - self.prior.1[k].max(0.005).ln()) / sh).powi(2);
        }
        loss
    }

    /// Bounds of the parameters: half extents a quarter to four times the
    /// prior's (at least 0.25 m), offsets within a metre of the prior's
    /// plus its size.
    fn bounds(&self) -> [(f64, f64); 6] {
        let (o, h) = self.prior;
        let mut b = [(0.0, 0.0); 6];
        for k in 0..3 {
            let r = 1.0 + 2.0 * h[k];
            b[k] = (o[k] - r, o[k] + r);
            let h = h[k].max(0.005);
            let most = if k == 1 && self.loose_height {
                1.0
            } else {
                0.25
            };
            b[3 + k] = (
                (h / 4.0).max(0.005).ln(),
                (h * 4.0).max(most).min(10.0).ln(),
            );
        }
        if let Some((oy, hy)) = self.fixed_height {
            b[1] = (oy, oy);
            b[4] = (hy.ln(), hy.ln());
        }
        b
    }

    /// The world region (low and high corners) a box of this problem can
    /// reach, its views' anchor being `anchor` (yaw 0).
    fn reach(&self, anchor: [f64; 3]) -> ([f64; 3], [f64; 3]) {
        let b = self.bounds();
        let mut lo = [0.0; 3];
        let mut hi = [0.0; 3];
        for k in 0..3 {
            let h = b[3 + k].1.exp();
            lo[k] = anchor[k] + b[k].0 - h;
            hi[k] = anchor[k] + b[k].1 + h;
        }
        (lo, hi)
    }

    /// Starting points: the prior, and the prior moved across each of the
    /// first views' rays so that it projects onto the stored box's centre
    /// (with [`Problem::sized_starts`], also at the stored box's size).
    fn starts(&self) -> Vec<Params> {
        let ln_half = |h: f64| h.max(0.005).ln();
        let lh = self.prior.1.map(ln_half);
        let p0 = [
            self.prior.0[0],
            self.prior.0[1],
            self.prior.0[2],
            lh[0],
            lh[1],
            lh[2],
        ];
        let mut out = vec![p0];
        for (v, _) in self.views.iter().take(3) {
            let c = v.centre(self.prior.0);
            let depth = v.cam.to_camera(c)[2];
            if depth < 0.1 {
                continue;
            }
            let b = rect_of(v.bbox);
            let q = v
                .cam
                .unproject((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0, depth);
            let d = to_local(
                [q[0] - v.anchor[0], q[1] - v.anchor[1], q[2] - v.anchor[2]],
                v.yaw,
            );
            out.push([d[0], d[1], d[2], lh[0], lh[1], lh[2]]);
            if self.sized_starts {
                // The robust loss is flat far from its minimum: from the
                // prior's size, a thin prior seen as a tall box stays thin.
                let w = ln_half((b[2] - b[0]) * depth / v.cam.f / 2.0);
                let h = ln_half((b[3] - b[1]) * depth / v.cam.f / 2.0);
                out.push([d[0], d[1], d[2], w, h, w]);
            }
        }
        out
    }

    /// The fitted (offset, half extents): a pattern search with halving
    /// steps from each start, within the bounds; the lowest loss wins
    /// (deterministic).
    pub fn solve(&self) -> ([f64; 3], [f64; 3]) {
        let bounds = self.bounds();
        let clamp = |mut p: Params| {
            for k in 0..6 {
                p[k] = p[k].clamp(bounds[k].0, bounds[k].1);
            }
            p
        };
        let mut best_of_all: Option<(f64, Params)> = None;
        for start in self.starts() {
            let (l, p) = self.search(clamp(start), &clamp);
            if best_of_all.is_none_or(|b| l < b.0) {
                best_of_all = Some((l, p));
            }
        }
        unpack(&best_of_all.expect("one start at least").1)
    }

    fn search(&self, start: Params, clamp: &dyn Fn(Params) -> Params) -> (f64, Params) {
        let mut p = start;
        let mut best = self.loss(&p);
        let (mut so, mut sh) = (0.16, 0.32);
        for _ in 0..7 {
            for _ in 0..40 {
                let mut moved = false;
                for k in 0..6 {
                    let step = if k < 3 { so } else { sh };
                    for sign in [1.0, -1.0] {
                        let mut q = p;
                        q[k] += sign * step;
                        let q = clamp(q);
                        let l = self.loss(&q);
                        if l < best - 1e-12 {
                            best = l;
                            p = q;
                            moved = true;
                            break;
                        }
                    }
                }
                if !moved {
                    break;
                }
            }
            so /= 2.0;
            sh /= 2.0;
        }
        (best, p)
    }
}

/// A line of sight: camera, the point just short of the seen object,
/// the object's centre.
pub type Sight = ([f64; 3], [f64; 3], [f64; 3]);

/// Loss of a line of sight through a box.
const SIGHT_WEIGHT: f64 = 8.0;
/// How far short of a seen object its line of sight ends, metres (what
/// lies just under a surface, in a basin or a drawer, is seen past it).
const SIGHT_MARGIN: f64 = 0.15;

/// Depth search: the centre on the ray through the box centre of `bbox`
/// where a box of half extents `half` and `yaw` best covers `bbox`.
fn back_project(cam: &Camera, bbox: [i32; 4], half: [f64; 3], yaw: f64) -> Option<[f64; 3]> {
    back_project_iou(cam, bbox, half, yaw).map(|b| b.1)
}

/// [`back_project`] with the IoU of the box drawn there.
fn back_project_iou(
    cam: &Camera,
    bbox: [i32; 4],
    half: [f64; 3],
    yaw: f64,
) -> Option<(f64, [f64; 3])> {
    let b = rect_of(bbox);
    let (u, v) = ((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0);
    let mut best: Option<(f64, [f64; 3])> = None;
    for k in 0..160 {
        let d = 0.2 * (25.0f64).powf(k as f64 / 159.0);
        let c = cam.unproject(u, v, d);
        if let Some(r) = project_box(cam, c, half, yaw) {
            let s = rect_iou(r, b);
            if best.is_none_or(|x| s > x.0) {
                best = Some((s, c));
            }
        }
    }
    best.filter(|b| b.0 > 0.0)
}

/// Distinct views and their counts, in first-seen order.
fn distinct(views: impl Iterator<Item = View>) -> Vec<(View, u32)> {
    let mut out: Vec<(View, u32)> = Vec::new();
    for v in views {
        match out.iter_mut().find(|(w, _)| {
            w.bbox == v.bbox && w.cam == v.cam && w.anchor == v.anchor && w.yaw == v.yaw
        }) {
            Some(e) => e.1 += 1,
            None => out.push((v, 1)),
        }
    }
    out
}

fn rounded(b: ([f64; 3], [f64; 3]), views: usize) -> BoxFit {
    BoxFit {
        offset: b.0.map(mm),
        half: b.1.map(|h| mm(h).max(0.005)),
        views: views as u32,
    }
}

/// The mean IoU, weighted by count, of a box's projections against the
/// stored boxes of its views.
#[cfg(test)]
fn own_view_iou(views: &[(View, u32)], b: ([f64; 3], [f64; 3])) -> f64 {
    let mut sum = 0.0;
    let mut n = 0.0;
    for (v, k) in views {
        let iou = project_box(&v.cam, v.centre(b.0), b.1, v.yaw)
            .map_or(0.0, |r| rect_iou(r, rect_of(v.bbox)));
        sum += iou * f64::from(*k);
        n += f64::from(*k);
    }
    sum / n.max(1.0)
}

/// Spawn points this near (metres) are one.
const SPAWN_MERGE: f64 = 0.08;

/// A box prior: centre offset and half extents.
pub type Prior = ([f64; 3], [f64; 3]);
/// A floor plan's reachable cells (metres) and floor height.
pub type PlanCells = (Vec<(f64, f64)>, f64);

/// The atlas of the floor plans' fits (a plan with nothing fitted is left
/// out).
pub fn atlas_of(plans: impl IntoIterator<Item = (String, PlanAtlas)>, source: String) -> Atlas {
    Atlas {
        version: crate::scene::atlas::ATLAS_VERSION,
        source,
        plans: plans
            .into_iter()
            .filter(|(_, p)| *p != PlanAtlas::default())
            .map(|(k, v)| (k, std::sync::Arc::new(v)))
            .collect(),
    }
}

/// Every distinct line of sight of the plan's interactions: from the
/// camera to just short of the seen object's centre (an asset's fitted
/// box at its pose, a static's class-level box), with the object's id or
/// asset.
fn sight_lines(obs: &[&Observation], assets: &BTreeMap<String, BoxFit>) -> Vec<(String, Sight)> {
    let mut seen: HashSet<[u64; 6]> = HashSet::new();
    let mut out = Vec::new();
    for o in obs {
        let (who, view, off) = match o {
            Observation::Static {
                id, view, prior, ..
            } => (id.clone(), view, prior.0),
            Observation::Asset { asset, view, prior } => (
                asset.clone(),
                view,
                assets.get(asset).map_or(prior.0, |b| b.offset),
            ),
            _ => continue,
        };
        let w = to_world(off, view.yaw);
        let t = [
            view.anchor[0] + w[0],
            view.anchor[1] + w[1],
            view.anchor[2] + w[2],
        ];
        let a = view.cam.pos;
        let d = [t[0] - a[0], t[1] - a[1], t[2] - a[2]];
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if len <= SIGHT_MARGIN + 0.05 {
            continue;
        }
        let s = (len - SIGHT_MARGIN) / len;
        let b = [a[0] + s * d[0], a[1] + s * d[1], a[2] + s * d[2]];
        let key = [a[0], a[1], a[2], b[0], b[1], b[2]].map(f64::to_bits);
        if seen.insert(key) {
            out.push((who, (a, b, t)));
        }
    }
    out
}

/// Every distinct place a movable object started an episode of the plan,
/// as its drawn box's footprint centre (x, z) and bottom height: the
/// asset's fitted box where the atlas has one, else the class-level box.
fn resting_boxes(obs: &[&Observation], assets: &BTreeMap<String, BoxFit>) -> Vec<[f64; 3]> {
    let mut seen: HashSet<(String, [u64; 3])> = HashSet::new();
    let mut out = Vec::new();
    for o in obs {
        if let Observation::Rest {
            asset,
            pivot,
            yaw,
            prior,
        } = o
        {
            if !seen.insert((asset.clone(), pivot.map(f64::to_bits))) {
                continue;
            }
            let (off, half) = assets.get(asset).map_or(*prior, |b| (b.offset, b.half));
            let w = to_world(off, *yaw);
            out.push([pivot[0] + w[0], pivot[1] + w[1] - half[1], pivot[2] + w[2]]);
        }
    }
    out
}

/// Largest half width or depth (metres) of the prior footprint of a
/// table, desk or counter in the atlas fit, whose prior is centred on its
/// id (chosen on train, 5-fold).
const SURFACE_PRIOR_HALF: f64 = 1.0;

/// How much better (IoU summed over the re-picks) a receptacle's fixed
/// world yaw must draw train's re-picks of elongated objects than the put
/// pose's heading does, to be kept.
const PUT_YAW_MARGIN: f64 = 0.5;

/// Per receptacle, the world yaw (0 or 90 degrees) at which train's
/// re-picks of elongated assets put there are drawn best, back-projected
/// from their boxes; kept where it beats the put pose's heading
/// ([`crate::scene::atlas::put_yaw`]) by [`PUT_YAW_MARGIN`]. THOR turns
/// what it puts to the rotation of the receptacle's trigger box, which
/// the heading gives only when the agent faces the box along one of its
/// axes.
fn fit_put_yaws(obs: &[&Observation], assets: &BTreeMap<String, BoxFit>) -> BTreeMap<String, f64> {
    // Per receptacle: summed IoU at the heading, at 0 and at 90 degrees.
    let mut votes: BTreeMap<&str, [f64; 3]> = BTreeMap::new();
    for o in obs {
        let Observation::Put {
            receptacle,
            asset: Some(asset),
            yaw,
            cam,
            bbox,
            ..
        } = o
        else {
            continue;
        };
        let Some(half) = assets.get(asset).map(|b| b.half) else {
            continue;
        };
        if !is_elongated(half) {
            continue;
        }
        let v = votes.entry(receptacle.as_str()).or_default();
        for (k, y) in [*yaw, 0.0, 90.0].into_iter().enumerate() {
            v[k] += back_project_iou(cam, *bbox, half, y).map_or(0.0, |b| b.0);
        }
    }
    votes
        .into_iter()
        .filter_map(|(r, [heading, zero, ninety])| {
            let (y, best) = if ninety > zero {
                (90.0, ninety)
            } else {
                (0.0, zero)
            };
            (best >= heading + PUT_YAW_MARGIN).then(|| (r.to_string(), y))
        })
        .collect()
}

/// Least objects resting on a surface for their height to set its top.
const MIN_RESTING: usize = 3;

/// The height of a surface's top from the bottoms of the objects that
/// start episodes within its footprint (`c`, `half`, yaw 0): the median of
/// those within 0.25 m below to 0.15 m above the id height when the id
/// lies above the floor (a top-like pivot), else of the 10 cm band most
/// of them share (a pivot at the floor). Objects at the floor or above
/// 2.3 m are not on it.
fn support_top(
    rests: &[[f64; 3]],
    c: [f64; 3],
    half: [f64; 3],
    id_y: f64,
    floor_y: f64,
) -> Option<f64> {
    let mut bottoms: Vec<f64> = rests
        .iter()
        .filter(|r| (r[0] - c[0]).abs() <= half[0] && (r[2] - c[2]).abs() <= half[2])
        .map(|r| r[1])
        .filter(|&b| b > floor_y + 0.15 && b < floor_y + 2.3)
        .collect();
    bottoms.sort_by(f64::total_cmp);
    let mut band: Vec<f64> = if id_y > floor_y + 0.3 {
        bottoms
            .iter()
            .copied()
            .filter(|&b| b >= id_y - 0.25 && b <= id_y + 0.15)
            .collect()
    } else {
        // The densest 10 cm band (the higher one on a tie).
        let mut best: (usize, usize) = (0, 0);
        for i in 0..bottoms.len() {
            let j = bottoms.partition_point(|&b| b <= bottoms[i] + 0.1);
            if j - i >= best.1 - best.0 {
                best = (i, j);
            }
        }
        bottoms[best.0..best.1].to_vec()
    };
    if band.len() < MIN_RESTING {
        return None;
    }
    Some(median(&mut band))
}

/// Fits one floor plan's atlas from its observations (`cells`: its
/// reachable cells and floor height): those of every fit episode for the
/// committed atlas, of the other folds' for a k-fold figure.
pub fn fit_plan(obs: &[&Observation], cells: Option<&PlanCells>) -> PlanAtlas {
    let mut statics: BTreeMap<(String, bool), (Vec<View>, Prior)> = BTreeMap::new();
    let mut assets: BTreeMap<String, (Vec<View>, Prior)> = BTreeMap::new();
    for o in obs {
        match o {
            Observation::Static {
                id,
                open,
                view,
                prior,
            } => statics
                .entry((id.clone(), *open))
                .or_insert((Vec::new(), *prior))
                .0
                .push(*view),
            Observation::Asset { asset, view, prior } => assets
                .entry(asset.clone())
                .or_insert((Vec::new(), *prior))
                .0
                .push(*view),
            _ => {}
        }
    }
    let mut plan = PlanAtlas::default();
    for (asset, (views, prior)) in &assets {
        let views = distinct(views.iter().copied());
        let problem = Problem {
            views: &views,
            prior: *prior,
            free: None,
            loose_height: false,
            fixed_height: None,
            sight: &[],
            sized_starts: false,
        };
        plan.assets
            .insert(asset.clone(), rounded(problem.solve(), views.len()));
    }
    let rests = resting_boxes(obs, &plan.assets);
    let sights = sight_lines(obs, &plan.assets);
    let near = |c: [f64; 3]| -> Vec<(f64, f64)> {
        cells.map_or(Vec::new(), |(cs, _)| {
            cs.iter()
                .copied()
                .filter(|(x, z)| (x - c[0]).abs() < 4.0 && (z - c[2]).abs() < 4.0)
                .collect()
        })
    };
    let floor_y = cells.map(|c| c.1);
    let mut closed: BTreeMap<String, BoxFit> = BTreeMap::new();
    let mut opened: BTreeMap<String, BoxFit> = BTreeMap::new();
    for ((id, open), (views, prior)) in &statics {
        let views = distinct(views.iter().copied());
        let a = views[0].0.anchor;
        let free = near([a[0] + prior.0[0], a[1], a[2] + prior.0[2]]);
        let class = crate::scene::class_of(id);
        let surface = crate::scene::SURFACES.contains(&class.as_str());
        // Shelves are boxes around what stands in them, not slabs under it.
        let rested = surface && class != "Shelf";
        let mut prior = *prior;
        if rested {
            // A table's class-level box is no place to start from: drawn
            // as a slab at its id, it cannot answer THOR's box (which holds
            // the legs), so the class refinement grows it every pass (a
            // dining table 12 m across), and the class-level scene then
            // pushes it off the reachable cells, metres from its id. Left
            // as the prior, the fit kept that width and slid the slab along
            // its views' rays, far from where THOR draws the table.
            for k in [0, 2] {
                prior.0[k] = 0.0;
                prior.1[k] = prior.1[k].min(SURFACE_PRIOR_HALF);
            }
        }
        let mut problem = Problem {
            views: &views,
            prior,
            free: cells.map(|(_, fy)| (&free[..], *fy)),
            loose_height: surface || crate::scene::BASINS.contains(&class.as_str()),
            fixed_height: None,
            sight: &[],
            sized_starts: true,
        };
        // The lines of sight that pass where the box may be.
        let reach = problem.reach(a);
        let crossing: Vec<Sight> = sights
            .iter()
            .filter(|(who, (p, q, _))| {
                who != id
                    && (0..3).all(|k| p[k].min(q[k]) <= reach.1[k] && p[k].max(q[k]) >= reach.0[k])
            })
            .map(|(_, l)| *l)
            .collect();
        problem.sight = &crossing;
        let mut fit = problem.solve();
        // A surface's top is where what rests on it stands: the views alone
        // slide a thin slab along their rays.
        if let (true, Some(fy)) = (rested, floor_y) {
            let half_y = crate::scene::SURFACE_THICKNESS / 2.0;
            let mut last: Option<f64> = None;
            for _ in 0..2 {
                let c = [a[0] + fit.0[0], a[1] + fit.0[1], a[2] + fit.0[2]];
                let Some(top) = support_top(&rests, c, fit.1, a[1], fy) else {
                    break;
                };
                if last.is_some_and(|l| (l - top).abs() < 0.02) {
                    break;
                }
                last = Some(top);
                problem.fixed_height = Some((top - half_y - a[1], half_y));
                problem.loose_height = false;
                fit = problem.solve();
            }
        }
        let fit = rounded(fit, views.len());
        if *open {
            opened.insert(id.clone(), fit);
        } else {
            closed.insert(id.clone(), fit);
        }
    }
    // A receptacle seen only open keeps its class box closed.
    for (id, fit) in closed {
        let open = opened.remove(&id);
        plan.statics.insert(id, StaticFit { closed: fit, open });
    }
    for (id, fit) in opened {
        let prior = &statics[&(id.clone(), true)].1;
        plan.statics.insert(
            id,
            StaticFit {
                closed: rounded(*prior, 0),
                open: Some(fit),
            },
        );
    }
    // Spawn points and slice layouts, with the assets' fitted extents.
    // Per put key: placed centres and counts.
    let mut by_key: BTreeMap<String, Vec<[f64; 4]>> = BTreeMap::new();
    // Per receptacle: (centre, count, the largest footprint put there).
    let mut spawns: BTreeMap<String, Vec<([f64; 3], u32, f64)>> = BTreeMap::new();
    let mut slices: BTreeMap<(String, u32), Vec<[f64; 3]>> = BTreeMap::new();
    // The puts each trigger floor is fitted to, per receptacle of the
    // classes THOR fills from one trigger box.
    let mut by_receptacle: BTreeMap<&str, Vec<TriggerPut>> = BTreeMap::new();
    plan.put_yaws = fit_put_yaws(obs, &plan.assets);
    for o in obs {
        match o {
            Observation::Put {
                receptacle,
                key,
                asset,
                half,
                yaw,
                cam,
                bbox,
                agent,
                others,
            } => {
                let half = asset
                    .as_ref()
                    .and_then(|a| plan.assets.get(a))
                    .map_or(*half, |b| b.half);
                if is_trigger_class(receptacle) {
                    by_receptacle
                        .entry(receptacle.as_str())
                        .or_default()
                        .push(TriggerPut {
                            agent: agent.0,
                            put_cam: agent.1,
                            half,
                            others: others.clone(),
                            cam: *cam,
                            bbox: *bbox,
                            seen: back_project(cam, *bbox, half, 0.0),
                        });
                }
                // On a surface the object stands on its fitted top: the ray
                // through the box's centre meets that height. Elsewhere (a
                // shelf of unknown height) the depth is where the object's
                // size matches the box.
                let on_top = plan
                    .statics
                    .get(receptacle)
                    .filter(|_| {
                        crate::scene::SURFACES
                            .contains(&crate::scene::class_of(receptacle).as_str())
                    })
                    .zip(parse_object_id(receptacle))
                    .and_then(|(f, (_, _, y, _))| {
                        let top = y + f.closed.offset[1] + f.closed.half[1] + half[1];
                        let b = rect_of(*bbox);
                        let q = cam.unproject((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0, 1.0);
                        let dy = q[1] - cam.pos[1];
                        let t = (top - cam.pos[1]) / dy;
                        (dy.abs() > 1e-6 && (0.2..5.0).contains(&t)).then(|| {
                            [
                                cam.pos[0] + t * (q[0] - cam.pos[0]),
                                top,
                                cam.pos[2] + t * (q[2] - cam.pos[2]),
                            ]
                        })
                    });
                // The scene's rule (a quarter-turn yaw is its own heading's
                // yaw); a slice (no asset) keeps the heading's.
                let yaw = if asset.is_some() {
                    put_yaw_of(&plan, receptacle, half, *yaw)
                } else {
                    *yaw
                };
                let Some(p) = on_top.or_else(|| back_project(cam, *bbox, half, yaw)) else {
                    continue;
                };
                let placed = by_key.entry(key.clone()).or_default();
                match placed.iter_mut().find(|q| {
                    ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2)).sqrt()
                        < SPAWN_MERGE
                }) {
                    Some(q) => {
                        for i in 0..3 {
                            q[i] = (q[i] * q[3] + p[i]) / (q[3] + 1.0);
                        }
                        q[3] += 1.0;
                    }
                    None => placed.push([p[0], p[1], p[2], 1.0]),
                }
                let list = spawns.entry(receptacle.clone()).or_default();
                let d = |q: &[f64; 3]| {
                    ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2)).sqrt()
                };
                let reach = half[0].max(half[2]);
                match list.iter_mut().find(|(q, _, _)| d(q) < SPAWN_MERGE) {
                    Some((q, n, r)) => {
                        let k = *n as f64;
                        for i in 0..3 {
                            q[i] = (q[i] * k + p[i]) / (k + 1.0);
                        }
                        *n += 1;
                        *r = r.max(reach);
                    }
                    None => list.push((p, 1, reach)),
                }
            }
            Observation::Slice {
                asset,
                index,
                whole,
                whole_prior,
                half,
                cam,
                bbox,
            } => {
                let offset = plan.assets.get(asset).map_or(*whole_prior, |b| b.offset);
                let o = to_world(offset, whole.1);
                let c = [whole.0[0] + o[0], whole.0[1] + o[1], whole.0[2] + o[2]];
                // A slice's stored box is often the part the other slices
                // leave visible: its size says little of its depth, so the
                // slice lies at the whole's depth.
                let _ = half;
                let depth = cam.to_camera(c)[2];
                if depth > 0.1 {
                    let b = rect_of(*bbox);
                    let p = cam.unproject((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0, depth);
                    let d = to_local([p[0] - c[0], p[1] - c[1], p[2] - c[2]], whole.1);
                    slices.entry((asset.clone(), *index)).or_default().push(d);
                }
            }
            _ => {}
        }
    }
    for (r, puts) in by_receptacle {
        let Some(((_, x, y, z), fit)) = parse_object_id(r).zip(plan.statics.get(r)) else {
            continue;
        };
        let c = fit.closed.offset;
        let within = ([x + c[0], y + c[1], z + c[2]], fit.closed.half);
        if let Some(t) = fit_trigger(&puts, within) {
            plan.triggers.insert(r.to_string(), t);
        }
    }
    for (r, list) in spawns {
        let mut pts: Vec<[f64; 4]> = list
            .into_iter()
            .map(|(p, _, r)| [mm(p[0]), mm(p[1]), mm(p[2]), mm(r)])
            .collect();
        pts.sort_by(|a, b| {
            a[0].total_cmp(&b[0])
                .then(a[1].total_cmp(&b[1]))
                .then(a[2].total_cmp(&b[2]))
        });
        pts.dedup();
        plan.spawns.insert(r, pts);
    }
    for (key, mut placed) in by_key {
        for q in placed.iter_mut() {
            *q = [mm(q[0]), mm(q[1]), mm(q[2]), q[3]];
        }
        // Most often first; then by position (a fixed order).
        placed.sort_by(|a, b| {
            b[3].total_cmp(&a[3])
                .then(a[0].total_cmp(&b[0]))
                .then(a[1].total_cmp(&b[1]))
                .then(a[2].total_cmp(&b[2]))
        });
        plan.puts.insert(key, placed);
    }
    for ((asset, index), mut ds) in slices {
        let mut m = [0.0; 3];
        for (k, m) in m.iter_mut().enumerate() {
            let mut v: Vec<f64> = ds.iter_mut().map(|d| d[k]).collect();
            *m = mm(median(&mut v));
        }
        plan.slices.entry(asset).or_default().insert(index, m);
    }
    plan
}

/// Reachable cells (metres) and floor height of a floor plan from one of
/// its episodes.
pub fn plan_cells(layout: &crate::alfred::layout::Layout, floor_y: f64) -> PlanCells {
    let mut cells: Vec<(i32, i32)> = layout.cells.iter().copied().collect();
    cells.sort_unstable();
    (
        cells
            .into_iter()
            .map(|(x, z)| (x as f64 * GRID, z as f64 * GRID))
            .collect(),
        floor_y,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view_of(cam: Camera, c: [f64; 3], h: [f64; 3], anchor: [f64; 3]) -> View {
        let r = project_box(&cam, c, h, 0.0).unwrap();
        View {
            cam,
            bbox: [
                r[0].floor() as i32,
                r[1].floor() as i32,
                (r[2].ceil() as i32 - 1).max(0),
                (r[3].ceil() as i32 - 1).max(0),
            ],
            anchor,
            yaw: 0.0,
        }
    }

    /// Fits a box with centre `off` from the anchor (1, 0.5, 2) and half
    /// extents `half` from its views by `cams` (the first view's left half
    /// hidden when `occluded`), from a prior wrong by a third in every size
    /// and 10 cm in every offset; asserts the fit within `tol` metres.
    fn recovers(off: [f64; 3], half: [f64; 3], cams: &[Camera], occluded: bool, tol: f64) {
        let anchor = [1.0, 0.5, 2.0];
        let c = [anchor[0] + off[0], anchor[1] + off[1], anchor[2] + off[2]];
        let mut views: Vec<(View, u32)> = cams
            .iter()
            .map(|&cam| (view_of(cam, c, half, anchor), 1))
            .collect();
        if occluded {
            let b = &mut views[0].0.bbox;
            b[0] = (b[0] + b[2]) / 2;
        }
        let p = Problem {
            views: &views,
            prior: ([0.0, 0.1, 0.1], [0.4, 0.27, 0.1]),
            free: None,
            loose_height: false,
            fixed_height: None,
            sight: &[],
            sized_starts: false,
        };
        let (o, h) = p.solve();
        for k in 0..3 {
            assert!((o[k] - off[k]).abs() < tol, "offset {o:?}");
            assert!((h[k] - half[k]).abs() < tol, "half {h:?}");
        }
    }

    #[test]
    fn a_slice_picked_up_again_where_it_was_put_is_a_put() {
        use crate::scene::state::tests::{episode, scene, COUNTER};
        let slice = "Apple|-01.00|+00.95|+00.00|AppleSliced_1";
        let mut ep = episode(&[
            (Action::PickupObject, Some(slice), None),
            (Action::PutObject, Some(slice), Some(COUNTER)),
            (Action::PickupObject, Some(slice), None),
        ]);
        for it in &mut ep.interactions {
            it.bbox = Some([140, 150, 160, 170]);
        }
        let rules = SizeTable::empty();
        let puts: Vec<_> = observations(&ep, scene(), &rules)
            .into_iter()
            .filter_map(|o| match o {
                Observation::Put {
                    receptacle,
                    key,
                    asset,
                    half,
                    ..
                } => Some((receptacle, key, asset, half)),
                _ => None,
            })
            .collect();
        let (poses, _) = replay(&ep);
        assert_eq!(
            puts,
            [(
                COUNTER.to_string(),
                put_key(COUNTER, &poses[1], "AppleSliced"),
                None,
                rules.half("AppleSliced"),
            )]
        );
    }

    #[test]
    fn the_trigger_fit_replays_the_puts_of_a_known_floor() {
        use crate::geometry::Pose;
        // A microwave's floor 1 m ahead of a row of agent cells facing +x,
        // puts of three sizes from each, one with a cup already inside.
        let truth = Trigger {
            centre: [1.0, 0.9, 0.0],
            half: [0.25, 0.2],
            puts: 0,
        };
        let cup = ([0.82, 0.95, 0.0], [0.05, 0.05, 0.05]);
        let mut puts = Vec::new();
        for gz in -1..=1 {
            for half in [[0.05, 0.05, 0.05], [0.1, 0.04, 0.1], [0.03, 0.03, 0.03]] {
                for others in [vec![], vec![cup]] {
                    let pose = Pose {
                        gx: 0,
                        gz,
                        rotation: 90,
                        horizon: 30,
                    };
                    let cam = view_camera(&pose, 0.9, 0);
                    let agent = [pose.x(), 0.9, pose.z()];
                    let (c, _) = truth.place(agent, &cam, half, &others).unwrap();
                    let bbox = view_of(cam, c, half, c).bbox;
                    puts.push(TriggerPut {
                        agent,
                        put_cam: cam,
                        half,
                        others,
                        cam,
                        bbox,
                        seen: back_project(&cam, bbox, half, 0.0),
                    });
                }
            }
        }
        // The receptacle's fitted box is larger than its floor.
        let fit = fit_trigger(&puts, ([1.0, 0.95, 0.0], [0.35, 0.15, 0.3])).unwrap();
        assert_eq!(fit.puts, puts.len() as u32);
        for p in &puts {
            let want = truth
                .place(p.agent, &p.put_cam, p.half, &p.others)
                .unwrap()
                .0;
            let got = fit.place(p.agent, &p.put_cam, p.half, &p.others).unwrap().0;
            let d = (0..3)
                .map(|k| (want[k] - got[k]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(d < 0.03, "{got:?} for {want:?} ({fit:?})");
        }
        // Too few puts: no floor.
        assert!(fit_trigger(&puts[..2], ([1.0, 0.95, 0.0], [0.35, 0.15, 0.3])).is_none());
    }

    #[test]
    fn the_multi_view_fit_recovers_a_known_box() {
        // A 0.6 x 0.4 x 0.3 box whose centre is 0.2 m above and 0.1 m east
        // of its id position, seen from three sides.
        let cams = [
            Camera::new(1.0, 0.9, 0.5, 0.0, 30.0),
            Camera::new(-0.5, 0.9, 2.0, 90.0, 15.0),
            Camera::new(2.75, 0.9, 2.25, 270.0, 30.0),
        ];
        recovers([0.1, 0.2, 0.0], [0.3, 0.2, 0.15], &cams, false, 0.03);
    }

    #[test]
    fn an_occluded_edge_does_not_drag_the_fit() {
        // The same box, but in one of four views an occluder hides its
        // left half: the robust loss keeps the fit on the other views.
        let cams = [
            Camera::new(1.0, 0.9, 0.5, 0.0, 30.0),
            Camera::new(0.75, 0.9, 0.75, 0.0, 30.0),
            Camera::new(-0.5, 0.9, 2.0, 90.0, 15.0),
            Camera::new(2.75, 0.9, 2.25, 270.0, 30.0),
        ];
        recovers([0.0, 0.2, 0.0], [0.3, 0.2, 0.15], &cams, true, 0.04);
    }

    #[test]
    fn one_view_leaves_depth_to_the_prior_and_matches_the_view() {
        let anchor = [0.0, 0.9, 2.0];
        let half = [0.3, 0.2, 0.3];
        let cam = Camera::new(0.0, 0.9, 0.0, 0.0, 30.0);
        let views = vec![(view_of(cam, anchor, half, anchor), 1)];
        let p = Problem {
            views: &views,
            prior: ([0.0, 0.0, 0.0], [0.2, 0.3, 0.3]),
            free: None,
            loose_height: false,
            fixed_height: None,
            sight: &[],
            sized_starts: false,
        };
        let (o, h) = p.solve();
        let r = project_box(&cam, [o[0], 0.9 + o[1], 2.0 + o[2]], h, 0.0).unwrap();
        let b = rect_of(views[0].0.bbox);
        assert!(rect_iou(r, b) > 0.9, "{r:?} vs {b:?}");
    }

    #[test]
    fn a_view_far_from_a_thin_prior_is_matched_from_its_own_size() {
        // A real view (FloorPlan316, three train episodes open this drawer
        // from here): THOR's box is tall and narrow, the class box a wide
        // 4 cm front. From the prior's size the robust loss is flat (every
        // edge far off) and the fit stays a flat front (IoU 0.35 with its
        // own view); a start at the view's own size doubles that (0.68:
        // the prior still holds the depth the one view leaves open).
        let view = View {
            cam: Camera::new(0.25, 0.901932836, 0.0, 270.0, 60.0),
            bbox: [211, 69, 241, 176],
            anchor: [-0.56, 0.45, 0.49],
            yaw: 0.0,
        };
        let views = vec![(view, 3)];
        let fit = |sized_starts: bool| {
            let p = Problem {
                views: &views,
                prior: ([-0.00125, -0.144, 0.03625], [0.36125, 0.02, 0.32625]),
                free: None,
                loose_height: false,
                fixed_height: None,
                sight: &[],
                sized_starts,
            };
            let b = p.solve();
            own_view_iou(&views, b)
        };
        let (without, with) = (fit(false), fit(true));
        assert!(with > 0.6, "sized start: IoU {with}, without {without}");
        assert!(with > without + 0.2, "without {without}, with {with}");
    }

    /// Re-picks of an asset with half extents `half` put into a basin,
    /// seen from three poses facing +z (a put heading of 0), THOR's boxes
    /// drawn with the object at world yaw `thor_yaw`.
    fn repicks(half: [f64; 3], thor_yaw: f64) -> (Vec<Observation>, BTreeMap<String, BoxFit>) {
        const BASIN: &str = "SinkBasin|+00.00|+00.80|+01.00";
        let obs = [(-0.25, 0.0), (0.0, 0.0), (0.25, 0.25)]
            .iter()
            .map(|&(x, dz)| {
                let cam = Camera::new(x, 0.9, dz, 0.0, 45.0);
                let c = [0.05, 0.82, 1.0];
                let r = project_box(&cam, c, half, thor_yaw).unwrap();
                Observation::Put {
                    receptacle: BASIN.to_string(),
                    key: String::new(),
                    asset: Some("Knife_1".to_string()),
                    half,
                    yaw: crate::scene::atlas::put_yaw(0.0),
                    cam,
                    bbox: [
                        r[0].floor() as i32,
                        r[1].floor() as i32,
                        r[2].ceil() as i32 - 1,
                        r[3].ceil() as i32 - 1,
                    ],
                    agent: ([x, 0.9, dz], cam),
                    others: Vec::new(),
                }
            })
            .collect();
        let assets = BTreeMap::from([(
            "Knife_1".to_string(),
            BoxFit {
                offset: [0.0; 3],
                half,
                views: 3,
            },
        )]);
        (obs, assets)
    }

    #[test]
    fn a_receptacle_that_turns_elongated_objects_gets_its_put_yaw() {
        let knife = [0.15, 0.01, 0.02];
        // THOR left the knife along the view, a quarter turn from the
        // heading: the basin's yaw is fitted.
        let (obs, assets) = repicks(knife, 90.0);
        let refs: Vec<&Observation> = obs.iter().collect();
        let yaws = fit_put_yaws(&refs, &assets);
        assert_eq!(yaws.values().copied().collect::<Vec<_>>(), [90.0]);
        // Drawn at the heading's yaw, the heading stays.
        let (obs, assets) = repicks(knife, 0.0);
        let refs: Vec<&Observation> = obs.iter().collect();
        assert!(fit_put_yaws(&refs, &assets).is_empty());
        // A round object's yaw says nothing.
        let (obs, assets) = repicks([0.04, 0.04, 0.045], 90.0);
        let refs: Vec<&Observation> = obs.iter().collect();
        assert!(fit_put_yaws(&refs, &assets).is_empty());
    }

    #[test]
    fn back_projection_finds_the_depth_of_a_known_size() {
        let cam = Camera::new(0.0, 0.9, 0.0, 0.0, 30.0);
        let c = [0.2, 0.9, 1.3];
        let half = [0.05, 0.05, 0.05];
        let v = view_of(cam, c, half, c);
        let p = back_project(&cam, v.bbox, half, 0.0).unwrap();
        let d = ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt();
        // The depth comes from a size in whole pixels (a 10 cm box 1.3 m
        // away is 20 px): within 6 % of it.
        assert!(d < 0.08, "{p:?} vs {c:?}");
    }

    #[test]
    fn a_surface_top_is_where_its_objects_rest() {
        let floor = 0.0;
        let rest = |x: f64, b: f64| [x, b, 0.0];
        // A counter whose id is its top (0.95): objects on it at 0.90-0.92,
        // one in a cabinet below, one on a shelf above, one outside it.
        let rests = [
            rest(0.1, 0.90),
            rest(0.2, 0.91),
            rest(-0.3, 0.92),
            rest(0.0, 0.10),
            rest(0.0, 1.65),
            rest(3.0, 0.91),
        ];
        let top = support_top(&rests, [0.0, 0.9, 0.0], [0.5, 0.03, 0.5], 0.95, floor);
        assert_eq!(top, Some(0.91));
        // A table whose pivot is at the floor: the band most share.
        let rests = [
            rest(0.1, 0.74),
            rest(0.2, 0.75),
            rest(-0.3, 0.76),
            rest(0.0, 0.40),
        ];
        let top = support_top(&rests, [0.0, 0.4, 0.0], [0.5, 0.03, 0.5], 0.01, floor);
        assert_eq!(top, Some(0.75));
        // Too few: the views alone settle it.
        assert_eq!(
            support_top(&rests[..2], [0.0, 0.4, 0.0], [0.5, 0.03, 0.5], 0.01, floor),
            None
        );
    }

    #[test]
    fn a_box_across_a_line_of_sight_costs_unless_it_holds_what_was_seen() {
        let cam = Camera::new(0.0, 0.9, 0.0, 0.0, 30.0);
        let anchor = [0.0, 0.3, 2.0];
        let half = [0.3, 0.05, 0.3];
        let views = vec![(view_of(cam, anchor, half, anchor), 1)];
        let mut p = Problem {
            views: &views,
            prior: ([0.0; 3], half),
            free: None,
            loose_height: false,
            fixed_height: None,
            sight: &[],
            sized_starts: false,
        };
        let params = [0.0, 0.0, 0.0, half[0].ln(), half[1].ln(), half[2].ln()];
        let plain = p.loss(&params);
        // Something seen beyond the box, under it: its line passes through.
        let beyond = [[cam.pos, [0.0, 0.1, 2.3], [0.0, 0.0, 2.45]]];
        let sights: Vec<Sight> = beyond.iter().map(|s| (s[0], s[1], s[2])).collect();
        p.sight = &sights;
        assert!((p.loss(&params) - plain - SIGHT_WEIGHT).abs() < 1e-9);
        // Something seen inside the box: no cost.
        let inside: Vec<Sight> = vec![(cam.pos, [0.0, 0.3, 1.9], [0.0, 0.3, 2.05])];
        p.sight = &inside;
        assert!((p.loss(&params) - plain).abs() < 1e-9);
    }
}
