//! Profiling aid: validates the first 1500 traj_data.json under a root five
//! times, as stored and minified.
fn main() {
    let root = std::env::args()
        .nth(1)
        .expect("usage: validate_only DATA_ROOT");
    let refs = alfred_prep::alfred::source::list_episodes(root.as_ref(), None).expect("list");
    let files: Vec<String> = refs
        .iter()
        .take(1500)
        .map(|r| std::fs::read_to_string(&r.path).expect("read"))
        .collect();
    let mini: Vec<String> = files
        .iter()
        .map(|f| {
            serde_json::to_string(&serde_json::from_str::<serde_json::Value>(f).expect("json"))
                .expect("json")
        })
        .collect();
    for (name, set) in [("stored", &files), ("minified", &mini)] {
        let t = std::time::Instant::now();
        let mut n = 0;
        for _ in 0..5 {
            n += set
                .iter()
                .filter(|f| alfred_prep::alfred::json::validate(f).is_ok())
                .count();
        }
        let mb: usize = set.iter().map(|f| f.len()).sum::<usize>() * 5 / 1_000_000;
        println!(
            "{name}: {n} valid, {mb} MB in {:.3} s",
            t.elapsed().as_secs_f64()
        );
    }
}
