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
use crate::eval::rollout::{parse_leaderboard, parse_line, Leaderboard, Mode, Rollout};
use crate::eval::score::{self, Unit, UnitScore, NO_INSTRUCTION};
use crate::io::one_group::OneGroupWriter;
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

/// The units a rollout file has given so far, to reject a repeat
/// (`duplicate_unit`): a unit is its episode, `repeat_idx`, mode and
/// `subgoal_idx`. A checked unit's indices are its episode's (an
/// annotation, a subgoal), so each episode gets one bit per unit it can
/// have: annotations x (subgoals + 2), the two being teacher_forced and
/// goal without a `subgoal_idx`. A set of keys took 16 bytes and the
/// table's overhead a unit (4.5 MB for the 145,107 units of every split's
/// expert rollouts); the bits take one word per episode of the index (62
/// kB for the release), and a map entry for the rare episode with more
/// than 64 units. A teacher_forced or goal unit that also gives a `subgoal_idx` (which
/// those modes do not read, but which tells the unit apart) is kept in a
/// set of its own.
struct UnitsSeen {
    /// Per indexed episode (its number in the index), the bits of an
    /// episode whose units fit in one word (nearly all: three annotations
    /// of up to nineteen subgoals).
    small: Vec<u64>,
    /// The bits of an episode with more units, by its number.
    large: HashMap<usize, Vec<u64>>,
    /// (task_id, repeat_idx, mode, subgoal_idx) of the rare other units.
    other: HashSet<(String, usize, Mode, usize)>,
}

impl UnitsSeen {
    /// Room for the units of `episodes` indexed episodes: a word each.
    fn new(episodes: usize) -> Self {
        UnitsSeen {
            small: vec![0; episodes],
            large: HashMap::new(),
            other: HashSet::new(),
        }
    }

    /// Records the unit `r` (checked against `ep`, the index's episode
    /// `number`); false when the file gave it before.
    fn insert(&mut self, number: usize, ep: &crate::alfred::traj::Episode, r: &Rollout) -> bool {
        let slots = ep.subgoals.len() + 2;
        let slot = match (r.mode, r.subgoal_idx) {
            (Mode::TeacherForced, None) => 0,
            (Mode::Goal, None) => 1,
            (Mode::Subgoal, Some(k)) if k < ep.subgoals.len() => 2 + k,
            (mode, k) => {
                let key = (
                    r.task_id.clone(),
                    r.repeat_idx,
                    mode,
                    k.unwrap_or(usize::MAX),
                );
                return self.other.insert(key);
            }
        };
        let bit = r.repeat_idx * slots + slot;
        let units = ep.annotations.len() * slots;
        // An episode's bits are in one place: its word when all its units
        // fit, else its words in `large`.
        if units <= 64 && bit < 64 {
            if let Some(w) = self.small.get_mut(number) {
                let fresh = *w & (1u64 << bit) == 0;
                *w |= 1u64 << bit;
                return fresh;
            }
        }
        let (word, mask) = (bit / 64, 1u64 << (bit % 64));
        let bits = self
            .large
            .entry(number)
            .or_insert_with(|| vec![0; units.div_ceil(64)]);
        // A checked unit's bit lies within its episode's; grown if not.
        if bits.len() <= word {
            bits.resize(word + 1, 0);
        }
        let fresh = bits[word] & mask == 0;
        bits[word] |= mask;
        fresh
    }
}

/// A line of a rollout file, or why it was not read (`too_large`,
/// `invalid_utf8`).
type Line = Result<String, (&'static str, String)>;

/// A rollout file's lines, read one at a time, each at most `cap` bytes: a
/// longer line is skipped to its end without being held, a line of invalid
/// UTF-8 is reported on its own.
struct Lines<R> {
    r: R,
    cap: u64,
    done: bool,
}

impl<R: std::io::BufRead> Lines<R> {
    fn new(r: R, cap: u64) -> Self {
        Lines {
            r,
            cap,
            done: false,
        }
    }
}

impl<R: std::io::BufRead> Iterator for Lines<R> {
    type Item = std::io::Result<Line>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let mut line: Vec<u8> = Vec::new();
        let mut len: u64 = 0;
        loop {
            let buf = match self.r.fill_buf() {
                Ok(b) => b,
                Err(e) => {
                    self.done = true;
                    return Some(Err(e));
                }
            };
            if buf.is_empty() {
                self.done = true;
                return (len > 0).then(|| Ok(finish_line(line, len, self.cap)));
            }
            let (chunk, end) = match buf.iter().position(|&b| b == b'\n') {
                Some(k) => (&buf[..k], Some(k + 1)),
                None => (buf, None),
            };
            len += chunk.len() as u64;
            if len <= self.cap {
                line.extend_from_slice(chunk);
            }
            let used = end.unwrap_or(buf.len());
            self.r.consume(used);
            if end.is_some() {
                return Some(Ok(finish_line(line, len, self.cap)));
            }
        }
    }
}

