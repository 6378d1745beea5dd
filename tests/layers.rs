//! The module layers (ARCHITECTURE.md, "Layers"): every `crate::` path in `src/`
//! goes from a top-level module to one in a lower layer, never up or
//! sideways, so the top-level modules form an acyclic graph and each file's
//! layer is known.
//!
//! `pipeline` is the runner: it sits below `stages`, so it can never name
//! a stage (it knows them through the `Stage` trait and the registry the
//! binary hands it), and no stage names another (one file per command).
//!
//! `cli` is the binary's own module (src/main.rs): no library module can
//! name it, and only it uses clap (the stage commands' flags are its own;
//! the library gets typed configs).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Bottom first. Modules of one layer may not use each other.
const LAYERS: &[&[&str]] = &[
    &["geometry", "io"],
    &["alfred", "schema"],
    &["replay", "nav", "scene"],
    &["render"],
    &["detect"],
    &["labels", "eval", "fit", "export"],
    &["pipeline"],
    &["stages"],
    &["cli"],
];

fn layer_of(m: &str) -> usize {
    LAYERS
        .iter()
        .position(|l| l.contains(&m))
        .unwrap_or_else(|| panic!("module {m} is in no layer: add it to LAYERS"))
}

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// (from module, to module) -> the first file that makes the edge.
fn edges(src: &Path) -> BTreeMap<(String, String), String> {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    files.sort();
    let mut out = BTreeMap::new();
    for f in files {
        let rel = f.strip_prefix(src).unwrap();
        let first = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy();
        let from = first.trim_end_matches(".rs").to_string();
        if from == "lib" || from == "main" {
            continue;
        }
        let text = std::fs::read_to_string(&f).unwrap();
        let mut targets = BTreeSet::new();
        for (i, _) in text.match_indices("crate::") {
            let rest = &text[i + "crate::".len()..];
            if let Some(group) = rest.strip_prefix('{') {
                // `crate::{a::b, c}`: the first segment of each item.
                let end = group.find('}').unwrap_or(group.len());
                for item in group[..end].split(',') {
                    let name: String = item
                        .trim()
                        .chars()
                        .take_while(|c| c.is_alphanumeric() || *c == '_')
                        .collect();
                    targets.insert(name);
                }
            } else {
                let name: String = rest
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                targets.insert(name);
            }
        }
        for to in targets {
            if to.is_empty() || to == from {
                continue;
            }
            out.entry((from.clone(), to))
                .or_insert_with(|| rel.display().to_string());
        }
    }
    out
}

#[test]
fn every_crate_path_goes_down_a_layer() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut bad = Vec::new();
    for ((from, to), file) in edges(&src) {
        if layer_of(&to) < layer_of(&from) {
            continue;
        }
        bad.push(format!(
            "{file}: {from} (layer {}) uses {to} (layer {})",
            layer_of(&from),
            layer_of(&to)
        ));
    }
    assert!(
        bad.is_empty(),
        "edges that do not go down a layer:\n{}",
        bad.join("\n")
    );
}

#[test]
fn the_library_never_names_the_command_line() {
    let lib =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("src/lib.rs")).unwrap();
    assert!(
        !lib.contains("mod cli"),
        "cli belongs to the binary (src/main.rs)"
    );
    let main =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("src/main.rs")).unwrap();
    assert!(main.contains("mod cli;"));
}

#[test]
fn only_the_command_line_uses_clap() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut bad = Vec::new();
    for f in files {
        let rel = f.strip_prefix(&src).unwrap();
        if rel.starts_with("cli") || rel == Path::new("main.rs") {
            continue;
        }
        let text = std::fs::read_to_string(&f).unwrap();
        if text.contains("clap::") || text.contains("use clap") {
            bad.push(rel.display().to_string());
        }
    }
    assert!(bad.is_empty(), "library files that use clap: {bad:?}");
}

#[test]
fn every_top_level_module_has_a_layer() {
    let lib =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("src/lib.rs")).unwrap();
    for line in lib.lines() {
        if let Some(m) = line
            .strip_prefix("pub mod ")
            .and_then(|l| l.strip_suffix(';'))
        {
            layer_of(m);
        }
    }
}

/// The second-level module a `crate::stages::...` or `super::...` path in a
/// stage file names, if any.
fn stage_paths(text: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for prefix in ["crate::stages::", "super::"] {
        for (i, _) in text.match_indices(prefix) {
            let rest = &text[i + prefix.len()..];
            let mut names = Vec::new();
            if let Some(group) = rest.strip_prefix('{') {
                let end = group.find('}').unwrap_or(group.len());
                names.extend(group[..end].split(',').map(str::trim));
            } else {
                names.push(rest);
            }
            for n in names {
                let name: String = n
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                out.insert(name);
            }
        }
    }
    out
}

#[test]
fn no_stage_names_another() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/stages");
    let mut files = Vec::new();
    rust_files(&dir, &mut files);
    let stages: BTreeSet<String> = files
        .iter()
        .map(|f| f.file_stem().unwrap().to_string_lossy().to_string())
        .filter(|s| s != "mod")
        .collect();
    assert!(stages.len() >= 6, "stages found: {stages:?}");
    let mut bad = Vec::new();
    for f in &files {
        let me = f.file_stem().unwrap().to_string_lossy().to_string();
        if me == "mod" {
            continue;
        }
        let text = std::fs::read_to_string(f).unwrap();
        // A stage's own unit tests (`use super::*`) name the stage itself.
        for other in stage_paths(&text) {
            if stages.contains(&other) && other != me {
                bad.push(format!("src/stages/{me}.rs names the stage {other}"));
            }
        }
    }
    assert!(
        bad.is_empty(),
        "stages that name another:\n{}",
        bad.join("\n")
    );
}

#[test]
fn the_stage_check_sees_a_stage_naming_another() {
    // The check above must be able to fail.
    let names = stage_paths("use crate::stages::panoramas::X;\nuse super::{labels, eval};");
    for n in ["panoramas", "labels", "eval"] {
        assert!(names.contains(n), "{names:?}");
    }
}

#[test]
fn the_runner_never_names_a_stage() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let edges = edges(&src);
    let bad: Vec<_> = edges
        .iter()
        .filter(|((from, to), _)| from == "pipeline" && to == "stages")
        .map(|(_, file)| file.clone())
        .collect();
    assert!(bad.is_empty(), "runner files that name a stage: {bad:?}");
    assert!(layer_of("pipeline") < layer_of("stages"));
}
