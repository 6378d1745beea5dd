//! The dataset card: `OUT/README.md` (a Hugging Face dataset card: YAML
//! `configs`, one per table, so `datasets.load_dataset(OUT)` reads the
//! training table and `load_dataset(OUT, "steps")` any other) and
//! `OUT/info.json` (schema and tool version, rows per table and split, the
//! class vocabulary, token statistics for normalisation). Both are made
//! from the tables under `OUT` as they are after a stage commits, so they
//! always describe what is there; both are deterministic (no paths, times
//! or thread counts) and listed in the manifest under `dataset_card`.
//! Neither is written over a file of that name that alfred-prep did not
//! write.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use arrow::array::{Array, AsArray};
use arrow::datatypes::Float32Type;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ProjectionMask;
use serde_json::{json, Value};

use crate::io::outdir::claim_file;
use crate::io::{manifest, IoError};

/// The tables a card describes, in the order it lists them, and what each is.
const TABLES: [(&str, &str); 5] = [
    (
        "examples",
        "one row per (navigation step, annotation with subgoal rows): the instructions L_k and \
         L_k+1, the goal angle (sin, cos, distance) and the step's spatial tokens as tensors \
         (`token_vec` [N, 5], `token_class_id` [N], `token_view` [N]). Train on this table.",
    ),
    (
        "steps",
        "one row per expert low action: the pose before it, the goal angle of navigation steps, \
         the held object, and (with panoramas) the spatial tokens.",
    ),
    (
        "subgoals",
        "one row per (episode, annotation, subgoal): the granular instructions and the step span.",
    ),
    (
        "episodes",
        "one row per episode read, with its status (`ok`, or why it was skipped or rejected).",
    ),
    (
        "panoramas",
        "one row per (navigation step, view): the eight views 45 degrees apart and their \
         detections.",
    ),
];

/// The card's two files.
pub const FILES: [&str; 2] = ["README.md", "info.json"];

fn parquet_files(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
}

/// Running sums of the token vector components.
#[derive(Default)]
struct Moments {
    n: u64,
    sum: [f64; 5],
    sq: [f64; 5],
}

impl Moments {
    fn json(&self) -> Value {
        let n = self.n.max(1) as f64;
        let mean: Vec<f64> = self.sum.iter().map(|s| s / n).collect();
        let std: Vec<f64> = self
            .sq
            .iter()
            .zip(&mean)
            .map(|(q, m)| (q / n - m * m).max(0.0).sqrt())
            .collect();
        json!({"tokens": self.n, "mean": mean, "std": std})
    }
}

/// What one table holds: rows per split, columns, and (for `steps`) the
/// token moments per split (the same for a sharded and a whole run).
struct TableInfo {
    rows: BTreeMap<String, u64>,
    /// Per ALFRED split, the files (relative to `OUT`) that hold its rows.
    files: BTreeMap<String, Vec<String>>,
    /// Some file holds rows of two splits (a table an older alfred-prep
    /// wrote): the card cannot map splits to files.
    mixed: bool,
    columns: Vec<String>,
    moments: BTreeMap<String, Moments>,
}

/// The value under `key`, a default one inserted first if there is none:
/// looked up by the borrowed key, so a row makes no key string (as
/// `BTreeMap::entry` would).
fn entry<'m, V: Default>(map: &'m mut BTreeMap<String, V>, key: &str) -> &'m mut V {
    if !map.contains_key(key) {
        map.insert(key.to_string(), V::default());
    }
    map.get_mut(key).expect("inserted above")
}

