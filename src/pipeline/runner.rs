//! `alfred-prep run`: the stages of a pipeline file in order, each skipped
//! when its fingerprint and outputs match the record of an earlier run,
//! sharded (`--shard I/N`) or merging shards (`--merge N`).
//!
//! Every stage writes under a temporary name inside `${out}/.state/` and
//! renames when complete; its record is written after that. Killing the run
//! at any moment leaves either the old outputs or the new ones of each
//! stage and no record for a half-done stage, so a rerun redoes exactly the
//! unfinished stages and, the stages being deterministic, ends with the
//! same bytes as an uninterrupted run.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{anyhow, bail, Context};
use serde_json::{json, Value};

use crate::io::outdir::{overlap, Overlap};
use crate::io::{manifest, AtomicFile};
use crate::pipeline::fingerprint::{shard_records, Fingerprints};
use crate::pipeline::lock::{clear_leftovers, lock_output, state_tmp};
use crate::pipeline::plan::{Commands, Pipeline, StageSpec};
use crate::pipeline::report::{EXIT_FAILURE, EXIT_OK};
use crate::pipeline::stage::{check, check_inputs, MergeBy, Outcome, StageCtx};
use crate::pipeline::state::{merge_entries, record_path, written, Record, WrittenFile};

pub use crate::pipeline::lock::Mode;

/// What `alfred-prep run` was asked.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The pipeline file.
    pub file: PathBuf,
    /// `--set name=value`.
    pub sets: Vec<(String, String)>,
    /// Sharding.
    pub mode: Mode,
    /// `--jobs` for every stage.
    pub jobs: Option<usize>,
    /// Progress bars.
    pub progress: bool,
    /// Redo every stage, records or not.
    pub force: bool,
}

/// One line of the summary table.
#[derive(Debug, Clone)]
pub struct StageRow {
    /// Stage name.
    pub name: String,
    /// The command.
    pub command: &'static str,
    /// ran, up to date, merged, waits for --merge, failed, not run.
    pub status: String,
    /// read, written, rejected.
    pub counts: Option<[u64; 3]>,
    /// Seconds (None when skipped).
    pub seconds: Option<f64>,
    /// Exit code of the stage.
    pub exit_code: u8,
    /// The stage's one-line summary or the reason it did not run.
    pub note: String,
}

/// The result of a whole run.
pub struct RunSummary {
    /// The pipeline as resolved.
    pub pipeline: Pipeline,
    /// One row per stage.
    pub rows: Vec<StageRow>,
    /// 0, 3 or 1.
    pub exit_code: u8,
    /// The error that stopped the run, if any.
    pub error: Option<String>,
}

fn record_of(outcome: &Outcome, inputs_json: Value, fp: String) -> anyhow::Result<Record> {
    let mut outputs: Vec<WrittenFile> = Vec::new();
    for (p, sha) in &outcome.outputs {
        outputs.push(written(p, sha.clone())?);
    }
    Ok(Record {
        fingerprint: fp,
        inputs_json,
        outputs,
        exit_code: outcome.exit_code,
        counts: outcome.counts,
        summary: outcome.summary.clone(),
        entry: outcome.entry.clone(),
    })
}

