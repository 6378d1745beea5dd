//! `alfred-prep labels`.

use std::path::PathBuf;

use clap::Args;

use crate::alfred::task::TaskFilter;
use crate::io::outdir::refuse_onto_inputs;
use crate::pipeline::labels::LabelsConfig;
use crate::pipeline::shard::Shard;

/// Replay every expert trajectory and write goal-angle labels.
///
/// Writes OUT/steps (one row per expert low action, with the pose before it
/// and the goal angle of navigation steps), OUT/subgoals (one row per
/// annotation and subgoal: the granular instruction examples), OUT/episodes
/// (one row per episode read, with its status) as zstd Parquet shards, with
/// --panoramas also OUT/examples (one row per navigation step and
/// annotation: L_k, L_k+1, goal angle, token tensors: the table to train
/// on), the dataset card (OUT/README.md, OUT/info.json) and the stage's
/// entry in OUT/manifest.json. Bad episodes are skipped, listed on stderr
/// and in the manifest, and make the exit code 3.
#[derive(Debug, Args)]
pub struct LabelsArgs {
    /// json_2.1.0 root: split folders (train, valid_seen, ...) below it.
    #[arg(long, default_value = "fixtures/alfred")]
    data: PathBuf,
    /// Output folder (created; other stages' folders in it are kept).
    #[arg(long)]
    out: PathBuf,
    /// Task filter: all, stack_and_place (= pick_and_place_with_movable_recep,
    /// the paper's subset), pick_and_place, pick_two, look_at, clean, heat,
    /// cool, or a raw ALFRED task_type.
    #[arg(long, default_value = "all")]
    task: String,
    /// Comma-separated splits to read [default: every split folder present].
    #[arg(long)]
    splits: Option<String>,
    /// Worker threads [default: all cores]. The output bytes do not depend on it.
    #[arg(long, value_parser = super::parse_jobs)]
    jobs: Option<usize>,
    /// Episodes per Parquet shard.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(1..))]
    episodes_per_shard: u64,
    /// The `OUT/panoramas` folder of a `panoramas` run: adds the spatial
    /// tokens to steps (`tokens`, `token_vec`, `token_class_id`,
    /// `token_view`; empty on non-navigation steps) and writes `examples`.
    #[arg(long)]
    panoramas: Option<PathBuf>,
    /// Process shard I of N (0-based) of the episodes: a contiguous 1/N of
    /// the sorted list. Files are named shard-IIIII-of-NNNNN.part-….parquet
    /// beside the other shards' in the same folders, and the union of the N
    /// shards, in file-name order, is the unsharded table row for row.
    #[arg(long, value_parser = parse_shard)]
    shard: Option<Shard>,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

/// clap's parser for `--shard I/N`.
pub fn parse_shard(s: &str) -> Result<Shard, String> {
    Shard::parse(s)
}

impl LabelsArgs {
    pub fn config(self) -> anyhow::Result<LabelsConfig> {
        let task = TaskFilter::parse(&self.task).map_err(anyhow::Error::msg)?;
        let mut inputs = vec![("--data", self.data.as_path())];
        if let Some(p) = &self.panoramas {
            inputs.push(("--panoramas", p.as_path()));
        }
        refuse_onto_inputs("--out", &self.out, &inputs)?;
        Ok(LabelsConfig {
            data: self.data,
            out: self.out,
            task,
            splits: self.splits.as_deref().map(super::comma_list),
            jobs: self.jobs.unwrap_or_else(super::default_jobs).max(1),
            episodes_per_shard: self.episodes_per_shard as usize,
            progress: !self.quiet,
            panoramas: self.panoramas,
            shard: self.shard,
        })
    }
}
