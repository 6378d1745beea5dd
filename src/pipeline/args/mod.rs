//! The flags of the stage commands (`labels`, `panoramas`, `rollouts`,
//! `eval`, `show`) as clap structs, each turned into a validated stage
//! config by `config()`. The command line (the binary's `cli`) and the
//! pipeline runner (a stage's keys in a pipeline file) both parse them, so
//! a flag is defined once.

pub mod eval;
pub mod labels;
pub mod panoramas;
pub mod show;

/// Parses a comma-separated list.
pub fn comma_list(s: &str) -> Vec<String> {
    s.split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(String::from)
        .collect()
}

/// Most worker threads a command starts.
pub const MAX_JOBS: usize = 256;

/// Parses `--jobs`: 1 to [`MAX_JOBS`] (a typo like 100000 would otherwise
/// start that many threads).
pub fn parse_jobs(s: &str) -> Result<usize, String> {
    let n: usize = s
        .parse()
        .map_err(|_| format!("{s:?} is not a whole number"))?;
    if n == 0 || n > MAX_JOBS {
        return Err(format!("must be 1 to {MAX_JOBS}, got {n}"));
    }
    Ok(n)
}

/// The default `--jobs`: every core.
pub fn default_jobs() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}
