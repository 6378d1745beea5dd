//! The scene atlas (contract §4): per-floor-plan 3D geometry learned from
//! the train split by `alfred-prep calibrate`, used by the proxy scene
//! wherever it covers an object; the class-level size table is the
//! fallback.
//!
//! - `statics`: a box per static object id (counters, sinks and basins,
//!   fridges, cabinets): its centre's offset from the id position and its
//!   half extents, closed and (for openable receptacles) open;
//! - `assets`: per movable asset (`object_poses[].objectName`), half
//!   extents in its own frame and its centre's offset from its pivot;
//! - `spawns`: per receptacle id, the 3D points THOR put objects on
//!   (PutObject is replayed on them: nearest to the agent first, skipping
//!   those the episode's own state occupies);
//! - `slices`: per asset, each slice's centre offset from the whole
//!   object's centre, in the object's frame;
//! - `triggers`: per fridge, microwave and sink basin, the floor of its
//!   trigger box, where THOR's own PutObject grid is replayed for a put
//!   whose key train never saw.
//!
//! The atlas holds 3D geometry only: every view is drawn from boxes.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;
use std::sync::{Arc, OnceLock};

use serde::{Deserialize, Serialize};

/// The committed atlas (zstd-compressed JSON).
pub const DEFAULT_ATLAS: &[u8] = include_bytes!("atlas.json.zst");

/// Format version of the atlas file (2 added `triggers`, 3 `put_yaws`; an
/// older file, which has none, is read as it is).
pub const ATLAS_VERSION: u32 = 3;

/// An axis-aligned box: centre offset from a reference point and half
/// extents, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BoxFit {
    /// Centre minus the reference point (the id position, or the pivot in
    /// the object's own frame for assets and slices).
    pub offset: [f64; 3],
    /// Half extents (x, y, z; the object's own frame for assets).
    pub half: [f64; 3],
    /// Distinct camera poses the fit saw.
    pub views: u32,
}

/// A static object's boxes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StaticFit {
    /// As it stands (closed).
    pub closed: BoxFit,
    /// While open (door or drawer out), if train saw it open.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub open: Option<BoxFit>,
}

/// What the atlas knows of one floor plan.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PlanAtlas {
    /// Per static object id.
    #[serde(default)]
    pub statics: BTreeMap<String, StaticFit>,
    /// Per movable asset (`objectName`).
    #[serde(default)]
    pub assets: BTreeMap<String, BoxFit>,
    /// Per receptacle id: spawn points, sorted: the put object's centre
    /// (world metres) and the largest footprint half extent (metres) of the
    /// objects train saw put there (a larger object does not fit there).
    #[serde(default)]
    pub spawns: BTreeMap<String, Vec<[f64; 4]>>,
    /// Per put key (receptacle id, agent pose, object class: see
    /// [`put_key`]): the centres train's puts under that key
    /// left the object at, with how often, most often first. The outcome
    /// of a key varies with what else lies in the receptacle.
    #[serde(default)]
    pub puts: BTreeMap<String, Vec<[f64; 4]>>,
    /// Per asset, per slice index: the slice centre's offset from the
    /// whole object's centre in its own frame.
    #[serde(default)]
    pub slices: BTreeMap<String, BTreeMap<u32, [f64; 3]>>,
    /// Per receptacle id: the floor of its trigger box, where THOR's
    /// PutObject lays its grid of spawn points (see [`Trigger`]).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub triggers: BTreeMap<String, Trigger>,
    /// Per receptacle id: the world yaw (degrees) THOR leaves an elongated
    /// object put there at (see [`put_yaw_of`]), where train's re-picks of
    /// such objects drew better at it than at the put pose's heading.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub put_yaws: BTreeMap<String, f64>,
}

/// A footprint this much longer than it is wide is elongated: its yaw
/// decides its box in a view.
pub const ELONGATED: f64 = 1.5;

/// Whether half extents `h` make an elongated footprint.
pub fn is_elongated(h: [f64; 3]) -> bool {
    h[0].max(h[2]) > ELONGATED * h[0].min(h[2])
}

