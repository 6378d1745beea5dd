//! Times the phases of reading every traj_data.json under a root on one
//! thread, and the hand-written reader (`alfred::json`, through
//! `traj::parse`, the labels stage's parse with its validation) against
//! serde derive into the same fields (borrowed strings, `IgnoredAny` for
//! what is not read) with serde_json and with sonic-rs:
//! `cargo run --release --example parse_phases -- DATA_ROOT`
//! (`--ours`: only the hand-written reader, best of 5, for quick turns).
use std::borrow::Cow;
use std::time::Instant;

use serde::de::IgnoredAny;
use serde::Deserialize;

// The fields `traj::parse` reads (the lite parse: labels and rollouts).
#[allow(dead_code)]
#[derive(Deserialize)]
struct Traj<'a> {
    #[serde(borrow)]
    task_id: Cow<'a, str>,
    #[serde(borrow, default)]
    task_type: Option<Cow<'a, str>>,
    #[serde(borrow)]
    scene: Scene<'a>,
    #[serde(borrow)]
    plan: Option<Plan<'a>>,
    #[serde(borrow)]
    turk_annotations: Option<Turk<'a>>,
}

#[allow(dead_code)]
#[derive(Deserialize)]
struct Scene<'a> {
    #[serde(borrow)]
    floor_plan: Cow<'a, str>,
    init_action: Init,
    object_poses: Option<Vec<Pose<'a>>>,
}

#[allow(dead_code)]
#[derive(Deserialize)]
struct Init {
    x: f64,
    y: f64,
    z: f64,
    rotation: f64,
    horizon: f64,
}

#[allow(dead_code)]
#[derive(Deserialize)]
struct Xyz {
    x: f64,
    y: f64,
    z: f64,
}

#[allow(dead_code)]
#[derive(Deserialize)]
struct Pose<'a> {
    #[serde(rename = "objectName", borrow)]
    object_name: Cow<'a, str>,
    position: Xyz,
    rotation: Option<Xyz>,
}

#[allow(dead_code)]
#[derive(Deserialize)]
struct Plan<'a> {
    #[serde(borrow)]
    high_pddl: Vec<High<'a>>,
    #[serde(borrow)]
    low_actions: Vec<Low<'a>>,
}

#[allow(dead_code)]
#[derive(Deserialize)]
struct Named<'a> {
    #[serde(borrow)]
    action: Cow<'a, str>,
    #[serde(borrow, default)]
    location: Option<Cow<'a, str>>,
}

#[allow(dead_code)]
#[derive(Deserialize)]
struct High<'a> {
    high_idx: i64,
    #[serde(borrow)]
    planner_action: Named<'a>,
    #[serde(borrow)]
    discrete_action: Named<'a>,
}

#[allow(dead_code)]
#[derive(Deserialize)]
struct Api<'a> {
    #[serde(borrow)]
    action: Cow<'a, str>,
    #[serde(rename = "objectId", borrow, default)]
    object_id: Option<Cow<'a, str>>,
    #[serde(rename = "receptacleObjectId", borrow, default)]
    receptacle_object_id: Option<Cow<'a, str>>,
}

#[allow(dead_code)]
#[derive(Deserialize)]
struct Low<'a> {
    high_idx: i64,
    #[serde(borrow)]
    api_action: Api<'a>,
    #[serde(borrow)]
    discrete_action: Named<'a>,
    #[serde(default)]
    args: IgnoredAny,
}

#[allow(dead_code)]
#[derive(Deserialize)]
struct Turk<'a> {
    #[serde(borrow)]
    anns: Vec<Ann<'a>>,
}

#[allow(dead_code)]
#[derive(Deserialize)]
struct Ann<'a> {
    #[serde(borrow)]
    high_descs: Vec<Cow<'a, str>>,
    #[serde(borrow)]
    task_desc: Cow<'a, str>,
}

fn main() {
    let root = std::env::args()
        .nth(1)
        .expect("usage: parse_phases DATA_ROOT [--ours]");
    let ours_only = std::env::args().nth(2).as_deref() == Some("--ours");
    let refs = alfred_prep::alfred::source::list_episodes(root.as_ref(), None).expect("list");
    // Best of 5 (timings on a shared machine drift).
    let best = |f: &dyn Fn() -> usize| {
        (0..5)
            .map(|_| {
                let t = Instant::now();
                let n = f();
                (t.elapsed().as_secs_f64(), n)
            })
            .fold((f64::MAX, 0), |a, b| if b.0 < a.0 { b } else { a })
    };
    let t = Instant::now();
    let files: Vec<Vec<u8>> = refs
        .iter()
        .map(|r| std::fs::read(&r.path).expect("read"))
        .collect();
    let total: usize = files.iter().map(|f| f.len()).sum();
    println!(
        "read {} files, {} MB: {:.3} s",
        files.len(),
        total / 1_000_000,
        t.elapsed().as_secs_f64()
    );
    let t = Instant::now();
    let ok = files
        .iter()
        .filter(|f| std::str::from_utf8(f).is_ok())
        .count();
    println!("utf8 {ok}: {:.3} s", t.elapsed().as_secs_f64());
    // The reader over the bytes (it checks UTF-8 itself), and the parse.
    let validate_all = || {
        files
            .iter()
            .filter(|f| alfred_prep::alfred::json::validate(&f[..]).is_ok())
            .count()
    };
    let parse_all = || {
        files
            .iter()
            .filter(|f| alfred_prep::alfred::traj::parse(f).is_ok())
            .count()
    };
    if ours_only {
        let (v, n) = best(&validate_all);
        println!("best of 5: json::validate {n}: {v:.3} s");
        let (p, n) = best(&parse_all);
        println!("best of 5: traj::parse {n}: {p:.3} s");
        return;
    }
    let t = Instant::now();
    let n = files
        .iter()
        .filter(|f| serde_json::from_slice::<serde::de::IgnoredAny>(f).is_ok())
        .count();
    println!("serde_json skip {n}: {:.3} s", t.elapsed().as_secs_f64());
    let t = Instant::now();
    let n = validate_all();
    println!("json::validate {n}: {:.3} s", t.elapsed().as_secs_f64());
    let t = Instant::now();
    let n = parse_all();
    println!("traj::parse {n}: {:.3} s", t.elapsed().as_secs_f64());
    let (ours, n) = best(&parse_all);
    println!("best of 5: traj::parse (hand-written reader + validation) {n}: {ours:.3} s");
    let (sj, n) = best(&|| {
        files
            .iter()
            .filter(|f| serde_json::from_slice::<Traj>(f).is_ok())
            .count()
    });
    println!(
        "best of 5: serde_json derive (borrowed, no validation) {n}: {sj:.3} s ({:.2}x ours)",
        sj / ours
    );
    if let Some(e) = files
        .iter()
        .find_map(|f| serde_json::from_slice::<Traj>(f).err())
    {
        println!("  first serde_json error: {e}");
    }
    let (so, n) = best(&|| {
        files
            .iter()
            .filter(|f| sonic_rs::from_slice::<Traj>(f).is_ok())
            .count()
    });
    println!(
        "best of 5: sonic-rs derive (borrowed, no validation) {n}: {so:.3} s ({:.2}x ours)",
        so / ours
    );
}
