//! The `navigate` stage: closed-loop navigation on the proxy world,
//! subgoal by subgoal (contract §5, "Closed loop"). Every navigation
//! subgoal of every (episode, annotation) is a unit: the agent starts at
//! the expert's pose at the subgoal's first step, in the scene of that
//! step; at each step it sees the eight-view panorama's spatial tokens
//! (as the `examples` table holds them), picks an action, and the action is
//! applied on the walkable grid by the rules `eval` replays
//! ([`crate::nav::Walker`]). The units are written as one JSON Lines
//! rollout file that `eval` scores unchanged.
//!
//! The policy is a built-in one ([`crate::nav::policy`]) or an external
//! agent speaking JSON Lines over its stdin and stdout, one process per
//! worker thread (`schemas/agent.schema.json`).

use std::collections::{HashMap, HashSet, VecDeque};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::{json, Value};

use crate::alfred::traj::{Episode, GridGoal};
use crate::detect::{Detector, DetectorKind};
use crate::eval::rollout::{to_line, Mode, Rollout, STOP};
use crate::geometry::{view_camera, wrap_deg, Action, Pose, VIEWS};
use crate::io::{AtomicFile, IoError};
use crate::labels::tokens::{token, Token};
use crate::nav::policy::{Policy, Rng, Truth};
use crate::nav::{walkable, DistanceField, NavOutcome, Walker};
use crate::pipeline::driver::{with_scene, Read, Source};
use crate::pipeline::index::index_episodes;
use crate::pipeline::report::RunReport;
use crate::pipeline::stage::{by_name, MergeBy, Outcome, Stage, StageConfig, StageCtx};
use crate::pipeline::StageError;
use crate::render::{Frame, Renderer, RendererKind};
use crate::replay::{goal_angle, goal_poses, replay, subgoal_spans};
use crate::scene::sizes::SizeTable;
use crate::scene::state::EpisodeScene;
use crate::scene::{FloorPlans, Scene};

/// Who acts.
#[derive(Debug, Clone, PartialEq)]
pub enum Actor {
    /// A built-in policy.
    Builtin(Policy),
    /// An external agent: the command line, run by `sh -c`.
    Agent(String),
}

impl std::fmt::Display for Actor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Actor::Builtin(p) => write!(f, "{p}"),
            Actor::Agent(cmd) => write!(f, "agent: {cmd}"),
        }
    }
}

/// A validated `navigate` configuration.
#[derive(Debug, Clone, serde::Serialize)]
pub struct NavigateConfig {
    /// The episodes whose navigation subgoals are the units.
    #[serde(flatten)]
    pub source: Source,
    /// ALFRED layouts folder.
    pub layouts: PathBuf,
    /// Output JSON Lines file (a shard writes a shard-suffixed one beside it).
    #[serde(skip)]
    pub out: PathBuf,
    /// The policy or agent.
    #[serde(serialize_with = "by_name")]
    pub actor: Actor,
    /// Seconds an agent may take for one reply.
    pub agent_timeout_s: f64,
    /// Send the true goal to the agent with every observation.
    pub reveal_goal: bool,
    /// The renderer of the panoramas the agent sees.
    pub renderer: RendererKind,
    /// The detector.
    pub detector: DetectorKind,
    /// The size table's source line (the committed table's unless `sizes`).
    pub size_table: String,
    /// The size table file (`None`: the committed one).
    pub sizes: Option<PathBuf>,
    /// The scene atlas drawn with.
    pub atlas: crate::scene::atlas::AtlasChoice,
    /// The committed atlas's digest, when it is the one drawn with.
    pub atlas_digest: Option<String>,
    /// Extra walkable cells: JSON `{"FloorPlan8": [[gx, gz], ...]}`.
    pub grid: Option<PathBuf>,
    /// Files the agent's command line names (its script): inputs, so an
    /// edited agent reruns the stage.
    #[serde(skip)]
    pub agent_files: Vec<PathBuf>,
}

impl NavigateConfig {
    /// The files an agent command line names (tokens that are files).
    pub fn files_of(cmd: &str) -> Vec<PathBuf> {
        cmd.split_whitespace()
            .map(PathBuf::from)
            .filter(|p| p.is_file())
            .collect()
    }
}

