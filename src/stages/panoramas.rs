//! The `panoramas` stage: at every navigation step (or every step) the
//! agent looks around in eight views 45 degrees apart; each view is
//! rendered, detected and written as a row of `OUT/panoramas/`.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use arrow::array::{
    ArrayRef, Float32Array, Int16Array, Int32Array, Int8Array, ListArray, RecordBatch, StringArray,
    StringBuilder, StructArray,
};
use arrow::buffer::OffsetBuffer;
use serde_json::json;

use crate::alfred::source::{EpisodeList, EpisodeRef};
use crate::alfred::traj::Episode;
use crate::detect::{Detection, Detector, DetectorKind};
use crate::geometry::{view_camera, VIEWS};
use crate::io::parquet::{OutputFile, ShardedWriter};
use crate::io::{outdir::Staging, IoError};
use crate::pipeline::driver::{manifest_entry, publish, with_scene, Read, Source};
use crate::pipeline::memory::{self, Threshold};
use crate::pipeline::report::RunReport;
use crate::pipeline::shard;
use crate::pipeline::stage::{by_name, Outcome, StageConfig, StageCtx};
use crate::pipeline::StageError;
use crate::render::{Renderer, RendererKind};
use crate::replay::replay;
use crate::scene::atlas::{Atlas, AtlasChoice};
use crate::scene::sizes::SizeTable;
use crate::scene::state::EpisodeScene;
use crate::scene::FloorPlans;
use crate::schema;

/// Which steps get a panorama.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Steps {
    /// Navigation steps only (the paper's setting).
    Nav,
    /// Every step, interaction steps included (detector training data).
    All,
}

impl std::fmt::Display for Steps {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Steps::Nav => "nav",
            Steps::All => "all",
        })
    }
}

/// A validated `panoramas` configuration.
#[derive(serde::Serialize)]
pub struct PanoramasConfig {
    /// The episodes read.
    #[serde(flatten)]
    pub source: Source,
    /// Layouts folder.
    pub layouts: PathBuf,
    /// Output root.
    #[serde(skip)]
    pub out: PathBuf,
    /// Which steps.
    #[serde(serialize_with = "by_name")]
    pub steps: Steps,
    /// The renderer.
    pub renderer: RendererKind,
    /// The detector.
    pub detector: DetectorKind,
    /// The size table's own source line (what the record says it is; a
    /// `--sizes` file is fingerprinted by its digest too).
    pub size_table: String,
    /// The file the size table is read from (`None`: the committed one).
    #[serde(rename = "sizes")]
    pub sizes_file: Option<PathBuf>,
    /// The scene atlas drawn with (`none`: class-level geometry only).
    pub atlas: AtlasChoice,
    /// The committed atlas's digest, when it is the one drawn with.
    pub atlas_digest: Option<String>,
    /// Episodes per shard.
    pub episodes_per_shard: usize,
    /// Write one MCAP per episode under `OUT/frames/<split>/`.
    #[serde(rename = "frames", serialize_with = "frames_name")]
    pub frames_mcap: bool,
}

/// What a run of the stage builds from its config: the live renderer,
/// detector and size table.
pub struct Tools {
    /// The renderer.
    pub renderer: Box<dyn Renderer>,
    /// The detector.
    pub detector: Box<dyn Detector>,
    /// The size table.
    pub sizes: SizeTable,
    /// The scene atlas.
    pub atlas: Option<std::sync::Arc<Atlas>>,
}

impl Tools {
    /// Builds what `cfg` names.
    pub fn of(cfg: &PanoramasConfig) -> Result<Tools, StageError> {
        Ok(Tools {
            renderer: cfg.renderer.build(),
            detector: cfg.detector.build(),
            sizes: SizeTable::load(cfg.sizes_file.as_deref(), cfg.source.cap())?,
            atlas: cfg.atlas.load(cfg.source.cap())?,
        })
    }
}

fn frames_name<S: serde::Serializer>(mcap: &bool, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(if *mcap { "mcap" } else { "none" })
}

