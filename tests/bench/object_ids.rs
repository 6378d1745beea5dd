//! Checks contract §1's claim on a json_2.1.0 tree: the `object_poses`
//! positions, formatted by `alfred::object_id`, reproduce every first
//! PickupObject and SliceObject target id.
//! `cargo run --release --example object_ids -- DATA_ROOT`.
use alfred_prep::alfred::object_id::object_id;

fn main() {
    let root = std::env::args()
        .nth(1)
        .expect("usage: object_ids DATA_ROOT");
    let refs = alfred_prep::alfred::source::list_episodes(root.as_ref(), None).expect("list");
    let (mut checked, mut missed) = (0, 0);
    for r in refs.iter() {
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&r.path).expect("read")).expect("json");
        let Some(low) = v["plan"]["low_actions"].as_array() else {
            continue;
        };
        let poses = v["scene"]["object_poses"]
            .as_array()
            .cloned()
            .unwrap_or_default();
        let ids: Vec<String> = poses
            .iter()
            .map(|p| {
                let name = p["objectName"].as_str().unwrap_or("");
                let ty = name.split('_').next().unwrap_or("");
                let pos = &p["position"];
                object_id(
                    ty,
                    pos["x"].as_f64().unwrap(),
                    pos["y"].as_f64().unwrap(),
                    pos["z"].as_f64().unwrap(),
                )
            })
            .collect();
        for action in ["PickupObject", "SliceObject"] {
            let Some(a) = low.iter().find(|a| a["api_action"]["action"] == action) else {
                continue;
            };
            let target = a["api_action"]["objectId"].as_str().unwrap_or("");
            let whole: String = target.split('|').take(4).collect::<Vec<_>>().join("|");
            checked += 1;
            if !ids.contains(&whole) {
                missed += 1;
                if missed <= 5 {
                    println!("miss: {} {target}", r.path.display());
                }
            }
        }
    }
    println!("{checked} first PickupObject/SliceObject targets, {missed} not reproduced");
}
