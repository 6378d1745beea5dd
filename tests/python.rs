//! The Python side: `schemas/alfred_prep_loader.py` yields padded batches
//! equal to the `examples` table, and the dataset card loads every table
//! through Hugging Face `datasets` (tests/python/test_loader.py).
//!
//! The interpreter is `ALFRED_PREP_PYTHON` (CI makes a venv with pyarrow,
//! numpy and datasets, `.ci/run`); then the test is required to run, the
//! `datasets` check included. Without it, `python3` is used when it has
//! pyarrow and numpy, and the test says on stderr when it cannot run.

mod common;

use common::*;
use std::process::Command;

#[test]
fn python_loader_and_dataset_card() {
    let required = std::env::var("ALFRED_PREP_PYTHON").ok();
    let python = required.clone().unwrap_or_else(|| "python3".into());
    let has_pyarrow = Command::new(&python)
        .args(["-c", "import pyarrow, numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_pyarrow {
        assert!(
            required.is_none(),
            "ALFRED_PREP_PYTHON={python} has no pyarrow and numpy"
        );
        eprintln!("python_loader_and_dataset_card: no python3 with pyarrow and numpy: not run");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let set = format!("out={}", out.display());
    let file = root().join("pipelines/fixture.toml");
    let (code, _, err) = run(&["run", "-q", file.to_str().unwrap(), "--set", &set]);
    assert_eq!(code, 0, "{err}");
    let mut cmd = Command::new(&python);
    cmd.arg(root().join("tests/python/test_loader.py"))
        .arg(&out)
        .env("HF_HOME", tmp.path().join("hf"))
        .env("HF_DATASETS_OFFLINE", "1")
        .env("HF_HUB_OFFLINE", "1");
    if required.is_some() {
        cmd.arg("--require-datasets");
    }
    let o = cmd.output().unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        stdout.contains("padded batches match the table"),
        "{stdout}"
    );
    if required.is_some() {
        assert!(stdout.contains("every table of the card loads"), "{stdout}");
    }
}
