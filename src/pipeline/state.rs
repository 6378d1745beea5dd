//! Fingerprints and stage records under `${out}/.state/`: what a stage read
//! (its arguments, the tool, digests of its inputs) and what it wrote, so a
//! rerun can skip a stage whose fingerprint matches and whose outputs are
//! still the ones it wrote.

use std::io::Read;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::io::outdir::STATE_DIR;
use crate::io::parquet::hex;
use crate::io::{write_atomic_in, IoError};

/// One file a stage wrote.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct WrittenFile {
    /// Absolute path.
    pub path: String,
    /// Size in bytes.
    pub size: u64,
    /// Modification time (ns since the epoch) right after the stage.
    pub mtime_ns: u128,
    /// sha256 of the bytes.
    pub sha256: String,
}

/// What a completed stage run (or shard, or merge) leaves in `.state/`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Record {
    /// sha256 of [`Record::inputs_json`].
    pub fingerprint: String,
    /// What the fingerprint covers: tool, command, flags, shard, inputs.
    pub inputs_json: serde_json::Value,
    /// Files written.
    pub outputs: Vec<WrittenFile>,
    /// The stage's exit code (0 or 3), replayed when it is skipped.
    pub exit_code: u8,
    /// Episodes (or lines) read, written, rejected.
    pub counts: [u64; 3],
    /// The one-line summary the stage printed.
    pub summary: String,
    /// The stage's manifest entry (a shard's, kept for the merge).
    pub entry: serde_json::Value,
}

/// `${out}/.state/<stage>.json` (or `.shard-…`, `.merged-N`).
pub fn record_path(out: &Path, stage: &str, qualifier: Option<&str>) -> PathBuf {
    let name = match qualifier {
        Some(q) => format!("{stage}.{q}.json"),
        None => format!("{stage}.json"),
    };
    out.join(STATE_DIR).join("stages").join(name)
}

impl Record {
    /// Reads a record; `None` when absent or unreadable (then the stage runs).
    pub fn load(path: &Path) -> Option<Record> {
        let bytes = std::fs::read(path).ok()?;
        serde_json::from_slice(&bytes).ok()
    }

    /// Writes the record atomically.
    pub fn save(&self, out: &Path, path: &Path) -> Result<(), IoError> {
        let mut text = serde_json::to_vec_pretty(self).expect("a record serialises");
        text.push(b'\n');
        write_atomic_in(path, &text, Some(&out.join(STATE_DIR).join("tmp")))
    }

    /// Why the record cannot be reused, or `None` when it can: the
    /// fingerprint matches and every output is still the file written.
    pub fn stale_because(&self, fingerprint: &str) -> Option<String> {
        if self.fingerprint != fingerprint {
            return Some("inputs, flags or tool changed".into());
        }
        for f in &self.outputs {
            match file_stamp(Path::new(&f.path)) {
                Some((size, mtime)) if size == f.size && mtime == f.mtime_ns => {}
                Some(_) => return Some(format!("{} changed since it was written", f.path)),
                None => return Some(format!("{} is missing", f.path)),
            }
        }
        None
    }
}

/// Size and modification time of a file.
pub fn file_stamp(p: &Path) -> Option<(u64, u128)> {
    let m = std::fs::metadata(p).ok()?;
    if !m.is_file() {
        return None;
    }
    let mtime = m
        .modified()
        .ok()?
        .duration_since(std::time::UNIX_EPOCH)
        .ok()?
        .as_nanos();
    Some((m.len(), mtime))
}

/// sha256 of a file's bytes.
pub fn sha256_file(p: &Path) -> Result<String, IoError> {
    let mut f = std::fs::File::open(p).map_err(|e| IoError::file(p, e))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf).map_err(|e| IoError::file(p, e))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex(&h.finalize()))
}

/// Describes a written file (hashing it unless `sha256` is known).
pub fn written(p: &Path, sha256: Option<String>) -> Result<WrittenFile, IoError> {
    let (size, mtime_ns) = file_stamp(p).ok_or_else(|| IoError::Other {
        path: p.into(),
        message: "expected output is missing".into(),
    })?;
    let sha256 = match sha256 {
        Some(s) => s,
        None => sha256_file(p)?,
    };
    Ok(WrittenFile {
        path: p.display().to_string(),
        size,
        mtime_ns,
        sha256,
    })
}

/// A digest of an input that no earlier stage wrote: a file's sha256, or for
/// a folder the sorted list of its files with size and modification time
/// (re-hashing a 1.3 GB json_2.1.0 tree on every run would cost more than
/// most stages; a changed file changes its size or mtime).
pub fn input_digest(p: &Path) -> Result<String, IoError> {
    let m = match std::fs::metadata(p) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok("missing".into()),
        Err(e) => return Err(IoError::file(p, e)),
    };
    if m.is_file() {
        return Ok(format!("file:{}", sha256_file(p)?));
    }
    let mut h = Sha256::new();
    for rel in crate::io::outdir::input_files(p)? {
        if rel.starts_with(".state/") {
            continue;
        }
        let (size, mtime) = file_stamp(&p.join(&rel)).unwrap_or((0, 0));
        h.update(format!("{rel}\t{size}\t{mtime}\n").as_bytes());
    }
    Ok(format!("tree:{}", hex(&h.finalize())))
}