/// The yaw a put in an atlas scene gives an object with half extents `h`
/// put into `receptacle` from a pose of heading `heading_deg`: the
/// receptacle's fitted yaw for an elongated object where the atlas has
/// one, else [`put_yaw`].
pub fn put_yaw_of(plan: &PlanAtlas, receptacle: &str, h: [f64; 3], heading_deg: f64) -> f64 {
    match plan.put_yaws.get(receptacle) {
        Some(&y) if is_elongated(h) => y,
        _ => put_yaw(heading_deg),
    }
}

/// A receptacle's trigger box floor, world-aligned: THOR's PutObject casts a
/// 9 x 9 grid of spawn points over it and tries them nearest to the agent
/// first, taking the first where the object's footprint (at a yaw of 0 or
/// 90 degrees) lies wholly inside the floor and meets no other object.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Trigger {
    /// The floor's centre (x, floor height, z), world metres.
    pub centre: [f64; 3],
    /// Its half extents along x and z.
    pub half: [f64; 2],
    /// Puts the fit saw.
    pub puts: u32,
}

/// Divisions of a trigger floor's side: 9 x 9 spawn points.
pub const TRIGGER_GRID: usize = 8;

/// THOR's reach for a put: spawn points farther from the camera than this,
/// horizontally, are not tried.
pub const TRIGGER_REACH: f64 = 1.5;

/// Another object as a trigger replay sees it: centre, world half extents.
pub type Blocker = ([f64; 3], [f64; 3]);

/// The world half extents of a box with half extents `h` turned by `yaw_deg`.
pub fn world_half(h: [f64; 3], yaw_deg: f64) -> [f64; 3] {
    let (s, c) = yaw_deg.to_radians().sin_cos();
    let (s, c) = (s.abs(), c.abs());
    [c * h[0] + s * h[2], h[1], s * h[0] + c * h[2]]
}

impl Trigger {
    /// THOR's PutObject on this floor: the centre of an object with world
    /// half extents `half` put by an agent whose centre is `agent`, seen by
    /// `cam`, among `others`; `None` where no spawn point takes it. The
    /// object may turn a quarter (its x and z extents swap); the second
    /// value says it did.
    pub fn place(
        &self,
        agent: [f64; 3],
        cam: &crate::geometry::Camera,
        half: [f64; 3],
        others: &[Blocker],
    ) -> Option<([f64; 3], bool)> {
        const IMAGE: f64 = crate::geometry::IMAGE_SIZE;
        let n = TRIGGER_GRID;
        let mut points: Vec<([f64; 3], f64)> = Vec::with_capacity((n + 1) * (n + 1));
        for i in 0..=n {
            for j in 0..=n {
                let p = [
                    self.centre[0] + self.half[0] * (2.0 * i as f64 / n as f64 - 1.0),
                    self.centre[1],
                    self.centre[2] + self.half[1] * (2.0 * j as f64 / n as f64 - 1.0),
                ];
                let seen = cam
                    .project(p)
                    .is_some_and(|(u, v)| (0.0..=IMAGE).contains(&u) && (0.0..=IMAGE).contains(&v));
                if !seen || (p[0] - cam.pos[0]).hypot(p[2] - cam.pos[2]) > TRIGGER_REACH {
                    continue;
                }
                let d = (0..3).map(|k| (p[k] - agent[k]).powi(2)).sum::<f64>();
                points.push((p, d));
            }
        }
        // A stable sort: equally near points stay in grid order.
        points.sort_by(|a, b| a.1.total_cmp(&b.1));
        for (p, _) in points {
            for turned in [false, true] {
                let (fx, fz) = if turned {
                    (half[2], half[0])
                } else {
                    (half[0], half[2])
                };
                if (p[0] - self.centre[0]).abs() + fx > self.half[0] + 1e-9
                    || (p[2] - self.centre[2]).abs() + fz > self.half[1] + 1e-9
                {
                    continue;
                }
                let c = [p[0], p[1] + half[1], p[2]];
                let blocked = others.iter().any(|(oc, oh)| {
                    (c[0] - oc[0]).abs() < fx + oh[0]
                        && (c[2] - oc[2]).abs() < fz + oh[2]
                        && (c[1] - oc[1]).abs() < half[1] + oh[1]
                });
                if !blocked {
                    return Some((c, turned));
                }
            }
        }
        None
    }
}

