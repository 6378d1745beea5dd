//! The command line (the binary's own module: the library never names it
//! and never sees clap): the stage registry, the flags every stage shares,
//! and the commands that are not pipeline stages (`calibrate`, `run`,
//! `schema`).
//!
//! A stage command is its library stage (`stages/<stage>.rs`: config,
//! `Stage` impl, run), its flags here (`cli/<stage>.rs`: a clap struct and
//! `StageArgs`), and one line of [`STAGES`]. The same line serves the
//! direct command (`alfred-prep labels ...`) and a pipeline file's
//! `run = "labels"`.

pub mod calibrate;
pub mod eval;
pub mod labels;
pub mod navigate;
pub mod panoramas;
pub mod rollouts;
pub mod run;
pub mod schema;
pub mod show;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{ArgMatches, Args, CommandFactory, FromArgMatches, Parser, Subcommand, ValueHint};

use alfred_prep::alfred::task::TaskFilter;
use alfred_prep::io::shard::Shard;
use alfred_prep::pipeline::driver::Source;
use alfred_prep::pipeline::plan::Commands;
use alfred_prep::pipeline::stage::{run_direct, Stage, StageCtx};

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

/// The commands that are not stages (the stages come from [`STAGES`]).
#[derive(Debug, Subcommand)]
enum Command {
    Calibrate(calibrate::CalibrateArgs),
    Run(run::RunArgs),
    Schema(schema::SchemaArgs),
}

/// The stage commands, in `--help` order: one line per stage.
pub const STAGES: [StageCommand; 6] = [
    StageCommand::of::<labels::LabelsArgs>(),
    StageCommand::of::<panoramas::PanoramasArgs>(),
    StageCommand::of::<rollouts::RolloutsArgs>(),
    StageCommand::of::<navigate::NavigateArgs>(),
    StageCommand::of::<eval::EvalArgs>(),
    StageCommand::of::<show::ShowArgs>(),
];

/// A configured stage and how a direct run of it runs.
pub type Configured = (Box<dyn Stage>, StageCtx);

/// The process-wide settings (the root command's global flags): every
/// stage config copies what it reads of them, so they are part of what its
/// fingerprint hashes.
#[derive(Debug, Clone, Copy)]
pub struct Settings {
    /// `--max-file-mb`.
    pub max_file_mb: u64,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            max_file_mb: alfred_prep::alfred::source::DEFAULT_MAX_FILE_MB,
        }
    }
}

/// A stage command's flags: a clap struct that becomes the library's stage.
pub trait StageArgs: Args + FromArgMatches {
    /// The command name (`labels`).
    const NAME: &'static str;
    /// The stage, and how a direct run of it runs (threads, progress, shard).
    fn into_stage(self, settings: Settings) -> anyhow::Result<Configured>;
}

/// One entry of the registry.
pub struct StageCommand {
    /// The command name.
    pub name: &'static str,
    /// Its clap command (flags and help).
    pub command: fn() -> clap::Command,
    /// Its stage from parsed flags.
    pub build: fn(&ArgMatches, Settings) -> anyhow::Result<Configured>,
}

impl StageCommand {
    /// The entry of a stage's flags.
    pub const fn of<A: StageArgs>() -> StageCommand {
        StageCommand {
            name: A::NAME,
            command: command_of::<A>,
            build: build_of::<A>,
        }
    }
}

fn command_of<A: StageArgs>() -> clap::Command {
    A::augment_args(clap::Command::new(A::NAME))
}

fn build_of<A: StageArgs>(m: &ArgMatches, settings: Settings) -> anyhow::Result<Configured> {
    let args = A::from_arg_matches(m).map_err(|e| clap_error(&e))?;
    args.into_stage(settings)
}

fn clap_error(e: &clap::Error) -> anyhow::Error {
    anyhow::anyhow!("{}", e.render().to_string().trim_end())
}

/// The registry as the pipeline runner sees it, with the settings every
/// stage of the run gets.
pub struct Registry(pub Settings);

