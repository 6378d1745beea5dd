//! The `panoramas` stage: at every navigation step (or every step) the
//! agent looks around in eight views 45 degrees apart; each view is
//! rendered, detected and written as a row of `OUT/panoramas/`.

use std::collections::{HashMap, HashSet};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use arrow::array::{
    ArrayRef, Float32Array, Int16Array, Int32Array, Int8Array, ListArray, RecordBatch, StringArray,
    StructArray,
};
use arrow::buffer::OffsetBuffer;
use serde_json::json;

use crate::alfred::source::{list_episodes, ordered_map, read_episode_full, EpisodeRef};
use crate::alfred::task::TaskFilter;
use crate::alfred::traj::{Episode, Parsed, Reason, Rejection};
use crate::detect::{Detection, Detector};
use crate::geometry::view_camera;
use crate::io::parquet::{OutputFile, ShardedWriter};
use crate::io::{manifest, outdir::Staging, IoError};
use crate::pipeline::labels::StageError;
use crate::pipeline::progress;
use crate::pipeline::report::RunReport;
use crate::pipeline::shard::{self, Shard};
use crate::render::Renderer;
use crate::replay::replay;
use crate::scene::sizes::SizeTable;
use crate::scene::state::EpisodeScene;
use crate::scene::{assemble, FloorPlans};
use crate::schema;

/// Views per panorama.
pub const VIEWS: u8 = 8;

/// Which steps get a panorama.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Steps {
    /// Navigation steps only (the paper's setting).
    Nav,
    /// Every step, interaction steps included (detector training data).
    All,
}

/// A validated `panoramas` configuration.
pub struct PanoramasConfig {
    /// json_2.1.0 root.
    pub data: PathBuf,
    /// Layouts folder.
    pub layouts: PathBuf,
    /// Output root.
    pub out: PathBuf,
    /// Task filter.
    pub task: TaskFilter,
    /// Splits (`None`: all present).
    pub splits: Option<Vec<String>>,
    /// Which steps.
    pub steps: Steps,
    /// The renderer.
    pub renderer: Box<dyn Renderer>,
    /// The detector.
    pub detector: Box<dyn Detector>,
    /// The proxy's size table.
    pub sizes: SizeTable,
    /// Worker threads.
    pub jobs: usize,
    /// Episodes per shard.
    pub episodes_per_shard: usize,
    /// Progress bar.
    pub progress: bool,
    /// Write one MCAP per episode under `OUT/frames/<split>/`.
    pub frames_mcap: bool,
    /// Process only this shard of the episodes.
    pub shard: Option<Shard>,
}

/// One view's row.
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

