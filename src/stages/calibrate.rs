//! The `calibrate` stage: fits the proxy's size table from one set of
//! splits and measures the proxy's fidelity on another.

use std::collections::{BTreeMap, HashSet};
use std::path::PathBuf;

use crate::alfred::source::{read_episode_full, EpisodeRef};
use crate::alfred::traj::{Episode, Parsed, Reason, Rejection};
use crate::detect::oracle::OracleDetector;
use crate::fit::atlas::{atlas_of, fit_plan, observations, plan_cells, Observation, PlanCells};
use crate::fit::fidelity::{
    fidelity_markdown, fidelity_samples, figures, fit, fit_put_rules, fit_slice_rules,
    held_detections, pose_keys, refine, rule_samples, size_samples, ClassSamples, FidelitySample,
    PoseKey, FIRST, STATE_KINDS,
};
use crate::fit::slices::{refine_slices, slice_views, SliceView};
use crate::geometry::Action;
use crate::io::write_atomic;
use crate::pipeline::driver::{Episodes, Keep, Read};
use crate::pipeline::report::RunReport;
use crate::pipeline::stage::StageCtx;
use crate::pipeline::StageError;
use crate::render::proxy::ProxyRenderer;
use crate::scene::atlas::Atlas;
use crate::scene::atlas::PlanAtlas;
use crate::scene::sizes::SizeTable;
use crate::scene::{assemble, FloorPlans, Scene};
use rayon::prelude::*;

/// A validated `calibrate` configuration.
#[derive(Debug, Clone)]
pub struct CalibrateConfig {
    /// json_2.1.0 root.
    pub data: PathBuf,
    /// Layouts folder.
    pub layouts: PathBuf,
    /// Splits the sizes are fitted on.
    pub fit_splits: Vec<String>,
    /// Where the table goes.
    pub out: PathBuf,
    /// Measure fidelity on this split (held out from fitting).
    pub report_split: Option<String>,
    /// Write the report here too.
    pub report_out: Option<PathBuf>,
    /// Write every fidelity sample (both boxes) as CSV here.
    pub samples_out: Option<PathBuf>,
    /// Render-in-the-loop refinement passes on the fit splits.
    pub refine: usize,
    /// Write the scene atlas fitted on the fit splits here.
    pub atlas_out: Option<PathBuf>,
    /// Folds (by episode) of the k-fold figure on the fit splits in the
    /// report (0: none).
    pub folds: usize,
    /// Largest episode file read, in MB.
    pub max_file_mb: u64,
}

/// `f` on every valid episode with a plan of `all` through the episode
/// driver (first task_id wins, rejections recorded in `report` and said on
/// stderr the first time), the results in path order.
fn over_episodes<T: Send>(
    episodes: &Episodes,
    all: &[EpisodeRef],
    ctx: &StageCtx,
    report: &mut RunReport,
    f: impl Fn(&Episode) -> Vec<T> + Sync + Send,
) -> Result<Vec<T>, StageError> {
    over_refs(episodes, all, ctx, report, |_, ep| f(ep))
}

/// [`over_episodes`], `f` told which file each episode is.
fn over_refs<T: Send>(
    episodes: &Episodes,
    all: &[EpisodeRef],
    ctx: &StageCtx,
    report: &mut RunReport,
    f: impl Fn(&EpisodeRef, &Episode) -> Vec<T> + Sync + Send,
) -> Result<Vec<T>, StageError> {
    let mut out: Vec<T> = Vec::new();
    let first_pass = report.read == 0;
    let mut pass = RunReport::default();
    let episodes = Episodes {
        print: first_pass,
        ..*episodes
    };
    episodes.drive(
        all,
        ctx,
        &mut pass,
        |r| match read_episode_full(r, episodes.cap) {
            Err(e) => Read::invalid(e, Vec::new()),
            Ok(Parsed::NoPlan { task_id, .. }) => {
                Read::rejected(task_id, Rejection::expected(Reason::NoPlan), Vec::new())
            }
            Ok(Parsed::Episode(ep)) => Read::done(ep.task_id.clone(), f(r, &ep)),
        },
        |c, _| {
            out.extend(c.work.into_iter().flatten());
            Ok(())
        },
    )?;
    if first_pass {
        *report = pass;
    }
    Ok(out)
}

