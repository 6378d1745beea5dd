//! The episode driver every episode stage runs on: list the episodes, take
//! this shard's range, map a worker over them in parallel with a progress
//! bar, hand the results back in path order with the "first task_id wins"
//! claim applied and rejections recorded, and at the end write the stage's
//! manifest entry from its serialised config. A stage is its per-episode
//! worker and what it does with each result.

use std::ops::Range;
use std::path::Path;
use std::time::Instant;

use serde_json::{json, Value};

use crate::alfred::source::{
    list_episodes, ordered_map_indexed, ordered_map_joined, EpisodeList, EpisodeRef, EpisodeSet,
};
use crate::alfred::task::TaskFilter;
use crate::alfred::traj::{Parsed, Rejection};
use crate::io::manifest;
use crate::io::parquet::OutputFile;
use crate::pipeline::report::RunReport;
use crate::pipeline::shard;
use crate::pipeline::stage::{Stage, StageCtx};
use crate::pipeline::StageError;

/// What a worker made of one episode file.
pub struct Read<W> {
    /// The task_id a valid file claims (whatever happens to the episode
    /// afterwards: filtered, no plan, bad layout); `None` for an invalid
    /// file.
    pub task_id: Option<String>,
    /// The skip or rejection to record, if any.
    pub rejection: Option<Rejection>,
    /// The stage's own result.
    pub work: W,
}

impl<W> Read<W> {
    /// A file that is not a valid episode.
    pub fn invalid(e: Rejection, work: W) -> Self {
        Read {
            task_id: None,
            rejection: Some(e),
            work,
        }
    }

    /// A valid episode the stage skips or rejects.
    pub fn rejected(task_id: String, e: Rejection, work: W) -> Self {
        Read {
            task_id: Some(task_id),
            rejection: Some(e),
            work,
        }
    }

    /// A valid episode the stage made something of.
    pub fn done(task_id: String, work: W) -> Self {
        Read {
            task_id: Some(task_id),
            rejection: None,
            work,
        }
    }
}

/// One result as the stage's sink sees it, in path order.
pub struct Claimed<'a, W> {
    /// The file.
    pub episode: &'a EpisodeRef,
    /// The task_id the file claims (valid files).
    pub task_id: Option<String>,
    /// The skip or rejection recorded for it (`duplicate_task_id` when an
    /// earlier episode holds its task_id).
    pub rejection: Option<Rejection>,
    /// The worker's result; `None` for a duplicate, which is dropped.
    pub work: Option<W>,
}

/// The episodes an episode stage reads: the data root, the task filter and
/// the splits (in a config, flattened: `data`, `task`, `splits`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Source {
    /// json_2.1.0 root (split folders below it).
    pub data: std::path::PathBuf,
    /// Which task types to keep.
    #[serde(serialize_with = "crate::pipeline::stage::by_name")]
    pub task: TaskFilter,
    /// Splits to read; `None` reads every split folder present.
    pub splits: Option<Vec<String>>,
    /// Largest episode file read, in MB (`--max-file-mb`): a larger one is
    /// rejected as `too_large`, so it decides what the outputs hold.
    pub max_file_mb: u64,
}

impl Source {
    /// The run of stage `name` over these episodes.
    pub fn episodes(&self, name: &'static str) -> Episodes<'_> {
        Episodes::new(
            name,
            &self.data,
            self.splits.as_deref(),
            Keep::Task(&self.task),
            self.cap(),
        )
    }

    /// The per-file cap in bytes.
    pub fn cap(&self) -> u64 {
        crate::alfred::source::cap_bytes(self.max_file_mb)
    }
}

/// Which valid episodes a stage keeps (the shards are balanced by them).
#[derive(Debug, Clone, Copy)]
pub enum Keep<'a> {
    /// Episodes with a plan whose task type passes the filter.
    Task(&'a TaskFilter),
    /// Every episode with a plan.
    WithPlan,
}

impl Keep<'_> {
    fn keeps(&self, p: &Parsed) -> bool {
        match (self, p) {
            (Keep::Task(t), Parsed::Episode(ep)) => t.keeps(&ep.task_type),
            (Keep::WithPlan, Parsed::Episode(_)) => true,
            (_, Parsed::NoPlan { .. }) => false,
        }
    }
}

