//! The `rollouts` stage: reference rollouts from simple policies, so the
//! metrics can be checked against known answers (SPEC section 5).

use std::path::PathBuf;

use crate::alfred::source::{list_episodes, ordered_map, read_episode};
use crate::alfred::traj::{Episode, Parsed};
use crate::eval::rollout::{to_line, Mode, Rollout};
use crate::io::{write_atomic_in, IoError};
use crate::pipeline::labels::StageError;
use crate::pipeline::report::RunReport;
use crate::pipeline::shard::{self, Shard};
use crate::replay::subgoal_spans;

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

impl Policy {
    /// Parses `expert`, `truncate:K` or `stop`.
    pub fn parse(s: &str) -> Result<Policy, String> {
        match s {
            "expert" => Ok(Policy::Expert),
            "stop" => Ok(Policy::Stop),
            _ => s
                .strip_prefix("truncate:")
                .and_then(|k| k.parse().ok())
                .map(Policy::Truncate)
                .ok_or_else(|| format!("unknown policy '{s}': use expert, truncate:K or stop")),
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

/// A validated `rollouts` configuration.
#[derive(Debug, Clone)]
pub struct RolloutsConfig {
    /// json_2.1.0 root.
    pub data: PathBuf,
    /// Splits to read (`None`: all present).
    pub splits: Option<Vec<String>>,
    /// Policy.
    pub policy: Policy,
    /// `subgoal`, `teacher_forced` or both: per episode, the records of
    /// each mode in this order.
    pub modes: Vec<Mode>,
    /// Output JSON Lines file.
    pub out: PathBuf,
    /// Worker threads.
    pub jobs: usize,
    /// Process only this shard of the episodes; the file name gets the
    /// shard suffix (`expert.shard-00001-of-00004.jsonl`).
    pub shard: Option<Shard>,
    /// Where the temporary file goes (default: beside the output).
    pub tmp_dir: Option<PathBuf>,
    /// A progress bar.
    pub progress: bool,
}

impl RolloutsConfig {
    /// The file this run writes.
    pub fn out_file(&self) -> PathBuf {
        match self.shard {
            Some(s) => s.path(&self.out),
            None => self.out.clone(),
        }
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
                        mode: Some(mode),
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
                mode: Some(mode),
                actions: policy.apply(&all),
                ..Rollout::default()
            }),
        }
    }
    out
}

/// Runs the stage; returns the report and the number of records.
pub fn run(cfg: &RolloutsConfig) -> Result<(RunReport, usize), StageError> {
    let all = list_episodes(&cfg.data, cfg.splits.as_deref())?;
    let (refs, mut first) = shard::select(&all, cfg.shard, cfg.jobs, &|p| {
        matches!(p, Parsed::Episode(_))
    });
    let mut text = String::new();
    let mut n = 0;
    let mut report = RunReport::default();
    let pb = crate::pipeline::progress::bar(refs.len() as u64, "rollouts", cfg.progress);
    ordered_map(
        refs,
        cfg.jobs,
        |r| read_episode(r).map(|p| (p.task_id().to_string(), p)),
        |res| -> Result<(), StageError> {
            let path = &refs[report.read as usize].path;
            report.read += 1;
            pb.inc(1);
            let parsed = res.and_then(|(id, p)| first.claim(&id).map(|()| p));
            match parsed {
                Ok(Parsed::Episode(ep)) => {
                    let rs: Vec<Rollout> = cfg
                        .modes
                        .iter()
                        .flat_map(|&m| episode_rollouts(&ep, cfg.policy, m))
                        .collect();
                    report.written += u64::from(!rs.is_empty());
                    for r in rs {
                        text.push_str(&to_line(&r));
                        text.push('\n');
                        n += 1;
                    }
                }
                Ok(Parsed::NoPlan { .. }) => {}
                Err(e) => report.record(path, &e, |line| pb.suspend(|| eprintln!("{line}"))),
            }
            Ok(())
        },
    )?;
    pb.finish_and_clear();
    write_atomic_in(&cfg.out_file(), text.as_bytes(), cfg.tmp_dir.as_deref())
        .map_err(|e: IoError| StageError::Io(e))?;
    Ok((report, n))
}
