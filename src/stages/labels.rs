//! The `labels` stage: every expert trajectory replayed into the `steps`,
//! `subgoals` and `episodes` tables (contract §1-3).

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde_json::json;

use crate::alfred::source::{read_episode, EpisodeRef};
use crate::alfred::traj::{Parsed, Reason, Rejection};
use crate::io::parquet::{OutputFile, ShardedWriter};
use crate::io::{outdir::Staging, IoError};
use crate::labels::tokens::{EpisodePanoramas, PanoramaTable};
use crate::labels::{episode_labels, episode_row_batch, EpisodeLabels, EpisodeRow};
use crate::pipeline::driver::{manifest_entry, publish, Claimed, Read, Source};
use crate::pipeline::report::RunReport;
use crate::pipeline::shard;
use crate::pipeline::stage::{Outcome, StageConfig, StageCtx};
use crate::pipeline::StageError;
use crate::schema;

/// The tables this stage owns under `OUT` (`examples` only with
/// `--panoramas`).
pub const TABLES: [&str; 4] = ["steps", "subgoals", "episodes", "examples"];

/// A validated `labels` configuration.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LabelsConfig {
    /// The episodes read.
    #[serde(flatten)]
    pub source: Source,
    /// Output root.
    #[serde(skip)]
    pub out: PathBuf,
    /// Episodes per Parquet shard.
    pub episodes_per_shard: usize,
    /// `OUT/panoramas` of a `panoramas` run: adds the `tokens` column.
    pub panoramas: Option<PathBuf>,
}

impl StageConfig for LabelsConfig {
    const COMMAND: &'static str = "labels";
    const SHARDABLE: bool = true;
    const OUTPUTS: &'static [(&'static str, &'static str)] = &[
        ("steps", "Parquet: goal angles (and tokens) per step"),
        ("subgoals", "Parquet: granular instruction examples"),
        ("episodes", "Parquet: one row per episode read"),
        (
            "examples",
            "Parquet: one row per (nav step, annotation): train on this",
        ),
    ];

    fn inputs(&self) -> Vec<(&'static str, &Path)> {
        let mut v = vec![("--data", self.source.data.as_path())];
        v.extend(self.panoramas.as_deref().map(|p| ("--panoramas", p)));
        v
    }
    fn out(&self) -> &Path {
        &self.out
    }
    fn writes(&self, output: &str) -> bool {
        output != "examples" || self.panoramas.is_some()
    }
    fn run(&self, ctx: &StageCtx) -> anyhow::Result<Outcome> {
        let s = run(self, ctx)?;
        Ok(Outcome {
            entry: s.entry.clone(),
            ..Outcome::of_report(&s.report, s.text(&self.out)).with_files(&self.out, &s.outputs)
        })
    }
}

/// `--panoramas` holds views of none of the episodes read: a wrong folder
/// (nothing is written).
#[derive(Debug, thiserror::Error)]
#[error("--panoramas {}: no views of any of the {episodes} episodes read (a panorama table of other episodes?); nothing was written", dir.display())]
pub struct NoPanoramaMatch {
    /// The folder.
    pub dir: PathBuf,
    /// Episodes without views.
    pub episodes: u64,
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
    /// Rejected or skipped: the episode row, when the file told enough for
    /// one beyond its path.
    Skipped(Option<Box<EpisodeRow>>),
    Labelled(Box<EpisodeRow>, Box<EpisodeLabels>, usize),
    /// Its rows could not be built: the stage stops.
    Failed(IoError),
}

/// The first half of a worker's episode: read, checked and filtered; an
/// episode to label waits for its panoramas (`--panoramas`).
enum Parsed1 {
    Done(Read<Work>),
    Label(Box<crate::alfred::traj::Episode>, Box<EpisodeRow>),
}

fn read(r: &EpisodeRef, source: &Source) -> Parsed1 {
    let task = &source.task;
    let ep = match read_episode(r, source.cap()) {
        Err(e) => return Parsed1::Done(Read::invalid(e, Work::Skipped(None))),
        Ok(Parsed::NoPlan {
            task_id,
            floor_plan,
            n_annotations,
        }) => {
            let row = EpisodeRow {
                split: r.split.clone(),
                task_id: task_id.clone(),
                floor_plan: Some(floor_plan),
                n_annotations: Some(n_annotations as i32),
                ..EpisodeRow::default()
            };
            return Parsed1::Done(Read::rejected(
                task_id,
                Rejection::expected(Reason::NoPlan),
                Work::Skipped(Some(Box::new(row))),
            ));
        }
        Ok(Parsed::Episode(ep)) => ep,
    };
    let row = EpisodeRow {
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
        return Parsed1::Done(Read::rejected(
            ep.task_id.clone(),
            Rejection::expected(Reason::TaskFilter),
            Work::Skipped(Some(Box::new(row))),
        ));
    }
    Parsed1::Label(ep, Box::new(row))
}

/// The episode's panoramas, read from the table in path order (the merge
/// join): `None` without `--panoramas`.
type Joined = Option<Result<Option<EpisodePanoramas>, IoError>>;

