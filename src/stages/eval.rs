//! The `eval` stage: scores stored rollouts with ALFRED's metrics
//! (contract §5) and writes `per_unit.parquet`, `metrics.json`,
//! `metrics.md` and `metrics.png`.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::time::Instant;

use arrow::array::RecordBatch;
use serde_json::json;

use crate::alfred::layout::Layout;
use crate::alfred::source::cap_bytes;

use crate::eval::report::{metrics_json, metrics_markdown, SetAcc};
use crate::eval::rollout::{parse_leaderboard, parse_line, Mode, Rollout};
use crate::eval::score::{self, Unit, UnitScore, NO_INSTRUCTION};
use crate::io::parquet::OutputFile;
use crate::io::{manifest, outdir::Staging, IoError};
use crate::nav::{replay_nav_unit, walkable, DistanceField};
use crate::pipeline::driver::manifest_entry;
use crate::pipeline::index::index_episodes;
use crate::pipeline::report::{RejectedInput, RunReport};
use crate::pipeline::stage::{Outcome, StageConfig, StageCtx};
use crate::pipeline::StageError;
use crate::replay::{goal_poses, replay, subgoal_spans};
use crate::schema;

/// A validated `eval` configuration.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EvalConfig {
    /// json_2.1.0 root: the episodes the rollouts name, and the expert cells
    /// added to the walkable grid.
    pub data: PathBuf,
    /// ALFRED layouts folder.
    pub layouts: PathBuf,
    /// Rollout files with the name of each set.
    #[serde(serialize_with = "named_files")]
    pub rollouts: Vec<(String, PathBuf)>,
    /// Extra walkable cells per floor plan: JSON
    /// `{"FloorPlan8": [[gx, gz], ...]}` (`--grid FILE`).
    pub grid: Option<PathBuf>,
    /// Largest input file read (an episode, a rollout line), in MB.
    pub max_file_mb: u64,
    /// Output root.
    #[serde(skip)]
    pub out: PathBuf,
}

fn named_files<S: serde::Serializer>(sets: &[(String, PathBuf)], s: S) -> Result<S::Ok, S::Error> {
    s.collect_seq(sets.iter().map(|(n, p)| json!({"name": n, "file": p})))
}

impl StageConfig for EvalConfig {
    const COMMAND: &'static str = "eval";
    const SHARDABLE: bool = false;
    const OUTPUTS: &'static [(&'static str, &'static str)] = &[
        ("per_unit.parquet", "Parquet: score per unit"),
        ("metrics.json", "metrics (JSON)"),
        ("metrics.md", "metrics table (Markdown)"),
        ("metrics.png", "metrics chart"),
        (
            "nav_sr_vs_noise.png",
            "navigation SR against the follower's angle noise",
        ),
    ];

    fn inputs(&self) -> Vec<(&'static str, &Path)> {
        let mut v = vec![
            ("--data", self.data.as_path()),
            ("--layouts", &self.layouts),
        ];
        v.extend(
            self.rollouts
                .iter()
                .map(|(_, p)| ("--rollouts", p.as_path())),
        );
        v.extend(self.grid.as_deref().map(|p| ("--grid", p)));
        v
    }
    fn writes(&self, output: &str) -> bool {
        output != "nav_sr_vs_noise.png"
            || self
                .rollouts
                .iter()
                .filter(|(n, _)| crate::eval::chart::follower_noise(n).is_some())
                .count()
                >= 2
    }
    fn out(&self) -> &Path {
        &self.out
    }
    fn run(&self, ctx: &StageCtx) -> anyhow::Result<Outcome> {
        let s = run(self, ctx)?;
        let mut o =
            Outcome::of_report(&s.report, s.text(&self.out)).with_files(&self.out, &s.outputs);
        o.counts[2] = s.report.errors.len() as u64;
        Ok(o)
    }
}

/// What the stage did.
#[derive(Debug)]
pub struct EvalSummary {
    /// Counts and rejected lines.
    pub report: RunReport,
    /// Scored units.
    pub units: usize,
    /// Files written.
    pub outputs: Vec<OutputFile>,
    /// Wall time.
    pub seconds: f64,
    /// Seconds spent scoring (after reading).
    pub scoring_seconds: f64,
}

