//! `alfred-prep calibrate`.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use alfred_prep::stages::calibrate::{run as run_stage, CalibrateConfig};

/// Fit the proxy renderer's box sizes from ALFRED's interaction boxes.
///
/// Every interaction action stores THOR's box of its target at a known pose,
/// and the target's position is in its object id: pixel size x depth / f is
/// a metric size. Writes the median per class as a size table (the committed
/// one is src/scene/sizes.json). With --report, measures the proxy's
/// fidelity against THOR's boxes on a held-out split and prints it.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    #[command(flatten)]
    scene: super::SceneArgs,
    /// Output size table (JSON).
    #[arg(long)]
    out: PathBuf,
    /// Comma-separated splits to fit on.
    #[arg(long, default_value = "train")]
    fit_splits: String,
    /// Measure fidelity (centre inside, median IoU) on this split.
    #[arg(long, num_args = 0..=1, default_missing_value = "valid_unseen")]
    report: Option<String>,
    /// Also write the fidelity report (Markdown) to this file.
    #[arg(long)]
    report_out: Option<PathBuf>,
    /// Also write every fidelity sample (target, THOR's box, the proxy's box,
    /// IoU) as CSV to this file.
    #[arg(long)]
    samples_out: Option<PathBuf>,
    /// Render-in-the-loop refinement passes: render the fitted boxes at the
    /// fit splits' interaction frames and correct each class's size by the
    /// median ratio of the proxy's boxes to THOR's.
    #[arg(long, default_value_t = 3)]
    refine: usize,
    /// Also fit the scene atlas on the fit splits and write it here
    /// (zstd-compressed JSON; the committed one is src/scene/atlas.json.zst).
    /// With --report, the atlas is judged either way.
    #[arg(long)]
    atlas_out: Option<PathBuf>,
    /// Folds (by episode) of the report's k-fold figure on the fit splits:
    /// each fold judged under an atlas fitted on the others (0: none).
    #[arg(long, default_value_t = 5)]
    folds: usize,
    #[command(flatten)]
    workers: super::Workers,
}

/// Runs `calibrate`.
pub fn run(a: CalibrateArgs, settings: super::Settings) -> anyhow::Result<u8> {
    let inputs = [
        ("--data", a.scene.data().as_path()),
        ("--layouts", a.scene.layouts.as_path()),
    ];
    for (flag, out) in [
        ("--out", Some(&a.out)),
        ("--report-out", a.report_out.as_ref()),
        ("--samples-out", a.samples_out.as_ref()),
        ("--atlas-out", a.atlas_out.as_ref()),
    ] {
        if let Some(out) = out {
            alfred_prep::io::outdir::refuse_onto_inputs(flag, out, &inputs)?;
        }
    }
    let cfg = CalibrateConfig {
        data: a.scene.data().clone(),
        layouts: a.scene.layouts,
        fit_splits: super::comma_list(&a.fit_splits),
        out: a.out,
        report_split: a.report,
        report_out: a.report_out,
        samples_out: a.samples_out,
        refine: a.refine,
        atlas_out: a.atlas_out,
        folds: a.folds,
        max_file_mb: settings.max_file_mb,
    };
    let ctx = a.workers.ctx(None);
    let (table, md, report) = run_stage(&cfg, &ctx).context("calibrate")?;
    eprintln!(
        "calibrate: {} classes fitted from {} episodes ({} rejected), written to {}",
        table.classes.len(),
        report.read,
        report.rejected.values().sum::<u64>(),
        cfg.out.display()
    );
    if let Some(md) = md {
        println!("{md}");
    }
    Ok(report.exit_code())
}
