//! `alfred-prep rollouts` and `alfred-prep eval` on the fixture, at the
//! process boundary.

mod common;

use std::path::Path;

use arrow::array::{Array, AsArray};
use common::*;

const EGG_ID: &str = "trial_T20190908_113610_425142";

fn rollouts(out: &Path, policy: &str, mode: &str) {
    let (code, _, err) = run(&[
        "rollouts",
        "--policy",
        policy,
        "--mode",
        mode,
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
}

fn eval(files: &[(&str, &Path)], out: &Path) -> (i32, String, serde_json::Value) {
    let mut args = vec![
        "eval".to_string(),
        "--out".into(),
        out.to_str().unwrap().into(),
    ];
    for (name, f) in files {
        args.extend([
            "--rollouts".into(),
            f.to_str().unwrap().into(),
            "--name".into(),
            name.to_string(),
        ]);
    }
    let argv: Vec<&str> = args.iter().map(String::as_str).collect();
    let (code, _, err) = run(&argv);
    let metrics = std::fs::read(out.join("metrics.json"))
        .map(|b| serde_json::from_slice(&b).unwrap())
        .unwrap_or_default();
    (code, err, metrics)
}

#[test]
fn reference_policies_score_as_expected() {
    let tmp = tempfile::tempdir().unwrap();
    let (expert, trunc, stop, tf, tf_trunc) = (
        tmp.path().join("expert.jsonl"),
        tmp.path().join("trunc.jsonl"),
        tmp.path().join("stop.jsonl"),
        tmp.path().join("tf.jsonl"),
        tmp.path().join("tf_trunc.jsonl"),
    );
    rollouts(&expert, "expert", "subgoal");
    rollouts(&trunc, "truncate:3", "subgoal");
    rollouts(&stop, "stop", "subgoal");
    rollouts(&tf, "expert", "teacher_forced");
    rollouts(&tf_trunc, "truncate:10", "teacher_forced");
    let out = tmp.path().join("out");
    let (code, err, m) = eval(
        &[
            ("expert", &expert),
            ("truncate3", &trunc),
            ("stop", &stop),
            ("tf", &tf),
            ("tf_trunc", &tf_trunc),
        ],
        &out,
    );
    assert_eq!(code, 0, "{err}");
    let overall = |set: usize, split: &str| m["sets"][set]["splits"][split]["overall"].clone();
    for split in ["valid_seen", "valid_unseen"] {
        // Expert rollouts: 100% navigation success, PLW 100%, every subgoal type 100%.
        assert_eq!(overall(0, split)["nav_sr"], 1.0, "{split}");
        assert_eq!(overall(0, split)["nav_plw_sr"], 1.0, "{split}");
        for (_, t) in overall(0, split)["by_subgoal_type"].as_object().unwrap() {
            assert_eq!(t["sr"], 1.0);
        }
        // Truncating three actions loses some but not all navigation subgoals.
        let t = overall(1, split)["nav_sr"].as_f64().unwrap();
        assert!(t < 1.0, "{split}: {t}");
        // Teacher forcing: the expert's F1 is 1, a truncated one less.
        assert_eq!(overall(3, split)["action_f1"], 1.0);
        assert_eq!(overall(3, split)["exact_match"], 1.0);
        let f = overall(4, split)["action_f1"].as_f64().unwrap();
        assert!(f > 0.5 && f < 1.0, "{f}");
        assert_eq!(overall(4, split)["exact_match"], 0.0);
    }
    // The truncated and stop sets give no success for non-navigation subgoals.
    assert!(
        m["sets"][1]["left_out"]["skipped_units"]["no_success_given"]
            .as_u64()
            .unwrap()
            > 0
    );

    // per_unit.parquet: one row per unit, with the contract's columns.
    let f = std::fs::File::open(out.join("per_unit.parquet")).unwrap();
    let b = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f).unwrap();
    assert_eq!(
        b.schema().as_ref(),
        alfred_prep::schema::per_unit().as_ref()
    );
    let rows = concat(&b.build().unwrap().map(|b| b.unwrap()).collect::<Vec<_>>());
    let lines: usize = [&expert, &trunc, &stop, &tf, &tf_trunc]
        .iter()
        .map(|p| std::fs::read_to_string(p).unwrap().lines().count())
        .sum();
    assert_eq!(rows.num_rows(), lines);
    // Stop: a navigation unit succeeds only as the episode's first subgoal
    // (scored at its start), every later one fails.
    let names = rows.column_by_name("name").unwrap().as_string::<i32>();
    let sub = rows
        .column_by_name("subgoal_idx")
        .unwrap()
        .as_primitive::<arrow::datatypes::Int32Type>();
    let typ = rows
        .column_by_name("subgoal_type")
        .unwrap()
        .as_string::<i32>();
    let success = rows.column_by_name("success").unwrap().as_boolean();
    let mut stop_nav = 0;
    for i in 0..rows.num_rows() {
        if names.value(i) == "stop" && typ.is_valid(i) && typ.value(i) == "GotoLocation" {
            stop_nav += 1;
            if sub.value(i) > 0 {
                assert!(!success.value(i), "row {i}");
            }
        }
    }
    assert!(stop_nav > 10);
    let md = std::fs::read_to_string(out.join("metrics.md")).unwrap();
    assert!(
        md.contains("| expert | – | – | – | – | 100.0 | 100.0 | 100.0 | 100.0 |"),
        "{md}"
    );
    let png = std::fs::read(out.join("metrics.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
}

#[test]
fn bad_lines_are_named_and_left_out() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("mixed.jsonl");
    let good = format!(
        r#"{{"task_id": "{EGG_ID}", "repeat_idx": 0, "mode": "teacher_forced", "actions": ["LookDown_15"]}}"#
    );
    let lines = [
        good.clone(),
        r#"{"task_id": "trial_nope", "repeat_idx": 0, "mode": "teacher_forced", "actions": []}"#
            .to_string(),
        good.replace("LookDown_15", "Fly_99"),
        "{not json".to_string(),
        good.replace("\"repeat_idx\": 0", "\"repeat_idx\": 99"),
        good.clone(),
    ];
    std::fs::write(&file, lines.join("\n")).unwrap();
    let out = tmp.path().join("out");
    let (code, err, m) = eval(&[("mixed", &file)], &out);
    assert_eq!(code, 3, "{err}");
    assert!(err.contains("mixed.jsonl:2: unknown_episode"), "{err}");
    assert!(err.contains("mixed.jsonl:3: bad_record"), "{err}");
    assert!(err.contains("mixed.jsonl:4: bad_record"), "{err}");
    assert!(err.contains("mixed.jsonl:5: bad_unit"), "{err}");
    assert!(err.contains("mixed.jsonl:6: duplicate_unit"), "{err}");
    assert_eq!(m["sets"][0]["left_out"]["rejected_lines"], 5);
    assert_eq!(
        m["sets"][0]["splits"]["valid_unseen"]["overall"]["n"]["teacher_forced"],
        1
    );
    let manifest = alfred_prep::io::manifest::read(&out).unwrap();
    assert_eq!(
        manifest["stages"]["eval"]["counts"]["errors"]
            .as_array()
            .unwrap()
            .len(),
        5
    );
}

#[test]
fn goal_mode_uses_alfred_goal_conditions() {
    // The Egg episode: heat an egg, put it in the garbage can.
    let tmp = tempfile::tempdir().unwrap();
    let obj = |id: &str, pick: bool, recep: bool, contents: Option<Vec<&str>>| {
        serde_json::json!({"objectId": id, "pickupable": pick, "receptacle": recep, "toggleable": false,
            "receptacleObjectIds": contents, "parentReceptacles": null, "isToggled": false, "visible": true})
    };
    let state = serde_json::json!({
        "objects": [obj("Egg|+01.00|+00.90|-01.00", true, false, None),
                    obj("GarbageCan|-02.00|00.00|+01.00", false, true, Some(vec!["Egg|+01.00|+00.90|-01.00"]))],
        "inventoryObjects": []
    });
    let rec = |heated: &[&str], actions: usize| {
        serde_json::json!({"task_id": EGG_ID, "repeat_idx": 0, "mode": "goal",
            "actions": vec!["MoveAhead_25"; actions], "final_state": state, "heated": heated})
        .to_string()
    };
    let file = tmp.path().join("goal.jsonl");
    let lines = [
        rec(&["Egg|+01.00|+00.90|-01.00"], 10),
        serde_json::json!({"task_id": EGG_ID, "repeat_idx": 1, "mode": "goal", "actions": vec!["MoveAhead_25"; 400],
            "goal_conditions": [1, 3]}).to_string(),
        rec(&[], 0).replace("\"repeat_idx\":0", "\"repeat_idx\":2"),
    ];
    std::fs::write(&file, lines.join("\n")).unwrap();
    let (code, err, m) = eval(&[("goal", &file)], &tmp.path().join("out"));
    assert_eq!(code, 0, "{err}");
    let o = &m["sets"][0]["splits"]["valid_unseen"]["overall"];
    // Unit 1: 3/3 met, 10 actions (< expert) -> SR, SPL 1. Unit 2: 1/3 given.
    // Unit 3: placed but not heated: 1/3, and t = 0 scores SPL 0.
    assert_eq!(o["n"]["goal"], 3);
    assert!((o["sr"].as_f64().unwrap() - 1.0 / 3.0).abs() < 1e-12);
    assert!((o["gc"].as_f64().unwrap() - 5.0 / 9.0).abs() < 1e-12);
    // PLW-SR: only unit 1 succeeds, SPL 1, weight L for each of three units.
    assert!((o["plw_sr"].as_f64().unwrap() - 1.0 / 3.0).abs() < 1e-12);
}

/// The chart and table a person checks by eye, against golden files
/// (`UPDATE_GOLDEN=1 cargo test` rewrites them after an intended change).
#[test]
fn golden_metrics_table_and_chart() {
    let tmp = tempfile::tempdir().unwrap();
    let sets = [
        ("expert", "expert", "subgoal"),
        ("truncate3", "truncate:3", "subgoal"),
        ("stop", "stop", "subgoal"),
        ("expert_tf", "expert", "teacher_forced"),
    ];
    let files: Vec<(&str, std::path::PathBuf)> = sets
        .iter()
        .map(|(name, policy, mode)| {
            let p = tmp.path().join(format!("{name}.jsonl"));
            rollouts(&p, policy, mode);
            (*name, p)
        })
        .collect();
    let refs: Vec<(&str, &Path)> = files.iter().map(|(n, p)| (*n, p.as_path())).collect();
    let out = tmp.path().join("out");
    let (code, err, _) = eval(&refs, &out);
    assert_eq!(code, 0, "{err}");
    let golden = root().join("tests/golden");
    for name in ["metrics.md", "metrics.png"] {
        let got = std::fs::read(out.join(name)).unwrap();
        if std::env::var_os("UPDATE_GOLDEN").is_some() {
            std::fs::write(golden.join(name), &got).unwrap();
        }
        assert!(
            got == std::fs::read(golden.join(name)).unwrap(),
            "{name} differs from tests/golden/{name}"
        );
    }
}
