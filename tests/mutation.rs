//! Seeded mutation test (data safety): thousands of random
//! byte and value mutations of the fixture's episodes, layouts and rollout
//! lines go through the commands that read them. Every command must end
//! with exit 0, 1 or 3 — never a panic (101), never a signal — whatever it
//! reads. Mutants are batched into one data tree per command, so a panic
//! anywhere in a batch fails the test; the batch is kept on disk for the
//! report. `ALFRED_PREP_MUTATION_SEED` replays another seed;
//! `ALFRED_PREP_MUTATION_KEEP=1` keeps every batch.

mod common;

use common::*;
use serde_json::Value;
use std::path::{Path, PathBuf};

/// splitmix64: small, seeded, the same on every machine.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    fn pick<'a, T>(&mut self, v: &'a [T]) -> &'a T {
        &v[self.below(v.len())]
    }
}

fn seed() -> u64 {
    std::env::var("ALFRED_PREP_MUTATION_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20261214)
}

/// Values a careless or hostile file might hold where a number, string,
/// list or object was.
fn hostile_value(rng: &mut Rng) -> Value {
    let texts = [
        "1e39",
        "-1e39",
        "1e308",
        "1e400",
        "-1e400",
        "18446744073709551616",
        "9223372036854775807",
        "-9223372036854775808",
        "4294967296",
        "-1",
        "0",
        "0.5",
        "-0.0",
        "45",
        "1e-320",
        "\"\"",
        "\"NaN\"",
        "\"../../etc/passwd\"",
        "\"trial a\"",
        "\"Pan|+01.00|+02.00|+03.00\"",
        "\"\\u0000\"",
        "null",
        "true",
        "[]",
        "{}",
        "[[[[[[[[[[1]]]]]]]]]]",
        "{\"x\": 1e39, \"y\": -1e39, \"z\": 1e400}",
        "[1e39, 1e39, 1e39, 1e39]",
    ];
    let t = *rng.pick(&texts);
    // serde_json has no infinity: 1e400 is kept as text by the caller.
    serde_json::from_str(t).unwrap_or(Value::String(format!("@raw:{t}")))
}

/// All paths to the nodes of a JSON value.
fn node_paths(v: &Value, at: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
    out.push(at.clone());
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                at.push(k.clone());
                node_paths(x, at, out);
                at.pop();
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                at.push(format!("#{i}"));
                node_paths(x, at, out);
                at.pop();
            }
        }
        _ => {}
    }
}

fn node_mut<'a>(v: &'a mut Value, path: &[String]) -> &'a mut Value {
    path.iter().fold(v, |v, k| match k.strip_prefix('#') {
        Some(i) => &mut v[i.parse::<usize>().unwrap()],
        None => &mut v[k.as_str()],
    })
}

/// A value mutation: one to three nodes replaced, removed or emptied; the
/// text stays JSON (but for numbers beyond f64, written raw).
fn mutate_value(rng: &mut Rng, v: &Value) -> String {
    let mut v = v.clone();
    let mut raws = Vec::new();
    for _ in 0..1 + rng.below(3) {
        let mut paths = Vec::new();
        node_paths(&v, &mut Vec::new(), &mut paths);
        let path = rng.pick(&paths).clone();
        if path.is_empty() {
            continue;
        }
        let (last, parent) = path.split_last().unwrap();
        let choice = rng.below(10);
        let parent_node = node_mut(&mut v, parent);
        if choice == 0 {
            // Remove the key or element.
            match (parent_node, last.strip_prefix('#')) {
                (Value::Object(m), None) => {
                    m.remove(last);
                }
                (Value::Array(a), Some(i)) => {
                    a.remove(i.parse::<usize>().unwrap());
                }
                _ => {}
            }
            continue;
        }
        let mut new = hostile_value(rng);
        if let Value::String(s) = &new {
            if let Some(raw) = s.strip_prefix("@raw:") {
                let mark = format!("@@raw{}@@", raws.len());
                raws.push((format!("\"{mark}\""), raw.to_string()));
                new = Value::String(mark);
            }
        }
        *node_mut(&mut v, &path) = new;
    }
    let mut text = serde_json::to_string(&v).unwrap();
    for (mark, raw) in raws {
        text = text.replace(&mark, &raw);
    }
    text
}