fn finish_line(bytes: Vec<u8>, len: u64, cap: u64) -> Line {
    if len > cap {
        return Err((
            "too_large",
            format!("{len} bytes, more than the {cap}-byte cap (--max-file-mb)"),
        ));
    }
    String::from_utf8(bytes).map_err(|e| ("invalid_utf8", format!("not UTF-8: {e}")))
}

/// Whether a rollout file is a leaderboard submission (one JSON document,
/// not lines), read whole only when it can be one: a file of at most `cap`
/// bytes whose first line is not a JSON value on its own (a document over
/// several lines, or a broken line), or is a leaderboard on its own.
fn leaderboard_of(
    f: &mut std::fs::File,
    size: u64,
    cap: u64,
) -> std::io::Result<Option<Leaderboard>> {
    use std::io::{Read, Seek};
    if size > cap {
        return Ok(None);
    }
    let first = Lines::new(std::io::BufReader::new(&mut *f), cap).next();
    let whole_needed = match first {
        None => false,
        Some(Ok(Ok(line))) => {
            serde_json::from_str::<serde::de::IgnoredAny>(&line).is_err()
                || parse_leaderboard(&line).is_some()
        }
        Some(Ok(Err(_))) => false,
        Some(Err(e)) => return Err(e),
    };
    let mut lb = None;
    if whole_needed {
        f.rewind()?;
        let mut b = Vec::new();
        (&mut *f).take(cap + 1).read_to_end(&mut b)?;
        lb = std::str::from_utf8(&b).ok().and_then(parse_leaderboard);
    }
    f.rewind()?;
    Ok(lb)
}

/// How many unit rows are scored and written at a time. Scoring is as
/// fast at 2,048 as at 8,192 (the distance fields a batch shares are few),
/// and the batch and its columns are a quarter of the memory.
const BATCH_ROWS: usize = 2 * 1024;

/// Rows of a batch turned into columns at a time.
const WRITE_ROWS: usize = 512;

/// What a rejected unit's navigation is sorted by: (floor plan, target,
/// row), the order the units are scored in.
type NavKey = (String, (i32, i32, i32), usize);

/// The units read and not yet scored: they are scored, counted into their
/// set and written a batch at a time, so that memory holds one batch of
/// units however long the rollout files are.
struct Batches<'a> {
    cfg: &'a EvalConfig,
    cap: u64,
    extra_cells: crate::nav::ExtraCells,
    /// Each floor plan's layout graph and walkable cells (`None`: no usable
    /// layout), loaded once.
    layouts: HashMap<String, Option<FloorPlanGrid>>,
    rows: Vec<UnitScore>,
    set_of_row: Vec<usize>,
    nav_jobs: Vec<NavJob>,
    /// Rows scored before this batch.
    done: usize,
    /// Rows scored `ok`, and the others by status (`no_layout` apart).
    ok: u64,
    skipped: BTreeMap<String, u64>,
    /// The units whose floor plan has no usable layout: rejected at the
    /// end, in the order of [`NavKey`].
    no_layout: Vec<NavKey>,
    /// `per_unit.parquet`, the same bytes as one write of every row.
    writer: OneGroupWriter,
}

fn parquet_err(e: parquet::errors::ParquetError) -> IoError {
    IoError::parquet(Path::new("per_unit.parquet"), e)
}