/// Applies `f` to the scene of every usable episode of `all` (in order),
/// drawn with the atlas `atlas(ep)` names.
#[allow(clippy::too_many_arguments)]
fn over_scenes<'a, T: Send>(
    episodes: &Episodes,
    all: &[EpisodeRef],
    ctx: &StageCtx,
    report: &mut RunReport,
    plans: &FloorPlans,
    table: &SizeTable,
    atlas: impl Fn(&Episode) -> Option<&'a Atlas> + Sync + Send,
    f: impl Fn(&Episode, Scene) -> Vec<T> + Sync + Send,
) -> Result<Vec<T>, StageError> {
    over_episodes(episodes, all, ctx, report, |ep| {
        scene_of(ep, plans, table, atlas(ep)).map_or_else(Vec::new, |scene| f(ep, scene))
    })
}

/// The initial scene of `ep` (none where its floor plan's layout or the
/// scene cannot be read).
fn scene_of(
    ep: &Episode,
    plans: &FloorPlans,
    table: &SizeTable,
    atlas: Option<&Atlas>,
) -> Option<Scene> {
    let fp = plans.get(&ep.floor_plan);
    let (layout, receptacles) = fp.as_ref().as_ref().ok()?;
    assemble(ep, receptacles, layout, table, atlas).ok()
}

/// The first slice pickups (see [`slice_views`]) of the episodes of `on`
/// that `keep` takes and that cut something, under `atlas`.
fn slice_views_under(
    (on, all, ctx, report): (&Episodes, &[EpisodeRef], &StageCtx, &mut RunReport),
    (plans, table): (&FloorPlans, &SizeTable),
    atlas: &Atlas,
    keep: impl Fn(&Episode) -> bool + Sync + Send,
) -> Result<Vec<SliceView>, StageError> {
    over_episodes(on, all, ctx, report, |ep| {
        if !keep(ep) || !ep.low.iter().any(|l| l.action == Action::SliceObject) {
            return Vec::new();
        }
        scene_of(ep, plans, table, Some(atlas))
            .map_or_else(Vec::new, |scene| slice_views(ep, scene, table))
    })
}

/// The fold (of `folds`) an episode belongs to: FNV-1a of its task_id.
fn fold_of(task_id: &str, folds: usize) -> usize {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in task_id.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    (h % folds.max(1) as u64) as usize
}

/// What one fit episode gives the atlas and the new-pose index, besides
/// its observations (read again with its floor plan's other episodes).
struct AtlasEpisode {
    episode: EpisodeRef,
    floor_plan: String,
    fold: usize,
    floor_y: f64,
    keys: Vec<PoseKey>,
}

/// Floor plans fitted at once, per worker thread: each one's observations
/// are held until its fits are done.
const PLANS_AT_ONCE: usize = 4;

/// Passes of fitting the state rules: a put onto a moved receptacle
/// depends on where the first rule left it.
const STATE_PASSES: usize = 2;

/// Fits the table; returns it, when asked the fidelity report, and the
/// episodes rejected on the fit splits.
pub fn run(
    cfg: &CalibrateConfig,
    ctx: &StageCtx,
) -> Result<(SizeTable, Option<String>, RunReport), StageError> {
    // The fits' own parallel loops (the atlas per floor plan, the slice
    // refinement per asset) take `--jobs` threads too.
    rayon::ThreadPoolBuilder::new()
        .num_threads(ctx.jobs.max(1))
        .build()
        .expect("a rayon pool")
        .install(|| fit_all(cfg, ctx))
}