/// An episode stage's run over the episodes of `data`.
pub struct Episodes<'a> {
    /// The stage's name (progress bar).
    pub name: &'static str,
    /// The data root.
    pub data: &'a Path,
    /// Splits (`None`: every split present).
    pub splits: Option<&'a [String]>,
    /// Which valid episodes the stage keeps.
    pub keep: Keep<'a>,
    /// The per-file cap in bytes.
    pub cap: u64,
    /// Print each rejection on stderr as it is recorded (a stage that goes
    /// over the same episodes again says them once).
    pub print: bool,
    /// Episodes in flight per thread: `drive` keeps at most this many times
    /// the thread count of results made and not yet written;
    /// `drive_joined` works in batches of that size, two at most in
    /// flight.
    pub batch_per_job: usize,
}

impl<'a> Episodes<'a> {
    /// The run of stage `name` over `splits` of `data`.
    pub fn new(
        name: &'static str,
        data: &'a Path,
        splits: Option<&'a [String]>,
        keep: Keep<'a>,
        cap: u64,
    ) -> Self {
        Episodes {
            name,
            data,
            splits,
            keep,
            cap,
            print: true,
            batch_per_job: 64,
        }
    }

    /// Lists every episode of the tree (a stage that names files from the
    /// whole list, so every shard names them alike, looks at it first).
    pub fn list(&self) -> Result<EpisodeList, StageError> {
        Ok(list_episodes(self.data, self.splits)?)
    }

