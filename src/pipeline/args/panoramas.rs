//! `alfred-prep panoramas`.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::alfred::task::TaskFilter;
use crate::detect::oracle::OracleDetector;
use crate::io::outdir::refuse_onto_inputs;
use crate::pipeline::panoramas::{PanoramasConfig, PanoramasSummary, Steps};
use crate::pipeline::report::RunReport;
use crate::render::proxy::ProxyRenderer;
use crate::scene::sizes::SizeTable;

/// Render an eight-view panorama (45 degrees apart) at every navigation
/// step, detect the objects in every view and write OUT/panoramas/.
///
/// One row per (step, view): split, task_id, t, view, view_rotation,
/// horizon, detections (object_id, class, inclusive box, pixels, score).
/// The embedded proxy renderer rasterises the scene's objects as boxes
/// (sizes fitted by `calibrate`); no simulator is needed.
#[derive(Debug, Args)]
pub struct PanoramasArgs {
    /// json_2.1.0 root.
    #[arg(long, default_value = "fixtures/alfred")]
    data: PathBuf,
    /// Layouts folder.
    #[arg(long, default_value = "fixtures/layouts")]
    layouts: PathBuf,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Task filter (as for labels).
    #[arg(long, default_value = "all")]
    task: String,
    /// Comma-separated splits [default: every split present].
    #[arg(long)]
    splits: Option<String>,
    /// nav: navigation steps (default); all: every step.
    #[arg(long, default_value = "nav", value_parser = ["nav", "all"])]
    steps: String,
    /// Renderer backend. Only `proxy` is built here (see README).
    #[arg(long, default_value = "proxy", value_parser = ["proxy"])]
    renderer: String,
    /// Detector. Only `oracle` is built here.
    #[arg(long, default_value = "oracle", value_parser = ["oracle"])]
    detector: String,
    /// Frames: none, or mcap (one MCAP per episode under OUT/frames/<split>/
    /// for Foxglove: the eight views, their boxes, the pose, the goal).
    #[arg(long, default_value = "none", value_parser = ["none", "mcap"])]
    frames: String,
    /// A size table from `calibrate` [default: the committed one].
    #[arg(long)]
    sizes: Option<PathBuf>,
    /// Worker threads [default: all cores].
    #[arg(long, value_parser = super::parse_jobs)]
    jobs: Option<usize>,
    /// Episodes per Parquet shard.
    #[arg(long, default_value_t = 1000)]
    episodes_per_shard: usize,
    /// Process shard I of N (0-based) of the episodes (see `labels --help`).
    #[arg(long, value_parser = super::labels::parse_shard)]
    shard: Option<crate::pipeline::shard::Shard>,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

impl PanoramasArgs {
    pub fn config(self) -> anyhow::Result<PanoramasConfig> {
        let a = self;
        refuse_onto_inputs(
            "--out",
            &a.out,
            &[("--data", &a.data), ("--layouts", &a.layouts)],
        )?;
        let sizes = match &a.sizes {
            Some(p) => SizeTable::from_json(
                &std::fs::read_to_string(p).with_context(|| p.display().to_string())?,
            )
            .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?,
            None => SizeTable::embedded(),
        };
        Ok(PanoramasConfig {
            data: a.data,
            layouts: a.layouts,
            out: a.out,
            task: TaskFilter::parse(&a.task).map_err(anyhow::Error::msg)?,
            splits: a.splits.as_deref().map(super::comma_list),
            steps: if a.steps == "all" {
                Steps::All
            } else {
                Steps::Nav
            },
            renderer: match a.renderer.as_str() {
                "proxy" => Box::new(ProxyRenderer),
                other => anyhow::bail!("renderer {other} is not built here"),
            },
            detector: match a.detector.as_str() {
                "oracle" => Box::new(OracleDetector),
                other => anyhow::bail!("detector {other} is not built here"),
            },
            sizes,
            jobs: a.jobs.unwrap_or_else(super::default_jobs).max(1),
            episodes_per_shard: a.episodes_per_shard.max(1),
            progress: !a.quiet,
            frames_mcap: a.frames == "mcap",
            shard: a.shard,
        })
    }
}

/// The line printed after a `panoramas` run.
pub fn summary_text(s: &PanoramasSummary) -> String {
    let r = &s.report;
    format!(
        "panoramas: read {} episodes, wrote {} ({} views, {:.0} views/s) in {:.2} s; skipped {}; rejected {} ({})",
        r.read,
        r.written,
        s.views,
        s.views as f64 / s.seconds.max(1e-9),
        s.seconds,
        RunReport::counts_text(&r.skipped),
        r.rejected.values().sum::<u64>(),
        RunReport::counts_text(&r.rejected),
    )
}
