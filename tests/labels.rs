//! `alfred-prep labels` on the three-episode fixture, at the process boundary.

mod common;

use std::path::Path;

use arrow::array::{Array, AsArray};
use arrow::datatypes::{Float64Type, Int32Type};
use common::*;

const STACK: &str = "valid_seen/pick_and_place_with_movable_recep-AppleSliced-Pan-CounterTop-8/trial_T20190909_002950_338362";
const SPRAY: &str =
    "valid_seen/pick_and_place_simple-SprayBottle-None-Toilet-418/trial_T20190906_190942_706186";
const EGG: &str = "valid_unseen/pick_heat_then_place_in_recep-Egg-None-GarbageCan-10/trial_T20190908_113610_425142";

fn strings(b: &arrow::array::RecordBatch, col: &str) -> Vec<Option<String>> {
    let a = b.column_by_name(col).unwrap().as_string::<i32>();
    (0..a.len())
        .map(|i| a.is_valid(i).then(|| a.value(i).to_string()))
        .collect()
}

fn ints(b: &arrow::array::RecordBatch, col: &str) -> Vec<Option<i32>> {
    let a = b.column_by_name(col).unwrap().as_primitive::<Int32Type>();
    (0..a.len())
        .map(|i| a.is_valid(i).then(|| a.value(i)))
        .collect()
}

fn floats(b: &arrow::array::RecordBatch, col: &str) -> Vec<Option<f64>> {
    let a = b.column_by_name(col).unwrap().as_primitive::<Float64Type>();
    (0..a.len())
        .map(|i| a.is_valid(i).then(|| a.value(i)))
        .collect()
}