impl StageConfig for NavigateConfig {
    const COMMAND: &'static str = "navigate";
    const SHARDABLE: bool = true;
    const MERGE_BY: MergeBy = MergeBy::Concatenate;
    const ONE_FILE: bool = true;
    const OUTPUTS: &'static [(&'static str, &'static str)] = &[(
        "",
        "JSON Lines rollouts of the closed loop: score with eval",
    )];

    fn inputs(&self) -> Vec<(&'static str, &Path)> {
        let mut v = vec![
            ("--data", self.source.data.as_path()),
            ("--layouts", self.layouts.as_path()),
        ];
        v.extend(self.sizes.as_deref().map(|p| ("--sizes", p)));
        v.extend(self.atlas.file().map(|p| ("--atlas", p)));
        v.extend(self.grid.as_deref().map(|p| ("--grid", p)));
        v.extend(self.agent_files.iter().map(|p| ("--agent", p.as_path())));
        v
    }
    fn out(&self) -> &Path {
        &self.out
    }
    fn run(&self, ctx: &StageCtx) -> anyhow::Result<Outcome> {
        let s = run(self, ctx)?;
        let file = self.out_file(ctx.shard);
        let summary = format!(
            "navigate ({}): {} units, {} successes ({:.1}%), {} steps ({:.0} steps/s) from {} episodes to {}",
            self.actor,
            s.units,
            s.successes,
            100.0 * s.successes as f64 / s.units.max(1) as f64,
            s.steps,
            s.steps as f64 / s.seconds.max(1e-9),
            s.report.written,
            file.display()
        );
        Ok(Outcome {
            entry: json!({"units": s.units, "successes": s.successes, "steps": s.steps,
                          "counts": s.report.to_json()}),
            outputs: vec![(file, None)],
            ..Outcome::of_report(&s.report, summary)
        })
    }
}

/// What a run did.
#[derive(Debug)]
pub struct NavigateSummary {
    /// Episodes read, written, rejected.
    pub report: RunReport,
    /// Units walked.
    pub units: usize,
    /// Units that succeeded.
    pub successes: usize,
    /// Agent steps (actions chosen, `<<stop>>` included).
    pub steps: u64,
    /// Wall time.
    pub seconds: f64,
}

/// Why the closed loop stopped: the agent failed the protocol.
#[derive(Debug, thiserror::Error)]
#[error("the agent {what} in unit {unit}{}{}", line.as_ref().map(|l| format!("\n  its line: {l}")).unwrap_or_default(), if stderr.is_empty() { String::new() } else { format!("\n  its last stderr lines:\n{stderr}") })]
pub struct AgentError {
    /// The unit (`split/task_id repeat R subgoal K, step T`).
    pub unit: String,
    /// What went wrong.
    pub what: String,
    /// The line it wrote, when that was the problem.
    pub line: Option<String>,
    /// Its last lines on stderr.
    pub stderr: String,
}

/// An agent's reply to an observation.
#[derive(Debug, serde::Deserialize)]
struct Reply {
    action: String,
    #[serde(default)]
    goal_pred: Option<[f64; 2]>,
}

/// Lines of stderr kept for the message when an agent fails.
const STDERR_LINES: usize = 20;

/// One running agent process.
struct AgentProcess {
    child: Child,
    stdin: ChildStdin,
    replies: Receiver<std::io::Result<String>>,
    stderr: Arc<Mutex<VecDeque<String>>>,
}