fn label(r: &EpisodeRef, first: Parsed1, panoramas: Joined) -> Read<Work> {
    let (ep, mut row) = match first {
        Parsed1::Done(read) => return read,
        Parsed1::Label(ep, row) => (ep, row),
    };
    // With --panoramas every labelled episode gets the tokens column; one
    // without navigation steps needs no views (an empty set).
    let views = match panoramas {
        None => None,
        Some(Err(e)) => return Read::done(ep.task_id.clone(), Work::Failed(e)),
        Some(Ok(Some(p))) => Some(p),
        Some(Ok(None)) => {
            let has_nav = ep.low.iter().any(|a| ep.subgoals[a.high_idx].is_nav());
            if has_nav {
                row.status = Reason::NoPanorama.as_str().into();
                return Read::rejected(
                    ep.task_id.clone(),
                    Rejection::new(
                        Reason::NoPanorama,
                        "the --panoramas folder has no views of this episode (run panoramas on the same episodes)",
                    ),
                    Work::Skipped(Some(row)),
                );
            }
            Some(EpisodePanoramas::default())
        }
    };
    let labels = match episode_labels(&r.split, &ep, views.as_ref()) {
        Ok(l) => l,
        Err(e) => return Read::done(ep.task_id.clone(), Work::Failed(e)),
    };
    row.location_mismatches = Some(labels.location_mismatches as i32);
    let missing_end = usize::from(!ep.has_end);
    Read::done(
        ep.task_id.clone(),
        Work::Labelled(row, Box::new(labels), missing_end),
    )
}

/// Runs the stage.
pub fn run(cfg: &LabelsConfig, ctx: &StageCtx) -> Result<LabelsSummary, StageError> {
    let start = Instant::now();
    let mut episodes = cfg.source.episodes("labels");
    if cfg.panoramas.is_some() {
        // An episode's examples with their tokens are up to a few
        // megabytes: one episode per worker keeps memory flat.
        episodes.batch_per_job = 1;
    }
    let all = episodes.list()?;
    let mut panoramas = cfg
        .panoramas
        .as_deref()
        .map(|p| PanoramaTable::open_shard(p, ctx.shard))
        .transpose()?;
    std::fs::create_dir_all(&cfg.out).map_err(|e| IoError::file(&cfg.out, e))?;
    let staging = Staging::new(&cfg.out, &shard::stage_dir("labels", ctx.shard))?;
    let suffix = ctx.shard.map(|s| s.suffix());
    let writer = |table: &str, schema| {
        Ok::<_, IoError>(
            ShardedWriter::new(
                &staging.table_dir(table),
                table,
                schema,
                cfg.episodes_per_shard,
            )?
            .with_shard(suffix.clone()),
        )
    };
    let mut steps = writer(
        "steps",
        if panoramas.is_some() {
            schema::steps_with_tokens()
        } else {
            schema::steps()
        },
    )?;
    let mut subgoals = writer("subgoals", schema::subgoals())?;
    let mut episode_rows = writer("episodes", schema::episodes())?;
    let mut examples = match panoramas {
        Some(_) => Some(writer("examples", schema::examples())?),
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

    let mut report = RunReport::default();
    let sink = |c: Claimed<'_, Work>, report: &mut RunReport| {
        let row = match c.work {
            Some(Work::Labelled(mut row, labels, missing_end)) => {
                let split = &c.episode.split;
                steps.write_episode(split, &labels.steps)?;
                subgoals.write_episode(split, &labels.subgoals)?;
                if let (Some(w), Some(b)) = (examples.as_mut(), &labels.examples) {
                    w.write_episode(split, b)?;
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
            Some(Work::Failed(e)) => return Err(e.into()),
            Some(Work::Skipped(Some(row))) => *row,
            Some(Work::Skipped(None)) | None => EpisodeRow {
                split: c.episode.split.clone(),
                task_id: c.task_id.unwrap_or_else(|| c.episode.trial.clone()),
                ..EpisodeRow::default()
            },
        };
        let row = match &c.rejection {
            Some(e) => EpisodeRow {
                status: e.reason.as_str().into(),
                ..row
            },
            None => row,
        };
        episode_rows.write_episode(&c.episode.split, &episode_row_batch(&row)?)?;
        Ok(())
    };
    match &mut panoramas {
        // The merge join: read in parallel, join in path order, label in
        // parallel.
        Some(table) => episodes.drive_joined(
            &all,
            ctx,
            &mut report,
            |r| read(r, &cfg.source),
            |first| match first {
                Parsed1::Label(ep, _) => Some(table.episode(&ep.task_id)),
                Parsed1::Done(_) => None,
            },
            label,
            sink,
        )?,
        // Nothing to join: one parallel pass, each episode labelled right
        // after it is read.
        None => episodes.drive(
            &all,
            ctx,
            &mut report,
            |r| label(r, read(r, &cfg.source), None),
            sink,
        )?,
    };
    if let Some(dir) = &cfg.panoramas {
        let unmatched = report.rejected.get("no_panorama").copied().unwrap_or(0);
        if unmatched > 0 && report.written == 0 {
            return Err(StageError::Other(Box::new(NoPanoramaMatch {
                dir: dir.clone(),
                episodes: unmatched,
            })));
        }
    }

    let mut outputs = steps.finish()?;
    outputs.extend(subgoals.finish()?);
    outputs.extend(episode_rows.finish()?);
    if let Some(w) = examples {
        outputs.extend(w.finish()?);
    }
    match ctx.shard {
        None => staging.commit(tables)?,
        Some(sh) => staging.commit_merge(tables, &|_, f| sh.replaces(f))?,
    }
    let entry = manifest_entry(cfg, ctx, start, &report, &outputs, json!({}))?;
    publish(cfg, ctx, &entry)?;
    Ok(LabelsSummary {
        report,
        outputs,
        seconds: start.elapsed().as_secs_f64(),
        entry,
    })
}
