//! `alfred-prep panoramas`.

use std::path::PathBuf;

use clap::{Args, ValueEnum};

use alfred_prep::detect::DetectorKind;
use alfred_prep::pipeline::stage::{Stage, StageCtx};
use alfred_prep::render::RendererKind;
use alfred_prep::scene::sizes::SizeTable;
use alfred_prep::stages::panoramas::{PanoramasConfig, Steps};

use super::{Sharding, StageArgs, Workers};

/// Render an eight-view panorama (45 degrees apart) at every navigation
/// step, detect the objects in every view and write OUT/panoramas/.
///
/// One row per (step, view): split, task_id, t, view, view_rotation,
/// horizon, detections (object_id, class, inclusive box, pixels, score).
/// The embedded proxy renderer rasterises the scene's objects as boxes
/// (sizes fitted by `calibrate`); no simulator is needed.
#[derive(Debug, Args)]
pub struct PanoramasArgs {
    #[command(flatten)]
    scene: super::SceneArgs,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    selection: super::Selection,
    /// Which steps get a panorama.
    #[arg(long, value_enum, default_value_t = StepsArg::Nav)]
    steps: StepsArg,
    /// Renderer backend. Only `proxy` is built here (see README).
    #[arg(long, value_enum, default_value_t = RendererArg::Proxy)]
    renderer: RendererArg,
    /// Detector. Only `oracle` is built here.
    #[arg(long, value_enum, default_value_t = DetectorArg::Oracle)]
    detector: DetectorArg,
    /// Frames beside the table.
    #[arg(long, value_enum, default_value_t = FramesArg::None)]
    frames: FramesArg,
    /// A size table from `calibrate` [default: the committed one].
    #[arg(long)]
    sizes: Option<PathBuf>,
    #[command(flatten)]
    atlas: super::AtlasArg,
    /// Episodes per Parquet shard.
    #[arg(long, default_value_t = 1000)]
    episodes_per_shard: usize,
    #[command(flatten)]
    sharding: Sharding,
    #[command(flatten)]
    workers: Workers,
}

/// `--steps`.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum StepsArg {
    /// Navigation steps (the paper's setting).
    Nav,
    /// Every step, interaction steps included.
    All,
}

/// `--renderer`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum RendererArg {
    /// The embedded proxy: the scene's objects rasterised as boxes.
    Proxy,
}

/// `--detector`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum DetectorArg {
    /// The renderer's own boxes.
    Oracle,
}

impl RendererArg {
    /// The library's name for it.
    pub fn kind(self) -> RendererKind {
        match self {
            RendererArg::Proxy => RendererKind::Proxy,
        }
    }
}

impl DetectorArg {
    /// The library's name for it.
    pub fn kind(self) -> DetectorKind {
        match self {
            DetectorArg::Oracle => DetectorKind::Oracle,
        }
    }
}

/// `--frames`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum FramesArg {
    /// No frames.
    None,
    /// One MCAP per episode under OUT/frames/<split>/ for Foxglove: the
    /// eight views, their boxes, the pose, the goal.
    Mcap,
}

impl StageArgs for PanoramasArgs {
    const NAME: &'static str = "panoramas";

    fn into_stage(self, settings: super::Settings) -> anyhow::Result<(Box<dyn Stage>, StageCtx)> {
        let a = self;
        let ctx = a.workers.ctx(a.sharding.shard);
        // Checked now, so a bad table is an error before anything runs.
        let sizes = SizeTable::load(
            a.sizes.as_deref(),
            alfred_prep::alfred::source::cap_bytes(settings.max_file_mb),
        )?;
        let atlas = a.atlas.choice(settings)?;
        let cfg = PanoramasConfig {
            source: a.selection.source(a.scene.data().clone(), settings),
            layouts: a.scene.layouts,
            out: a.out,
            steps: match a.steps {
                StepsArg::Nav => Steps::Nav,
                StepsArg::All => Steps::All,
            },
            renderer: a.renderer.kind(),
            detector: a.detector.kind(),
            size_table: sizes.source,
            sizes_file: a.sizes,
            atlas_digest: atlas.digest(),
            atlas,
            episodes_per_shard: a.episodes_per_shard.max(1),
            frames_mcap: a.frames == FramesArg::Mcap,
        };
        Ok((Box::new(cfg), ctx))
    }
}
