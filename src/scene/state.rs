//! The scene as a function of the step (contract §4, "Scene state through the
//! episode"): the initial scene with the expert's interactions before step
//! t applied in order. A stage walks the episode once and changes the scene
//! it holds only at interaction steps, so the work per view does not grow.
//!
//! - `PickupObject o`: o and what lies in it leave the world (not drawn, not
//!   detected) until it is put down.
//! - `PutObject o r`: o (with its contents) lies in or on r, where the
//!   receptacle class's [`PutRule`] says.
//! - `SliceObject o`: o becomes its slices, laid out by the slice class's
//!   [`SliceRule`].
//! - `OpenObject` / `CloseObject r`: r is open / closed. The proxy draws a
//!   receptacle as its fitted box, which ALFRED's boxes show open, in both
//!   states; the state is kept for the record.
//! - Other interactions change no geometry.

use std::collections::{BTreeMap, HashMap, HashSet};

use serde::{Deserialize, Serialize};

use super::{class_of, Kind, Scene, SceneObject};
use crate::alfred::traj::{Episode, Interaction};
use crate::geometry::{Action, Pose};
use crate::scene::sizes::SizeTable;

/// Where a put object lies on or in a receptacle of one class (fitted on
/// train by `calibrate`, committed in the size table). THOR (2.1's
/// `PutObject`) tries the receptacle's spawn points nearest to the agent
/// first; the proxy knows the receptacle only as a box, so the rule says
/// which point of the box stands in for that, and at what height.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PutRule {
    /// Where on the footprint.
    pub spot: Spot,
    /// Keep the object's footprint this many metres inside the
    /// receptacle's (none: no clamp; only for [`Spot::Ahead`]).
    pub margin: Option<f64>,
    /// Which height `dy` is added to.
    pub height: Height,
    /// Metres added to the height.
    pub dy: f64,
    /// Moves the placed centre, at its depth, into THOR's box of the
    /// receptacle at the put (none: where the spot and height put it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub anchor: Option<Anchor>,
    /// Train samples the rule was fitted on.
    pub samples: usize,
}

/// Where a put object's centre lies in the view of the put, relative to
/// THOR's box of the receptacle there (ALFRED stores it with the action):
/// the receptacle's extent in the image is THOR's, not the proxy's box of
/// a median size, and the expert takes the object back from that same view.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Anchor {
    /// Pixels the centre keeps inside the box's left and right edges (the
    /// centre column, clamped so; a box narrower than twice this: its
    /// middle).
    pub margin: f64,
    /// Pixels above the box's bottom edge the centre lies (none: the row
    /// the spot and height give).
    pub above_bottom: Option<f64>,
}

/// Where on a receptacle's footprint a put object lands.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Spot {
    /// The footprint's centre (small receptacles: a pan, a plate).
    Centre,
    /// This many metres straight ahead of the agent.
    Ahead(f64),
    /// The footprint's point nearest to the agent.
    Nearest,
    /// Straight ahead of the agent, at the receptacle position's distance
    /// along the heading less this many metres: THOR tries the spawn points
    /// nearest the agent first, which lie straight ahead of it on the
    /// receptacle's inside (a fridge shelf, a microwave's floor), and the
    /// receptacle's position says how deep that inside is.
    Depth(f64),
}

/// The height a put object's centre is measured from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Height {
    /// The receptacle box's top plus the object's half height.
    Top,
    /// The agent's eye (camera) height.
    Eye,
    /// The agent's centre height (THOR sorts spawn points by the distance
    /// to it), kept within the receptacle box, plus the object's half height.
    Agent,
    /// The floor (the agent's centre height below its centre) plus the
    /// object's half height: the shelf is a height above the floor.
    Floor,
    /// The receptacle's position (its object id's y) plus the object's half
    /// height.
    Pivot,
}

impl Default for PutRule {
    /// Centred on the receptacle's top, for classes never fitted.
    fn default() -> Self {
        PutRule {
            spot: Spot::Centre,
            margin: None,
            height: Height::Top,
            dy: 0.0,
            anchor: None,
            samples: 0,
        }
    }
}

/// How the slices of one sliced class lie within the whole object's box.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SliceRule {
    /// How many slices the object becomes (`<id>|<Type>Sliced_1..=count`).
    pub count: u32,
    /// Per slice index: the offset of its centre from the whole object's
    /// centre, in the object's own frame (x, y, z metres; yaw from
    /// `object_poses`).
    pub offsets: BTreeMap<u32, [f64; 3]>,
    /// The offset of indices without their own.
    pub default: [f64; 3],
}

/// What an object's present position came from (for fitting the rules).
#[derive(Debug, Clone, PartialEq)]
pub enum Placed {
    /// Where the episode started it.
    Initial,
    /// Put by the expert onto a receptacle of `class`.
    Put {
        /// The receptacle's class.
        class: String,
        /// What the rule saw.
        ctx: PutContext,
    },
    /// Made by slicing a whole object.
    Slice {
        /// The slice class (`AppleSliced`).
        class: String,
        /// The slice index.
        index: u32,
        /// The whole object's centre and yaw when sliced.
        whole: ([f64; 3], f64),
    },
    /// Moved as the content of another object.
    Carried,
}

/// What a put rule places an object from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PutContext {
    /// The receptacle's position as its object id gives it (THOR's pivot).
    pub r_pos: [f64; 3],
    /// The receptacle's box centre.
    pub r_center: [f64; 3],
    /// Its half extents.
    pub r_half: [f64; 3],
    /// Its yaw in degrees.
    pub r_yaw: f64,
    /// The agent's (x, z) at the put.
    pub agent: [f64; 2],
    /// The agent's heading at the put, degrees.
    pub heading: f64,
    /// The camera's horizon at the put, degrees (down positive).
    pub horizon: f64,
    /// The put object's half extents.
    pub o_half: [f64; 3],
    /// The agent's eye (camera) height at the put.
    pub eye_y: f64,
    /// THOR's box of the receptacle in the view of the put, as ALFRED
    /// stores it with the action (inclusive pixel corners), if it does.
    pub seen: Option<[i32; 4]>,
}

/// The centre a put object gets under `rule`.
pub fn place(rule: &PutRule, c: &PutContext) -> [f64; 3] {
    let (bottom, top) = (c.r_center[1] - c.r_half[1], c.r_center[1] + c.r_half[1]);
    let y = rule.dy
        + match rule.height {
            Height::Top => top + c.o_half[1],
            Height::Eye => c.eye_y,
            Height::Agent => {
                (c.eye_y - crate::geometry::CAMERA_Y_OFFSET).clamp(bottom, top) + c.o_half[1]
            }
            Height::Floor => {
                c.eye_y - crate::geometry::CAMERA_Y_OFFSET - crate::geometry::AGENT_CENTRE_HEIGHT
                    + c.o_half[1]
            }
            Height::Pivot => c.r_pos[1] + c.o_half[1],
        };
    // The target point in the receptacle's frame, clamped to its footprint.
    let (s, co) = c.r_yaw.to_radians().sin_cos();
    let to_local = |p: [f64; 2]| {
        let (dx, dz) = (p[0] - c.r_center[0], p[1] - c.r_center[2]);
        (dx * co - dz * s, dx * s + dz * co)
    };
    let clamp = |(lx, lz): (f64, f64), m: f64| {
        let hx = (c.r_half[0] - m).max(0.0);
        let hz = (c.r_half[2] - m).max(0.0);
        (lx.clamp(-hx, hx), lz.clamp(-hz, hz))
    };
    // Ahead and Depth: a point straight ahead of the agent.
    let (hs, hc) = c.heading.to_radians().sin_cos();
    let ahead = |forward: f64| [c.agent[0] + forward * hs, c.agent[1] + forward * hc];
    let point = match rule.spot {
        Spot::Centre | Spot::Nearest => None,
        Spot::Ahead(forward) => Some(ahead(forward)),
        Spot::Depth(less) => {
            let depth = (c.r_pos[0] - c.agent[0]) * hs + (c.r_pos[2] - c.agent[1]) * hc;
            Some(ahead(depth - less))
        }
    };
    let (lx, lz) = match (point, rule.spot) {
        (Some(p), _) => match rule.margin {
            None => return [p[0], y, p[1]],
            Some(m) => clamp(to_local(p), m),
        },
        (None, Spot::Nearest) => {
            // The object must fit: its centre keeps its half width inside.
            let m = rule.margin.unwrap_or(0.0) + c.o_half[0].max(c.o_half[2]);
            clamp(to_local(c.agent), m)
        }
        (None, _) => (0.0, 0.0),
    };
    anchored(
        rule,
        c,
        [
            c.r_center[0] + lx * co + lz * s,
            y,
            c.r_center[2] - lx * s + lz * co,
        ],
    )
}

