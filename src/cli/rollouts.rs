//! `alfred-prep rollouts`.

use std::path::PathBuf;

use clap::Args;

use alfred_prep::eval::rollout::Mode;
use alfred_prep::pipeline::stage::{Stage, StageCtx};
use alfred_prep::stages::rollouts::{Policy, RolloutsConfig};

use super::{comma_list, Sharding, StageArgs, Workers};

/// Write reference rollouts from a simple policy (JSON Lines).
///
/// One record per (episode, annotation, subgoal) in subgoal mode, per
/// (episode, annotation) in teacher_forced mode. `expert` replays the
/// expert (and stores success for non-navigation subgoals), `truncate:K`
/// drops the last K actions of each unit, `stop` writes no actions.
#[derive(Debug, Args)]
pub struct RolloutsArgs {
    #[command(flatten)]
    data: super::DataArg,
    /// Accepted for symmetry with eval (layouts are not needed to write rollouts).
    #[arg(long)]
    layouts: Option<PathBuf>,
    /// Comma-separated splits [default: every split present].
    #[arg(long)]
    splits: Option<String>,
    /// expert, truncate:K or stop.
    #[arg(long, default_value = "expert", value_parser = Policy::parse)]
    policy: Policy,
    /// subgoal, teacher_forced, or both as subgoal,teacher_forced (per
    /// episode, the records of each mode in this order).
    #[arg(long, default_value = "subgoal", value_parser = parse_modes)]
    mode: Modes,
    /// Output file (JSON Lines).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    sharding: Sharding,
    #[command(flatten)]
    workers: Workers,
}

/// `--mode`: the modes in order (a newtype: clap reads a bare `Vec` as a
/// repeated flag).
#[derive(Debug, Clone)]
struct Modes(Vec<Mode>);

fn parse_modes(s: &str) -> Result<Modes, String> {
    let mut modes = Vec::new();
    for m in comma_list(s) {
        let mode = match m.as_str() {
            "subgoal" => Mode::Subgoal,
            "teacher_forced" => Mode::TeacherForced,
            m => {
                return Err(format!(
                "unknown mode '{m}': use subgoal, teacher_forced or both (subgoal,teacher_forced)"
            ))
            }
        };
        if modes.contains(&mode) {
            return Err(format!("mode {m} is given twice"));
        }
        modes.push(mode);
    }
    if modes.is_empty() {
        return Err("--mode needs subgoal, teacher_forced or both".into());
    }
    Ok(Modes(modes))
}

impl StageArgs for RolloutsArgs {
    const NAME: &'static str = "rollouts";

    fn into_stage(self, settings: super::Settings) -> anyhow::Result<(Box<dyn Stage>, StageCtx)> {
        let a = self;
        let ctx = a.workers.ctx(a.sharding.shard);
        let cfg = RolloutsConfig {
            data: a.data.data,
            splits: a.splits.as_deref().map(comma_list),
            policy: a.policy,
            modes: a.mode.0,
            max_file_mb: settings.max_file_mb,
            out: a.out,
        };
        Ok((Box::new(cfg), ctx))
    }
}
