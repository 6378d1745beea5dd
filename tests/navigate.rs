//! `alfred-prep navigate`: the closed loop against a scripted agent
//! (tests/python/scripted_agent.py) and the built-in policies, on the
//! fixture: the protocol's messages, its failures (an agent that exits,
//! hangs or writes garbage ends the run with exit 1 naming the unit and
//! leaves no output), blocked moves keep the pose, `eval` gives the
//! success the loop saw, t = 0 tokens equal the `steps` table's, and the
//! bytes do not depend on `--jobs`.

mod common;

use std::collections::HashMap;
use std::path::Path;

use arrow::array::AsArray;
use arrow::datatypes::{Float32Type, Int32Type};
use serde_json::Value;

use common::{concat, read_table, root, run};

fn agent(mode: &str, log: &Path) -> String {
    format!(
        "python3 {} {mode} {}",
        root().join("tests/python/scripted_agent.py").display(),
        log.display()
    )
}

fn navigate(out: &Path, extra: &[&str]) -> (i32, String) {
    let mut args = vec!["navigate", "-q", "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    let (code, _, err) = run(&args);
    (code, err)
}

fn messages(log: &Path) -> Vec<Value> {
    std::fs::read_to_string(log)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Navigation successes per split as `eval` scores a rollout file.
fn eval_successes(rollouts: &Path, out: &Path) -> u64 {
    let (code, _, err) = run(&[
        "eval",
        "-q",
        "--rollouts",
        rollouts.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let m: Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
    m["sets"][0]["splits"]
        .as_object()
        .unwrap()
        .values()
        .map(|s| {
            let o = &s["overall"];
            (o["nav_sr"].as_f64().unwrap() * o["n"]["nav_subgoal"].as_f64().unwrap()).round() as u64
        })
        .sum()
}

/// "N successes" from navigate's summary line.
fn summary_successes(err: &str) -> u64 {
    let line = err.lines().find(|l| l.starts_with("navigate")).unwrap();
    let i = line.find(" successes").unwrap();
    line[..i].rsplit(' ').next().unwrap().parse().unwrap()
}

#[test]
fn the_protocol_with_a_scripted_agent() {
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("log.jsonl");
    let out = tmp.path().join("nav.jsonl");
    // Twelve moves ahead (into a wall, in some units), a turn, an
    // interaction.
    let mut want = vec!["MoveAhead_25"; 12];
    want.extend(["RotateLeft_90", "PickupObject"]);
    let script_ok = format!("actions:{}", want.join(","));
    let (code, err) = navigate(&out, &["--agent", &agent(&script_ok, &log), "--jobs", "1"]);
    assert_eq!(code, 0, "{err}");
    let msgs = messages(&log);
    let starts: Vec<&Value> = msgs.iter().filter(|m| m["type"] == "start").collect();
    let ends: Vec<&Value> = msgs.iter().filter(|m| m["type"] == "end").collect();
    assert_eq!(starts.len(), ends.len());
    assert!(starts.len() >= 10, "{} units", starts.len());
    for key in [
        "split",
        "task_id",
        "repeat_idx",
        "subgoal_idx",
        "instruction",
        "next_instruction",
        "task_desc",
    ] {
        assert!(starts[0].get(key).is_some(), "start lacks {key}");
    }
    assert!(ends[0]["success"].is_boolean());
    // The first observe of a unit: t = 0, no last action; the next says
    // how the last one went.
    let obs: Vec<&Value> = msgs.iter().filter(|m| m["type"] == "observe").collect();
    assert_eq!(obs[0]["t"], 0);
    assert!(obs[0]["last_action"].is_null() && obs[0]["last_action_ok"].is_null());
    assert!(
        obs[0].get("goal").is_none(),
        "the goal is revealed only on request"
    );
    assert_eq!(obs[1]["last_action"], "MoveAhead_25");
    assert!(obs[1]["last_action_ok"].is_boolean());
    let n_tokens = obs[0]["token_vec"].as_array().unwrap().len();
    assert!(n_tokens > 0);
    assert_eq!(obs[0]["token_class_id"].as_array().unwrap().len(), n_tokens);
    assert_eq!(obs[0]["token_view"].as_array().unwrap().len(), n_tokens);
    // The interaction fails, as ALFRED's navigation does.
    assert!(obs
        .iter()
        .any(|o| o["last_action"] == "PickupObject" && o["last_action_ok"] == false));
    // A blocked move keeps the pose: the next view is the same.
    let mut kept = 0;
    for w in obs.windows(2) {
        if w[1]["t"].as_u64() > Some(0)
            && w[1]["last_action"] == "MoveAhead_25"
            && w[1]["last_action_ok"] == false
        {
            assert_eq!(w[0]["token_vec"], w[1]["token_vec"]);
            kept += 1;
        }
    }
    // The rollout lines hold the executed actions and the estimates.
    let lines: Vec<Value> = std::fs::read_to_string(&out)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), starts.len());
    for l in &lines {
        let acts: Vec<&str> = l["actions"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| a.as_str().unwrap())
            .collect();
        assert!(want.starts_with(&acts[..acts.len() - 1]), "{acts:?}");
        assert_eq!(*acts.last().unwrap(), "<<stop>>");
        assert_eq!(l["goal_pred"][0], serde_json::json!([0.0, 1.0]));
    }
    assert!(kept > 0, "no unit walked into a wall");
    // eval replays the same moves to the same success.
    let seen = summary_successes(&err);
    assert_eq!(eval_successes(&out, &tmp.path().join("eval")), seen);

    // An unknown action name is a protocol error.
    let bad = tmp.path().join("bad.jsonl");
    let (code, err) = navigate(&bad, &["--agent", &agent("actions:Fly_away", &log)]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("Fly_away"), "{err}");
    assert!(!bad.exists());
}

#[test]
fn an_agent_that_exits_hangs_or_writes_garbage_ends_the_run() {
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("log.jsonl");
    for (mode, want, timeout) in [
        ("exit:2", "exited", "60"),
        ("hang:2", "did not answer within 1.0 s", "1"),
        ("garbage:2", "is not a reply", "60"),
    ] {
        let out = tmp.path().join(format!("{}.jsonl", &mode[..4]));
        let (code, err) = navigate(
            &out,
            &[
                "--agent",
                &agent(mode, &log),
                "--agent-timeout",
                timeout,
                "--jobs",
                "1",
            ],
        );
        assert_eq!(code, 1, "{mode}: {err}");
        assert!(err.contains(want), "{mode}: {err}");
        assert!(
            err.contains("repeat 0 subgoal 0, step 1"),
            "{mode} names the unit: {err}"
        );
        assert!(!out.exists(), "{mode}: nothing half-written");
        match mode {
            "exit:2" => assert!(err.contains("exiting on purpose"), "{err}"),
            "hang:2" => assert!(err.contains("hanging on purpose"), "{err}"),
            _ => assert!(err.contains("this is not json"), "{err}"),
        }
    }
}

#[test]
fn built_in_policies_are_scored_by_eval_alike_and_deterministic() {
    let tmp = tempfile::tempdir().unwrap();
    for policy in ["follow-goal", "follow-goal:noise=30", "random:seed=4"] {
        let a = tmp.path().join("a.jsonl");
        let b = tmp.path().join("b.jsonl");
        let (code, err) = navigate(&a, &["--policy", policy, "--jobs", "1"]);
        assert_eq!(code, 0, "{err}");
        let seen = summary_successes(&err);
        let (code, _) = navigate(&b, &["--policy", policy, "--jobs", "2"]);
        assert_eq!(code, 0);
        assert_eq!(
            std::fs::read(&a).unwrap(),
            std::fs::read(&b).unwrap(),
            "{policy}"
        );
        assert_eq!(
            eval_successes(&a, &tmp.path().join("eval")),
            seen,
            "{policy}"
        );
        if policy == "follow-goal" {
            // The oracle reaches most goals, and knows the angle exactly.
            let units = std::fs::read_to_string(&a).unwrap().lines().count() as u64;
            assert!(seen * 10 >= units * 7, "{seen} of {units}");
            let md = std::fs::read_to_string(tmp.path().join("eval/metrics.md")).unwrap();
            assert!(md.contains("Goal-angle error"), "{md}");
            assert!(md.contains("| a | 0.0 | 0.0 | 0.0 | 0.0 |"), "{md}");
        }
    }
}

#[test]
fn the_first_observation_holds_the_steps_tables_tokens() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let o = out.to_str().unwrap();
    let (code, _, err) = run(&["panoramas", "-q", "--out", o]);
    assert_eq!(code, 0, "{err}");
    let pano = out.join("panoramas");
    let (code, _, err) = run(&[
        "labels",
        "-q",
        "--out",
        o,
        "--panoramas",
        pano.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let steps = concat(&read_table(&out.join("steps")));
    let task = steps.column_by_name("task_id").unwrap().as_string::<i32>();
    let t = steps
        .column_by_name("t")
        .unwrap()
        .as_primitive::<Int32Type>();
    let vecs = steps.column_by_name("token_vec").unwrap().as_list::<i32>();
    let mut table: HashMap<(String, i32), Vec<f32>> = HashMap::new();
    for i in 0..steps.num_rows() {
        let row = vecs.value(i);
        let vals = row
            .as_fixed_size_list()
            .values()
            .as_primitive::<Float32Type>();
        table.insert(
            (task.value(i).to_string(), t.value(i)),
            vals.values().to_vec(),
        );
    }
    // The expert's first step of each subgoal: the start of its unit.
    let log = tmp.path().join("log.jsonl");
    let nav = tmp.path().join("nav.jsonl");
    let (code, err) = navigate(&nav, &["--agent", &agent("actions:", &log), "--jobs", "1"]);
    assert_eq!(code, 0, "{err}");
    let msgs = messages(&log);
    let subgoals = concat(&read_table(&out.join("subgoals")));
    let sg_task = subgoals
        .column_by_name("task_id")
        .unwrap()
        .as_string::<i32>();
    let sg_k = subgoals
        .column_by_name("high_idx")
        .unwrap()
        .as_primitive::<Int32Type>();
    let sg_start = subgoals
        .column_by_name("start_t")
        .unwrap()
        .as_primitive::<Int32Type>();
    let mut start_of: HashMap<(String, i64), i32> = HashMap::new();
    for i in 0..subgoals.num_rows() {
        start_of.insert(
            (sg_task.value(i).to_string(), sg_k.value(i) as i64),
            sg_start.value(i),
        );
    }
    let mut checked = 0;
    for w in msgs.windows(2) {
        if w[0]["type"] != "start" || w[1]["type"] != "observe" {
            continue;
        }
        let id = w[0]["task_id"].as_str().unwrap().to_string();
        let k = w[0]["subgoal_idx"].as_i64().unwrap();
        let t0 = start_of[&(id.clone(), k)];
        let want = &table[&(id, t0)];
        let got: Vec<f32> = w[1]["token_vec"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|v| {
                v.as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap() as f32)
            })
            .collect();
        assert_eq!(&got, want);
        checked += 1;
    }
    assert!(checked >= 10, "{checked}");
}