impl Registry {
    fn find(command: &str) -> anyhow::Result<&'static StageCommand> {
        STAGES
            .iter()
            .find(|s| s.name == command)
            .ok_or_else(|| anyhow::anyhow!("unknown command '{command}'"))
    }
}

impl Commands for Registry {
    fn names(&self) -> Vec<&'static str> {
        STAGES.iter().map(|s| s.name).collect()
    }

    fn is_path(&self, command: &str, flag: &str) -> bool {
        let Ok(s) = Registry::find(command) else {
            return false;
        };
        let long = flag.replace('_', "-");
        (s.command)()
            .get_arguments()
            .find(|a| a.get_long() == Some(long.as_str()))
            .is_some_and(|a| a.get_value_hint() == ValueHint::AnyPath)
    }

    fn parse(&self, command: &str, argv: &[String]) -> anyhow::Result<Box<dyn Stage>> {
        let s = Registry::find(command)?;
        let m = (s.command)()
            .no_binary_name(true)
            .try_get_matches_from(argv)
            .map_err(|e| clap_error(&e))?;
        Ok((s.build)(&m, self.0)?.0)
    }
}

/// A default that names the three-episode fixture: `rel` under the working
/// directory when it is there (a checkout), else under the checkout this
/// binary was built from when that still exists, else `rel` (and the
/// command then says it cannot read it).
fn fixture_default(rel: &str) -> PathBuf {
    let here = PathBuf::from(rel);
    if here.exists() {
        return here;
    }
    let built_from = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(rel);
    if built_from.exists() {
        built_from
    } else {
        here
    }
}

/// `--data`, shared by the commands that read episodes.
#[derive(Debug, Args)]
pub struct DataArg {
    /// json_2.1.0 root: split folders (train, valid_seen, ...) below it.
    /// The default is the fixture: ./fixtures/alfred in a checkout, else
    /// the fixture of the checkout this binary was built from.
    #[arg(long, default_value_os_t = fixture_default("fixtures/alfred"))]
    pub data: PathBuf,
}

/// `--data` and `--layouts`, shared by the commands that need the scenes.
#[derive(Debug, Args)]
pub struct SceneArgs {
    #[command(flatten)]
    data: DataArg,
    /// ALFRED layouts folder (FloorPlanN-layout.npy, -openable.json,
    /// -objects.json). The default is the fixture's, found like --data's.
    #[arg(long, default_value_os_t = fixture_default("fixtures/layouts"))]
    pub layouts: PathBuf,
}

impl SceneArgs {
    /// `--data`.
    pub fn data(&self) -> &PathBuf {
        &self.data.data
    }
}

/// `--atlas`, shared by the commands that draw the proxy scene.
#[derive(Debug, Args)]
pub struct AtlasArg {
    /// The scene atlas: per-floor-plan 3D boxes of the seen scenes'
    /// objects, their spawn points and slice layouts, fitted on train by
    /// `calibrate --atlas-out`. `embedded` is the committed one, `none`
    /// draws class-level boxes only (what unseen scenes get anyway), a path
    /// reads that atlas file.
    #[arg(long, default_value = "embedded", value_name = "FILE|embedded|none")]
    atlas: String,
}

impl AtlasArg {
    /// The choice, checked now (a bad file is an error before anything
    /// runs).
    pub fn choice(
        &self,
        settings: Settings,
    ) -> anyhow::Result<alfred_prep::scene::atlas::AtlasChoice> {
        let c = alfred_prep::scene::atlas::AtlasChoice::parse(&self.atlas);
        c.load(alfred_prep::alfred::source::cap_bytes(settings.max_file_mb))?;
        Ok(c)
    }
}

/// `--task` and `--splits`: which episodes an episode stage reads.
#[derive(Debug, Args)]
pub struct Selection {
    /// Task filter: all, stack_and_place (= pick_and_place_with_movable_recep,
    /// the paper's subset), pick_and_place, pick_two, look_at, clean, heat,
    /// cool, or a raw ALFRED task_type.
    #[arg(long, default_value = "all", value_parser = TaskFilter::parse)]
    pub task: TaskFilter,
    /// Comma-separated splits to read [default: every split folder present].
    #[arg(long)]
    pub splits: Option<String>,
}