/// A byte mutation: flips, deletions, insertions, duplications, cuts.
fn mutate_bytes(rng: &mut Rng, b: &[u8]) -> Vec<u8> {
    let mut b = b.to_vec();
    for _ in 0..1 + rng.below(4) {
        if b.is_empty() {
            b.push(b'{');
        }
        let at = rng.below(b.len());
        match rng.below(6) {
            0 => b[at] ^= 1 << rng.below(8),
            1 => {
                let end = (at + 1 + rng.below(64)).min(b.len());
                b.drain(at..end);
            }
            2 => {
                let junk = *rng.pick(&[
                    &b"{"[..],
                    b"}",
                    b"[",
                    b"]",
                    b",",
                    b":",
                    b"\"",
                    b"\\",
                    b"\xff\xfe",
                    b"\xc3",
                    b"1e999",
                    b"-",
                    b"\x00",
                ]);
                b.splice(at..at, junk.iter().copied());
            }
            3 => {
                let end = (at + 1 + rng.below(256)).min(b.len());
                let piece = b[at..end].to_vec();
                b.splice(at..at, piece);
            }
            4 => b.truncate(at),
            _ => b[at] = rng.next() as u8,
        }
    }
    b
}

/// The fixture's episodes: (task folder, trial, parsed JSON).
fn fixture_episodes() -> Vec<(String, String, Value)> {
    let mut out = Vec::new();
    for split in ["valid_seen", "valid_unseen"] {
        let sd = fixture_data().join(split);
        let mut tasks: Vec<_> = std::fs::read_dir(&sd)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        tasks.sort();
        for task in tasks {
            for trial in std::fs::read_dir(&task).unwrap() {
                let trial = trial.unwrap().path();
                let text = std::fs::read_to_string(trial.join("traj_data.json")).unwrap();
                out.push((
                    format!("{split}/{}", task.file_name().unwrap().to_string_lossy()),
                    trial.file_name().unwrap().to_string_lossy().into_owned(),
                    serde_json::from_str(&text).unwrap(),
                ));
            }
        }
    }
    out
}

/// Runs a command and fails the test on anything but exit 0, 1 or 3. The
/// batch folder is kept for the report (moved beside itself as
/// `<name>.kept`, where the temporary folder's cleanup does not reach).
fn expect_clean_exit(args: &[&str], batch: &Path, what: &str) {
    let start = std::time::Instant::now();
    let (code, _, err) = run(args);
    eprintln!(
        "{what}: exit {code} in {:.1} s: {}",
        start.elapsed().as_secs_f64(),
        err.lines().last().unwrap_or("")
    );
    let keep = || {
        let kept = batch.with_extension("kept");
        std::fs::rename(batch, &kept).unwrap();
        kept
    };
    if !matches!(code, 0 | 1 | 3) || err.contains("panicked") {
        panic!(
            "{what} (seed {}): exit {code}; the batch is kept in {}\n{}",
            seed(),
            keep().display(),
            err.lines().rev().take(30).collect::<Vec<_>>().join("\n")
        );
    }
    if std::env::var_os("ALFRED_PREP_MUTATION_KEEP").is_some() {
        eprintln!("{what}: batch kept in {}", keep().display());
    }
}

/// Writes `n` mutants of the fixture episodes as trials of one data tree.
/// Each mutant gets its own task_id first, so none is a mere duplicate.
fn episode_batch(rng: &mut Rng, n: usize, bytes_share: usize) -> tempfile::TempDir {
    let eps = fixture_episodes();
    let dir = tempfile::tempdir().unwrap();
    for i in 0..n {
        let (task, _, v) = rng.pick(&eps);
        let mut v = v.clone();
        v["task_id"] = Value::String(format!("m{i:05}"));
        let text = if rng.below(100) < bytes_share {
            mutate_bytes(rng, serde_json::to_string(&v).unwrap().as_bytes())
        } else {
            mutate_value(rng, &v).into_bytes()
        };
        let trial = dir.path().join(task).join(format!("trial_m{i:05}"));
        std::fs::create_dir_all(&trial).unwrap();
        std::fs::write(trial.join("traj_data.json"), text).unwrap();
    }
    dir
}

