//! `alfred-prep run`: the fixture pipeline end to end, resuming after
//! SIGKILL, skipping what is up to date, sharding and merging.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{concat, read_table, root, run};

fn fixture_toml() -> String {
    root().join("pipelines/fixture.toml").display().to_string()
}

/// Every file under `dir` but `manifest.json` (it holds run times) and
/// `.state/`, with its bytes.
fn snapshot(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(base: &Path, d: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            let rel = p.strip_prefix(base).unwrap().display().to_string();
            if rel == ".state" || rel == "manifest.json" {
                continue;
            }
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// The `outputs` lists of every stage entry in the manifest.
fn manifest_outputs(dir: &Path) -> BTreeMap<String, serde_json::Value> {
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).unwrap()).unwrap();
    m["stages"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v["outputs"].clone()))
        .collect()
}

fn run_fixture(out: &Path, extra: &[&str]) -> (i32, String, String) {
    let file = fixture_toml();
    let set = format!("out={}", out.display());
    let mut args = vec!["run", "-q", &file, "--set", &set];
    args.extend_from_slice(extra);
    run(&args)
}

/// The status column of each stage in the summary table.
fn statuses(table: &str) -> BTreeMap<String, String> {
    table
        .lines()
        .skip(1)
        .take_while(|l| !l.contains(':'))
        .filter_map(|l| {
            let cols: Vec<&str> = l.split("  ").filter(|c| !c.trim().is_empty()).collect();
            (cols.len() >= 3).then(|| (cols[0].trim().to_string(), cols[2].trim().to_string()))
        })
        .collect()
}

#[test]
fn fixture_pipeline_runs_end_to_end_and_skips_what_is_up_to_date() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let (code, table, err) = run_fixture(&out, &[]);
    assert_eq!(code, 0, "{table}\n{err}");
    for f in [
        "panoramas",
        "frames/valid_seen/trial_T20190909_002950_338362.mcap",
        "steps",
        "subgoals",
        "episodes",
        "rollouts/expert.jsonl",
        "rollouts/truncate3.jsonl",
        "per_unit.parquet",
        "metrics.md",
        "metrics.png",
        "show.png",
        "manifest.json",
        "examples",
        "README.md",
        "info.json",
    ] {
        assert!(out.join(f).exists(), "{f} missing:\n{table}");
    }
    // The reference rollouts have teacher-forced records: F1 and exact are
    // filled; what needs a simulator says so.
    let md = std::fs::read_to_string(out.join("metrics.md")).unwrap();
    assert!(
        md.contains("| expert | 100.0 | 100.0 | 100.0 | 100.0 | 100.0 |"),
        "{md}"
    );
    assert!(md.contains("need goal-mode rollouts"), "{md}");
    let st = statuses(&table);
    assert_eq!(st.len(), 7, "{table}");
    assert!(st.values().all(|s| s == "ran"), "{table}");
    assert!(table.contains("metrics.md"), "{table}");
    assert!(table.contains("open in Foxglove"), "{table}");
    // The steps carry the tokens joined from the panoramas.
    let steps = concat(&read_table(&out.join("steps")));
    assert!(steps.column_by_name("tokens").is_some());
    let before = snapshot(&out);

    // Nothing changed: every stage is skipped, no byte changes.
    let (code, table, _) = run_fixture(&out, &[]);
    assert_eq!(code, 0);
    assert!(
        statuses(&table).values().all(|s| s == "up to date"),
        "{table}"
    );
    assert_eq!(snapshot(&out), before);

    // A damaged output is redone, and only its stage.
    std::fs::write(out.join("show.png"), b"not a png").unwrap();
    std::fs::remove_dir_all(out.join("steps")).unwrap();
    let (code, table, _) = run_fixture(&out, &[]);
    assert_eq!(code, 0);
    let st = statuses(&table);
    assert_eq!(st["show"], "ran", "{table}");
    assert_eq!(st["labels"], "ran", "{table}");
    assert_eq!(st["panoramas"], "up to date", "{table}");
    assert_eq!(st["eval"], "up to date", "{table}");
    assert_eq!(snapshot(&out), before);

    // A changed flag redoes that stage and the stages that read its outputs.
    let pipe = tmp.path().join("p.toml");
    let text = std::fs::read_to_string(fixture_toml())
        .unwrap()
        .replace(
            "../fixtures",
            &root().join("fixtures").display().to_string(),
        )
        .replace("policy = \"truncate:3\"", "policy = \"truncate:2\"");
    std::fs::write(&pipe, text).unwrap();
    let set = format!("out={}", out.display());
    let (code, table, err) = run(&["run", "-q", pipe.to_str().unwrap(), "--set", &set]);
    assert_eq!(code, 0, "{err}");
    let st = statuses(&table);
    assert_eq!(st["rollouts-truncate3"], "ran", "{table}");
    assert_eq!(st["eval"], "ran", "{table}");
    assert_eq!(st["rollouts-expert"], "up to date", "{table}");
    assert_eq!(st["panoramas"], "up to date", "{table}");
}