impl AgentProcess {
    fn spawn(cmd: &str, cap: u64) -> std::io::Result<AgentProcess> {
        let mut child = Command::new("sh")
            .args(["-c", cmd])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()?;
        let stdin = child.stdin.take().expect("piped stdin");
        let stdout = child.stdout.take().expect("piped stdout");
        let err = child.stderr.take().expect("piped stderr");
        let (tx, replies) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut r = BufReader::new(stdout);
            loop {
                let mut line = Vec::new();
                // A line longer than the cap is an error, not a buffer.
                match std::io::Read::take(&mut r, cap + 1).read_until(b'\n', &mut line) {
                    Ok(0) => break,
                    Ok(_) if line.len() as u64 > cap => {
                        let _ = tx.send(Err(std::io::Error::other(format!(
                            "a reply longer than the {cap}-byte cap (--max-file-mb)"
                        ))));
                        break;
                    }
                    Ok(_) => {
                        let text = String::from_utf8_lossy(&line).trim_end().to_string();
                        if tx.send(Ok(text)).is_err() {
                            break;
                        }
                    }
                    Err(e) => {
                        let _ = tx.send(Err(e));
                        break;
                    }
                }
            }
        });
        let stderr = Arc::new(Mutex::new(VecDeque::new()));
        let tail = Arc::clone(&stderr);
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                let mut t = tail.lock().expect("stderr lock");
                if t.len() == STDERR_LINES {
                    t.pop_front();
                }
                t.push_back(line);
            }
        });
        Ok(AgentProcess {
            child,
            stdin,
            replies,
            stderr,
        })
    }

    fn stderr_tail(&self) -> String {
        // Give the reader a moment to collect what a dying agent said.
        std::thread::sleep(Duration::from_millis(50));
        let t = self.stderr.lock().expect("stderr lock");
        t.iter()
            .map(|l| format!("    {l}"))
            .collect::<Vec<_>>()
            .join("\n")
    }

    fn exited(&mut self) -> String {
        // Its stdout closed: give the process a moment to be reaped.
        for _ in 0..100 {
            if let Ok(Some(status)) = self.child.try_wait() {
                return format!("exited ({status})");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        "closed its stdout".into()
    }

    fn send(&mut self, msg: &Value) -> Result<(), String> {
        let mut line = serde_json::to_string(msg).expect("JSON serialises");
        line.push('\n');
        self.stdin
            .write_all(line.as_bytes())
            .and_then(|_| self.stdin.flush())
            .map_err(|_| self.exited())
    }

    fn receive(&mut self, timeout: Duration) -> Result<String, String> {
        match self.replies.recv_timeout(timeout) {
            Ok(Ok(line)) => Ok(line),
            Ok(Err(e)) => Err(format!("could not be read: {e}")),
            Err(RecvTimeoutError::Timeout) => Err(format!(
                "did not answer within {:.1} s (--agent-timeout)",
                timeout.as_secs_f64()
            )),
            Err(RecvTimeoutError::Disconnected) => Err(self.exited()),
        }
    }
}

impl Drop for AgentProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Agents idle between units; a worker takes one (or starts one) per
/// episode, so there are at most as many as worker threads.
struct AgentPool {
    cmd: String,
    cap: u64,
    idle: Mutex<Vec<AgentProcess>>,
}

impl AgentPool {
    fn take(&self) -> std::io::Result<AgentProcess> {
        let idle = self.idle.lock().expect("pool lock").pop();
        match idle {
            Some(a) => Ok(a),
            None => AgentProcess::spawn(&self.cmd, self.cap),
        }
    }
    fn give_back(&self, a: AgentProcess) {
        self.idle.lock().expect("pool lock").push(a);
    }
}

/// One unit: its episode, annotation and subgoal.
struct Unit<'a> {
    split: &'a str,
    ep: &'a Episode,
    repeat_idx: usize,
    k: usize,
    start: Pose,
    /// The expert's pose at the subgoal's end (the goal angle's target).
    goal_pose: Pose,
    /// The planner's location (the success criterion's target).
    location: GridGoal,
}

impl Unit<'_> {
    fn name(&self, t: usize) -> String {
        format!(
            "{}/{} repeat {} subgoal {}, step {t}",
            self.split, self.ep.task_id, self.repeat_idx, self.k
        )
    }
}

/// The walkable cells of one floor plan, shared by its units.
type Grid = Arc<HashSet<(i32, i32)>>;