impl<'a> Batches<'a> {
    fn new(
        cfg: &'a EvalConfig,
        cap: u64,
        extra_cells: crate::nav::ExtraCells,
    ) -> Result<Self, IoError> {
        let schema = schema::per_unit();
        let props = crate::io::parquet::properties_of(&schema);
        // The columns wait in unnamed files under OUT/.state (which the
        // run's lock made).
        let spill = cfg.out.join(crate::io::outdir::STATE_DIR);
        std::fs::create_dir_all(&spill).map_err(|e| IoError::file(&spill, e))?;
        let writer = OneGroupWriter::try_new(schema, props, &spill).map_err(parquet_err)?;
        Ok(Batches {
            cfg,
            cap,
            extra_cells,
            layouts: HashMap::new(),
            rows: Vec::new(),
            set_of_row: Vec::new(),
            nav_jobs: Vec::new(),
            done: 0,
            ok: 0,
            skipped: BTreeMap::new(),
            no_layout: Vec::new(),
            writer,
        })
    }

    /// Units taken so far.
    fn units(&self) -> usize {
        self.done + self.rows.len()
    }

    /// Scores the batch's navigation units, grouped by (floor plan, target)
    /// so that each distance field is grown once for the batch, adds every
    /// row to its set and writes the rows.
    fn flush(
        &mut self,
        expert_cells: &HashMap<String, HashSet<(i32, i32)>>,
        sets: &mut [(String, SetAcc)],
    ) -> Result<(), IoError> {
        let mut jobs = std::mem::take(&mut self.nav_jobs);
        jobs.sort_by(|a, b| {
            (&a.floor_plan, a.target, a.row).cmp(&(&b.floor_plan, b.target, b.row))
        });
        let (cfg, cap) = (self.cfg, self.cap);
        let mut g = 0;
        while g < jobs.len() {
            let mut end = g;
            while end < jobs.len()
                && jobs[end].floor_plan == jobs[g].floor_plan
                && jobs[end].target == jobs[g].target
            {
                end += 1;
            }
            let fp = &jobs[g].floor_plan;
            let extra_cells = &self.extra_cells;
            let entry = self.layouts.entry(fp.clone()).or_insert_with(|| {
                match Layout::load(&cfg.layouts, fp, cap) {
                    Ok(l) => {
                        let extra = expert_cells.get(fp).into_iter().flatten().copied();
                        let grid = extra_cells.get(fp).into_iter().flatten().copied();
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
                    let mut field = DistanceField::new(layout, jobs[g].target);
                    for job in &jobs[g..end] {
                        let (o, visited) = replay_nav_unit(
                            job.start,
                            &job.actions,
                            job.subgoal == 0,
                            walk,
                            &mut field,
                            &job.goal,
                        );
                        let row = &mut self.rows[job.row];
                        score::fill_nav(row, job.expert_pl, &o);
                        if let Some(goal_pose) = &job.goal_pose {
                            score::fill_goal_error(row, &job.goal_pred, &visited, goal_pose);
                        }
                    }
                }
                None => {
                    for job in &jobs[g..end] {
                        self.rows[job.row].status = "no_layout".into();
                        sets[self.set_of_row[job.row]].1.rejected += 1;
                        self.no_layout
                            .push((fp.clone(), job.target, self.done + job.row));
                    }
                }
            }
            g = end;
        }
        for (row, set) in self.rows.iter().zip(&self.set_of_row) {
            sets[*set].1.add(row);
            match row.status.as_str() {
                "ok" => self.ok += 1,
                "no_layout" => {}
                s => *self.skipped.entry(s.to_string()).or_default() += 1,
            }
        }
        for rows in self.rows.chunks(WRITE_ROWS) {
            self.writer
                .write(&per_unit_batch(rows)?)
                .map_err(parquet_err)?;
        }
        self.done += self.rows.len();
        self.rows.clear();
        self.set_of_row.clear();
        Ok(())
    }
}

/// Counts a rejected input and says so on stderr.
fn reject(report: &mut RunReport, path: String, reason: &str, detail: String) {
    eprintln!("alfred-prep: left out {path}: {reason}: {detail}");
    *report.rejected.entry(reason.to_string()).or_default() += 1;
    report.errors.push(RejectedInput {
        path,
        reason: reason.into(),
        detail,
    });
}

/// Runs the stage.
pub fn run(cfg: &EvalConfig, ctx: &StageCtx) -> Result<EvalSummary, StageError> {
    run_in_batches(cfg, ctx, BATCH_ROWS)
}

/// Runs the stage, scoring `batch_rows` units at a time (the outputs do
/// not depend on it).
fn run_in_batches(
    cfg: &EvalConfig,
    ctx: &StageCtx,
    batch_rows: usize,
) -> Result<EvalSummary, StageError> {
    let start = Instant::now();
    let cap = cap_bytes(cfg.max_file_mb);
    let extra_cells = match &cfg.grid {
        Some(p) => crate::nav::read_grid(p, cap)?,
        None => Default::default(),
    };
    let mut index = index_episodes(&cfg.data, cap, ctx.jobs, ctx.progress)?;
    let mut report = RunReport::default();
    let mut batches = Batches::new(cfg, cap, extra_cells)?;
    let mut sets: Vec<(String, SetAcc)> = Vec::new();
    let scoring_start = Instant::now();
    for (name, file) in &cfg.rollouts {
        let set_idx = sets.len();
        sets.push((name.clone(), SetAcc::default()));
        // A regular file only: a FIFO, a device (`/dev/zero`) or a socket
        // could be read forever.
        let (mut f, _) = crate::alfred::source::open_regular(file, u64::MAX)
            .map_err(|e| IoError::file(file, std::io::Error::other(e.to_string())))?;
        let size = f.metadata().map_err(|e| IoError::file(file, e))?.len();
        // A leaderboard file is one JSON document; rollouts are lines, each
        // read on its own (capped: a huge or broken line costs only itself).
        if let Some(lb) = leaderboard_of(&mut f, size, cap).map_err(|e| IoError::file(file, e))? {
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
        let mut seen = UnitsSeen::new(index.len());
        for (i, line) in Lines::new(std::io::BufReader::new(f), cap).enumerate() {
            let line = line.map_err(|e| IoError::file(file, e))?;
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
            let (split, ep, number) = match index.episode(&r.task_id) {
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
            if !seen.insert(number, ep, &r) {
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
                        // that no episode is held until its batch is scored.
                        let (poses, last) = replay(ep);
                        let (start_t, _) = subgoal_spans(ep)[k];
                        batches.nav_jobs.push(NavJob {
                            row: batches.rows.len(),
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
            batches.rows.push(row);
            batches.set_of_row.push(set_idx);
            if batches.rows.len() >= batch_rows {
                batches.flush(&index.expert_cells, &mut sets)?;
            }
        }
    }
    batches.flush(&index.expert_cells, &mut sets)?;
    let scoring_seconds = scoring_start.elapsed().as_secs_f64();
    let units = batches.units();
    report.written = batches.ok;
    report.skipped = std::mem::take(&mut batches.skipped);
    // The units without a layout, in the order they were scored in had
    // every unit been sorted at once.
    let mut no_layout = std::mem::take(&mut batches.no_layout);
    no_layout.sort();
    let layouts = cfg.layouts.display();
    for (fp, _, _) in no_layout {
        let detail = format!("no usable layout for {fp} in {layouts}");
        reject(&mut report, layouts.to_string(), "no_layout", detail);
    }
    let per_unit = batches.writer.into_inner().map_err(parquet_err)?;

    // Outputs: all four files are written into the staging folder, then
    // renamed into OUT.
    std::fs::create_dir_all(&cfg.out).map_err(|e| IoError::file(&cfg.out, e))?;
    let staging = Staging::new(&cfg.out, "eval")?;
    let mut files: Vec<(&str, Vec<u8>)> = Vec::new();
    files.push(("per_unit.parquet", per_unit));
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
                units as u64
            } else {
                0
            },
            sha256: crate::io::parquet::sha256_hex(bytes),
        });
    }
    staging.commit_files(&files.iter().map(|(n, _)| *n).collect::<Vec<_>>())?;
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
        units,
        outputs,
        seconds,
        scoring_seconds,
    })
}

/// The rows as one `per_unit` batch.
pub fn per_unit_batch(rows: &[UnitScore]) -> Result<RecordBatch, IoError> {
    schema::batch("per_unit", schema::per_unit(), UnitScore::columns(rows))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_unit_is_seen_once_per_file_whatever_its_mode() {
        use crate::alfred::traj::Annotation;
        // Three annotations of 70 subgoals (the bits span several words)
        // and of 3 subgoals (one word: 15 bits).
        let episode = |subgoals: usize| {
            let mut ep = crate::scene::state::tests::episode(&[]);
            ep.subgoals = vec![ep.subgoals[0].clone(); subgoals];
            ep.annotations = vec![
                Annotation {
                    high_descs: vec![],
                    task_desc: String::new(),
                };
                3
            ];
            ep
        };
        let unit = |task: &str, repeat_idx, mode, subgoal_idx| Rollout {
            task_id: task.into(),
            repeat_idx,
            mode,
            subgoal_idx,
            ..Rollout::default()
        };
        for subgoals in [70, 3] {
            let ep = episode(subgoals);
            let mut units = vec![];
            for task in ["t", "u"] {
                for repeat_idx in 0..3 {
                    units.push(unit(task, repeat_idx, Mode::TeacherForced, None));
                    units.push(unit(task, repeat_idx, Mode::Goal, None));
                    // Modes that do not read `subgoal_idx` still tell a unit
                    // apart by it.
                    units.push(unit(task, repeat_idx, Mode::TeacherForced, Some(4)));
                    units.push(unit(task, repeat_idx, Mode::Goal, Some(69)));
                    for k in [0, 1, 2, 63, 64, 69] {
                        if k < subgoals {
                            units.push(unit(task, repeat_idx, Mode::Subgoal, Some(k)));
                        }
                    }
                }
            }
            let number = |r: &Rollout| usize::from(r.task_id == "u");
            let mut seen = UnitsSeen::new(2);
            for r in &units {
                assert!(seen.insert(number(r), &ep, r), "{r:?} is new");
            }
            for r in &units {
                assert!(!seen.insert(number(r), &ep, r), "{r:?} was given before");
            }
            // The same keys as a set of every field would keep.
            let keys: HashSet<_> = units
                .iter()
                .map(|r| (&r.task_id, r.repeat_idx, r.mode, r.subgoal_idx))
                .collect();
            assert_eq!(keys.len(), units.len());
            assert_eq!(seen.other.len(), 12);
            // Each episode's bits in one place.
            assert_eq!(seen.large.len(), if subgoals == 70 { 2 } else { 0 });
            if subgoals == 3 {
                assert_eq!(seen.small.iter().map(|w| w.count_ones()).sum::<u32>(), 30);
            }
        }
    }

    fn lines(text: &[u8], cap: u64) -> Vec<Line> {
        Lines::new(text, cap).map(Result::unwrap).collect()
    }

    #[test]
    fn lines_are_capped_and_checked_one_at_a_time() {
        let got = lines(b"ab\n\ncdefgh\n\xff\nlast", 4);
        assert_eq!(got[0], Ok("ab".into()));
        assert_eq!(got[1], Ok(String::new()));
        assert_eq!(got[2].as_ref().unwrap_err().0, "too_large");
        assert_eq!(got[3].as_ref().unwrap_err().0, "invalid_utf8");
        assert_eq!(got[4], Ok("last".into()));
        assert_eq!(got.len(), 5);
        assert_eq!(lines(b"a\n", 4), vec![Ok("a".to_string())]);
        assert!(lines(b"", 4).is_empty());
    }

    fn leaderboard(text: &str) -> Option<Leaderboard> {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("f");
        std::fs::write(&p, text).unwrap();
        let mut f = std::fs::File::open(&p).unwrap();
        let lb = leaderboard_of(&mut f, text.len() as u64, 1 << 20).unwrap();
        // The file is rewound for the lines.
        let mut rest = String::new();
        std::io::Read::read_to_string(&mut f, &mut rest).unwrap();
        assert_eq!(rest, text);
        lb
    }

    #[test]
    fn a_leaderboard_is_one_document_on_one_line_or_many() {
        let one = r#"{"tests_seen": [{"trial_a": [{"action": "MoveAhead"}]}], "tests_unseen": []}"#;
        let lb = leaderboard(one).unwrap();
        assert_eq!(lb.entries.len(), 1);
        let pretty =
            serde_json::to_string_pretty(&serde_json::from_str::<serde_json::Value>(one).unwrap())
                .unwrap();
        assert_eq!(leaderboard(&pretty).unwrap().entries, lb.entries);
        assert_eq!(
            leaderboard(&format!("\n{one}\n\n")).unwrap().entries,
            lb.entries
        );
        // Lines, not one document.
        let record = r#"{"task_id": "trial_a", "repeat_idx": 0, "mode": "goal", "actions": []}"#;
        assert!(leaderboard(&format!("{record}\n{record}\n")).is_none());
        assert!(leaderboard(&format!("{one}\n{record}\n")).is_none());
        assert!(leaderboard(&format!("{{broken\n{record}\n")).is_none());
        assert!(leaderboard("").is_none());
    }

    /// The fixture's expert and truncated rollouts, scored a few units at a
    /// time and all at once: the same files.
    #[test]
    fn batches_do_not_change_the_outputs() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures");
        let data = root.join("alfred");
        let d = tempfile::tempdir().unwrap();
        let mut rollouts = Vec::new();
        // Each navigation subgoal as the expert walked it and without its
        // last `cut` actions, and each episode teacher forced.
        for (name, cut) in [("expert", 0), ("t3", 3)] {
            let mut text = String::new();
            for r in crate::alfred::source::list_episodes(&data, None)
                .unwrap()
                .iter()
            {
                let Ok(crate::alfred::traj::Parsed::Episode(ep)) =
                    crate::alfred::source::read_episode(&r, 1 << 26)
                else {
                    continue;
                };
                let all: Vec<_> = ep.low.iter().map(|a| a.action).collect();
                for repeat_idx in 0..ep.annotations.len() {
                    let mut units = vec![Rollout {
                        task_id: ep.task_id.clone(),
                        repeat_idx,
                        mode: Mode::TeacherForced,
                        actions: all.clone(),
                        ..Rollout::default()
                    }];
                    for (k, (s, e)) in subgoal_spans(&ep).into_iter().enumerate() {
                        units.push(Rollout {
                            task_id: ep.task_id.clone(),
                            repeat_idx,
                            mode: Mode::Subgoal,
                            subgoal_idx: Some(k),
                            actions: all[s..e.saturating_sub(cut).max(s)].to_vec(),
                            ..Rollout::default()
                        });
                    }
                    for u in units {
                        text.push_str(&crate::eval::rollout::to_line(&u));
                        text.push('\n');
                    }
                }
            }
            let p = d.path().join(format!("{name}.jsonl"));
            std::fs::write(&p, text).unwrap();
            rollouts.push((name.to_string(), p));
        }
        let ctx = StageCtx::new(Some(1), false);
        // Two floor plans without their layouts: their units are rejected,
        // in the order of one sort of every unit.
        let partial = d.path().join("layouts");
        std::fs::create_dir(&partial).unwrap();
        for f in std::fs::read_dir(root.join("layouts")).unwrap() {
            let f = f.unwrap().path();
            let name = f.file_name().unwrap().to_string_lossy().to_string();
            if name.starts_with("FloorPlan8-") {
                std::fs::copy(&f, partial.join(name)).unwrap();
            }
        }
        let outputs = |batch: usize, layouts: &Path| {
            let cfg = EvalConfig {
                data: data.clone(),
                layouts: layouts.to_path_buf(),
                rollouts: rollouts.clone(),
                grid: None,
                max_file_mb: 64,
                out: d.path().join(format!("out{batch}")),
            };
            let s = run_in_batches(&cfg, &ctx, batch).unwrap();
            assert!(s.units > 20, "{} units", s.units);
            let files = [
                "per_unit.parquet",
                "metrics.json",
                "metrics.md",
                "metrics.png",
            ]
            .map(|f| std::fs::read(cfg.out.join(f)).unwrap());
            (files, serde_json::to_string(&s.report.errors).unwrap())
        };
        for layouts in [root.join("layouts"), partial] {
            let whole = outputs(usize::MAX, &layouts);
            for batch in [1, 3, 7] {
                assert!(outputs(batch, &layouts) == whole, "batches of {batch}");
            }
            if layouts.ends_with("layouts") && layouts.starts_with(d.path()) {
                assert!(whole.1.contains("no_layout"), "{}", whole.1);
            }
        }
    }
}