/// `p` moved by the rule's [`Anchor`], at its depth in the view of the put,
/// into THOR's box of the receptacle there; `p` itself without an anchor
/// or a stored box, or when `p` is not in front of the camera.
fn anchored(rule: &PutRule, c: &PutContext, p: [f64; 3]) -> [f64; 3] {
    let (Some(a), Some(b)) = (rule.anchor, c.seen) else {
        return p;
    };
    if b[2] < b[0] || b[3] < b[1] {
        return p;
    }
    let cam = crate::geometry::Camera::new(
        c.agent[0],
        c.eye_y - crate::geometry::CAMERA_Y_OFFSET,
        c.agent[1],
        c.heading,
        c.horizon,
    );
    let q = cam.to_camera(p);
    if q[2] < 0.05 {
        return p;
    }
    let (u, v) = cam.project_camera(q);
    let (left, right) = (b[0] as f64, (b[2] + 1) as f64);
    let u = if right - left > 2.0 * a.margin {
        u.clamp(left + a.margin, right - a.margin)
    } else {
        (left + right) / 2.0
    };
    let v = a.above_bottom.map_or(v, |k| (b[3] + 1) as f64 - k);
    cam.unproject(u, v, q[2])
}

/// The centre of slice `index` of a whole object at `center` with `yaw`.
pub fn slice_center(offset: [f64; 3], center: [f64; 3], yaw: f64) -> [f64; 3] {
    let (s, c) = yaw.to_radians().sin_cos();
    [
        center[0] + offset[0] * c + offset[2] * s,
        center[1] + offset[1],
        center[2] - offset[0] * s + offset[2] * c,
    ]
}

/// The objects of `scene` in the world within [`BLOCKER_RANGE`] of
/// receptacle `r`'s id position (horizontally), but `o`: centres and world
/// half extents.
pub fn blockers(scene: &Scene, r: &str, o: &str) -> Vec<super::atlas::Blocker> {
    let Some((_, x, _, z)) = crate::alfred::object_id::parse_object_id(r) else {
        return Vec::new();
    };
    scene
        .objects
        .iter()
        .filter(|k| {
            k.kind == Kind::Object
                && !k.hidden
                && k.id != o
                && k.id != r
                && (k.asset.is_some() || is_slice_id(&k.id))
                && (k.center[0] - x).hypot(k.center[2] - z) < BLOCKER_RANGE
        })
        .map(|k| (k.center, super::atlas::world_half(k.half, k.yaw_deg)))
        .collect()
}

/// How many of train's puts a put key must have seen before the put takes
/// one of the places they left objects at: two for a fridge, whose shelves
/// hold another set of objects in every episode, so that one remembered
/// outcome says less of where THOR puts the next object than its PutObject
/// replayed on the fridge's trigger floor (atlas scenes; FIDELITY.md has
/// the figures); one elsewhere.
pub fn key_min_puts(receptacle_class: &str) -> f64 {
    match receptacle_class {
        "Fridge" => 2.0,
        _ => 1.0,
    }
}

/// How far from a receptacle's id another object may block a put.
pub const BLOCKER_RANGE: f64 = 1.5;

/// Whether a slice id: more than four fields, the last `<Type>Sliced_<n>`.
pub fn is_slice_id(id: &str) -> bool {
    id.split('|').count() > 4 && id.rsplit('|').next().is_some_and(|l| l.contains("Sliced"))
}

/// Another object takes a spawn point when their centres are nearer
/// (horizontally) than this share of the sum of their footprints' largest
/// half extents, and their heights overlap.
pub const SPAWN_TAKEN: f64 = 0.7;
/// An object fits a spawn point where train put one this much (metres of
/// footprint half extent) smaller.
pub const SPAWN_FIT: f64 = 0.01;
/// Train's puts into a receptacle (under any key) whose places lie within
/// this much (metres, on every axis) of a spawn point are its support.
pub const SPAWN_SUPPORT_RADIUS: f64 = 0.05;
/// Metres of distance to the agent that each unit of `ln(1 + support)`
/// is worth when the spawn points of a put no train put shares are
/// ordered: a point many puts ended at is a grid point THOR uses, where a
/// point seen once may be a stray back-projection.
pub const SPAWN_SUPPORT_WEIGHT: f64 = 0.05;
/// The line of sight from the agent's eye to a spawn point ends this much
/// (metres) short of the point: what lies on the point itself is a taker,
/// not a screen.
pub const SPAWN_SIGHT_SHORT: f64 = 0.05;
/// How far (share of the way) a fitted slice's depth in its whole is drawn
/// from its own fit towards the line through the layout's slices.
pub const SLICE_LINE_WEIGHT: f64 = 0.5;
/// An object the expert takes out of a receptacle lies in it when its
/// centre is within the receptacle's largest half extent plus this much
/// (metres) of the receptacle's centre on every axis.
pub const REACH_MARGIN: f64 = 0.5;

/// What the expert takes out of a receptacle it opened lies in it: an
/// object picked up (its first interaction) while the receptacle the expert
/// opened last is still open, near that receptacle's box, is drawn in it.
fn reached_into(scene: &mut Scene, index: &HashMap<String, usize>, ep: &Episode) {
    let mut open: Vec<usize> = Vec::new();
    let mut touched: HashSet<usize> = HashSet::new();
    for it in &ep.interactions {
        let o = it.object_id.as_ref().and_then(|id| index.get(id).copied());
        match (ep.low[it.t].action, o) {
            (Action::OpenObject, Some(r)) => {
                open.retain(|&x| x != r);
                open.push(r);
            }
            (Action::CloseObject, Some(r)) => open.retain(|&x| x != r),
            (Action::PickupObject, Some(o)) if touched.insert(o) => {
                // Its first pickup: it is where the episode started it.
                let Some(&r) = open.last() else { continue };
                let (x, b) = (&scene.objects[o], &scene.objects[r]);
                let reach = b.half.iter().fold(0.0f64, |m, h| m.max(*h)) + REACH_MARGIN;
                let near = (0..3).all(|k| (x.center[k] - b.center[k]).abs() <= reach);
                if near && r != o && x.container.is_none() {
                    scene.objects[o].container = Some(r);
                }
            }
            _ => {}
        }
    }
}

/// The object held before each step (`steps.held_object`): set by a
/// `PickupObject`, cleared by a `PutObject`, as in [`SceneState`].
pub fn held_objects(ep: &Episode) -> Vec<Option<&str>> {
    let by_t: HashMap<usize, &Interaction> = ep.interactions.iter().map(|i| (i.t, i)).collect();
    let mut held: Option<&str> = None;
    let mut out = Vec::with_capacity(ep.low.len());
    for (t, a) in ep.low.iter().enumerate() {
        out.push(held);
        match (a.action, by_t.get(&t).and_then(|i| i.object_id.as_deref())) {
            (Action::PickupObject, Some(o)) => held = Some(o),
            (Action::PutObject, _) => held = None,
            _ => {}
        }
    }
    out
}

/// The scene at one step and how to move it to the next.
#[derive(Debug, Clone)]
pub struct SceneState {
    scene: Scene,
    index: HashMap<String, usize>,
    held: Option<usize>,
    /// The held object and everything that moves with it.
    carried: Vec<usize>,
    open: HashSet<usize>,
    placed: Vec<Placed>,
    /// Slice ids the plan names (they exist once their object is sliced).
    named_slices: Vec<String>,
}

impl SceneState {
    /// The state at step 0: the initial scene of `ep`.
    pub fn new(mut scene: Scene, ep: &Episode) -> SceneState {
        let mut named_slices: Vec<String> = ep
            .interactions
            .iter()
            .flat_map(|i| i.object_id.iter().chain(&i.receptacle_id))
            .filter(|id| is_slice_id(id))
            .cloned()
            .collect();
        named_slices.sort();
        named_slices.dedup();
        let index = scene
            .objects
            .iter()
            .enumerate()
            .filter(|(_, o)| o.kind == Kind::Object)
            .map(|(k, o)| (o.id.clone(), k))
            .collect();
        let placed = vec![Placed::Initial; scene.objects.len()];
        reached_into(&mut scene, &index, ep);
        SceneState {
            scene,
            index,
            held: None,
            carried: Vec::new(),
            open: HashSet::new(),
            placed,
            named_slices,
        }
    }

    /// The scene as it is now.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The id of the held object.
    pub fn held(&self) -> Option<&str> {
        self.held.map(|k| self.scene.objects[k].id.as_str())
    }

    /// Whether receptacle `id` is open.
    pub fn is_open(&self, id: &str) -> bool {
        self.index.get(id).is_some_and(|k| self.open.contains(k))
    }

    /// What the present position of object `id` came from.
    pub fn placed(&self, id: &str) -> Option<&Placed> {
        self.index.get(id).map(|&k| &self.placed[k])
    }

    /// The object `id`, if in the scene.
    pub fn object(&self, id: &str) -> Option<&SceneObject> {
        self.index.get(id).map(|&k| &self.scene.objects[k])
    }

