//! A proxy scene per episode (contract §4): every object ALFRED tells
//! us about, as a box with a THOR object id and class, plus floor and walls
//! around the reachable area.

use std::collections::{BTreeMap, HashSet};
use std::path::Path;

use crate::alfred::layout::{Layout, LayoutError};
use crate::alfred::object_id::{object_id, parse_object_id};
use crate::alfred::traj::Episode;
use crate::geometry::GRID;
use crate::scene::sizes::SizeTable;

pub mod atlas;
pub mod classes;
pub mod sizes;
pub mod state;

/// What an object is, for drawing and detection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A THOR object with an id (detectable).
    Object,
    /// Floor or wall (drawn, never detected).
    Structure,
}

/// One box of the scene.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneObject {
    /// THOR object id (`Type|+x.xx|+y.yy|+z.zz[|...]`), or `Floor` / `Wall`.
    pub id: String,
    /// THOR objectType.
    pub class: String,
    /// Box centre in world metres.
    pub center: [f64; 3],
    /// Half extents along the box's own x, y, z.
    pub half: [f64; 3],
    /// Rotation about +y in degrees.
    pub yaw_deg: f64,
    /// Object or structure.
    pub kind: Kind,
    /// Index of the receptacle box that contains this object's centre, if
    /// any: the object is drawn over it (ALFRED's interaction frames see
    /// inside opened receptacles).
    pub container: Option<usize>,
    /// Not in the world now (held, or sliced into pieces): neither drawn
    /// nor detected. See [`state`].
    pub hidden: bool,
    /// The movable asset (`object_poses[].objectName`) it is, if any.
    pub asset: Option<String>,
}

impl SceneObject {
    /// Whether the point's horizontal position lies over the box's
    /// footprint, taken as axis-aligned (edges included).
    pub fn footprint_holds(&self, p: [f64; 3]) -> bool {
        (p[0] - self.center[0]).abs() <= self.half[0]
            && (p[2] - self.center[2]).abs() <= self.half[2]
    }
}

/// The objects of one episode's scene. Instance id = index + 1.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Scene {
    /// Every box.
    pub objects: Vec<SceneObject>,
    /// The floor plan's atlas entry, when the scene was drawn with one
    /// (puts, slices and opened receptacles follow it too).
    pub atlas: Option<std::sync::Arc<atlas::PlanAtlas>>,
}

/// Whether the segment a-b passes through the axis-aligned box (centre,
/// half extents).
pub fn segment_hits_box(a: [f64; 3], b: [f64; 3], c: [f64; 3], half: [f64; 3]) -> bool {
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for k in 0..3 {
        let d = b[k] - a[k];
        let (lo, hi) = (c[k] - half[k] - a[k], c[k] + half[k] - a[k]);
        if d.abs() < 1e-12 {
            if lo > 0.0 || hi < 0.0 {
                return false;
            }
        } else {
            let (mut u, mut w) = (lo / d, hi / d);
            if u > w {
                std::mem::swap(&mut u, &mut w);
            }
            t0 = t0.max(u);
            t1 = t1.min(w);
            if t0 > t1 {
                return false;
            }
        }
    }
    true
}

/// The eight corners (world metres) of a box with centre `center`, half
/// extents `half` along its own axes and yaw `yaw_deg` about +y; corner
/// bit 0 is +x, bit 1 +y, bit 2 +z. The renderer draws these, and the atlas
/// fit projects the same ones.
pub fn box_corners(center: [f64; 3], half: [f64; 3], yaw_deg: f64) -> [[f64; 3]; 8] {
    let (s, c) = yaw_deg.to_radians().sin_cos();
    let mut out = [[0.0; 3]; 8];
    for (i, p) in out.iter_mut().enumerate() {
        let lx = if i & 1 != 0 { half[0] } else { -half[0] };
        let ly = if i & 2 != 0 { half[1] } else { -half[1] };
        let lz = if i & 4 != 0 { half[2] } else { -half[2] };
        *p = [
            center[0] + lx * c + lz * s,
            center[1] + ly,
            center[2] - lx * s + lz * c,
        ];
    }
    out
}

