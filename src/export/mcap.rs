//! Per-episode MCAP files for Foxglove (contract §6): the eight views as
//! `foxglove.CompressedImage` (PNG) with a `foxglove.CameraCalibration`
//! each, their boxes as `foxglove.ImageAnnotations`, the agent pose and the
//! eight camera frames as `foxglove.FrameTransform`, the goal direction as
//! a `foxglove.SceneUpdate` arrow, the goal angle as a plottable message,
//! the current instruction (L_k of the first annotation) on
//! `/instruction`, and an `episode` metadata record (task_id, split, floor
//! plan, task type, task_desc). Every message holds every field the
//! official Foxglove schemas require (tests/foxglove.rs validates them).
//! JSON encoding with `jsonschema` schemas; log times from the step index
//! at ALFRED's 5 fps, so the bytes depend only on the data.

use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use base64::Engine;
use serde_json::{json, Value};

use crate::detect::Detection;
use crate::io::IoError;

/// Nanoseconds between steps (ALFRED's 5 fps).
pub const STEP_NS: u64 = 200_000_000;

const B64: &str = r#"{"type": "string", "contentEncoding": "base64"}"#;

fn time_schema() -> Value {
    json!({"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}})
}

fn color_schema() -> Value {
    json!({"type": "object", "properties": {"r": {"type": "number"}, "g": {"type": "number"}, "b": {"type": "number"}, "a": {"type": "number"}}})
}

fn vec3_schema() -> Value {
    json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}})
}

fn quat_schema() -> Value {
    json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}, "w": {"type": "number"}}})
}

/// The JSON Schemas of the channels, by schema name.
pub fn schemas() -> Vec<(&'static str, Value)> {
    let b64: Value = serde_json::from_str(B64).expect("valid JSON");
    let point2 =
        json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}}});
    vec![
        (
            "foxglove.CompressedImage",
            json!({
                "type": "object",
                "properties": {"timestamp": time_schema(), "frame_id": {"type": "string"}, "data": b64, "format": {"type": "string"}}
            }),
        ),
        (
            "foxglove.ImageAnnotations",
            json!({
                "type": "object",
                "properties": {
                    "circles": {"type": "array", "items": {"type": "object"}},
                    "points": {"type": "array", "items": {"type": "object", "properties": {
                        "timestamp": time_schema(), "type": {"type": "integer"},
                        "points": {"type": "array", "items": point2},
                        "outline_color": color_schema(), "outline_colors": {"type": "array", "items": color_schema()},
                        "fill_color": color_schema(), "thickness": {"type": "number"}}}},
                    "texts": {"type": "array", "items": {"type": "object", "properties": {
                        "timestamp": time_schema(), "position": point2, "text": {"type": "string"},
                        "font_size": {"type": "number"}, "text_color": color_schema(), "background_color": color_schema()}}}
                }
            }),
        ),
        (
            "foxglove.FrameTransform",
            json!({
                "type": "object",
                "properties": {"timestamp": time_schema(), "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
                    "translation": vec3_schema(), "rotation": quat_schema()}
            }),
        ),
        (
            "foxglove.SceneUpdate",
            json!({
                "type": "object",
                "properties": {"deletions": {"type": "array", "items": {"type": "object"}},
                    "entities": {"type": "array", "items": {"type": "object", "properties": {
                        "timestamp": time_schema(), "frame_id": {"type": "string"}, "id": {"type": "string"},
                        "lifetime": time_schema(), "frame_locked": {"type": "boolean"},
                        "arrows": {"type": "array", "items": {"type": "object", "properties": {
                            "pose": {"type": "object", "properties": {"position": vec3_schema(), "orientation": quat_schema()}},
                            "shaft_length": {"type": "number"}, "shaft_diameter": {"type": "number"},
                            "head_length": {"type": "number"}, "head_diameter": {"type": "number"}, "color": color_schema()}}}}}}}
            }),
        ),
        (
            "foxglove.CameraCalibration",
            json!({
                "type": "object",
                "properties": {"timestamp": time_schema(), "frame_id": {"type": "string"},
                    "width": {"type": "integer"}, "height": {"type": "integer"},
                    "distortion_model": {"type": "string"},
                    "D": {"type": "array", "items": {"type": "number"}},
                    "K": {"type": "array", "items": {"type": "number"}},
                    "R": {"type": "array", "items": {"type": "number"}},
                    "P": {"type": "array", "items": {"type": "number"}}}
            }),
        ),
        (
            "alfred_prep.Instruction",
            json!({
                "type": "object",
                "properties": {"t": {"type": "integer"}, "repeat_idx": {"type": "integer"},
                    "high_idx": {"type": "integer"}, "subgoal_type": {"type": "string"},
                    "instruction": {"type": "string"}, "next_instruction": {"type": "string"}},
                "required": ["t", "repeat_idx", "high_idx", "subgoal_type", "instruction", "next_instruction"]
            }),
        ),
        (
            "alfred_prep.GoalAngle",
            json!({
                "type": "object",
                "properties": {"t": {"type": "integer"}, "is_nav": {"type": "boolean"}, "rel_deg": {"type": "number"},
                    "goal_sin": {"type": "number"}, "goal_cos": {"type": "number"}, "goal_dist": {"type": "number"}}
            }),
        ),
    ]
}

