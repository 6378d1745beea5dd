//! The `labels` stage: every expert trajectory replayed into the `steps`,
//! `subgoals` and `episodes` tables (SPEC sections 1-3).

use std::path::PathBuf;
use std::time::Instant;

use serde_json::json;

use crate::alfred::source::{list_episodes, ordered_map, read_episode, EpisodeRef, SourceError};
use crate::alfred::task::TaskFilter;
use crate::alfred::traj::{Parsed, Reason, Rejection};
use crate::io::parquet::{OutputFile, ShardedWriter};
use crate::io::{manifest, outdir::Staging, IoError};
use crate::labels::tokens::PanoramaIndex;
use crate::labels::{episode_labels, episode_row_batch, EpisodeLabels, EpisodeRow};
use crate::pipeline::progress;
use crate::pipeline::report::RunReport;
use crate::pipeline::shard::{self, Shard};
use crate::schema;

/// The tables this stage owns under `OUT` (`examples` only with
/// `--panoramas`).
pub const TABLES: [&str; 4] = ["steps", "subgoals", "episodes", "examples"];

/// A validated `labels` configuration.
#[derive(Debug, Clone)]
pub struct LabelsConfig {
    /// json_2.1.0 root (split folders below it).
    pub data: PathBuf,
    /// Output root.
    pub out: PathBuf,
    /// Which task types to keep.
    pub task: TaskFilter,
    /// Splits to read; `None` reads every split folder present.
    pub splits: Option<Vec<String>>,
    /// Worker threads.
    pub jobs: usize,
    /// Episodes per Parquet shard.
    pub episodes_per_shard: usize,
    /// Show a progress bar on stderr.
    pub progress: bool,
    /// `OUT/panoramas` of a `panoramas` run: adds the `tokens` column.
    pub panoramas: Option<PathBuf>,
    /// Process only this shard of the episodes (shard-suffixed files, no
    /// manifest entry: the runner's merge writes it).
    pub shard: Option<Shard>,
}

impl Default for LabelsConfig {
    fn default() -> Self {
        LabelsConfig {
            data: PathBuf::from("fixtures/alfred"),
            out: PathBuf::from("out"),
            task: TaskFilter::All,
            splits: None,
            jobs: std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1),
            episodes_per_shard: 1000,
            progress: true,
            panoramas: None,
            shard: None,
        }
    }
}

/// Errors that stop the stage.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// The input tree cannot be listed.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// An output cannot be written.
    #[error(transparent)]
    Io(#[from] IoError),
}

/// What the stage did.
#[derive(Debug)]
pub struct LabelsSummary {
    /// Counts, errors, quirks.
    pub report: RunReport,
    /// Files written.
    pub outputs: Vec<OutputFile>,
    /// Wall time in seconds.
    pub seconds: f64,
    /// The stage's manifest entry (written to the manifest unless sharded).
    pub entry: serde_json::Value,
}

impl LabelsSummary {
    /// Rows written to a table.
    pub fn rows(&self, table: &str) -> u64 {
        self.outputs
            .iter()
            .filter(|f| f.path.starts_with(&format!("{table}/")))
            .map(|f| f.rows)
            .sum()
    }

    /// The one-paragraph summary printed at the end.
    pub fn text(&self, out: &std::path::Path) -> String {
        let r = &self.report;
        format!(
            "labels: read {} episodes in {:.2} s, wrote {} ({} steps, {} subgoal rows, {} episode rows{}) to {}; \
             skipped {} ({}); rejected {} ({}); quirks: {}.",
            r.read,
            self.seconds,
            r.written,
            self.rows("steps"),
            self.rows("subgoals"),
            self.rows("episodes"),
            match self.rows("examples") {
                0 => String::new(),
                n => format!(", {n} examples"),
            },
            out.display(),
            r.skipped.values().sum::<u64>(),
            RunReport::counts_text(&r.skipped),
            r.rejected.values().sum::<u64>(),
            RunReport::counts_text(&r.rejected),
            RunReport::counts_text(&r.quirks),
        )
    }
}

