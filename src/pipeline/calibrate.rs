//! The `calibrate` stage: fits the proxy's size table from one set of
//! splits and measures the proxy's fidelity on another.

use std::collections::BTreeMap;
use std::path::PathBuf;

use crate::alfred::source::{list_episodes, ordered_map, read_episode_full};
use crate::alfred::traj::Episode;
use crate::alfred::traj::Parsed;
use crate::detect::oracle::OracleDetector;
use crate::io::write_atomic;
use crate::pipeline::fidelity::{
    fidelity_markdown, fidelity_samples, fit, fit_put_rules, fit_slice_rules, held_detections,
    refine, rule_samples, size_samples, ClassSamples, FidelitySample,
};
use crate::pipeline::labels::StageError;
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
    /// Worker threads.
    pub jobs: usize,
}

/// Applies `f` to the scene of every usable episode of `refs` (in order).
fn over_scenes<T: Send>(
    refs: &[crate::alfred::source::EpisodeRef],
    plans: &FloorPlans,
    table: &SizeTable,
    jobs: usize,
    f: impl Fn(&Episode, Scene) -> Vec<T> + Sync,
) -> Result<Vec<T>, StageError> {
    let mut all: Vec<T> = Vec::new();
    ordered_map(
        refs,
        jobs,
        |r| {
            let Ok(Parsed::Episode(ep)) = read_episode_full(r) else {
                return Vec::new();
            };
            let fp = plans.get(&ep.floor_plan);
            let Ok((layout, receptacles)) = fp.as_ref() else {
                return Vec::new();
            };
            match assemble(&ep, receptacles, layout, table) {
                Ok(scene) => f(&ep, scene),
                Err(_) => Vec::new(),
            }
        },
        |v| -> Result<(), StageError> {
            all.extend(v);
            Ok(())
        },
    )?;
    Ok(all)
}

/// The fidelity samples of every episode of `refs` under `table`.
fn fidelity_over(
    refs: &[crate::alfred::source::EpisodeRef],
    plans: &FloorPlans,
    table: &SizeTable,
    jobs: usize,
) -> Result<Vec<FidelitySample>, StageError> {
    over_scenes(refs, plans, table, jobs, |ep, scene| {
        fidelity_samples(ep, scene, table, &ProxyRenderer, &OracleDetector)
    })
}

/// Passes of fitting the state rules: a put onto a moved receptacle
/// depends on where the first rule left it.
const STATE_PASSES: usize = 2;

/// Fits the table; returns it and, when asked, the fidelity report.
pub fn run(cfg: &CalibrateConfig) -> Result<(SizeTable, Option<String>), StageError> {
    let refs = list_episodes(&cfg.data, Some(&cfg.fit_splits))?;
    let mut samples: BTreeMap<String, ClassSamples> = BTreeMap::new();
    ordered_map(
        &refs,
        cfg.jobs,
        |r| {
            let mut s = BTreeMap::new();
            if let Ok(Parsed::Episode(ep)) = read_episode_full(r) {
                size_samples(&ep, &mut s);
            }
            s
        },
        |s| -> Result<(), StageError> {
            for (class, c) in s {
                let e = samples.entry(class).or_default();
                e.w.extend(c.w);
                e.h.extend(c.h);
                e.w_cut.extend(c.w_cut);
                e.h_cut.extend(c.h_cut);
                e.dy.extend(c.dy);
            }
            Ok(())
        },
    )?;
    let source = format!(
        "alfred-prep calibrate {}: median interaction-box size per class over {} ({} episodes), {} render-in-the-loop refinement passes; put and slice rules fitted from later interactions ({} passes)",
        env!("CARGO_PKG_VERSION"),
        cfg.fit_splits.join(","),
        refs.len(),
        cfg.refine,
        STATE_PASSES
    );
    let mut table = fit(samples, 3, source);
    let plans = FloorPlans::new(&cfg.layouts);
    for _ in 0..cfg.refine {
        let s = fidelity_over(&refs, &plans, &table, cfg.jobs)?;
        table = refine(table, &s, 3);
    }
    // Where put objects and slices lie: fitted from the boxes of the later
    // interactions with them, each pass under the previous pass's rules.
    for _ in 0..STATE_PASSES {
        let samples = over_scenes(&refs, &plans, &table, cfg.jobs, |ep, scene| {
            rule_samples(ep, scene, &table)
        })?;
        let (placements, default_placement) = fit_put_rules(&samples, 3);
        table.placements = placements;
        table.default_placement = default_placement;
        table.slices = fit_slice_rules(&samples, 3);
    }
    let mut text = serde_json::to_string_pretty(&table).expect("JSON serialises");
    text.push('\n');
    write_atomic(&cfg.out, text.as_bytes())?;
    let Some(split) = &cfg.report_split else {
        return Ok((table, None));
    };
    let refs = list_episodes(&cfg.data, Some(std::slice::from_ref(split)))?;
    let all = fidelity_over(&refs, &plans, &table, cfg.jobs)?;
    let held = over_scenes(&refs, &plans, &table, cfg.jobs, |ep, scene| {
        vec![held_detections(
            ep,
            scene,
            &table,
            &ProxyRenderer,
            &OracleDetector,
        )]
    })?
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
    Ok((table, Some(md)))
}