/// The scene atlas of every seen floor plan.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Atlas {
    /// File format version.
    pub version: u32,
    /// How it was made.
    pub source: String,
    /// Per floor plan (`FloorPlan12`).
    pub plans: BTreeMap<String, Arc<PlanAtlas>>,
}

/// Why an atlas file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum AtlasError {
    /// The file cannot be read.
    #[error("{}: cannot read the atlas: {source}", path.display())]
    Read {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        source: crate::alfred::source::ReadError,
    },
    /// Not a zstd-compressed atlas.
    #[error("{}: not a scene atlas: {problem}", path.display())]
    Format {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        problem: String,
    },
}

/// Which atlas a stage draws with.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum AtlasChoice {
    /// The committed one.
    #[default]
    Embedded,
    /// None: class-level geometry only.
    Off,
    /// A file written by `calibrate --atlas-out`.
    File(std::path::PathBuf),
}

impl AtlasChoice {
    /// Parses `--atlas`: `none`, `embedded`, or a path.
    pub fn parse(s: &str) -> AtlasChoice {
        match s {
            "none" => AtlasChoice::Off,
            "embedded" | "" => AtlasChoice::Embedded,
            p => AtlasChoice::File(p.into()),
        }
    }

    /// How the choice is written in configs and records.
    pub fn name(&self) -> String {
        match self {
            AtlasChoice::Embedded => "embedded".into(),
            AtlasChoice::Off => "none".into(),
            AtlasChoice::File(p) => p.display().to_string(),
        }
    }

    /// The file it reads, if any (an input of the stage).
    pub fn file(&self) -> Option<&Path> {
        match self {
            AtlasChoice::File(p) => Some(p),
            _ => None,
        }
    }

    /// What the record says of the atlas drawn with: the committed atlas's
    /// digest (a file is fingerprinted as an input already), `None` else.
    pub fn digest(&self) -> Option<String> {
        use sha2::Digest;
        match self {
            AtlasChoice::Embedded => {
                let d = sha2::Sha256::digest(DEFAULT_ATLAS);
                Some(d.iter().take(8).map(|b| format!("{b:02x}")).collect())
            }
            _ => None,
        }
    }

    /// Loads it (`None` for `none`), reading a file up to `cap` bytes.
    pub fn load(&self, cap: u64) -> Result<Option<Arc<Atlas>>, AtlasError> {
        match self {
            AtlasChoice::Off => Ok(None),
            AtlasChoice::Embedded => Ok(Some(embedded())),
            AtlasChoice::File(path) => {
                let bytes = crate::alfred::source::with_file_bytes(path, cap, |b| b.to_vec())
                    .map_err(|source| AtlasError::Read {
                        path: path.clone(),
                        source,
                    })?;
                Atlas::from_zstd(&bytes)
                    .map(|a| Some(Arc::new(a)))
                    .map_err(|problem| AtlasError::Format {
                        path: path.clone(),
                        problem,
                    })
            }
        }
    }
}

impl Serialize for AtlasChoice {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.name())
    }
}

/// The committed atlas, decoded once.
pub fn embedded() -> Arc<Atlas> {
    static A: OnceLock<Arc<Atlas>> = OnceLock::new();
    A.get_or_init(|| {
        Arc::new(Atlas::from_zstd(DEFAULT_ATLAS).expect("src/scene/atlas.json.zst is an atlas"))
    })
    .clone()
}

/// Largest decompressed atlas accepted, bytes.
const MAX_ATLAS_BYTES: u64 = 256 << 20;

impl Atlas {
    /// Decodes zstd-compressed atlas JSON and checks it.
    pub fn from_zstd(bytes: &[u8]) -> Result<Atlas, String> {
        let mut text = Vec::new();
        zstd::stream::read::Decoder::new(bytes)
            .map_err(|e| e.to_string())?
            .take(MAX_ATLAS_BYTES + 1)
            .read_to_end(&mut text)
            .map_err(|e| format!("not zstd: {e}"))?;
        if text.len() as u64 > MAX_ATLAS_BYTES {
            return Err(format!("decompresses to over {MAX_ATLAS_BYTES} bytes"));
        }
        let a: Atlas = serde_json::from_slice(&text).map_err(|e| e.to_string())?;
        if !(1..=ATLAS_VERSION).contains(&a.version) {
            return Err(format!(
                "version {} (this build reads {ATLAS_VERSION})",
                a.version
            ));
        }
        a.check()?;
        Ok(a)
    }