    /// Maps `work` over this shard's episodes of `all` and hands each
    /// result to `sink` in path order, with the claim applied and the
    /// rejection recorded in `report`; returns the indices of this shard's
    /// episodes in `all`.
    pub fn drive<W: Send>(
        &self,
        all: &(impl EpisodeSet + ?Sized),
        ctx: &StageCtx,
        report: &mut RunReport,
        work: impl Fn(&EpisodeRef) -> Read<W> + Sync + Send,
        sink: impl FnMut(Claimed<'_, W>, &mut RunReport) -> Result<(), StageError>,
    ) -> Result<Range<usize>, StageError> {
        self.drive_with(all, ctx, report, sink, |range, each| {
            ordered_map_indexed(
                range.len(),
                ctx.jobs,
                self.batch_per_job,
                |i| {
                    let r = all.episode(range.start + i);
                    let read = work(&r);
                    (r, read)
                },
                each,
            )
        })
    }

    /// [`Episodes::drive`] with the work in two parallel halves and a
    /// sequential `join` between them that sees the first half's results in
    /// path order (a merge join against another table written in path
    /// order, such as `--panoramas`).
    #[allow(clippy::too_many_arguments)]
    pub fn drive_joined<A: Send, B: Send, W: Send>(
        &self,
        all: &(impl EpisodeSet + ?Sized),
        ctx: &StageCtx,
        report: &mut RunReport,
        first: impl Fn(&EpisodeRef) -> A + Sync + Send,
        join: impl FnMut(&A) -> B + Send,
        then: impl Fn(&EpisodeRef, A, B) -> Read<W> + Sync + Send,
        sink: impl FnMut(Claimed<'_, W>, &mut RunReport) -> Result<(), StageError>,
    ) -> Result<Range<usize>, StageError> {
        self.drive_with(all, ctx, report, sink, |range, each| {
            ordered_map_joined(
                range.len(),
                |i| all.episode(range.start + i),
                ctx.jobs,
                self.batch_per_job,
                first,
                join,
                |r, a, b| {
                    let read = then(&r, a, b);
                    (r, read)
                },
                each,
            )
        })
    }

    /// This shard's episodes through `map` (which hands each episode and
    /// its worker result to `each`, in path order), with the claim, the
    /// record and the progress bar around `sink`.
    fn drive_with<W>(
        &self,
        all: &(impl EpisodeSet + ?Sized),
        ctx: &StageCtx,
        report: &mut RunReport,
        mut sink: impl FnMut(Claimed<'_, W>, &mut RunReport) -> Result<(), StageError>,
        map: impl FnOnce(
            Range<usize>,
            &mut dyn FnMut((EpisodeRef, Read<W>)) -> Result<(), StageError>,
        ) -> Result<(), StageError>,
    ) -> Result<Range<usize>, StageError> {
        let keep = self.keep;
        let (range, mut first_claim) =
            shard::select(all, ctx.shard, ctx.jobs, self.cap, &move |p| keep.keeps(p));
        let pb = crate::pipeline::progress::bar(range.len() as u64, self.name, ctx.progress);
        let mut index = range.start;
        map(
            range.clone(),
            &mut |(episode, read)| -> Result<(), StageError> {
                report.read += 1;
                pb.inc(1);
                let duplicate = read
                    .task_id
                    .as_deref()
                    .and_then(|id| first_claim.claim(all, index, id).err());
                index += 1;
                let (rejection, work) = match duplicate {
                    Some(e) => (Some(e), None),
                    None => (read.rejection, Some(read.work)),
                };
                if let Some(e) = &rejection {
                    report.record(&episode.path, e, |line| {
                        if self.print {
                            pb.suspend(|| eprintln!("{line}"))
                        }
                    });
                }
                sink(
                    Claimed {
                        episode: &episode,
                        task_id: read.task_id,
                        rejection,
                        work,
                    },
                    report,
                )
            },
        )?;
        pb.finish_and_clear();
        Ok(range)
    }
}

/// Reads an episode of `source`, applies its task filter and assembles its
/// proxy scene on its floor plan, then hands the episode, the layout and
/// the scene to `then`. What cannot be read, is filtered out or has no
/// scene becomes the `Read` a worker returns, with `empty()` as its work.
pub fn with_scene<W>(
    r: &EpisodeRef,
    source: &Source,
    plans: &crate::scene::FloorPlans,
    sizes: &crate::scene::sizes::SizeTable,
    atlas: Option<&crate::scene::atlas::Atlas>,
    empty: impl Fn() -> W,
    then: impl FnOnce(
        &crate::alfred::traj::Episode,
        &crate::alfred::layout::Layout,
        crate::scene::Scene,
    ) -> W,
) -> Read<W> {
    use crate::alfred::traj::{Reason, Rejection};
    let read = crate::alfred::source::read_episode_full(r, source.cap());
    // The views take a hundred times as long as the read: the file's
    // buffer is not kept for the next one.
    crate::alfred::source::release_read_buffer();
    let ep = match read {
        Err(e) => return Read::invalid(e, empty()),
        Ok(Parsed::NoPlan { task_id, .. }) => {
            return Read::rejected(task_id, Rejection::expected(Reason::NoPlan), empty())
        }
        Ok(Parsed::Episode(ep)) => ep,
    };
    let rejected =
        |reason, detail| Read::rejected(ep.task_id.clone(), Rejection { reason, detail }, empty());
    if !source.task.keeps(&ep.task_type) {
        return rejected(Reason::TaskFilter, String::new());
    }
    let fp = plans.get(&ep.floor_plan);
    let (layout, receptacles) = match fp.as_ref() {
        Ok(v) => v,
        Err(e) => return rejected(Reason::BadLayout, e.to_string()),
    };
    let scene = match crate::scene::assemble(&ep, receptacles, layout, sizes, atlas) {
        Ok(s) => s,
        Err(e) => return rejected(Reason::BadField, e.to_string()),
    };
    Read::done(ep.task_id.clone(), then(&ep, layout, scene))
}

/// The manifest entry of a stage run: the config it ran with (plus the
/// thread count and shard), its time, counts and files, and `extra` keys.
pub fn manifest_entry(
    stage: &dyn Stage,
    ctx: &StageCtx,
    started: Instant,
    report: &RunReport,
    outputs: &[OutputFile],
    extra: Value,
) -> Result<Value, StageError> {
    let mut arguments = stage.config()?;
    if let Value::Object(a) = &mut arguments {
        a.insert("jobs".into(), json!(ctx.jobs));
        a.insert("shard".into(), json!(ctx.shard.map(|s| s.to_string())));
    }
    let mut entry = json!({
        "version": env!("CARGO_PKG_VERSION"),
        "arguments": arguments,
        "seconds": started.elapsed().as_secs_f64(),
        "counts": report.to_json(),
        "outputs": outputs,
    });
    if let (Value::Object(e), Value::Object(x)) = (&mut entry, extra) {
        e.extend(x);
    }
    Ok(entry)
}

/// Writes a stage's entry to `OUT/manifest.json` and refreshes the dataset
/// card, unless the run is a shard (the runner's merge writes the union).
pub fn publish(stage: &dyn Stage, ctx: &StageCtx, entry: &Value) -> Result<(), StageError> {
    if ctx.shard.is_none() {
        manifest::update_stage(stage.out(), stage.command(), entry.clone())?;
        crate::export::card::refresh(stage.out());
    }
    Ok(())
}
