//! `alfred-prep panoramas`.

use anyhow::Context;

use alfred_prep::pipeline::args::panoramas::{summary_text, PanoramasArgs};
use alfred_prep::pipeline::panoramas::run as run_stage;

/// Runs `panoramas`.
pub fn run(a: PanoramasArgs) -> anyhow::Result<u8> {
    let cfg = a.config()?;
    let _lock = alfred_prep::pipeline::runner::lock_output(&cfg.out, cfg.shard)?;
    let s = run_stage(&cfg).context("panoramas")?;
    eprintln!("{}", summary_text(&s));
    Ok(s.report.exit_code())
}