/// Merges the N shards of an episode stage.
fn merge(
    pipeline: &Pipeline,
    spec: &StageSpec,
    n: usize,
    tmp: &Path,
) -> anyhow::Result<(Outcome, Vec<WrittenFile>)> {
    let recs = shard_records(pipeline, spec, n)?;
    let mut counts = [0u64; 3];
    for r in &recs {
        for (c, x) in counts.iter_mut().zip(r.counts) {
            *c += x;
        }
    }
    let exit_code = recs.iter().map(|r| r.exit_code).max().unwrap_or(EXIT_OK);
    let out = spec.stage.out().to_path_buf();
    match spec.stage.merge_by() {
        MergeBy::Concatenate => {
            // Concatenated in shard order: the unsharded file, line for
            // line, streamed (a shard at a time, a buffer at a time).
            use std::io::{Read, Write};
            let mut file = AtomicFile::create(&out, Some(tmp))?;
            let mut hashed = crate::io::parquet::HashingWriter::new(&mut file);
            let mut lines = 0usize;
            let mut buf = vec![0u8; 1 << 16];
            for r in &recs {
                let f = r
                    .outputs
                    .first()
                    .ok_or_else(|| anyhow!("a shard record of '{}' lists no file", spec.name))?;
                let mut shard = std::fs::File::open(&f.path).with_context(|| f.path.clone())?;
                loop {
                    let k = shard.read(&mut buf).with_context(|| f.path.clone())?;
                    if k == 0 {
                        break;
                    }
                    lines += buf[..k].iter().filter(|&&b| b == b'\n').count();
                    hashed
                        .write_all(&buf[..k])
                        .with_context(|| out.display().to_string())?;
                }
            }
            let (_, sha) = hashed.finish();
            file.commit()?;
            Ok((
                Outcome {
                    exit_code,
                    counts,
                    summary: format!(
                        "{}: merged {n} shards ({} lines) into {}",
                        spec.stage.command(),
                        lines,
                        out.display()
                    ),
                    entry: Value::Null,
                    outputs: vec![(out.clone(), Some(sha))],
                },
                Vec::new(),
            ))
        }
        MergeBy::Tables => {
            // The shard files already form one dataset per table folder;
            // the merge writes the stage's manifest entry for the union.
            let entries: Vec<Value> = recs.iter().map(|r| r.entry.clone()).collect();
            let entry = merge_entries(&entries, n);
            manifest::update_stage(&out, spec.stage.command(), entry.clone())?;
            crate::export::card::refresh(&out);
            let files: Vec<WrittenFile> = recs.iter().flat_map(|r| r.outputs.clone()).collect();
            Ok((
                Outcome {
                    exit_code,
                    counts,
                    summary: format!(
                        "{}: merged {n} shards: {} files, {} episodes read, {} written",
                        spec.stage.command(),
                        files.len(),
                        counts[0],
                        counts[1]
                    ),
                    entry,
                    outputs: Vec::new(),
                },
                files,
            ))
        }
    }
}

/// Refuses, before anything runs, a stage that writes into another
/// stage's input folder (a `rollouts` whose `out` is in `${layouts}`), and
/// a stage that reads what a later stage writes (it would read the last
/// run's files).
fn check_order(pipeline: &Pipeline) -> anyhow::Result<()> {
    for (i, reader) in pipeline.stages.iter().enumerate() {
        for (flag, input) in reader.stage.inputs() {
            for (j, writer) in pipeline.stages.iter().enumerate() {
                if i == j {
                    continue;
                }
                for written in writer.stage.outputs() {
                    match overlap(input, &written) {
                        Some(Overlap::Contains) => bail!(
                            "stage '{}' writes {}, inside the {flag} {} that stage '{}' reads: \
                             alfred-prep never writes onto an input (nothing was run)",
                            writer.name,
                            written.display(),
                            input.display(),
                            reader.name
                        ),
                        Some(_) if j > i => bail!(
                            "stage '{}' reads {} ({flag}), which stage '{}' writes later in \
                             {}: put '{}' first (nothing was run)",
                            reader.name,
                            input.display(),
                            writer.name,
                            pipeline.file.display(),
                            writer.name
                        ),
                        _ => {}
                    }
                }
            }
        }
    }
    Ok(())
}

