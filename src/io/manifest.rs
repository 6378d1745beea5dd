//! `OUT/manifest.json`: one entry per stage that wrote into `OUT`. A stage
//! rewrites only its own entry; run details (arguments, times, hashes) live
//! here and never inside the data files.

use std::path::Path;

use serde_json::{Map, Value};

use super::IoError;

/// The manifest's file name under `OUT`.
pub const MANIFEST: &str = "manifest.json";

/// Replaces the entry of `stage` in `OUT/manifest.json`, keeping the others.
/// A manifest that is not a JSON object is replaced (and said so on stderr).
pub fn update_stage(out: &Path, stage: &str, entry: Value) -> Result<(), IoError> {
    let path = out.join(MANIFEST);
    let mut root = match std::fs::read(&path) {
        Ok(bytes) => match serde_json::from_slice::<Value>(&bytes) {
            Ok(Value::Object(m)) => m,
            _ => {
                eprintln!(
                    "alfred-prep: {}: not a JSON object, starting a new manifest",
                    path.display()
                );
                Map::new()
            }
        },
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Map::new(),
        Err(e) => return Err(IoError::file(&path, e)),
    };
    root.insert("tool".into(), Value::String("alfred-prep".into()));
    root.insert(
        "version".into(),
        Value::String(env!("CARGO_PKG_VERSION").into()),
    );
    let stages = root
        .entry("stages")
        .or_insert_with(|| Value::Object(Map::new()));
    if !stages.is_object() {
        *stages = Value::Object(Map::new());
    }
    stages
        .as_object_mut()
        .expect("stages is an object")
        .insert(stage.to_string(), entry);
    let mut text = serde_json::to_vec_pretty(&Value::Object(root)).expect("JSON serialises");
    text.push(b'\n');
    let tmp = out.join(super::outdir::STATE_DIR).join("tmp");
    super::write_atomic_in(&path, &text, Some(&tmp))
}

/// Reads `OUT/manifest.json` (for tests and for later stages).
pub fn read(out: &Path) -> Result<Value, IoError> {
    let path = out.join(MANIFEST);
    let bytes = std::fs::read(&path).map_err(|e| IoError::file(&path, e))?;
    serde_json::from_slice(&bytes).map_err(|e| IoError::Other {
        path,
        message: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_keep_each_others_entries() {
        let d = tempfile::tempdir().unwrap();
        update_stage(d.path(), "labels", serde_json::json!({"rows": 1})).unwrap();
        update_stage(d.path(), "panoramas", serde_json::json!({"rows": 2})).unwrap();
        update_stage(d.path(), "labels", serde_json::json!({"rows": 3})).unwrap();
        let m = read(d.path()).unwrap();
        assert_eq!(m["stages"]["labels"]["rows"], 3);
        assert_eq!(m["stages"]["panoramas"]["rows"], 2);
    }
}