/// The class of an object id: the type, or for basins and slices the last
/// field without its `_n` suffix (`Sink|..|SinkBasin` -> `SinkBasin`,
/// `Apple|..|AppleSliced_1` -> `AppleSliced`).
pub fn class_of(id: &str) -> String {
    let fields: Vec<&str> = id.split('|').collect();
    if fields.len() > 4 {
        let last = fields[fields.len() - 1];
        let base = match last.rsplit_once('_') {
            Some((b, n)) if n.chars().all(|c| c.is_ascii_digit()) => b,
            _ => last,
        };
        return base.to_string();
    }
    fields[0].to_string()
}

/// Receptacle object ids of a floor plan (`FloorPlanN-openable.json` keys).
pub fn load_openable(dir: &Path, floor_plan: &str, cap: u64) -> Result<Vec<String>, LayoutError> {
    let path = dir.join(format!(
        "{}-openable.json",
        crate::io::sanitize_file_name(floor_plan)
    ));
    let err = |message: String| LayoutError {
        path: path.clone(),
        message,
    };
    let v: BTreeMap<String, serde_json::Value> =
        crate::alfred::source::with_file_bytes(&path, cap, |b| serde_json::from_slice(b))
            .map_err(|e| err(e.to_string()))?
            .map_err(|e| err(e.to_string()))?;
    Ok(v.into_keys().collect())
}

/// Why an episode has no proxy scene.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneError {
    /// `scene.object_poses` is there but broken.
    #[error("scene.object_poses: {0}")]
    BadObjectPoses(String),
    /// `scene.object_poses` is missing.
    #[error("missing field `scene.object_poses`")]
    NoObjectPoses,
}

/// Classes drawn as a thin slab whose top is at the id position.
pub const SURFACES: [&str; 6] = [
    "CounterTop",
    "DiningTable",
    "SideTable",
    "CoffeeTable",
    "Desk",
    "Shelf",
];
/// Classes drawn as a thin slab at the top of their fitted box (their id
/// position is the parent sink's or bathtub's).
pub const BASINS: [&str; 2] = ["SinkBasin", "BathtubBasin"];
/// The slab's thickness in metres.
pub const SURFACE_THICKNESS: f64 = 0.06;

/// Height of the proxy walls in metres.
const WALL_HEIGHT: f64 = 2.6;

/// Largest angle (degrees) off a multiple of 90 degrees at which an object
/// turned about its x or z axis is drawn as turned by that multiple.
const TILT_SNAP_DEG: f64 = 20.0;

/// The turn of an object posed with Euler angles `rx` and `rz` (THOR's,
/// applied z first, then x, then the yaw), as the signed permutation of its
/// axes it is nearest to: `None` when upright, or when an angle is far from
/// any multiple of 90 degrees (then it is drawn upright).
pub fn tilt_of(rx: f64, rz: f64) -> Option<[[f64; 3]; 3]> {
    let snap = |a: f64| {
        let q = (a / 90.0).round();
        ((a - 90.0 * q).abs() <= TILT_SNAP_DEG).then_some(q.rem_euclid(4.0) as i32)
    };
    let (qx, qz) = (snap(rx)?, snap(rz)?);
    if qx == 0 && qz == 0 {
        return None;
    }
    // (sin, cos) of 0, 1, 2 and 3 quarter turns.
    const QUARTER: [(f64, f64); 4] = [(0.0, 1.0), (1.0, 0.0), (0.0, -1.0), (-1.0, 0.0)];
    let ((sx, cx), (sz, cz)) = (QUARTER[qx as usize], QUARTER[qz as usize]);
    // Rx (y towards z) after Rz (x towards y), as THOR turns them.
    let rx_m = [[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]];
    let rz_m = [[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]];
    let mut r = [[0.0; 3]; 3];
    for (i, row) in r.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| rx_m[i][k] * rz_m[k][j]).sum();
        }
    }
    Some(r)
}

/// A vector of the object's own frame in its upright (yaw-only) frame.
fn turn(r: [[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2])
}

/// Half extents of the object's own frame along its upright frame's axes.
fn turn_half(r: [[f64; 3]; 3], h: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| r[i][0].abs() * h[0] + r[i][1].abs() * h[1] + r[i][2].abs() * h[2])
}

