//! Label rows of one episode (contract §3): the per-step goal angles and
//! the granular (per annotation and subgoal) instruction examples. Pure:
//! values in, Arrow record batches out.

pub mod tokens;

use std::sync::Arc;

use arrow::array::{
    ArrayRef, BooleanBuilder, Float64Builder, Int32Builder, RecordBatch, StringBuilder,
};

use crate::alfred::traj::Episode;
use crate::io::IoError;
use crate::replay::{goal_angle, goal_poses, location_mismatches, replay, subgoal_spans};
use crate::scene::state::held_objects;
use crate::schema::{self, SubgoalRow};

/// The label rows of one episode and what was noticed on the way.
pub struct EpisodeLabels {
    /// Rows of the `steps` table.
    pub steps: RecordBatch,
    /// Rows of the `subgoals` table.
    pub subgoals: RecordBatch,
    /// Rows of the `examples` table (with a panorama index only).
    pub examples: Option<RecordBatch>,
    /// Annotations with subgoal rows (those whose `high_descs` count equals
    /// the subgoal count).
    pub usable_annotations: usize,
    /// Navigation subgoals whose replayed end pose differs from the planner's.
    pub location_mismatches: usize,
    /// Annotations left out of `subgoals` because their `high_descs` count
    /// differs from the subgoal count.
    pub high_descs_mismatches: usize,
    /// Navigation steps without a panorama in the `--panoramas` folder.
    pub missing_panoramas: usize,
}

/// Replays an episode and builds its `steps` and `subgoals` rows.
///
/// With a panorama index, `steps` gets the `tokens` column (an empty list on
/// non-navigation steps and on steps the index has no panorama for; the
/// latter are counted in `missing_panoramas`).
pub fn episode_labels(
    split: &str,
    ep: &Episode,
    panoramas: Option<&tokens::EpisodePanoramas>,
) -> Result<EpisodeLabels, IoError> {
    let (poses, final_pose) = replay(ep);
    let goals = goal_poses(ep, &poses, final_pose);
    let n = ep.low.len();

    let mut split_b = StringBuilder::with_capacity(n, n * split.len());
    let mut task_b = StringBuilder::with_capacity(n, n * ep.task_id.len());
    let mut t_b = Int32Builder::with_capacity(n);
    let mut hi_b = Int32Builder::with_capacity(n);
    let mut sub_b = StringBuilder::with_capacity(n, n * 12);
    let mut act_b = StringBuilder::with_capacity(n, n * 12);
    let mut x_b = Float64Builder::with_capacity(n);
    let mut z_b = Float64Builder::with_capacity(n);
    let mut rot_b = Int32Builder::with_capacity(n);
    let mut hor_b = Int32Builder::with_capacity(n);
    let mut nav_b = BooleanBuilder::with_capacity(n);
    let mut sin_b = Float64Builder::with_capacity(n);
    let mut cos_b = Float64Builder::with_capacity(n);
    let mut dist_b = Float64Builder::with_capacity(n);
    let mut held_b = StringBuilder::with_capacity(n, n * 24);
    let held = held_objects(ep);
    let mut goal_vals: Vec<Option<(f64, f64, f64)>> = Vec::with_capacity(n);
    for (t, (a, pose)) in ep.low.iter().zip(&poses).enumerate() {
        held_b.append_option(held[t]);
        let sub = &ep.subgoals[a.high_idx];
        split_b.append_value(split);
        task_b.append_value(&ep.task_id);
        t_b.append_value(t as i32);
        hi_b.append_value(a.high_idx as i32);
        sub_b.append_value(&sub.planner_action);
        act_b.append_value(a.action.name());
        x_b.append_value(pose.x());
        z_b.append_value(pose.z());
        rot_b.append_value(pose.rotation);
        hor_b.append_value(pose.horizon);
        nav_b.append_value(sub.is_nav());
        if sub.is_nav() {
            let g = goal_angle(pose, &goals[a.high_idx]);
            sin_b.append_value(g.sin);
            cos_b.append_value(g.cos);
            dist_b.append_value(g.dist);
            goal_vals.push(Some((g.sin, g.cos, g.dist)));
        } else {
            goal_vals.push(None);
            sin_b.append_value(0.0);
            cos_b.append_value(0.0);
            dist_b.append_null();
        }
    }
    let cols: Vec<ArrayRef> = vec![
        Arc::new(split_b.finish()),
        Arc::new(task_b.finish()),
        Arc::new(t_b.finish()),
        Arc::new(hi_b.finish()),
        Arc::new(sub_b.finish()),
        Arc::new(act_b.finish()),
        Arc::new(x_b.finish()),
        Arc::new(z_b.finish()),
        Arc::new(rot_b.finish()),
        Arc::new(hor_b.finish()),
        Arc::new(nav_b.finish()),
        Arc::new(sin_b.finish()),
        Arc::new(cos_b.finish()),
        Arc::new(dist_b.finish()),
        Arc::new(held_b.finish()),
    ];
    let mut cols = cols;
    let mut missing_panoramas = 0;
    let mut examples = None;
    let schema = match panoramas {
        None => schema::steps(),
        Some(idx) => {
            let rows: Vec<Vec<tokens::Token>> = ep
                .low
                .iter()
                .enumerate()
                .map(|(t, a)| {
                    if !ep.subgoals[a.high_idx].is_nav() {
                        return Vec::new();
                    }
                    idx.tokens(t as i32).unwrap_or_else(|| {
                        missing_panoramas += 1;
                        Vec::new()
                    })
                })
                .collect();
            cols.push(tokens::tokens_column(&rows));
            cols.extend(tokens::token_tensor_columns(rows.iter().map(Vec::as_slice)));
            examples = Some(example_rows(split, ep, &goal_vals, &rows)?);
            schema::steps_with_tokens()
        }
    };
    let steps = schema::batch("steps", schema, cols)?;

    let (subgoals, high_descs_mismatches) = subgoal_rows(split, ep)?;
    Ok(EpisodeLabels {
        steps,
        subgoals,
        examples,
        usable_annotations: ep.annotations.len() - high_descs_mismatches,
        location_mismatches: location_mismatches(ep, &goals),
        high_descs_mismatches,
        missing_panoramas,
    })
}