    /// The compressed file's bytes (level 19; the same atlas gives the same
    /// bytes).
    pub fn to_zstd(&self) -> Vec<u8> {
        let text = serde_json::to_vec(self).expect("atlas serialises");
        zstd::stream::encode_all(&text[..], 19).expect("zstd in memory")
    }

    /// Every number finite and within range: offsets within ±20 m, half
    /// extents in (0, 20] m, spawn points within ±1000 m.
    pub fn check(&self) -> Result<(), String> {
        let offset =
            |what: &str, v: &[f64; 3]| match v.iter().find(|x| !(x.is_finite() && x.abs() <= 20.0))
            {
                Some(x) => Err(format!("{what}: offset {x:?} is not within ±20 m")),
                None => Ok(()),
            };
        let half = |what: &str, v: &[f64; 3]| match v
            .iter()
            .find(|x| !(x.is_finite() && **x > 0.0 && **x <= 20.0))
        {
            Some(x) => Err(format!("{what}: half extent {x:?} is not in (0, 20] m")),
            None => Ok(()),
        };
        let fit = |what: String, b: &BoxFit| {
            offset(&what, &b.offset)?;
            half(&what, &b.half)
        };
        for (fp, p) in &self.plans {
            for (id, s) in &p.statics {
                fit(format!("plans.{fp}.statics.{id}.closed"), &s.closed)?;
                if let Some(o) = &s.open {
                    fit(format!("plans.{fp}.statics.{id}.open"), o)?;
                }
            }
            for (a, b) in &p.assets {
                fit(format!("plans.{fp}.assets.{a}"), b)?;
            }
            for (r, y) in &p.put_yaws {
                if *y != 0.0 && *y != 90.0 {
                    return Err(format!(
                        "plans.{fp}.put_yaws.{r}: yaw {y:?} is neither 0 nor 90 degrees"
                    ));
                }
            }
            for (r, t) in &p.triggers {
                let what = format!("plans.{fp}.triggers.{r}");
                if let Some(x) = t
                    .centre
                    .iter()
                    .find(|x| !(x.is_finite() && x.abs() <= 1000.0))
                {
                    return Err(format!("{what}: centre {x:?} is not within ±1000 m"));
                }
                half(&what, &[t.half[0], 1.0, t.half[1]])?;
            }
            for (r, pts) in &p.spawns {
                if let Some(x) = pts
                    .iter()
                    .flatten()
                    .find(|x| !(x.is_finite() && x.abs() <= 1000.0))
                {
                    return Err(format!(
                        "plans.{fp}.spawns.{r}: {x:?} is not within ±1000 m"
                    ));
                }
            }
            for (a, s) in &p.slices {
                for (i, o) in s {
                    offset(&format!("plans.{fp}.slices.{a}.{i}"), o)?;
                }
            }
        }
        Ok(())
    }

    /// The floor plan's entry.
    pub fn plan(&self, floor_plan: &str) -> Option<&Arc<PlanAtlas>> {
        self.plans.get(floor_plan)
    }
}

/// Rotates a vector of an object's own frame by its yaw (degrees, about +y)
/// into the world, as the proxy draws boxes.
pub fn to_world(v: [f64; 3], yaw_deg: f64) -> [f64; 3] {
    let (s, c) = yaw_deg.to_radians().sin_cos();
    [v[0] * c + v[2] * s, v[1], -v[0] * s + v[2] * c]
}

/// The inverse of [`to_world`].
pub fn to_local(v: [f64; 3], yaw_deg: f64) -> [f64; 3] {
    let (s, c) = yaw_deg.to_radians().sin_cos();
    [v[0] * c - v[2] * s, v[1], v[0] * s + v[2] * c]
}

