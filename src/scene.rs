//! A proxy scene per episode (SPEC section 4): every object ALFRED tells
//! us about, as a box with a THOR object id and class, plus floor and walls
//! around the reachable area.

use std::collections::{BTreeMap, HashSet};
use std::path::Path;

use crate::alfred::layout::Layout;
use crate::alfred::object_id::{object_id, parse_object_id};
use crate::alfred::traj::Episode;
use crate::geometry::GRID;
use crate::render::sizes::SizeTable;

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
}

/// The objects of one episode's scene. Instance id = index + 1.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Scene {
    /// Every box.
    pub objects: Vec<SceneObject>,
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
pub fn load_openable(dir: &Path, floor_plan: &str) -> Result<Vec<String>, String> {
    let path = dir.join(format!(
        "{}-openable.json",
        crate::io::sanitize_file_name(floor_plan)
    ));
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let v: BTreeMap<String, serde_json::Value> =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(v.into_keys().collect())
}

/// Height of the proxy walls in metres.
const WALL_HEIGHT: f64 = 2.6;

/// Builds the scene of an episode: receptacles, movable objects from
/// `object_poses`, other objects the plan names, floor and walls. The floor
/// lies 0.9 m below the agent's `y` (THOR's agent centre height).
pub fn assemble(
    ep: &Episode,
    receptacles: &[String],
    layout: &Layout,
    sizes: &SizeTable,
) -> Result<Scene, String> {
    let mut objects = Vec::new();
    let mut seen: HashSet<String> = HashSet::new();
    let floor_y = ep.init_y - 0.9;
    let mut add_id = |id: &str, yaw: f64, objects: &mut Vec<SceneObject>| {
        if !seen.insert(id.to_string()) {
            return;
        }
        let Some((_, x, y, z)) = parse_object_id(id) else {
            return;
        };
        let class = class_of(id);
        let size = sizes.size(&class);
        // THOR positions are pivots: the fitted offset puts the box centre
        // where ALFRED's boxes say it is; never below the floor.
        let cy = (y + sizes.offset(&class)).max(floor_y + size[1] / 2.0);
        objects.push(SceneObject {
            id: id.to_string(),
            class,
            center: [x, cy, z],
            half: [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0],
            yaw_deg: yaw,
            kind: Kind::Object,
            container: None,
        });
    };
    for id in receptacles {
        add_id(id, 0.0, &mut objects);
    }
    let n_receptacles = objects.len();
    match &ep.object_poses {
        Some(Ok(poses)) => {
            for p in poses {
                let ty = p.object_name.split('_').next().unwrap_or(&p.object_name);
                let id = object_id(ty, p.position[0], p.position[1], p.position[2]);
                add_id(&id, p.rotation[1], &mut objects);
            }
        }
        Some(Err(e)) => return Err(format!("scene.object_poses: {e}")),
        None => return Err("missing field `scene.object_poses`".into()),
    }
    for it in &ep.interactions {
        for id in it.object_id.iter().chain(&it.receptacle_id) {
            add_id(id, 0.0, &mut objects);
        }
    }
    // The smallest receptacle box holding each other object's centre.
    for k in n_receptacles..objects.len() {
        let c = objects[k].center;
        let inside = |r: &SceneObject| (0..3).all(|a| (c[a] - r.center[a]).abs() <= r.half[a]);
        objects[k].container =
            (0..n_receptacles)
                .filter(|&r| inside(&objects[r]))
                .min_by(|&a, &b| {
                    let vol = |o: &SceneObject| o.half[0] * o.half[1] * o.half[2];
                    vol(&objects[a]).total_cmp(&vol(&objects[b]))
                });
    }
    // Floor: one slab under the reachable area's box (plus a margin).
    let (minx, minz, maxx, maxz) = layout.bbox;
    let (x0, x1) = ((minx as f64 - 2.0) * GRID, (maxx as f64 + 2.0) * GRID);
    let (z0, z1) = ((minz as f64 - 2.0) * GRID, (maxz as f64 + 2.0) * GRID);
    objects.push(SceneObject {
        id: "Floor".into(),
        class: "Floor".into(),
        center: [(x0 + x1) / 2.0, floor_y - 0.01, (z0 + z1) / 2.0],
        half: [(x1 - x0) / 2.0, 0.01, (z1 - z0) / 2.0],
        yaw_deg: 0.0,
        kind: Kind::Structure,
        container: None,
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
    };
    objects.push(wall([cx, z0 - t], hx + 2.0 * t, t));
    objects.push(wall([cx, z1 + t], hx + 2.0 * t, t));
    objects.push(wall([x0 - t, cz], t, hz));
    objects.push(wall([x1 + t, cz], t, hz));
    Ok(Scene { objects })
}

/// A floor plan's layout and receptacle ids.
pub type FloorPlanData = (Layout, Vec<String>);

/// Floor plans loaded on first use and shared between worker threads.
pub struct FloorPlans {
    dir: std::path::PathBuf,
    cache: std::sync::Mutex<
        std::collections::HashMap<String, std::sync::Arc<Result<FloorPlanData, String>>>,
    >,
}

impl FloorPlans {
    /// A cache over a layouts folder.
    pub fn new(dir: &Path) -> Self {
        FloorPlans {
            dir: dir.to_path_buf(),
            cache: Default::default(),
        }
    }

    /// The floor plan's data, or why it cannot be used.
    pub fn get(&self, floor_plan: &str) -> std::sync::Arc<Result<FloorPlanData, String>> {
        if let Some(v) = self.cache.lock().expect("cache lock").get(floor_plan) {
            return v.clone();
        }
        let loaded = Layout::load(&self.dir, floor_plan)
            .map_err(|e| e.to_string())
            .and_then(|l| load_openable(&self.dir, floor_plan).map(|o| (l, o)));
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
    fn classes_of_ids() {
        assert_eq!(class_of("Pan|-01.08|+00.95|-01.53"), "Pan");
        assert_eq!(class_of("Sink|+00.00|+00.89|-01.44|SinkBasin"), "SinkBasin");
        assert_eq!(
            class_of("Apple|+00.00|+00.89|-01.44|AppleSliced_3"),
            "AppleSliced"
        );
    }
}