#[test]
fn fixture_tables_hold_the_replayed_episodes() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let (code, err) = labels(&fixture_data(), &out, &[]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("read 3 episodes"), "{err}");

    let steps = concat(&read_table(&out.join("steps")));
    let episodes = concat(&read_table(&out.join("episodes")));
    let subgoals = concat(&read_table(&out.join("subgoals")));
    // Split, then path order: pick_and_place_simple sorts before
    // pick_and_place_with_movable_recep in valid_seen, then valid_unseen.
    assert_eq!(
        strings(&episodes, "task_id"),
        vec![
            Some("trial_T20190906_190942_706186".into()),
            Some("trial_T20190909_002950_338362".into()),
            Some("trial_T20190908_113610_425142".into())
        ]
    );
    assert_eq!(strings(&episodes, "status"), vec![Some("ok".into()); 3]);
    let has_end = episodes.column_by_name("has_end").unwrap().as_boolean();
    assert_eq!(
        (has_end.value(0), has_end.value(1), has_end.value(2)),
        (true, true, false)
    );
    // A known quirk: valid_seen trial_T20190906_190942_706186 subgoal 2 ends off the planner location.
    assert_eq!(
        ints(&episodes, "location_mismatches"),
        vec![Some(1), Some(0), Some(0)]
    );
    let n_low = ints(&episodes, "n_low");
    assert_eq!(
        steps.num_rows() as i32,
        n_low.iter().map(|n| n.unwrap()).sum::<i32>()
    );

    // Row 0 is the SprayBottle episode's first step: pose_0 = init_action.
    let traj: serde_json::Value = serde_json::from_slice(
        &std::fs::read(fixture_data().join(SPRAY).join("traj_data.json")).unwrap(),
    )
    .unwrap();
    let ia = &traj["scene"]["init_action"];
    let x = floats(&steps, "x");
    let z = floats(&steps, "z");
    assert_eq!(x[0], ia["x"].as_f64());
    assert_eq!(z[0], ia["z"].as_f64());
    assert_eq!(
        ints(&steps, "rotation")[0],
        ia["rotation"].as_i64().map(|v| v as i32)
    );
    assert_eq!(ints(&steps, "t")[..3], [Some(0), Some(1), Some(2)]);

    // Goal angles: nav rows are unit vectors, the last nav step before the goal
    // points along the remaining action; non-nav rows are zero with a null distance.
    let is_nav = steps.column_by_name("is_nav").unwrap().as_boolean();
    let sin = floats(&steps, "goal_sin");
    let cos = floats(&steps, "goal_cos");
    let dist = floats(&steps, "goal_dist");
    let subtype = strings(&steps, "subgoal_type");
    let action = strings(&steps, "action");
    let mut nav_rows = 0;
    for i in 0..steps.num_rows() {
        if is_nav.value(i) {
            nav_rows += 1;
            assert_eq!(subtype[i].as_deref(), Some("GotoLocation"));
            let (s, c) = (sin[i].unwrap(), cos[i].unwrap());
            assert!((s * s + c * c - 1.0).abs() < 1e-12);
            assert!(dist[i].unwrap() >= 0.0);
        } else {
            assert_eq!((sin[i], cos[i], dist[i]), (Some(0.0), Some(0.0), None));
        }
    }
    assert!(nav_rows > 40 && nav_rows < steps.num_rows(), "{nav_rows}");
    // The last step of each navigation subgoal is one action from the goal pose:
    // a MoveAhead sees it 0.25 m straight ahead; a turn or look stands on it, so
    // the goal's own rotation decides (right turn: +90 degrees, left: -90, look: 0).
    let mut checked = 0;
    let high = ints(&steps, "high_idx");
    for i in 0..steps.num_rows() {
        let last = is_nav.value(i) && (i + 1 == steps.num_rows() || high[i] != high[i + 1]);
        if !last {
            continue;
        }
        let (s, c, d) = (sin[i].unwrap(), cos[i].unwrap(), dist[i].unwrap());
        let (es, ec, ed) = match action[i].as_deref().unwrap() {
            "MoveAhead_25" => (0.0, 1.0, 0.25),
            "RotateRight_90" => (1.0, 0.0, 0.0),
            "RotateLeft_90" => (-1.0, 0.0, 0.0),
            _ => (0.0, 1.0, 0.0),
        };
        assert!(
            (s - es).abs() < 1e-12 && (c - ec).abs() < 1e-12 && (d - ed).abs() < 1e-12,
            "row {i}"
        );
        checked += 1;
    }
    assert!(checked >= 9, "{checked}");

    // Granular examples: every annotation of every episode matches its subgoal count here.
    let ann_counts: Vec<i32> = ints(&episodes, "n_annotations")
        .into_iter()
        .map(|v| v.unwrap())
        .collect();
    let sub_counts: Vec<i32> = ints(&episodes, "n_subgoals")
        .into_iter()
        .map(|v| v.unwrap())
        .collect();
    let expected: i32 = ann_counts.iter().zip(&sub_counts).map(|(a, s)| a * s).sum();
    assert_eq!(subgoals.num_rows() as i32, expected);
    let instr = strings(&subgoals, "instruction");
    let next = strings(&subgoals, "next_instruction");
    let hi = ints(&subgoals, "high_idx");
    let anns = traj["turk_annotations"]["anns"].as_array().unwrap();
    let descs0: Vec<&str> = anns[0]["high_descs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    for k in 0..descs0.len() {
        assert_eq!(instr[k].as_deref(), Some(descs0[k]));
        assert_eq!(next[k].as_deref(), descs0.get(k + 1).copied());
        assert_eq!(hi[k], Some(k as i32));
    }
    let start = ints(&subgoals, "start_t");
    let end = ints(&subgoals, "end_t");
    assert_eq!(start[0], Some(0));
    for k in 1..descs0.len() {
        assert_eq!(start[k], end[k - 1]);
    }
    assert_eq!(end[descs0.len() - 1], n_low[0]);

    // The manifest lists every output with its row count and hash.
    let m = alfred_prep::io::manifest::read(&out).unwrap();
    let outputs = m["stages"]["labels"]["outputs"].as_array().unwrap();
    // One file per table and split (valid_seen, valid_unseen).
    assert_eq!(outputs.len(), 6);
    assert_eq!(outputs[0]["path"], "steps/part-00000-of-00002.parquet");
    assert_eq!(outputs[1]["path"], "steps/part-00001-of-00002.parquet");
    assert_eq!(
        outputs[0]["rows"].as_u64().unwrap() + outputs[1]["rows"].as_u64().unwrap(),
        steps.num_rows() as u64
    );
    assert_eq!(m["stages"]["labels"]["counts"]["quirks"]["missing_end"], 1);
}