fn layouts() -> PathBuf {
    root().join("fixtures/layouts")
}

#[test]
fn mutated_episodes_never_crash_labels_rollouts_or_eval() {
    let mut rng = Rng(seed());
    let data = episode_batch(&mut rng, 2000, 40);
    let d = data.path().to_str().unwrap();
    let out = tempfile::tempdir().unwrap();
    let o = out.path().to_str().unwrap();
    expect_clean_exit(
        &["labels", "-q", "--data", d, "--out", o],
        data.path(),
        "labels",
    );
    let data = episode_batch(&mut rng, 1000, 40);
    let d = data.path().to_str().unwrap();
    let r = out.path().join("r.jsonl");
    let r = r.to_str().unwrap();
    expect_clean_exit(
        &["rollouts", "-q", "--data", d, "--out", r],
        data.path(),
        "rollouts",
    );
    let e = out.path().join("eval");
    let l = layouts();
    let args = ["eval", "-q", "--data", d, "--layouts", l.to_str().unwrap()];
    let args = [&args[..], &["--rollouts", r, "--out", e.to_str().unwrap()]].concat();
    expect_clean_exit(&args, data.path(), "eval");
}

#[test]
fn mutated_episodes_never_crash_panoramas() {
    let mut rng = Rng(seed() ^ 1);
    // Mostly value mutations: those stay JSON and reach the renderer; a
    // smaller batch also writes MCAP frames (image encoding is the slow part).
    for (n, frames) in [(200, "none"), (12, "mcap")] {
        let data = episode_batch(&mut rng, n, 10);
        let out = tempfile::tempdir().unwrap();
        let l = layouts();
        let args = [
            "panoramas",
            "-q",
            "--data",
            data.path().to_str().unwrap(),
            "--layouts",
            l.to_str().unwrap(),
            "--out",
            out.path().to_str().unwrap(),
            "--frames",
            frames,
        ];
        expect_clean_exit(&args, data.path(), &format!("panoramas --frames {frames}"));
    }
}

/// A layouts folder of `n` floor plans, each a mutant of one of the
/// fixture's three (its `-layout.npy`, `-objects.json` or
/// `-openable.json`), and a data tree with one episode per floor plan.
fn layout_batch(rng: &mut Rng, n: usize) -> (tempfile::TempDir, PathBuf, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let lay = dir.path().join("layouts");
    let data = dir.path().join("data");
    std::fs::create_dir_all(&lay).unwrap();
    let eps = fixture_episodes();
    for i in 0..n {
        let (task, _, v) = rng.pick(&eps);
        let fp = v["scene"]["floor_plan"].as_str().unwrap().to_string();
        let new_fp = format!("FloorPlan{}", 7000 + i);
        let kinds = ["layout.npy", "objects.json", "openable.json"];
        let target = rng.below(kinds.len());
        for (k, kind) in kinds.iter().enumerate() {
            let from = layouts().join(format!("{fp}-{kind}"));
            let Ok(bytes) = std::fs::read(&from) else {
                continue;
            };
            let bytes = if k != target {
                bytes
            } else if kind.ends_with(".json") && rng.below(2) == 0 {
                mutate_value(rng, &serde_json::from_slice(&bytes).unwrap()).into_bytes()
            } else if *kind == "layout.npy" && rng.below(2) == 0 {
                // The header: shape, dtype, order, length fields.
                let head = bytes.len().min(128);
                let mut h = mutate_bytes(rng, &bytes[..head]);
                h.extend_from_slice(&bytes[head..]);
                h
            } else {
                mutate_bytes(rng, &bytes)
            };
            std::fs::write(lay.join(format!("{new_fp}-{kind}")), bytes).unwrap();
        }
        let mut v = v.clone();
        v["task_id"] = Value::String(format!("l{i:05}"));
        v["scene"]["floor_plan"] = Value::String(new_fp);
        let trial = data.join(task).join(format!("trial_l{i:05}"));
        std::fs::create_dir_all(&trial).unwrap();
        std::fs::write(trial.join("traj_data.json"), v.to_string()).unwrap();
    }
    (dir, lay, data)
}

