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

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{anyhow, bail, Context};
use clap::{Args, FromArgMatches};
use serde_json::{json, Value};

use crate::io::outdir::{refuse_link, STATE_DIR};
use crate::io::{manifest, write_atomic_in};
use crate::pipeline::args as cli;
use crate::pipeline::plan::{Kind, Pipeline, StageSpec};
use crate::pipeline::report::{EXIT_FAILURE, EXIT_OK};
use crate::pipeline::shard::Shard;
use crate::pipeline::state::{
    fingerprint, input_digest, merge_entries, record_path, tool_id, written, Record, WrittenFile,
};

/// How the stages of a run are split.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Mode {
    /// Every stage over every episode.
    Whole,
    /// The episode stages over one shard; the whole-dataset stages wait.
    Shard(Shard),
    /// The episode stages merged from N completed shards; then the rest.
    Merge(usize),
}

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
    pub kind: Kind,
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
#[derive(Debug)]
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

/// What a stage run produced.
struct Outcome {
    exit_code: u8,
    counts: [u64; 3],
    summary: String,
    entry: Value,
    outputs: Vec<(PathBuf, Option<String>)>,
}

fn parse_args<A: Args + FromArgMatches>(kind: Kind, argv: &[String]) -> anyhow::Result<A> {
    let cmd = A::augment_args(clap::Command::new(kind.name()).no_binary_name(true));
    let m = cmd
        .try_get_matches_from(argv)
        .map_err(|e| anyhow!("{}", e.render().to_string().trim_end()))?;
    A::from_arg_matches(&m).map_err(|e| anyhow!("{}", e.render().to_string().trim_end()))
}

fn rejected_total(r: &crate::pipeline::report::RunReport) -> u64 {
    r.rejected.values().sum()
}

/// Checks a stage's flags as its run would (unknown flags, bad values,
/// outputs onto inputs), so a pipeline with a mistake in its last stage
/// fails before its first starts.
fn check_flags(spec: &StageSpec) -> anyhow::Result<()> {
    let argv = spec.argv();
    match spec.kind {
        Kind::Labels => drop(parse_args::<cli::labels::LabelsArgs>(spec.kind, &argv)?.config()?),
        Kind::Panoramas => {
            drop(parse_args::<cli::panoramas::PanoramasArgs>(spec.kind, &argv)?.config()?)
        }
        Kind::Rollouts => drop(parse_args::<cli::eval::RolloutsArgs>(spec.kind, &argv)?.config()?),
        Kind::Eval => drop(parse_args::<cli::eval::EvalArgs>(spec.kind, &argv)?.config()?),
        Kind::Show => drop(parse_args::<cli::show::ShowArgs>(spec.kind, &argv)?.config()?),
    }
    Ok(())
}

/// Runs one stage inside this process.
fn execute(spec: &StageSpec, argv: &[String], tmp: &Path) -> anyhow::Result<Outcome> {
    use crate::pipeline as p;
    let abs = |out: &Path, files: &[crate::io::parquet::OutputFile]| {
        files
            .iter()
            .map(|f| (out.join(&f.path), Some(f.sha256.clone())))
            .collect::<Vec<_>>()
    };
    Ok(match spec.kind {
        Kind::Labels => {
            let cfg = parse_args::<cli::labels::LabelsArgs>(spec.kind, argv)?.config()?;
            let s = p::labels::run(&cfg)?;
            Outcome {
                exit_code: s.report.exit_code(),
                counts: [s.report.read, s.report.written, rejected_total(&s.report)],
                summary: s.text(&cfg.out),
                outputs: abs(&cfg.out, &s.outputs),
                entry: s.entry,
            }
        }
        Kind::Panoramas => {
            let cfg = parse_args::<cli::panoramas::PanoramasArgs>(spec.kind, argv)?.config()?;
            let s = p::panoramas::run(&cfg)?;
            Outcome {
                exit_code: s.report.exit_code(),
                counts: [s.report.read, s.report.written, rejected_total(&s.report)],
                summary: cli::panoramas::summary_text(&s),
                outputs: abs(&cfg.out, &s.outputs),
                entry: s.entry,
            }
        }
        Kind::Rollouts => {
            let mut cfg = parse_args::<cli::eval::RolloutsArgs>(spec.kind, argv)?.config()?;
            cfg.tmp_dir = Some(tmp.to_path_buf());
            let (report, n) = p::rollouts::run(&cfg)?;
            let file = cfg.out_file();
            Outcome {
                exit_code: report.exit_code(),
                counts: [report.read, report.written, rejected_total(&report)],
                summary: format!(
                    "rollouts: {n} records from {} episodes to {}",
                    report.written,
                    file.display()
                ),
                entry: json!({"records": n, "counts": report.to_json()}),
                outputs: vec![(file, None)],
            }
        }
        Kind::Eval => {
            let cfg = parse_args::<cli::eval::EvalArgs>(spec.kind, argv)?.config()?;
            let s = p::eval::run(&cfg)?;
            Outcome {
                exit_code: s.report.exit_code(),
                counts: [
                    s.report.read,
                    s.report.written,
                    s.report.errors.len() as u64,
                ],
                summary: cli::eval::eval_summary_text(&s, &cfg),
                outputs: abs(&cfg.out, &s.outputs),
                entry: Value::Null,
            }
        }
        Kind::Show => {
            let mut cfg = parse_args::<cli::show::ShowArgs>(spec.kind, argv)?.config()?;
            cfg.tmp_dir = Some(tmp.to_path_buf());
            p::show::run(&cfg)?;
            Outcome {
                exit_code: EXIT_OK,
                counts: [1, 1, 0],
                summary: format!("show: wrote {}", cfg.out.display()),
                entry: Value::Null,
                outputs: vec![(cfg.out.clone(), None)],
            }
        }
    })
}

