//! Times the phases of reading every traj_data.json under a root on one
//! thread: `cargo run --release --example parse_phases -- DATA_ROOT`.
use std::time::Instant;

fn main() {
    let root = std::env::args()
        .nth(1)
        .expect("usage: parse_phases DATA_ROOT");
    let refs = alfred_prep::alfred::source::list_episodes(root.as_ref(), None).expect("list");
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
    let t = Instant::now();
    let n = files
        .iter()
        .filter(|f| serde_json::from_slice::<serde::de::IgnoredAny>(f).is_ok())
        .count();
    println!("serde_json skip {n}: {:.3} s", t.elapsed().as_secs_f64());
    let t = Instant::now();
    let n = files
        .iter()
        .filter(|f| {
            alfred_prep::alfred::json::validate(std::str::from_utf8(f).expect("utf8")).is_ok()
        })
        .count();
    println!("json::validate {n}: {:.3} s", t.elapsed().as_secs_f64());
    let t = Instant::now();
    let n = files
        .iter()
        .filter(|f| alfred_prep::alfred::traj::parse(f).is_ok())
        .count();
    println!("traj::parse {n}: {:.3} s", t.elapsed().as_secs_f64());
}