impl StageConfig for PanoramasConfig {
    const COMMAND: &'static str = "panoramas";
    const SHARDABLE: bool = true;
    const OUTPUTS: &'static [(&'static str, &'static str)] = &[
        ("panoramas", "Parquet: detections per (step, view)"),
        ("frames", "MCAP per episode: open in Foxglove"),
    ];

    fn inputs(&self) -> Vec<(&'static str, &Path)> {
        let mut v = vec![
            ("--data", self.source.data.as_path()),
            ("--layouts", &self.layouts),
        ];
        v.extend(self.sizes_file.as_deref().map(|p| ("--sizes", p)));
        v.extend(self.atlas.file().map(|p| ("--atlas", p)));
        v
    }
    fn out(&self) -> &Path {
        &self.out
    }
    fn writes(&self, output: &str) -> bool {
        output != "frames" || self.frames_mcap
    }
    fn run(&self, ctx: &StageCtx) -> anyhow::Result<Outcome> {
        // Set before the workers start, back when they are done.
        let _threshold = Threshold::lowered(memory::RENDER);
        let s = run(self, ctx)?;
        Ok(Outcome {
            entry: s.entry.clone(),
            ..Outcome::of_report(&s.report, s.text()).with_files(&self.out, &s.outputs)
        })
    }
}

/// One view's row, for [`views_batch`].
pub struct ViewRow {
    /// Step index.
    pub t: i32,
    /// View 0..7.
    pub view: i8,
    /// Heading of the view in degrees.
    pub view_rotation: i32,
    /// Camera horizon.
    pub horizon: i32,
    /// Detections.
    pub detections: Vec<Detection>,
}

/// An episode's `panoramas` rows, a view at a time: each view's
/// detections go into the columns as it is rendered and are let go, so a
/// long episode holds a few flat buffers, not a `String` per object id and
/// class of every detection until its last view.
#[derive(Default)]
pub struct ViewsBuilder {
    t: Vec<i32>,
    view: Vec<i8>,
    view_rotation: Vec<i32>,
    horizon: Vec<i32>,
    /// Detections of each view.
    counts: Vec<usize>,
    object_id: StringBuilder,
    class: StringBuilder,
    x1: Vec<i16>,
    y1: Vec<i16>,
    x2: Vec<i16>,
    y2: Vec<i16>,
    pixels: Vec<i32>,
    score: Vec<f32>,
}

impl ViewsBuilder {
    /// Appends one view's row.
    pub fn push(&mut self, t: i32, view: i8, view_rotation: i32, horizon: i32, dets: &[Detection]) {
        self.t.push(t);
        self.view.push(view);
        self.view_rotation.push(view_rotation);
        self.horizon.push(horizon);
        self.counts.push(dets.len());
        for d in dets {
            self.object_id.append_value(&d.object_id);
            self.class.append_value(&d.class);
            self.x1.push(d.x1);
            self.y1.push(d.y1);
            self.x2.push(d.x2);
            self.y2.push(d.y2);
            self.pixels.push(d.pixels);
            self.score.push(d.score);
        }
    }

    /// Rows so far.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// Whether no row was pushed.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// The rows as a `panoramas` batch of episode `task_id` of `split`.
    pub fn finish(mut self, split: &str, task_id: &str) -> Result<RecordBatch, IoError> {
        let children: Vec<ArrayRef> = vec![
            Arc::new(self.object_id.finish()),
            Arc::new(self.class.finish()),
            Arc::new(Int16Array::from(self.x1)),
            Arc::new(Int16Array::from(self.y1)),
            Arc::new(Int16Array::from(self.x2)),
            Arc::new(Int16Array::from(self.y2)),
            Arc::new(Int32Array::from(self.pixels)),
            Arc::new(Float32Array::from(self.score)),
        ];
        let structs = StructArray::new(schema::detection_fields(), children, None);
        let offsets = OffsetBuffer::from_lengths(self.counts);
        let list = ListArray::new(schema::detection_item(), offsets, Arc::new(structs), None);
        let n = self.t.len();
        let cols: Vec<ArrayRef> = vec![
            Arc::new(StringArray::from_iter_values(std::iter::repeat_n(split, n))),
            Arc::new(StringArray::from_iter_values(std::iter::repeat_n(
                task_id, n,
            ))),
            Arc::new(Int32Array::from(self.t)),
            Arc::new(Int8Array::from(self.view)),
            Arc::new(Int32Array::from(self.view_rotation)),
            Arc::new(Int32Array::from(self.horizon)),
            Arc::new(list),
        ];
        schema::batch("panoramas", schema::panoramas(), cols)
    }
}

