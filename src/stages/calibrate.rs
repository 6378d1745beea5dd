//! The `calibrate` stage: fits the proxy's size table from one set of
//! splits and measures the proxy's fidelity on another.

use std::collections::BTreeMap;
use std::path::PathBuf;

use crate::alfred::source::{read_episode_full, EpisodeRef};
use crate::alfred::traj::{Episode, Parsed, Reason, Rejection};
use crate::detect::oracle::OracleDetector;
use crate::fit::fidelity::{
    fidelity_markdown, fidelity_samples, fit, fit_put_rules, fit_slice_rules, held_detections,
    refine, rule_samples, size_samples, ClassSamples, FidelitySample,
};
use crate::io::write_atomic;
use crate::pipeline::driver::{Episodes, Keep, Read};
use crate::pipeline::report::RunReport;
use crate::pipeline::stage::StageCtx;
use crate::pipeline::StageError;
use crate::render::proxy::ProxyRenderer;
use crate::scene::sizes::SizeTable;
use crate::scene::{assemble, FloorPlans, Scene};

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
            Ok(Parsed::Episode(ep)) => Read::done(ep.task_id.clone(), f(&ep)),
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

/// Applies `f` to the scene of every usable episode of `all` (in order).
fn over_scenes<T: Send>(
    episodes: &Episodes,
    all: &[EpisodeRef],
    ctx: &StageCtx,
    report: &mut RunReport,
    plans: &FloorPlans,
    table: &SizeTable,
    f: impl Fn(&Episode, Scene) -> Vec<T> + Sync + Send,
) -> Result<Vec<T>, StageError> {
    over_episodes(episodes, all, ctx, report, |ep| {
        let fp = plans.get(&ep.floor_plan);
        let Ok((layout, receptacles)) = fp.as_ref() else {
            return Vec::new();
        };
        match assemble(ep, receptacles, layout, table) {
            Ok(scene) => f(ep, scene),
            Err(_) => Vec::new(),
        }
    })
}

/// Passes of fitting the state rules: a put onto a moved receptacle
/// depends on where the first rule left it.
const STATE_PASSES: usize = 2;

/// Fits the table; returns it, when asked the fidelity report, and the
/// episodes rejected on the fit splits.
pub fn run(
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
    let refs = fit_on.list()?;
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
    let fidelity =
        |all: &[EpisodeRef], table: &SizeTable, on: &Episodes, report: &mut RunReport| {
            over_scenes(on, all, ctx, report, &plans, table, |ep, scene| {
                fidelity_samples(ep, scene, table, &ProxyRenderer, &OracleDetector)
            })
        };
    for _ in 0..cfg.refine {
        let s = fidelity(&refs, &table, &fit_on, &mut report)?;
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
    let Some(split) = &cfg.report_split else {
        return Ok((table, None, report));
    };
    let held_out = Episodes::new(
        "report",
        &cfg.data,
        Some(std::slice::from_ref(split)),
        Keep::WithPlan,
        crate::alfred::source::cap_bytes(cfg.max_file_mb),
    );
    let refs = held_out.list()?;
    let mut held_report = RunReport::default();
    let all = fidelity(&refs, &table, &held_out, &mut held_report)?;
    let held = over_scenes(
        &held_out,
        &refs,
        ctx,
        &mut held_report,
        &plans,
        &table,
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
    let md = fidelity_markdown(&all, split, held);
    if let Some(p) = &cfg.report_out {
        write_atomic(p, md.as_bytes())?;
    }
    if let Some(p) = &cfg.samples_out {
        let mut csv = FidelitySample::CSV_HEADER.to_string();
        for s in &all {
            csv.push_str(&s.csv_line());
        }
        write_atomic(p, csv.as_bytes())?;
    }
    Ok((table, Some(md), report))
}
