//! The `rollouts` stage: reference rollouts from simple policies, so the
//! metrics can be checked against known answers (contract §5).

use std::path::{Path, PathBuf};

use serde_json::json;

use crate::alfred::source::read_episode;
use crate::alfred::traj::{Episode, Parsed};
use crate::eval::rollout::{to_line, Mode, Rollout};
use crate::io::{AtomicFile, IoError};
use crate::pipeline::driver::{Episodes, Keep, Read};
use crate::pipeline::report::RunReport;
use crate::pipeline::stage::{by_name, MergeBy, Outcome, Stage, StageConfig, StageCtx};
use crate::pipeline::StageError;
use crate::replay::subgoal_spans;
use std::io::Write;

/// A reference policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Policy {
    /// The expert's own actions.
    Expert,
    /// The expert's actions without the last K of each unit.
    Truncate(usize),
    /// No actions at all.
    Stop,
}

/// A `--policy` that names no policy.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown policy '{0}': use expert, truncate:K or stop")]
pub struct UnknownPolicy(pub String);

impl Policy {
    /// Parses `expert`, `truncate:K` or `stop`.
    pub fn parse(s: &str) -> Result<Policy, UnknownPolicy> {
        match s {
            "expert" => Ok(Policy::Expert),
            "stop" => Ok(Policy::Stop),
            _ => s
                .strip_prefix("truncate:")
                .and_then(|k| k.parse().ok())
                .map(Policy::Truncate)
                .ok_or_else(|| UnknownPolicy(s.to_string())),
        }
    }

    fn apply<T: Copy>(self, actions: &[T]) -> Vec<T> {
        match self {
            Policy::Expert => actions.to_vec(),
            Policy::Truncate(k) => actions[..actions.len().saturating_sub(k)].to_vec(),
            Policy::Stop => Vec::new(),
        }
    }
}

impl std::fmt::Display for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Policy::Expert => f.write_str("expert"),
            Policy::Truncate(k) => write!(f, "truncate:{k}"),
            Policy::Stop => f.write_str("stop"),
        }
    }
}

/// A validated `rollouts` configuration.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RolloutsConfig {
    /// json_2.1.0 root.
    pub data: PathBuf,
    /// Splits to read (`None`: all present).
    pub splits: Option<Vec<String>>,
    /// Largest episode file read, in MB.
    pub max_file_mb: u64,
    /// Policy.
    #[serde(serialize_with = "by_name")]
    pub policy: Policy,
    /// `subgoal`, `teacher_forced` or both: per episode, the records of
    /// each mode in this order.
    #[serde(serialize_with = "mode_names")]
    pub modes: Vec<Mode>,
    /// Output JSON Lines file (a shard writes a shard-suffixed one beside it).
    #[serde(skip)]
    pub out: PathBuf,
}

fn mode_names<S: serde::Serializer>(modes: &[Mode], s: S) -> Result<S::Ok, S::Error> {
    s.collect_seq(modes.iter().map(|m| m.as_str()))
}

impl StageConfig for RolloutsConfig {
    const COMMAND: &'static str = "rollouts";
    const SHARDABLE: bool = true;
    const MERGE_BY: MergeBy = MergeBy::Concatenate;
    const ONE_FILE: bool = true;
    const OUTPUTS: &'static [(&'static str, &'static str)] = &[("", "JSON Lines rollouts")];

    fn inputs(&self) -> Vec<(&'static str, &Path)> {
        vec![("--data", self.data.as_path())]
    }
    fn out(&self) -> &Path {
        &self.out
    }
    fn run(&self, ctx: &StageCtx) -> anyhow::Result<Outcome> {
        let (report, n) = run(self, ctx)?;
        let file = self.out_file(ctx.shard);
        let summary = format!(
            "rollouts: {n} records from {} episodes to {}",
            report.written,
            file.display()
        );
        Ok(Outcome {
            entry: json!({"records": n, "counts": report.to_json()}),
            outputs: vec![(file, None)],
            ..Outcome::of_report(&report, summary)
        })
    }
}

/// The rollout records of one episode under a policy.
pub fn episode_rollouts(ep: &Episode, policy: Policy, mode: Mode) -> Vec<Rollout> {
    let all: Vec<_> = ep.low.iter().map(|a| a.action).collect();
    let mut out = Vec::new();
    for repeat_idx in 0..ep.annotations.len() {
        match mode {
            Mode::Subgoal => {
                for (k, (s, e)) in subgoal_spans(ep).into_iter().enumerate() {
                    if ep.subgoals[k].discrete_action == "NoOp" {
                        continue;
                    }
                    let success =
                        (policy == Policy::Expert && !ep.subgoals[k].is_nav()).then_some(true);
                    out.push(Rollout {
                        task_id: ep.task_id.clone(),
                        repeat_idx,
                        mode,
                        subgoal_idx: Some(k),
                        actions: policy.apply(&all[s..e]),
                        success,
                        ..Rollout::default()
                    });
                }
            }
            _ => out.push(Rollout {
                task_id: ep.task_id.clone(),
                repeat_idx,
                mode,
                actions: policy.apply(&all),
                ..Rollout::default()
            }),
        }
    }
    out
}

/// Runs the stage; returns the report and the number of records.
pub fn run(cfg: &RolloutsConfig, ctx: &StageCtx) -> Result<(RunReport, usize), StageError> {
    let cap = crate::alfred::source::cap_bytes(cfg.max_file_mb);
    let episodes = Episodes::new(
        "rollouts",
        &cfg.data,
        cfg.splits.as_deref(),
        Keep::WithPlan,
        cap,
    );
    // Written as the episodes come, into a file that appears whole.
    let path = cfg.out_file(ctx.shard);
    let mut out = AtomicFile::create(&path, ctx.tmp_dir.as_deref())?;
    let mut n = 0;
    let mut report = RunReport::default();
    episodes.drive(
        &episodes.list()?,
        ctx,
        &mut report,
        |r| match read_episode(r, cap) {
            Err(e) => Read::invalid(e, None),
            Ok(p) => Read::done(p.task_id().to_string(), Some(p)),
        },
        |c, report| {
            if let Some(Some(Parsed::Episode(ep))) = c.work {
                let rs: Vec<Rollout> = cfg
                    .modes
                    .iter()
                    .flat_map(|&m| episode_rollouts(&ep, cfg.policy, m))
                    .collect();
                report.written += u64::from(!rs.is_empty());
                for r in rs {
                    let mut line = to_line(&r);
                    line.push('\n');
                    out.write_all(line.as_bytes())
                        .map_err(|e| IoError::file(&path, e))?;
                    n += 1;
                }
            }
            Ok(())
        },
    )?;
    out.commit()?;
    Ok((report, n))
}