/// What an episode's worker needs beside the episode.
struct World<'a> {
    cfg: &'a NavigateConfig,
    renderer: Box<dyn Renderer>,
    detector: Box<dyn Detector>,
    sizes: SizeTable,
    atlas: Option<Arc<crate::scene::atlas::Atlas>>,
    plans: FloorPlans,
    grids: Mutex<HashMap<String, Grid>>,
    expert_cells: HashMap<String, HashSet<(i32, i32)>>,
    extra_cells: crate::nav::ExtraCells,
    agents: Option<AgentPool>,
    timeout: Duration,
}

impl World<'_> {
    fn walkable(&self, fp: &str, layout: &crate::alfred::layout::Layout) -> Grid {
        let mut grids = self.grids.lock().expect("grid lock");
        Arc::clone(grids.entry(fp.to_string()).or_insert_with(|| {
            let experts = self.expert_cells.get(fp).into_iter().flatten().copied();
            let extra = self.extra_cells.get(fp).into_iter().flatten().copied();
            Arc::new(walkable(layout, experts.chain(extra)))
        }))
    }

    /// The spatial tokens of the panorama at `pose`.
    fn tokens(&self, scene: &Scene, ep: &Episode, pose: &Pose, frame: &mut Frame) -> Vec<Token> {
        let mut out = Vec::new();
        for view in 0..VIEWS {
            let cam = view_camera(pose, ep.init_y, view);
            self.renderer.render_into(scene, &cam, false, frame);
            for d in self.detector.detect(scene, frame) {
                out.push(token(&d, view, pose.horizon));
            }
        }
        out
    }
}

/// The observation message of step `t`.
fn observe_message(
    t: usize,
    pose: &Pose,
    last: Option<(Action, bool)>,
    tokens: &[Token],
    goal: Option<&crate::replay::GoalAngle>,
) -> Value {
    let vocab = crate::scene::classes::vocabulary();
    let mut m = json!({
        "type": "observe",
        "t": t,
        "horizon": pose.horizon,
        "last_action": last.map(|(a, _)| a.name()),
        "last_action_ok": last.map(|(_, ok)| ok),
        "token_vec": tokens.iter().map(|k| k.vec.to_vec()).collect::<Vec<_>>(),
        "token_class_id": tokens.iter().map(|k| vocab.id(&k.class)).collect::<Vec<_>>(),
        "token_view": tokens.iter().map(|k| k.view).collect::<Vec<_>>(),
    });
    if let Some(g) = goal {
        m["goal"] = json!({"sin": g.sin, "cos": g.cos, "dist": g.dist});
    }
    m
}

/// The agent's choice from its reply line.
fn parse_reply(line: &str) -> Result<(Option<Action>, Option<[f64; 2]>), String> {
    let r: Reply = serde_json::from_str(line).map_err(|e| {
        format!(
            "wrote a line that is not a reply {{\"action\": ..., \"goal_pred\": [sin, cos]}} ({e})"
        )
    })?;
    if r.action == STOP {
        return Ok((None, r.goal_pred));
    }
    match Action::from_name(&r.action) {
        Some(a) => Ok((Some(a), r.goal_pred)),
        None => Err(format!(
            "answered with {:?}, which is not an ALFRED action or {STOP}",
            r.action
        )),
    }
}