/// The yaw (degrees) of an object a put leaves in a receptacle of the
/// atlas. THOR's PutObject does not keep the object's own yaw: it turns the
/// object to the rotation of the receptacle's trigger box (a quarter turn
/// more where it does not fit), and a put pose faces its receptacle, so
/// the agent's heading, to the nearest quarter turn, is that rotation.
pub fn put_yaw(heading_deg: f64) -> f64 {
    ((heading_deg / 90.0).round() * 90.0).rem_euclid(360.0)
}

/// The key of a put (contract §4): receptacle id, the agent's grid pose
/// and the put object's class, as `Receptacle|..@gx,gz,rotation,horizon@Class`.
pub fn put_key(receptacle: &str, pose: &crate::geometry::Pose, class: &str) -> String {
    format!(
        "{receptacle}@{},{},{},{}@{class}",
        pose.gx, pose.gz, pose.rotation, pose.horizon
    )
}

impl PlanAtlas {
    /// The places of every put key into `receptacle` (whatever the pose
    /// and the class): [`put_key`] starts with the receptacle's id, so they
    /// are one range of the sorted map.
    pub fn puts_into<'a>(&'a self, receptacle: &str) -> impl Iterator<Item = &'a [[f64; 4]]> + 'a {
        let prefix = format!("{receptacle}@");
        self.puts
            .range(prefix.clone()..)
            .take_while(move |(k, _)| k.starts_with(&prefix))
            .map(|(_, v)| v.as_slice())
    }
}