/// Fingerprints of the stages, per mode, computed on demand.
struct Fingerprints<'a> {
    pipeline: &'a Pipeline,
    digests: HashMap<PathBuf, String>,
    /// Per (stage, mode): the fingerprint and what it covers.
    memo: HashMap<(usize, Mode), (String, Value)>,
}

impl<'a> Fingerprints<'a> {
    fn new(pipeline: &'a Pipeline) -> Self {
        Fingerprints {
            pipeline,
            digests: HashMap::new(),
            memo: HashMap::new(),
        }
    }

    /// The latest earlier stage whose outputs hold `path`.
    fn producer(&self, idx: usize, path: &Path) -> Option<usize> {
        (0..idx).rev().find(|&j| {
            let s = &self.pipeline.stages[j];
            s.out()
                .map(|out| {
                    s.kind
                        .output_paths(&out, &s.args)
                        .iter()
                        .any(|o| path.starts_with(o))
                })
                .unwrap_or(false)
        })
    }

    /// What the fingerprint of stage `idx` in `mode` covers.
    fn inputs_json(&mut self, idx: usize, mode: Mode) -> anyhow::Result<Value> {
        let spec = &self.pipeline.stages[idx];
        let mut inputs = serde_json::Map::new();
        for key in spec.kind.input_keys() {
            for v in spec.values(key) {
                let path = PathBuf::from(v);
                let digest = match self.producer(idx, &path) {
                    Some(j) => format!(
                        "stage:{}:{}",
                        self.pipeline.stages[j].name,
                        self.get(j, mode)?
                    ),
                    None => match self.digests.get(&path) {
                        Some(d) => d.clone(),
                        None => {
                            let d = input_digest(&path)?;
                            self.digests.insert(path.clone(), d.clone());
                            d
                        }
                    },
                };
                inputs.insert(format!("{key} {v}"), Value::String(digest));
            }
        }
        let shard = match mode {
            Mode::Shard(s) if spec.kind.shardable() => Some(s.to_string()),
            _ => None,
        };
        Ok(json!({
            "tool": tool_id(),
            "stage": spec.name,
            "run": spec.kind.name(),
            "argv": spec.argv(),
            "shard": shard,
            "inputs": inputs,
        }))
    }

    /// The fingerprint of stage `idx` in `mode`; for a merged episode stage,
    /// the hash of its shard records' fingerprints.
    fn get(&mut self, idx: usize, mode: Mode) -> anyhow::Result<String> {
        Ok(self.get_with_inputs(idx, mode)?.0)
    }