fn table_info(dir: &Path, with_moments: bool) -> Result<Option<TableInfo>, IoError> {
    let files = parquet_files(dir);
    if files.is_empty() {
        return Ok(None);
    }
    let table = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut info = TableInfo {
        rows: BTreeMap::new(),
        files: BTreeMap::new(),
        mixed: false,
        columns: Vec::new(),
        moments: BTreeMap::new(),
    };
    for path in &files {
        let f = std::fs::File::open(path).map_err(|e| IoError::file(path, e))?;
        let b =
            ParquetRecordBatchReaderBuilder::try_new(f).map_err(|e| IoError::parquet(path, e))?;
        let schema = b.schema().clone();
        info.columns = schema.fields().iter().map(|f| f.name().clone()).collect();
        let wanted: Vec<usize> = ["split", "token_vec"]
            .iter()
            .filter(|c| with_moments || **c == "split")
            .filter_map(|c| schema.index_of(c).ok())
            .collect();
        let mask = ProjectionMask::roots(b.parquet_schema(), wanted);
        let reader = b
            .with_projection(mask)
            .build()
            .map_err(|e| IoError::parquet(path, e))?;
        let mut splits = std::collections::BTreeSet::new();
        for batch in reader {
            let batch = batch.map_err(|e| IoError::parquet(path, e.into()))?;
            let Some(split) = batch.column_by_name("split") else {
                continue;
            };
            let split = split.as_string::<i32>();
            let vecs = batch
                .column_by_name("token_vec")
                .map(|c| c.as_list::<i32>());
            for i in 0..batch.num_rows() {
                let s = split.value(i);
                *entry(&mut info.rows, s) += 1;
                if !splits.contains(s) {
                    splits.insert(s.to_string());
                }
                let Some(vecs) = vecs else { continue };
                let row = vecs.value(i);
                let row = row.as_fixed_size_list();
                let values = row.values().as_primitive::<Float32Type>();
                for which in [s, "all"] {
                    let m = entry(&mut info.moments, which);
                    m.n += row.len() as u64;
                    for (k, v) in values.values().iter().enumerate() {
                        let v = *v as f64;
                        m.sum[k % 5] += v;
                        m.sq[k % 5] += v * v;
                    }
                }
            }
        }
        info.mixed |= splits.len() > 1;
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        for sp in splits {
            info.files
                .entry(sp)
                .or_default()
                .push(format!("{table}/{name}"));
        }
    }
    Ok(Some(info))
}

/// The manifest entry of `stage` without what differs between runs (paths,
/// times, thread counts) and the input read limit (what it rejected is in
/// the manifest): how the tables were made.
fn how_made(m: &Value, stage: &str) -> Option<Value> {
    let args = m["stages"][stage]["arguments"].as_object()?;
    let keep: serde_json::Map<String, Value> = args
        .iter()
        .filter(|(k, _)| {
            !matches!(
                k.as_str(),
                "data" | "layouts" | "panoramas" | "sizes" | "jobs" | "shard" | "max_file_mb"
            )
        })
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    Some(Value::Object(keep))
}

/// `write`, with a failure (a table file there that cannot be read) said
/// on stderr instead of failing the stage whose tables are already in
/// place: the card is then not rewritten.
pub fn refresh(out: &Path) {
    if let Err(e) = write(out) {
        eprintln!("alfred-prep: the dataset card was not rewritten: {e}");
    }
}

/// Writes (or rewrites) the card of `out` from the tables there. Where a
/// `README.md` or `info.json` that alfred-prep did not write is in the way,
/// says so on stderr and leaves it (the card is not written).
pub fn write(out: &Path) -> Result<(), IoError> {
    for f in FILES {
        if !claim_file(out, f)? {
            eprintln!(
                "alfred-prep: {}: exists and was not written by alfred-prep; the dataset card \
                 (README.md, info.json) was not written",
                out.join(f).display()
            );
            return Ok(());
        }
    }
    let mut tables = Vec::new();
    for (name, about) in TABLES {
        if let Some(info) = table_info(&out.join(name), name == "steps")? {
            tables.push((name, about, info));
        }
    }
    if tables.is_empty() {
        return Ok(());
    }
    let m = manifest::read(out).unwrap_or(Value::Null);
    let vocab = crate::scene::classes::vocabulary();
    let mut table_json = serde_json::Map::new();
    for (name, _, info) in &tables {
        table_json.insert(
            name.to_string(),
            json!({
                "data_files": format!("{name}/*.parquet"),
                "rows": info.rows.values().sum::<u64>(),
                "rows_per_split": info.rows,
                "columns": info.columns,
            }),
        );
    }
    let moments = tables
        .iter()
        .find(|(n, ..)| *n == "steps")
        .map(|(.., i)| &i.moments)
        .filter(|m| !m.is_empty());
    let info = json!({
        "schema_version": crate::schema::SCHEMA_VERSION,
        "tool": format!("alfred-prep {}", env!("CARGO_PKG_VERSION")),
        "made_with": {
            "panoramas": how_made(&m, "panoramas"),
            "labels": how_made(&m, "labels"),
        },
        "tables": table_json,
        "classes": {
            "version": vocab.version,
            "unknown_id": 0,
            "ids": vocab.classes.iter().map(|c| (c.clone(), json!(vocab.id(c)))).collect::<serde_json::Map<_, _>>(),
        },
        "token_vec": moments.map(|ms| json!({
            "components": ["sin theta", "cos theta", "sin phi", "w", "h"],
            "per_split": ms.iter().map(|(s, m)| (s.clone(), m.json())).collect::<serde_json::Map<_, _>>(),
        })),
    });
    let mut info_text = serde_json::to_vec_pretty(&info).expect("JSON serialises");
    info_text.push(b'\n');
    let card = card_text(
        &tables
            .iter()
            .map(|(n, a, i)| (*n, *a, i))
            .collect::<Vec<_>>(),
    );
    let tmp = out.join(crate::io::outdir::STATE_DIR).join("tmp");
    crate::io::write_atomic_in(&out.join("info.json"), &info_text, Some(&tmp))?;
    crate::io::write_atomic_in(&out.join("README.md"), card.as_bytes(), Some(&tmp))?;
    let files: Vec<Value> = [
        ("README.md", card.as_bytes()),
        ("info.json", &info_text[..]),
    ]
    .iter()
    .map(|(p, b)| json!({"path": p, "sha256": crate::io::parquet::sha256_hex(b)}))
    .collect();
    manifest::update_stage(out, "dataset_card", json!({"outputs": files}))
}

