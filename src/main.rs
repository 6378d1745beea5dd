mod cli;

fn main() -> std::process::ExitCode {
    fixed_mmap_threshold();
    cli::main()
}

/// Blocks of 2 MiB and more are mapped on their own and given back to the
/// system when freed (glibc's `M_MMAP_THRESHOLD`), unless the user's
/// environment sets the threshold.
///
/// glibc starts at 128 KiB but raises the threshold to the size of every
/// mapped block freed, up to 32 MiB, after which the Parquet writers'
/// growing page buffers (up to 16 MiB each) come from the heap and stay
/// there, fragmented, for the rest of the run: the longer the run, the
/// higher its resident peak. Fixed at 2 MiB, measured on the whole release
/// (2 cores): `labels --panoramas` peaks at 84 MB over every episode and 72
/// MB over the valid splits (102-104 and 78 MB with glibc's rule),
/// `panoramas` over the valid splits at 33 MB (37 MB), at the same speed;
/// `labels` and the outputs do not change. A lower threshold (1 MiB, 128
/// KiB) maps blocks that come and go with every episode and is slower.
fn fixed_mmap_threshold() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const M_MMAP_THRESHOLD: i32 = -3;
        const THRESHOLD: i32 = 2 << 20;
        extern "C" {
            fn mallopt(param: i32, value: i32) -> i32;
        }
        let user_set = std::env::var_os("MALLOC_MMAP_THRESHOLD_").is_some()
            || std::env::var("GLIBC_TUNABLES").is_ok_and(|t| t.contains("mmap_threshold"));
        if !user_set {
            // SAFETY: mallopt only sets a glibc malloc parameter; it is
            // called before any other thread starts.
            unsafe {
                mallopt(M_MMAP_THRESHOLD, THRESHOLD);
            }
        }
    }
}