/// What a worker makes of one episode file.
enum Work {
    Rejected(Rejection),
    NoPlan {
        task_id: String,
        floor_plan: String,
        n_annotations: usize,
    },
    Filtered(Box<EpisodeRow>),
    Labelled(Box<EpisodeRow>, Box<EpisodeLabels>, usize),
}

fn work(r: &EpisodeRef, task: &TaskFilter, panoramas: Option<&PanoramaIndex>) -> Work {
    let parsed = match read_episode(r) {
        Ok(p) => p,
        Err(e) => return Work::Rejected(e),
    };
    let ep = match parsed {
        Parsed::NoPlan {
            task_id,
            floor_plan,
            n_annotations,
        } => {
            return Work::NoPlan {
                task_id,
                floor_plan,
                n_annotations,
            }
        }
        Parsed::Episode(ep) => ep,
    };
    let mut row = EpisodeRow {
        split: r.split.clone(),
        task_id: ep.task_id.clone(),
        task_type: Some(ep.task_type.clone()),
        floor_plan: Some(ep.floor_plan.clone()),
        n_low: Some(ep.low.len() as i32),
        n_subgoals: Some(ep.subgoals.len() as i32),
        n_annotations: Some(ep.annotations.len() as i32),
        has_end: Some(ep.has_end),
        location_mismatches: None,
        status: "ok".into(),
    };
    if !task.keeps(&ep.task_type) {
        row.status = Reason::TaskFilter.as_str().into();
        return Work::Filtered(Box::new(row));
    }
    let labels = episode_labels(&r.split, &ep, panoramas);
    row.location_mismatches = Some(labels.location_mismatches as i32);
    let has_end = ep.has_end;
    Work::Labelled(Box::new(row), Box::new(labels), usize::from(!has_end))
}

