//! Embeds a digest of the sources (src/, Cargo.toml, Cargo.lock) as
//! ALFRED_PREP_SOURCE_DIGEST: the "tool version" in a pipeline stage's
//! fingerprint, so a changed build redoes the stages it might compute
//! differently, and the same sources agree across machines. Also sets the
//! cfgs that let the tests needing an outside tool run (see below).

use std::path::{Path, PathBuf};

fn files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            files(&p, out);
        } else {
            out.push(p);
        }
    }
}

/// 128-bit FNV-1a (two 64-bit lanes with different offsets): not a
/// cryptographic hash, only a change detector.
fn fnv(lanes: &mut [u64; 2], bytes: &[u8]) {
    for &b in bytes {
        for l in lanes.iter_mut() {
            *l ^= u64::from(b);
            *l = l.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

fn main() {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets it"));
    let mut list = Vec::new();
    files(&root.join("src"), &mut list);
    list.push(root.join("Cargo.toml"));
    list.push(root.join("Cargo.lock"));
    list.sort();
    let mut lanes = [0xcbf2_9ce4_8422_2325u64, 0x6c62_272e_07bb_0142u64];
    for p in &list {
        let rel = p.strip_prefix(&root).unwrap_or(p);
        fnv(&mut lanes, rel.to_string_lossy().as_bytes());
        fnv(&mut lanes, &[0]);
        fnv(&mut lanes, &std::fs::read(p).unwrap_or_default());
        fnv(&mut lanes, &[0]);
    }
    println!(
        "cargo:rustc-env=ALFRED_PREP_SOURCE_DIGEST={:016x}{:016x}",
        lanes[0], lanes[1]
    );
    // The tests that need an outside tool run only where CI's variables
    // say it is there (tests/python.rs, tests/slurm.rs); elsewhere cargo
    // reports them as ignored.
    println!("cargo:rustc-check-cfg=cfg(alfred_prep_python)");
    println!("cargo:rustc-check-cfg=cfg(alfred_prep_slurm)");
    for (var, cfg) in [
        ("ALFRED_PREP_PYTHON", "alfred_prep_python"),
        ("ALFRED_PREP_SLURM", "alfred_prep_slurm"),
    ] {
        println!("cargo:rerun-if-env-changed={var}");
        if std::env::var_os(var).is_some_and(|v| !v.is_empty()) {
            println!("cargo:rustc-cfg={cfg}");
        }
    }
    println!("cargo:rerun-if-changed=src");
    println!("cargo:rerun-if-changed=Cargo.toml");
    println!("cargo:rerun-if-changed=Cargo.lock");
}