#[test]
fn schema_metadata_and_types() {
    let tmp = tempfile::tempdir().unwrap();
    let (code, err) = labels(&fixture_data(), tmp.path(), &[]);
    assert_eq!(code, 0, "{err}");
    let f = std::fs::File::open(tmp.path().join("steps/part-00000-of-00002.parquet")).unwrap();
    let b = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f).unwrap();
    assert_eq!(
        b.schema()
            .metadata()
            .get("schema_version")
            .map(String::as_str),
        Some(alfred_prep::schema::SCHEMA_VERSION)
    );
    assert_eq!(b.schema().as_ref(), alfred_prep::schema::steps().as_ref());
    let rg = b.metadata().row_group(0);
    assert!(matches!(
        rg.column(0).compression(),
        parquet::basic::Compression::ZSTD(_)
    ));
}

#[test]
fn output_bytes_do_not_depend_on_jobs() {
    let tmp = tempfile::tempdir().unwrap();
    let a = tmp.path().join("a");
    let b = tmp.path().join("b");
    assert_eq!(
        labels(
            &fixture_data(),
            &a,
            &["--jobs", "1", "--episodes-per-shard", "2"]
        )
        .0,
        0
    );
    assert_eq!(
        labels(
            &fixture_data(),
            &b,
            &["--jobs", "2", "--episodes-per-shard", "2"]
        )
        .0,
        0
    );
    for table in ["steps", "subgoals", "episodes"] {
        let sa = shards(&a.join(table));
        let sb = shards(&b.join(table));
        assert_eq!(sa.len(), 2, "{table}: 3 episodes at 2 per shard");
        assert!(sa[1].ends_with("part-00001-of-00002.parquet"));
        for (x, y) in sa.iter().zip(&sb) {
            assert_eq!(
                std::fs::read(x).unwrap(),
                std::fs::read(y).unwrap(),
                "{}",
                x.display()
            );
        }
    }
}

fn write(root: &Path, rel: &str, text: &str) {
    let p = root.join(rel);
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    std::fs::write(p, text).unwrap();
}