#[test]
fn mutated_layouts_never_crash_panoramas_or_eval() {
    let mut rng = Rng(seed() ^ 2);
    let (dir, lay, data) = layout_batch(&mut rng, 240);
    let (l, d) = (lay.to_str().unwrap(), data.to_str().unwrap());
    let out = dir.path().join("out");
    let o = out.to_str().unwrap();
    let r = dir.path().join("r.jsonl");
    let r = r.to_str().unwrap();
    let (code, _, err) = run(&["rollouts", "-q", "--data", d, "--out", r]);
    assert_eq!(code, 0, "{err}");
    let args = ["panoramas", "-q", "--data", d, "--layouts", l, "--out", o];
    expect_clean_exit(&args, dir.path(), "panoramas on mutated layouts");
    let e = out.join("eval");
    let args = [
        "eval",
        "-q",
        "--data",
        d,
        "--layouts",
        l,
        "--rollouts",
        r,
        "--out",
    ];
    let args = [&args[..], &[e.to_str().unwrap()]].concat();
    expect_clean_exit(&args, dir.path(), "eval on mutated layouts");
}

#[test]
fn mutated_rollout_lines_never_crash_eval() {
    let mut rng = Rng(seed() ^ 3);
    let tmp = tempfile::tempdir().unwrap();
    let r = tmp.path().join("expert.jsonl");
    let fx = fixture_data();
    let (code, _, err) = run(&[
        "rollouts",
        "-q",
        "--data",
        fx.to_str().unwrap(),
        "--out",
        r.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let lines: Vec<Value> = std::fs::read_to_string(&r)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // 25 sets of 120 lines: a unit is scored once per set, so the
    // mutants of one unit spread over the sets are each scored.
    let mut files = Vec::new();
    for f in 0..25 {
        let mut text = Vec::new();
        for _ in 0..120 {
            let line = rng.pick(&lines);
            let mutant = match rng.below(100) {
                0..30 => mutate_bytes(&mut rng, line.to_string().as_bytes()),
                30..60 => mutate_value(&mut rng, line).into_bytes(),
                // Valid records that go elsewhere: actions replaced, dropped
                // or repeated, so the scoring walks unexpected paths.
                _ => {
                    let mut l = line.clone();
                    if let Some(a) = l["actions"].as_array_mut() {
                        for _ in 0..1 + rng.below(6) {
                            let names = [
                                "MoveAhead_25",
                                "RotateLeft_90",
                                "RotateRight_90",
                                "LookUp_15",
                                "LookDown_15",
                                "PickupObject",
                                "PutObject",
                                "OpenObject",
                                "CloseObject",
                                "ToggleObjectOn",
                                "SliceObject",
                                "<<stop>>",
                            ];
                            let at = rng.below(a.len() + 1);
                            match rng.below(3) {
                                0 => a.insert(at, Value::String(rng.pick(&names).to_string())),
                                1 if at < a.len() => drop(a.remove(at)),
                                _ => a.truncate(at),
                            }
                        }
                    }
                    l.to_string().into_bytes()
                }
            };
            text.extend(mutant.into_iter().filter(|&b| b != b'\n'));
            text.push(b'\n');
        }
        let m = tmp.path().join(format!("m{f:02}.jsonl"));
        std::fs::write(&m, text).unwrap();
        files.push(m.to_str().unwrap().to_string());
    }
    let e = tmp.path().join("eval");
    let l = layouts();
    let mut args = vec![
        "eval",
        "-q",
        "--data",
        fx.to_str().unwrap(),
        "--layouts",
        l.to_str().unwrap(),
    ];
    for f in &files {
        args.extend(["--rollouts", f.as_str()]);
    }
    args.extend(["--out", e.to_str().unwrap()]);
    expect_clean_exit(&args, tmp.path(), "eval on mutated rollout lines");
}
