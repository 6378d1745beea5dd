//! `show`: the eight views of one step side by side with their boxes,
//! class labels and the goal direction — the picture a person checks first.

use std::path::{Path, PathBuf};

use image::{Rgb, RgbImage};

use crate::alfred::source::{list_episodes, read_episode_full};
use crate::alfred::traj::{Episode, Parsed};
use crate::detect::oracle::OracleDetector;
use crate::detect::Detector;
use crate::geometry::{focal_px, wrap_deg};
use crate::geometry::{view_camera, VIEWS};
use crate::io::draw::{outline, png_bytes, rect, text, text_width};
use crate::io::write_atomic_in;
use crate::pipeline::stage::{Outcome, StageConfig, StageCtx};
use crate::pipeline::StageError;
use crate::render::proxy::{class_color, ProxyRenderer};
use crate::render::{Renderer, SIZE};
use crate::replay::{goal_angle, goal_poses, replay};
use crate::scene::sizes::SizeTable;
use crate::scene::state::EpisodeScene;
use crate::scene::{assemble, FloorPlans};

/// A validated `show` configuration.
#[derive(serde::Serialize)]
pub struct ShowConfig {
    /// json_2.1.0 root.
    pub data: PathBuf,
    /// Layouts folder.
    pub layouts: PathBuf,
    /// The episode.
    pub task_id: String,
    /// The step.
    pub t: usize,
    /// Largest episode file read, in MB.
    pub max_file_mb: u64,
    /// Output PNG.
    #[serde(skip)]
    pub out: PathBuf,
    /// The size table's source line (the committed table's).
    pub size_table: String,
    /// The scene atlas drawn with.
    pub atlas: crate::scene::atlas::AtlasChoice,
    /// The committed atlas's digest, when it is the one drawn with.
    pub atlas_digest: Option<String>,
}

impl StageConfig for ShowConfig {
    const COMMAND: &'static str = "show";
    const SHARDABLE: bool = false;
    const ONE_FILE: bool = true;
    const OUTPUTS: &'static [(&'static str, &'static str)] =
        &[("", "the eight views of one step, boxes and goal arrow")];

    fn inputs(&self) -> Vec<(&'static str, &Path)> {
        let mut v = vec![
            ("--data", self.data.as_path()),
            ("--layouts", self.layouts.as_path()),
        ];
        v.extend(self.atlas.file().map(|p| ("--atlas", p)));
        v
    }
    fn out(&self) -> &Path {
        &self.out
    }
    fn run(&self, ctx: &StageCtx) -> anyhow::Result<Outcome> {
        run(self, ctx)?;
        Ok(Outcome {
            exit_code: crate::pipeline::report::EXIT_OK,
            counts: [1, 1, 0],
            summary: format!("show: wrote {}", self.out.display()),
            entry: serde_json::Value::Null,
            outputs: vec![(self.out.clone(), None)],
        })
    }
}