/// `[x, y, z, w]` of a rotation by `angle` radians about axis 0, 1 or 2.
fn axis_quat(axis: usize, angle: f64) -> [f64; 4] {
    let mut q = [0.0, 0.0, 0.0, (angle / 2.0).cos()];
    q[axis] = (angle / 2.0).sin();
    q
}

/// The Hamilton product `a * b` (`[x, y, z, w]`): `b` applied first, in
/// `a`'s frame.
fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

fn stamp(t: usize) -> Value {
    let ns = t as u64 * STEP_NS;
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn rgba(c: [u8; 3]) -> Value {
    json!({"r": c[0] as f64 / 255.0, "g": c[1] as f64 / 255.0, "b": c[2] as f64 / 255.0, "a": 1.0})
}

/// What an episode's MCAP says about the episode: its metadata record and
/// the instructions shown on `/instruction`.
#[derive(Debug, Clone, Default)]
pub struct EpisodeInfo {
    /// `task_id`.
    pub task_id: String,
    /// Split folder.
    pub split: String,
    /// `scene.floor_plan`.
    pub floor_plan: String,
    /// ALFRED task type.
    pub task_type: String,
    /// The first annotation's goal statement (empty without annotations).
    pub task_desc: String,
    /// The first annotation's per-subgoal instructions, when it has one per
    /// subgoal (else empty).
    pub instructions: Vec<String>,
    /// Each subgoal's planner action (`GotoLocation`, ...).
    pub subgoal_types: Vec<String>,
}

/// What one step contributes to an episode's MCAP.
pub struct StepFrames {
    /// Step index.
    pub t: usize,
    /// The step's subgoal.
    pub high_idx: usize,
    /// Camera horizon in degrees (positive looks down).
    pub horizon: f64,
    /// Agent position (x, y, z) and heading in degrees.
    pub pose: ([f64; 3], f64),
    /// Goal angle in degrees (right positive) and distance, on navigation steps.
    pub goal: Option<(f64, f64)>,
    /// Per view: PNG bytes and detections.
    pub views: Vec<(Vec<u8>, Vec<Detection>)>,
}

/// Writes an episode's MCAP to `path` (through a temporary name).
pub struct EpisodeMcap {
    writer: mcap::Writer<BufWriter<std::fs::File>>,
    channels: BTreeMap<String, u16>,
    seq: u32,
    info: EpisodeInfo,
    last_subgoal: Option<usize>,
    path: std::path::PathBuf,
    tmp: std::path::PathBuf,
}

fn mcap_err(path: &Path, e: mcap::McapError) -> IoError {
    IoError::Other {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

impl EpisodeMcap {
    /// Creates the file, its schemas and channels and the metadata record.
    pub fn create(path: &Path, info: EpisodeInfo) -> Result<EpisodeMcap, IoError> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| IoError::file(dir, e))?;
        }
        let tmp = path.with_extension("mcap.tmp");
        let file = std::fs::File::create(&tmp).map_err(|e| IoError::file(&tmp, e))?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .library("alfred-prep")
            .compression_threads(0)
            .create(BufWriter::new(file))
            .map_err(|e| mcap_err(&tmp, e))?;
        let mut schema_ids = BTreeMap::new();
        for (name, schema) in schemas() {
            let id = writer
                .add_schema(name, "jsonschema", schema.to_string().as_bytes())
                .map_err(|e| mcap_err(&tmp, e))?;
            schema_ids.insert(name, id);
        }
        let mut channels = BTreeMap::new();
        let none = BTreeMap::new();
        let mut add =
            |topic: String, schema: &str, w: &mut mcap::Writer<_>| -> Result<(), IoError> {
                let id = w
                    .add_channel(schema_ids[schema], &topic, "json", &none)
                    .map_err(|e| mcap_err(&tmp, e))?;
                channels.insert(topic, id);
                Ok(())
            };
        for v in 0..8 {
            add(
                format!("/view_{v}/image"),
                "foxglove.CompressedImage",
                &mut writer,
            )?;
            add(
                format!("/view_{v}/boxes"),
                "foxglove.ImageAnnotations",
                &mut writer,
            )?;
            add(
                format!("/view_{v}/calibration"),
                "foxglove.CameraCalibration",
                &mut writer,
            )?;
        }
        add(
            "/instruction".into(),
            "alfred_prep.Instruction",
            &mut writer,
        )?;
        add("/tf".into(), "foxglove.FrameTransform", &mut writer)?;
        add("/goal".into(), "foxglove.SceneUpdate", &mut writer)?;
        add("/goal_angle".into(), "alfred_prep.GoalAngle", &mut writer)?;
        let metadata = mcap::records::Metadata {
            name: "episode".into(),
            metadata: BTreeMap::from([
                ("task_id".to_string(), info.task_id.clone()),
                ("split".to_string(), info.split.clone()),
                ("floor_plan".to_string(), info.floor_plan.clone()),
                ("task_type".to_string(), info.task_type.clone()),
                ("task_desc".to_string(), info.task_desc.clone()),
            ]),
        };
        writer
            .write_metadata(&metadata)
            .map_err(|e| mcap_err(&tmp, e))?;
        Ok(EpisodeMcap {
            writer,
            channels,
            seq: 0,
            info,
            last_subgoal: None,
            path: path.to_path_buf(),
            tmp,
        })
    }

    fn put(&mut self, topic: &str, t: usize, msg: &Value) -> Result<(), IoError> {
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[topic],
            sequence: self.seq,
            log_time: t as u64 * STEP_NS,
            publish_time: t as u64 * STEP_NS,
        };
        self.seq += 1;
        let data = serde_json::to_vec(msg).expect("JSON serialises");
        self.writer
            .write_to_known_channel(&header, &data)
            .map_err(|e| mcap_err(&self.tmp, e))
    }

    /// Writes one step.
    pub fn write_step(&mut self, s: &StepFrames) -> Result<(), IoError> {
        let ts = stamp(s.t);
        if self.last_subgoal != Some(s.high_idx) {
            self.last_subgoal = Some(s.high_idx);
            let text = |k: usize| self.info.instructions.get(k).cloned().unwrap_or_default();
            let msg = json!({"t": s.t, "repeat_idx": 0, "high_idx": s.high_idx,
                "subgoal_type": self.info.subgoal_types.get(s.high_idx).cloned().unwrap_or_default(),
                "instruction": text(s.high_idx), "next_instruction": text(s.high_idx + 1)});
            self.put("/instruction", s.t, &msg)?;
        }
        let (fx, c) = (crate::geometry::focal_px(), 150.0);
        for (v, (png, dets)) in s.views.iter().enumerate() {
            let img = json!({"timestamp": ts, "frame_id": format!("view_{v}"), "format": "png",
                "data": base64::engine::general_purpose::STANDARD.encode(png)});
            self.put(&format!("/view_{v}/image"), s.t, &img)?;
            let calibration = json!({"timestamp": ts, "frame_id": format!("view_{v}"),
                "width": 300, "height": 300, "distortion_model": "plumb_bob", "D": [0.0, 0.0, 0.0, 0.0, 0.0],
                "K": [fx, 0.0, c, 0.0, fx, c, 0.0, 0.0, 1.0],
                "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                "P": [fx, 0.0, c, 0.0, 0.0, fx, c, 0.0, 0.0, 0.0, 1.0, 0.0]});
            self.put(&format!("/view_{v}/calibration"), s.t, &calibration)?;
            let points: Vec<Value> = dets
                .iter()
                .map(|d| {
                    let (x1, y1, x2, y2) = (d.x1 as f64, d.y1 as f64, d.x2 as f64 + 1.0, d.y2 as f64 + 1.0);
                    let c = rgba(crate::render::proxy::class_color(&d.class));
                    json!({"timestamp": ts, "type": 2, "points": [{"x": x1, "y": y1}, {"x": x2, "y": y1}, {"x": x2, "y": y2}, {"x": x1, "y": y2}],
                        "outline_color": c, "outline_colors": [], "fill_color": {"r": 0, "g": 0, "b": 0, "a": 0}, "thickness": 2})
                })
                .collect();
            let texts: Vec<Value> = dets
                .iter()
                .map(|d| json!({"timestamp": ts, "position": {"x": d.x1 as f64, "y": d.y1 as f64}, "text": d.class, "font_size": 10,
                    "text_color": {"r": 1, "g": 1, "b": 1, "a": 1}, "background_color": {"r": 0, "g": 0, "b": 0, "a": 0.6}}))
                .collect();
            self.put(
                &format!("/view_{v}/boxes"),
                s.t,
                &json!({"circles": [], "points": points, "texts": texts}),
            )?;
        }
        let ([x, y, z], rot) = s.pose;
        // THOR is y-up with rotation clockwise from +z; Foxglove's world is
        // z-up: map (x, z) to the ground plane and yaw = -rotation about +z.
        let yaw = (90.0 - rot).to_radians();
        let q = json!({"x": 0.0, "y": 0.0, "z": (yaw / 2.0).sin(), "w": (yaw / 2.0).cos()});
        self.put(
            "/tf",
            s.t,
            &json!({"timestamp": ts, "parent_frame_id": "world", "child_frame_id": "agent",
            "translation": {"x": x, "y": z, "z": y}, "rotation": q}),
        )?;
        // Each view's camera in the agent frame (x ahead, y left, z up):
        // turned 45 degrees right per view, pitched down by the horizon, in
        // the optical convention (z ahead, x right, y down).
        for v in 0..s.views.len() {
            let q = quat_mul(
                quat_mul(
                    axis_quat(2, -(45.0 * v as f64).to_radians()),
                    axis_quat(1, s.horizon.to_radians()),
                ),
                [-0.5, 0.5, -0.5, 0.5],
            );
            self.put(
                "/tf",
                s.t,
                &json!({"timestamp": ts, "parent_frame_id": "agent", "child_frame_id": format!("view_{v}"),
                "translation": {"x": 0.0, "y": 0.0, "z": crate::geometry::CAMERA_Y_OFFSET},
                "rotation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}}),
            )?;
        }
        let (entities, angle) = match s.goal {
            Some((rel, dist)) => {
                let a = (-rel).to_radians();
                let arrow = json!({"pose": {"position": {"x": 0, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": (a / 2.0).sin(), "w": (a / 2.0).cos()}},
                    "shaft_length": dist.max(0.1), "shaft_diameter": 0.04, "head_length": 0.15, "head_diameter": 0.1, "color": {"r": 0.9, "g": 0.1, "b": 0.1, "a": 1}});
                (
                    vec![
                        json!({"timestamp": ts, "frame_id": "agent", "id": "goal", "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": true,
                            "metadata": [{"key": "goal_dist", "value": format!("{dist:.2}")}], "arrows": [arrow], "cubes": [], "spheres": [],
                            "cylinders": [], "lines": [], "triangles": [], "texts": [], "models": []}),
                    ],
                    json!({"t": s.t, "is_nav": true, "rel_deg": rel, "goal_sin": rel.to_radians().sin(), "goal_cos": rel.to_radians().cos(), "goal_dist": dist}),
                )
            }
            None => (
                vec![],
                json!({"t": s.t, "is_nav": false, "rel_deg": 0.0, "goal_sin": 0.0, "goal_cos": 0.0, "goal_dist": 0.0}),
            ),
        };
        self.put(
            "/goal",
            s.t,
            &json!({"deletions": [], "entities": entities}),
        )?;
        self.put("/goal_angle", s.t, &angle)
    }

    /// Finishes the file and moves it into place.
    pub fn finish(mut self) -> Result<(), IoError> {
        self.writer.finish().map_err(|e| mcap_err(&self.tmp, e))?;
        let mut inner = self.writer.into_inner();
        inner.flush().map_err(|e| IoError::file(&self.tmp, e))?;
        inner.rewind().ok();
        drop(inner);
        std::fs::rename(&self.tmp, &self.path).map_err(|e| IoError::file(&self.path, e))
    }
}
