//! `alfred-prep eval`.

use std::path::PathBuf;

use clap::Args;

use alfred_prep::pipeline::stage::{Stage, StageCtx};
use alfred_prep::stages::eval::EvalConfig;

use super::{StageArgs, Workers};

/// Score stored rollouts with ALFRED's metrics, without a simulator.
///
/// Teacher-forced units get action F1 and exact match; navigation subgoal
/// units are replayed from the expert pose on the floor plan's walkable grid
/// and succeed when ALFRED's shortest path to the target is under 3
/// actions; goal units are judged by ALFRED's goal conditions over the
/// stored final state. Writes OUT/per_unit.parquet, OUT/metrics.json,
/// OUT/metrics.md (valid seen and unseen side by side) and OUT/metrics.png.
/// Lines naming unknown episodes or actions, or malformed, are listed with
/// file and line and left out (exit code 3).
#[derive(Debug, Args)]
pub struct EvalArgs {
    #[command(flatten)]
    scene: super::SceneArgs,
    /// A rollout file (JSON Lines, schemas/rollout.schema.json, or ALFRED's
    /// leaderboard JSON, which is validated only). Repeat for several sets.
    #[arg(long, required = true)]
    rollouts: Vec<PathBuf>,
    /// A name per --rollouts file, in order [default: the file stem].
    #[arg(long)]
    name: Vec<String>,
    /// Extra walkable cells: JSON {"FloorPlan8": [[gx, gz], ...], ...}.
    #[arg(long)]
    grid: Option<PathBuf>,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    workers: Workers,
}

impl StageArgs for EvalArgs {
    const NAME: &'static str = "eval";

    fn into_stage(self, settings: super::Settings) -> anyhow::Result<(Box<dyn Stage>, StageCtx)> {
        let a = self;
        if !a.name.is_empty() && a.name.len() != a.rollouts.len() {
            anyhow::bail!(
                "{} --name given for {} --rollouts files: give one per file or none",
                a.name.len(),
                a.rollouts.len()
            );
        }
        for (i, n) in a.name.iter().enumerate() {
            if a.name[..i].contains(n) {
                anyhow::bail!(
                    "--name {n} is given twice: every rollout set needs its own name \
                     (rows of per_unit.parquet and metrics.json are keyed by it)"
                );
            }
        }
        let rollouts = a
            .rollouts
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let name = a.name.get(i).cloned().unwrap_or_else(|| {
                    p.file_stem()
                        .map(|s| s.to_string_lossy().into_owned())
                        .unwrap_or_else(|| format!("set{i}"))
                });
                (name, p.clone())
            })
            .collect::<Vec<(String, PathBuf)>>();
        for (i, (n, p)) in rollouts.iter().enumerate() {
            if let Some((_, q)) = rollouts[..i].iter().find(|(m, _)| m == n) {
                anyhow::bail!(
                    "--rollouts {} and {} would both be named {n} (their file stem): \
                     give each set its own --name (rows of per_unit.parquet and metrics.json \
                     are keyed by it)",
                    q.display(),
                    p.display()
                );
            }
        }
        let cfg = EvalConfig {
            data: a.scene.data().clone(),
            layouts: a.scene.layouts,
            rollouts,
            grid: a.grid,
            max_file_mb: settings.max_file_mb,
            out: a.out,
        };
        Ok((Box::new(cfg), a.workers.ctx(None)))
    }
}
