//! Hostile and careless input at the process boundary (contract §1,
//! "data safety"): each case names the file and the reason, never panics,
//! never blocks, and leaves the rest of the run alone.

mod common;

use common::*;
use std::path::Path;

const EPISODE: &str = "valid_seen/pick_and_place_simple-SprayBottle-None-Toilet-418/trial_T20190906_190942_706186/traj_data.json";

/// A copy of the fixture's data tree to break.
fn data_copy() -> tempfile::TempDir {
    let d = tempfile::tempdir().unwrap();
    copy_tree(&fixture_data(), d.path());
    d
}

/// Adds a trial folder to the data tree whose `traj_data.json` is made by `make`.
fn add_trial(data: &Path, trial: &str, make: impl FnOnce(&Path)) {
    let dir = data
        .join("valid_seen/pick_and_place_simple-Bad-None-Sofa-1")
        .join(trial);
    std::fs::create_dir_all(&dir).unwrap();
    make(&dir.join("traj_data.json"));
}

/// The episode's text with `from` replaced by `to` (which must occur).
fn edited(from: &str, to: &str) -> String {
    let text = std::fs::read_to_string(fixture_data().join(EPISODE)).unwrap();
    assert!(text.contains(from), "{from} not in the fixture episode");
    text.replacen(from, to, 1)
}

