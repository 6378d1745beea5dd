//! The `calibrate` stage: fits the proxy's size table from one set of
//! splits and measures the proxy's fidelity on another.

use std::collections::BTreeMap;
use std::path::PathBuf;

use crate::alfred::source::{list_episodes, ordered_map, read_episode_full};
use crate::alfred::traj::Parsed;
use crate::detect::oracle::OracleDetector;
use crate::io::write_atomic;
use crate::pipeline::labels::StageError;
use crate::render::calibrate::{
    fidelity_markdown, fidelity_samples, fit, refine, size_samples, ClassSamples, FidelitySample,
};
use crate::render::proxy::ProxyRenderer;
use crate::render::sizes::SizeTable;
use crate::scene::{assemble, FloorPlans};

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

/// The fidelity samples of every episode of `refs` under `table`.
fn fidelity_over(
    refs: &[crate::alfred::source::EpisodeRef],
    plans: &FloorPlans,
    table: &SizeTable,
    jobs: usize,
) -> Result<Vec<FidelitySample>, StageError> {
    let mut all: Vec<FidelitySample> = Vec::new();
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
                Ok(scene) => fidelity_samples(&ep, &scene, &ProxyRenderer, &OracleDetector),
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
        "alfred-prep calibrate {}: median interaction-box size per class over {} ({} episodes), {} render-in-the-loop refinement passes",
        env!("CARGO_PKG_VERSION"),
        cfg.fit_splits.join(","),
        refs.len(),
        cfg.refine
    );
    let mut table = fit(samples, 3, source);
    let plans = FloorPlans::new(&cfg.layouts);
    for _ in 0..cfg.refine {
        let s = fidelity_over(&refs, &plans, &table, cfg.jobs)?;
        table = refine(table, &s, 3);
    }
    let mut text = serde_json::to_string_pretty(&table).expect("JSON serialises");
    text.push('\n');
    write_atomic(&cfg.out, text.as_bytes())?;
    let Some(split) = &cfg.report_split else {
        return Ok((table, None));
    };
    let refs = list_episodes(&cfg.data, Some(std::slice::from_ref(split)))?;
    let all = fidelity_over(&refs, &plans, &table, cfg.jobs)?;
    let md = fidelity_markdown(&all, split);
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
