//! The command line (the binary's own module: the library never names
//! it): the subcommands, their exit codes, and the commands that are not
//! pipeline stages (`calibrate`, `run`, `schema`). The stage commands'
//! flags are `alfred_prep::pipeline::args`.

pub mod calibrate;
pub mod eval;
pub mod labels;
pub mod panoramas;
pub mod run;
pub mod schema;
pub mod show;

use alfred_prep::pipeline::args;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Prepares the ALFRED benchmark for training and evaluating navigation
/// (localisation) models: expert replay, goal angles, panoramas, metrics.
///
/// Exit codes: 0 clean run; 3 finished, but some input was rejected (listed
/// on stderr and in OUT/manifest.json); 1 failure (bad arguments, unreadable
/// data root, unwritable output).
#[derive(Debug, Parser)]
#[command(name = "alfred-prep", version, about, long_about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Largest input file read (a traj_data.json, a rollout line), in MB;
    /// larger ones are rejected as too_large without being read whole.
    #[arg(long, global = true, value_name = "MB", default_value_t = alfred_prep::alfred::source::DEFAULT_MAX_FILE_MB,
          value_parser = clap::value_parser!(u64).range(1..=1 << 20))]
    max_file_mb: u64,
}

#[derive(Debug, Subcommand)]
enum Command {
    Labels(args::labels::LabelsArgs),
    Panoramas(args::panoramas::PanoramasArgs),
    Calibrate(calibrate::CalibrateArgs),
    Eval(args::eval::EvalArgs),
    Rollouts(args::eval::RolloutsArgs),
    Run(run::RunArgs),
    Show(args::show::ShowArgs),
    Schema(schema::SchemaArgs),
}

/// Parses the command line and runs the subcommand.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 1 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    alfred_prep::alfred::source::set_max_file_bytes(cli.max_file_mb << 20);
    let result = match cli.command {
        Command::Labels(a) => labels::run(a),
        Command::Panoramas(a) => panoramas::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Rollouts(a) => eval::run_rollouts_cmd(a),
        Command::Run(a) => run::run(a),
        Command::Show(a) => show::run(a),
        Command::Schema(a) => schema::run(a),
    };
    match result {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("alfred-prep: error: {e:#}");
            ExitCode::from(alfred_prep::pipeline::report::EXIT_FAILURE)
        }
    }
}
