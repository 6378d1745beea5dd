//! Per-episode MCAP files for Foxglove (SPEC section 6): the eight views as
//! `foxglove.CompressedImage` (PNG), their boxes as
//! `foxglove.ImageAnnotations`, the agent pose as `foxglove.FrameTransform`,
//! the goal direction as a `foxglove.SceneUpdate` arrow and the goal angle
//! as a plottable message. JSON encoding with `jsonschema` schemas; log
//! times from the step index at ALFRED's 5 fps, so the bytes depend only on
//! the data.

use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use base64::Engine;
use serde_json::{json, Value};

use super::IoError;
use crate::detect::Detection;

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
            "alfred_prep.GoalAngle",
            json!({
                "type": "object",
                "properties": {"t": {"type": "integer"}, "is_nav": {"type": "boolean"}, "rel_deg": {"type": "number"},
                    "goal_sin": {"type": "number"}, "goal_cos": {"type": "number"}, "goal_dist": {"type": "number"}}
            }),
        ),
    ]
}

fn stamp(t: usize) -> Value {
    let ns = t as u64 * STEP_NS;
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn rgba(c: [u8; 3]) -> Value {
    json!({"r": c[0] as f64 / 255.0, "g": c[1] as f64 / 255.0, "b": c[2] as f64 / 255.0, "a": 1.0})
}

/// What one step contributes to an episode's MCAP.
pub struct StepFrames {
    /// Step index.
    pub t: usize,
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
    /// Creates the file and its schemas and channels.
    pub fn create(path: &Path) -> Result<EpisodeMcap, IoError> {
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
        }
        add("/tf".into(), "foxglove.FrameTransform", &mut writer)?;
        add("/goal".into(), "foxglove.SceneUpdate", &mut writer)?;
        add("/goal_angle".into(), "alfred_prep.GoalAngle", &mut writer)?;
        Ok(EpisodeMcap {
            writer,
            channels,
            seq: 0,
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
        for (v, (png, dets)) in s.views.iter().enumerate() {
            let img = json!({"timestamp": ts, "frame_id": format!("view_{v}"), "format": "png",
                "data": base64::engine::general_purpose::STANDARD.encode(png)});
            self.put(&format!("/view_{v}/image"), s.t, &img)?;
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
        let (entities, angle) = match s.goal {
            Some((rel, dist)) => {
                let a = (-rel).to_radians();
                let arrow = json!({"pose": {"position": {"x": 0, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": (a / 2.0).sin(), "w": (a / 2.0).cos()}},
                    "shaft_length": dist.max(0.1), "shaft_diameter": 0.04, "head_length": 0.15, "head_diameter": 0.1, "color": {"r": 0.9, "g": 0.1, "b": 0.1, "a": 1}});
                (
                    vec![
                        json!({"timestamp": ts, "frame_id": "agent", "id": "goal", "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": true, "arrows": [arrow]}),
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