/// Runs a pipeline whose stage commands `commands` knows; never panics on
/// bad input, returns the rows and exit code.
pub fn run(opts: &RunOptions, commands: &dyn Commands) -> anyhow::Result<RunSummary> {
    let pipeline = Pipeline::load(&opts.file, &opts.sets, commands)?;
    if let Mode::Merge(0) = opts.mode {
        bail!("--merge needs the number of shards, at least 1");
    }
    let shard = match opts.mode {
        Mode::Shard(s) => Some(s),
        _ => None,
    };
    for spec in &pipeline.stages {
        check(spec.stage.as_ref(), shard).with_context(|| {
            format!(
                "stage '{}' of {} (nothing was run)",
                spec.name,
                pipeline.file.display()
            )
        })?;
    }
    check_order(&pipeline)?;
    for (i, spec) in pipeline.stages.iter().enumerate() {
        // An input an earlier stage writes is made by the run.
        let made = |p: &Path| {
            pipeline.stages[..i].iter().any(|e| {
                e.stage
                    .outputs()
                    .iter()
                    .any(|o| matches!(overlap(p, o), Some(Overlap::Same | Overlap::Inside)))
            })
        };
        check_inputs(spec.stage.as_ref(), &made).with_context(|| {
            format!(
                "stage '{}' of {} (nothing was run)",
                spec.name,
                pipeline.file.display()
            )
        })?;
    }
    let _lock = lock_output(&pipeline.out, shard)?;
    clear_leftovers(&pipeline.out, opts.mode)?;
    let mut fps = Fingerprints::new(&pipeline);
    let mut rows = Vec::new();
    let mut exit_code = EXIT_OK;
    let mut error = None;
    let total = pipeline.stages.len();
    for (idx, spec) in pipeline.stages.iter().enumerate() {
        let mut row = StageRow {
            name: spec.name.clone(),
            command: spec.stage.command(),
            status: String::new(),
            counts: None,
            seconds: None,
            exit_code: EXIT_OK,
            note: String::new(),
        };
        if error.is_some() {
            row.status = "not run".into();
            row.note = "an earlier stage failed".into();
            rows.push(row);
            continue;
        }
        if let Mode::Shard(s) = opts.mode {
            if !spec.stage.shardable() {
                row.status = "waits".into();
                row.note = format!(
                    "needs every episode: runs with --merge {} after all shards",
                    s.count
                );
                rows.push(row);
                continue;
            }
        }
        if opts.progress {
            eprintln!(
                "[{}/{}] {} ({})",
                idx + 1,
                total,
                spec.name,
                spec.stage.command()
            );
        }
        let start = Instant::now();
        let qualifier = match opts.mode {
            Mode::Shard(s) => Some(s.suffix()),
            Mode::Merge(n) if spec.stage.shardable() => Some(format!("merged-{n}")),
            _ => None,
        };
        let rec_path = record_path(&pipeline.out, &spec.name, qualifier.as_deref());
        let tmp = state_tmp(&pipeline.out, &spec.name, qualifier.as_deref());
        let result = (|| -> anyhow::Result<(Record, bool)> {
            let (fp, covered) = fps.get_with_inputs(idx, opts.mode)?;
            if !opts.force {
                if let Some(rec) = Record::load(&rec_path) {
                    if rec.stale_because(&fp).is_none() {
                        return Ok((rec, false));
                    }
                }
            }
            let rec = match opts.mode {
                Mode::Merge(n) if spec.stage.shardable() => {
                    let (outcome, files) = merge(&pipeline, spec, n, &tmp)?;
                    let mut rec = record_of(&outcome, json!({"merge": n}), fp)?;
                    rec.outputs.extend(files);
                    rec
                }
                _ => {
                    let ctx = StageCtx {
                        shard: shard.filter(|_| spec.stage.shardable()),
                        tmp_dir: Some(tmp.clone()),
                        ..StageCtx::new(opts.jobs, opts.progress)
                    };
                    let outcome = spec.stage.run(&ctx)?;
                    record_of(&outcome, covered, fp)?
                }
            };
            rec.save(&pipeline.out, &rec_path)?;
            let _ = std::fs::remove_dir_all(&tmp);
            Ok((rec, true))
        })();
        match result {
            Ok((rec, ran)) => {
                row.status = match (ran, opts.mode) {
                    (false, _) => "up to date".into(),
                    (true, Mode::Merge(_)) if spec.stage.shardable() => "merged".into(),
                    (true, _) => "ran".into(),
                };
                row.counts = Some(rec.counts);
                row.seconds = ran.then(|| start.elapsed().as_secs_f64());
                row.exit_code = rec.exit_code;
                row.note = rec.summary.clone();
                if opts.progress {
                    eprintln!("      {}", rec.summary);
                }
                exit_code = exit_code.max(rec.exit_code);
            }
            Err(e) => {
                row.status = "failed".into();
                row.exit_code = EXIT_FAILURE;
                row.note = format!("{e:#}");
                error = Some(format!("stage '{}': {e:#}", spec.name));
                exit_code = EXIT_FAILURE;
            }
        }
        rows.push(row);
    }
    if error.is_some() {
        exit_code = EXIT_FAILURE;
    }
    Ok(RunSummary {
        pipeline,
        rows,
        exit_code,
        error,
    })
}
