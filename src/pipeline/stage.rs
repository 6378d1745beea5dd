//! What a stage is: a typed configuration (one per command) that knows its
//! inputs, its outputs, whether it can be sharded, and how to run under a
//! [`StageCtx`]. The binary turns flags into a `Box<dyn Stage>`; the runner
//! (`alfred-prep run`) and the direct commands run it the same way, through
//! [`run_direct`] or the runner's record keeping.
//!
//! The fingerprint of a stage run is the hash of its serialised config
//! ([`Stage::config`]), its `out`, the digests of its [`Stage::inputs`] and
//! the build, so no flag name is written down twice: a config field is
//! covered because it serialises, an input because the config lists it.

use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::io::outdir::{overlap, refuse_onto_inputs};
use crate::io::parquet::OutputFile;
use crate::io::shard::Shard;
use crate::pipeline::report::RunReport;

/// How a stage runs: what is not part of what it makes (the bytes of its
/// outputs do not depend on any of it but the shard).
#[derive(Debug, Clone, Default)]
pub struct StageCtx {
    /// Process only this shard of the episodes (shard-suffixed files, no
    /// manifest entry: the runner's merge writes it).
    pub shard: Option<Shard>,
    /// Worker threads (at least 1).
    pub jobs: usize,
    /// Progress bars on stderr.
    pub progress: bool,
    /// Where temporary files go (default: beside the output).
    pub tmp_dir: Option<PathBuf>,
}

impl StageCtx {
    /// A context for a direct command: every core unless `jobs`, no shard.
    pub fn new(jobs: Option<usize>, progress: bool) -> Self {
        StageCtx {
            shard: None,
            jobs: jobs.unwrap_or_else(default_jobs).max(1),
            progress,
            tmp_dir: None,
        }
    }
}

/// The default number of worker threads: every core.
pub fn default_jobs() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

/// How the runner joins the N shards of a shardable stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MergeBy {
    /// The shard files already form one dataset per table folder; the merge
    /// writes the stage's manifest entry for their union.
    Tables,
    /// The shards' files are concatenated in shard order into `out`.
    Concatenate,
}

/// What a stage run produced.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// 0, or 3 when some input was rejected.
    pub exit_code: u8,
    /// Inputs read, written, rejected.
    pub counts: [u64; 3],
    /// The stage's one-line summary.
    pub summary: String,
    /// The stage's manifest entry (`Null` for stages without one).
    pub entry: Value,
    /// The files written (absolute) with their sha256 when known.
    pub outputs: Vec<(PathBuf, Option<String>)>,
}

impl Outcome {
    /// The outcome of a stage that keeps a run report.
    pub fn of_report(report: &RunReport, summary: String) -> Self {
        Outcome {
            exit_code: report.exit_code(),
            counts: [
                report.read,
                report.written,
                report.rejected.values().sum::<u64>(),
            ],
            summary,
            entry: Value::Null,
            outputs: Vec::new(),
        }
    }

    /// Adds files written relative to `out`.
    pub fn with_files(mut self, out: &Path, files: &[OutputFile]) -> Self {
        self.outputs.extend(
            files
                .iter()
                .map(|f| (out.join(&f.path), Some(f.sha256.clone()))),
        );
        self
    }
}

/// One stage command's typed configuration: what it is, what it reads and
/// writes, and how it runs. Every `StageConfig` is a [`Stage`].
pub trait StageConfig: serde::Serialize {
    /// The command (`labels`, `panoramas`, ...).
    const COMMAND: &'static str;
    /// Whether it works episode by episode, so `--shard I/N` applies.
    const SHARDABLE: bool;
    /// How shards are joined (shardable stages).
    const MERGE_BY: MergeBy = MergeBy::Tables;
    /// Whether `out` is one file (not a folder the stage owns and locks);
    /// a shard of such a stage writes a shard-suffixed file beside it.
    const ONE_FILE: bool = false;
    /// What the stage reads, each with the flag that names it (for
    /// messages): folders or files, fingerprinted by content stamp.
    fn inputs(&self) -> Vec<(&'static str, &Path)>;
    /// The `--out` given.
    fn out(&self) -> &Path;
    /// What it can write under `out`, relative (`""`: `out` itself), with a
    /// line saying what each is, for the run's summary. A later stage whose
    /// input lies in one depends on it.
    const OUTPUTS: &'static [(&'static str, &'static str)];
    /// Whether this configuration writes `output` (one of [`Self::OUTPUTS`]).
    fn writes(&self, _output: &str) -> bool {
        true
    }
    /// Runs the stage.
    fn run(&self, ctx: &StageCtx) -> anyhow::Result<Outcome>;
}

/// A stage as the runner holds it (any [`StageConfig`]).
pub trait Stage {
    /// The command.
    fn command(&self) -> &'static str;
    /// Whether `--shard I/N` applies.
    fn shardable(&self) -> bool;
    /// How shards are joined.
    fn merge_by(&self) -> MergeBy;
    /// The configuration as JSON (everything that decides the output bytes
    /// but `out` and the contents of the inputs). An error, never a
    /// silent `null`: the fingerprint and the manifest are made of it.
    fn config(&self) -> Result<Value, serde_json::Error>;
    /// What the stage reads, with the flag naming each.
    fn inputs(&self) -> Vec<(&'static str, &Path)>;
    /// The `--out` given.
    fn out(&self) -> &Path;
    /// The folder the stage owns and locks when run directly (`None` for a
    /// stage that writes one file).
    fn out_dir(&self) -> Option<&Path>;
    /// The file or folder `out` is for this shard.
    fn out_file(&self, shard: Option<Shard>) -> PathBuf;
    /// Where it writes: folders or files.
    fn outputs(&self) -> Vec<PathBuf>;
    /// What an output is.
    fn describe(&self, output: &Path) -> &'static str;
    /// Runs the stage.
    fn run(&self, ctx: &StageCtx) -> anyhow::Result<Outcome>;
}

impl<T: StageConfig> Stage for T {
    fn command(&self) -> &'static str {
        T::COMMAND
    }
    fn shardable(&self) -> bool {
        T::SHARDABLE
    }
    fn merge_by(&self) -> MergeBy {
        T::MERGE_BY
    }
    fn config(&self) -> Result<Value, serde_json::Error> {
        serde_json::to_value(self)
    }
    fn inputs(&self) -> Vec<(&'static str, &Path)> {
        StageConfig::inputs(self)
    }
    fn out(&self) -> &Path {
        StageConfig::out(self)
    }
    fn out_dir(&self) -> Option<&Path> {
        (!T::ONE_FILE).then(|| StageConfig::out(self))
    }
    fn out_file(&self, shard: Option<Shard>) -> PathBuf {
        let out = StageConfig::out(self);
        match shard {
            Some(s) if T::ONE_FILE => s.path(out),
            _ => out.to_path_buf(),
        }
    }
    fn outputs(&self) -> Vec<PathBuf> {
        let out = StageConfig::out(self);
        T::OUTPUTS
            .iter()
            .filter(|(o, _)| self.writes(o))
            .map(|(o, _)| {
                if o.is_empty() {
                    out.to_path_buf()
                } else {
                    out.join(o)
                }
            })
            .collect()
    }
    fn describe(&self, output: &Path) -> &'static str {
        let out = StageConfig::out(self);
        let rel = output.strip_prefix(out).unwrap_or(output);
        T::OUTPUTS
            .iter()
            .find(|(o, _)| Path::new(o) == rel)
            .map_or("", |(_, what)| what)
    }
    fn run(&self, ctx: &StageCtx) -> anyhow::Result<Outcome> {
        StageConfig::run(self, ctx)
    }
}

