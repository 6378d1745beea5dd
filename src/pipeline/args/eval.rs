//! `alfred-prep eval` and `alfred-prep rollouts`.

use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::eval::rollout::Mode;
use crate::pipeline::eval::{EvalConfig, EvalSummary};
use crate::pipeline::rollouts::{Policy, RolloutsConfig};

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
    /// json_2.1.0 root (every split is read for the expert cells).
    #[arg(long, default_value = "fixtures/alfred")]
    data: PathBuf,
    /// ALFRED layouts folder (FloorPlanN-layout.npy).
    #[arg(long, default_value = "fixtures/layouts")]
    layouts: PathBuf,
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
    /// Worker threads [default: all cores].
    #[arg(long, value_parser = super::parse_jobs)]
    jobs: Option<usize>,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

fn read_grid(path: &PathBuf) -> anyhow::Result<HashMap<String, Vec<(i32, i32)>>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    let v: HashMap<String, Vec<[i32; 2]>> = serde_json::from_str(&text).with_context(|| {
        format!(
            "{}: expected {{\"FloorPlanN\": [[gx, gz], ...]}}",
            path.display()
        )
    })?;
    Ok(v.into_iter()
        .map(|(k, cells)| (k, cells.into_iter().map(|[x, z]| (x, z)).collect()))
        .collect())
}

impl EvalArgs {
    pub fn config(self) -> anyhow::Result<EvalConfig> {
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
        let mut inputs = vec![
            ("--data", a.data.as_path()),
            ("--layouts", a.layouts.as_path()),
        ];
        inputs.extend(a.rollouts.iter().map(|p| ("--rollouts", p.as_path())));
        if let Some(g) = &a.grid {
            inputs.push(("--grid", g.as_path()));
        }
        crate::io::outdir::refuse_onto_inputs("--out", &a.out, &inputs)?;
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
            .collect();
        let cfg = EvalConfig {
            data: a.data,
            layouts: a.layouts,
            rollouts,
            grid: a
                .grid
                .as_ref()
                .map(read_grid)
                .transpose()?
                .unwrap_or_default(),
            out: a.out,
            jobs: a.jobs.unwrap_or_else(super::default_jobs).max(1),
            progress: !a.quiet,
        };
        Ok(cfg)
    }
}

/// The line printed after an `eval` run.
pub fn eval_summary_text(s: &EvalSummary, cfg: &EvalConfig) -> String {
    format!(
        "eval: {} lines read, {} units, {} scored ({} left out: {}; {} lines rejected: {}) in {:.2} s ({:.3} s scoring); metrics in {}/metrics.md",
        s.report.read,
        s.units,
        s.report.written,
        s.report.skipped.values().sum::<u64>(),
        crate::pipeline::report::RunReport::counts_text(&s.report.skipped),
        s.report.errors.len(),
        crate::pipeline::report::RunReport::counts_text(&s.report.rejected),
        s.seconds,
        s.scoring_seconds,
        cfg.out.display()
    )
}

/// Write reference rollouts from a simple policy (JSON Lines).
///
/// One record per (episode, annotation, subgoal) in subgoal mode, per
/// (episode, annotation) in teacher_forced mode. `expert` replays the
/// expert (and stores success for non-navigation subgoals), `truncate:K`
/// drops the last K actions of each unit, `stop` writes no actions.
#[derive(Debug, Args)]
pub struct RolloutsArgs {
    /// json_2.1.0 root.
    #[arg(long, default_value = "fixtures/alfred")]
    data: PathBuf,
    /// Accepted for symmetry with eval (layouts are not needed to write rollouts).
    #[arg(long)]
    layouts: Option<PathBuf>,
    /// Comma-separated splits [default: every split present].
    #[arg(long)]
    splits: Option<String>,
    /// expert, truncate:K or stop.
    #[arg(long, default_value = "expert")]
    policy: String,
    /// subgoal, teacher_forced, or both as subgoal,teacher_forced (per
    /// episode, the records of each mode in this order).
    #[arg(long, default_value = "subgoal")]
    mode: String,
    /// Output file (JSON Lines).
    #[arg(long)]
    out: PathBuf,
    /// Worker threads [default: all cores].
    #[arg(long, value_parser = super::parse_jobs)]
    jobs: Option<usize>,
    /// Process shard I of N (0-based) of the episodes; writes
    /// OUT with a `.shard-IIIII-of-NNNNN` suffix before the extension.
    #[arg(long, value_parser = super::labels::parse_shard)]
    shard: Option<crate::pipeline::shard::Shard>,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

impl RolloutsArgs {
    pub fn config(self) -> anyhow::Result<RolloutsConfig> {
        let a = self;
        let mut modes = Vec::new();
        for m in super::comma_list(&a.mode) {
            let mode = match m.as_str() {
                "subgoal" => Mode::Subgoal,
                "teacher_forced" => Mode::TeacherForced,
                m => anyhow::bail!(
                    "unknown mode '{m}': use subgoal, teacher_forced or both (subgoal,teacher_forced)"
                ),
            };
            if modes.contains(&mode) {
                anyhow::bail!("mode {m} is given twice");
            }
            modes.push(mode);
        }
        if modes.is_empty() {
            anyhow::bail!("--mode needs subgoal, teacher_forced or both");
        }
        let out = match a.shard {
            Some(s) => s.path(&a.out),
            None => a.out.clone(),
        };
        crate::io::outdir::refuse_onto_inputs("--out", &out, &[("--data", &a.data)])?;
        Ok(RolloutsConfig {
            data: a.data,
            splits: a.splits.as_deref().map(super::comma_list),
            policy: Policy::parse(&a.policy).map_err(anyhow::Error::msg)?,
            modes,
            out: a.out,
            jobs: a.jobs.unwrap_or_else(super::default_jobs).max(1),
            shard: a.shard,
            tmp_dir: None,
            progress: !a.quiet,
        })
    }
}