    /// Applies the expert's action `action` (its interaction `it`) taken at
    /// `pose`. Actions naming objects the scene lacks change nothing.
    pub fn apply(
        &mut self,
        action: Action,
        it: &Interaction,
        pose: &Pose,
        eye_y: f64,
        rules: &SizeTable,
    ) {
        let obj = it
            .object_id
            .as_ref()
            .and_then(|o| self.index.get(o).copied());
        match action {
            Action::PickupObject => {
                if let Some(o) = obj {
                    self.pick_up(o);
                }
            }
            Action::PutObject => {
                let r = it
                    .receptacle_id
                    .as_ref()
                    .and_then(|r| self.index.get(r).copied());
                match (self.held, r) {
                    (Some(o), Some(r)) if o != r => self.put(o, r, pose, eye_y, it.bbox, rules),
                    // A put of nothing held, or onto an unknown receptacle:
                    // the object comes back where it was.
                    _ => self.drop_held(),
                }
            }
            Action::SliceObject => {
                if let Some(o) = obj {
                    self.slice(o, rules);
                }
            }
            Action::OpenObject => {
                if let Some(o) = obj {
                    self.open.insert(o);
                    self.set_static_box(o, true);
                }
            }
            Action::CloseObject => {
                if let Some(o) = obj {
                    self.open.remove(&o);
                    self.set_static_box(o, false);
                }
            }
            _ => {}
        }
    }

    /// Draws static object `o` as the atlas's box of it open or closed,
    /// when the atlas has that box (else it keeps its box).
    fn set_static_box(&mut self, o: usize, open: bool) {
        let Some(plan) = self.scene.atlas.clone() else {
            return;
        };
        let x = &mut self.scene.objects[o];
        let Some(fit) = plan.statics.get(&x.id) else {
            return;
        };
        let b = if open {
            fit.open.as_ref()
        } else {
            Some(&fit.closed)
        };
        let (Some(b), Some((_, px, py, pz))) =
            (b, crate::alfred::object_id::parse_object_id(&x.id))
        else {
            return;
        };
        x.center = [px + b.offset[0], py + b.offset[1], pz + b.offset[2]];
        x.half = b.half;
    }

    /// Where the atlas puts `o` into receptacle `r` by an agent at `pose`
    /// (centred at `agent`). A place is taken where another object of the
    /// scene lies on it or hides it from the agent's eye (THOR offers only
    /// the spawn points the camera sees). A put key train saw (as often as
    /// [`key_min_puts`] asks): of its
    /// placed centres none takes (all of them when every one is taken),
    /// one of those train's puts left the object at most often, the nearest
    /// to the agent among them. Else, on a receptacle whose trigger floor
    /// the atlas fitted, THOR's own PutObject ([`super::atlas::Trigger`]):
    /// its grid, nearest to the agent first, the first point where `o`
    /// fits and meets none of the objects around. Else THOR's PutObject
    /// replayed on the receptacle's recovered spawn points: the nearest one
    /// to the agent where `o`
    /// fits (train put an object as large there) and that is not taken (the
    /// nearest where it fits when every one is taken), nearness discounted
    /// by the point's support ([`SPAWN_SUPPORT_WEIGHT`]). `None` when the
    /// atlas knows neither.
    fn spawn_point(&self, o: usize, r: usize, pose: &Pose, agent: [f64; 3]) -> Option<[f64; 3]> {
        let plan = self.scene.atlas.as_ref()?;
        let oh = self.scene.objects[o].half;
        let reach = oh[0].max(oh[2]);
        let vol = |x: &SceneObject| x.half[0] * x.half[1] * x.half[2];
        let r_vol = vol(&self.scene.objects[r]);
        // What can take a place: the scene's other objects smaller than the
        // receptacle, in the world.
        let others = || {
            self.scene
                .objects
                .iter()
                .enumerate()
                .filter(move |&(k, x)| {
                    k != o && k != r && x.kind == Kind::Object && !x.hidden && vol(x) < r_vol
                })
                .map(|(_, x)| x)
        };
        let lies_on = |p: &[f64; 3]| {
            others().any(|x| {
                (x.center[0] - p[0]).hypot(x.center[2] - p[2])
                    < SPAWN_TAKEN * (reach + x.half[0].max(x.half[2]))
                    && (x.center[1] - p[1]).abs() < oh[1] + x.half[1]
            })
        };
        // THOR offers only the spawn points the agent's camera sees: a point
        // another object hides from the eye is not a candidate.
        let eye = [
            agent[0],
            agent[1] + crate::geometry::CAMERA_Y_OFFSET,
            agent[2],
        ];
        let hidden = |p: &[f64; 3]| {
            let d = [p[0] - eye[0], p[1] - eye[1], p[2] - eye[2]];
            let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            if len <= SPAWN_SIGHT_SHORT {
                return false;
            }
            let s = (len - SPAWN_SIGHT_SHORT) / len;
            let end = [eye[0] + d[0] * s, eye[1] + d[1] * s, eye[2] + d[2] * s];
            others().any(|x| {
                !segment_hits(*p, *p, x) && !segment_hits(eye, eye, x) && segment_hits(eye, end, x)
            })
        };
        let taken = |p: &[f64; 3]| lies_on(p) || hidden(p);
        // A put key train saw: where its puts left the object, most often
        // first, the first one free.
        let key = super::atlas::put_key(
            &self.scene.objects[r].id,
            pose,
            &self.scene.objects[o].class,
        );
        let d2 = |p: &[f64; 3]| {
            (p[0] - agent[0]).powi(2) + (p[1] - agent[1]).powi(2) + (p[2] - agent[2]).powi(2)
        };
        let min_puts = key_min_puts(&self.scene.objects[r].class);
        if let Some(placed) = plan
            .puts
            .get(&key)
            .filter(|p| p.iter().map(|q| q[3]).sum::<f64>() >= min_puts)
        {
            let free: Vec<&[f64; 4]> = placed
                .iter()
                .filter(|p| !taken(&[p[0], p[1], p[2]]))
                .collect();
            let pool = if free.is_empty() {
                placed.iter().collect()
            } else {
                free
            };
            let most = pool.iter().map(|p| p[3]).fold(f64::NEG_INFINITY, f64::max);
            let best = pool
                .iter()
                .filter(|p| p[3] == most)
                .map(|p| [p[0], p[1], p[2]])
                .min_by(|a, b| d2(a).total_cmp(&d2(b)));
            if let Some(p) = best {
                return Some(p);
            }
        }
        // A put no train put had the key of, into a receptacle whose
        // trigger floor the atlas knows: THOR's grid.
        if let Some(t) = plan.triggers.get(&self.scene.objects[r].id) {
            let cam = crate::geometry::view_camera(pose, agent[1], 0);
            let others = blockers(
                &self.scene,
                &self.scene.objects[r].id,
                &self.scene.objects[o].id,
            );
            if let Some((c, _)) = t.place(agent, &cam, oh, &others) {
                return Some(c);
            }
        }
        let all = plan.spawns.get(&self.scene.objects[r].id)?;
        let fits: Vec<[f64; 3]> = all
            .iter()
            .filter(|p| p[3] + SPAWN_FIT >= reach)
            .map(|p| [p[0], p[1], p[2]])
            .collect();
        let points: Vec<[f64; 3]> = if fits.is_empty() {
            all.iter().map(|p| [p[0], p[1], p[2]]).collect()
        } else {
            fits
        };
        // Each point's support: train's puts into this receptacle, under
        // any key, that ended near it.
        let mut support = vec![0.0f64; points.len()];
        for placed in plan.puts_into(&self.scene.objects[r].id) {
            for q in placed {
                for (n, p) in support.iter_mut().zip(&points) {
                    if (0..3).all(|i| (q[i] - p[i]).abs() < SPAWN_SUPPORT_RADIUS) {
                        *n += q[3];
                    }
                }
            }
        }
        let score: Vec<f64> = points
            .iter()
            .zip(&support)
            .map(|(p, n)| d2(p).sqrt() - SPAWN_SUPPORT_WEIGHT * n.ln_1p())
            .collect();
        let mut order: Vec<usize> = (0..points.len()).collect();
        order.sort_by(|&a, &b| score[a].total_cmp(&score[b]).then(a.cmp(&b)));
        let first = *order.first()?;
        Some(
            order
                .iter()
                .map(|&i| points[i])
                .find(|p| !taken(p))
                .unwrap_or(points[first]),
        )
    }

    fn contains_centre(&self, o: usize, k: usize) -> bool {
        let (b, p) = (&self.scene.objects[o], self.scene.objects[k].center);
        let d = [p[0] - b.center[0], p[1] - b.center[1], p[2] - b.center[2]];
        let l = super::atlas::to_local(d, b.yaw_deg);
        (0..3).all(|axis| l[axis].abs() <= b.half[axis])
    }

