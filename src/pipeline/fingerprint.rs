//! What a stage run depends on: fingerprints (the serialised config, the
//! `out`, the input digests and the build), and the checks that the N
//! shard records of a stage can be merged.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::bail;
use serde_json::{json, Value};

use crate::pipeline::lock::Mode;
use crate::pipeline::plan::{Pipeline, StageSpec};
use crate::pipeline::shard::Shard;
use crate::pipeline::stage::Stage;
use crate::pipeline::state::{fingerprint, input_digest, record_path, tool_id, Record};

/// Fingerprints of the stages, per mode, computed on demand.
pub struct Fingerprints<'a> {
    pipeline: &'a Pipeline,
    digests: HashMap<PathBuf, String>,
    /// Per (stage, mode): the fingerprint and what it covers.
    memo: HashMap<(usize, Mode), (String, Value)>,
}

impl<'a> Fingerprints<'a> {
    pub fn new(pipeline: &'a Pipeline) -> Self {
        Fingerprints {
            pipeline,
            digests: HashMap::new(),
            memo: HashMap::new(),
        }
    }

    /// The latest earlier stage whose outputs hold `path`.
    fn producer(&self, idx: usize, path: &Path) -> Option<usize> {
        (0..idx).rev().find(|&j| {
            self.pipeline.stages[j]
                .stage
                .outputs()
                .iter()
                .any(|o| path.starts_with(o))
        })
    }

    /// What the fingerprint of stage `idx` in `mode` covers.
    fn inputs_json(&mut self, idx: usize, mode: Mode) -> anyhow::Result<Value> {
        let spec = &self.pipeline.stages[idx];
        let mut inputs = serde_json::Map::new();
        for (flag, path) in spec.stage.inputs() {
            let path = path.to_path_buf();
            let digest = match self.producer(idx, &path) {
                Some(j) => format!(
                    "stage:{}:{}",
                    self.pipeline.stages[j].name,
                    self.get(j, mode)?
                ),
                None => match self.digests.get(&path) {
                    Some(d) => d.clone(),
                    None => {
                        let d = input_digest(&path)?;
                        self.digests.insert(path.clone(), d.clone());
                        d
                    }
                },
            };
            inputs.insert(
                format!("{} {}", flag.trim_start_matches('-'), path.display()),
                Value::String(digest),
            );
        }
        let shard = match mode {
            Mode::Shard(s) if spec.stage.shardable() => Some(s.to_string()),
            _ => None,
        };
        Ok(json!({
            "tool": tool_id(),
            "stage": spec.name,
            "run": spec.stage.command(),
            "config": spec.stage.config()?,
            "out": spec.stage.out(),
            "shard": shard,
            "inputs": inputs,
        }))
    }

    /// The fingerprint of stage `idx` in `mode`; for a merged episode stage,
    /// the hash of its shard records' fingerprints.
    fn get(&mut self, idx: usize, mode: Mode) -> anyhow::Result<String> {
        Ok(self.get_with_inputs(idx, mode)?.0)
    }

    /// The fingerprint and the JSON it is the hash of (computed once).
    pub fn get_with_inputs(&mut self, idx: usize, mode: Mode) -> anyhow::Result<(String, Value)> {
        if let Some(f) = self.memo.get(&(idx, mode)) {
            return Ok(f.clone());
        }
        let spec = &self.pipeline.stages[idx];
        let covered = match mode {
            Mode::Merge(n) if spec.stage.shardable() => {
                let shards = shard_records(self.pipeline, spec, n)?;
                json!({
                    "merge": n,
                    "shards": shards.iter().map(|r| r.fingerprint.clone()).collect::<Vec<_>>(),
                })
            }
            _ => self.inputs_json(idx, mode)?,
        };
        let entry = (fingerprint(&covered), covered);
        self.memo.insert((idx, mode), entry.clone());
        Ok(entry)
    }
}

/// The N shard records of an episode stage, each complete and intact.
pub fn shard_records(
    pipeline: &Pipeline,
    spec: &StageSpec,
    n: usize,
) -> anyhow::Result<Vec<Record>> {
    let mut recs = Vec::new();
    let mut problems = Vec::new();
    let now: Vec<String> = spec
        .stage
        .inputs()
        .iter()
        .map(|(_, p)| p.display().to_string())
        .collect();
    let config = without_inputs(&spec.stage.config()?, &now);
    for i in 0..n {
        let sh = Shard { index: i, count: n };
        let path = record_path(&pipeline.out, &spec.name, Some(&sh.suffix()));
        let Some(rec) = Record::load(&path) else {
            problems.push(format!("shard {sh}: not run or not finished"));
            continue;
        };
        let same_flags = rec
            .inputs_json
            .get("config")
            .is_some_and(|c| without_inputs(c, &recorded_input_paths(&rec)) == config)
            && rec.inputs_json.get("out") == Some(&json!(spec.stage.out()));
        if !same_flags {
            problems.push(format!("shard {sh}: made with other flags"));
            continue;
        }
        if rec.inputs_json.get("tool").and_then(Value::as_str) != Some(tool_id()) {
            problems.push(format!("shard {sh}: made by another build of alfred-prep"));
            continue;
        }
        // Only the outputs are checked here: the fingerprint itself was
        // checked by the shard's own run.
        if let Some(why) = rec.stale_because(&rec.fingerprint.clone()) {
            problems.push(format!("shard {sh}: {why}"));
            continue;
        }
        recs.push(rec);
    }
    if problems.is_empty() {
        let differ = differing_inputs(&recs, &current_inputs(spec.stage.as_ref()));
        if !differ.is_empty() {
            bail!(
                "cannot merge stage '{}' from {n} shards: {}",
                spec.name,
                differ.join("\n  "),
            );
        }
    }
    if !problems.is_empty() {
        bail!(
            "cannot merge stage '{}' from {n} shards:\n  {}\n  run `alfred-prep run {} --shard I/{n}` for each missing I, then merge again",
            spec.name,
            problems.join("\n  "),
            pipeline.file.display(),
        );
    }
    Ok(recs)
}