/// The panorama rows of one episode; with `mcap`, also writes its frames.
pub fn episode_views(
    ep: &Episode,
    cfg: &PanoramasConfig,
    tools: &Tools,
    initial: crate::scene::Scene,
    mut mcap: Option<&mut crate::export::mcap::EpisodeMcap>,
) -> Result<ViewsBuilder, IoError> {
    let (poses, last) = replay(ep);
    let goals = crate::replay::goal_poses(ep, &poses, last);
    let rgb = mcap.is_some();
    let mut rows = ViewsBuilder::default();
    let mut frame = crate::render::Frame::empty(rgb);
    // The scene follows the expert: it changes only at interaction steps.
    let mut walk = EpisodeScene::new(ep, initial, &poses, &tools.sizes);
    for (t, (a, pose)) in ep.low.iter().zip(&poses).enumerate() {
        let nav = ep.subgoals[a.high_idx].is_nav();
        if cfg.steps == Steps::Nav && !nav {
            continue;
        }
        let scene = walk.at(t).scene();
        let mut views = Vec::new();
        for view in 0..VIEWS {
            let cam = view_camera(pose, ep.init_y, view);
            tools.renderer.render_into(scene, &cam, rgb, &mut frame);
            let detections = tools.detector.detect(scene, &frame);
            rows.push(
                t as i32,
                view as i8,
                (pose.rotation + 45 * view as i32) % 360,
                pose.horizon,
                &detections,
            );
            if let (true, Some(buf)) = (rgb, &frame.rgb) {
                let img = image::RgbImage::from_raw(300, 300, buf.clone()).expect("300 x 300 RGB");
                views.push((crate::io::draw::png_bytes(&img), detections));
            }
        }
        if let Some(m) = mcap.as_deref_mut() {
            let goal = nav.then(|| {
                let g = crate::replay::goal_angle(pose, &goals[a.high_idx]);
                (g.rel_deg, g.dist)
            });
            m.write_step(&crate::export::mcap::StepFrames {
                t,
                high_idx: a.high_idx,
                horizon: pose.horizon as f64,
                pose: ([pose.x(), ep.init_y, pose.z()], pose.rotation as f64),
                goal,
                views,
            })?;
        }
    }
    Ok(rows)
}

/// The rows as a `panoramas` batch.
pub fn views_batch(split: &str, task_id: &str, rows: &[ViewRow]) -> Result<RecordBatch, IoError> {
    let mut b = ViewsBuilder::default();
    for r in rows {
        b.push(r.t, r.view, r.view_rotation, r.horizon, &r.detections);
    }
    b.finish(split, task_id)
}

/// A rendered episode: its rows, views, and the MCAP written (path
/// relative to `OUT`, sha256); or the write error that stops the stage.
type Work = Result<Option<(RecordBatch, usize, Option<OutputFile>)>, IoError>;

/// The longest trial name an MCAP file name keeps whole (bytes); a longer
/// one is cut and gets the hash suffix (a file name has at most 255).
const MAX_STEM: usize = 160;