/// Runs the stage.
pub fn run(cfg: &LabelsConfig) -> Result<LabelsSummary, StageError> {
    let start = Instant::now();
    let all = list_episodes(&cfg.data, cfg.splits.as_deref())?;
    let (refs, mut first) = shard::select(&all, cfg.shard, cfg.jobs, &shard::keeps_task(&cfg.task));
    let panoramas = cfg
        .panoramas
        .as_deref()
        .map(|p| PanoramaIndex::load_shard(p, cfg.shard))
        .transpose()?;
    std::fs::create_dir_all(&cfg.out).map_err(|e| IoError::file(&cfg.out, e))?;
    let staging = Staging::new(&cfg.out, &shard::stage_dir("labels", cfg.shard))?;
    let suffix = cfg.shard.map(|s| s.suffix());
    let per = cfg.episodes_per_shard;
    let steps_schema = if panoramas.is_some() {
        schema::steps_with_tokens()
    } else {
        schema::steps()
    };
    let mut steps = ShardedWriter::new(&staging.table_dir("steps"), "steps", steps_schema, per)?
        .with_shard(suffix.clone());
    let mut subgoals = ShardedWriter::new(
        &staging.table_dir("subgoals"),
        "subgoals",
        schema::subgoals(),
        per,
    )?
    .with_shard(suffix.clone());
    let mut episodes = ShardedWriter::new(
        &staging.table_dir("episodes"),
        "episodes",
        schema::episodes(),
        per,
    )?
    .with_shard(suffix.clone());
    let mut examples = match panoramas {
        Some(_) => Some(
            ShardedWriter::new(
                &staging.table_dir("examples"),
                "examples",
                schema::examples(),
                per,
            )?
            .with_shard(suffix),
        ),
        None => None,
    };
    // Without panoramas there are no examples: an `examples/` an earlier run
    // with them wrote is emptied (it would no longer match `steps`).
    let stale_examples = panoramas.is_none() && crate::io::outdir::owns_table(&cfg.out, "examples");
    if stale_examples {
        let dir = staging.table_dir("examples");
        std::fs::create_dir_all(&dir).map_err(|e| IoError::file(&dir, e))?;
    }
    let tables = if panoramas.is_some() || stale_examples {
        &TABLES[..]
    } else {
        &TABLES[..3]
    };

    let pb = progress::bar(refs.len() as u64, "labels", cfg.progress);
    let mut report = RunReport::default();
    let mut index = 0usize;
    ordered_map(
        refs,
        cfg.jobs,
        |r| work(r, &cfg.task, panoramas.as_ref()),
        |w| -> Result<(), StageError> {
            let r = &refs[index];
            index += 1;
            report.read += 1;
            pb.inc(1);
            let reject = |report: &mut RunReport, e: Rejection| {
                report.record(&r.path, &e, |line| pb.suspend(|| eprintln!("{line}")));
                EpisodeRow {
                    split: r.split.clone(),
                    task_id: r.trial.clone(),
                    status: e.reason.as_str().into(),
                    ..EpisodeRow::default()
                }
            };
            // The first episode of a task_id in path order wins.
            let task_id = match &w {
                Work::Rejected(_) => None,
                Work::NoPlan { task_id, .. } => Some(task_id.clone()),
                Work::Filtered(row) | Work::Labelled(row, ..) => Some(row.task_id.clone()),
            };
            let duplicate = task_id.as_ref().and_then(|id| first.claim(id).err());
            let row = if let Some(e) = duplicate {
                let mut row = reject(&mut report, e);
                row.task_id = task_id.unwrap_or_default();
                row
            } else {
                match w {
                    Work::Rejected(e) => reject(&mut report, e),
                    Work::NoPlan {
                        task_id,
                        floor_plan,
                        n_annotations,
                    } => {
                        let e = Rejection {
                            reason: Reason::NoPlan,
                            detail: String::new(),
                        };
                        report.record(&r.path, &e, |_| {});
                        EpisodeRow {
                            split: r.split.clone(),
                            task_id,
                            floor_plan: Some(floor_plan),
                            n_annotations: Some(n_annotations as i32),
                            status: e.reason.as_str().into(),
                            ..EpisodeRow::default()
                        }
                    }
                    Work::Filtered(row) => {
                        let e = Rejection {
                            reason: Reason::TaskFilter,
                            detail: String::new(),
                        };
                        report.record(&r.path, &e, |_| {});
                        *row
                    }
                    Work::Labelled(mut row, labels, missing_end) => {
                        steps.write_episode(&labels.steps)?;
                        subgoals.write_episode(&labels.subgoals)?;
                        if let (Some(w), Some(b)) = (examples.as_mut(), &labels.examples) {
                            w.write_episode(b)?;
                        }
                        if labels.usable_annotations == 0 {
                            // Steps are written, but no annotation gives
                            // subgoal (or example) rows.
                            row.status = "high_descs_mismatch".into();
                        }
                        report.written += 1;
                        report.quirk("missing_end", missing_end as u64);
                        report.quirk("location_mismatch", labels.location_mismatches as u64);
                        report.quirk("high_descs_mismatch", labels.high_descs_mismatches as u64);
                        report.quirk("missing_panorama", labels.missing_panoramas as u64);
                        *row
                    }
                }
            };
            episodes.write_episode(&episode_row_batch(&row))?;
            Ok(())
        },
    )?;
    pb.finish_and_clear();

    let mut outputs = steps.finish()?;
    outputs.extend(subgoals.finish()?);
    outputs.extend(episodes.finish()?);
    if let Some(w) = examples {
        outputs.extend(w.finish()?);
    }
    match cfg.shard {
        None => staging.commit(tables)?,
        Some(sh) => staging.commit_merge(tables, &|_, f| sh.replaces(f))?,
    }
    let seconds = start.elapsed().as_secs_f64();
    let entry = json!({
        "version": env!("CARGO_PKG_VERSION"),
        "arguments": {
            "data": cfg.data.display().to_string(),
            "task": cfg.task.name(),
            "splits": cfg.splits,
            "jobs": cfg.jobs,
            "episodes_per_shard": cfg.episodes_per_shard,
            "panoramas": cfg.panoramas.as_ref().map(|p| p.display().to_string()),
            "shard": cfg.shard.map(|s| s.to_string()),
        },
        "seconds": seconds,
        "counts": report.to_json(),
        "outputs": outputs,
    });
    if cfg.shard.is_none() {
        manifest::update_stage(&cfg.out, "labels", entry.clone())?;
        crate::pipeline::card::refresh(&cfg.out);
    }
    Ok(LabelsSummary {
        report,
        outputs,
        seconds,
        entry,
    })
}
