//! Every message of the fixture's MCAP files against Foxglove's official
//! JSON Schemas (vendored under tests/foxglove/ with their licence), and the
//! episode metadata, instructions and camera calibrations a person opening
//! an episode needs.
//!
//! The validator covers the keywords those schemas use (type, properties,
//! required, items, minimum, maximum, const, oneOf, minItems, maxItems,
//! contentEncoding base64) and is stricter than JSON Schema in one way: a
//! property the schema does not name is an error (a misspelt field would
//! otherwise pass and be ignored by Foxglove).

mod common;

use std::collections::BTreeMap;

use base64::Engine;
use common::*;
use serde_json::Value;

fn type_ok(t: &str, v: &Value) -> bool {
    match t {
        "object" => v.is_object(),
        "array" => v.is_array(),
        "string" => v.is_string(),
        "boolean" => v.is_boolean(),
        "number" => v.is_number(),
        "integer" => v.is_i64() || v.is_u64() || v.as_f64().is_some_and(|x| x.fract() == 0.0),
        "null" => v.is_null(),
        _ => panic!("schema type {t} not handled"),
    }
}

/// The errors of `v` against `schema`, as `path: problem`.
fn validate(schema: &Value, v: &Value, path: &str, errors: &mut Vec<String>) {
    let Some(s) = schema.as_object() else { return };
    for key in s.keys() {
        assert!(
            matches!(
                key.as_str(),
                "type"
                    | "properties"
                    | "required"
                    | "items"
                    | "minimum"
                    | "maximum"
                    | "const"
                    | "oneOf"
                    | "minItems"
                    | "maxItems"
                    | "contentEncoding"
                    | "title"
                    | "description"
                    | "$comment"
                    | "$schema"
            ),
            "schema keyword {key} not handled"
        );
    }
    if let Some(t) = s.get("type").and_then(Value::as_str) {
        if !type_ok(t, v) {
            errors.push(format!("{path}: {v} is not of type {t}"));
            return;
        }
    }
    if let Some(c) = s.get("const") {
        if c != v && c.as_f64() != v.as_f64() {
            errors.push(format!("{path}: {v} is not {c}"));
        }
    }
    if let Some(options) = s.get("oneOf").and_then(Value::as_array) {
        let matching = options
            .iter()
            .filter(|o| {
                let mut e = Vec::new();
                validate(o, v, path, &mut e);
                e.is_empty()
            })
            .count();
        if matching != 1 {
            errors.push(format!("{path}: {v} matches {matching} of oneOf"));
        }
    }
    if let Some(x) = v.as_f64() {
        if s.get("minimum")
            .and_then(Value::as_f64)
            .is_some_and(|m| x < m)
        {
            errors.push(format!("{path}: {x} below minimum"));
        }
        if s.get("maximum")
            .and_then(Value::as_f64)
            .is_some_and(|m| x > m)
        {
            errors.push(format!("{path}: {x} above maximum"));
        }
    }
    if s.get("contentEncoding").and_then(Value::as_str) == Some("base64") {
        if let Some(text) = v.as_str() {
            if base64::engine::general_purpose::STANDARD
                .decode(text)
                .is_err()
            {
                errors.push(format!("{path}: not base64"));
            }
        }
    }
    if let Some(obj) = v.as_object() {
        let props = s.get("properties").and_then(Value::as_object);
        for r in s
            .get("required")
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
        {
            let r = r.as_str().unwrap();
            if !obj.contains_key(r) {
                errors.push(format!("{path}: '{r}' is a required property"));
            }
        }
        if let Some(props) = props {
            for (k, x) in obj {
                match props.get(k) {
                    Some(p) => validate(p, x, &format!("{path}/{k}"), errors),
                    None => errors.push(format!("{path}: '{k}' is not a property of the schema")),
                }
            }
        }
    }
    if let Some(a) = v.as_array() {
        let n = a.len() as u64;
        if s.get("minItems")
            .and_then(Value::as_u64)
            .is_some_and(|m| n < m)
        {
            errors.push(format!("{path}: {n} items, fewer than minItems"));
        }
        if s.get("maxItems")
            .and_then(Value::as_u64)
            .is_some_and(|m| n > m)
        {
            errors.push(format!("{path}: {n} items, more than maxItems"));
        }
        if let Some(items) = s.get("items") {
            for (i, x) in a.iter().enumerate() {
                validate(items, x, &format!("{path}/{i}"), errors);
            }
        }
    }
}

fn official(name: &str) -> Value {
    let file = name.trim_start_matches("foxglove.");
    let text = std::fs::read_to_string(root().join(format!("tests/foxglove/{file}.json")))
        .unwrap_or_else(|_| panic!("no vendored schema for {name}"));
    let v: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["title"], name);
    v
}