/// The MCAP file of every episode of the data tree, relative to `OUT`:
/// `frames/<split>/<trial>.mcap`, and where two trial folders of a split
/// would share that name (one trial name under two task folders, or names
/// that are the same once made file-safe or compared without case, such as
/// `trial a` and `trial_A`) `frames/<split>/<trial>.<8 hex>.mcap` for each of
/// them, the hex from the episode's path under the data root. Made from the
/// whole list, so every shard names every episode alike. A trial name
/// longer than `MAX_STEM` bytes is cut there and always gets the hex.
pub fn frames_names(all: &EpisodeList) -> HashMap<std::path::PathBuf, String> {
    let base = |r: &EpisodeRef| {
        (
            crate::io::sanitize_file_name(&r.split),
            crate::io::sanitize_file_name(&r.trial),
        )
    };
    let mut count: HashMap<(String, String), usize> = HashMap::new();
    for r in all.iter() {
        let (split, trial) = base(&r);
        *count.entry((split, trial.to_lowercase())).or_default() += 1;
    }
    all.iter()
        .map(|r| {
            let (split, trial) = base(&r);
            let long = trial.len() > MAX_STEM;
            let name = if long || count[&(split.clone(), trial.to_lowercase())] > 1 {
                let task = r
                    .path
                    .parent()
                    .and_then(|t| t.parent())
                    .and_then(|t| t.file_name())
                    .map(|t| t.to_string_lossy().into_owned())
                    .unwrap_or_default();
                let key = format!("{}/{task}/{}", r.split, r.trial);
                let hex = crate::io::parquet::sha256_hex(key.as_bytes());
                // A file name has at most 255 bytes (with room for the
                // temporary name's suffix): a long trial name is cut.
                let mut cut = trial.len().min(MAX_STEM);
                while !trial.is_char_boundary(cut) {
                    cut -= 1;
                }
                format!("frames/{split}/{}.{}.mcap", &trial[..cut], &hex[..8])
            } else {
                format!("frames/{split}/{trial}.mcap")
            };
            (r.path, name)
        })
        .collect()
}

/// What an episode's MCAP says about it (its metadata record and the
/// instructions of its first annotation).
fn mcap_info(r: &EpisodeRef, ep: &Episode) -> crate::export::mcap::EpisodeInfo {
    let first = ep.annotations.first();
    crate::export::mcap::EpisodeInfo {
        task_id: ep.task_id.clone(),
        split: r.split.clone(),
        floor_plan: ep.floor_plan.clone(),
        task_type: ep.task_type.clone(),
        task_desc: first.map(|a| a.task_desc.clone()).unwrap_or_default(),
        instructions: first
            .filter(|a| a.high_descs.len() == ep.subgoals.len())
            .map(|a| a.high_descs.clone())
            .unwrap_or_default(),
        subgoal_types: ep
            .subgoals
            .iter()
            .map(|s| s.planner_action.clone())
            .collect(),
    }
}

fn work(
    r: &EpisodeRef,
    rel: &str,
    cfg: &PanoramasConfig,
    tools: &Tools,
    plans: &FloorPlans,
    staging_root: Option<&Path>,
) -> Read<Work> {
    with_scene(
        r,
        &cfg.source,
        plans,
        &tools.sizes,
        tools.atlas.as_deref(),
        || Ok(None),
        |ep, _, scene| render_episode(r, rel, ep, cfg, tools, scene, staging_root),
    )
}

/// The views of one episode and, with `staging_root`, its MCAP.
fn render_episode(
    r: &EpisodeRef,
    rel: &str,
    ep: &Episode,
    cfg: &PanoramasConfig,
    tools: &Tools,
    scene: crate::scene::Scene,
    staging_root: Option<&Path>,
) -> Work {
    let mut mcap = match staging_root {
        Some(root) => Some(crate::export::mcap::EpisodeMcap::create(
            &root.join(rel),
            mcap_info(r, ep),
        )?),
        None => None,
    };
    let rows = episode_views(ep, cfg, tools, scene, mcap.as_mut())?;
    let n = rows.len();
    let mut frames = None;
    if let (Some(m), Some(root)) = (mcap, staging_root) {
        m.finish()?;
        let path = root.join(rel);
        let bytes = std::fs::read(&path).map_err(|e| IoError::file(&path, e))?;
        frames = Some(OutputFile {
            path: rel.to_string(),
            rows: n as u64,
            sha256: crate::io::parquet::sha256_hex(&bytes),
        });
    }
    Ok(Some((rows.finish(&r.split, &ep.task_id)?, n, frames)))
}

