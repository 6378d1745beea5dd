//! `alfred-prep show`.

use std::path::PathBuf;

use clap::Args;

use crate::pipeline::show::ShowConfig;
use crate::scene::sizes::SizeTable;

/// Draw the eight panorama views of one step side by side, with the oracle's
/// boxes and class labels and a red arrow for the goal direction (PNG).
#[derive(Debug, Args)]
pub struct ShowArgs {
    /// json_2.1.0 root.
    #[arg(long, default_value = "fixtures/alfred")]
    data: PathBuf,
    /// Layouts folder.
    #[arg(long, default_value = "fixtures/layouts")]
    layouts: PathBuf,
    /// The episode's task_id.
    #[arg(long)]
    task_id: String,
    /// The step (index into the expert's low actions).
    #[arg(long, default_value_t = 0)]
    t: usize,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
}

impl ShowArgs {
    pub fn config(self) -> anyhow::Result<ShowConfig> {
        crate::io::outdir::refuse_onto_inputs(
            "--out",
            &self.out,
            &[("--data", &self.data), ("--layouts", &self.layouts)],
        )?;
        Ok(ShowConfig {
            data: self.data,
            layouts: self.layouts,
            task_id: self.task_id,
            t: self.t,
            out: self.out,
            sizes: SizeTable::embedded(),
            tmp_dir: None,
        })
    }
}