impl EvalSummary {
    /// The line printed after a run writing to `out`.
    pub fn text(&self, out: &Path) -> String {
        format!(
            "eval: {} lines read, {} units, {} scored ({} left out: {}; {} lines rejected: {}) in {:.2} s ({:.3} s scoring); metrics in {}/metrics.md",
            self.report.read,
            self.units,
            self.report.written,
            self.report.skipped.values().sum::<u64>(),
            RunReport::counts_text(&self.report.skipped),
            self.report.errors.len(),
            RunReport::counts_text(&self.report.rejected),
            self.seconds,
            self.scoring_seconds,
            out.display()
        )
    }
}

/// A floor plan's layout graph and walkable cells.
type FloorPlanGrid = (Layout, HashSet<(i32, i32)>);

struct NavJob {
    row: usize,
    floor_plan: String,
    target: (i32, i32, i32),
    /// The subgoal and its goal.
    subgoal: usize,
    goal: crate::alfred::traj::GridGoal,
    /// The expert's pose where the subgoal starts.
    start: crate::geometry::Pose,
    /// The expert's path length for the subgoal.
    expert_pl: u32,
    /// The expert's pose at the subgoal's goal, when the rollout predicts
    /// goals.
    goal_pose: Option<crate::geometry::Pose>,
    /// The rollout's actions and goal predictions.
    actions: Vec<crate::geometry::Action>,
    goal_pred: Vec<Option<[f64; 2]>>,
}

fn unit_key(r: &Rollout) -> (String, usize, Mode, Option<usize>) {
    (r.task_id.clone(), r.repeat_idx, r.mode, r.subgoal_idx)
}