/// Errors of `show` beyond the stage's.
#[derive(Debug, thiserror::Error)]
pub enum ShowError {
    /// Listing or writing failed.
    #[error(transparent)]
    Stage(#[from] StageError),
    /// No episode of the data has that task_id.
    #[error("no episode with a plan and task_id {task_id} under {}", data.display())]
    NoEpisode {
        /// The task_id asked for.
        task_id: String,
        /// The data root searched.
        data: PathBuf,
    },
    /// The step is beyond the episode.
    #[error("t = {t} but episode {task_id} has {steps} steps")]
    NoStep {
        /// The step asked for.
        t: usize,
        /// The episode.
        task_id: String,
        /// Its steps.
        steps: usize,
    },
    /// The episode's floor plan cannot be loaded.
    #[error(transparent)]
    Layout(#[from] crate::alfred::layout::LayoutError),
    /// The episode has no proxy scene.
    #[error(transparent)]
    Scene(#[from] crate::scene::SceneError),
}

fn find(cfg: &ShowConfig) -> Result<Episode, ShowError> {
    let refs = list_episodes(&cfg.data, None).map_err(StageError::from)?;
    // The trial folder is named after the task id; fall back to reading all.
    let by_name = refs.iter().filter(|r| r.trial == cfg.task_id);
    for r in by_name.chain(refs.iter().filter(|r| r.trial != cfg.task_id)) {
        if let Ok(Parsed::Episode(ep)) =
            read_episode_full(&r, crate::alfred::source::cap_bytes(cfg.max_file_mb))
        {
            if ep.task_id == cfg.task_id {
                return Ok(*ep);
            }
        }
    }
    Err(ShowError::NoEpisode {
        task_id: cfg.task_id.clone(),
        data: cfg.data.clone(),
    })
}

/// Draws the picture and returns PNG bytes (layout files read up to `cap`
/// bytes).
pub fn picture(
    ep: &Episode,
    t: usize,
    layouts: &std::path::Path,
    sizes: &SizeTable,
    atlas: Option<&crate::scene::atlas::Atlas>,
    cap: u64,
) -> Result<Vec<u8>, ShowError> {
    if t >= ep.low.len() {
        return Err(ShowError::NoStep {
            t,
            task_id: ep.task_id.clone(),
            steps: ep.low.len(),
        });
    }
    let plans = FloorPlans::new(layouts, cap);
    let fp = plans.get(&ep.floor_plan);
    let (layout, receptacles) = match fp.as_ref() {
        Ok(v) => v,
        Err(e) => return Err(e.clone().into()),
    };
    let initial = assemble(ep, receptacles, layout, sizes, atlas)?;
    let (poses, last) = replay(ep);
    let pose = poses[t];
    // The scene as the expert left it before step t.
    let mut walk = EpisodeScene::new(ep, initial, &poses, sizes);
    let state = walk.at(t);
    let scene = state.scene();
    let k = ep.low[t].high_idx;
    let sub = &ep.subgoals[k];
    let goal = sub
        .is_nav()
        .then(|| goal_angle(&pose, &goal_poses(ep, &poses, last)[k]));
    let (cols, header) = (4u32, 44u32);
    let s = SIZE as u32;
    let mut img = RgbImage::from_pixel(cols * s, header + 2 * (s + 16), Rgb([255, 255, 255]));
    let title = format!(
        "{} T={} {} POSE ({:.2}, {:.2}) ROT {} HOR {}",
        ep.task_id,
        t,
        sub.planner_action,
        pose.x(),
        pose.z(),
        pose.rotation,
        pose.horizon
    );
    text(&mut img, 6, 6, &title, 2, [0, 0, 0]);
    let goal_text = match goal {
        Some(g) => format!(
            "GOAL {:.0} DEG {} , {:.2} M",
            g.rel_deg.abs(),
            if g.rel_deg >= 0.0 { "RIGHT" } else { "LEFT" },
            g.dist
        ),
        None => "NOT A NAVIGATION STEP".to_string(),
    };
    text(&mut img, 6, 26, &goal_text, 2, [200, 30, 30]);
    for view in 0..VIEWS {
        let cam = view_camera(&pose, ep.init_y, view);
        let frame = ProxyRenderer.render(scene, &cam, true);
        let dets = OracleDetector.detect(scene, &frame);
        let ox = (view as u32 % cols) * s;
        let oy = header + (view as u32 / cols) * (s + 16);
        let rgb = frame.rgb.as_ref().expect("asked for rgb");
        for y in 0..s {
            for x in 0..s {
                let i = 3 * (y * s + x) as usize;
                img.put_pixel(ox + x, oy + y, Rgb([rgb[i], rgb[i + 1], rgb[i + 2]]));
            }
        }
        for d in &dets {
            let c = class_color(&d.class).map(|v| v / 2);
            let (x1, y1) = (ox as i64 + d.x1 as i64, oy as i64 + d.y1 as i64);
            outline(
                &mut img,
                x1,
                y1,
                ox as i64 + d.x2 as i64,
                oy as i64 + d.y2 as i64,
                1,
                c,
            );
            let label = d.class.to_uppercase();
            rect(
                &mut img,
                x1,
                y1,
                text_width(&label, 1) + 2,
                9,
                [255, 255, 255],
            );
            text(&mut img, x1 + 1, y1 + 1, &label, 1, c);
        }
        let label = format!("VIEW {} ({} DEG)", view, 45 * view as u32);
        text(
            &mut img,
            ox as i64 + 4,
            (oy + s + 4) as i64,
            &label,
            1,
            [0, 0, 0],
        );
        // The goal direction: a red line and arrow head where it falls inside this view.
        if let Some(g) = goal {
            let off = wrap_deg(g.rel_deg - 45.0 * view as f64);
            if off.abs() < 30.0 {
                let u = 150.0 + focal_px() * off.to_radians().tan();
                let x = ox as i64 + u.round() as i64;
                rect(&mut img, x - 1, oy as i64, 3, s as i64, [230, 20, 20]);
                for k in 0..8 {
                    rect(
                        &mut img,
                        x - k,
                        oy as i64 + 8 + k,
                        2 * k + 1,
                        1,
                        [230, 20, 20],
                    );
                }
            }
        }
    }
    Ok(png_bytes(&img))
}

/// Runs `show`.
pub fn run(cfg: &ShowConfig, ctx: &StageCtx) -> Result<(), ShowError> {
    let ep = find(cfg)?;
    let cap = crate::alfred::source::cap_bytes(cfg.max_file_mb);
    let atlas = cfg.atlas.load(cap).map_err(StageError::from)?;
    let png = picture(
        &ep,
        cfg.t,
        &cfg.layouts,
        &SizeTable::embedded(),
        atlas.as_deref(),
        cap,
    )?;
    write_atomic_in(&cfg.out, &png, ctx.tmp_dir.as_deref()).map_err(StageError::from)?;
    Ok(())
}