/// A shelf is open at the front: a movable object below a fitted shelf's
/// box (on a board under it, in no box of its own) is seen through it, so
/// it is drawn over the nearest such shelf above it. `holds`: per object,
/// the height range that holds what lies in it; `fitted`: the atlas's boxes.
fn seen_through_shelves(
    objects: &mut [SceneObject],
    holds: &[(f64, f64)],
    fitted: &HashSet<usize>,
) {
    for k in 0..objects.len() {
        if objects[k].container.is_some() || objects[k].asset.is_none() {
            continue;
        }
        let c = objects[k].center;
        let above = (0..objects.len())
            .filter(|&r| {
                let o = &objects[r];
                r != k
                    && fitted.contains(&r)
                    && o.class == "Shelf"
                    && o.footprint_holds(c)
                    && c[1] < holds[r].0
            })
            .min_by(|&a, &b| holds[a].0.total_cmp(&holds[b].0).then(a.cmp(&b)));
        objects[k].container = above;
    }
}

/// Builds the scene of an episode: receptacles, movable objects from
/// `object_poses`, other objects the plan names, floor and walls. The floor
/// lies 0.9 m below the agent's `y` (THOR's agent centre height).
pub fn assemble(
    ep: &Episode,
    receptacles: &[String],
    layout: &Layout,
    sizes: &SizeTable,
    atlas: Option<&atlas::Atlas>,
) -> Result<Scene, SceneError> {
    let plan = atlas.and_then(|a| a.plan(&ep.floor_plan)).cloned();
    // Objects whose geometry comes from the atlas: fitted to THOR's views
    // from reachable cells, so not cut back from them.
    let mut fitted: HashSet<usize> = HashSet::new();
    let mut objects = Vec::new();
    // Per object, the height range that holds what is inside it: its box,
    // or for a basin drawn as its opening, the fitted box below it.
    let mut holds: Vec<(f64, f64)> = Vec::new();
    let mut seen: HashSet<String> = HashSet::new();
    let floor_y = ep.init_y - crate::geometry::AGENT_CENTRE_HEIGHT;
    let mut add_id = |id: &str,
                      yaw: f64,
                      tilt: Option<[[f64; 3]; 3]>,
                      asset: Option<&str>,
                      objects: &mut Vec<SceneObject>| {
        // Slices exist only once their object is sliced (`state`).
        if state::is_slice_id(id) || !seen.insert(id.to_string()) {
            return;
        }
        let Some((_, x, y, z)) = parse_object_id(id) else {
            return;
        };
        let class = class_of(id);
        let mut size = sizes.size(&class);
        // THOR positions are pivots: the fitted offset puts the box centre
        // where ALFRED's boxes say it is; never below the floor.
        let mut cy = (y + sizes.offset(&class)).max(floor_y + size[1] / 2.0);
        if SURFACES.contains(&class.as_str()) {
            // Seen from above, a surface's box in the image spans its depth,
            // which the fit takes for height; as a tall box it would hide the
            // cabinets and drawers below it. Its position is its top.
            size[1] = SURFACE_THICKNESS;
            cy = y - SURFACE_THICKNESS / 2.0;
        }
        let hold = (cy - size[1] / 2.0, cy + size[1] / 2.0);
        if BASINS.contains(&class.as_str()) {
            // A basin's box is its opening, seen from above: a slab at the
            // top of the fitted box; what lies in the basin is drawn over it.
            cy += size[1] / 2.0 - SURFACE_THICKNESS / 2.0;
            size[1] = SURFACE_THICKNESS;
        }
        let mut center = [x, cy, z];
        let mut half = [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0];
        let mut hold = hold;
        let from_atlas = plan.as_deref().and_then(|p| match asset {
            Some(a) => p.assets.get(a).map(|b| (b, yaw)),
            None => p.statics.get(id).map(|s| (&s.closed, 0.0)),
        });
        if let Some((b, frame_yaw)) = from_atlas {
            let (offset, h) = match tilt {
                Some(r) => (turn(r, b.offset), turn_half(r, b.half)),
                None => (b.offset, b.half),
            };
            let o = atlas::to_world(offset, frame_yaw);
            center = [x + o[0], y + o[1], z + o[2]];
            half = h;
            // A fitted basin is its opening; what lies below it in the
            // class-level basin's depth lies in it.
            let bottom = if class == "BathtubBasin" {
                // Nothing lies under a bathtub's basin but the floor.
                floor_y
            } else if BASINS.contains(&class.as_str()) {
                hold.0.min(center[1] - half[1])
            } else {
                center[1] - half[1]
            };
            hold = (bottom, center[1] + half[1]);
            fitted.insert(objects.len());
        }
        holds.push(hold);
        objects.push(SceneObject {
            id: id.to_string(),
            class,
            center,
            half,
            yaw_deg: yaw,
            kind: Kind::Object,
            container: None,
            hidden: false,
            asset: asset.map(str::to_string),
        });
    };
    for id in receptacles {
        add_id(id, 0.0, None, None, &mut objects);
    }
    match &ep.object_poses {
        Some(Ok(poses)) => {
            for p in poses {
                let ty = p.object_name.split('_').next().unwrap_or(&p.object_name);
                let id = object_id(ty, p.position[0], p.position[1], p.position[2]);
                let tilt = tilt_of(p.rotation[0], p.rotation[2]);
                add_id(&id, p.rotation[1], tilt, Some(&p.object_name), &mut objects);
            }
        }
        Some(Err(e)) => return Err(SceneError::BadObjectPoses(e.clone())),
        None => return Err(SceneError::NoObjectPoses),
    }
    for it in &ep.interactions {
        for id in it.object_id.iter().chain(&it.receptacle_id) {
            add_id(id, 0.0, None, None, &mut objects);
        }
    }
    keep_out_of_reachable_cells(&mut objects, layout, floor_y, &fitted);
    // The smallest larger box holding each object's centre: a receptacle
    // (ALFRED's interaction frames see inside opened ones), a basin, or any
    // box whose fitted size rises above what stands on it.
    let vol = |i: usize| objects[i].half[0] * objects[i].half[2] * (holds[i].1 - holds[i].0);
    let holds_centre = |r: usize, c: [f64; 3]| {
        objects[r].footprint_holds(c) && c[1] >= holds[r].0 && c[1] <= holds[r].1
    };
    let containers: Vec<Option<usize>> = (0..objects.len())
        .map(|k| {
            let c = objects[k].center;
            (0..objects.len())
                .filter(|&r| r != k && vol(r) > vol(k) && holds_centre(r, c))
                .min_by(|&a, &b| vol(a).total_cmp(&vol(b)).then(a.cmp(&b)))
        })
        .collect();
    for (o, c) in objects.iter_mut().zip(containers) {
        o.container = c;
    }
    seen_through_shelves(&mut objects, &holds, &fitted);
    // A basin the atlas fitted lies below the surface around it (THOR's
    // counter has a hole there): it is drawn over the smallest surface,
    // sink or bathtub whose footprint holds its centre, and what lies in it
    // over the basin. (A class-level basin is a slab at the surface's top.)
    for k in 0..objects.len() {
        if !BASINS.contains(&objects[k].class.as_str())
            || objects[k].container.is_some()
            || !fitted.contains(&k)
        {
            continue;
        }
        let c = objects[k].center;
        let area = |o: &SceneObject| o.half[0] * o.half[2];
        objects[k].container = (0..objects.len())
            .filter(|&r| {
                let o = &objects[r];
                r != k
                    && (SURFACES.contains(&o.class.as_str())
                        || matches!(o.class.as_str(), "Sink" | "Bathtub"))
                    && o.footprint_holds(c)
            })
            .min_by(|&a, &b| {
                area(&objects[a])
                    .total_cmp(&area(&objects[b]))
                    .then(a.cmp(&b))
            });
    }
    // Floor: one slab under the reachable area's box (plus a margin) and
    // every object (the walls must not hide what stands against them).
    let (minx, minz, maxx, maxz) = layout.bbox;
    let (mut x0, mut x1) = ((minx as f64 - 2.0) * GRID, (maxx as f64 + 2.0) * GRID);
    let (mut z0, mut z1) = ((minz as f64 - 2.0) * GRID, (maxz as f64 + 2.0) * GRID);
    for o in &objects {
        let r = o.half[0].hypot(o.half[2]) + 0.05;
        x0 = x0.min(o.center[0] - r);
        x1 = x1.max(o.center[0] + r);
        z0 = z0.min(o.center[2] - r);
        z1 = z1.max(o.center[2] + r);
    }
    objects.push(SceneObject {
        id: "Floor".into(),
        class: "Floor".into(),
        center: [(x0 + x1) / 2.0, floor_y - 0.01, (z0 + z1) / 2.0],
        half: [(x1 - x0) / 2.0, 0.01, (z1 - z0) / 2.0],
        yaw_deg: 0.0,
        kind: Kind::Structure,
        container: None,
        hidden: false,
        asset: None,
    });
    // Walls: four thin slabs around the floor (the reachable area's box plus
    // a margin), so views that look past every object see a room, not a void.
    let t = 0.05;
    let (cx, cz) = ((x0 + x1) / 2.0, (z0 + z1) / 2.0);
    let (hx, hz) = ((x1 - x0) / 2.0, (z1 - z0) / 2.0);
    let wall = |center: [f64; 2], half_x: f64, half_z: f64| SceneObject {
        id: "Wall".into(),
        class: "Wall".into(),
        center: [center[0], floor_y + WALL_HEIGHT / 2.0, center[1]],
        half: [half_x, WALL_HEIGHT / 2.0, half_z],
        yaw_deg: 0.0,
        kind: Kind::Structure,
        container: None,
        hidden: false,
        asset: None,
    };
    objects.push(wall([cx, z0 - t], hx + 2.0 * t, t));
    objects.push(wall([cx, z1 + t], hx + 2.0 * t, t));
    objects.push(wall([x0 - t, cz], t, hz));
    objects.push(wall([x1 + t, cz], t, hz));
    Ok(Scene {
        objects,
        atlas: plan,
    })
}

