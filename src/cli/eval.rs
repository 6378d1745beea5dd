//! `alfred-prep eval` and `alfred-prep rollouts`.

use anyhow::Context;

use alfred_prep::pipeline::args::eval::{eval_summary_text, EvalArgs, RolloutsArgs};
use alfred_prep::pipeline::eval::run as run_eval;
use alfred_prep::pipeline::rollouts::run as run_rollouts;

/// Runs `eval`.
pub fn run(a: EvalArgs) -> anyhow::Result<u8> {
    let cfg = a.config()?;
    let _lock = alfred_prep::pipeline::runner::lock_output(&cfg.out, None)?;
    let s = run_eval(&cfg).context("eval")?;
    eprintln!("{}", eval_summary_text(&s, &cfg));
    Ok(s.report.exit_code())
}

/// Runs `rollouts`.
pub fn run_rollouts_cmd(a: RolloutsArgs) -> anyhow::Result<u8> {
    let cfg = a.config()?;
    let (report, n) = run_rollouts(&cfg).context("rollouts")?;
    eprintln!(
        "rollouts: {n} records from {} episodes to {}",
        report.written,
        cfg.out_file().display()
    );
    Ok(report.exit_code())
}