/// Refuses a stage whose output lies on one of its inputs (contract §7):
/// `--out` inside an input folder or on an input file, and any folder or
/// file it writes (a table folder) that is, holds or lies in an input, so
/// `--data OUT/episodes` is never replaced, whoever owns it.
pub fn check(stage: &dyn Stage, shard: Option<Shard>) -> anyhow::Result<()> {
    refuse_onto_inputs("--out", &stage.out_file(shard), &stage.inputs())?;
    if stage.out_dir().is_none() {
        let file = stage.out_file(shard);
        if crate::io::outdir::claimed_file(&file) {
            anyhow::bail!(
                "--out {} is a file another alfred-prep output writes (the dataset card or \
                 eval's metrics): choose another file (nothing was changed)",
                file.display()
            );
        }
        if let Some(table) = crate::io::outdir::inside_owned_table(&stage.out_file(shard)) {
            anyhow::bail!(
                "--out {} lies in {}, a table folder alfred-prep writes and replaces whole: \
                 choose a file outside it (nothing was changed)",
                stage.out_file(shard).display(),
                table.display()
            );
        }
    }
    for written in stage.outputs() {
        for (flag, input) in stage.inputs() {
            if overlap(&written, input).is_some() {
                anyhow::bail!(
                    "{flag} {} and {} (which {} writes) overlap; alfred-prep never writes \
                     onto its inputs: choose another --out or move the input (nothing was \
                     changed)",
                    input.display(),
                    written.display(),
                    stage.command()
                );
            }
        }
    }
    Ok(())
}

/// Refuses a stage whose inputs are not there, before anything is written
/// (no lock, no folder): every input must exist but those `made` says an
/// earlier stage of the run writes; `--data` must hold ALFRED's split
/// folders and `--layouts` at least one `FloorPlanN-layout.npy`.
pub fn check_inputs(stage: &dyn Stage, made: &dyn Fn(&Path) -> bool) -> anyhow::Result<()> {
    for (flag, input) in stage.inputs() {
        if made(input) {
            continue;
        }
        if std::fs::metadata(input).is_err() {
            anyhow::bail!(
                "{flag} {}: no such file or folder (nothing was written)",
                input.display()
            );
        }
        match flag {
            "--data" => {
                crate::alfred::source::present_splits(input)?;
            }
            "--layouts" => {
                let has_layout = std::fs::read_dir(input)
                    .map(|rd| {
                        rd.flatten()
                            .any(|e| e.file_name().to_string_lossy().ends_with("-layout.npy"))
                    })
                    .unwrap_or(false);
                if !has_layout {
                    anyhow::bail!(
                        "--layouts {} holds no FloorPlanN-layout.npy: give ALFRED's \
                         gen/layouts folder (nothing was written)",
                        input.display()
                    );
                }
            }
            _ => {}
        }
    }
    Ok(())
}

/// Runs a stage as a direct command: checked, its folder locked for one
/// writer, then run.
pub fn run_direct(stage: &dyn Stage, ctx: &StageCtx) -> anyhow::Result<Outcome> {
    check(stage, ctx.shard)?;
    check_inputs(stage, &|_| false)?;
    let _lock = match stage.out_dir() {
        Some(dir) => crate::pipeline::lock::lock_output(dir, ctx.shard)?,
        None => Vec::new(),
    };
    stage.run(ctx)
}

/// Serialises a value a config holds by its name.
pub fn by_name<S: serde::Serializer>(v: &impl std::fmt::Display, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(v)
}