/// How far (metres) an object's footprint stays from a reachable grid point:
/// the agent stands there, so nothing standing on the floor overlaps it.
pub const AGENT_CLEARANCE: f64 = 0.2;
/// The smallest half extent a box is cut down to.
const MIN_HALF: f64 = 0.05;
/// Boxes whose bottom is this high above the floor hang over the agent and
/// are left alone.
const OVERHEAD: f64 = 1.6;

/// Cuts each object's footprint so no reachable cell of the layout lies
/// within [`AGENT_CLEARANCE`] of it: the class sizes are medians, and a
/// large object (a fridge, a counter) at its median size would often swallow
/// the very cells the agent stands on, the camera then seeing it from inside.
/// A cut moves the one face nearest the cell (the side that keeps more
/// area), so the box keeps its far side (against the wall) and its height.
/// An object whose position is itself on a reachable cell is left alone.
fn keep_out_of_reachable_cells(
    objects: &mut [SceneObject],
    layout: &Layout,
    floor_y: f64,
    skip: &HashSet<usize>,
) {
    let mut cells: Vec<(i32, i32)> = layout.cells.iter().copied().collect();
    cells.sort_unstable();
    let points: Vec<(f64, f64)> = cells
        .iter()
        .map(|&(gx, gz)| (gx as f64 * GRID, gz as f64 * GRID))
        .collect();
    let m = AGENT_CLEARANCE;
    for (k, o) in objects.iter_mut().enumerate() {
        if o.kind != Kind::Object
            || o.center[1] - o.half[1] > floor_y + OVERHEAD
            || skip.contains(&k)
        {
            continue;
        }
        let (s, c) = o.yaw_deg.to_radians().sin_cos();
        // Extents from the centre along local -x, +x, -z, +z.
        let mut ext = [o.half[0], o.half[0], o.half[2], o.half[2]];
        let reach = o.half[0].hypot(o.half[2]) + m;
        for &(px, pz) in &points {
            let (dx, dz) = (px - o.center[0], pz - o.center[2]);
            if dx.abs() > reach || dz.abs() > reach {
                continue;
            }
            let (lx, lz) = (dx * c - dz * s, dx * s + dz * c);
            let inside = lx > -ext[0] - m && lx < ext[1] + m && lz > -ext[2] - m && lz < ext[3] + m;
            if !inside {
                continue;
            }
            let (ix, nx) = if lx >= 0.0 { (1, lx - m) } else { (0, -lx - m) };
            let (iz, nz) = if lz >= 0.0 { (3, lz - m) } else { (2, -lz - m) };
            // Half-box coordinates: a cut leaves the opposite extent.
            let area_x = (nx + ext[1 - ix]) * (ext[2] + ext[3]);
            let area_z = (ext[0] + ext[1]) * (nz + ext[5 - iz]);
            let ok_x = nx + ext[1 - ix] >= 2.0 * MIN_HALF;
            let ok_z = nz + ext[5 - iz] >= 2.0 * MIN_HALF;
            match (ok_x, ok_z) {
                (true, true) if area_x >= area_z => ext[ix] = nx,
                (true, true) => ext[iz] = nz,
                (true, false) => ext[ix] = nx,
                (false, true) => ext[iz] = nz,
                (false, false) => {}
            }
        }
        // Re-centre the box on what is left.
        let (cx, cz) = ((ext[1] - ext[0]) / 2.0, (ext[3] - ext[2]) / 2.0);
        o.center[0] += cx * c + cz * s;
        o.center[2] += -cx * s + cz * c;
        o.half[0] = (ext[0] + ext[1]) / 2.0;
        o.half[2] = (ext[2] + ext[3]) / 2.0;
    }
}