#[test]
fn bad_episodes_are_skipped_reported_and_exit_3() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    copy_tree(&fixture_data(), &data);
    let good = std::fs::read_to_string(data.join(SPRAY).join("traj_data.json")).unwrap();
    // Truncated file, unknown action, a duplicate task_id, a test-split episode without a plan.
    write(
        &data,
        "valid_seen/task-a/trial_truncated/traj_data.json",
        &good[..good.len() / 2],
    );
    write(
        &data,
        "valid_seen/task-b/trial_unknown/traj_data.json",
        &good
            .replacen("MoveAhead_25", "Teleport_99", 1)
            .replace("trial_T20190906_190942_706186", "trial_unknown"),
    );
    write(&data, "valid_unseen/task-c/trial_dup/traj_data.json", &good);
    let test_ep: serde_json::Value = serde_json::from_str(&good).unwrap();
    let test_only = serde_json::json!({
        "task_id": "trial_T20190000_000000_000000",
        "scene": test_ep["scene"],
        "turk_annotations": test_ep["turk_annotations"],
    });
    write(
        &data,
        "tests_seen/trial_T20190000_000000_000000/traj_data.json",
        &test_only.to_string(),
    );

    let out = tmp.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("mine.txt"), "keep").unwrap();
    let (code, err) = labels(&data, &out, &[]);
    assert_eq!(code, 3, "{err}");
    assert!(
        err.contains("trial_truncated/traj_data.json: invalid_json"),
        "{err}"
    );
    assert!(
        err.contains("trial_unknown/traj_data.json: unknown_action"),
        "{err}"
    );
    assert!(
        err.contains("trial_dup/traj_data.json: duplicate_task_id"),
        "{err}"
    );
    assert!(
        !err.contains("tests_seen"),
        "expected skips are not errors: {err}"
    );
    assert_eq!(
        std::fs::read_to_string(out.join("mine.txt")).unwrap(),
        "keep"
    );

    let episodes = concat(&read_table(&out.join("episodes")));
    let status: Vec<_> = strings(&episodes, "status")
        .into_iter()
        .map(|s| s.unwrap())
        .collect();
    assert_eq!(episodes.num_rows(), 7);
    assert_eq!(status.iter().filter(|s| *s == "ok").count(), 3);
    assert!(status.contains(&"no_plan".to_string()));
    let steps = concat(&read_table(&out.join("steps")));
    let ids: std::collections::BTreeSet<_> = strings(&steps, "task_id").into_iter().collect();
    assert_eq!(ids.len(), 3);

    let m = alfred_prep::io::manifest::read(&out).unwrap();
    let c = &m["stages"]["labels"]["counts"];
    assert_eq!(c["rejected"]["invalid_json"], 1);
    assert_eq!(c["rejected"]["unknown_action"], 1);
    assert_eq!(c["rejected"]["duplicate_task_id"], 1);
    assert_eq!(c["skipped"]["no_plan"], 1);
    assert_eq!(c["errors"].as_array().unwrap().len(), 3);
}

#[test]
fn task_filter_keeps_stack_and_place() {
    let tmp = tempfile::tempdir().unwrap();
    let (code, err) = labels(&fixture_data(), tmp.path(), &["--task", "stack_and_place"]);
    assert_eq!(code, 0, "{err}");
    let steps = concat(&read_table(&tmp.path().join("steps")));
    let ids: std::collections::BTreeSet<_> = strings(&steps, "task_id").into_iter().collect();
    assert_eq!(
        ids.into_iter().collect::<Vec<_>>(),
        vec![Some("trial_T20190909_002950_338362".to_string())]
    );
    let episodes = concat(&read_table(&tmp.path().join("episodes")));
    assert_eq!(
        strings(&episodes, "status"),
        vec![
            Some("task_filter".into()),
            Some("ok".into()),
            Some("task_filter".into())
        ]
    );
    let (code, err) = labels(&fixture_data(), tmp.path(), &["--task", "stack"]);
    assert_eq!(code, 1);
    assert!(err.contains("unknown task 'stack'"), "{err}");
    let (code, _) = labels(&fixture_data(), tmp.path(), &["--splits", "valid_unseen"]);
    assert_eq!(code, 0);
    let episodes = concat(&read_table(&tmp.path().join("episodes")));
    assert_eq!(
        strings(&episodes, "split"),
        vec![Some("valid_unseen".into())]
    );
    let _ = (EGG, STACK);
}