/// The `data_files` of one table's config: one Hugging Face split per
/// ALFRED split, each the files holding its rows (a shard never holds two
/// splits). A table whose files mix splits, or has no rows, is one split
/// `all`.
fn data_files(name: &str, info: &TableInfo) -> String {
    if info.mixed || info.files.is_empty() {
        return format!("  - split: all\n    path: \"{name}/*.parquet\"\n");
    }
    let mut s = String::new();
    for (split, files) in &info.files {
        s.push_str(&format!("  - split: {split}\n    path:\n"));
        for f in files {
            s.push_str(&format!("    - \"{f}\"\n"));
        }
    }
    s
}

fn card_text(tables: &[(&str, &str, &TableInfo)]) -> String {
    let mut s = String::from("---\nconfigs:\n");
    for (i, (name, _, info)) in tables.iter().enumerate() {
        s.push_str(&format!("- config_name: {name}\n"));
        if i == 0 {
            s.push_str("  default: true\n");
        }
        s.push_str("  data_files:\n");
        s.push_str(&data_files(name, info));
    }
    s.push_str("tags:\n- embodied-ai\n- alfred\n- vision-and-language-navigation\n---\n\n");
    s.push_str(
        "# ALFRED navigation data prepared by alfred-prep\n\n\
         Expert trajectories of the ALFRED benchmark (json_2.1.0) replayed into training tables \
         for goal localisation, as in \"Are We There Yet? Learning to Localize in Embodied \
         Instruction Following\" (Storks et al., 2021): goal angles per step, eight-view \
         panoramas with detections, spatial tokens, and the granular instructions.\n\n",
    );
    s.push_str(&format!(
        "Schema version {}, made by alfred-prep {} (see `info.json` for the counts, the class \
         vocabulary and the token statistics; `manifest.json` for the run). Every table carries \
         the ALFRED split (`train`, `valid_seen`, ...) in its `split` column, and each ALFRED \
         split is a Hugging Face split of the same name: `split=\"train\"` is the train split \
         alone.\n\n",
        crate::schema::SCHEMA_VERSION,
        env!("CARGO_PKG_VERSION")
    ));
    s.push_str("| table | rows | per ALFRED split | what it is |\n|---|---|---|---|\n");
    for (name, about, info) in tables {
        let per: Vec<String> = info.rows.iter().map(|(k, v)| format!("{k} {v}")).collect();
        s.push_str(&format!(
            "| `{name}` | {} | {} | {about} |\n",
            info.rows.values().sum::<u64>(),
            per.join(", ")
        ));
    }
    let (first, _, first_info) = &tables[0];
    let splits: Vec<&str> = if first_info.mixed || first_info.files.is_empty() {
        vec!["all"]
    } else {
        first_info.files.keys().map(String::as_str).collect()
    };
    let one = if splits.contains(&"train") {
        "train"
    } else {
        splits[0]
    };
    s.push_str(&format!(
        "\n```python\nfrom datasets import load_dataset\n\
         ds = load_dataset(\"path/to/this/folder\")  # {first}: one split each, {}\n\
         {one} = load_dataset(\"path/to/this/folder\", split=\"{one}\")  # {first}, the {one} split alone\n\
         steps = load_dataset(\"path/to/this/folder\", \"steps\", split=\"{one}\")\n```\n\n\
         Token class ids (`token_class_id`) come from a fixed vocabulary (`info.json` \
         `classes`; 0 is a class outside it), the same for every dataset alfred-prep writes. \
         `info.json` `token_vec` holds the mean and standard deviation of each token-vector \
         component per split, for normalisation (use `train`'s).\n",
        splits.join(", ")
    ));
    s
}