/// Rounds to a millimetre (the file's resolution; keeps it compact).
pub fn mm(x: f64) -> f64 {
    let r = (x * 1000.0).round() / 1000.0;
    if r == 0.0 {
        0.0
    } else {
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{view_camera, Pose};

    /// A 0.8 m square floor at y 0.9 centred 1 m east of an agent at the
    /// origin facing it (its grid 0.1 m apart), and the agent's camera.
    fn floor() -> (Trigger, [f64; 3], crate::geometry::Camera) {
        let t = Trigger {
            centre: [1.0, 0.9, 0.0],
            half: [0.4, 0.4],
            puts: 1,
        };
        let pose = Pose {
            gx: 0,
            gz: 0,
            rotation: 90,
            horizon: 30,
        };
        (t, [0.0, 0.9, 0.0], view_camera(&pose, 0.9, 0))
    }

    fn near(a: [f64; 3], b: [f64; 3]) {
        assert!((0..3).all(|k| (a[k] - b[k]).abs() < 1e-9), "{a:?} vs {b:?}");
    }

    #[test]
    fn a_put_yaw_is_the_heading_to_the_nearest_quarter_turn() {
        assert_eq!(put_yaw(90.0), 90.0);
        assert_eq!(put_yaw(268.0), 270.0);
        assert_eq!(put_yaw(359.0), 0.0);
        assert_eq!(put_yaw(-90.0), 270.0);
    }

    #[test]
    fn a_trigger_put_takes_the_nearest_grid_point_where_the_object_fits() {
        let (t, agent, cam) = floor();
        // A bowl 0.2 m across: the grid's nearest column (x 0.6) would hang
        // it over the edge, so the next one, straight ahead; its centre is
        // its half height above the floor.
        let (c, turned) = t.place(agent, &cam, [0.1, 0.04, 0.1], &[]).unwrap();
        near(c, [0.7, 0.94, 0.0]);
        assert!(!turned);
        // A mug there takes the point and the ones beside it that the bowl
        // would touch: the nearest free one is two points to the side (the
        // first of the two equally near, in grid order).
        let mug = ([0.7, 0.95, 0.0], [0.05, 0.05, 0.05]);
        let (c, _) = t.place(agent, &cam, [0.1, 0.04, 0.1], &[mug]).unwrap();
        near(c, [0.7, 0.94, -0.2]);
        // A mug above the floor's height (on a shelf over it) takes nothing.
        let high = ([0.7, 1.3, 0.0], [0.05, 0.05, 0.05]);
        let (c, _) = t.place(agent, &cam, [0.1, 0.04, 0.1], &[high]).unwrap();
        near(c, [0.7, 0.94, 0.0]);
    }

    #[test]
    fn a_trigger_put_turns_an_object_a_quarter_to_fit_or_finds_no_place() {
        let (mut t, agent, cam) = floor();
        t.half = [0.2, 0.4];
        // 0.7 m along x: only turned (0.1 m along x) does it fit, on the
        // floor's middle row (z), at its nearest column that keeps it
        // 0.05 m inside (the columns are 0.05 m apart).
        let (c, turned) = t.place(agent, &cam, [0.35, 0.05, 0.05], &[]).unwrap();
        assert!(turned);
        near(c, [0.85, 0.95, 0.0]);
        // Too large either way.
        assert!(t.place(agent, &cam, [0.5, 0.05, 0.5], &[]).is_none());
    }

    #[test]
    fn a_trigger_put_tries_only_what_the_camera_sees_within_reach() {
        let (mut t, agent, cam) = floor();
        // The floor behind the agent: not in view.
        t.centre = [-1.0, 0.9, 0.0];
        assert!(t.place(agent, &cam, [0.05, 0.05, 0.05], &[]).is_none());
        // Ahead but beyond THOR's 1.5 m reach: only its near part.
        t.centre = [1.6, 0.9, 0.0];
        let (c, _) = t.place(agent, &cam, [0.05, 0.05, 0.05], &[]).unwrap();
        near(c, [1.3, 0.95, 0.0]);
        t.half = [0.05, 0.05];
        assert!(t.place(agent, &cam, [0.01, 0.01, 0.01], &[]).is_none());
    }

    #[test]
    fn the_committed_atlas_loads_and_passes_its_checks() {
        let a = embedded();
        assert_eq!(a.version, ATLAS_VERSION);
        a.check().unwrap();
    }

    #[test]
    fn an_elongated_object_takes_its_receptacles_put_yaw() {
        let mut plan = PlanAtlas::default();
        plan.put_yaws.insert("Sink|1".to_string(), 90.0);
        let knife = [0.15, 0.01, 0.02];
        let apple = [0.05, 0.05, 0.06];
        assert_eq!(put_yaw_of(&plan, "Sink|1", knife, 180.0), 90.0);
        // Elsewhere, or round, the heading to the nearest quarter turn.
        assert_eq!(put_yaw_of(&plan, "Sink|2", knife, 181.0), 180.0);
        assert_eq!(put_yaw_of(&plan, "Sink|1", apple, 269.0), 270.0);
    }

    #[test]
    fn frames_round_trip() {
        for yaw in [0.0, 90.0, 180.0, 270.0, 33.0] {
            let v = [0.3, -0.2, 1.1];
            let w = to_local(to_world(v, yaw), yaw);
            for k in 0..3 {
                assert!((w[k] - v[k]).abs() < 1e-12);
            }
        }
        // Yaw 90: the object's +x points to world -z, as the proxy draws it.
        let w = to_world([1.0, 0.0, 0.0], 90.0);
        assert!((w[2] + 1.0).abs() < 1e-12 && w[0].abs() < 1e-12);
    }

    #[test]
    fn bad_atlases_are_refused() {
        let mut a = Atlas {
            version: ATLAS_VERSION,
            source: "t".into(),
            plans: BTreeMap::new(),
        };
        let mut p = PlanAtlas::default();
        p.assets.insert(
            "Apple_1".into(),
            BoxFit {
                offset: [0.0; 3],
                half: [0.0, 0.1, 0.1],
                views: 1,
            },
        );
        a.plans.insert("FloorPlan1".into(), Arc::new(p));
        let err = Atlas::from_zstd(&a.to_zstd()).unwrap_err();
        assert!(
            err.contains("plans.FloorPlan1.assets.Apple_1: half extent 0.0"),
            "{err}"
        );
        assert!(Atlas::from_zstd(b"not zstd").is_err());
        let mut p = PlanAtlas::default();
        p.put_yaws.insert("Sink|1".into(), 45.0);
        a.plans.insert("FloorPlan1".into(), Arc::new(p));
        let err = Atlas::from_zstd(&a.to_zstd()).unwrap_err();
        assert!(err.contains("put_yaws.Sink|1: yaw 45.0"), "{err}");
        a.plans.clear();
        a.version = 99;
        assert!(Atlas::from_zstd(&a.to_zstd())
            .unwrap_err()
            .contains("version 99"));
    }
}