/// [`run`], on the calling thread's pool.
fn fit_all(
    cfg: &CalibrateConfig,
    ctx: &StageCtx,
) -> Result<(SizeTable, Option<String>, RunReport), StageError> {
    let fit_on = Episodes::new(
        "calibrate",
        &cfg.data,
        Some(&cfg.fit_splits),
        Keep::WithPlan,
        crate::alfred::source::cap_bytes(cfg.max_file_mb),
    );
    let refs: Vec<EpisodeRef> = fit_on.list()?.iter().collect();
    let mut report = RunReport::default();
    let mut samples: BTreeMap<String, ClassSamples> = BTreeMap::new();
    let per_episode = over_episodes(&fit_on, &refs, ctx, &mut report, |ep| {
        let mut s = BTreeMap::new();
        size_samples(ep, &mut s);
        vec![s]
    })?;
    for s in per_episode {
        for (class, c) in s {
            let e = samples.entry(class).or_default();
            e.w.extend(c.w);
            e.h.extend(c.h);
            e.w_cut.extend(c.w_cut);
            e.h_cut.extend(c.h_cut);
            e.dy.extend(c.dy);
        }
    }
    let source = format!(
        "alfred-prep calibrate {}: median interaction-box size per class over {} ({} episodes), {} render-in-the-loop refinement passes; put and slice rules fitted from later interactions ({} passes)",
        env!("CARGO_PKG_VERSION"),
        cfg.fit_splits.join(","),
        refs.len(),
        cfg.refine,
        STATE_PASSES
    );
    let mut table = fit(samples, 3, source);
    let plans = FloorPlans::new(
        &cfg.layouts,
        crate::alfred::source::cap_bytes(cfg.max_file_mb),
    );
    for _ in 0..cfg.refine {
        let s = over_scenes(
            &fit_on,
            &refs,
            ctx,
            &mut report,
            &plans,
            &table,
            |_| None,
            |ep, scene| fidelity_samples(ep, scene, &table, &ProxyRenderer, &OracleDetector, None),
        )?;
        table = refine(table, &s, 3);
    }
    // Where put objects and slices lie: fitted from the boxes of the later
    // interactions with them, each pass under the previous pass's rules.
    for _ in 0..STATE_PASSES {
        let samples = over_scenes(
            &fit_on,
            &refs,
            ctx,
            &mut report,
            &plans,
            &table,
            |_| None,
            |ep, scene| rule_samples(ep, scene, &table),
        )?;
        let (placements, default_placement) = fit_put_rules(&samples, 3);
        table.placements = placements;
        table.default_placement = default_placement;
        table.slices = fit_slice_rules(&samples, 3);
    }
    let mut text = serde_json::to_string_pretty(&table).expect("JSON serialises");
    text.push('\n');
    write_atomic(&cfg.out, text.as_bytes())?;
    if cfg.atlas_out.is_none() && cfg.report_split.is_none() {
        return Ok((table, None, report));
    }
    // The scene atlas, fitted floor plan by floor plan: a first pass says
    // which episodes have a scene, their floor plans and new-pose keys;
    // each floor plan's observations are then read and fitted (the
    // committed atlas and, for the report, each fold's) and let go, so the
    // stage holds a few floor plans' observations at a time, not the
    // split's.
    let folds = cfg.folds;
    let fold_fits = if cfg.report_split.is_some() && folds >= 2 {
        folds
    } else {
        0
    };
    let per_episode = over_refs(&fit_on, &refs, ctx, &mut report, |r, ep| {
        scene_of(ep, &plans, &table, None)
            .map(|_| AtlasEpisode {
                episode: r.clone(),
                floor_plan: ep.floor_plan.clone(),
                fold: fold_of(&ep.task_id, folds),
                floor_y: ep.init_y - crate::geometry::AGENT_CENTRE_HEIGHT,
                keys: pose_keys(ep),
            })
            .into_iter()
            .collect()
    })?;
    // Per floor plan, the floor height its first episode gives and its
    // episodes (in path order) with their numbers.
    type PlanEpisodes = (f64, Vec<(usize, EpisodeRef)>);
    let mut by_plan: BTreeMap<String, PlanEpisodes> = BTreeMap::new();
    let mut fold_of_episode: Vec<usize> = Vec::new();
    let mut keys: Vec<Vec<PoseKey>> = Vec::new();
    for (e, a) in per_episode.into_iter().enumerate() {
        by_plan
            .entry(a.floor_plan)
            .or_insert_with(|| (a.floor_y, Vec::new()))
            .1
            .push((e, a.episode));
        fold_of_episode.push(a.fold);
        keys.push(a.keys);
    }
    let quiet = StageCtx {
        progress: false,
        ..ctx.clone()
    };
    let pb = crate::pipeline::progress::bar(by_plan.len() as u64, "atlas", ctx.progress);
    let mut fitted: Vec<Vec<(String, PlanAtlas)>> = vec![Vec::new(); 1 + fold_fits];
    let plan_list: Vec<(&String, &PlanEpisodes)> = by_plan.iter().collect();
    // A few floor plans at a time, so that the fits keep every thread busy.
    for group in plan_list.chunks(PLANS_AT_ONCE * ctx.jobs.max(1)) {
        // Each of the group's episodes, in path order, with its floor
        // plan in the group and its number.
        let mut members: Vec<(usize, usize, &EpisodeRef)> = group
            .iter()
            .enumerate()
            .flat_map(|(g, (_, (_, m)))| m.iter().map(move |(e, r)| (g, *e, r)))
            .collect();
        members.sort_by_key(|(_, e, _)| *e);
        let number: std::collections::HashMap<&std::path::Path, (usize, usize)> = members
            .iter()
            .map(|(g, e, r)| (r.path.as_path(), (*g, *e)))
            .collect();
        let group_refs: Vec<EpisodeRef> = members.iter().map(|(_, _, r)| (*r).clone()).collect();
        // The group's observations in path order: (floor plan in the
        // group, episode number, observation).
        let observed = over_refs(&fit_on, &group_refs, &quiet, &mut report, |r, ep| {
            let Some(scene) = scene_of(ep, &plans, &table, None) else {
                return Vec::new();
            };
            let (g, e) = number[r.path.as_path()];
            observations(ep, scene, &table)
                .into_iter()
                .map(|o| (g, e, o))
                .collect()
        })?;
        let cells: Vec<Option<PlanCells>> = group
            .iter()
            .map(|(fp, (floor_y, _))| {
                let layout = plans.get(fp);
                let cells = layout.as_ref().as_ref().ok();
                cells.map(|(layout, _)| plan_cells(layout, *floor_y))
            })
            .collect();
        let jobs: Vec<(usize, usize)> = (0..group.len())
            .flat_map(|g| (0..=fold_fits).map(move |k| (g, k)))
            .collect();
        let fits: Vec<PlanAtlas> = jobs
            .par_iter()
            .map(|&(g, k)| {
                let obs: Vec<&Observation> = observed
                    .iter()
                    .filter(|(h, e, _)| *h == g && (k == 0 || fold_of_episode[*e] != k - 1))
                    .map(|(_, _, o)| o)
                    .collect();
                fit_plan(&obs, cells[g].as_ref())
            })
            .collect();
        for (&(g, k), fit) in jobs.iter().zip(fits) {
            fitted[k].push((group[g].0.clone(), fit));
        }
        pb.inc(group.len() as u64);
    }
    pb.finish_and_clear();
    drop(by_plan);
    let atlas_source = |what: &str| {
        format!(
            "alfred-prep calibrate {}: scene atlas (fit {}) over {}{what}",
            env!("CARGO_PKG_VERSION"),
            crate::fit::atlas::FIT_VERSION,
            cfg.fit_splits.join(","),
        )
    };
    let mut fitted = fitted.into_iter();
    let mut atlas = atlas_of(fitted.next().expect("the committed fit"), atlas_source(""));
    let views = slice_views_under(
        (&fit_on, &refs, ctx, &mut report),
        (&plans, &table),
        &atlas,
        |_| true,
    )?;
    refine_slices(&mut atlas, &views);
    drop(views);
    if let Some(p) = &cfg.atlas_out {
        write_atomic(p, &atlas.to_zstd())?;
    }
    let Some(split) = &cfg.report_split else {
        return Ok((table, None, report));
    };
    let seen: HashSet<PoseKey> = keys.iter().flatten().cloned().collect();
    let held_out = Episodes::new(
        "report",
        &cfg.data,
        Some(std::slice::from_ref(split)),
        Keep::WithPlan,
        crate::alfred::source::cap_bytes(cfg.max_file_mb),
    );
    let held_refs: Vec<EpisodeRef> = held_out.list()?.iter().collect();
    let mut held_report = RunReport::default();
    let judge_held = |atlas: Option<&Atlas>, report: &mut RunReport| {
        judge(
            (&held_out, &held_refs, ctx, report),
            (&plans, &table),
            &[atlas],
            &[&seen],
            1,
        )
    };
    let with_atlas = judge_held(Some(&atlas), &mut held_report)?;
    let without = judge_held(None, &mut held_report)?;
    // k-fold on the fit splits: each episode judged under the atlas and
    // new-pose index of the other folds.
    let mut kfold: Vec<FidelitySample> = Vec::new();
    if folds >= 2 {
        let mut fold_atlases: Vec<Atlas> = Vec::with_capacity(folds);
        for (f, plans_fitted) in fitted.enumerate() {
            let mut a = atlas_of(
                plans_fitted,
                atlas_source(&format!(", all but fold {f} of {folds}")),
            );
            let views = slice_views_under(
                (&fit_on, &refs, ctx, &mut report),
                (&plans, &table),
                &a,
                |ep| fold_of(&ep.task_id, folds) != f,
            )?;
            refine_slices(&mut a, &views);
            fold_atlases.push(a);
        }
        let fold_seen: Vec<HashSet<PoseKey>> = (0..folds)
            .map(|f| {
                keys.iter()
                    .zip(&fold_of_episode)
                    .filter(|(_, g)| **g != f)
                    .flat_map(|(k, _)| k.iter().cloned())
                    .collect()
            })
            .collect();
        kfold = judge(
            (&fit_on, &refs, ctx, &mut report),
            (&plans, &table),
            &fold_atlases.iter().map(Some).collect::<Vec<_>>(),
            &fold_seen.iter().collect::<Vec<_>>(),
            folds,
        )?;
    }
    let held = over_scenes(
        &held_out,
        &held_refs,
        ctx,
        &mut held_report,
        &plans,
        &table,
        |_| Some(&atlas),
        |ep, scene| {
            vec![held_detections(
                ep,
                scene,
                &table,
                &ProxyRenderer,
                &OracleDetector,
            )]
        },
    )?
    .into_iter()
    .fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    let mut md = fidelity_markdown(&with_atlas, split, held);
    md += &atlas_comparison(split, &with_atlas, &without, &kfold, folds, &cfg.fit_splits);
    if let Some(p) = &cfg.report_out {
        write_atomic(p, md.as_bytes())?;
    }
    if let Some(p) = &cfg.samples_out {
        let csv = |samples: &[FidelitySample]| {
            let mut csv = FidelitySample::CSV_HEADER.to_string();
            for s in samples {
                csv.push_str(&s.csv_line());
            }
            csv
        };
        write_atomic(p, csv(&with_atlas).as_bytes())?;
        if !kfold.is_empty() {
            write_atomic(&p.with_extension("kfold.csv"), csv(&kfold).as_bytes())?;
        }
    }
    Ok((table, Some(md), report))
}