/// The granular examples: one row per (annotation, subgoal) for every
/// annotation whose `high_descs` count equals the subgoal count.
fn subgoal_rows(split: &str, ep: &Episode) -> Result<(RecordBatch, usize), IoError> {
    let spans = subgoal_spans(ep);
    let k = ep.subgoals.len();
    let mut rows = Vec::new();
    let mut mismatches = 0;
    for (repeat_idx, ann) in ep.annotations.iter().enumerate() {
        if ann.high_descs.len() != k {
            mismatches += 1;
            continue;
        }
        for (h, sub) in ep.subgoals.iter().enumerate() {
            rows.push(SubgoalRow {
                split,
                task_id: &ep.task_id,
                repeat_idx: repeat_idx as i32,
                high_idx: h as i32,
                subgoal_type: &sub.planner_action,
                instruction: &ann.high_descs[h],
                next_instruction: ann.high_descs.get(h + 1).map(String::as_str),
                task_desc: &ann.task_desc,
                start_t: spans[h].0 as i32,
                end_t: spans[h].1 as i32,
            });
        }
    }
    let batch = schema::batch("subgoals", schema::subgoals(), SubgoalRow::columns(&rows))?;
    Ok((batch, mismatches))
}

/// The `examples` rows: for every annotation with subgoal rows, one row per
/// navigation step with the instructions of its subgoal (L_k, L_k+1), the
/// goal angle as in `steps`, and the step's tokens.
fn example_rows(
    split: &str,
    ep: &Episode,
    goals: &[Option<(f64, f64, f64)>],
    tokens: &[Vec<tokens::Token>],
) -> Result<RecordBatch, IoError> {
    let k = ep.subgoals.len();
    let mut split_b = StringBuilder::new();
    let mut task_b = StringBuilder::new();
    let mut rep_b = Int32Builder::new();
    let mut t_b = Int32Builder::new();
    let mut hi_b = Int32Builder::new();
    let mut ins_b = StringBuilder::new();
    let mut next_b = StringBuilder::new();
    let mut sin_b = Float64Builder::new();
    let mut cos_b = Float64Builder::new();
    let mut dist_b = Float64Builder::new();
    let mut rows: Vec<&[tokens::Token]> = Vec::new();
    for (repeat_idx, ann) in ep.annotations.iter().enumerate() {
        if ann.high_descs.len() != k {
            continue;
        }
        for (t, a) in ep.low.iter().enumerate() {
            let Some((sin, cos, dist)) = goals[t] else {
                continue;
            };
            let h = a.high_idx;
            split_b.append_value(split);
            task_b.append_value(&ep.task_id);
            rep_b.append_value(repeat_idx as i32);
            t_b.append_value(t as i32);
            hi_b.append_value(h as i32);
            ins_b.append_value(&ann.high_descs[h]);
            next_b.append_option(ann.high_descs.get(h + 1));
            sin_b.append_value(sin);
            cos_b.append_value(cos);
            dist_b.append_value(dist);
            rows.push(&tokens[t]);
        }
    }
    let mut cols: Vec<ArrayRef> = vec![
        Arc::new(split_b.finish()),
        Arc::new(task_b.finish()),
        Arc::new(rep_b.finish()),
        Arc::new(t_b.finish()),
        Arc::new(hi_b.finish()),
        Arc::new(ins_b.finish()),
        Arc::new(next_b.finish()),
        Arc::new(sin_b.finish()),
        Arc::new(cos_b.finish()),
        Arc::new(dist_b.finish()),
    ];
    cols.extend(tokens::token_tensor_columns(rows.iter().copied()));
    schema::batch("examples", schema::examples(), cols)
}

pub use crate::schema::EpisodeRow;

/// A one-row `episodes` batch.
pub fn episode_row_batch(r: &EpisodeRow) -> Result<RecordBatch, IoError> {
    schema::batch(
        "episodes",
        schema::episodes(),
        EpisodeRow::columns(std::slice::from_ref(r)),
    )
}