#[test]
fn checked_in_schemas_match_the_code() {
    let (code, _, err) = run(&[
        "schema",
        "--check",
        "--out",
        root().join("schemas").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let tmp = tempfile::tempdir().unwrap();
    let (code, _, _) = run(&["schema", "--out", tmp.path().to_str().unwrap()]);
    assert_eq!(code, 0);
    std::fs::write(tmp.path().join("steps.schema.json"), "{}").unwrap();
    let (code, _, err) = run(&["schema", "--check", "--out", tmp.path().to_str().unwrap()]);
    assert_eq!(code, 1);
    assert!(err.contains("steps.schema.json"), "{err}");
}

/// A panorama table of `n` episodes (`ep0`, `ep1`, ...), episode k with
/// k + 1 steps of eight views and one detection a view whose box encodes
/// (k, t, view); written three episodes a file, so a walk crosses files.
fn panorama_table(dir: &Path, n: usize) {
    use alfred_prep::detect::Detection;
    use alfred_prep::io::parquet::ShardedWriter;
    use alfred_prep::stages::panoramas::{views_batch, ViewRow};
    let mut w = ShardedWriter::new(dir, "panoramas", alfred_prep::schema::panoramas(), 3).unwrap();
    for k in 0..n {
        let rows: Vec<ViewRow> = (0..=k as i32)
            .flat_map(|t| {
                (0..8i8).map(move |view| ViewRow {
                    t,
                    view,
                    view_rotation: 45 * view as i32,
                    horizon: 30,
                    detections: vec![Detection {
                        object_id: format!("Mug|{k}"),
                        class: if view % 2 == 0 { "Mug" } else { "Apple" }.into(),
                        x1: k as i16,
                        y1: t as i16,
                        x2: 100 + view as i16,
                        y2: 200,
                        pixels: 10,
                        score: 1.0,
                    }],
                })
            })
            .collect();
        w.write_episode(
            "valid_seen",
            &views_batch("valid_seen", &format!("ep{k}"), &rows).unwrap(),
        )
        .unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn the_panorama_walk_reads_each_episode_in_any_order() {
    use alfred_prep::labels::tokens::PanoramaTable;
    let tmp = tempfile::tempdir().unwrap();
    panorama_table(tmp.path(), 7);
    let check = |table: &mut PanoramaTable, k: usize| {
        let ep = table.episode(&format!("ep{k}")).unwrap().unwrap();
        for t in 0..=k as i32 {
            let tokens = ep.tokens(t).unwrap();
            assert_eq!(tokens.len(), 8, "ep{k} t{t}");
            for (view, tok) in tokens.iter().enumerate() {
                assert_eq!(tok.view as usize, view);
                assert_eq!(tok.class, if view % 2 == 0 { "Mug" } else { "Apple" });
                // The box's corners are (k, t) .. (100 + view, 200).
                let cx = (k as f32 + 100.0 + view as f32 + 1.0) / 600.0;
                let cy = (t as f32 + 200.0 + 1.0) / 600.0;
                assert!(
                    (tok.cx - cx).abs() < 1e-6 && (tok.cy - cy).abs() < 1e-6,
                    "ep{k} t{t} v{view}"
                );
            }
        }
        assert!(
            ep.tokens(k as i32 + 1).is_none(),
            "ep{k} has no step {}",
            k + 1
        );
    };
    let mut table = PanoramaTable::open(tmp.path()).unwrap();
    // In the table's order, skipping some, then backwards.
    for k in [0, 1, 3, 4, 6] {
        check(&mut table, k);
    }
    for k in [5, 2, 0, 6] {
        check(&mut table, k);
    }
    assert!(table.episode("ep99").unwrap().is_none());
    assert!(table.has_episode("ep3") && !table.has_episode("ep99"));
}

#[test]
fn a_panorama_folder_holding_an_episode_twice_is_refused_named() {
    use alfred_prep::labels::tokens::PanoramaTable;
    let tmp = tempfile::tempdir().unwrap();
    panorama_table(tmp.path(), 2);
    // A second copy of the table's only file, as a stale file would be.
    let files: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
        .collect();
    assert_eq!(files.len(), 1);
    std::fs::copy(&files[0], tmp.path().join("part-00009-of-00010.parquet")).unwrap();
    let err = PanoramaTable::open(tmp.path())
        .err()
        .expect("refused")
        .to_string();
    assert!(
        err.contains("part-00009-of-00010.parquet") && err.contains("ep0"),
        "{err}"
    );
}