    fn pick_up(&mut self, o: usize) {
        if self.held.is_some() {
            self.drop_held();
        }
        let vol = |x: &SceneObject| x.half[0] * x.half[1] * x.half[2];
        // The object, then what lies in it: put into it, or a smaller box
        // whose centre it contains; and so on down.
        let mut carried = vec![o];
        let mut i = 0;
        while i < carried.len() {
            let c = carried[i];
            for k in 0..self.scene.objects.len() {
                let x = &self.scene.objects[k];
                if x.kind != Kind::Object || x.hidden || carried.contains(&k) {
                    continue;
                }
                let inside = x.container == Some(c)
                    || (vol(x) < vol(&self.scene.objects[c]) && self.contains_centre(c, k));
                if inside {
                    carried.push(k);
                }
            }
            i += 1;
        }
        for &k in &carried {
            self.scene.objects[k].hidden = true;
        }
        for &k in &carried[1..] {
            self.scene.objects[k].container = Some(o);
        }
        self.held = Some(o);
        self.carried = carried;
    }

    fn drop_held(&mut self) {
        for &k in &self.carried {
            self.scene.objects[k].hidden = false;
        }
        self.held = None;
        self.carried.clear();
    }

    fn put(
        &mut self,
        o: usize,
        r: usize,
        pose: &Pose,
        eye_y: f64,
        seen: Option<[i32; 4]>,
        rules: &SizeTable,
    ) {
        // A slice put elsewhere no longer lies in its whole's frame (THOR
        // places it upright, turned as it fits). Outside the atlas its box
        // is the class's; in an atlas scene it keeps the box it was cut
        // with (as thin as the whole's depth over the slice count).
        if is_slice_id(&self.scene.objects[o].id) && self.scene.atlas.is_none() {
            self.scene.objects[o].half = rules.half(&self.scene.objects[o].class);
        }
        let ro = &self.scene.objects[r];
        let class = ro.class.clone();
        let r_pos = crate::alfred::object_id::parse_object_id(&ro.id)
            .map_or(ro.center, |(_, x, y, z)| [x, y, z]);
        let ctx = PutContext {
            r_pos,
            r_center: ro.center,
            r_half: ro.half,
            r_yaw: ro.yaw_deg,
            agent: [pose.x(), pose.z()],
            heading: pose.rotation as f64,
            horizon: pose.horizon as f64,
            o_half: self.scene.objects[o].half,
            eye_y,
            seen,
        };
        let agent = [pose.x(), eye_y - crate::geometry::CAMERA_Y_OFFSET, pose.z()];
        let to = self
            .spawn_point(o, r, pose, agent)
            .unwrap_or_else(|| place(&rules.put_rule(&class), &ctx));
        let from = self.scene.objects[o].center;
        let d = [to[0] - from[0], to[1] - from[1], to[2] - from[2]];
        for &k in &self.carried {
            let x = &mut self.scene.objects[k];
            for (c, d) in x.center.iter_mut().zip(d) {
                *c += d;
            }
            self.placed[k] = Placed::Carried;
        }
        // In a scene of the atlas (whose puts were fitted so), the object
        // takes the yaw THOR's PutObject gives it.
        if let Some(plan) = &self.scene.atlas {
            let x = &self.scene.objects[o];
            let yaw = if is_slice_id(&x.id) {
                super::atlas::put_yaw(pose.rotation as f64)
            } else {
                super::atlas::put_yaw_of(
                    plan,
                    &self.scene.objects[r].id,
                    x.half,
                    pose.rotation as f64,
                )
            };
            self.scene.objects[o].yaw_deg = yaw;
        }
        self.scene.objects[o].container = Some(r);
        self.placed[o] = Placed::Put { class, ctx };
        self.drop_held();
    }

    fn slice(&mut self, o: usize, rules: &SizeTable) {
        if self.held == Some(o) || self.scene.objects[o].hidden {
            return;
        }
        let whole = self.scene.objects[o].clone();
        let class = format!("{}Sliced", whole.class);
        let rule = rules.slice_rule(&class);
        // Every slice of the class, and any other the plan names.
        let mut indices: Vec<u32> = (1..=rule.map_or(1, |r| r.count.max(1))).collect();
        let prefix = format!("{}|{class}_", whole.id);
        for id in &self.named_slices {
            if let Some(n) = id.strip_prefix(&prefix).and_then(|n| n.parse::<u32>().ok()) {
                if !indices.contains(&n) {
                    indices.push(n);
                }
            }
        }
        indices.sort_unstable();
        self.scene.objects[o].hidden = true;
        let mut half = rules.half(&class);
        let layout = self
            .scene
            .atlas
            .as_ref()
            .zip(whole.asset.as_ref())
            .and_then(|(p, a)| p.slices.get(a))
            .cloned();
        // THOR cuts a whole into its slices along the whole's own z axis
        // (every fitted layout marches along it): where the atlas knows the
        // asset (its depth fitted, its layout too), a slice is at most the
        // whole's depth over their number thick there, not as deep as the
        // class size's square footprint. A class-level whole's footprint is
        // square by construction, so its depth says nothing of the cut.
        if layout.is_some() {
            half[2] = half[2].min(whole.half[2] / indices.len() as f64);
        }
        let line = layout.as_ref().and_then(DepthLine::of);
        for i in indices {
            let id = format!("{prefix}{i}");
            if self.index.contains_key(&id) {
                continue;
            }
            // THOR cuts a whole into even slices: each one's depth is drawn
            // towards the layout's line (its own fit is often one view), and
            // a slice the layout lacks lies on the line at the layout's
            // middle height and lateral offset.
            let known = layout.as_ref().and_then(|l| l.get(&i).copied());
            let offset = match (known, line) {
                (Some(k), Some(l)) => {
                    Some([k[0], k[1], k[2] + SLICE_LINE_WEIGHT * (l.depth(i) - k[2])])
                }
                (None, Some(l)) => Some([l.x, l.y, l.depth(i)]),
                (k, None) => k,
            }
            .or_else(|| rule.map(|r| r.offsets.get(&i).copied().unwrap_or(r.default)))
            .unwrap_or([0.0; 3]);
            let center = slice_center(offset, whole.center, whole.yaw_deg);
            self.index.insert(id.clone(), self.scene.objects.len());
            self.placed.push(Placed::Slice {
                class: class.clone(),
                index: i,
                whole: (whole.center, whole.yaw_deg),
            });
            self.scene.objects.push(SceneObject {
                class: class_of(&id),
                id,
                center,
                half,
                yaw_deg: whole.yaw_deg,
                kind: Kind::Object,
                container: whole.container,
                hidden: false,
                asset: None,
            });
        }
    }
}

/// The line of a slice layout (index -> offset in the whole's frame)
/// along the whole's depth, fitted by least squares, with the layout's
/// middle lateral offset and height (of an even count, the upper middle).
#[derive(Debug, Clone, Copy)]
struct DepthLine {
    /// Depth at index 0.
    a: f64,
    /// Depth per index.
    b: f64,
    /// Middle lateral offset.
    x: f64,
    /// Middle height.
    y: f64,
}

impl DepthLine {
    /// The line of `layout`; `None` for fewer than two slices.
    fn of(layout: &BTreeMap<u32, [f64; 3]>) -> Option<DepthLine> {
        if layout.len() < 2 {
            return None;
        }
        let n = layout.len() as f64;
        let (mut si, mut sz, mut sii, mut siz) = (0.0, 0.0, 0.0, 0.0);
        for (&i, o) in layout {
            let i = i as f64;
            si += i;
            sz += o[2];
            sii += i * i;
            siz += i * o[2];
        }
        let b = (n * siz - si * sz) / (n * sii - si * si);
        let a = (sz - b * si) / n;
        let middle = |k: usize| {
            let mut v: Vec<f64> = layout.values().map(|o| o[k]).collect();
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        Some(DepthLine {
            a,
            b,
            x: middle(0),
            y: middle(1),
        })
    }

    /// Slice `i`'s depth on the line.
    fn depth(&self, i: u32) -> f64 {
        self.a + self.b * i as f64
    }
}

/// Whether the segment a-b passes through the box of `x` (turned by its
/// yaw); a point when `a == b`.
fn segment_hits(a: [f64; 3], b: [f64; 3], x: &SceneObject) -> bool {
    let c = x.center;
    let local =
        |p: [f64; 3]| super::atlas::to_local([p[0] - c[0], p[1] - c[1], p[2] - c[2]], x.yaw_deg);
    super::segment_hits_box(local(a), local(b), [0.0; 3], x.half)
}

/// An episode's scene, moved forward step by step.
pub struct EpisodeScene<'a> {
    ep: &'a Episode,
    poses: &'a [Pose],
    rules: &'a SizeTable,
    by_t: HashMap<usize, &'a Interaction>,
    state: SceneState,
    next: usize,
}