fn reason_of(out: &Path, trial: &str) -> String {
    let m = alfred_prep::io::manifest::read(out).unwrap();
    let errors = m["stages"]["labels"]["counts"]["errors"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    errors
        .iter()
        .find(|e| e["path"].as_str().unwrap_or("").contains(trial))
        .map(|e| e["reason"].as_str().unwrap().to_string())
        .unwrap_or_else(|| panic!("{trial} not among the errors: {errors:?}"))
}

#[test]
fn traj_files_that_are_not_regular_files_are_unreadable_and_never_block() {
    let data = data_copy();
    add_trial(data.path(), "trial_fifo", |p| {
        let c = std::ffi::CString::new(p.to_str().unwrap()).unwrap();
        // mkfifo(3) through the C library std links anyway.
        extern "C" {
            fn mkfifo(path: *const std::ffi::c_char, mode: u32) -> i32;
        }
        assert_eq!(unsafe { mkfifo(c.as_ptr(), 0o644) }, 0);
    });
    add_trial(data.path(), "trial_folder", |p| {
        std::fs::create_dir_all(p).unwrap()
    });
    add_trial(data.path(), "trial_dangling", |p| {
        std::os::unix::fs::symlink("/nonexistent/traj_data.json", p).unwrap()
    });
    add_trial(data.path(), "trial_loop", |p| {
        std::os::unix::fs::symlink(p, p).unwrap()
    });
    add_trial(data.path(), "trial_missing", |_| {});
    let out = tempfile::tempdir().unwrap();
    let (code, err) = labels(data.path(), out.path(), &[]);
    assert_eq!(code, 3, "{err}");
    for trial in [
        "trial_fifo",
        "trial_folder",
        "trial_dangling",
        "trial_loop",
        "trial_missing",
    ] {
        assert_eq!(reason_of(out.path(), trial), "unreadable", "{trial}");
        assert!(err.contains(trial), "{trial} named on stderr: {err}");
    }
    assert!(err.contains("a FIFO"), "{err}");
    assert!(err.contains("a folder"), "{err}");
}

#[test]
fn validity_gaps_of_spec_1() {
    let data = data_copy();
    let cases = [
        // A coordinate beyond f64 is valid JSON and a bad coordinate.
        (
            "trial_huge",
            edited("\"x\": ", "\"x\": 1e400, \"x_was\": "),
            "bad_coordinate",
        ),
        // A valid-split episode without a plan is not the test splits' skip.
        (
            "trial_noplan",
            edited("\"plan\": {", "\"plan_gone\": {"),
            "bad_field",
        ),
    ];
    for (trial, text, _) in &cases {
        add_trial(data.path(), trial, |p| std::fs::write(p, text).unwrap());
    }
    // high_idx going back: the second low action claims subgoal 0 after 1.
    let text = std::fs::read_to_string(fixture_data().join(EPISODE)).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let mut v2 = v.clone();
    let low = v2["plan"]["low_actions"].as_array_mut().unwrap();
    let last = low.len() - 1;
    low[last]["high_idx"] = serde_json::json!(0);
    add_trial(data.path(), "trial_back", |p| {
        std::fs::write(p, serde_json::to_string(&v2).unwrap()).unwrap()
    });
    // An object position beyond f32: panoramas formats ids from it.
    let mut v3 = v.clone();
    v3["scene"]["object_poses"][0]["position"]["x"] = serde_json::json!(1e39);
    add_trial(data.path(), "trial_f32", |p| {
        std::fs::write(p, serde_json::to_string(&v3).unwrap()).unwrap()
    });
    let out = tempfile::tempdir().unwrap();
    let (code, err) = labels(data.path(), out.path(), &[]);
    assert_eq!(code, 3, "{err}");
    for (trial, _, reason) in &cases {
        assert_eq!(reason_of(out.path(), trial), *reason, "{trial}");
    }
    assert_eq!(reason_of(out.path(), "trial_back"), "high_idx_out_of_range");
    // The object-pose coordinate is a bad coordinate for labels too
    // (contract §1's coordinate rule holds for every stage).
    assert_eq!(reason_of(out.path(), "trial_f32"), "bad_coordinate");
    // panoramas reads the object poses: a bad coordinate, no panic.
    let (code, _, err) = run(&[
        "panoramas",
        "-q",
        "--data",
        data.path().to_str().unwrap(),
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert_eq!(code, 3, "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        err.contains("trial_f32") && err.contains("bad_coordinate"),
        "{err}"
    );
}

#[test]
fn files_over_the_cap_are_too_large_without_being_read() {
    let data = data_copy();
    // 1.5 MB of white space: valid JSON, over a 1 MB cap.
    let text = edited("{", &format!("{{{}", " ".repeat(3 << 19)));
    add_trial(data.path(), "trial_big", |p| {
        std::fs::write(p, &text).unwrap()
    });
    let out = tempfile::tempdir().unwrap();
    let (code, err) = labels(data.path(), out.path(), &["--max-file-mb", "1"]);
    assert_eq!(code, 3, "{err}");
    assert_eq!(reason_of(out.path(), "trial_big"), "too_large");
    // The default cap (64 MB) reads it: it is a copy of a fixture episode,
    // first in path order, so that episode is now the duplicate.
    let out = tempfile::tempdir().unwrap();
    let (code, err) = labels(data.path(), out.path(), &[]);
    assert_eq!(code, 3, "{err}");
    assert_eq!(
        reason_of(out.path(), "SprayBottle-None-Toilet-418"),
        "duplicate_task_id"
    );
}

#[test]
fn data_must_hold_split_folders() {
    let out = tempfile::tempdir().unwrap();
    let (code, err) = labels(&fixture_data().join("valid_seen"), out.path(), &[]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("holds no ALFRED split folder"), "{err}");
    assert!(err.contains("pass the folder above the split"), "{err}");
    assert!(!out.path().join("steps").exists());
}

#[test]
fn one_writer_per_output_folder() {
    let out = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(out.path().join(".state")).unwrap();
    let lock = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(out.path().join(".state/lock"))
        .unwrap();
    lock.try_lock().unwrap();
    let (code, err) = labels(&fixture_data(), out.path(), &[]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("another alfred-prep run is writing"), "{err}");
    assert!(!out.path().join("steps").exists());
    drop(lock);
    let (code, err) = labels(&fixture_data(), out.path(), &[]);
    assert_eq!(code, 0, "{err}");
}

#[test]
fn a_table_folder_the_user_made_is_not_replaced() {
    let out = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(out.path().join("steps")).unwrap();
    std::fs::write(out.path().join("steps/mine.txt"), b"mine").unwrap();
    let (code, err) = labels(&fixture_data(), out.path(), &[]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("not written by alfred-prep"), "{err}");
    assert_eq!(
        std::fs::read(out.path().join("steps/mine.txt")).unwrap(),
        b"mine"
    );
}

#[test]
fn jobs_out_of_range_is_a_usage_error() {
    let out = tempfile::tempdir().unwrap();
    for bad in ["0", "100000"] {
        let (code, err) = labels(&fixture_data(), out.path(), &["--jobs", bad]);
        assert_eq!(code, 1, "{err}");
        assert!(err.contains("must be 1 to 256"), "{err}");
    }
    assert!(!out.path().join("steps").exists());
}

/// Every file under `dir` with its bytes.
fn tree(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().display().to_string();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn outputs_never_land_on_inputs() {
    let data = data_copy();
    let d = data.path();
    let layouts = root().join("fixtures/layouts");
    let before = tree(d);
    let episode = d.join(EPISODE);
    let e = episode.to_str().unwrap();
    let ds = d.to_str().unwrap();
    let ls = layouts.to_str().unwrap();
    let inside = d.join("valid_seen/out");
    let inside = inside.to_str().unwrap();
    let in_layouts = layouts.join("out.png");
    let in_layouts = in_layouts.to_str().unwrap();
    let dotdot = format!("{ds}/valid_seen/../out");
    let show = |out| {
        let id = "trial_T20190906_190942_706186";
        vec![
            "show",
            "--data",
            ds,
            "--layouts",
            ls,
            "--task-id",
            id,
            "--out",
            out,
        ]
    };
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["rollouts", "--data", ds, "--out", e],
            "is inside --data",
        ),
        (show(e), "is inside --data"),
        (show(in_layouts), "is inside --layouts"),
        (
            vec![
                "calibrate",
                "--data",
                ds,
                "--layouts",
                ls,
                "--fit-splits",
                "valid_seen",
                "--out",
                e,
            ],
            "is inside --data",
        ),
        (
            vec![
                "calibrate",
                "--data",
                ds,
                "--layouts",
                ls,
                "--fit-splits",
                "valid_seen",
                "--out",
                "/dev/null",
                "--samples-out",
                e,
            ],
            "--samples-out is inside --data",
        ),
        (
            vec!["labels", "--data", ds, "--out", inside],
            "is inside --data",
        ),
        (
            vec!["labels", "--data", ds, "--out", ds],
            "is the --data folder",
        ),
        (
            vec!["labels", "--data", ds, "--out", &dotdot],
            "is inside --data",
        ),
        (
            vec!["panoramas", "--data", ds, "--layouts", ls, "--out", inside],
            "is inside --data",
        ),
        (
            vec![
                "eval",
                "--data",
                ds,
                "--layouts",
                ls,
                "--rollouts",
                e,
                "--out",
                inside,
            ],
            "is inside --data",
        ),
    ];
    for (args, want) in cases {
        let (code, _, err) = run(&args);
        assert_eq!(code, 1, "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(
            err.contains("never writes onto its inputs"),
            "{args:?}: {err}"
        );
    }
    assert!(tree(d) == before, "the data tree changed");
    // An input inside the output folder stays legal.
    let out = tempfile::tempdir().unwrap();
    let o = out.path().to_str().unwrap();
    let (code, _, err) = run(&["panoramas", "-q", "--data", ds, "--layouts", ls, "--out", o]);
    assert_eq!(code, 0, "{err}");
    let pano = out.path().join("panoramas");
    let (code, err) = labels(d, out.path(), &["--panoramas", pano.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
}

#[test]
fn eval_rejects_a_name_given_twice() {
    let out = tempfile::tempdir().unwrap();
    let r = out.path().join("r.jsonl");
    std::fs::write(&r, b"").unwrap();
    let r = r.to_str().unwrap();
    let o = out.path().join("o");
    let (code, _, err) = run(&[
        "eval",
        "--rollouts",
        r,
        "--rollouts",
        r,
        "--name",
        "a",
        "--name",
        "a",
        "--out",
        o.to_str().unwrap(),
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("--name a is given twice"), "{err}");
    assert!(!o.exists());
}

#[test]
fn a_mistake_in_a_late_stage_stops_the_pipeline_before_its_first_stage() {
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(root().join("pipelines/fixture.toml"))
        .unwrap()
        .replace(
            "../fixtures",
            &root().join("fixtures").display().to_string(),
        )
        .replace("task_id = ", "taskid = ");
    let file = tmp.path().join("typo.toml");
    std::fs::write(&file, text).unwrap();
    let out = tmp.path().join("out");
    let set = format!("out={}", out.display());
    let (code, _, err) = run(&["run", "-q", file.to_str().unwrap(), "--set", &set]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("stage 'show'"), "{err}");
    assert!(err.contains("nothing was run"), "{err}");
    assert!(err.contains("--taskid"), "{err}");
    assert!(!out.join("panoramas").exists(), "stage 1 ran");
}

#[test]
fn a_full_disk_leaves_no_temporary_files_beside_the_outputs() {
    // A file-size limit with SIGXFSZ ignored makes every write past 1 KiB
    // fail as a full disk does (EFBIG instead of ENOSPC).
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("show.png");
    std::fs::write(&out, b"old picture").unwrap();
    let script = format!(
        "trap '' XFSZ; ulimit -f 1; exec '{}' show --data '{}' --layouts '{}' \
         --task-id trial_T20190906_190942_706186 --out '{}'",
        env!("CARGO_BIN_EXE_alfred-prep"),
        fixture_data().display(),
        root().join("fixtures/layouts").display(),
        out.display()
    );
    let o = std::process::Command::new("sh")
        .args(["-c", &script])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains(".show.png.tmp-"), "{err}");
    let names: Vec<String> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["show.png"], "leftovers");
    assert_eq!(std::fs::read(&out).unwrap(), b"old picture");
}

#[test]
fn mcap_names_never_collide() {
    let data = data_copy();
    let d = data.path();
    let episode = |id: &str| {
        edited(
            "\"task_id\": \"trial_T20190906_190942_706186\"",
            &format!("\"task_id\": \"{id}\""),
        )
    };
    add_trial(d, "trial a", |p| std::fs::write(p, episode("t1")).unwrap());
    add_trial(d, "trial_A", |p| std::fs::write(p, episode("t2")).unwrap());
    // The fixture's trial name again, under another task folder.
    let again =
        d.join("valid_seen/pick_and_place_simple-Other-None-Sofa-2/trial_T20190906_190942_706186");
    std::fs::create_dir_all(&again).unwrap();
    std::fs::write(again.join("traj_data.json"), episode("t3")).unwrap();
    let out = tempfile::tempdir().unwrap();
    let (code, _, err) = run(&[
        "panoramas",
        "-q",
        "--data",
        d.to_str().unwrap(),
        "--layouts",
        root().join("fixtures/layouts").to_str().unwrap(),
        "--out",
        out.path().to_str().unwrap(),
        "--frames",
        "mcap",
    ]);
    assert_eq!(code, 0, "{err}");
    let mut names: Vec<String> = std::fs::read_dir(out.path().join("frames/valid_seen"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    // Five valid_seen episodes, five files: the two fixture ones keep
    // their plain names only where no other trial shares them.
    assert_eq!(names.len(), 5, "{names:?}");
    assert!(
        names.contains(&"trial_T20190909_002950_338362.mcap".to_string()),
        "{names:?}"
    );
    for stem in ["trial_a.", "trial_A.", "trial_T20190906_190942_706186."] {
        let n = names
            .iter()
            .filter(|n| n.starts_with(stem) && n.len() == stem.len() + 13)
            .count();
        assert!(n >= 1, "{stem} {names:?}");
    }
    let m = alfred_prep::io::manifest::read(out.path()).unwrap();
    let listed = m["stages"]["panoramas"]["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|o| {
            o["path"]
                .as_str()
                .unwrap()
                .starts_with("frames/valid_seen/")
        })
        .count();
    assert_eq!(listed, 5);
}

#[test]
fn an_episode_whose_annotations_all_fail_is_not_ok() {
    let data = data_copy();
    let text = std::fs::read_to_string(fixture_data().join(EPISODE)).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    for a in v["turk_annotations"]["anns"].as_array_mut().unwrap() {
        a["high_descs"].as_array_mut().unwrap().pop();
    }
    v["task_id"] = serde_json::json!("trial_noann");
    add_trial(data.path(), "trial_noann", |p| {
        std::fs::write(p, v.to_string()).unwrap()
    });
    let out = tempfile::tempdir().unwrap();
    let (code, err) = labels(data.path(), out.path(), &[]);
    assert_eq!(code, 0, "{err}");
    let eps = concat(&read_table(&out.path().join("episodes")));
    use arrow::array::AsArray;
    let ids = eps.column_by_name("task_id").unwrap().as_string::<i32>();
    let status = eps.column_by_name("status").unwrap().as_string::<i32>();
    let i = (0..eps.num_rows())
        .find(|&i| ids.value(i) == "trial_noann")
        .unwrap();
    assert_eq!(status.value(i), "high_descs_mismatch");
    assert_eq!(
        (0..eps.num_rows())
            .filter(|&i| status.value(i) == "ok")
            .count(),
        3
    );
}

#[test]
fn a_readme_of_the_users_is_never_replaced_by_the_dataset_card() {
    let out = tempfile::tempdir().unwrap();
    std::fs::write(out.path().join("README.md"), b"my notes").unwrap();
    let (code, err) = labels(&fixture_data(), out.path(), &[]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("the dataset card (README.md, info.json) was not written"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(out.path().join("README.md")).unwrap(),
        b"my notes"
    );
    assert!(!out.path().join("info.json").exists());
    // Its own card it rewrites.
    let out = tempfile::tempdir().unwrap();
    assert_eq!(labels(&fixture_data(), out.path(), &[]).0, 0);
    let card = std::fs::read(out.path().join("README.md")).unwrap();
    assert!(card.starts_with(b"---\nconfigs:\n- config_name: steps\n  default: true\n"));
    assert_eq!(labels(&fixture_data(), out.path(), &[]).0, 0);
    assert_eq!(std::fs::read(out.path().join("README.md")).unwrap(), card);
}

#[test]
fn labels_without_panoramas_empty_the_examples_of_an_earlier_run() {
    let out = tempfile::tempdir().unwrap();
    let o = out.path().to_str().unwrap();
    let (code, _, err) = run(&["panoramas", "-q", "--out", o]);
    assert_eq!(code, 0, "{err}");
    let pano = out.path().join("panoramas");
    let (code, err) = labels(
        &fixture_data(),
        out.path(),
        &["--panoramas", pano.to_str().unwrap()],
    );
    assert_eq!(code, 0, "{err}");
    assert_eq!(shards(&out.path().join("examples")).len(), 2);
    let (code, err) = labels(&fixture_data(), out.path(), &[]);
    assert_eq!(code, 0, "{err}");
    assert!(shards(&out.path().join("examples")).is_empty());
    let info = std::fs::read_to_string(out.path().join("info.json")).unwrap();
    assert!(!info.contains("\"examples\""), "{info}");
    // A folder of the user's named examples is not touched.
    let out = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(out.path().join("examples")).unwrap();
    std::fs::write(out.path().join("examples/mine.py"), b"x").unwrap();
    assert_eq!(labels(&fixture_data(), out.path(), &[]).0, 0);
    assert_eq!(
        std::fs::read(out.path().join("examples/mine.py")).unwrap(),
        b"x"
    );
}

#[test]
fn a_damaged_table_beside_the_outputs_keeps_the_old_card_and_the_run_goes_on() {
    let out = tempfile::tempdir().unwrap();
    assert_eq!(labels(&fixture_data(), out.path(), &[]).0, 0);
    let card = std::fs::read(out.path().join("README.md")).unwrap();
    // An earlier panoramas table, damaged since (it is ours: its marker).
    std::fs::create_dir_all(out.path().join("panoramas")).unwrap();
    std::fs::write(
        out.path().join("panoramas/part-00000-of-00001.parquet"),
        b"not parquet",
    )
    .unwrap();
    let (code, err) = labels(&fixture_data(), out.path(), &[]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("the dataset card was not rewritten"), "{err}");
    assert!(
        err.contains("panoramas/part-00000-of-00001.parquet"),
        "{err}"
    );
    assert_eq!(std::fs::read(out.path().join("README.md")).unwrap(), card);
}

/// Kind 8: an empty selection never replaces tables with empty ones.
#[test]
fn an_empty_split_list_is_refused_and_the_tables_stay() {
    let out = tempfile::tempdir().unwrap();
    let (code, err) = labels(&fixture_data(), out.path(), &[]);
    assert_eq!(code, 0, "{err}");
    let before = tree(out.path());
    for splits in ["", ",", " , "] {
        let (code, err) = labels(&fixture_data(), out.path(), &["--splits", splits]);
        assert_eq!(code, 1, "--splits {splits:?}: {err}");
        assert!(err.contains("--splits names no split"), "{err}");
    }
    let after = tree(out.path());
    for (k, v) in &before {
        if !k.starts_with(".state") {
            assert_eq!(after.get(k), Some(v), "{k} changed");
        }
    }
}

/// Kind 9: two rollout files with the same stem need their own names.
#[test]
fn rollout_sets_with_the_same_default_name_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    std::fs::create_dir_all(&a).unwrap();
    std::fs::create_dir_all(&b).unwrap();
    for d in [&a, &b] {
        let f = d.join("run.jsonl");
        let (code, _, err) = run(&["rollouts", "--out", f.to_str().unwrap()]);
        assert_eq!(code, 0, "{err}");
    }
    let out = tmp.path().join("eval");
    let (fa, fb) = (a.join("run.jsonl"), b.join("run.jsonl"));
    let (code, _, err) = run(&[
        "eval",
        "--rollouts",
        fa.to_str().unwrap(),
        "--rollouts",
        fb.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("would both be named run"), "{err}");
    assert!(!out.join("metrics.md").exists());
    // Named, they are two sets.
    let (code, _, err) = run(&[
        "eval",
        "--rollouts",
        fa.to_str().unwrap(),
        "--rollouts",
        fb.to_str().unwrap(),
        "--name",
        "a",
        "--name",
        "b",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
}

/// Kind 14: a name with `|` or a line break keeps the metrics table whole.
#[test]
fn set_names_are_escaped_in_the_metrics_table() {
    let tmp = tempfile::tempdir().unwrap();
    let f = tmp.path().join("r.jsonl");
    let (code, _, err) = run(&["rollouts", "--out", f.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let out = tmp.path().join("eval");
    let (code, _, err) = run(&[
        "eval",
        "--rollouts",
        f.to_str().unwrap(),
        "--name",
        "a|b\nc",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let md = std::fs::read_to_string(out.join("metrics.md")).unwrap();
    let row = md.lines().find(|l| l.starts_with("| a")).unwrap();
    assert!(row.starts_with("| a\\|b c |"), "{row}");
    let header = md.lines().find(|l| l.starts_with("| Rollouts |")).unwrap();
    let cells = |l: &str| l.replace("\\|", "").matches('|').count();
    assert_eq!(cells(row), cells(header), "{row}\n{header}");
}

/// Kinds 11 and 14: an input that is not a regular file, or is larger than
/// the cap, is an error naming it; nothing waits on a FIFO or reads
/// /dev/zero forever.
#[test]
fn unbounded_or_special_inputs_are_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let fifo = tmp.path().join("fifo.jsonl");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap();
    assert!(made.success());
    let out = tmp.path().join("eval");
    for input in ["/dev/zero", fifo.to_str().unwrap()] {
        let (code, _, err) = run(&["eval", "--rollouts", input, "--out", out.to_str().unwrap()]);
        assert_eq!(code, 1, "{input}: {err}");
        assert!(
            err.contains(input) && err.contains("not a regular file"),
            "{err}"
        );
    }
    // A grid or a size table over the cap, a layout over the cap.
    let big = tmp.path().join("big.json");
    std::fs::write(&big, vec![b' '; 2 << 20]).unwrap();
    let r = tmp.path().join("r.jsonl");
    assert_eq!(run(&["rollouts", "--out", r.to_str().unwrap()]).0, 0);
    let (code, _, err) = run(&[
        "eval",
        "--rollouts",
        r.to_str().unwrap(),
        "--grid",
        big.to_str().unwrap(),
        "--max-file-mb",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("big.json") && err.contains("cap"), "{err}");
    let pano = tmp.path().join("pano");
    let (code, _, err) = run(&[
        "panoramas",
        "--sizes",
        big.to_str().unwrap(),
        "--max-file-mb",
        "1",
        "--out",
        pano.to_str().unwrap(),
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("big.json") && err.contains("cap"), "{err}");
    let layouts = tmp.path().join("layouts");
    copy_tree(&root().join("fixtures/layouts"), &layouts);
    let mut npy = std::fs::read(layouts.join("FloorPlan8-layout.npy")).unwrap();
    npy.resize(2 << 20, 0);
    std::fs::write(layouts.join("FloorPlan8-layout.npy"), npy).unwrap();
    let (code, _, err) = run(&[
        "panoramas",
        "--layouts",
        layouts.to_str().unwrap(),
        "--max-file-mb",
        "1",
        "--out",
        pano.to_str().unwrap(),
    ]);
    assert_eq!(code, 3, "{err}");
    assert!(
        err.contains("FloorPlan8-layout.npy") && err.contains("cap"),
        "{err}"
    );
}

/// Kind 14: a folder under --data that is not a split is named, not
/// skipped without a word.
#[test]
fn folders_that_are_not_splits_are_named() {
    let data = data_copy();
    std::fs::create_dir_all(data.path().join("valid_sene/x")).unwrap();
    let out = tempfile::tempdir().unwrap();
    let (code, err) = labels(data.path(), out.path(), &[]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("not read") && err.contains("valid_sene"),
        "{err}"
    );
}

/// Kind 1: an input that is one of OUT's own table folders is never
/// replaced, whoever claims it.
#[test]
fn an_input_inside_a_table_folder_of_out_is_refused() {
    let out = tempfile::tempdir().unwrap();
    let (code, err) = labels(&fixture_data(), out.path(), &[]);
    assert_eq!(code, 0, "{err}");
    // The user fills OUT/episodes with episodes and labels them into OUT.
    let episodes = out.path().join("episodes");
    std::fs::remove_dir_all(&episodes).unwrap();
    copy_tree(&fixture_data(), &episodes);
    let before = tree(&episodes);
    let (code, err) = labels(&episodes, out.path(), &[]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("overlap") && err.contains("never writes"),
        "{err}"
    );
    assert_eq!(tree(&episodes), before, "the user's episodes are intact");
}

/// Kinds 2 and 6: a pipeline whose stage writes into another stage's input,
/// or reads what a later stage writes, is refused before anything runs.
#[test]
fn a_pipeline_that_writes_onto_an_input_or_reads_ahead_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let layouts = tmp.path().join("layouts");
    copy_tree(&root().join("fixtures/layouts"), &layouts);
    let before = tree(&layouts);
    let head = format!(
        "[vars]\ndata = \"{}\"\nlayouts = \"{}\"\nout = \"{}\"\n",
        fixture_data().display(),
        layouts.display(),
        tmp.path().join("out").display()
    );
    let onto = format!(
        "{head}[[stage]]\nrun = \"rollouts\"\ndata = \"${{data}}\"\nout = \"${{layouts}}/r.jsonl\"\n\
         [[stage]]\nrun = \"eval\"\ndata = \"${{data}}\"\nlayouts = \"${{layouts}}\"\nrollouts = [\"${{layouts}}/r.jsonl\"]\nout = \"${{out}}\"\n"
    );
    let ahead = format!(
        "{head}[[stage]]\nrun = \"labels\"\ndata = \"${{data}}\"\nout = \"${{out}}\"\npanoramas = \"${{out}}/panoramas\"\n\
         [[stage]]\nrun = \"panoramas\"\ndata = \"${{data}}\"\nlayouts = \"${{layouts}}\"\nout = \"${{out}}\"\n"
    );
    for (text, want) in [
        (onto, "inside the --layouts"),
        (ahead, "which stage 'panoramas' writes later"),
    ] {
        let p = tmp.path().join("p.toml");
        std::fs::write(&p, text).unwrap();
        let (code, _, err) = run(&["run", "-q", p.to_str().unwrap()]);
        assert_eq!(code, 1, "{err}");
        assert!(err.contains(want), "{err}");
        assert!(!tmp.path().join("out").exists(), "nothing was run");
    }
    assert_eq!(tree(&layouts), before, "the layouts are intact");
}

/// Kind 13: wrong inputs are found before the first episode and before
/// anything is written.
#[test]
fn wrong_inputs_are_found_before_anything_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let o = out.to_str().unwrap();
    // A layouts folder without layouts: one error, not one per episode.
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let (code, _, err) = run(&[
        "panoramas",
        "-q",
        "--layouts",
        empty.to_str().unwrap(),
        "--out",
        o,
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("holds no FloorPlanN-layout.npy"), "{err}");
    assert_eq!(err.matches("bad_layout").count(), 0, "{err}");
    assert!(!out.exists(), "nothing was written");
    // A pipeline whose data does not exist leaves no lock and no folders.
    let missing = tmp.path().join("missing");
    let set_data = format!("data={}", missing.display());
    let set_out = format!("out={o}");
    let file = root().join("pipelines/fixture.toml");
    let (code, _, err) = run(&[
        "run",
        "-q",
        file.to_str().unwrap(),
        "--set",
        &set_data,
        "--set",
        &set_out,
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("no such file or folder"), "{err}");
    assert!(
        !out.exists(),
        "nothing was written: {:?}",
        std::fs::read_dir(&out).ok().map(|d| d.count())
    );
}

/// Kind 7: panoramas of other episodes: each episode without views is
/// rejected by name, and a folder that matches none is exit 1.
#[test]
fn panoramas_of_other_episodes_are_named_and_a_folder_of_none_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let pano_out = tmp.path().join("p");
    // Panoramas of valid_unseen only.
    let (code, _, err) = run(&[
        "panoramas",
        "-q",
        "--splits",
        "valid_unseen",
        "--out",
        pano_out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let pano = pano_out.join("panoramas");
    let out = tmp.path().join("o");
    let (code, err) = labels(
        &fixture_data(),
        &out,
        &["--panoramas", pano.to_str().unwrap()],
    );
    assert_eq!(code, 3, "{err}");
    assert_eq!(err.matches(": no_panorama:").count(), 2, "{err}");
    let (code, err) = labels(
        &fixture_data(),
        &tmp.path().join("o2"),
        &[
            "--panoramas",
            pano.to_str().unwrap(),
            "--splits",
            "valid_seen",
        ],
    );
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("no views of any of the 2 episodes"), "{err}");
    assert!(!tmp.path().join("o2/examples").exists());
    // The wrong folder says which one was expected.
    for wrong in [pano_out.clone(), out.join("steps")] {
        let (code, err) = labels(
            &fixture_data(),
            &tmp.path().join("o3"),
            &["--panoramas", wrong.to_str().unwrap()],
        );
        assert_eq!(code, 1, "{err}");
        assert!(err.contains("usually OUT/panoramas"), "{err}");
    }
}

/// Kind 10: variables that double each other stop with a message.
#[test]
fn doubling_variables_are_bounded() {
    let tmp = tempfile::tempdir().unwrap();
    let mut text = format!(
        "[vars]\ndata = \"{}\"\nlayouts = \"l\"\nout = \"${{a40}}\"\na0 = \"xxxxxxxxxxxxxxxx\"\n",
        fixture_data().display()
    );
    for i in 1..=40 {
        text += &format!("a{i} = \"${{a{}}}${{a{}}}\"\n", i - 1, i - 1);
    }
    text += "[[stage]]\nrun = \"labels\"\ndata = \"${data}\"\nout = \"${out}\"\n";
    let p = tmp.path().join("p.toml");
    std::fs::write(&p, text).unwrap();
    let (code, _, err) = run(&["run", "-q", p.to_str().unwrap()]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("more than 65536 bytes") && err.contains("p.toml"),
        "{err}"
    );
}

/// Kind 5: an episode edited behind a symlinked split folder reruns the
/// stage that reads it.
#[test]
fn an_episode_edited_behind_a_symlink_reruns_its_stage() {
    let tmp = tempfile::tempdir().unwrap();
    let real = tmp.path().join("real");
    copy_tree(&fixture_data(), &real);
    let data = tmp.path().join("data");
    std::fs::create_dir_all(&data).unwrap();
    std::os::unix::fs::symlink(real.join("valid_seen"), data.join("valid_seen")).unwrap();
    std::os::unix::fs::symlink(real.join("valid_unseen"), data.join("valid_unseen")).unwrap();
    let p = tmp.path().join("p.toml");
    std::fs::write(
        &p,
        format!(
            "[vars]\ndata = \"{}\"\nlayouts = \"l\"\nout = \"{}\"\n[[stage]]\nrun = \"labels\"\ndata = \"${{data}}\"\nout = \"${{out}}\"\n",
            data.display(),
            tmp.path().join("out").display()
        ),
    )
    .unwrap();
    let (code, table, err) = run(&["run", "-q", p.to_str().unwrap()]);
    assert_eq!(code, 0, "{table}{err}");
    let (_, table, _) = run(&["run", "-q", p.to_str().unwrap()]);
    assert!(table.contains("up to date"), "{table}");
    // Edit an episode through the real path: one annotation's text.
    let ep = real.join(EPISODE);
    let text = std::fs::read_to_string(&ep).unwrap();
    let edited_text = text.replacen("\"task_desc\": \"", "\"task_desc\": \"Edited: ", 1);
    assert_ne!(text, edited_text);
    std::fs::write(&ep, edited_text).unwrap();
    let (code, table, err) = run(&["run", "-q", p.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(
        !table.contains("up to date"),
        "the edit behind the link was seen:\n{table}"
    );
}

/// Kind 3: a table folder replaced whole never takes a user's file with it.
#[test]
fn a_users_file_in_a_table_folder_stops_the_commit() {
    let out = tempfile::tempdir().unwrap();
    let (code, err) = labels(&fixture_data(), out.path(), &[]);
    assert_eq!(code, 0, "{err}");
    let mine = out.path().join("steps/my_analysis.csv");
    std::fs::write(&mine, "mine").unwrap();
    let (code, err) = labels(&fixture_data(), out.path(), &[]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("my_analysis.csv") && err.contains("not written by alfred-prep"),
        "{err}"
    );
    assert_eq!(std::fs::read(&mine).unwrap(), b"mine");
}

/// Kind 4: a file output never replaces what alfred-prep did not write.
#[test]
fn file_outputs_never_replace_a_users_files() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let (code, err) = labels(&fixture_data(), &out, &[]);
    assert_eq!(code, 0, "{err}");
    // show --out into a table folder.
    let shard = common::shards(&out.join("steps"))[0].clone();
    let before = std::fs::read(&shard).unwrap();
    let (code, _, err) = common::show("trial_T20190909_002950_338362", 3, &shard);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("table folder"), "{err}");
    assert_eq!(std::fs::read(&shard).unwrap(), before);
    // eval over a metrics.md of the user's.
    let r = tmp.path().join("r.jsonl");
    assert_eq!(run(&["rollouts", "--out", r.to_str().unwrap()]).0, 0);
    std::fs::write(out.join("metrics.md"), "my notes").unwrap();
    let eval = || {
        run(&[
            "eval",
            "--rollouts",
            r.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let (code, _, err) = eval();
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("metrics.md") && err.contains("not written by alfred-prep"),
        "{err}"
    );
    assert_eq!(std::fs::read(out.join("metrics.md")).unwrap(), b"my notes");
    // Its own files it replaces.
    std::fs::remove_file(out.join("metrics.md")).unwrap();
    assert_eq!(eval().0, 0);
    assert_eq!(eval().0, 0);
    // Another stage's file is not a single-file output's to replace.
    let md = out.join("metrics.md");
    let before = std::fs::read(&md).unwrap();
    let (code, _, err) = common::show("trial_T20190909_002950_338362", 3, &md);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("another alfred-prep output"), "{err}");
    assert_eq!(std::fs::read(&md).unwrap(), before);
}

/// Kinds 12 and 14: a trial folder name near the file-name limit gets a
/// shortened MCAP name; switching frames off removes the old MCAPs.
#[test]
fn long_trial_names_and_frames_switched_off() {
    let data = data_copy();
    let long = format!("trial_{}", "x".repeat(248));
    assert_eq!(long.len(), 254);
    add_trial(data.path(), &long, |p| {
        std::fs::write(
            p,
            edited(
                "\"task_id\": \"trial_T20190906_190942_706186\"",
                "\"task_id\": \"trial_long\"",
            ),
        )
        .unwrap()
    });
    let out = tempfile::tempdir().unwrap();
    let o = out.path().to_str().unwrap();
    let d = data.path().to_str().unwrap();
    let (code, _, err) = run(&[
        "panoramas",
        "-q",
        "--data",
        d,
        "--out",
        o,
        "--frames",
        "mcap",
    ]);
    assert_eq!(code, 0, "{err}");
    let names: Vec<String> = std::fs::read_dir(out.path().join("frames/valid_seen"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 3, "{names:?}");
    assert!(names.iter().all(|n| n.len() < 200), "{names:?}");
    assert!(
        names.iter().any(|n| n.starts_with("trial_xxxx")),
        "{names:?}"
    );
    let (code, _, err) = run(&["panoramas", "-q", "--data", d, "--out", o]);
    assert_eq!(code, 0, "{err}");
    let left = std::fs::read_dir(out.path().join("frames"))
        .map(|d| d.count())
        .unwrap_or(0);
    assert_eq!(left, 0, "the old MCAPs are gone");
}