/// The panorama rows of one episode; with `mcap`, also writes its frames.
pub fn episode_views(
    ep: &Episode,
    cfg: &PanoramasConfig,
    initial: crate::scene::Scene,
    mut mcap: Option<&mut crate::pipeline::mcap::EpisodeMcap>,
) -> Result<Vec<ViewRow>, IoError> {
    let (poses, last) = replay(ep);
    let goals = crate::replay::goal_poses(ep, &poses, last);
    let rgb = mcap.is_some();
    let mut rows = Vec::new();
    let mut frame = crate::render::Frame::empty(rgb);
    // The scene follows the expert: it changes only at interaction steps.
    let mut walk = EpisodeScene::new(ep, initial, &poses, &cfg.sizes);
    for (t, (a, pose)) in ep.low.iter().zip(&poses).enumerate() {
        let nav = ep.subgoals[a.high_idx].is_nav();
        if cfg.steps == Steps::Nav && !nav {
            continue;
        }
        let scene = walk.at(t).scene();
        let mut views = Vec::new();
        for view in 0..VIEWS {
            let cam = view_camera(pose, ep.init_y, view);
            cfg.renderer.render_into(scene, &cam, rgb, &mut frame);
            let detections = cfg.detector.detect(scene, &frame);
            if let (true, Some(buf)) = (rgb, &frame.rgb) {
                let img = image::RgbImage::from_raw(300, 300, buf.clone()).expect("300 x 300 RGB");
                views.push((crate::io::draw::png_bytes(&img), detections.clone()));
            }
            rows.push(ViewRow {
                t: t as i32,
                view: view as i8,
                view_rotation: (pose.rotation + 45 * view as i32) % 360,
                horizon: pose.horizon,
                detections,
            });
        }
        if let Some(m) = mcap.as_deref_mut() {
            let goal = nav.then(|| {
                let g = crate::replay::goal_angle(pose, &goals[a.high_idx]);
                (g.rel_deg, g.dist)
            });
            m.write_step(&crate::pipeline::mcap::StepFrames {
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
pub fn views_batch(split: &str, task_id: &str, rows: &[ViewRow]) -> RecordBatch {
    let dets: Vec<&Detection> = rows.iter().flat_map(|r| &r.detections).collect();
    let fields = schema::detection_fields();
    let children: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(
            dets.iter().map(|d| d.object_id.as_str()),
        )),
        Arc::new(StringArray::from_iter_values(
            dets.iter().map(|d| d.class.as_str()),
        )),
        Arc::new(Int16Array::from_iter_values(dets.iter().map(|d| d.x1))),
        Arc::new(Int16Array::from_iter_values(dets.iter().map(|d| d.y1))),
        Arc::new(Int16Array::from_iter_values(dets.iter().map(|d| d.x2))),
        Arc::new(Int16Array::from_iter_values(dets.iter().map(|d| d.y2))),
        Arc::new(Int32Array::from_iter_values(dets.iter().map(|d| d.pixels))),
        Arc::new(Float32Array::from_iter_values(dets.iter().map(|d| d.score))),
    ];
    let structs = StructArray::new(fields, children, None);
    let offsets = OffsetBuffer::from_lengths(rows.iter().map(|r| r.detections.len()));
    let list = ListArray::new(schema::detection_item(), offsets, Arc::new(structs), None);
    let n = rows.len();
    let cols: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(std::iter::repeat_n(split, n))),
        Arc::new(StringArray::from_iter_values(std::iter::repeat_n(
            task_id, n,
        ))),
        Arc::new(Int32Array::from_iter_values(rows.iter().map(|r| r.t))),
        Arc::new(Int8Array::from_iter_values(rows.iter().map(|r| r.view))),
        Arc::new(Int32Array::from_iter_values(
            rows.iter().map(|r| r.view_rotation),
        )),
        Arc::new(Int32Array::from_iter_values(rows.iter().map(|r| r.horizon))),
        Arc::new(list),
    ];
    RecordBatch::try_new(schema::panoramas(), cols).expect("panorama columns match the schema")
}

enum Work {
    /// The file is not a valid episode.
    Invalid(Rejection),
    /// A valid episode (it claims its task_id) rejected or skipped.
    Rejected(String, Rejection),
    /// Rendered: task_id, rows, views, the MCAP written (path relative to
    /// `OUT`, sha256).
    Done(String, RecordBatch, usize, Option<OutputFile>),
    /// Writing the frames failed: the stage stops.
    Io(IoError),
}

/// The MCAP file of every episode of the data tree, relative to `OUT`:
/// `frames/<split>/<trial>.mcap`, and where two trial folders of a split
/// would share that name (one trial name under two task folders, or names
/// that are the same once made file-safe or compared without case, such as
/// `trial a` and `trial_A`) `frames/<split>/<trial>.<8 hex>.mcap` for each of
/// them, the hex from the episode's path under the data root. Made from the
/// whole list, so every shard names every episode alike.
pub fn frames_names(all: &[EpisodeRef]) -> HashMap<&std::path::Path, String> {
    let base = |r: &EpisodeRef| {
        (
            crate::io::sanitize_file_name(&r.split),
            crate::io::sanitize_file_name(&r.trial),
        )
    };
    let mut count: HashMap<(String, String), usize> = HashMap::new();
    for r in all {
        let (split, trial) = base(r);
        *count.entry((split, trial.to_lowercase())).or_default() += 1;
    }
    all.iter()
        .map(|r| {
            let (split, trial) = base(r);
            let name = if count[&(split.clone(), trial.to_lowercase())] > 1 {
                let task = r
                    .path
                    .parent()
                    .and_then(|t| t.parent())
                    .and_then(|t| t.file_name())
                    .map(|t| t.to_string_lossy().into_owned())
                    .unwrap_or_default();
                let key = format!("{}/{task}/{}", r.split, r.trial);
                let hex = crate::io::parquet::sha256_hex(key.as_bytes());
                format!("frames/{split}/{trial}.{}.mcap", &hex[..8])
            } else {
                format!("frames/{split}/{trial}.mcap")
            };
            (r.path.as_path(), name)
        })
        .collect()
}

/// What an episode's MCAP says about it (its metadata record and the
/// instructions of its first annotation).
fn mcap_info(r: &EpisodeRef, ep: &Episode) -> crate::pipeline::mcap::EpisodeInfo {
    let first = ep.annotations.first();
    crate::pipeline::mcap::EpisodeInfo {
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
    plans: &FloorPlans,
    staging_root: Option<&std::path::Path>,
) -> Work {
    let ep = match read_episode_full(r) {
        Err(e) => return Work::Invalid(e),
        Ok(Parsed::NoPlan { task_id, .. }) => {
            return Work::Rejected(task_id, Rejection::expected(Reason::NoPlan))
        }
        Ok(Parsed::Episode(ep)) => ep,
    };
    if !cfg.task.keeps(&ep.task_type) {
        return Work::Rejected(ep.task_id, Rejection::expected(Reason::TaskFilter));
    }
    let fp = plans.get(&ep.floor_plan);
    let (layout, receptacles) = match fp.as_ref() {
        Ok(v) => v,
        Err(e) => {
            return Work::Rejected(
                ep.task_id.clone(),
                Rejection {
                    reason: Reason::BadLayout,
                    detail: e.clone(),
                },
            )
        }
    };
    let scene = match assemble(&ep, receptacles, layout, &cfg.sizes) {
        Ok(s) => s,
        Err(e) => {
            return Work::Rejected(
                ep.task_id.clone(),
                Rejection {
                    reason: Reason::BadField,
                    detail: e,
                },
            )
        }
    };
    let mut mcap = match staging_root {
        Some(root) => {
            match crate::pipeline::mcap::EpisodeMcap::create(&root.join(rel), mcap_info(r, &ep)) {
                Ok(m) => Some(m),
                Err(e) => return Work::Io(e),
            }
        }
        None => None,
    };
    let rows = match episode_views(&ep, cfg, scene, mcap.as_mut()) {
        Ok(rows) => rows,
        Err(e) => return Work::Io(e),
    };
    let mut frames = None;
    if let (Some(m), Some(root)) = (mcap, staging_root) {
        if let Err(e) = m.finish() {
            return Work::Io(e);
        }
        let path = root.join(rel);
        match std::fs::read(&path) {
            Ok(bytes) => {
                frames = Some(OutputFile {
                    path: rel.to_string(),
                    rows: rows.len() as u64,
                    sha256: crate::io::parquet::sha256_hex(&bytes),
                })
            }
            Err(e) => return Work::Io(IoError::file(&path, e)),
        }
    }
    Work::Done(
        ep.task_id.clone(),
        views_batch(&r.split, &ep.task_id, &rows),
        rows.len(),
        frames,
    )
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

/// Runs the stage.
pub fn run(cfg: &PanoramasConfig) -> Result<PanoramasSummary, StageError> {
    let start = Instant::now();
    let all = list_episodes(&cfg.data, cfg.splits.as_deref())?;
    let (refs, mut first) = shard::select(&all, cfg.shard, cfg.jobs, &shard::keeps_task(&cfg.task));
    let names = frames_names(&all);
    std::fs::create_dir_all(&cfg.out).map_err(|e| IoError::file(&cfg.out, e))?;
    let staging = Staging::new(&cfg.out, &shard::stage_dir("panoramas", cfg.shard))?;
    let mut writer = ShardedWriter::new(
        &staging.table_dir("panoramas"),
        "panoramas",
        schema::panoramas(),
        cfg.episodes_per_shard,
    )?
    .with_shard(cfg.shard.map(|s| s.suffix()));
    let plans = FloorPlans::new(&cfg.layouts);
    // The MCAPs go to <staging>/frames/<split>/<trial>.mcap.
    let staging_root = staging.table_dir("panoramas");
    let staging_root = staging_root.parent().expect("a staging folder");
    let frames_root = cfg.frames_mcap.then_some(staging_root);
    let pb = progress::bar(refs.len() as u64, "panoramas", cfg.progress);
    let mut report = RunReport::default();
    let mut frames = Vec::new();
    let mut views = 0u64;
    let mut index = 0;
    ordered_map(
        refs,
        cfg.jobs,
        |r| work(r, &names[r.path.as_path()], cfg, &plans, frames_root),
        |w| -> Result<(), StageError> {
            let r = &refs[index];
            index += 1;
            report.read += 1;
            pb.inc(1);
            let print = |line: String| pb.suspend(|| eprintln!("{line}"));
            let claimed = match &w {
                Work::Invalid(_) | Work::Io(_) => Ok(()),
                Work::Rejected(id, _) | Work::Done(id, ..) => first.claim(id),
            };
            if let Err(e) = claimed {
                report.record(&r.path, &e, print);
                return Ok(());
            }
            match w {
                Work::Invalid(e) | Work::Rejected(_, e) => report.record(&r.path, &e, print),
                Work::Io(e) => return Err(e.into()),
                Work::Done(_, batch, n, f) => {
                    writer.write_episode(&batch)?;
                    report.written += 1;
                    views += n as u64;
                    frames.extend(f);
                }
            }
            Ok(())
        },
    )?;
    pb.finish_and_clear();
    let mut outputs = writer.finish()?;
    let tables: &[&str] = if cfg.frames_mcap {
        std::fs::create_dir_all(staging.table_dir("frames"))
            .map_err(|e| IoError::file(&cfg.out, e))?;
        &["panoramas", "frames"]
    } else {
        &["panoramas"]
    };
    match cfg.shard {
        None => staging.commit(tables)?,
        Some(sh) => {
            // This shard's episodes' MCAPs are replaced (removed when the
            // episode is now rejected); the other shards' stay.
            let mine: HashSet<String> = refs
                .iter()
                .map(|r| names[r.path.as_path()]["frames/".len()..].to_string())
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
    let entry = json!({
        "version": env!("CARGO_PKG_VERSION"),
        "arguments": {
            "data": cfg.data.display().to_string(),
            "layouts": cfg.layouts.display().to_string(),
            "task": cfg.task.name(),
            "splits": cfg.splits,
            "steps": if cfg.steps == Steps::Nav { "nav" } else { "all" },
            "renderer": cfg.renderer.name(),
            "detector": cfg.detector.name(),
            "frames": if cfg.frames_mcap { "mcap" } else { "none" },
            "size_table": cfg.sizes.source,
            "jobs": cfg.jobs,
            "shard": cfg.shard.map(|s| s.to_string()),
        },
        "seconds": seconds,
        "views": views,
        "views_per_second": views as f64 / seconds.max(1e-9),
        "counts": report.to_json(),
        "outputs": outputs,
    });
    if cfg.shard.is_none() {
        manifest::update_stage(&cfg.out, "panoramas", entry.clone())?;
        crate::pipeline::card::refresh(&cfg.out);
    }
    Ok(PanoramasSummary {
        report,
        views,
        outputs,
        seconds,
        entry,
    })
}
