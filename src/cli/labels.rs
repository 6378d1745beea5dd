//! `alfred-prep labels`.

use std::path::PathBuf;

use clap::Args;

use alfred_prep::pipeline::stage::{Stage, StageCtx};
use alfred_prep::stages::labels::LabelsConfig;

use super::{Sharding, StageArgs, Workers};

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
    #[command(flatten)]
    data: super::DataArg,
    /// Output folder (created; other stages' folders in it are kept).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    selection: super::Selection,
    /// Episodes per Parquet shard.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(1..))]
    episodes_per_shard: u64,
    /// The `OUT/panoramas` folder of a `panoramas` run: adds the spatial
    /// tokens to steps (`tokens`, `token_vec`, `token_class_id`,
    /// `token_view`; empty on non-navigation steps) and writes `examples`.
    #[arg(long)]
    panoramas: Option<PathBuf>,
    #[command(flatten)]
    sharding: Sharding,
    #[command(flatten)]
    workers: Workers,
}

impl StageArgs for LabelsArgs {
    const NAME: &'static str = "labels";

    fn into_stage(self, settings: super::Settings) -> anyhow::Result<(Box<dyn Stage>, StageCtx)> {
        let ctx = self.workers.ctx(self.sharding.shard);
        let cfg = LabelsConfig {
            source: self.selection.source(self.data.data, settings),
            out: self.out,
            episodes_per_shard: self.episodes_per_shard as usize,
            panoramas: self.panoramas,
        };
        Ok((Box::new(cfg), ctx))
    }
}