/// Starts a pipeline and SIGKILLs it after `after`; true when it finished
/// first.
fn run_and_kill(file: &str, out: &Path, after: Duration) -> bool {
    let mut child = Command::new(env!("CARGO_BIN_EXE_alfred-prep"))
        .args(["run", "-q", file, "--set"])
        .arg(format!("out={}", out.display()))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while start.elapsed() < after {
        if let Some(status) = child.try_wait().unwrap() {
            assert!(status.success());
            return true;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap(); // SIGKILL on Unix
    child.wait().unwrap();
    false
}

/// Runs `file` to completion once, then for each plan of kill moments
/// (fractions of that run's time) kills fresh runs at those moments, runs
/// once more to the end and compares every byte with the uninterrupted run.
fn kill_and_resume(file: &str, tmp: &Path, plans: &[&[f64]]) {
    let run_to_end = |out: &Path| {
        let set = format!("out={}", out.display());
        run(&["run", "-q", file, "--set", &set])
    };
    let reference = tmp.join("reference");
    let start = Instant::now();
    let (code, table, err) = run_to_end(&reference);
    assert_eq!(code, 0, "{table}\n{err}");
    let full = start.elapsed();
    let want = snapshot(&reference);
    let want_outputs = manifest_outputs(&reference);
    let stages = std::fs::read_dir(reference.join(".state/stages"))
        .unwrap()
        .count();
    let mut killed = 0;
    let mut partial = 0;
    for (k, fractions) in plans.iter().enumerate() {
        let out = tmp.join(format!("killed-{k}"));
        for f in *fractions {
            if !run_and_kill(file, &out, full.mul_f64(*f)) {
                killed += 1;
                let records = std::fs::read_dir(out.join(".state/stages"))
                    .map(|d| d.count())
                    .unwrap_or(0);
                partial += usize::from(records > 0 && records < stages);
            }
        }
        let (code, table, err) = run_to_end(&out);
        assert_eq!(code, 0, "kills at {fractions:?}:\n{table}\n{err}");
        let got = snapshot(&out);
        assert_eq!(
            got.keys().collect::<Vec<_>>(),
            want.keys().collect::<Vec<_>>(),
            "kills at {fractions:?}: other files"
        );
        for (name, bytes) in &want {
            assert!(
                got[name] == *bytes,
                "kills at {fractions:?}: {name} differs"
            );
        }
        assert_eq!(
            manifest_outputs(&out),
            want_outputs,
            "kills at {fractions:?}"
        );
        // Nothing is left in the staging area.
        let tmp_dir = out.join(".state/tmp");
        let left: Vec<PathBuf> = std::fs::read_dir(&tmp_dir)
            .map(|d| d.map(|e| e.unwrap().path()).collect())
            .unwrap_or_default();
        assert!(left.is_empty(), "kills at {fractions:?}: left {left:?}");
    }
    eprintln!(
        "{file}: {killed} runs killed before the end, {partial} of them between stages' records"
    );
    assert!(
        killed > 0,
        "no run was killed: the test would prove nothing"
    );
}

#[test]
fn a_run_killed_at_any_moment_resumes_to_the_same_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    // Kills spread over the run, some twice in a row; panoramas takes most
    // of the time, so the later fractions land in the stages after it.
    kill_and_resume(
        &fixture_toml(),
        tmp.path(),
        &[
            &[0.05],
            &[0.2],
            &[0.4],
            &[0.6],
            &[0.8],
            &[0.9],
            &[0.95],
            &[0.98],
            &[0.3, 0.5],
            &[0.7, 0.2, 0.2],
        ],
    );
}

#[test]
fn a_run_killed_in_its_short_stages_resumes_to_the_same_bytes() {
    // The fixture pipeline without panoramas: labels, rollouts, eval and
    // show take a few milliseconds each, so kills every 4% of the run land
    // inside each of them and between their commits and records.
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(fixture_toml()).unwrap().replace(
        "../fixtures",
        &root().join("fixtures").display().to_string(),
    );
    let start = text.find("[[stage]]\nrun = \"panoramas\"").unwrap();
    let end = start + text[start..].find("\n\n").unwrap();
    let text = format!("{}{}", &text[..start], &text[end..])
        .replace("panoramas = \"${out}/panoramas\"\n", "");
    let file = tmp.path().join("short.toml");
    std::fs::write(&file, text).unwrap();
    let plans: Vec<Vec<f64>> = (1..25).map(|i| vec![i as f64 * 0.04]).collect();
    let plans: Vec<&[f64]> = plans.iter().map(Vec::as_slice).collect();
    kill_and_resume(file.to_str().unwrap(), tmp.path(), &plans);
}

#[test]
fn shards_that_read_different_data_do_not_merge() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    common::copy_tree(&common::fixture_data(), &data);
    let out = tmp.path().join("out");
    let set_data = format!("data={}", data.display());
    let go = |extra: &[&str]| {
        let mut args = vec!["--set", &set_data];
        args.extend_from_slice(extra);
        run_fixture(&out, &args)
    };
    assert_eq!(go(&["--shard", "0/2"]).0, 0);
    // An episode changes between the shard runs.
    let ep = data.join(
        "valid_unseen/pick_heat_then_place_in_recep-Egg-None-GarbageCan-10/\
         trial_T20190908_113610_425142/traj_data.json",
    );
    let mut text = std::fs::read(&ep).unwrap();
    text.extend_from_slice(b"\n");
    std::fs::write(&ep, text).unwrap();
    assert_eq!(go(&["--shard", "1/2"]).0, 0);
    let (code, table, err) = go(&["--merge", "2"]);
    assert_eq!(code, 1, "{table}\n{err}");
    assert!(err.contains("did not read the same --data"), "{err}");
    assert!(err.contains("shard 0/2: version 1\n"), "{err}");
    assert!(
        err.contains("shard 1/2: version 2 (the inputs as they are now)"),
        "{err}"
    );
    assert!(!out.join("metrics.json").exists());
    // The stale shard reruns by itself; then the merge goes through.
    let (code, table, _) = go(&["--shard", "0/2"]);
    assert_eq!(code, 0);
    assert_eq!(statuses(&table)["panoramas"], "ran", "{table}");
    let (code, table, err) = go(&["--merge", "2"]);
    assert_eq!(code, 0, "{table}\n{err}");
}