    /// The fingerprint and the JSON it is the hash of (computed once).
    fn get_with_inputs(&mut self, idx: usize, mode: Mode) -> anyhow::Result<(String, Value)> {
        if let Some(f) = self.memo.get(&(idx, mode)) {
            return Ok(f.clone());
        }
        let spec = &self.pipeline.stages[idx];
        let covered = match mode {
            Mode::Merge(n) if spec.kind.shardable() => {
                let shards = shard_records(self.pipeline, spec, n)?;
                json!({
                    "merge": n,
                    "shards": shards.iter().map(|r| r.fingerprint.clone()).collect::<Vec<_>>(),
                })
            }
            _ => self.inputs_json(idx, mode)?,
        };
        let entry = (fingerprint(&covered), covered);
        self.memo.insert((idx, mode), entry.clone());
        Ok(entry)
    }
}

/// The N shard records of an episode stage, each complete and intact.
fn shard_records(pipeline: &Pipeline, spec: &StageSpec, n: usize) -> anyhow::Result<Vec<Record>> {
    let mut recs = Vec::new();
    let mut problems = Vec::new();
    for i in 0..n {
        let sh = Shard { index: i, count: n };
        let path = record_path(&pipeline.out, &spec.name, Some(&sh.suffix()));
        let Some(rec) = Record::load(&path) else {
            problems.push(format!("shard {sh}: not run or not finished"));
            continue;
        };
        let same_flags = rec
            .inputs_json
            .get("argv")
            .and_then(|a| serde_json::from_value::<Vec<String>>(a.clone()).ok())
            .is_some_and(|args| {
                strip_inputs(spec.kind, &args) == strip_inputs(spec.kind, &spec.argv())
            });
        if !same_flags {
            problems.push(format!("shard {sh}: made with other flags"));
            continue;
        }
        if rec.inputs_json.get("tool").and_then(Value::as_str) != Some(tool_id()) {
            problems.push(format!("shard {sh}: made by another build of alfred-prep"));
            continue;
        }
        // Only the outputs are checked here: the fingerprint itself was
        // checked by the shard's own run.
        if let Some(why) = rec.stale_because(&rec.fingerprint.clone()) {
            problems.push(format!("shard {sh}: {why}"));
            continue;
        }
        recs.push(rec);
    }
    if problems.is_empty() {
        let differ = differing_inputs(&recs, &current_inputs(spec));
        if !differ.is_empty() {
            bail!(
                "cannot merge stage '{}' from {n} shards: {}",
                spec.name,
                differ.join("\n  "),
            );
        }
    }
    if !problems.is_empty() {
        bail!(
            "cannot merge stage '{}' from {n} shards:\n  {}\n  run `alfred-prep run {} --shard I/{n}` for each missing I, then merge again",
            spec.name,
            problems.join("\n  "),
            pipeline.file.display(),
        );
    }
    Ok(recs)
}

/// The digests of a stage's input flags as they are now, keyed by flag.
fn current_inputs(spec: &StageSpec) -> Inputs {
    let mut v = Vec::new();
    for key in spec.kind.input_keys() {
        for p in spec.values(key) {
            if let Ok(d) = input_digest(Path::new(p)) {
                v.push((key.to_string(), d));
            }
        }
    }
    v
}

/// Input flags with the digests of what they named.
type Inputs = Vec<(String, String)>;