#[test]
fn the_validator_catches_what_foxglove_rejects() {
    let s = official("foxglove.SceneUpdate");
    let mut e = Vec::new();
    let entity = serde_json::json!({"deletions": [], "entities": [{"timestamp": {"sec": 0, "nsec": 0},
        "frame_id": "agent", "id": "goal", "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": true, "arrows": []}]});
    validate(&s, &entity, "", &mut e);
    assert!(
        e.iter()
            .any(|x| x == "/entities/0: 'metadata' is a required property"),
        "{e:?}"
    );
    let mut e = Vec::new();
    let img = serde_json::json!({"timestamp": {"sec": 0, "nsec": 2_000_000_000u64}, "frame_id": "v",
        "data": "not base64!", "format": "png", "extra": 1});
    validate(&official("foxglove.CompressedImage"), &img, "", &mut e);
    assert_eq!(e.len(), 3, "{e:?}");
}

#[test]
fn every_mcap_message_meets_the_official_foxglove_schemas() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path();
    let (code, _, err) = run(&[
        "panoramas",
        "-q",
        "--out",
        out.to_str().unwrap(),
        "--frames",
        "mcap",
    ]);
    assert_eq!(code, 0, "{err}");
    let mut files = Vec::new();
    for split in ["valid_seen", "valid_unseen"] {
        for e in std::fs::read_dir(out.join("frames").join(split)).unwrap() {
            files.push(e.unwrap().path());
        }
    }
    files.sort();
    assert_eq!(files.len(), 3);
    let schemas: BTreeMap<&str, Value> = [
        "foxglove.CompressedImage",
        "foxglove.ImageAnnotations",
        "foxglove.FrameTransform",
        "foxglove.SceneUpdate",
        "foxglove.CameraCalibration",
    ]
    .into_iter()
    .map(|n| (n, official(n)))
    .collect();
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for f in &files {
        let bytes = std::fs::read(f).unwrap();
        let mut errors = Vec::new();
        let mut instructions = Vec::new();
        let mut frames = std::collections::BTreeSet::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            let schema = m.channel.schema.as_ref().unwrap();
            assert_eq!(schema.encoding, "jsonschema");
            assert_eq!(m.channel.message_encoding, "json");
            let v: Value = serde_json::from_slice(&m.data).unwrap();
            let against = match schemas.get(schema.name.as_str()) {
                Some(s) => s.clone(),
                // Our own message types: against the schema in the file.
                None => serde_json::from_slice(&schema.data).unwrap(),
            };
            let before = errors.len();
            validate(&against, &v, &m.channel.topic, &mut errors);
            if errors.len() > before + 20 {
                break;
            }
            *counts.entry(schema.name.clone()).or_default() += 1;
            match m.channel.topic.as_str() {
                "/instruction" => instructions.push(v),
                "/tf" => {
                    frames.insert(v["child_frame_id"].as_str().unwrap().to_string());
                }
                _ => {}
            }
        }
        assert!(
            errors.is_empty(),
            "{}: {} errors, first: {:?}",
            f.display(),
            errors.len(),
            &errors[..errors.len().min(10)]
        );
        // The camera frames of the calibrations are in the transform tree.
        assert_eq!(frames.len(), 9, "{frames:?}");
        // One instruction per subgoal that has navigation steps, changing
        // at subgoal boundaries.
        assert!(!instructions.is_empty());
        let his: Vec<i64> = instructions
            .iter()
            .map(|i| i["high_idx"].as_i64().unwrap())
            .collect();
        assert!(his.windows(2).all(|w| w[0] < w[1]), "{his:?}");
        assert!(instructions
            .iter()
            .all(|i| !i["instruction"].as_str().unwrap().is_empty()));
        // The episode metadata record.
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert_eq!(summary.metadata_indexes.len(), 1);
        let idx = &summary.metadata_indexes[0];
        assert_eq!(idx.name, "episode");
        let meta = mcap::read::metadata(&bytes, idx).unwrap();
        let keys: Vec<&str> = meta.metadata.keys().map(String::as_str).collect();
        assert_eq!(
            keys,
            ["floor_plan", "split", "task_desc", "task_id", "task_type"]
        );
        assert!(f.to_string_lossy().contains(&meta.metadata["split"]));
        assert!(!meta.metadata["task_desc"].is_empty());
    }
    for n in schemas.keys() {
        assert!(
            counts.get(*n).copied().unwrap_or(0) > 0,
            "no {n} message: {counts:?}"
        );
    }
}
