//! `alfred-prep run`.

use std::path::PathBuf;

use clap::Args;

use alfred_prep::pipeline::runner::{run as run_pipeline, Mode, RunOptions, RunSummary};
use alfred_prep::pipeline::shard::Shard;

/// Run a pipeline file (pipelines/*.toml): its stages in order, resumable, shardable.
///
/// The stages run in this process, with a progress bar per stage and a
/// summary table at the end.
///
/// Resumable: each stage records a fingerprint of its flags, its inputs and
/// this build of alfred-prep in OUT/.state/; a rerun skips every stage whose
/// fingerprint matches and whose outputs are unchanged, and redoes the rest.
/// Outputs are written under temporary names and renamed when complete, so
/// a run killed at any moment and run again ends with the same bytes.
///
/// Shardable: `--shard I/N` runs the episode stages (panoramas, labels,
/// rollouts) over a deterministic 1/N of the episodes, writing
/// shard-tagged files beside the other shards'; once all N are done,
/// `--merge N` joins them (manifest entries, rollout files) and runs the
/// stages that need every episode (eval, show). pipelines/slurm/submit.sh
/// runs the shards as a Slurm job array and the merge after them.
///
/// Examples:
///   alfred-prep run pipelines/fixture.toml
///   alfred-prep run pipelines/fixture.toml --set out=/tmp/fx
///   alfred-prep run pipelines/stack_and_place.toml \
///       --set data=/data/json_2.1.0 --set layouts=/data/layouts --set out=/scratch/snp
///   alfred-prep run pipelines/stack_and_place.toml --set ... --shard 3/16   # on each machine
///   alfred-prep run pipelines/stack_and_place.toml --set ... --merge 16     # once, after them
#[derive(Debug, Args)]
#[command(verbatim_doc_comment)]
pub struct RunArgs {
    /// The pipeline file.
    pipeline: PathBuf,
    /// Override a variable of the file: NAME=VALUE (repeatable). Relative
    /// paths given here resolve against the working directory.
    #[arg(long = "set", value_name = "NAME=VALUE", value_parser = parse_set)]
    sets: Vec<(String, String)>,
    /// Run shard I of N (0-based) of the episode stages.
    #[arg(long, value_parser = Shard::parse, conflicts_with = "merge")]
    shard: Option<Shard>,
    /// Merge N completed shards, then run the whole-dataset stages.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..100_000))]
    merge: Option<u64>,
    /// Worker threads for every stage [default: all cores]. The output bytes
    /// do not depend on it.
    #[arg(long, value_parser = super::parse_jobs)]
    jobs: Option<usize>,
    /// Redo every stage even when its record says it is up to date.
    #[arg(long)]
    force: bool,
    /// No progress bars or stage lines (the summary table is still printed).
    #[arg(long, short)]
    quiet: bool,
}

fn parse_set(s: &str) -> Result<(String, String), String> {
    match s.split_once('=') {
        Some((k, v)) if !k.trim().is_empty() => Ok((k.trim().to_string(), v.to_string())),
        _ => Err(format!(
            "'{s}': expected NAME=VALUE, for example out=/tmp/out"
        )),
    }
}

/// Runs `run`.
pub fn run(a: RunArgs, settings: super::Settings) -> anyhow::Result<u8> {
    let mode = match (a.shard, a.merge) {
        (Some(s), _) => Mode::Shard(s),
        (None, Some(n)) => Mode::Merge(n as usize),
        (None, None) => Mode::Whole,
    };
    let opts = RunOptions {
        file: a.pipeline,
        sets: a.sets,
        mode,
        jobs: a.jobs.map(|j| j.max(1)),
        progress: !a.quiet,
        force: a.force,
    };
    let summary = run_pipeline(&opts, &super::Registry(settings))?;
    print!("{}", summary_table(&summary));
    if let Some(e) = &summary.error {
        eprintln!("alfred-prep: error: {e}");
    }
    Ok(summary.exit_code)
}

/// The summary table and where to look.
pub fn summary_table(s: &RunSummary) -> String {
    let mut t = String::new();
    let w = s
        .rows
        .iter()
        .map(|r| r.name.len())
        .max()
        .unwrap_or(5)
        .max(5);
    t.push_str(&format!(
        "{:<w$}  {:<9}  {:<10}  {:>7}  {:>7}  {:>8}  {:>8}\n",
        "stage", "command", "status", "read", "written", "rejected", "seconds"
    ));
    for r in &s.rows {
        let (a, b, c) = match r.counts {
            Some([a, b, c]) => (a.to_string(), b.to_string(), c.to_string()),
            None => ("-".into(), "-".into(), "-".into()),
        };
        let secs = r.seconds.map_or("-".to_string(), |x| format!("{x:.2}"));
        t.push_str(&format!(
            "{:<w$}  {:<9}  {:<10}  {:>7}  {:>7}  {:>8}  {:>8}\n",
            r.name, r.command, r.status, a, b, c, secs
        ));
    }
    for r in &s.rows {
        if matches!(r.status.as_str(), "failed" | "waits") {
            t.push_str(&format!("{}: {}\n", r.name, r.note));
        }
    }
    let look: Vec<String> = s
        .pipeline
        .stages
        .iter()
        .zip(&s.rows)
        .filter(|(_, r)| matches!(r.status.as_str(), "ran" | "up to date" | "merged"))
        .flat_map(|(st, _)| {
            st.stage
                .outputs()
                .into_iter()
                .filter(|p| p.exists())
                .map(move |p| {
                    format!(
                        "  {:<48} {}",
                        p.display().to_string() + if p.is_dir() { "/" } else { "" },
                        st.stage.describe(&p)
                    )
                })
        })
        .collect();
    if !look.is_empty() {
        t.push_str("outputs:\n");
        for l in look {
            t.push_str(&l);
            t.push('\n');
        }
    }
    t.push_str(&format!(
        "exit code {}{}\n",
        s.exit_code,
        match s.exit_code {
            0 => "",
            3 => " (finished; some input was rejected: see stderr and manifest.json)",
            _ => " (failed)",
        }
    ));
    t
}