/// What the stage did.
pub struct PanoramasSummary {
    /// Counts and errors.
    pub report: RunReport,
    /// Views rendered.
    pub views: u64,
    /// Files written.
    pub outputs: Vec<OutputFile>,
    /// Wall time.
    pub seconds: f64,
    /// The stage's manifest entry (written to the manifest unless sharded).
    pub entry: serde_json::Value,
}

impl PanoramasSummary {
    /// The line printed after a run.
    pub fn text(&self) -> String {
        let r = &self.report;
        format!(
            "panoramas: read {} episodes, wrote {} ({} views, {:.0} views/s) in {:.2} s; skipped {}; rejected {} ({})",
            r.read,
            r.written,
            self.views,
            self.views as f64 / self.seconds.max(1e-9),
            self.seconds,
            RunReport::counts_text(&r.skipped),
            r.rejected.values().sum::<u64>(),
            RunReport::counts_text(&r.rejected),
        )
    }
}

/// Runs the stage.
pub fn run(cfg: &PanoramasConfig, ctx: &StageCtx) -> Result<PanoramasSummary, StageError> {
    let start = Instant::now();
    let mut episodes = cfg.source.episodes("panoramas");
    // An episode's views are a few megabytes of rows at most: eight
    // episodes in flight on two threads keep both busy, and what waits for
    // the writer stays small however long the episodes are.
    episodes.batch_per_job = 4;
    let all = episodes.list()?;
    // Without --frames mcap, the MCAPs an earlier run wrote are removed
    // (they would no longer match the table); a user's frames/ is left.
    let stale_frames = !cfg.frames_mcap && crate::io::outdir::owns_table(&cfg.out, "frames");
    // The MCAPs' names, only when MCAPs are written or an earlier run's
    // are there to replace (a name per episode of the whole list).
    let names = if cfg.frames_mcap || stale_frames {
        frames_names(&all)
    } else {
        HashMap::new()
    };
    let name_of = |r: &EpisodeRef| names.get(r.path.as_path()).map_or("", String::as_str);
    std::fs::create_dir_all(&cfg.out).map_err(|e| IoError::file(&cfg.out, e))?;
    let staging = Staging::new(&cfg.out, &shard::stage_dir("panoramas", ctx.shard))?;
    let mut writer = ShardedWriter::new(
        &staging.table_dir("panoramas"),
        "panoramas",
        schema::panoramas(),
        cfg.episodes_per_shard,
    )?
    .with_shard(ctx.shard.map(|s| s.suffix()))
    .leaf_by_leaf();
    let plans = FloorPlans::new(&cfg.layouts, cfg.source.cap());
    let tools = Tools::of(cfg)?;
    // The MCAPs go to <staging>/frames/<split>/<trial>.mcap.
    let staging_root = staging.table_dir("frames");
    let staging_root = staging_root.parent().unwrap_or(&cfg.out);
    let frames_root = cfg.frames_mcap.then_some(staging_root);
    let mut report = RunReport::default();
    let mut frames = Vec::new();
    let mut views = 0u64;
    let mine = episodes.drive(
        &all,
        ctx,
        &mut report,
        |r| work(r, name_of(r), cfg, &tools, &plans, frames_root),
        |c, report| {
            if let Some((batch, n, f)) = c.work.transpose()?.flatten() {
                writer.write_episode(&c.episode.split, &batch)?;
                report.written += 1;
                views += n as u64;
                frames.extend(f);
            }
            Ok(())
        },
    )?;
    let mut outputs = writer.finish()?;
    let tables: &[&str] = if cfg.frames_mcap || stale_frames {
        std::fs::create_dir_all(staging.table_dir("frames"))
            .map_err(|e| IoError::file(&cfg.out, e))?;
        &["panoramas", "frames"]
    } else {
        &["panoramas"]
    };
    match ctx.shard {
        None => staging.commit(tables)?,
        Some(sh) => {
            // This shard's episodes' MCAPs are replaced (removed when the
            // episode is now rejected); the other shards' stay.
            let mine: HashSet<String> = mine
                .map(|i| all.get(i))
                .filter_map(|r| name_of(&r).get("frames/".len()..).map(str::to_string))
                .collect();
            staging.commit_merge(tables, &|table, f| {
                if table == "frames" {
                    mine.contains(f)
                } else {
                    sh.replaces(f)
                }
            })?
        }
    }
    outputs.extend(frames);
    let seconds = start.elapsed().as_secs_f64();
    let extra = json!({
        "views": views,
        "views_per_second": views as f64 / seconds.max(1e-9),
    });
    let entry = manifest_entry(cfg, ctx, start, &report, &outputs, extra)?;
    publish(cfg, ctx, &entry)?;
    Ok(PanoramasSummary {
        report,
        views,
        outputs,
        seconds,
        entry,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::{Array, AsArray};

    fn det(id: &str, class: &str, k: i16) -> Detection {
        Detection {
            object_id: id.into(),
            class: class.into(),
            x1: k,
            y1: k + 1,
            x2: k + 2,
            y2: k + 3,
            pixels: 10 * k as i32,
            score: 0.5,
        }
    }

    #[test]
    fn views_go_into_the_columns_a_view_at_a_time() {
        let mut b = ViewsBuilder::default();
        assert!(b.is_empty());
        b.push(
            0,
            0,
            90,
            30,
            &[det("Mug|1", "Mug", 1), det("Apple|2", "Apple", 2)],
        );
        b.push(0, 1, 135, 30, &[]);
        b.push(3, 7, 45, -30, &[det("Mug|1", "Mug", 5)]);
        assert_eq!(b.len(), 3);
        let batch = b.finish("valid_seen", "trial_x").unwrap();
        assert_eq!(batch.schema(), schema::panoramas());
        assert_eq!(batch.num_rows(), 3);
        for c in batch.columns() {
            assert_eq!(c.null_count(), 0);
            assert!(
                c.nulls().is_none(),
                "no validity buffer, as from_iter_values makes"
            );
        }
        let task = batch.column(1).as_string::<i32>();
        assert!(task.iter().all(|t| t == Some("trial_x")));
        let t = batch
            .column(2)
            .as_primitive::<arrow::datatypes::Int32Type>();
        assert_eq!(t.values().to_vec(), vec![0, 0, 3]);
        let rot = batch
            .column(4)
            .as_primitive::<arrow::datatypes::Int32Type>();
        assert_eq!(rot.values().to_vec(), vec![90, 135, 45]);
        let list = batch.column(6).as_list::<i32>();
        assert_eq!(list.value_offsets(), &[0, 2, 2, 3]);
        let dets = list.values().as_struct();
        assert!(dets.nulls().is_none());
        let ids = dets.column(0).as_string::<i32>();
        assert_eq!(
            ids.iter().collect::<Vec<_>>(),
            vec![Some("Mug|1"), Some("Apple|2"), Some("Mug|1")]
        );
        assert!(ids.nulls().is_none());
        let x2 = dets.column(4).as_primitive::<arrow::datatypes::Int16Type>();
        assert_eq!(x2.values().to_vec(), vec![3, 4, 7]);
        let pixels = dets.column(6).as_primitive::<arrow::datatypes::Int32Type>();
        assert_eq!(pixels.values().to_vec(), vec![10, 20, 50]);
        // The same rows through `views_batch`.
        let rows = vec![
            ViewRow {
                t: 0,
                view: 0,
                view_rotation: 90,
                horizon: 30,
                detections: vec![det("Mug|1", "Mug", 1), det("Apple|2", "Apple", 2)],
            },
            ViewRow {
                t: 0,
                view: 1,
                view_rotation: 135,
                horizon: 30,
                detections: vec![],
            },
            ViewRow {
                t: 3,
                view: 7,
                view_rotation: 45,
                horizon: -30,
                detections: vec![det("Mug|1", "Mug", 5)],
            },
        ];
        assert_eq!(views_batch("valid_seen", "trial_x", &rows).unwrap(), batch);
    }
}