impl Selection {
    /// The episodes of `data` they select.
    pub fn source(&self, data: PathBuf, settings: Settings) -> Source {
        Source {
            data,
            task: self.task.clone(),
            splits: self.splits.as_deref().map(comma_list),
            max_file_mb: settings.max_file_mb,
        }
    }
}

/// The flags of how a stage runs, shared by the stage commands.
#[derive(Debug, Args)]
pub struct Workers {
    /// Worker threads [default: all cores]. The output bytes do not depend on it.
    #[arg(long, value_parser = parse_jobs)]
    pub jobs: Option<usize>,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}

impl Workers {
    /// The context of a direct run.
    pub fn ctx(&self, shard: Option<Shard>) -> StageCtx {
        StageCtx {
            shard,
            ..StageCtx::new(self.jobs, !self.quiet)
        }
    }
}

/// `--shard I/N`, shared by the episode stages.
#[derive(Debug, Args)]
pub struct Sharding {
    /// Process shard I of N (0-based) of the episodes: a contiguous 1/N of
    /// the sorted list. Table files are named shard-IIIII-of-NNNNN.part-…
    /// beside the other shards' in the same folders (a file output gets a
    /// `.shard-IIIII-of-NNNNN` suffix before its extension), and the union of
    /// the N shards, in file-name order, is the unsharded output row for row.
    #[arg(long, value_parser = Shard::parse)]
    pub shard: Option<Shard>,
}

/// Parses a comma-separated list.
pub fn comma_list(s: &str) -> Vec<String> {
    s.split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(String::from)
        .collect()
}

/// Most worker threads a command starts.
pub const MAX_JOBS: usize = 256;

/// Parses `--jobs`: 1 to [`MAX_JOBS`] (a typo like 100000 would otherwise
/// start that many threads).
pub fn parse_jobs(s: &str) -> Result<usize, String> {
    let n: usize = s
        .parse()
        .map_err(|_| format!("{s:?} is not a whole number"))?;
    if n == 0 || n > MAX_JOBS {
        return Err(format!("must be 1 to {MAX_JOBS}, got {n}"));
    }
    Ok(n)
}

/// Runs a stage command given on the command line.
fn run_stage(s: &StageCommand, m: &ArgMatches, settings: Settings) -> anyhow::Result<u8> {
    let (stage, ctx) = (s.build)(m, settings)?;
    let outcome = run_direct(stage.as_ref(), &ctx).context(s.name)?;
    eprintln!("{}", outcome.summary);
    Ok(outcome.exit_code)
}

/// Parses the command line and runs the subcommand.
pub fn main() -> ExitCode {
    let mut cmd = Cli::command();
    for (i, s) in STAGES.iter().enumerate() {
        cmd = cmd.subcommand((s.command)().display_order(i));
    }
    for (i, name) in ["calibrate", "run", "schema"].into_iter().enumerate() {
        cmd = cmd.mut_subcommand(name, |c| c.display_order(STAGES.len() + i));
    }
    let m = match cmd.try_get_matches() {
        Ok(m) => m,
        Err(e) => {
            let code = if e.use_stderr() { 1 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    let settings = Settings {
        max_file_mb: m
            .get_one::<u64>("max_file_mb")
            .copied()
            .unwrap_or(Settings::default().max_file_mb),
    };
    let stage = m
        .subcommand()
        .and_then(|(name, sub)| Some((STAGES.iter().find(|s| s.name == name)?, sub)));
    let result = match stage {
        Some((s, sub)) => run_stage(s, sub, settings),
        None => match Cli::from_arg_matches(&m) {
            Ok(cli) => match cli.command {
                Command::Calibrate(a) => calibrate::run(a, settings),
                Command::Run(a) => run::run(a, settings),
                Command::Schema(a) => schema::run(a),
            },
            Err(e) => Err(clap_error(&e)),
        },
    };
    match result {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("alfred-prep: error: {e:#}");
            ExitCode::from(alfred_prep::pipeline::report::EXIT_FAILURE)
        }
    }
}