impl<'a> EpisodeScene<'a> {
    /// The scene before step 0. `poses` are the replayed poses before each
    /// step, `rules` the size table's placement and slice rules.
    pub fn new(
        ep: &'a Episode,
        scene: Scene,
        poses: &'a [Pose],
        rules: &'a SizeTable,
    ) -> EpisodeScene<'a> {
        EpisodeScene {
            ep,
            poses,
            rules,
            by_t: ep.interactions.iter().map(|i| (i.t, i)).collect(),
            state: SceneState::new(scene, ep),
            next: 0,
        }
    }

    /// The state before step `t` (steps are visited in order: a `t` below
    /// an earlier one returns the later state).
    pub fn at(&mut self, t: usize) -> &SceneState {
        while self.next < t.min(self.ep.low.len()) {
            let s = self.next;
            if let Some(it) = self.by_t.get(&s) {
                let eye_y = self.ep.init_y + crate::geometry::CAMERA_Y_OFFSET;
                let (action, pose) = (self.ep.low[s].action, &self.poses[s]);
                self.state.apply(action, it, pose, eye_y, self.rules);
            }
            self.next += 1;
        }
        &self.state
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::alfred::traj::{LowAction, Subgoal};
    use crate::scene::sizes::SizeTable;

    pub(crate) const COUNTER: &str = "CounterTop|+01.00|+00.90|+00.00";
    const BOWL: &str = "Bowl|-01.00|+00.90|+00.00";
    const APPLE: &str = "Apple|-01.00|+00.95|+00.00";
    const FRIDGE: &str = "Fridge|+00.00|+00.00|+02.00";

    /// An upright object box `id` (no asset, not in a receptacle).
    pub(crate) fn object(id: &str, center: [f64; 3], half: [f64; 3]) -> SceneObject {
        SceneObject {
            id: id.into(),
            class: class_of(id),
            center,
            half,
            yaw_deg: 0.0,
            kind: Kind::Object,
            container: None,
            hidden: false,
            asset: None,
        }
    }

    /// A counter slab east of the agent, a bowl with an apple in it west of
    /// it, a fridge north; the agent stands at the origin.
    pub(crate) fn scene() -> Scene {
        Scene {
            objects: vec![
                object(COUNTER, [1.0, 0.87, 0.0], [0.5, 0.03, 0.5]),
                object(BOWL, [-1.0, 0.94, 0.0], [0.1, 0.04, 0.1]),
                object(APPLE, [-1.0, 0.95, 0.0], [0.04, 0.04, 0.04]),
                object(FRIDGE, [0.0, 0.9, 2.0], [0.4, 0.9, 0.4]),
            ],
            atlas: None,
        }
    }

    /// An episode of these (action, object, receptacle) interactions, all
    /// at the start pose, without boxes.
    pub(crate) fn episode(actions: &[(Action, Option<&str>, Option<&str>)]) -> Episode {
        let sub = Subgoal {
            planner_action: "PickupObject".into(),
            discrete_action: "PickupObject".into(),
            location: None,
        };
        Episode {
            task_id: "t".into(),
            task_type: "pick_and_place_simple".into(),
            floor_plan: "FloorPlan1".into(),
            init: Pose {
                gx: 0,
                gz: 0,
                rotation: 90,
                horizon: 30,
            },
            init_y: 0.9,
            subgoals: vec![sub],
            has_end: true,
            low: actions
                .iter()
                .map(|&(action, _, _)| LowAction {
                    action,
                    high_idx: 0,
                })
                .collect(),
            annotations: vec![],
            pddl: None,
            object_poses: None,
            interactions: actions
                .iter()
                .enumerate()
                .map(|(t, &(_, o, r))| Interaction {
                    t,
                    object_id: o.map(String::from),
                    receptacle_id: r.map(String::from),
                    bbox: None,
                })
                .collect(),
        }
    }

    fn table() -> SizeTable {
        let mut t = SizeTable::empty();
        t.placements.insert(
            "CounterTop".into(),
            PutRule {
                spot: Spot::Nearest,
                margin: Some(0.1),
                height: Height::Top,
                dy: 0.0,
                anchor: None,
                samples: 1,
            },
        );
        t.slices.insert(
            "AppleSliced".into(),
            SliceRule {
                count: 2,
                offsets: BTreeMap::from([(1, [0.0, 0.0, 0.02])]),
                default: [0.0, 0.0, -0.02],
            },
        );
        t
    }

    const POSE: Pose = Pose {
        gx: 0,
        gz: 0,
        rotation: 90,
        horizon: 30,
    };

    /// Applies the episode's action `k` to `s`, taken at [`POSE`].
    fn step(s: &mut SceneState, ep: &Episode, k: usize, rules: &SizeTable) {
        s.apply(ep.low[k].action, &ep.interactions[k], &POSE, 1.575, rules);
    }

    #[test]
    fn pickup_takes_the_object_and_its_contents_out_of_the_world() {
        let ep = episode(&[(Action::PickupObject, Some(BOWL), None)]);
        let mut s = SceneState::new(scene(), &ep);
        step(&mut s, &ep, 0, &table());
        assert_eq!(s.held(), Some(BOWL));
        assert!(s.object(BOWL).unwrap().hidden);
        // The apple's centre lies in the bowl's box: it goes with it.
        assert!(s.object(APPLE).unwrap().hidden);
        assert!(!s.object(COUNTER).unwrap().hidden && !s.object(FRIDGE).unwrap().hidden);
    }

    #[test]
    fn what_the_expert_takes_out_of_a_receptacle_it_opened_lies_in_it() {
        // The fridge's box is its closed front (0.1 m deep); the apple
        // stands behind it, where THOR draws it through the open door.
        const INSIDE: &str = "Apple|+00.00|+00.90|+02.40";
        let mut sc = scene();
        sc.objects[3].half = [0.4, 0.9, 0.05];
        sc.objects
            .push(object(INSIDE, [0.0, 0.9, 2.4], [0.04, 0.04, 0.04]));
        let ep = episode(&[
            (Action::OpenObject, Some(FRIDGE), None),
            (Action::PickupObject, Some(INSIDE), None),
        ]);
        let s = SceneState::new(sc.clone(), &ep);
        assert_eq!(s.object(INSIDE).unwrap().container, Some(3));
        // Closed before the pickup, or opened after it: not taken out.
        for ep in [
            episode(&[
                (Action::OpenObject, Some(FRIDGE), None),
                (Action::CloseObject, Some(FRIDGE), None),
                (Action::PickupObject, Some(INSIDE), None),
            ]),
            episode(&[
                (Action::PickupObject, Some(INSIDE), None),
                (Action::OpenObject, Some(FRIDGE), None),
            ]),
        ] {
            let s = SceneState::new(sc.clone(), &ep);
            assert_eq!(s.object(INSIDE).unwrap().container, None);
        }
        // An object far from the open receptacle: not in it.
        let ep = episode(&[
            (Action::OpenObject, Some(FRIDGE), None),
            (Action::PickupObject, Some(BOWL), None),
        ]);
        let s = SceneState::new(sc, &ep);
        assert_eq!(s.object(BOWL).unwrap().container, None);
    }

    #[test]
    fn put_lays_the_object_and_its_contents_on_the_receptacle() {
        let ep = episode(&[
            (Action::PickupObject, Some(BOWL), None),
            (Action::PutObject, Some(BOWL), Some(COUNTER)),
        ]);
        let rules = table();
        let mut s = SceneState::new(scene(), &ep);
        step(&mut s, &ep, 0, &rules);
        step(&mut s, &ep, 1, &rules);
        assert_eq!(s.held(), None);
        let bowl = s.object(BOWL).unwrap();
        assert!(!bowl.hidden);
        // Nearest point of the counter's footprint to the agent at x = 0,
        // kept 0.1 m plus the bowl's half width (0.1) inside: x = 0.7; on
        // the counter's top (0.9) plus the bowl's half height (0.04).
        assert!((bowl.center[0] - 0.7).abs() < 1e-9, "{:?}", bowl.center);
        assert!((bowl.center[1] - 0.94).abs() < 1e-9);
        assert!(bowl.center[2].abs() < 1e-9);
        assert_eq!(bowl.container, Some(0), "drawn over the counter");
        // The apple moved with it, by the same offset, and is back.
        let apple = s.object(APPLE).unwrap();
        assert!(!apple.hidden);
        assert!((apple.center[0] - 0.7).abs() < 1e-9 && (apple.center[1] - 0.95).abs() < 1e-9);
        match s.placed(BOWL) {
            Some(Placed::Put { class, .. }) => assert_eq!(class, "CounterTop"),
            other => panic!("{other:?}"),
        }
        assert_eq!(s.placed(APPLE), Some(&Placed::Carried));
    }

    /// The scene with an atlas giving the counter three spawn points (near
    /// to far from the agent at the origin) and a static box for the fridge
    /// open; a second counter outside the atlas.
    fn atlas_scene() -> Scene {
        let mut plan = crate::scene::atlas::PlanAtlas::default();
        plan.spawns.insert(
            COUNTER.into(),
            vec![
                [1.3, 0.94, 0.2, 0.2],
                [0.6, 0.94, 0.0, 0.2],
                [0.8, 0.94, 0.1, 0.05],
            ],
        );
        plan.statics.insert(
            FRIDGE.into(),
            crate::scene::atlas::StaticFit {
                closed: crate::scene::atlas::BoxFit {
                    offset: [0.0, 0.9, 0.0],
                    half: [0.4, 0.9, 0.4],
                    views: 1,
                },
                open: Some(crate::scene::atlas::BoxFit {
                    offset: [-0.3, 0.9, -0.2],
                    half: [0.7, 0.9, 0.6],
                    views: 1,
                }),
            },
        );
        let mut sc = scene();
        sc.objects.push(object(
            "CounterTop|-01.00|+00.90|-02.00",
            [-1.0, 0.87, -2.0],
            [0.5, 0.03, 0.5],
        ));
        sc.atlas = Some(std::sync::Arc::new(plan));
        sc
    }

    fn near(a: [f64; 3], b: [f64; 3]) {
        assert!((0..3).all(|k| (a[k] - b[k]).abs() < 1e-9), "{a:?} vs {b:?}");
    }

    /// Where the bowl lands when the expert picks it up and puts it onto
    /// the counter, at [`POSE`], in scene `sc`.
    fn bowl_put_onto_the_counter(sc: Scene) -> [f64; 3] {
        bowl_after_its_put_onto_the_counter(sc).center
    }

    /// The bowl of `sc` once picked up and put onto the counter at [`POSE`].
    fn bowl_after_its_put_onto_the_counter(sc: Scene) -> SceneObject {
        bowl_after_its_put_into(sc, COUNTER)
    }

    /// The bowl of `sc` once picked up and put into `receptacle` at [`POSE`].
    fn bowl_after_its_put_into(sc: Scene, receptacle: &str) -> SceneObject {
        let ep = episode(&[
            (Action::PickupObject, Some(BOWL), None),
            (Action::PutObject, Some(BOWL), Some(receptacle)),
        ]);
        let rules = table();
        let mut s = SceneState::new(sc, &ep);
        step(&mut s, &ep, 0, &rules);
        step(&mut s, &ep, 1, &rules);
        s.object(BOWL).unwrap().clone()
    }

    /// [`atlas_scene`] with the put key of the bowl onto the counter at
    /// [`POSE`] holding these places.
    fn with_bowl_key(places: Vec<[f64; 4]>) -> Scene {
        let mut sc = atlas_scene();
        let key = crate::scene::atlas::put_key(COUNTER, &POSE, "Bowl");
        std::sync::Arc::make_mut(sc.atlas.as_mut().unwrap())
            .puts
            .insert(key, places);
        sc
    }

    /// A mug standing at `at` on the counter.
    fn mug_at(at: [f64; 3]) -> SceneObject {
        object(
            &format!("Mug|{:+06.2}|+00.90|{:+06.2}", at[0], at[2]),
            at,
            [0.05, 0.05, 0.05],
        )
    }

    #[test]
    fn a_put_lands_on_the_nearest_free_spawn_point_where_it_fits() {
        // The bowl (half width 0.1) does not fit the nearest-but-one point
        // (train put only 0.05 m objects there): the nearest is (0.6, 0, 0).
        near(bowl_put_onto_the_counter(atlas_scene()), [0.6, 0.94, 0.0]);
        // A mug already standing at (0.6, 0, 0) takes that point: the next
        // one where the bowl fits.
        let mut sc = atlas_scene();
        sc.objects.push(mug_at([0.6, 0.95, 0.0]));
        near(bowl_put_onto_the_counter(sc), [1.3, 0.94, 0.2]);
    }

    #[test]
    fn a_spawn_point_hidden_from_the_eye_is_skipped() {
        // A floor lamp between the eye (1.575 m up at the origin) and the
        // nearest point where the bowl fits, (0.6, 0.94, 0): THOR offers
        // only the points its camera sees, so the bowl lands on the next
        // one, seen over the lamp.
        let mut sc = atlas_scene();
        sc.objects.push(object(
            "FloorLamp|+00.30|+00.00|+00.00",
            [0.3, 0.7, 0.0],
            [0.05, 0.7, 0.05],
        ));
        near(bowl_put_onto_the_counter(sc.clone()), [1.3, 0.94, 0.2]);
        // A lamp shorter than the line of sight hides nothing.
        let lamp = sc.objects.last_mut().unwrap();
        lamp.center[1] = 0.5;
        lamp.half[1] = 0.5;
        near(bowl_put_onto_the_counter(sc), [0.6, 0.94, 0.0]);
    }

    #[test]
    fn a_put_key_train_saw_takes_its_most_frequent_free_place() {
        let sc = with_bowl_key(vec![[1.1, 0.94, -0.1, 3.0], [0.9, 0.94, 0.3, 1.0]]);
        near(bowl_put_onto_the_counter(sc.clone()), [1.1, 0.94, -0.1]);
        let mut sc = sc;
        sc.objects.push(mug_at([1.1, 0.95, -0.1]));
        near(bowl_put_onto_the_counter(sc), [0.9, 0.94, 0.3]);
    }

    #[test]
    fn a_fridge_key_train_saw_once_gives_way_to_the_replay() {
        // The bowl put into the fridge: train saw its key once, at one
        // place, and put objects as large at a spawn point elsewhere.
        let bowl_into_the_fridge = |count: f64| {
            let mut sc = atlas_scene();
            let plan = std::sync::Arc::make_mut(sc.atlas.as_mut().unwrap());
            plan.spawns
                .insert(FRIDGE.into(), vec![[0.2, 1.0, 2.0, 0.2]]);
            plan.puts.insert(
                crate::scene::atlas::put_key(FRIDGE, &POSE, "Bowl"),
                vec![[-0.2, 1.2, 2.1, count]],
            );
            bowl_after_its_put_into(sc, FRIDGE).center
        };
        // Seen once: THOR's PutObject replayed (here on the spawn points).
        near(bowl_into_the_fridge(1.0), [0.2, 1.0, 2.0]);
        // Seen twice: the key's place.
        near(bowl_into_the_fridge(2.0), [-0.2, 1.2, 2.1]);
        // Elsewhere a key seen once decides.
        let sc = with_bowl_key(vec![[1.2, 0.94, 0.3, 1.0]]);
        near(bowl_put_onto_the_counter(sc), [1.2, 0.94, 0.3]);
    }

    #[test]
    fn of_a_put_keys_most_frequent_places_the_nearest_is_taken() {
        // Two places train's puts reached three times each, and a nearer
        // one reached once: the nearer of the two.
        let sc = with_bowl_key(vec![
            [1.1, 0.94, -0.1, 3.0],
            [0.7, 0.94, 0.1, 3.0],
            [0.5, 0.94, 0.0, 1.0],
        ]);
        near(bowl_put_onto_the_counter(sc), [0.7, 0.94, 0.1]);
    }

    #[test]
    fn a_spawn_point_many_puts_reached_is_worth_a_few_centimetres() {
        let with_support = |n: f64| {
            let mut sc = atlas_scene();
            let plan = std::sync::Arc::make_mut(sc.atlas.as_mut().unwrap());
            plan.spawns.insert(
                COUNTER.into(),
                vec![[0.6, 0.94, 0.0, 0.2], [0.7, 0.94, 0.0, 0.2]],
            );
            // Puts of another class, from another pose: not the bowl's key.
            let other = Pose { gx: 2, ..POSE };
            plan.puts.insert(
                crate::scene::atlas::put_key(COUNTER, &other, "Mug"),
                vec![[0.71, 0.95, 0.01, n]],
            );
            bowl_put_onto_the_counter(sc)
        };
        // One put there: 0.05 ln 2 = 3.5 cm, less than the 10 cm between.
        near(with_support(1.0), [0.6, 0.94, 0.0]);
        // Twenty: 0.05 ln 21 = 15 cm.
        near(with_support(20.0), [0.7, 0.94, 0.0]);
    }

    #[test]
    fn a_put_without_a_key_into_a_fitted_trigger_floor_follows_thors_grid() {
        // The counter's floor fitted (its spawn points are not used then):
        // the bowl lands on the grid point nearest the agent where it fits.
        let with_floor = |sc: &mut Scene| {
            let mut plan = (**sc.atlas.as_ref().unwrap()).clone();
            plan.triggers.insert(
                COUNTER.into(),
                crate::scene::atlas::Trigger {
                    centre: [1.0, 0.9, 0.0],
                    half: [0.4, 0.4],
                    puts: 3,
                },
            );
            sc.atlas = Some(std::sync::Arc::new(plan));
        };
        let mut sc = atlas_scene();
        with_floor(&mut sc);
        near(bowl_put_onto_the_counter(sc), [0.7, 0.94, 0.0]);
        // A mug of the episode standing there takes that point (and its
        // neighbours the bowl would touch).
        let mut sc = atlas_scene();
        with_floor(&mut sc);
        let mut mug = mug_at([0.7, 0.95, 0.0]);
        mug.asset = Some("Mug_1".into());
        sc.objects.push(mug);
        near(bowl_put_onto_the_counter(sc), [0.7, 0.94, -0.2]);
        // A put key train saw still decides first.
        let mut sc = with_bowl_key(vec![[1.2, 0.94, 0.3, 2.0]]);
        with_floor(&mut sc);
        near(bowl_put_onto_the_counter(sc), [1.2, 0.94, 0.3]);
    }

    #[test]
    fn a_put_in_an_atlas_scene_turns_the_object_to_the_put_poses_heading() {
        let yaw_after_put = |mut sc: Scene| {
            let k = sc.objects.iter().position(|o| o.id == BOWL).unwrap();
            sc.objects[k].yaw_deg = 37.0;
            bowl_after_its_put_onto_the_counter(sc).yaw_deg
        };
        // THOR turns what it puts to the receptacle, which the put faces.
        assert_eq!(
            yaw_after_put(atlas_scene()),
            crate::scene::atlas::put_yaw(POSE.rotation as f64)
        );
        // Outside the atlas the class rules keep the object's own yaw.
        let mut plain = atlas_scene();
        plain.atlas = None;
        assert_eq!(yaw_after_put(plain), 37.0);
    }

    #[test]
    fn a_put_outside_the_atlas_follows_the_class_rule() {
        let other = "CounterTop|-01.00|+00.90|-02.00";
        let ep = episode(&[
            (Action::PickupObject, Some(BOWL), None),
            (Action::PutObject, Some(BOWL), Some(other)),
        ]);
        let rules = table();
        let mut with = SceneState::new(atlas_scene(), &ep);
        let mut plain_scene = atlas_scene();
        plain_scene.atlas = None;
        let mut without = SceneState::new(plain_scene, &ep);
        for k in 0..2 {
            step(&mut with, &ep, k, &rules);
            step(&mut without, &ep, k, &rules);
        }
        let c = with.object(BOWL).unwrap().center;
        assert_eq!(c, without.object(BOWL).unwrap().center);
        assert!((c[2] + 2.0).abs() < 0.5, "on the other counter: {c:?}");
    }

    #[test]
    fn an_opened_receptacle_takes_the_atlas_box_of_it_open() {
        let ep = episode(&[
            (Action::OpenObject, Some(FRIDGE), None),
            (Action::CloseObject, Some(FRIDGE), None),
        ]);
        let rules = table();
        let mut s = SceneState::new(atlas_scene(), &ep);
        step(&mut s, &ep, 0, &rules);
        let f = s.object(FRIDGE).unwrap();
        assert_eq!((f.center, f.half), ([-0.3, 0.9, 1.8], [0.7, 0.9, 0.6]));
        step(&mut s, &ep, 1, &rules);
        let f = s.object(FRIDGE).unwrap();
        assert_eq!((f.center, f.half), ([0.0, 0.9, 2.0], [0.4, 0.9, 0.4]));
    }

    #[test]
    fn put_without_a_rule_centres_on_the_receptacle_top() {
        let ep = episode(&[
            (Action::PickupObject, Some(APPLE), None),
            (Action::PutObject, Some(APPLE), Some(FRIDGE)),
        ]);
        let mut s = SceneState::new(scene(), &ep);
        let rules = SizeTable::empty();
        step(&mut s, &ep, 0, &rules);
        // Only the apple: the bowl is larger than it.
        assert!(!s.object(BOWL).unwrap().hidden);
        step(&mut s, &ep, 1, &rules);
        assert_eq!(s.object(APPLE).unwrap().center, [0.0, 1.84, 2.0]);
    }

    #[test]
    fn slice_replaces_the_object_by_its_slices() {
        let ep = episode(&[
            (Action::SliceObject, Some(APPLE), None),
            (
                Action::PickupObject,
                Some("Apple|-01.00|+00.95|+00.00|AppleSliced_3"),
                None,
            ),
        ]);
        let mut s = SceneState::new(scene(), &ep);
        step(&mut s, &ep, 0, &table());
        assert!(s.object(APPLE).unwrap().hidden);
        // The rule's two slices and the one the plan names.
        let slices: Vec<&SceneObject> = s
            .scene()
            .objects
            .iter()
            .filter(|o| o.class == "AppleSliced")
            .collect();
        let ids: Vec<&str> = slices.iter().map(|o| o.id.as_str()).collect();
        assert_eq!(
            ids,
            [
                "Apple|-01.00|+00.95|+00.00|AppleSliced_1",
                "Apple|-01.00|+00.95|+00.00|AppleSliced_2",
                "Apple|-01.00|+00.95|+00.00|AppleSliced_3"
            ]
        );
        assert!(slices.iter().all(|o| !o.hidden));
        // Slice 1 has its own offset, the others the class's.
        assert!((slices[0].center[2] - 0.02).abs() < 1e-9);
        assert!((slices[1].center[2] + 0.02).abs() < 1e-9);
        assert!((slices[2].center[2] + 0.02).abs() < 1e-9);
        match s.placed("Apple|-01.00|+00.95|+00.00|AppleSliced_2") {
            Some(Placed::Slice { index, .. }) => assert_eq!(*index, 2),
            other => panic!("{other:?}"),
        }
        // A slice can then be picked up like any object.
        step(&mut s, &ep, 1, &table());
        assert_eq!(s.held(), Some("Apple|-01.00|+00.95|+00.00|AppleSliced_3"));
    }

    /// The id of the apple's slice `n`.
    fn apple_slice(n: u32) -> String {
        format!("{APPLE}|AppleSliced_{n}")
    }

    #[test]
    fn an_atlas_assets_slices_are_cut_along_its_depth() {
        let ep = episode(&[
            (Action::SliceObject, Some(APPLE), None),
            (Action::PickupObject, Some(&apple_slice(1)), None),
            (Action::PutObject, Some(&apple_slice(1)), Some(COUNTER)),
        ]);
        let mut rules = table();
        rules
            .classes
            .insert("AppleSliced".into(), [0.08, 0.08, 0.08]);
        let mut sc = scene();
        sc.objects[2].asset = Some("Apple_1a2b".into());
        // The whole is 0.12 m deep: two slices 0.06 m thick.
        sc.objects[2].half = [0.05, 0.04, 0.06];
        let class_level = sc.clone();
        let mut plan = crate::scene::atlas::PlanAtlas::default();
        plan.slices.insert(
            "Apple_1a2b".into(),
            BTreeMap::from([(1, [0.0, 0.0, 0.03]), (2, [0.0, 0.0, -0.03])]),
        );
        sc.atlas = Some(std::sync::Arc::new(plan));
        let mut s = SceneState::new(sc, &ep);
        step(&mut s, &ep, 0, &rules);
        for n in [1, 2] {
            assert_eq!(s.object(&apple_slice(n)).unwrap().half, [0.04, 0.04, 0.03]);
        }
        near(
            s.object(&apple_slice(1)).unwrap().center,
            [-1.0, 0.95, 0.03],
        );
        // Put elsewhere, a slice keeps the box it was cut with.
        step(&mut s, &ep, 1, &rules);
        step(&mut s, &ep, 2, &rules);
        assert_eq!(s.object(&apple_slice(1)).unwrap().half, [0.04, 0.04, 0.03]);
        assert_eq!(s.object(&apple_slice(2)).unwrap().half, [0.04, 0.04, 0.03]);
        // Without the atlas the class's box stands: a class-level whole's
        // square footprint says nothing of the cut.
        let mut s = SceneState::new(class_level, &ep);
        step(&mut s, &ep, 0, &rules);
        assert_eq!(s.object(&apple_slice(1)).unwrap().half, [0.04, 0.04, 0.04]);
    }

    #[test]
    fn an_atlas_assets_slices_lie_evenly_along_its_depth() {
        // The episode names a third slice; the layout knows the first and
        // the third, and later the second too.
        let ep = episode(&[
            (Action::SliceObject, Some(APPLE), None),
            (Action::PickupObject, Some(&apple_slice(3)), None),
        ]);
        let rules = table();
        let sliced = |layout: BTreeMap<u32, [f64; 3]>| {
            let mut sc = scene();
            sc.objects[2].asset = Some("Apple_1a2b".into());
            let mut plan = crate::scene::atlas::PlanAtlas::default();
            plan.slices.insert("Apple_1a2b".into(), layout);
            sc.atlas = Some(std::sync::Arc::new(plan));
            let mut s = SceneState::new(sc, &ep);
            step(&mut s, &ep, 0, &rules);
            (1..=3)
                .map(|n| s.object(&apple_slice(n)).unwrap().center)
                .collect::<Vec<_>>()
        };
        // The second lies on the line through the other two, at their
        // middle height and lateral offset; they stay where they are.
        let c = sliced(BTreeMap::from([
            (1, [0.01, 0.0, 0.06]),
            (3, [0.03, 0.02, -0.06]),
        ]));
        near(c[0], [-0.99, 0.95, 0.06]);
        near(c[1], [-0.97, 0.97, 0.0]);
        near(c[2], [-0.97, 0.97, -0.06]);
        // A fitted second slice off the line (0.02 m deep where the line
        // through all three says 0.02 / 3) is drawn halfway towards it.
        let c = sliced(BTreeMap::from([
            (1, [0.0, 0.0, 0.06]),
            (2, [0.0, 0.0, 0.02]),
            (3, [0.0, 0.0, -0.06]),
        ]));
        let on_line = 0.02 / 3.0;
        near(
            c[1],
            [-1.0, 0.95, 0.02 + SLICE_LINE_WEIGHT * (on_line - 0.02)],
        );
    }

    #[test]
    fn open_and_close_keep_the_geometry() {
        let ep = episode(&[
            (Action::OpenObject, Some(FRIDGE), None),
            (Action::CloseObject, Some(FRIDGE), None),
        ]);
        let mut s = SceneState::new(scene(), &ep);
        let before = s.scene().clone();
        step(&mut s, &ep, 0, &table());
        assert!(s.is_open(FRIDGE));
        assert_eq!(s.scene(), &before);
        step(&mut s, &ep, 1, &table());
        assert!(!s.is_open(FRIDGE));
        assert_eq!(s.scene(), &before);
    }

    #[test]
    fn the_episode_scene_and_the_held_column_agree() {
        let ep = episode(&[
            (Action::ToggleObjectOn, Some(FRIDGE), None),
            (Action::PickupObject, Some(BOWL), None),
            (Action::PutObject, Some(BOWL), Some(COUNTER)),
            (Action::PickupObject, Some(APPLE), None),
        ]);
        let held = held_objects(&ep);
        assert_eq!(held, [None, None, Some(BOWL), None]);
        let poses = vec![POSE; 4];
        let rules = table();
        let mut walk = EpisodeScene::new(&ep, scene(), &poses, &rules);
        for (t, h) in held.iter().enumerate() {
            assert_eq!(walk.at(t).held(), *h, "step {t}");
        }
        assert_eq!(walk.at(4).held(), Some(APPLE));
    }

    /// A put by an agent at the origin, eye 1.575 m up, of an object with
    /// half extents 0.05, onto a receptacle at `r_pos` (its box `center`,
    /// `half`, no yaw).
    fn put_at(r_pos: [f64; 3], center: [f64; 3], half: [f64; 3], heading: f64) -> PutContext {
        PutContext {
            r_pos,
            r_center: center,
            r_half: half,
            r_yaw: 0.0,
            agent: [0.0, 0.0],
            heading,
            horizon: 30.0,
            o_half: [0.05, 0.05, 0.05],
            eye_y: 1.575,
            seen: None,
        }
    }

    fn rule(spot: Spot, margin: Option<f64>, height: Height, dy: f64) -> PutRule {
        PutRule {
            spot,
            margin,
            height,
            dy,
            anchor: None,
            samples: 0,
        }
    }

    #[test]
    fn rules_place_objects_ahead_or_clamped() {
        let c = put_at([1.0, 0.9, 0.0], [1.0, 0.87, 0.0], [0.5, 0.03, 0.5], 90.0);
        let ahead = |forward, margin| rule(Spot::Ahead(forward), margin, Height::Eye, -0.5);
        // 0.3 m ahead (east) is short of the counter: clamped onto it, 0.1 in.
        let p = place(&ahead(0.3, Some(0.1)), &c);
        assert!((p[0] - 0.6).abs() < 1e-9 && p[2].abs() < 1e-9);
        assert!((p[1] - 1.075).abs() < 1e-9);
        // Not clamped: where the agent reaches.
        let p = place(&ahead(0.3, None), &c);
        assert!((p[0] - 0.3).abs() < 1e-9);
        // The agent's height (0.9) kept within the counter's box [0.84, 0.9].
        let r = rule(Spot::Centre, None, Height::Agent, 0.0);
        assert!((place(&r, &c)[1] - 0.95).abs() < 1e-9);
    }

    #[test]
    fn anchors_move_the_centre_into_thors_box_at_its_depth() {
        // A sink basin 0.8 m ahead of an agent facing north, looking 45
        // degrees down; THOR's box of it at the put spans x 20..99 (left of
        // the image centre), rows 120..169.
        let c = PutContext {
            horizon: 45.0,
            seen: Some([20, 120, 99, 169]),
            ..put_at([0.0, 0.9, 0.8], [0.0, 0.9, 0.8], [0.3, 0.03, 0.2], 0.0)
        };
        let base = rule(Spot::Centre, None, Height::Top, 0.0);
        let cam = crate::geometry::Camera::new(0.0, 0.9, 0.0, 0.0, 45.0);
        let p0 = place(&base, &c);
        let q0 = cam.to_camera(p0);
        let (u0, v0) = cam.project_camera(q0);
        assert!((u0 - 150.0).abs() < 1e-9, "the centre is straight ahead");
        let anchored = |margin, above_bottom| PutRule {
            anchor: Some(Anchor {
                margin,
                above_bottom,
            }),
            ..base
        };
        // Clamped to 10 px inside the box's right edge (100), the row kept.
        let q = cam.to_camera(place(&anchored(10.0, None), &c));
        let (u, v) = cam.project_camera(q);
        assert!((u - 90.0).abs() < 1e-9 && (v - v0).abs() < 1e-9, "{u} {v}");
        assert!((q[2] - q0[2]).abs() < 1e-9, "the depth is kept");
        // 20 px above the bottom edge (170).
        let (_, v) = cam.project_camera(cam.to_camera(place(&anchored(10.0, Some(20.0)), &c)));
        assert!((v - 150.0).abs() < 1e-9, "{v}");
        // A box narrower than twice the margin: its middle column.
        let (u, _) = cam.project_camera(cam.to_camera(place(&anchored(50.0, None), &c)));
        assert!((u - 60.0).abs() < 1e-9, "{u}");
        // No box stored, or a bad one: the rule's point.
        for seen in [None, Some([99, 120, 20, 169])] {
            let p = place(&anchored(10.0, Some(20.0)), &PutContext { seen, ..c });
            assert_eq!(p, p0);
        }
    }

    #[test]
    fn depth_rules_follow_the_receptacle_position_straight_ahead() {
        // A fridge whose position is 1.2 m east and 0.3 m north of an
        // agent facing east; the floor is 0.9 below the agent's y (0.9).
        let c = PutContext {
            horizon: 60.0,
            o_half: [0.05, 0.1, 0.05],
            ..put_at([1.2, 0.0, 0.3], [1.2, 0.9, 0.3], [0.4, 0.9, 0.4], 90.0)
        };
        let depth = |less, margin, height, dy| rule(Spot::Depth(less), margin, height, dy);
        // 0.2 m short of the position's depth (1.2), on the agent's line
        // (z 0, not the fridge's 0.3), a shelf 0.7 above the floor.
        let p = place(&depth(0.2, None, Height::Floor, 0.7), &c);
        assert!((p[0] - 1.0).abs() < 1e-9 && p[2].abs() < 1e-9, "{p:?}");
        assert!((p[1] - 0.8).abs() < 1e-9, "{p:?}");
        // Clamped into the box 0.1 in: x from 0.9 (the near face 0.8 + 0.1).
        let p = place(&depth(0.6, Some(0.1), Height::Pivot, 0.5), &c);
        assert!((p[0] - 0.9).abs() < 1e-9 && p[2].abs() < 1e-9, "{p:?}");
        // The position's height (0) plus dy plus the object's half height.
        assert!((p[1] - 0.6).abs() < 1e-9, "{p:?}");
        // Facing north, the depth is the position's z (0.3): 0.5 m beyond it.
        let north = PutContext { heading: 0.0, ..c };
        let p = place(&depth(-0.5, None, Height::Eye, 0.0), &north);
        assert!(p[0].abs() < 1e-9 && (p[2] - 0.8).abs() < 1e-9, "{p:?}");
        assert!((p[1] - 1.575).abs() < 1e-9);
    }

    #[test]
    fn slice_ids() {
        assert!(is_slice_id("Apple|+00.00|+00.89|-01.44|AppleSliced_3"));
        assert!(!is_slice_id("Apple|+00.00|+00.89|-01.44"));
        assert!(!is_slice_id("Sink|+00.00|+00.89|-01.44|SinkBasin"));
    }
}
