//! `alfred-prep show`.

use anyhow::Context;

use alfred_prep::pipeline::args::show::ShowArgs;
use alfred_prep::pipeline::show::run as run_show;

/// Runs `show`.
pub fn run(a: ShowArgs) -> anyhow::Result<u8> {
    let cfg = a.config()?;
    run_show(&cfg).context("show")?;
    eprintln!("show: wrote {}", cfg.out.display());
    Ok(0)
}