#[test]
fn shards_merge_into_the_unsharded_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let whole = tmp.path().join("whole");
    let sharded = tmp.path().join("sharded");
    assert_eq!(run_fixture(&whole, &[]).0, 0);

    // Merging before every shard is done fails and names what is missing.
    let (code, table, err) = run_fixture(&sharded, &["--shard", "1/2"]);
    assert_eq!(code, 0, "{table}\n{err}");
    let st = statuses(&table);
    assert_eq!(st["labels"], "ran");
    assert_eq!(st["eval"], "waits", "{table}");
    let (code, table, err) = run_fixture(&sharded, &["--merge", "2"]);
    assert_eq!(code, 1, "{table}");
    assert!(err.contains("shard 0/2: not run"), "{err}");
    assert!(err.contains("--shard I/2"), "{err}");

    let (code, _, err) = run_fixture(&sharded, &["--shard", "0/2", "--jobs", "1"]);
    assert_eq!(code, 0, "{err}");
    let (code, table, err) = run_fixture(&sharded, &["--merge", "2"]);
    assert_eq!(code, 0, "{table}\n{err}");
    let st = statuses(&table);
    assert_eq!(st["panoramas"], "merged", "{table}");
    assert_eq!(st["eval"], "ran", "{table}");

    // Each table folder read as one dataset is the unsharded table.
    for t in ["steps", "subgoals", "episodes", "panoramas"] {
        let names: Vec<String> = common::shards(&sharded.join(t))
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            // Shard 0 holds one valid_seen episode; shard 1 the other
            // valid_seen one and the valid_unseen one: a file per split.
            [
                "shard-00000-of-00002.part-00000-of-00001.parquet",
                "shard-00001-of-00002.part-00000-of-00002.parquet",
                "shard-00001-of-00002.part-00001-of-00002.parquet"
            ],
            "{t}"
        );
        let a = concat(&read_table(&whole.join(t)));
        let b = concat(&read_table(&sharded.join(t)));
        assert_eq!(a, b, "{t}");
    }
    // The merged rollouts and the metrics are the same bytes.
    for f in [
        "rollouts/expert.jsonl",
        "rollouts/truncate3.jsonl",
        "per_unit.parquet",
        "metrics.json",
        "metrics.md",
        "metrics.png",
        "show.png",
        "frames/valid_unseen/trial_T20190908_113610_425142.mcap",
        "info.json",
    ] {
        assert_eq!(
            std::fs::read(whole.join(f)).unwrap(),
            std::fs::read(sharded.join(f)).unwrap(),
            "{f}"
        );
    }
    // The card is the same but for the names of the files it lists, and it
    // lists every table file of the sharded output.
    let card = std::fs::read(sharded.join("README.md")).unwrap();
    assert_eq!(
        common::card_without_file_names(&std::fs::read(whole.join("README.md")).unwrap()),
        common::card_without_file_names(&card)
    );
    let card = String::from_utf8(card).unwrap();
    for t in ["steps", "subgoals", "episodes", "panoramas", "examples"] {
        for f in common::shards(&sharded.join(t)) {
            let name = format!("\"{t}/{}\"", f.file_name().unwrap().to_string_lossy());
            assert!(card.contains(&name), "{name} not in the card:\n{card}");
        }
    }
    // The manifest counts the union.
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sharded.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["stages"]["labels"]["counts"]["read"], 3);
    assert_eq!(m["stages"]["labels"]["shards"], 2);
    assert_eq!(
        m["stages"]["panoramas"]["outputs"]
            .as_array()
            .unwrap()
            .len(),
        // Three table files (a file per shard and split) and three MCAPs.
        6
    );

    // Merged again: up to date. An unsharded run replaces the shard files.
    let (_, table, _) = run_fixture(&sharded, &["--merge", "2"]);
    assert!(
        statuses(&table).values().all(|s| s == "up to date"),
        "{table}"
    );
    assert_eq!(run_fixture(&sharded, &[]).0, 0);
    assert_eq!(
        snapshot(&sharded)
            .keys()
            .filter(|k| k.contains("shard-"))
            .count(),
        // The shards' rollout files of the three rollout stages stay.
        6
    );
    assert_eq!(
        common::shards(&sharded.join("steps")).len(),
        2,
        "the unsharded run's table folder holds only its own files (one per split)"
    );
}