/// Walks one unit; returns its rollout, its outcome and the steps taken.
fn walk_unit(
    world: &World,
    unit: &Unit,
    scene: &Scene,
    grid: &HashSet<(i32, i32)>,
    layout: &crate::alfred::layout::Layout,
    mut agent: Option<&mut AgentProcess>,
    frame: &mut Frame,
) -> Result<(Rollout, NavOutcome, u64), AgentError> {
    let cfg = world.cfg;
    let ann = &unit.ep.annotations[unit.repeat_idx];
    let fail = |a: &AgentProcess, t: usize, what: String, line: Option<String>| AgentError {
        unit: unit.name(t),
        what,
        line,
        stderr: a.stderr_tail(),
    };
    if let Some(a) = agent.as_deref_mut() {
        let start = json!({
            "type": "start",
            "split": unit.split,
            "task_id": unit.ep.task_id,
            "repeat_idx": unit.repeat_idx,
            "subgoal_idx": unit.k,
            "instruction": ann.high_descs.get(unit.k),
            "next_instruction": ann.high_descs.get(unit.k + 1),
            "task_desc": ann.task_desc,
        });
        a.send(&start).map_err(|w| fail(a, 0, w, None))?;
    }
    let builtin = match &cfg.actor {
        Actor::Builtin(p) => Some(*p),
        Actor::Agent(_) => None,
    };
    let unit_key = format!("{}|{}|{}", unit.ep.task_id, unit.repeat_idx, unit.k);
    let mut rng: Rng = builtin
        .map(|p| p.rng(&unit_key))
        .unwrap_or_else(|| Policy::Random { seed: 0 }.rng(&unit_key));
    let mut field = DistanceField::new(
        layout,
        (unit.location.gx, unit.location.gz, unit.location.dir),
    );
    let mut walker = Walker::new(unit.start, grid, unit.location);
    let mut actions = Vec::new();
    let mut goal_pred = Vec::new();
    let mut last: Option<(Action, bool)> = None;
    let mut steps = 0u64;
    let outcome = loop {
        let t = actions.len();
        let pose = walker.pose;
        let truth_angle = goal_angle(&pose, &unit.goal_pose);
        let (choice, pred) = match (builtin, agent.as_deref_mut()) {
            (Some(p), _) => {
                let truth = Truth {
                    rel_deg: truth_angle.rel_deg,
                    on_goal_cell: pose.gx == unit.goal_pose.gx && pose.gz == unit.goal_pose.gz,
                    heading_off_deg: wrap_deg((unit.goal_pose.rotation - pose.rotation) as f64),
                    horizon_off_deg: unit.goal_pose.horizon - pose.horizon,
                    last,
                };
                p.choose(&truth, &mut rng)
            }
            (None, Some(a)) => {
                let tokens = world.tokens(scene, unit.ep, &pose, frame);
                let goal = cfg.reveal_goal.then_some(&truth_angle);
                let msg = observe_message(t, &pose, last, &tokens, goal);
                a.send(&msg).map_err(|w| fail(a, t, w, None))?;
                let line = a.receive(world.timeout).map_err(|w| fail(a, t, w, None))?;
                parse_reply(&line).map_err(|w| fail(a, t, w, Some(line.clone())))?
            }
            (None, None) => unreachable!("an agent run has an agent"),
        };
        steps += 1;
        goal_pred.push(pred);
        let Some(action) = choice else {
            break walker.stop(unit.k == 0, &mut field);
        };
        actions.push(action);
        let step = walker.act(action, &mut field);
        last = Some((action, step.ok));
        if let Some(end) = step.end {
            break end;
        }
    };
    if let Some(a) = agent {
        a.send(&json!({"type": "end", "success": outcome.success}))
            .map_err(|w| fail(a, actions.len(), w, None))?;
    }
    let rollout = Rollout {
        task_id: unit.ep.task_id.clone(),
        repeat_idx: unit.repeat_idx,
        mode: Mode::Subgoal,
        subgoal_idx: Some(unit.k),
        actions,
        goal_pred,
        ..Rollout::default()
    };
    Ok((rollout, outcome, steps))
}

/// What a worker made of one episode: its lines, units, successes, steps.
type Work = Result<Option<(String, usize, usize, u64)>, AgentError>;

fn work(r: &crate::alfred::source::EpisodeRef, world: &World) -> Read<Work> {
    with_scene(
        r,
        &world.cfg.source,
        &world.plans,
        &world.sizes,
        world.atlas.as_deref(),
        || Ok(None),
        |ep, layout, initial| walk_episode(r, world, ep, layout, initial),
    )
}