/// The external inputs a shard record read (its input flags' digests, not
/// their paths, which may differ between machines; inputs made by an
/// earlier stage of the shard are covered by that stage's own record).
fn external_inputs(rec: &Record) -> Inputs {
    let mut v: Inputs = rec
        .inputs_json
        .get("inputs")
        .and_then(Value::as_object)
        .map(|m| {
            m.iter()
                .filter_map(|(k, d)| {
                    let d = d.as_str()?;
                    let key = k.split_once(' ').map_or(k.as_str(), |(key, _)| key);
                    (!d.starts_with("stage:")).then(|| (key.to_string(), d.to_string()))
                })
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// When the shards did not all read the same inputs (a file of `--data`
/// added, removed or changed between shard runs, or shards run on copies
/// that differ), the lines that say so: one per group of shards that read
/// the same inputs, and which group the inputs are now (`now`: the
/// digests of the stage's input flags as they are at the merge).
fn differing_inputs(recs: &[Record], now: &Inputs) -> Vec<String> {
    let mut groups: Vec<(Inputs, Vec<String>)> = Vec::new();
    for r in recs {
        let inputs = external_inputs(r);
        let shard = r
            .inputs_json
            .get("shard")
            .and_then(Value::as_str)
            .unwrap_or("?")
            .to_string();
        match groups.iter_mut().find(|(i, _)| *i == inputs) {
            Some((_, shards)) => shards.push(shard),
            None => groups.push((inputs, vec![shard])),
        }
    }
    if groups.len() < 2 {
        return Vec::new();
    }
    let mut keys: Vec<&str> = groups
        .iter()
        .flat_map(|(i, _)| i.iter())
        .filter(|x| !groups.iter().all(|(i, _)| i.contains(x)))
        .map(|(k, _)| k.as_str())
        .collect();
    keys.sort();
    keys.dedup();
    let mut lines = vec![format!(
        "the shards did not read the same --{} (files added, removed or changed between \
         shard runs, or copies whose sizes or modification times differ); merging would \
         double some episodes and lose others:",
        keys.join(", --")
    )];
    for (g, (inputs, shards)) in groups.iter().enumerate() {
        let current = inputs
            .iter()
            .filter(|(k, _)| keys.contains(&k.as_str()))
            .all(|x| now.contains(x));
        lines.push(format!(
            "shard{} {}: version {}{}",
            if shards.len() > 1 { "s" } else { "" },
            shards.join(", "),
            g + 1,
            if current {
                " (the inputs as they are now)"
            } else {
                ""
            },
        ));
    }
    lines.push(
        "rerun the shards that read an old version (a shard whose inputs changed reruns by \
         itself), then merge again"
            .into(),
    );
    lines
}

/// A command line without the values of input flags.
fn strip_inputs(kind: Kind, argv: &[String]) -> Vec<String> {
    let mut out = Vec::new();
    let mut it = argv.iter().peekable();
    while let Some(a) = it.next() {
        let key = a.trim_start_matches("--").replace('-', "_");
        if a.starts_with("--") && kind.input_keys().contains(&key.as_str()) {
            it.next();
            continue;
        }
        out.push(a.clone());
    }
    out
}

fn state_tmp(out: &Path, stage: &str, qualifier: Option<&str>) -> PathBuf {
    let name = match qualifier {
        Some(q) => format!("{stage}.{q}-files"),
        None => format!("{stage}-files"),
    };
    out.join(STATE_DIR).join("tmp").join(name)
}

/// Removes what killed runs of this mode left in `.state/tmp/`: a shard
/// clears only its own files (the other shards may be running), a whole or
/// merge run everything but the shards'.
fn clear_leftovers(out: &Path, mode: Mode) -> anyhow::Result<()> {
    let dir = out.join(STATE_DIR).join("tmp");
    refuse_link(&out.join(STATE_DIR))?;
    refuse_link(&dir)?;
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Ok(());
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let mine = match mode {
            Mode::Shard(s) => name.contains(&s.suffix()),
            _ => !name.contains(".shard-"),
        };
        if mine {
            let p = e.path();
            // A link is removed as a link, never followed.
            let is_dir = std::fs::symlink_metadata(&p).is_ok_and(|m| m.is_dir());
            let r = if is_dir {
                std::fs::remove_dir_all(&p)
            } else {
                std::fs::remove_file(&p)
            };
            r.with_context(|| format!("cannot remove {}", p.display()))?;
        }
    }
    Ok(())
}

/// Takes the output folder for one writer (SPEC 7, issue "one writer per
/// output"): `${out}/.state/lock` exclusively for a whole run, a merge and
/// every direct command; shards of one run share it (they write disjoint
/// files), but never with shards of another count, and each shard runs
/// once (`lock.shard-I-of-N`). The locks die with the process.
pub fn lock_output(out: &Path, shard: Option<Shard>) -> anyhow::Result<Vec<std::fs::File>> {
    let dir = out.join(STATE_DIR);
    refuse_link(&dir)?;
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let open = |name: &str| -> anyhow::Result<std::fs::File> {
        let path = dir.join(name);
        std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .with_context(|| format!("cannot open {}", path.display()))
    };
    let busy = |what: String| {
        anyhow::anyhow!(
            "another alfred-prep run is writing {} ({what}); wait for it or stop it",
            out.display()
        )
    };
    let held = |r: Result<(), std::fs::TryLockError>, what: &dyn Fn() -> String| match r {
        Ok(()) => Ok(()),
        Err(std::fs::TryLockError::WouldBlock) => Err(busy(what())),
        Err(std::fs::TryLockError::Error(e)) => Err(anyhow::Error::new(e).context("cannot lock")),
    };
    let main = open("lock")?;
    let Some(s) = shard else {
        held(main.try_lock(), &|| "it holds .state/lock".into())?;
        return Ok(vec![main]);
    };
    held(main.try_lock_shared(), &|| {
        "a whole run, a merge or a direct command holds .state/lock".into()
    })?;
    let count_name = format!("lock.of-{:05}", s.count);
    let count = open(&count_name)?;
    held(count.try_lock_shared(), &|| {
        format!("it holds .state/{count_name}")
    })?;
    // Shards of another count would cut the episodes differently.
    let mut others: Vec<String> = std::fs::read_dir(&dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("lock.of-") && *n != count_name)
        .collect();
    others.sort();
    for other in others {
        let f = open(&other)?;
        held(f.try_lock(), &|| {
            format!("shards of another count hold .state/{other}")
        })?;
    }
    let mine_name = format!("lock.{}", s.suffix());
    let mine = open(&mine_name)?;
    held(mine.try_lock(), &|| {
        format!("shard {s} holds .state/{mine_name}")
    })?;
    Ok(vec![main, count, mine])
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
    let out = spec
        .out()
        .ok_or_else(|| anyhow!("stage '{}' has no out", spec.name))?;
    match spec.kind {
        Kind::Rollouts => {
            // Concatenated in shard order: the unsharded file, line for line.
            let mut text = Vec::new();
            for r in &recs {
                let f = r
                    .outputs
                    .first()
                    .ok_or_else(|| anyhow!("a rollouts shard record lists no file"))?;
                text.extend(std::fs::read(&f.path).with_context(|| f.path.clone())?);
            }
            write_atomic_in(&out, &text, Some(tmp))?;
            let sha = crate::io::parquet::sha256_hex(&text);
            Ok((
                Outcome {
                    exit_code,
                    counts,
                    summary: format!(
                        "rollouts: merged {n} shards ({} lines) into {}",
                        text.iter().filter(|&&b| b == b'\n').count(),
                        out.display()
                    ),
                    entry: Value::Null,
                    outputs: vec![(out.clone(), Some(sha))],
                },
                Vec::new(),
            ))
        }
        _ => {
            // The shard files already form one dataset per table folder;
            // the merge writes the stage's manifest entry for the union.
            let entries: Vec<Value> = recs.iter().map(|r| r.entry.clone()).collect();
            let entry = merge_entries(&entries, n);
            manifest::update_stage(&out, spec.kind.name(), entry.clone())?;
            crate::pipeline::card::refresh(&out);
            let files: Vec<WrittenFile> = recs.iter().flat_map(|r| r.outputs.clone()).collect();
            Ok((
                Outcome {
                    exit_code,
                    counts,
                    summary: format!(
                        "{}: merged {n} shards: {} files, {} episodes read, {} written",
                        spec.kind.name(),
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

/// Runs a pipeline; never panics on bad input, returns the rows and exit code.
pub fn run(opts: &RunOptions) -> anyhow::Result<RunSummary> {
    let pipeline = Pipeline::load(&opts.file, &opts.sets).map_err(|e| anyhow!(e))?;
    if let Mode::Merge(0) = opts.mode {
        bail!("--merge needs the number of shards, at least 1");
    }
    for spec in &pipeline.stages {
        check_flags(spec).with_context(|| {
            format!(
                "stage '{}' of {} (nothing was run)",
                spec.name,
                pipeline.file.display()
            )
        })?;
    }
    let _lock = lock_output(
        &pipeline.out,
        match opts.mode {
            Mode::Shard(s) => Some(s),
            _ => None,
        },
    )?;
    clear_leftovers(&pipeline.out, opts.mode)?;
    let mut fps = Fingerprints::new(&pipeline);
    let mut rows = Vec::new();
    let mut exit_code = EXIT_OK;
    let mut error = None;
    let total = pipeline.stages.len();
    for (idx, spec) in pipeline.stages.iter().enumerate() {
        let mut row = StageRow {
            name: spec.name.clone(),
            kind: spec.kind,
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
            if !spec.kind.shardable() {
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
                spec.kind.name()
            );
        }
        let start = Instant::now();
        let qualifier = match opts.mode {
            Mode::Shard(s) => Some(s.suffix()),
            Mode::Merge(n) if spec.kind.shardable() => Some(format!("merged-{n}")),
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
                Mode::Merge(n) if spec.kind.shardable() => {
                    let (outcome, files) = merge(&pipeline, spec, n, &tmp)?;
                    let mut rec = record_of(&outcome, json!({"merge": n}), fp)?;
                    rec.outputs.extend(files);
                    rec
                }
                _ => {
                    let mut argv = spec.argv();
                    if let Mode::Shard(s) = opts.mode {
                        argv.extend(["--shard".into(), s.to_string()]);
                    }
                    if let (Some(j), true) = (opts.jobs, spec.kind != Kind::Show) {
                        argv.extend(["--jobs".into(), j.to_string()]);
                    }
                    let quiet = argv.iter().any(|a| a == "--quiet");
                    if !opts.progress && spec.kind != Kind::Show && !quiet {
                        argv.push("--quiet".into());
                    }
                    let outcome = execute(spec, &argv, &tmp)?;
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
                    (true, Mode::Merge(_)) if spec.kind.shardable() => "merged".into(),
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

/// The summary table and where to look.
pub fn summary_table(s: &RunSummary) -> String {
    let mut t = String::new();
    let w = s
        .rows
        .iter()
        .map(|r| r.name.len())
        .max()
        .unwrap_or(5)
        .max(5);
    t.push_str(&format!(
        "{:<w$}  {:<9}  {:<10}  {:>7}  {:>7}  {:>8}  {:>8}\n",
        "stage", "command", "status", "read", "written", "rejected", "seconds"
    ));
    for r in &s.rows {
        let (a, b, c) = match r.counts {
            Some([a, b, c]) => (a.to_string(), b.to_string(), c.to_string()),
            None => ("-".into(), "-".into(), "-".into()),
        };
        let secs = r.seconds.map_or("-".to_string(), |x| format!("{x:.2}"));
        t.push_str(&format!(
            "{:<w$}  {:<9}  {:<10}  {:>7}  {:>7}  {:>8}  {:>8}\n",
            r.name,
            r.kind.name(),
            r.status,
            a,
            b,
            c,
            secs
        ));
    }
    for r in &s.rows {
        if matches!(r.status.as_str(), "failed" | "waits") {
            t.push_str(&format!("{}: {}\n", r.name, r.note));
        }
    }
    let look: Vec<String> = s
        .pipeline
        .stages
        .iter()
        .zip(&s.rows)
        .filter(|(_, r)| matches!(r.status.as_str(), "ran" | "up to date" | "merged"))
        .flat_map(|(st, _)| {
            let out = st.out().unwrap_or_default();
            st.kind
                .output_paths(&out, &st.args)
                .into_iter()
                .filter(|p| p.exists())
                .map(move |p| {
                    let what = describe(st.kind, &p);
                    format!(
                        "  {:<48} {what}",
                        p.display().to_string() + if p.is_dir() { "/" } else { "" }
                    )
                })
        })
        .collect();
    if !look.is_empty() {
        t.push_str("outputs:\n");
        for l in look {
            t.push_str(&l);
            t.push('\n');
        }
    }
    t.push_str(&format!(
        "exit code {}{}\n",
        s.exit_code,
        match s.exit_code {
            0 => "",
            3 => " (finished; some input was rejected: see stderr and manifest.json)",
            _ => " (failed)",
        }
    ));
    t
}

fn describe(kind: Kind, p: &Path) -> &'static str {
    let name = p
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    match (kind, name.as_str()) {
        (Kind::Panoramas, "frames") => "MCAP per episode: open in Foxglove",
        (Kind::Panoramas, _) => "Parquet: detections per (step, view)",
        (Kind::Labels, "steps") => "Parquet: goal angles (and tokens) per step",
        (Kind::Labels, "subgoals") => "Parquet: granular instruction examples",
        (Kind::Labels, "examples") => "Parquet: one row per (nav step, annotation): train on this",
        (Kind::Labels, _) => "Parquet: one row per episode read",
        (Kind::Rollouts, _) => "JSON Lines rollouts",
        (Kind::Eval, "metrics.md") => "metrics table (Markdown)",
        (Kind::Eval, "metrics.png") => "metrics chart",
        (Kind::Eval, "metrics.json") => "metrics (JSON)",
        (Kind::Eval, _) => "Parquet: score per unit",
        (Kind::Show, _) => "the eight views of one step, boxes and goal arrow",
    }
}