/// A floor plan's layout and receptacle ids.
pub type FloorPlanData = (Layout, Vec<String>);

/// Floor plans loaded on first use and shared between worker threads.
pub struct FloorPlans {
    dir: std::path::PathBuf,
    cap: u64,
    cache: std::sync::Mutex<
        std::collections::HashMap<String, std::sync::Arc<Result<FloorPlanData, LayoutError>>>,
    >,
}

impl FloorPlans {
    /// A cache over a layouts folder whose files are read up to `cap`
    /// bytes each.
    pub fn new(dir: &Path, cap: u64) -> Self {
        FloorPlans {
            dir: dir.to_path_buf(),
            cap,
            cache: Default::default(),
        }
    }

    /// The floor plan's data, or why it cannot be used.
    pub fn get(&self, floor_plan: &str) -> std::sync::Arc<Result<FloorPlanData, LayoutError>> {
        if let Some(v) = self.cache.lock().expect("cache lock").get(floor_plan) {
            return v.clone();
        }
        let loaded = Layout::load(&self.dir, floor_plan, self.cap)
            .and_then(|l| load_openable(&self.dir, floor_plan, self.cap).map(|o| (l, o)));
        let v = std::sync::Arc::new(loaded);
        self.cache
            .lock()
            .expect("cache lock")
            .insert(floor_plan.to_string(), v.clone());
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segments_meet_boxes_they_cross_only() {
        let (c, h) = ([0.0, 0.0, 0.0], [0.5, 0.1, 0.5]);
        assert!(segment_hits_box([-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], c, h));
        assert!(segment_hits_box([0.0, 1.0, 0.0], [0.0, -1.0, 0.2], c, h));
        // Short of the box, past it, beside it.
        assert!(!segment_hits_box([-2.0, 0.0, 0.0], [-0.6, 0.0, 0.0], c, h));
        assert!(!segment_hits_box([-1.0, 0.2, 0.0], [1.0, 0.2, 0.0], c, h));
        assert!(!segment_hits_box([0.6, 1.0, 0.0], [0.6, -1.0, 0.0], c, h));
    }

    #[test]
    fn a_turned_over_object_is_drawn_with_its_axes_turned() {
        // Upright, or turned by an angle far from 90: drawn upright.
        assert_eq!(tilt_of(0.0, 0.0), None);
        assert_eq!(tilt_of(3.0, 358.0), None);
        assert_eq!(tilt_of(45.0, 0.0), None);
        // A toilet paper roll on its side (z 90): its height lies along x.
        let r = tilt_of(0.0, 90.0).unwrap();
        assert_eq!(turn_half(r, [0.05, 0.2, 0.05]), [0.2, 0.05, 0.05]);
        // THOR turns x towards y about z, and y towards z about x.
        assert_eq!(turn(r, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]);
        let r = tilt_of(270.0, 0.0).unwrap();
        assert_eq!(turn(r, [0.0, 1.0, 0.0]), [0.0, 0.0, -1.0]);
        assert_eq!(turn_half(r, [0.1, 0.2, 0.3]), [0.1, 0.3, 0.2]);
        // Within 20 degrees of a quarter turn: that turn (a knife at 271.5).
        assert!(tilt_of(271.5, 278.5).is_some());
    }

    fn object(center: [f64; 3], half: [f64; 3], yaw: f64) -> SceneObject {
        SceneObject {
            id: "Fridge|+00.50|+00.00|+00.00".into(),
            class: "Fridge".into(),
            center,
            half,
            yaw_deg: yaw,
            kind: Kind::Object,
            container: None,
            hidden: false,
            asset: None,
        }
    }

    #[test]
    fn objects_keep_out_of_the_cells_the_agent_stands_on() {
        // The agent may stand at x = 0 and x = -0.25 (z = 0); a fridge at
        // x = 0.5 with its median size (1 m) would swallow x = 0.
        let layout = Layout::from_points(&[(0.0, 0.0), (-0.25, 0.0)]).unwrap();
        for yaw in [0.0, 90.0, 180.0, 270.0] {
            let mut objs = vec![object([0.5, 0.9, 0.0], [0.5, 0.9, 0.5], yaw)];
            keep_out_of_reachable_cells(&mut objs, &layout, 0.0, &HashSet::new());
            let o = &objs[0];
            let near = o.center[0]
                - if yaw == 0.0 || yaw == 180.0 {
                    o.half[0]
                } else {
                    o.half[2]
                };
            let far = o.center[0]
                + if yaw == 0.0 || yaw == 180.0 {
                    o.half[0]
                } else {
                    o.half[2]
                };
            assert!(
                (near - AGENT_CLEARANCE).abs() < 1e-9,
                "yaw {yaw}: near face {near}"
            );
            assert!((far - 1.0).abs() < 1e-9, "yaw {yaw}: far face {far}");
            assert_eq!(o.half[1], 0.9, "the height is kept");
        }
        // Hanging over the agent (bottom 1.7 m up): left alone.
        let mut objs = vec![object([0.5, 2.0, 0.0], [0.5, 0.3, 0.5], 0.0)];
        keep_out_of_reachable_cells(&mut objs, &layout, 0.0, &HashSet::new());
        assert_eq!(objs[0].half[0], 0.5);
        // Standing on a reachable cell itself: nothing sensible to cut.
        let alone = Layout::from_points(&[(0.0, 0.0)]).unwrap();
        let mut objs = vec![object([0.0, 0.3, 0.0], [0.1, 0.3, 0.1], 0.0)];
        keep_out_of_reachable_cells(&mut objs, &alone, 0.0, &HashSet::new());
        assert_eq!(objs[0].half, [0.1, 0.3, 0.1]);
    }

    #[test]
    fn what_lies_under_a_fitted_shelf_is_seen_through_it() {
        // Two fitted shelves (boxes over boards at 0.5 and 1.0 m), a book
        // on the floor under both, a vase beside them, and a statue under
        // a class-level shelf.
        let at = |id: &str, class: &str, center, half, asset: Option<&str>| SceneObject {
            id: id.into(),
            class: class.into(),
            asset: asset.map(String::from),
            ..object(center, half, 0.0)
        };
        let mut objects = vec![
            at(
                "Shelf|+00.00|+01.00|+00.00",
                "Shelf",
                [0.0, 1.1, 0.0],
                [0.4, 0.1, 0.2],
                None,
            ),
            at(
                "Shelf|+00.00|+00.50|+00.00",
                "Shelf",
                [0.0, 0.6, 0.0],
                [0.4, 0.1, 0.2],
                None,
            ),
            at(
                "Book|+00.10|+00.05|+00.00",
                "Book",
                [0.1, 0.05, 0.0],
                [0.1; 3],
                Some("Book_1"),
            ),
            at(
                "Vase|+01.00|+00.05|+00.00",
                "Vase",
                [1.0, 0.05, 0.0],
                [0.1; 3],
                Some("Vase_1"),
            ),
            at(
                "Shelf|+03.00|+00.50|+00.00",
                "Shelf",
                [3.0, 0.6, 0.0],
                [0.4, 0.1, 0.2],
                None,
            ),
            at(
                "Statue|+03.00|+00.05|+00.00",
                "Statue",
                [3.0, 0.05, 0.0],
                [0.1; 3],
                Some("S_1"),
            ),
        ];
        let holds: Vec<(f64, f64)> = objects
            .iter()
            .map(|o| (o.center[1] - o.half[1], o.center[1] + o.half[1]))
            .collect();
        let fitted: HashSet<usize> = [0, 1].into();
        seen_through_shelves(&mut objects, &holds, &fitted);
        assert_eq!(
            objects[2].container,
            Some(1),
            "the lower shelf, nearest above"
        );
        assert_eq!(objects[3].container, None, "not under a shelf");
        assert_eq!(objects[5].container, None, "a class-level shelf hides it");
    }

    #[test]
    fn classes_of_ids() {
        assert_eq!(class_of("Pan|-01.08|+00.95|-01.53"), "Pan");
        assert_eq!(class_of("Sink|+00.00|+00.89|-01.44|SinkBasin"), "SinkBasin");
        assert_eq!(
            class_of("Apple|+00.00|+00.89|-01.44|AppleSliced_3"),
            "AppleSliced"
        );
    }
}