/// Every unit of one episode: its rollout lines, units, successes, steps.
fn walk_episode(
    r: &crate::alfred::source::EpisodeRef,
    world: &World,
    ep: &Episode,
    layout: &crate::alfred::layout::Layout,
    initial: Scene,
) -> Work {
    let grid = world.walkable(&ep.floor_plan, layout);
    let (poses, last) = replay(ep);
    let goals = goal_poses(ep, &poses, last);
    let spans = subgoal_spans(ep);
    // The scene of each navigation subgoal's first step (the walk only
    // moves forward, so all are taken first).
    let mut walk = EpisodeScene::new(ep, initial, &poses, &world.sizes);
    let mut scenes: Vec<(usize, Scene)> = Vec::new();
    for (k, sub) in ep.subgoals.iter().enumerate() {
        if sub.is_nav() && sub.discrete_action != "NoOp" && sub.location.is_some() {
            scenes.push((k, walk.at(spans[k].0).scene().clone()));
        }
    }
    let mut agent = match &world.agents {
        Some(pool) => match pool.take() {
            Ok(a) => Some(a),
            Err(e) => {
                return Err(AgentError {
                    unit: format!("{}/{}", r.split, ep.task_id),
                    what: format!("could not be started: {e}"),
                    line: None,
                    stderr: String::new(),
                })
            }
        },
        None => None,
    };
    let mut frame = Frame::empty(false);
    let (mut text, mut units, mut successes, mut steps) = (String::new(), 0, 0, 0u64);
    for repeat_idx in 0..ep.annotations.len() {
        for (k, scene) in &scenes {
            let k = *k;
            if ep.annotations[repeat_idx].high_descs.len() <= k {
                continue; // eval drops a unit without its instruction
            }
            let unit = Unit {
                split: &r.split,
                ep,
                repeat_idx,
                k,
                start: poses.get(spans[k].0).copied().unwrap_or(last),
                goal_pose: goals[k],
                location: ep.subgoals[k].location.expect("navigation units have one"),
            };
            match walk_unit(
                world,
                &unit,
                scene,
                &grid,
                layout,
                agent.as_mut(),
                &mut frame,
            ) {
                Ok((rollout, outcome, n)) => {
                    text.push_str(&to_line(&rollout));
                    text.push('\n');
                    units += 1;
                    successes += usize::from(outcome.success);
                    steps += n;
                }
                Err(e) => return Err(e),
            }
        }
    }
    if let (Some(pool), Some(a)) = (&world.agents, agent) {
        pool.give_back(a);
    }
    Ok(Some((text, units, successes, steps)))
}

