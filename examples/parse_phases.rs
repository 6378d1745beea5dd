//! Times the phases of reading every traj_data.json under a root, one thread:
//! `cargo run --release --example parse_phases -- DATA_ROOT`.
use std::time::Instant;

fn main() {
    let root = std::env::args().nth(1).expect("DATA_ROOT");
    let refs = alfred_prep::alfred::source::list_episodes(root.as_ref(), None).unwrap();
    let t = Instant::now();
    let files: Vec<Vec<u8>> = refs
        .iter()
        .map(|r| std::fs::read(&r.path).unwrap())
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
    let d: usize = files
        .iter()
        .map(|f| alfred_prep::alfred::traj::max_depth(f))
        .max()
        .unwrap();
    println!("depth {d}: {:.3} s", t.elapsed().as_secs_f64());
    let t = Instant::now();
    let n = files
        .iter()
        .filter(|f| serde_json::from_slice::<serde::de::IgnoredAny>(f).is_ok())
        .count();
    println!("serde ignore {n}: {:.3} s", t.elapsed().as_secs_f64());
    let t = Instant::now();
    let n = files
        .iter()
        .filter(|f| alfred_prep::alfred::traj::parse(f).is_ok())
        .count();
    println!("parse {n}: {:.3} s", t.elapsed().as_secs_f64());
}