/// The fidelity samples of every episode of `on`, each judged under
/// `atlases[k]` and `seens[k]`, k its fold of `folds` (or 0 for a single
/// atlas).
fn judge(
    (on, all, ctx, report): (&Episodes, &[EpisodeRef], &StageCtx, &mut RunReport),
    (plans, table): (&FloorPlans, &SizeTable),
    atlases: &[Option<&Atlas>],
    seens: &[&HashSet<PoseKey>],
    folds: usize,
) -> Result<Vec<FidelitySample>, StageError> {
    let pick = |ep: &Episode| {
        if atlases.len() == 1 {
            0
        } else {
            fold_of(&ep.task_id, folds)
        }
    };
    over_scenes(
        on,
        all,
        ctx,
        report,
        plans,
        table,
        |ep| atlases[pick(ep)],
        |ep, scene| {
            fidelity_samples(
                ep,
                scene,
                table,
                &ProxyRenderer,
                &OracleDetector,
                Some(seens[pick(ep)]),
            )
        },
    )
}

/// The atlas's figures side by side: the held-out split with and without
/// it, and the k-fold figure on the fit splits; each kind overall and on
/// its new-pose subset.
fn atlas_comparison(
    split: &str,
    with_atlas: &[FidelitySample],
    without: &[FidelitySample],
    kfold: &[FidelitySample],
    folds: usize,
    fit_splits: &[String],
) -> String {
    let mut md = String::from(
        "\n## The scene atlas\n\nEach kind overall and on its new-pose subset (no fit episode interacted with the same object or asset from that pose).\n\n\
         | set | kind | targets | detected % | centre inside % | median IoU |\n|---|---|---|---|---|---|\n"
    );
    let mut sets: Vec<(String, &[FidelitySample])> = vec![
        (format!("{split}, atlas"), with_atlas),
        (format!("{split}, class-level only"), without),
    ];
    if folds >= 2 {
        sets.push((
            format!("{}, {folds}-fold by episode, atlas", fit_splits.join(",")),
            kfold,
        ));
    }
    for (name, samples) in sets {
        for kind in std::iter::once(FIRST).chain(STATE_KINDS) {
            let all: Vec<&FidelitySample> = samples.iter().filter(|s| s.kind == kind).collect();
            let new: Vec<&FidelitySample> = all.iter().copied().filter(|s| s.new_pose).collect();
            md += &format!("| {name} | {kind} | {} |\n", figures(&all));
            if kind != STATE_KINDS[2] {
                md += &format!("| {name} | {kind}, new pose | {} |\n", figures(&new));
            }
        }
    }
    md
}
