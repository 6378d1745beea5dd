//! Every command the README shows is run: each `alfred-prep ...` line of
//! its `sh` blocks runs here, in order, with `DATA`, `LAYOUTS` and `OUT`
//! set (the fixture plus a train split made of copies of its valid_seen
//! episodes, so commands that default to train have one); each `cargo ...`
//! line must be a line of `.ci/run`; the Slurm submission must be what
//! `tests/slurm.rs` runs. With `ALFRED_PREP_PYTHON` the `python` blocks run
//! too, against the same `OUT`. The repository must also stand alone: no
//! file points outside it.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{copy_tree, fixture_data, root};

/// The README's fenced blocks of one language, in order.
fn blocks(readme: &str, lang: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur: Option<String> = None;
    for line in readme.lines() {
        match (&mut cur, line.trim_start().strip_prefix("```")) {
            (None, Some(l)) if l.trim() == lang => cur = Some(String::new()),
            (Some(_), Some(_)) => out.push(cur.take().unwrap()),
            (Some(b), None) => {
                b.push_str(line);
                b.push('\n');
            }
            _ => {}
        }
    }
    out
}

/// The fixture plus `train/`: its valid_seen episodes under new task ids.
fn data_with_train(dir: &Path) -> PathBuf {
    let data = dir.join("json_2.1.0");
    copy_tree(&fixture_data(), &data);
    let seen = fixture_data().join("valid_seen");
    for task in std::fs::read_dir(&seen).unwrap() {
        let task = task.unwrap().path();
        for trial in std::fs::read_dir(&task).unwrap() {
            let trial = trial.unwrap().path();
            let id = trial.file_name().unwrap().to_string_lossy().to_string();
            let text = std::fs::read_to_string(trial.join("traj_data.json")).unwrap();
            let from = format!("\"task_id\": \"{id}\"");
            assert!(text.contains(&from), "{}", trial.display());
            let to = data
                .join("train")
                .join(task.file_name().unwrap())
                .join(format!("{id}_train"));
            std::fs::create_dir_all(&to).unwrap();
            std::fs::write(
                to.join("traj_data.json"),
                text.replace(&from, &format!("\"task_id\": \"{id}_train\"")),
            )
            .unwrap();
        }
    }
    data
}

#[test]
fn every_command_of_the_readme_runs() {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let ci = std::fs::read_to_string(root().join(".ci/run")).unwrap();
    let slurm_test = std::fs::read_to_string(root().join("tests/slurm.rs")).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let data = data_with_train(tmp.path());
    let out = tmp.path().join("out");
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_alfred-prep"));
    let path = format!(
        "{}:{}",
        bin.parent().unwrap().display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let mut ran = 0;
    for block in blocks(&readme, "sh") {
        for line in block.lines().map(str::trim) {
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            if line.starts_with("cargo ") {
                assert!(
                    ci.lines().any(|l| l.trim() == line),
                    "README shows `{line}`, which .ci/run does not run"
                );
            } else if line.starts_with("pipelines/slurm/submit.sh ") {
                assert!(
                    slurm_test.contains("submit.sh"),
                    "README shows `{line}`, which tests/slurm.rs does not run"
                );
            } else if line.starts_with("alfred-prep ") {
                let o = Command::new("sh")
                    .args(["-c", line])
                    .current_dir(root())
                    .env("PATH", &path)
                    .env("DATA", &data)
                    .env("LAYOUTS", root().join("fixtures/layouts"))
                    .env("OUT", &out)
                    .output()
                    .unwrap();
                assert!(
                    o.status.success(),
                    "README command `{line}` exited {:?}:\n{}",
                    o.status.code(),
                    String::from_utf8_lossy(&o.stderr)
                );
                ran += 1;
            } else {
                panic!("README shows `{line}`: no test runs it (add it here or to .ci/run)");
            }
        }
    }
    assert!(ran >= 10, "only {ran} commands ran");
    // What they wrote is what the README says.
    for f in [
        "examples",
        "steps",
        "panoramas",
        "show.png",
        "metrics.md",
        "sizes.json",
        "atlas.json.zst",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    if let Ok(python) = std::env::var("ALFRED_PREP_PYTHON") {
        for (i, block) in blocks(&readme, "python").into_iter().enumerate() {
            let code = format!("OUT = {:?}\n{block}", out.display().to_string());
            let o = Command::new(&python)
                .args(["-c", &code])
                .current_dir(root())
                .env("HF_HOME", tmp.path().join("hf"))
                .env("HF_DATASETS_OFFLINE", "1")
                .output()
                .unwrap();
            assert!(
                o.status.success(),
                "README python block {i} failed:\n{block}\n{}",
                String::from_utf8_lossy(&o.stderr)
            );
        }
    }
}

/// Every file of the repository but `target/`, `out/` and `.git/`.
fn repository_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        if p.is_dir() {
            if dir == root() && matches!(name.as_str(), "target" | "out" | ".git") {
                continue;
            }
            repository_files(&p, out);
        } else {
            out.push(p);
        }
    }
}

/// No file of the repository points at a folder beside it, at an outside
/// specification, or at an issue number: a clone holds all it needs.
#[test]
fn the_repository_stands_alone() {
    let mut files = Vec::new();
    repository_files(&root(), &mut files);
    assert!(files.len() > 50, "{} files", files.len());
    // Spelled in pieces, so this file does not match itself.
    let outside = ["../", "shared/"].concat();
    let spec = ["SP", "EC"].concat();
    let mut bad = Vec::new();
    for f in files {
        let Ok(text) = std::fs::read_to_string(&f) else {
            continue;
        };
        for (n, line) in text.lines().enumerate() {
            let lower = line.to_lowercase();
            let issue = lower.match_indices("issue ").any(|(i, m)| {
                lower[i + m.len()..]
                    .trim_start_matches('#')
                    .starts_with(|c: char| c.is_ascii_digit())
            });
            let spec_word = line
                .split(|c: char| !c.is_alphanumeric())
                .any(|w| w == spec);
            if line.contains(&outside) || spec_word || issue {
                bad.push(format!("{}:{}: {line}", f.display(), n + 1));
            }
        }
    }
    assert!(
        bad.is_empty(),
        "lines that point outside the repository:\n{}",
        bad.join("\n")
    );
}
