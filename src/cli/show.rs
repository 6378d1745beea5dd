//! `alfred-prep show`.

use std::path::PathBuf;

use clap::Args;

use alfred_prep::pipeline::stage::{Stage, StageCtx};
use alfred_prep::scene::sizes::SizeTable;
use alfred_prep::stages::show::ShowConfig;

use super::StageArgs;

/// Draw the eight panorama views of one step side by side, with the oracle's
/// boxes and class labels and a red arrow for the goal direction (PNG).
#[derive(Debug, Args)]
pub struct ShowArgs {
    #[command(flatten)]
    scene: super::SceneArgs,
    /// The episode's task_id.
    #[arg(long)]
    task_id: String,
    /// The step (index into the expert's low actions).
    #[arg(long, default_value_t = 0)]
    t: usize,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    atlas: super::AtlasArg,
}

impl StageArgs for ShowArgs {
    const NAME: &'static str = "show";

    fn into_stage(self, settings: super::Settings) -> anyhow::Result<(Box<dyn Stage>, StageCtx)> {
        let atlas = self.atlas.choice(settings)?;
        let cfg = ShowConfig {
            data: self.scene.data().clone(),
            layouts: self.scene.layouts,
            task_id: self.task_id,
            t: self.t,
            max_file_mb: settings.max_file_mb,
            out: self.out,
            size_table: SizeTable::embedded().source,
            atlas_digest: atlas.digest(),
            atlas,
        };
        Ok((Box::new(cfg), StageCtx::new(None, false)))
    }
}
