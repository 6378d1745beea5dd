//! `alfred-prep navigate`.

use std::path::PathBuf;

use clap::Args;

use alfred_prep::nav::policy::Policy;
use alfred_prep::pipeline::stage::{Stage, StageCtx};
use alfred_prep::scene::sizes::SizeTable;
use alfred_prep::stages::navigate::{Actor, NavigateConfig};

use super::panoramas::{DetectorArg, RendererArg};
use super::{Sharding, StageArgs, Workers};

/// Navigate closed loop on the proxy world, subgoal by subgoal, and write
/// the rollouts for `eval` (JSON Lines, mode subgoal).
///
/// Every navigation subgoal of every (episode, annotation) is a unit: the
/// agent starts at the expert's pose at the subgoal's first step; at each
/// step it sees the eight-view panorama's spatial tokens (as the examples
/// table holds them) and picks an action, applied on the walkable grid; a
/// unit ends at success, <<stop>>, the 10th failed action or the 1000th
/// step. `eval` scores the file: navigation SR, SPL, and the angle error of
/// the agent's goal_pred.
///
/// Policies: follow-goal (an oracle of the true goal angle; needs no
/// views), follow-goal:noise=DEG[,seed=S] (a localizer of known error),
/// random[:seed=S]. --agent "CMD ARGS" runs an external agent instead, one
/// process per worker, over JSON Lines on its stdin/stdout
/// (schemas/agent.schema.json; schemas/reference_agent.py is one).
///
/// Examples:
///   alfred-prep navigate --data DATA --layouts LAYOUTS --splits valid_seen --out nav.jsonl
///   alfred-prep navigate ... --policy follow-goal:noise=30 --out nav30.jsonl
///   alfred-prep navigate ... --agent "python3 schemas/reference_agent.py" --out ref.jsonl
#[derive(Debug, Args)]
#[command(verbatim_doc_comment)]
pub struct NavigateArgs {
    #[command(flatten)]
    scene: super::SceneArgs,
    /// Output file (JSON Lines rollouts).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    selection: super::Selection,
    /// A built-in policy (ignored with --agent).
    #[arg(long, default_value = "follow-goal", value_parser = Policy::parse)]
    policy: Policy,
    /// An external agent's command line, run by `sh -c` once per worker.
    #[arg(long, value_name = "CMD")]
    agent: Option<String>,
    /// Seconds an agent may take for one reply.
    #[arg(long, default_value_t = 60.0, value_name = "SECONDS", value_parser = parse_timeout)]
    agent_timeout: f64,
    /// Send the agent the true goal (sin, cos, dist) with every
    /// observation: for oracle experiments, never for a real localizer.
    #[arg(long)]
    reveal_goal: bool,
    /// Renderer backend.
    #[arg(long, value_enum, default_value_t = RendererArg::Proxy)]
    renderer: RendererArg,
    /// Detector.
    #[arg(long, value_enum, default_value_t = DetectorArg::Oracle)]
    detector: DetectorArg,
    /// A size table from `calibrate` [default: the committed one].
    #[arg(long)]
    sizes: Option<PathBuf>,
    #[command(flatten)]
    atlas: super::AtlasArg,
    /// Extra walkable cells: JSON {"FloorPlan8": [[gx, gz], ...], ...}.
    #[arg(long)]
    grid: Option<PathBuf>,
    #[command(flatten)]
    sharding: Sharding,
    #[command(flatten)]
    workers: Workers,
}

fn parse_timeout(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|_| format!("{s:?} is not a number of seconds"))?;
    if !(v.is_finite() && v > 0.0 && v <= 86_400.0) {
        return Err(format!("must be above 0 and at most a day, got {s}"));
    }
    Ok(v)
}

impl StageArgs for NavigateArgs {
    const NAME: &'static str = "navigate";

    fn into_stage(self, settings: super::Settings) -> anyhow::Result<(Box<dyn Stage>, StageCtx)> {
        let a = self;
        let sizes = SizeTable::load(
            a.sizes.as_deref(),
            alfred_prep::alfred::source::cap_bytes(settings.max_file_mb),
        )?;
        let (actor, agent_files) = match a.agent {
            Some(cmd) if cmd.trim().is_empty() => anyhow::bail!("--agent is empty"),
            Some(cmd) => {
                let files = NavigateConfig::files_of(&cmd);
                (Actor::Agent(cmd), files)
            }
            None => (Actor::Builtin(a.policy), Vec::new()),
        };
        let atlas = a.atlas.choice(settings)?;
        let cfg = NavigateConfig {
            source: a.selection.source(a.scene.data().clone(), settings),
            layouts: a.scene.layouts,
            out: a.out,
            actor,
            agent_timeout_s: a.agent_timeout,
            reveal_goal: a.reveal_goal,
            renderer: a.renderer.kind(),
            detector: a.detector.kind(),
            size_table: sizes.source,
            sizes: a.sizes,
            atlas_digest: atlas.digest(),
            atlas,
            grid: a.grid,
            agent_files,
        };
        Ok((Box::new(cfg), a.workers.ctx(a.sharding.shard)))
    }
}