/// Runs the stage.
pub fn run(cfg: &NavigateConfig, ctx: &StageCtx) -> Result<NavigateSummary, StageError> {
    let start = Instant::now();
    let cap = cfg.source.cap();
    let extra_cells = match &cfg.grid {
        Some(p) => crate::nav::read_grid(p, cap)?,
        None => Default::default(),
    };
    // The walkable grid adds every cell an expert of the floor plan stands
    // on anywhere in the tree, whatever splits are walked.
    let index = index_episodes(&cfg.source.data, cap, ctx.jobs, ctx.progress)?;
    let world = World {
        cfg,
        renderer: cfg.renderer.build(),
        detector: cfg.detector.build(),
        sizes: SizeTable::load(cfg.sizes.as_deref(), cap)?,
        atlas: cfg.atlas.load(cap)?,
        plans: FloorPlans::new(&cfg.layouts, cap),
        grids: Mutex::new(HashMap::new()),
        expert_cells: index.expert_cells,
        extra_cells,
        agents: match &cfg.actor {
            Actor::Agent(cmd) => Some(AgentPool {
                cmd: cmd.clone(),
                cap,
                idle: Mutex::new(Vec::new()),
            }),
            Actor::Builtin(_) => None,
        },
        timeout: Duration::from_secs_f64(cfg.agent_timeout_s),
    };
    drop(index.episodes);
    let episodes = cfg.source.episodes("navigate");
    let mut report = RunReport::default();
    let (mut units, mut successes, mut steps) = (0, 0, 0u64);
    // Written as the episodes come, into a file that appears whole (and
    // not at all when an agent fails).
    let path = cfg.out_file(ctx.shard);
    let mut out = AtomicFile::create(&path, ctx.tmp_dir.as_deref())?;
    let mut failure: Option<AgentError> = None;
    episodes.drive(
        &episodes.list()?,
        ctx,
        &mut report,
        |r| work(r, &world),
        |c, report| {
            match c.work {
                Some(Ok(Some((t, u, s, n)))) => {
                    out.write_all(t.as_bytes())
                        .map_err(|e| IoError::file(&path, e))?;
                    units += u;
                    successes += s;
                    steps += n;
                    report.written += 1;
                }
                Some(Err(e)) if failure.is_none() => failure = Some(e),
                _ => {}
            }
            Ok(())
        },
    )?;
    if let Some(e) = failure {
        return Err(StageError::Other(Box::new(e)));
    }
    out.commit()?;
    Ok(NavigateSummary {
        report,
        units,
        successes,
        steps,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// The JSON Schema of the agent protocol (`schemas/agent.schema.json`):
/// the three messages to the agent and its reply.
pub fn agent_schema() -> Value {
    let actions: Vec<&str> = [
        Action::MoveAhead,
        Action::RotateLeft,
        Action::RotateRight,
        Action::LookUp,
        Action::LookDown,
    ]
    .iter()
    .map(|a| a.name())
    .chain([STOP])
    .collect();
    let nullable_string = json!({"type": ["string", "null"]});
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "alfred-prep/agent.schema.json",
        "title": "alfred-prep navigate: the external agent protocol (one JSON object per line)",
        "description": "alfred-prep writes start, observe and end messages to the agent's stdin; the agent answers every observe (and only those) with one reply line on stdout. An agent that exits, does not answer within --agent-timeout, or writes a line that is not a reply ends the run with exit 1. Any other ALFRED action name is accepted and counts as a failed action (interactions fail during navigation).",
        "$defs": {
            "start": {
                "type": "object",
                "description": "to the agent at the start of a unit (no reply)",
                "required": ["type", "split", "task_id", "repeat_idx", "subgoal_idx", "instruction", "next_instruction", "task_desc"],
                "properties": {
                    "type": {"const": "start"},
                    "split": {"type": "string"},
                    "task_id": {"type": "string"},
                    "repeat_idx": {"type": "integer", "minimum": 0},
                    "subgoal_idx": {"type": "integer", "minimum": 0},
                    "instruction": {"type": "string", "description": "L_k, this subgoal's instruction"},
                    "next_instruction": nullable_string.clone(),
                    "task_desc": {"type": "string"}
                }
            },
            "observe": {
                "type": "object",
                "description": "to the agent at every step t: the panorama at its pose as spatial tokens, exactly as the examples table holds them",
                "required": ["type", "t", "horizon", "last_action", "last_action_ok", "token_vec", "token_class_id", "token_view"],
                "properties": {
                    "type": {"const": "observe"},
                    "t": {"type": "integer", "minimum": 0},
                    "horizon": {"type": "integer"},
                    "last_action": nullable_string,
                    "last_action_ok": {"type": ["boolean", "null"]},
                    "token_vec": {"type": "array", "items": {"type": "array", "items": {"type": "number"}, "minItems": 5, "maxItems": 5},
                        "description": "[sin theta, cos theta, sin phi, w, h] per token"},
                    "token_class_id": {"type": "array", "items": {"type": "integer"}, "description": "ids in src/scene/classes.json (position + 1; 0 = outside it)"},
                    "token_view": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 7}},
                    "goal": {"type": "object", "description": "only with --reveal-goal: the true goal angle and distance",
                        "required": ["sin", "cos", "dist"],
                        "properties": {"sin": {"type": "number"}, "cos": {"type": "number"}, "dist": {"type": "number"}}}
                }
            },
            "end": {
                "type": "object",
                "description": "to the agent at the end of a unit (no reply)",
                "required": ["type", "success"],
                "properties": {"type": {"const": "end"}, "success": {"type": "boolean"}}
            },
            "reply": {
                "type": "object",
                "description": "the agent's answer to one observe",
                "required": ["action"],
                "properties": {
                    "action": {"type": "string", "examples": actions},
                    "goal_pred": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2,
                        "description": "the agent's [sin, cos] of the goal angle for this observation; eval reports its error"}
                }
            }
        },
        "oneOf": [
            {"$ref": "#/$defs/start"},
            {"$ref": "#/$defs/observe"},
            {"$ref": "#/$defs/end"},
            {"$ref": "#/$defs/reply"}
        ]
    })
}
