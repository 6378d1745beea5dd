//! Helpers shared by the integration tests: run the real binary, read
//! Parquet back.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use arrow::array::RecordBatch;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

/// `alfred-prep show --task-id ID --t T --out OUT` on the fixture.
pub fn show(task_id: &str, t: usize, out: &Path) -> (i32, String, String) {
    run(&[
        "show",
        "--task-id",
        task_id,
        "--t",
        &t.to_string(),
        "--out",
        out.to_str().unwrap(),
    ])
}

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The fixture's json_2.1.0 tree.
pub fn fixture_data() -> PathBuf {
    root().join("fixtures/alfred")
}

/// Runs `alfred-prep ARGS`, returning (exit code, stdout, stderr).
pub fn run(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_alfred-prep"))
        .args(args)
        .output()
        .expect("run alfred-prep");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Runs `alfred-prep labels -q --data DATA --out OUT EXTRA...`, returning
/// (exit code, stderr).
pub fn labels(data: &Path, out: &Path, extra: &[&str]) -> (i32, String) {
    let mut args = vec![
        "labels",
        "-q",
        "--data",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let (code, _, err) = run(&args);
    (code, err)
}

/// Every Parquet file of a table folder, sorted by name.
pub fn shards(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
        .collect();
    v.sort();
    v
}

/// Reads every shard of a table folder into batches.
pub fn read_table(dir: &Path) -> Vec<RecordBatch> {
    let mut out = Vec::new();
    for p in shards(dir) {
        let f = std::fs::File::open(&p).unwrap();
        let reader = ParquetRecordBatchReaderBuilder::try_new(f)
            .unwrap()
            .build()
            .unwrap();
        out.extend(reader.map(|b| b.unwrap()));
    }
    out
}

/// Concatenates batches into one.
pub fn concat(batches: &[RecordBatch]) -> RecordBatch {
    arrow::compute::concat_batches(&batches[0].schema(), batches).unwrap()
}

/// Copies a folder tree.
pub fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dest = to.join(e.file_name());
        if e.path().is_dir() {
            copy_tree(&e.path(), &dest);
        } else {
            std::fs::copy(e.path(), dest).unwrap();
        }
    }
}

/// A dataset card (`OUT/README.md`) without the file names of its
/// `data_files` lists: a sharded run's card names shard files where a
/// whole run's names part files, and is otherwise the same.
pub fn card_without_file_names(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes)
        .lines()
        .filter(|l| !l.starts_with("    - \""))
        .collect::<Vec<_>>()
        .join("\n")
}