#[test]
fn pipeline_paths_resolve_against_the_file_and_the_working_directory() {
    let tmp = tempfile::tempdir().unwrap();
    // Run from an unrelated folder with a relative --set out.
    let out = Command::new(env!("CARGO_BIN_EXE_alfred-prep"))
        .current_dir(tmp.path())
        .args(["run", "-q", &fixture_toml(), "--set", "out=rel/out"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(tmp.path().join("rel/out/metrics.md").exists());
}

#[test]
fn a_second_run_on_the_same_output_is_refused_while_one_holds_the_lock() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    std::fs::create_dir_all(out.join(".state")).unwrap();
    let f = std::fs::File::create(out.join(".state/lock")).unwrap();
    f.lock().unwrap();
    let (code, _, err) = run_fixture(&out, &[]);
    assert_eq!(code, 1);
    assert!(err.contains("another alfred-prep run is writing"), "{err}");
    drop(f);
    assert_eq!(run_fixture(&out, &[]).0, 0);
}

#[test]
fn bad_pipeline_files_and_flags_are_clear_errors() {
    let fixture = fixture_toml();
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("bad.toml");
    std::fs::write(
        &p,
        "[vars]\ndata = \"d\"\nlayouts = \"l\"\nout = \"o\"\n[[stage]]\nrun = \"labels\"\nfrobnicate = 3\n",
    )
    .unwrap();
    let (code, _, err) = run(&["run", "-q", p.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert!(
        err.contains("stage 'labels'")
            && err.contains("--frobnicate")
            && err.contains("nothing was run"),
        "{err}"
    );

    let (code, _, err) = run(&["run", &fixture, "--set", "nope=1"]);
    assert_eq!(code, 1);
    assert!(err.contains("--set nope: no such variable"), "{err}");
    let (code, _, err) = run(&["run", &fixture, "--shard", "2/2"]);
    assert_eq!(code, 1);
    assert!(err.contains("0 <= I < N"), "{err}");
    let (code, _, err) = run(&["run", "/nonexistent/p.toml"]);
    assert_eq!(code, 1);
    assert!(err.contains("/nonexistent/p.toml"), "{err}");
    let snp = root().join("pipelines/stack_and_place.toml");
    let (code, _, err) = run(&["run", snp.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert!(err.contains("pass --set data="), "{err}");
}

#[test]
fn rejected_episodes_give_exit_code_3_on_every_run_and_the_rest_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("alfred");
    common::copy_tree(&common::fixture_data(), &data);
    let bad = data.join("valid_seen/pick_two_obj_and_place-Bad-None-Sofa-1/trial_T0");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::write(bad.join("traj_data.json"), b"{\"task_id\": ").unwrap();
    let out = tmp.path().join("out");
    let set = format!("data={}", data.display());
    for pass in ["first", "second"] {
        let (code, table, err) = run_fixture(&out, &["--set", &set]);
        assert_eq!(code, 3, "{pass} run:\n{table}\n{err}");
        let st = statuses(&table);
        let want = if pass == "first" { "ran" } else { "up to date" };
        assert!(st.values().all(|s| s == want), "{pass} run:\n{table}");
        assert!(table.contains("exit code 3"), "{table}");
    }
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("manifest.json")).unwrap()).unwrap();
    let errors = m["stages"]["labels"]["counts"]["errors"]
        .as_array()
        .unwrap();
    assert_eq!(errors.len(), 1);
    assert!(errors[0]["path"].as_str().unwrap().contains("trial_T0"));
    assert_eq!(concat(&read_table(&out.join("episodes"))).num_rows(), 4);
    assert!(out.join("metrics.md").exists());
}

/// A setting that changes what the stages read (`--max-file-mb`) is part
/// of every stage's fingerprint: after it changes, no stage that reads the
/// episodes says "up to date", and the episode the cap now rejects is
/// rejected (exit 3).
#[test]
fn a_changed_read_limit_reruns_every_stage_that_reads_episodes() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("alfred");
    common::copy_tree(&common::fixture_data(), &data);
    // One episode padded past 1 MB (trailing whitespace: still the same JSON).
    let big = data.join(
        "valid_unseen/pick_heat_then_place_in_recep-Egg-None-GarbageCan-10/trial_T20190908_113610_425142/traj_data.json",
    );
    let mut bytes = std::fs::read(&big).unwrap();
    bytes.resize(2 << 20, b' ');
    std::fs::write(&big, bytes).unwrap();
    let pipe = tmp.path().join("p.toml");
    let text = std::fs::read_to_string(fixture_toml())
        .unwrap()
        .replace(
            "../fixtures/layouts",
            &root().join("fixtures/layouts").display().to_string(),
        )
        .replace("../fixtures/alfred", &data.display().to_string());
    std::fs::write(&pipe, text).unwrap();
    let out = tmp.path().join("out");
    let set = format!("out={}", out.display());
    let p = pipe.to_str().unwrap();
    let (code, table, err) = run(&["run", "-q", p, "--set", &set]);
    assert_eq!(code, 0, "{table}\n{err}");

    let (code, table, err) = run(&["run", "-q", p, "--set", &set, "--max-file-mb", "1"]);
    let st = statuses(&table);
    assert_eq!(st.len(), 7, "{table}");
    for (stage, status) in &st {
        assert_ne!(
            status, "up to date",
            "{stage} after --max-file-mb 1:\n{table}"
        );
    }
    assert_eq!(code, 3, "the 2 MB episode is rejected now:\n{table}\n{err}");
    assert!(err.contains("too_large"), "{err}");

    // The same setting again: everything is up to date.
    let (code, table, _) = run(&["run", "-q", p, "--set", &set, "--max-file-mb", "1"]);
    assert_eq!(code, 3, "{table}");
    assert!(
        statuses(&table).values().all(|s| s == "up to date"),
        "{table}"
    );
}