/// A line of a rollout file, or why it was not read (`too_large`,
/// `invalid_utf8`).
type Line = Result<String, (&'static str, String)>;

/// Splits a rollout file into lines, each at most `cap` bytes: a longer
/// line is skipped to its end without being held, a line of invalid UTF-8
/// is reported on its own.
fn read_lines(mut r: impl std::io::BufRead, cap: u64) -> std::io::Result<Vec<Line>> {
    let mut out = Vec::new();
    let mut line: Vec<u8> = Vec::new();
    let mut len: u64 = 0;
    loop {
        let buf = r.fill_buf()?;
        if buf.is_empty() {
            break;
        }
        let (chunk, end) = match buf.iter().position(|&b| b == b'\n') {
            Some(k) => (&buf[..k], Some(k + 1)),
            None => (buf, None),
        };
        len += chunk.len() as u64;
        if len <= cap {
            line.extend_from_slice(chunk);
        }
        let used = end.unwrap_or(buf.len());
        r.consume(used);
        if end.is_some() {
            out.push(finish_line(&mut line, len, cap));
            len = 0;
        }
    }
    if len > 0 || !line.is_empty() {
        out.push(finish_line(&mut line, len, cap));
    }
    Ok(out)
}

fn finish_line(line: &mut Vec<u8>, len: u64, cap: u64) -> Line {
    let bytes = std::mem::take(line);
    if len > cap {
        return Err((
            "too_large",
            format!("{len} bytes, more than the {cap}-byte cap (--max-file-mb)"),
        ));
    }
    String::from_utf8(bytes).map_err(|e| ("invalid_utf8", format!("not UTF-8: {e}")))
}

/// Runs the stage.
pub fn run(cfg: &EvalConfig, ctx: &StageCtx) -> Result<EvalSummary, StageError> {
    let start = Instant::now();
    let cap = cap_bytes(cfg.max_file_mb);
    let extra_cells = match &cfg.grid {
        Some(p) => crate::nav::read_grid(p, cap)?,
        None => Default::default(),
    };
    let mut index = index_episodes(&cfg.data, cap, ctx.jobs, ctx.progress)?;
    let mut report = RunReport::default();
    let mut rows: Vec<UnitScore> = Vec::new();
    let mut nav_jobs: Vec<NavJob> = Vec::new();
    let mut sets: Vec<(String, SetAcc)> = Vec::new();
    let mut set_of_row: Vec<usize> = Vec::new();
    let reject = |report: &mut RunReport, path: String, reason: &str, detail: String| {
        eprintln!("alfred-prep: left out {path}: {reason}: {detail}");
        *report.rejected.entry(reason.to_string()).or_default() += 1;
        report.errors.push(RejectedInput {
            path,
            reason: reason.into(),
            detail,
        });
    };
    let scoring_start = Instant::now();
    for (name, file) in &cfg.rollouts {
        let set_idx = sets.len();
        sets.push((name.clone(), SetAcc::default()));
        // A regular file only: a FIFO, a device (`/dev/zero`) or a socket
        // could be read forever.
        let (f, _) = crate::alfred::source::open_regular(file, u64::MAX)
            .map_err(|e| IoError::file(file, std::io::Error::other(e.to_string())))?;
        let size = f.metadata().map_err(|e| IoError::file(file, e))?.len();
        // A leaderboard file is one JSON document; rollouts are lines, each
        // read on its own (capped: a huge or broken line costs only itself).
        let mut f = Some(f);
        let whole = if size <= cap {
            use std::io::Read;
            let mut b = Vec::new();
            f.take()
                .expect("the file is open")
                .take(cap + 1)
                .read_to_end(&mut b)
                .map_err(|e| IoError::file(file, e))?;
            Some(b)
        } else {
            None
        };
        let leaderboard = whole
            .as_deref()
            .and_then(|b| std::str::from_utf8(b).ok())
            .and_then(parse_leaderboard);
        if let Some(lb) = leaderboard {
            // Leaderboard files carry no ground truth: validate them only.
            for (place, problem) in &lb.problems {
                reject(
                    &mut report,
                    format!("{}:{place}", file.display()),
                    "bad_leaderboard_entry",
                    problem.clone(),
                );
                sets[set_idx].1.rejected += 1;
            }
            for (split, task_id, _) in &lb.entries {
                report.read += 1;
                if !index.contains(task_id) && !split.starts_with("tests_") {
                    reject(
                        &mut report,
                        format!("{}:{split}", file.display()),
                        "unknown_episode",
                        task_id.clone(),
                    );
                    sets[set_idx].1.rejected += 1;
                }
            }
            continue;
        }
        let mut seen = HashSet::new();
        let lines = match whole {
            Some(b) => read_lines(std::io::Cursor::new(b), cap),
            None => read_lines(
                std::io::BufReader::new(f.take().expect("the file is open")),
                cap,
            ),
        }
        .map_err(|e| IoError::file(file, e))?;
        for (i, line) in lines.into_iter().enumerate() {
            let place = format!("{}:{}", file.display(), i + 1);
            let line = match line {
                Ok(l) if l.trim().is_empty() => continue,
                Ok(l) => l,
                Err((reason, detail)) => {
                    report.read += 1;
                    reject(&mut report, place, reason, detail);
                    sets[set_idx].1.rejected += 1;
                    continue;
                }
            };
            report.read += 1;
            let mut r = match parse_line(&line) {
                Ok(r) => r,
                Err(e) => {
                    reject(&mut report, place, "bad_record", e.to_string());
                    sets[set_idx].1.rejected += 1;
                    continue;
                }
            };
            let (split, ep) = match index.episode(&r.task_id) {
                Some(Ok(found)) => found,
                Some(Err(e)) => {
                    reject(&mut report, place, "unknown_episode", e.to_string());
                    sets[set_idx].1.rejected += 1;
                    continue;
                }
                None => {
                    reject(
                        &mut report,
                        place,
                        "unknown_episode",
                        format!(
                            "no episode with task_id {} under {}",
                            r.task_id,
                            cfg.data.display()
                        ),
                    );
                    sets[set_idx].1.rejected += 1;
                    continue;
                }
            };
            let (split, ep) = (&split, &*ep);
            let unit = match score::check_unit(ep, &r) {
                Ok(u) => u,
                Err(e) => {
                    reject(&mut report, place, "bad_unit", e.to_string());
                    sets[set_idx].1.rejected += 1;
                    continue;
                }
            };
            if !seen.insert(unit_key(&r)) {
                reject(
                    &mut report,
                    place,
                    "duplicate_unit",
                    "this unit was already given earlier in the file".into(),
                );
                sets[set_idx].1.rejected += 1;
                continue;
            }
            let mut row = score::base_row(name, split, ep, &r);
            match unit {
                Unit::TeacherForced => score::score_teacher_forced(&mut row, ep, &r),
                Unit::Goal => {
                    if let Err(e) = score::score_goal(&mut row, ep, &r) {
                        reject(&mut report, place, "bad_unit", e.to_string());
                        sets[set_idx].1.rejected += 1;
                        continue;
                    }
                }
                Unit::Subgoal(k) => {
                    let sub = &ep.subgoals[k];
                    if ep.annotations[r.repeat_idx].high_descs.len() <= k {
                        row.status = NO_INSTRUCTION.into();
                    } else if let (true, Some(loc)) = (sub.is_nav(), sub.location) {
                        // What scoring the unit needs of its episode, so
                        // that no episode is held until the end.
                        let (poses, last) = replay(ep);
                        let (start_t, _) = subgoal_spans(ep)[k];
                        nav_jobs.push(NavJob {
                            row: rows.len(),
                            floor_plan: ep.floor_plan.clone(),
                            target: (loc.gx, loc.gz, loc.dir),
                            subgoal: k,
                            goal: loc,
                            start: poses.get(start_t).copied().unwrap_or(last),
                            expert_pl: score::expert_pl(ep, k),
                            goal_pose: (!r.goal_pred.is_empty())
                                .then(|| goal_poses(ep, &poses, last)[k]),
                            actions: std::mem::take(&mut r.actions),
                            goal_pred: std::mem::take(&mut r.goal_pred),
                        });
                    } else {
                        score::score_other_subgoal(&mut row, ep, &r, k);
                    }
                }
            }
            rows.push(row);
            set_of_row.push(set_idx);
        }
    }

    // Navigation units, grouped by (floor plan, target) so that each
    // distance field is grown once and shared.
    nav_jobs
        .sort_by(|a, b| (&a.floor_plan, a.target, a.row).cmp(&(&b.floor_plan, b.target, b.row)));
    let mut layouts: HashMap<String, Option<FloorPlanGrid>> = HashMap::new();
    let mut g = 0;
    while g < nav_jobs.len() {
        let mut end = g;
        while end < nav_jobs.len()
            && nav_jobs[end].floor_plan == nav_jobs[g].floor_plan
            && nav_jobs[end].target == nav_jobs[g].target
        {
            end += 1;
        }
        let fp = nav_jobs[g].floor_plan.clone();
        let entry = layouts.entry(fp.clone()).or_insert_with(|| {
            match Layout::load(&cfg.layouts, &fp, cap) {
                Ok(l) => {
                    let extra = index.expert_cells.get(&fp).into_iter().flatten().copied();
                    let grid = extra_cells.get(&fp).into_iter().flatten().copied();
                    let w = walkable(&l, extra.chain(grid));
                    Some((l, w))
                }
                Err(e) => {
                    eprintln!("alfred-prep: {e}");
                    None
                }
            }
        });
        match entry {
            Some((layout, walk)) => {
                let mut field = DistanceField::new(layout, nav_jobs[g].target);
                for job in &nav_jobs[g..end] {
                    let (o, visited) = replay_nav_unit(
                        job.start,
                        &job.actions,
                        job.subgoal == 0,
                        walk,
                        &mut field,
                        &job.goal,
                    );
                    score::fill_nav(&mut rows[job.row], job.expert_pl, &o);
                    if let Some(goal_pose) = &job.goal_pose {
                        score::fill_goal_error(
                            &mut rows[job.row],
                            &job.goal_pred,
                            &visited,
                            goal_pose,
                        );
                    }
                }
            }
            None => {
                for job in &nav_jobs[g..end] {
                    rows[job.row].status = "no_layout".into();
                    let detail = format!("no usable layout for {fp} in {}", cfg.layouts.display());
                    reject(
                        &mut report,
                        format!("{}", cfg.layouts.display()),
                        "no_layout",
                        detail,
                    );
                    sets[set_of_row[job.row]].1.rejected += 1;
                }
            }
        }
        g = end;
    }
    let scoring_seconds = scoring_start.elapsed().as_secs_f64();
    for (row, set) in rows.iter().zip(&set_of_row) {
        sets[*set].1.add(row);
    }
    report.written = rows.iter().filter(|r| r.status == "ok").count() as u64;

    // Outputs: all four files are written into the staging folder, then
    // renamed into OUT.
    std::fs::create_dir_all(&cfg.out).map_err(|e| IoError::file(&cfg.out, e))?;
    let staging = Staging::new(&cfg.out, "eval")?;
    let mut files: Vec<(&str, Vec<u8>)> = Vec::new();
    files.push(("per_unit.parquet", per_unit_parquet(&rows)?));
    let metrics = metrics_json(&sets);
    let mut text = serde_json::to_string_pretty(&metrics).expect("JSON serialises");
    text.push('\n');
    files.push(("metrics.json", text.into_bytes()));
    files.push(("metrics.md", metrics_markdown(&sets).into_bytes()));
    files.push(("metrics.png", crate::eval::chart::metrics_png(&sets)));
    if let Some(png) = crate::eval::chart::noise_png(&sets) {
        files.push(("nav_sr_vs_noise.png", png));
    }
    // What alfred-prep did not write it does not replace.
    for (name, _) in &files {
        if !crate::io::outdir::claim_file(&cfg.out, name)? {
            return Err(IoError::Other {
                path: cfg.out.join(name),
                message: "exists and was not written by alfred-prep: move it away or choose \
                          another --out (nothing was changed)"
                    .into(),
            }
            .into());
        }
    }
    let mut outputs = Vec::new();
    for (name, bytes) in &files {
        let p = staging.table_dir(name);
        std::fs::write(&p, bytes).map_err(|e| IoError::file(&p, e))?;
        outputs.push(OutputFile {
            path: name.to_string(),
            rows: if *name == "per_unit.parquet" {
                rows.len() as u64
            } else {
                0
            },
            sha256: crate::io::parquet::sha256_hex(bytes),
        });
    }
    staging.commit_files(&files.iter().map(|(n, _)| *n).collect::<Vec<_>>())?;
    let mut skipped: BTreeMap<String, u64> = BTreeMap::new();
    for r in rows
        .iter()
        .filter(|r| r.status != "ok" && r.status != "no_layout")
    {
        *skipped.entry(r.status.clone()).or_default() += 1;
    }
    report.skipped = skipped;
    let seconds = start.elapsed().as_secs_f64();
    let entry = manifest_entry(
        cfg,
        ctx,
        start,
        &report,
        &outputs,
        json!({"scoring_seconds": scoring_seconds}),
    )?;
    manifest::update_stage(&cfg.out, "eval", entry)?;
    Ok(EvalSummary {
        report,
        units: rows.len(),
        outputs,
        seconds,
        scoring_seconds,
    })
}

/// The rows as the bytes of `per_unit.parquet` (one zstd file).
pub fn per_unit_parquet(rows: &[UnitScore]) -> Result<Vec<u8>, IoError> {
    let schema = schema::per_unit();
    let version = schema
        .metadata()
        .get(crate::io::parquet::SCHEMA_VERSION_KEY)
        .cloned()
        .unwrap_or_default();
    let mut buf = Vec::new();
    let err = |e| IoError::parquet(Path::new("per_unit.parquet"), e);
    let mut w = parquet::arrow::ArrowWriter::try_new(
        &mut buf,
        schema,
        Some(crate::io::parquet::writer_properties(&version)),
    )
    .map_err(err)?;
    w.write(&per_unit_batch(rows)?).map_err(err)?;
    w.close().map_err(err)?;
    Ok(buf)
}

/// The rows as one `per_unit` batch.
pub fn per_unit_batch(rows: &[UnitScore]) -> Result<RecordBatch, IoError> {
    schema::batch("per_unit", schema::per_unit(), UnitScore::columns(rows))
}
