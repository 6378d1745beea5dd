//! The Python side: `schemas/alfred_prep_loader.py` yields padded batches
//! equal to the `examples` table, and the dataset card loads every table
//! through Hugging Face `datasets` (tests/python/test_loader.py).
//!
//! The interpreter is `ALFRED_PREP_PYTHON` (CI makes a venv with pyarrow,
//! numpy and datasets, `.ci/run`); the test then runs and fails when that
//! interpreter lacks them. Without the variable (read when the tests are
//! built) the test is reported as ignored, not as passed:
//! `ALFRED_PREP_PYTHON=$(which python3) cargo test --test python` runs it.

mod common;

use common::*;
use std::process::Command;

#[test]
#[cfg_attr(
    not(alfred_prep_python),
    ignore = "set ALFRED_PREP_PYTHON to a python with pyarrow, numpy and datasets"
)]
fn python_loader_and_dataset_card() {
    let python = std::env::var("ALFRED_PREP_PYTHON")
        .expect("ALFRED_PREP_PYTHON names the interpreter (it was set when the tests were built)");
    let has_pyarrow = Command::new(&python)
        .args(["-c", "import pyarrow, numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        has_pyarrow,
        "ALFRED_PREP_PYTHON={python} has no pyarrow and numpy"
    );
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
        .env("HF_HUB_OFFLINE", "1")
        .arg("--require-datasets");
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
    assert!(stdout.contains("every table of the card loads"), "{stdout}");
}
