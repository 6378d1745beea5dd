//! `alfred-prep labels`.

use anyhow::Context;

use alfred_prep::pipeline::args::labels::LabelsArgs;
use alfred_prep::pipeline::labels::run as run_stage;

/// Runs `labels` and returns the exit code.
pub fn run(args: LabelsArgs) -> anyhow::Result<u8> {
    let cfg = args.config()?;
    let _lock = alfred_prep::pipeline::runner::lock_output(&cfg.out, cfg.shard)?;
    let summary = run_stage(&cfg).context("labels")?;
    eprintln!("{}", summary.text(&cfg.out));
    Ok(summary.report.exit_code())
}