/// The running tool: its version and a digest of the sources it was built
/// from (build.rs), so a changed build redoes the stages it might compute
/// differently, while the same sources agree on every machine of a sharded
/// run.
pub fn tool_id() -> &'static str {
    concat!(
        "alfred-prep ",
        env!("CARGO_PKG_VERSION"),
        " src:",
        env!("ALFRED_PREP_SOURCE_DIGEST")
    )
}

/// The fingerprint of what a stage run depends on.
pub fn fingerprint(what: &serde_json::Value) -> String {
    hex(&Sha256::digest(
        serde_json::to_vec(what).expect("JSON serialises"),
    ))
}

/// Merges shard manifest entries: counts add up, error and output lists
/// concatenate in shard order, the arguments are the first shard's without
/// the shard.
pub fn merge_entries(entries: &[serde_json::Value], shards: usize) -> serde_json::Value {
    use serde_json::Value;
    fn add(a: &mut Value, b: &Value) {
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                for (k, v) in y {
                    match x.get_mut(k) {
                        Some(slot) => add(slot, v),
                        None => {
                            x.insert(k.clone(), v.clone());
                        }
                    }
                }
            }
            (Value::Array(x), Value::Array(y)) => x.extend(y.iter().cloned()),
            (a @ Value::Number(_), Value::Number(y)) => {
                let x = a.as_f64().unwrap_or(0.0) + y.as_f64().unwrap_or(0.0);
                *a = match (a.as_u64(), y.as_u64()) {
                    (Some(p), Some(q)) => Value::from(p + q),
                    _ => Value::from(x),
                };
            }
            _ => {}
        }
    }
    let mut out = Value::Object(Default::default());
    let mut args = None;
    for e in entries {
        let mut e = e.clone();
        if let Some(a) = e.as_object_mut().and_then(|o| o.remove("arguments")) {
            args.get_or_insert(a);
        }
        add(&mut out, &e);
    }
    if let Value::Object(o) = &mut out {
        if let Some(mut a) = args {
            if let Some(m) = a.as_object_mut() {
                m.remove("shard");
                m.remove("jobs");
            }
            o.insert("arguments".into(), a);
        }
        o.insert("shards".into(), Value::from(shards));
        o.insert("version".into(), Value::from(env!("CARGO_PKG_VERSION")));
        if let (Some(v), Some(s)) = (
            o.get("views").and_then(Value::as_f64),
            o.get("seconds").and_then(Value::as_f64),
        ) {
            o.insert("views_per_second".into(), Value::from(v / s.max(1e-9)));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn merged_entries_add_up() {
        let a = json!({"version": "x", "arguments": {"data": "d", "shard": "0/2", "jobs": 2},
            "seconds": 1.5, "views": 10, "counts": {"read": 2, "rejected": {"bad_field": 1}, "errors": [1]},
            "outputs": ["a"]});
        let b = json!({"version": "x", "arguments": {"data": "d", "shard": "1/2", "jobs": 2},
            "seconds": 0.5, "views": 6, "counts": {"read": 3, "rejected": {"bad_field": 2, "invalid_json": 1}, "errors": [2]},
            "outputs": ["b"]});
        let m = merge_entries(&[a, b], 2);
        assert_eq!(m["arguments"], json!({"data": "d"}));
        assert_eq!(m["counts"]["read"], 5);
        assert_eq!(
            m["counts"]["rejected"],
            json!({"bad_field": 3, "invalid_json": 1})
        );
        assert_eq!(m["counts"]["errors"], json!([1, 2]));
        assert_eq!(m["outputs"], json!(["a", "b"]));
        assert_eq!(m["views"], 16);
        assert_eq!(m["shards"], 2);
        assert_eq!(m["views_per_second"], 8.0);
    }

    #[test]
    fn records_go_stale_when_outputs_change() {
        let d = tempfile::tempdir().unwrap();
        let f = d.path().join("x.parquet");
        std::fs::write(&f, b"abc").unwrap();
        let rec = Record {
            fingerprint: "fp".into(),
            inputs_json: json!({}),
            outputs: vec![written(&f, None).unwrap()],
            exit_code: 0,
            counts: [1, 1, 0],
            summary: String::new(),
            entry: json!({}),
        };
        assert_eq!(
            rec.outputs[0].sha256,
            crate::io::parquet::sha256_hex(b"abc")
        );
        let p = record_path(d.path(), "labels", None);
        rec.save(d.path(), &p).unwrap();
        let back = Record::load(&p).unwrap();
        assert_eq!(back.stale_because("fp"), None);
        assert!(back.stale_because("other").is_some());
        std::fs::write(&f, b"abcd").unwrap();
        assert!(back.stale_because("fp").unwrap().contains("changed"));
        std::fs::remove_file(&f).unwrap();
        assert!(back.stale_because("fp").unwrap().contains("missing"));
    }

    #[test]
    fn folder_digest_sees_changes() {
        let d = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(d.path().join("a")).unwrap();
        std::fs::write(d.path().join("a/x.json"), b"1").unwrap();
        let one = input_digest(d.path()).unwrap();
        assert_eq!(one, input_digest(d.path()).unwrap());
        std::fs::write(d.path().join("a/y.json"), b"2").unwrap();
        assert_ne!(one, input_digest(d.path()).unwrap());
        assert_eq!(input_digest(&d.path().join("nope")).unwrap(), "missing");
    }
}