/// The digests of a stage's input flags as they are now, keyed by flag.
fn current_inputs(stage: &dyn Stage) -> Inputs {
    let mut v = Vec::new();
    for (flag, p) in stage.inputs() {
        if let Ok(d) = input_digest(p) {
            v.push((flag.trim_start_matches('-').to_string(), d));
        }
    }
    v
}

/// Input flags with the digests of what they named.
type Inputs = Vec<(String, String)>;

/// The external inputs a shard record read (its input flags' digests, not
/// their paths, which may differ between machines; inputs made by an
/// earlier stage of the shard are covered by that stage's own record).
fn external_inputs(rec: &Record) -> Inputs {
    let mut v: Inputs = rec
        .inputs_json
        .get("inputs")
        .and_then(Value::as_object)
        .map(|m| {
            m.iter()
                .filter_map(|(k, d)| {
                    let d = d.as_str()?;
                    let key = k.split_once(' ').map_or(k.as_str(), |(key, _)| key);
                    (!d.starts_with("stage:")).then(|| (key.to_string(), d.to_string()))
                })
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// When the shards did not all read the same inputs (a file of `--data`
/// added, removed or changed between shard runs, or shards run on copies
/// that differ), the lines that say so: one per group of shards that read
/// the same inputs, and which group the inputs are now (`now`: the
/// digests of the stage's input flags as they are at the merge).
fn differing_inputs(recs: &[Record], now: &Inputs) -> Vec<String> {
    let mut groups: Vec<(Inputs, Vec<String>)> = Vec::new();
    for r in recs {
        let inputs = external_inputs(r);
        let shard = r
            .inputs_json
            .get("shard")
            .and_then(Value::as_str)
            .unwrap_or("?")
            .to_string();
        match groups.iter_mut().find(|(i, _)| *i == inputs) {
            Some((_, shards)) => shards.push(shard),
            None => groups.push((inputs, vec![shard])),
        }
    }
    if groups.len() < 2 {
        return Vec::new();
    }
    let mut keys: Vec<&str> = groups
        .iter()
        .flat_map(|(i, _)| i.iter())
        .filter(|x| !groups.iter().all(|(i, _)| i.contains(x)))
        .map(|(k, _)| k.as_str())
        .collect();
    keys.sort();
    keys.dedup();
    let mut lines = vec![format!(
        "the shards did not read the same --{} (files added, removed or changed between \
         shard runs, or copies whose sizes or modification times differ); merging would \
         double some episodes and lose others:",
        keys.join(", --")
    )];
    for (g, (inputs, shards)) in groups.iter().enumerate() {
        let current = inputs
            .iter()
            .filter(|(k, _)| keys.contains(&k.as_str()))
            .all(|x| now.contains(x));
        lines.push(format!(
            "shard{} {}: version {}{}",
            if shards.len() > 1 { "s" } else { "" },
            shards.join(", "),
            g + 1,
            if current {
                " (the inputs as they are now)"
            } else {
                ""
            },
        ));
    }
    lines.push(
        "rerun the shards that read an old version (a shard whose inputs changed reruns by \
         itself), then merge again"
            .into(),
    );
    lines
}

/// The input paths a shard record's fingerprint names (its `inputs` keys
/// are `flag path`).
fn recorded_input_paths(rec: &Record) -> Vec<String> {
    rec.inputs_json
        .get("inputs")
        .and_then(Value::as_object)
        .map(|m| {
            m.keys()
                .filter_map(|k| k.split_once(' ').map(|(_, p)| p.to_string()))
                .collect()
        })
        .unwrap_or_default()
}

/// A config with the input `paths` blanked: shards run on different
/// machines may read the same inputs under other paths.
fn without_inputs(config: &Value, paths: &[String]) -> Value {
    fn blank(v: &Value, paths: &[String]) -> Value {
        match v {
            Value::String(s) if paths.contains(s) => Value::String("<input>".into()),
            Value::Array(a) => Value::Array(a.iter().map(|x| blank(x, paths)).collect()),
            Value::Object(o) => Value::Object(
                o.iter()
                    .map(|(k, x)| (k.clone(), blank(x, paths)))
                    .collect(),
            ),
            other => other.clone(),
        }
    }
    blank(config, paths)
}
