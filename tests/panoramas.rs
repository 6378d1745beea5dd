//! `alfred-prep panoramas` on the fixture, at the process boundary.

mod common;

use arrow::array::{Array, AsArray};
use arrow::datatypes::{Int32Type, Int8Type};
use common::*;

fn panoramas(out: &std::path::Path, extra: &[&str]) -> (i32, String) {
    let mut args = vec!["panoramas", "-q", "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    let (code, _, err) = run(&args);
    (code, err)
}

#[test]
fn eight_views_per_navigation_step() {
    let tmp = tempfile::tempdir().unwrap();
    let (code, err) = panoramas(tmp.path(), &[]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = run(&["labels", "-q", "--out", tmp.path().to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let pano = concat(&read_table(&tmp.path().join("panoramas")));
    let steps = concat(&read_table(&tmp.path().join("steps")));
    let nav = steps.column_by_name("is_nav").unwrap().as_boolean();
    let n_nav = (0..nav.len()).filter(|&i| nav.value(i)).count();
    assert_eq!(pano.num_rows(), 8 * n_nav);
    assert_eq!(
        pano.schema().fields(),
        alfred_prep::schema::panoramas().fields()
    );
    // Views 0..7 in order, each 45 degrees on from the agent's heading.
    let view = pano
        .column_by_name("view")
        .unwrap()
        .as_primitive::<Int8Type>();
    let rot = pano
        .column_by_name("view_rotation")
        .unwrap()
        .as_primitive::<Int32Type>();
    let srot = steps
        .column_by_name("rotation")
        .unwrap()
        .as_primitive::<Int32Type>();
    let first_nav = (0..nav.len()).find(|&i| nav.value(i)).unwrap();
    for p in 0..8 {
        assert_eq!(view.value(p), p as i8);
        assert_eq!(rot.value(p), (srot.value(first_nav) + 45 * p as i32) % 360);
    }
    // Detections: boxes inside the image, at least 10 pixels, ids in THOR's format.
    let dets = pano.column_by_name("detections").unwrap().as_list::<i32>();
    let mut total = 0;
    for i in 0..dets.len() {
        let d = dets.value(i);
        let d = d.as_struct();
        let x1 = d
            .column_by_name("x1")
            .unwrap()
            .as_primitive::<arrow::datatypes::Int16Type>();
        let x2 = d
            .column_by_name("x2")
            .unwrap()
            .as_primitive::<arrow::datatypes::Int16Type>();
        let px = d
            .column_by_name("pixels")
            .unwrap()
            .as_primitive::<Int32Type>();
        let ids = d.column_by_name("object_id").unwrap().as_string::<i32>();
        for k in 0..d.len() {
            total += 1;
            assert!(0 <= x1.value(k) && x1.value(k) <= x2.value(k) && x2.value(k) < 300);
            assert!(px.value(k) >= 10);
            assert!(ids.value(k).split('|').count() >= 4, "{}", ids.value(k));
        }
    }
    assert!(
        total > pano.num_rows(),
        "most views see several objects: {total}"
    );
}

#[test]
fn output_bytes_do_not_depend_on_jobs_and_bad_layouts_are_reported() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    assert_eq!(panoramas(&a, &["--jobs", "1"]).0, 0);
    assert_eq!(panoramas(&b, &["--jobs", "2"]).0, 0);
    let (sa, sb) = (shards(&a.join("panoramas")), shards(&b.join("panoramas")));
    assert_eq!(sa.len(), 2, "one file per split");
    for (fa, fb) in sa.iter().zip(&sb) {
        assert_eq!(std::fs::read(fa).unwrap(), std::fs::read(fb).unwrap());
    }

    // A layouts folder missing FloorPlan10: that episode is rejected, the others written.
    let layouts = tmp.path().join("layouts");
    copy_tree(&root().join("fixtures/layouts"), &layouts);
    std::fs::remove_file(layouts.join("FloorPlan10-layout.npy")).unwrap();
    let out = tmp.path().join("c");
    let (code, err) = panoramas(&out, &["--layouts", layouts.to_str().unwrap()]);
    assert_eq!(code, 3, "{err}");
    assert!(
        err.contains("bad_layout") && err.contains("FloorPlan10-layout.npy"),
        "{err}"
    );
    let pano = concat(&read_table(&out.join("panoramas")));
    let ids = pano.column_by_name("task_id").unwrap().as_string::<i32>();
    assert!((0..ids.len()).all(|i| ids.value(i) != "trial_T20190908_113610_425142"));
    assert!(pano.num_rows() > 0);
}

/// Runs `panoramas` and then `labels --panoramas OUT/panoramas` into `out`;
/// the panoramas folder.
fn panoramas_then_labels(out: &std::path::Path) -> std::path::PathBuf {
    assert_eq!(panoramas(out, &[]).0, 0);
    let pano_dir = out.join("panoramas");
    let (code, _, err) = run(&[
        "labels",
        "-q",
        "--out",
        out.to_str().unwrap(),
        "--panoramas",
        pano_dir.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    pano_dir
}

#[test]
fn labels_gain_spatial_tokens_from_panoramas() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path();
    let pano_dir = panoramas_then_labels(out);
    let steps = concat(&read_table(&out.join("steps")));
    assert_eq!(
        steps.schema().fields(),
        alfred_prep::schema::steps_with_tokens().fields()
    );
    let pano = concat(&read_table(&pano_dir));
    let dets = pano.column_by_name("detections").unwrap().as_list::<i32>();
    let nav = steps.column_by_name("is_nav").unwrap().as_boolean();
    let tokens = steps.column_by_name("tokens").unwrap().as_list::<i32>();
    // Panorama rows come 8 per navigation step in step order.
    let mut view_row = 0;
    for i in 0..steps.num_rows() {
        let n = tokens.value(i).len();
        if !nav.value(i) {
            assert_eq!(n, 0, "non-navigation steps have no tokens");
            continue;
        }
        let expected: usize = (view_row..view_row + 8).map(|r| dets.value(r).len()).sum();
        assert_eq!(n, expected, "step row {i}");
        if n > 0 {
            // The first token is the first detection of the first view that has one.
            let r = (view_row..view_row + 8)
                .find(|&r| !dets.value(r).is_empty())
                .unwrap();
            let d = dets.value(r);
            let d = d.as_struct();
            let x1 = d
                .column_by_name("x1")
                .unwrap()
                .as_primitive::<arrow::datatypes::Int16Type>()
                .value(0) as f64;
            let x2 = d
                .column_by_name("x2")
                .unwrap()
                .as_primitive::<arrow::datatypes::Int16Type>()
                .value(0) as f64;
            let view = pano
                .column_by_name("view")
                .unwrap()
                .as_primitive::<Int8Type>()
                .value(r) as f64;
            let t = tokens.value(i);
            let t = t.as_struct();
            let theta = t
                .column_by_name("theta_deg")
                .unwrap()
                .as_primitive::<arrow::datatypes::Float32Type>()
                .value(0) as f64;
            let cx = (x1 + x2 + 1.0) / 600.0;
            let expect = (2.0 * (cx - 0.5) * 30f64.to_radians().tan())
                .atan()
                .to_degrees()
                + 45.0 * view;
            assert!((theta - expect).abs() < 1e-3, "{theta} vs {expect}");
        }
        view_row += 8;
    }
    assert_eq!(view_row, pano.num_rows());
}

#[test]
fn examples_join_steps_subgoals_and_tokens_in_one_table() {
    use arrow::datatypes::{Float32Type, Float64Type, Int16Type};
    use std::collections::HashMap;
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path();
    panoramas_then_labels(out);
    let steps = concat(&read_table(&out.join("steps")));
    let subgoals = concat(&read_table(&out.join("subgoals")));
    let ex = concat(&read_table(&out.join("examples")));
    assert_eq!(
        ex.schema().fields(),
        alfred_prep::schema::examples().fields()
    );
    let s = |b: &arrow::array::RecordBatch, c: &str, i: usize| {
        b.column_by_name(c)
            .unwrap()
            .as_string::<i32>()
            .value(i)
            .to_string()
    };
    let i32c = |b: &arrow::array::RecordBatch, c: &str, i: usize| {
        b.column_by_name(c)
            .unwrap()
            .as_primitive::<Int32Type>()
            .value(i)
    };
    let f64c = |b: &arrow::array::RecordBatch, c: &str, i: usize| {
        b.column_by_name(c)
            .unwrap()
            .as_primitive::<Float64Type>()
            .value(i)
    };
    // Instructions by (task, annotation, subgoal); steps by (task, t).
    let mut ins = HashMap::new();
    let mut anns: HashMap<String, std::collections::BTreeSet<i32>> = HashMap::new();
    for i in 0..subgoals.num_rows() {
        let key = (
            s(&subgoals, "task_id", i),
            i32c(&subgoals, "repeat_idx", i),
            i32c(&subgoals, "high_idx", i),
        );
        anns.entry(key.0.clone()).or_default().insert(key.1);
        ins.insert(key, s(&subgoals, "instruction", i));
    }
    let mut step_of = HashMap::new();
    let mut nav_steps: HashMap<String, usize> = HashMap::new();
    let nav = steps.column_by_name("is_nav").unwrap().as_boolean();
    for i in 0..steps.num_rows() {
        step_of.insert((s(&steps, "task_id", i), i32c(&steps, "t", i)), i);
        if nav.value(i) {
            *nav_steps.entry(s(&steps, "task_id", i)).or_default() += 1;
        }
    }
    // One row per (navigation step, annotation with subgoal rows).
    let expected: usize = anns.iter().map(|(task, a)| a.len() * nav_steps[task]).sum();
    assert_eq!(ex.num_rows(), expected);
    let vocab = alfred_prep::scene::classes::vocabulary();
    let st_tokens = steps.column_by_name("tokens").unwrap().as_list::<i32>();
    let ex_vec = ex.column_by_name("token_vec").unwrap().as_list::<i32>();
    let ex_ids = ex
        .column_by_name("token_class_id")
        .unwrap()
        .as_list::<i32>();
    let ex_views = ex.column_by_name("token_view").unwrap().as_list::<i32>();
    let mut with_tokens = 0;
    for i in 0..ex.num_rows() {
        let task = s(&ex, "task_id", i);
        let t = i32c(&ex, "t", i);
        let h = i32c(&ex, "high_idx", i);
        let r = i32c(&ex, "repeat_idx", i);
        assert_eq!(s(&ex, "instruction", i), ins[&(task.clone(), r, h)]);
        let si = step_of[&(task.clone(), t)];
        assert!(nav.value(si));
        assert_eq!(i32c(&steps, "high_idx", si), h);
        for c in ["goal_sin", "goal_cos", "goal_dist"] {
            assert_eq!(f64c(&ex, c, i), f64c(&steps, c, si), "{c}");
        }
        let toks = st_tokens.value(si);
        let toks = toks.as_struct();
        let vecs = ex_vec.value(i);
        let vecs = vecs.as_fixed_size_list();
        let ids = ex_ids.value(i);
        let views = ex_views.value(i);
        assert_eq!(vecs.len(), toks.len());
        assert_eq!(ids.len(), toks.len());
        assert_eq!(views.len(), toks.len());
        with_tokens += usize::from(!toks.is_empty());
        let classes = toks.column_by_name("class").unwrap().as_string::<i32>();
        let tvec = toks.column_by_name("vec").unwrap().as_fixed_size_list();
        for k in 0..toks.len() {
            assert_eq!(
                ids.as_primitive::<Int16Type>().value(k),
                vocab.id(classes.value(k))
            );
            assert_ne!(
                ids.as_primitive::<Int16Type>().value(k),
                0,
                "{}",
                classes.value(k)
            );
            assert_eq!(
                vecs.value(k).as_primitive::<Float32Type>().values(),
                tvec.value(k).as_primitive::<Float32Type>().values()
            );
            assert_eq!(
                views.as_primitive::<Int8Type>().value(k),
                toks.column_by_name("view")
                    .unwrap()
                    .as_primitive::<Int8Type>()
                    .value(k)
            );
        }
    }
    assert!(with_tokens > ex.num_rows() / 2);
}

/// `show` draws the picture a person checks first; keep it as a golden
/// image (`UPDATE_GOLDEN=1 cargo test` rewrites it after an intended change).
#[test]
fn golden_show_picture() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("show.png");
    let (code, _, err) = show("trial_T20190909_002950_338362", 3, &out);
    assert_eq!(code, 0, "{err}");
    let got = std::fs::read(&out).unwrap();
    let golden = root().join("tests/golden/show.png");
    if std::env::var_os("UPDATE_GOLDEN").is_some() {
        std::fs::write(&golden, &got).unwrap();
    }
    assert!(
        got == std::fs::read(&golden).unwrap(),
        "show.png differs from tests/golden/show.png"
    );
    let (code, _, err) = run(&[
        "show",
        "--task-id",
        "trial_nope",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 1);
    assert!(
        err.contains("no episode with a plan and task_id trial_nope"),
        "{err}"
    );
    let (code, _, err) = show("trial_T20190909_002950_338362", 999, &out);
    assert_eq!(code, 1);
    assert!(err.contains("t = 999"), "{err}");
}

#[test]
fn frames_as_mcap_for_foxglove() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    assert_eq!(panoramas(&a, &["--frames", "mcap", "--jobs", "1"]).0, 0);
    assert_eq!(panoramas(&b, &["--frames", "mcap", "--jobs", "2"]).0, 0);
    let file = "frames/valid_seen/trial_T20190906_190942_706186.mcap";
    let bytes = std::fs::read(a.join(file)).unwrap();
    assert_eq!(
        bytes,
        std::fs::read(b.join(file)).unwrap(),
        "MCAP bytes depend on --jobs"
    );
    let mut topics = std::collections::BTreeMap::<String, (String, usize)>::new();
    let mut last_time = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m
            .channel
            .schema
            .as_ref()
            .map(|s| s.name.clone())
            .unwrap_or_default();
        topics
            .entry(m.channel.topic.clone())
            .or_insert((schema, 0))
            .1 += 1;
        assert_eq!(
            m.log_time % 200_000_000,
            0,
            "log times come from the step index at 5 fps"
        );
        last_time = last_time.max(m.log_time);
        if m.channel.topic == "/view_0/image" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            assert_eq!(v["format"], "png");
            use base64::Engine;
            let png = base64::engine::general_purpose::STANDARD
                .decode(v["data"].as_str().unwrap())
                .unwrap();
            assert_eq!(&png[..4], b"\x89PNG");
        }
    }
    assert_eq!(topics["/view_0/image"].0, "foxglove.CompressedImage");
    assert_eq!(topics["/view_7/boxes"].0, "foxglove.ImageAnnotations");
    assert_eq!(topics["/tf"].0, "foxglove.FrameTransform");
    assert_eq!(topics["/goal"].0, "foxglove.SceneUpdate");
    let nav_steps = topics["/goal_angle"].1;
    assert!(nav_steps > 10);
    // One message per navigation step on every topic but /tf (the agent
    // and its eight cameras) and /instruction (one per subgoal).
    for (topic, (_, n)) in &topics {
        match topic.as_str() {
            "/tf" => assert_eq!(*n, 9 * nav_steps),
            "/instruction" => assert!(*n >= 1 && *n < nav_steps),
            _ => assert_eq!(*n, nav_steps, "{topic}"),
        }
    }
    assert_eq!(
        topics["/view_3/calibration"].0,
        "foxglove.CameraCalibration"
    );
    assert!(last_time > 0);
    assert!(a
        .join("frames/valid_unseen/trial_T20190908_113610_425142.mcap")
        .exists());
}

/// `calibrate --atlas-out` is reproducible: the same splits give the same
/// atlas bytes whatever the thread count, and `panoramas` reads it back.
#[test]
fn calibrate_fits_the_same_atlas_twice_and_panoramas_draws_with_it() {
    let tmp = tempfile::tempdir().unwrap();
    let atlas = |name: &str, jobs: &str| {
        let path = tmp.path().join(name);
        let sizes = tmp.path().join(format!("{name}.sizes.json"));
        let (code, _, err) = run(&[
            "calibrate",
            "-q",
            "--fit-splits",
            "valid_seen",
            "--refine",
            "1",
            "--jobs",
            jobs,
            "--out",
            sizes.to_str().unwrap(),
            "--atlas-out",
            path.to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "{err}");
        std::fs::read(path).unwrap()
    };
    let a = atlas("a.zst", "1");
    let b = atlas("b.zst", "2");
    assert!(a == b, "two fits of the same splits differ");
    let fitted = alfred_prep::scene::atlas::Atlas::from_zstd(&a).unwrap();
    assert!(
        fitted
            .plans
            .values()
            .any(|p| !p.statics.is_empty() && !p.assets.is_empty()),
        "the fixture's episodes give statics and assets"
    );
    // Drawn with the fitted atlas, with none, and with the committed one:
    // the manifest says which, and the atlas changes the boxes.
    let boxes = |out: &std::path::Path, atlas: &str| {
        let (code, err) = panoramas(out, &["--steps", "all", "--atlas", atlas]);
        assert_eq!(code, 0, "{err}");
        let m: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("manifest.json")).unwrap()).unwrap();
        let t = concat(&read_table(&out.join("panoramas")));
        (
            m["stages"]["panoramas"]["arguments"]["atlas"].clone(),
            format!("{:?}", t.column_by_name("detections").unwrap()),
        )
    };
    let path = tmp.path().join("a.zst");
    let (with_name, with) = boxes(&tmp.path().join("with"), path.to_str().unwrap());
    let (none_name, none) = boxes(&tmp.path().join("none"), "none");
    let (emb_name, _) = boxes(&tmp.path().join("emb"), "embedded");
    assert_eq!(with_name, serde_json::json!(path.to_str().unwrap()));
    assert_eq!(none_name, serde_json::json!("none"));
    assert_eq!(emb_name, serde_json::json!("embedded"));
    assert_ne!(with, none, "the atlas changes what is drawn");
    // A broken atlas file is refused before anything runs, naming it.
    let bad = tmp.path().join("bad.zst");
    std::fs::write(&bad, b"not an atlas").unwrap();
    let (code, err) = panoramas(&tmp.path().join("bad"), &["--atlas", bad.to_str().unwrap()]);
    assert_ne!(code, 0);
    assert!(
        err.contains("bad.zst") && err.contains("not a scene atlas"),
        "{err}"
    );
}
