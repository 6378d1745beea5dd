//! Aggregated metrics: per rollout set and split, overall, per task type
//! and per subgoal type; as JSON and as Markdown in the paper's Table 1
//! layout (metrics x {valid_seen, valid_unseen}).

use std::collections::BTreeMap;

use serde_json::{json, Value};

use super::score::UnitScore;

/// Sums from which every metric of one group of units is computed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Acc {
    /// Teacher-forced units, F1 sum, exact matches.
    pub tf_n: u64,
    f1_sum: f64,
    exact_sum: u64,
    /// Navigation (GotoLocation) subgoal units.
    pub nav_n: u64,
    nav_success: u64,
    nav_spl_w: f64,
    nav_expert: u64,
    /// Goal units.
    pub goal_n: u64,
    goal_success: u64,
    gc_met: u64,
    gc_total: u64,
    goal_spl_w: f64,
    goal_gc_spl_w: f64,
    goal_expert: u64,
    /// Subgoal units of every type: (n, successes, sum spl x expert, sum expert).
    pub by_subgoal: BTreeMap<String, (u64, u64, f64, u64)>,
    /// Every step's goal-angle error of the agents' `goal_pred`, degrees.
    pub goal_errs: Vec<f64>,
}

fn ratio(a: f64, b: f64) -> Value {
    if b > 0.0 {
        json!(a / b)
    } else {
        Value::Null
    }
}

impl Acc {
    /// Adds one scored unit (status `ok`).
    pub fn add(&mut self, u: &UnitScore) {
        match u.mode.as_str() {
            "teacher_forced" => {
                self.tf_n += 1;
                self.f1_sum += u.f1.unwrap_or(0.0);
                self.exact_sum += u64::from(u.exact == Some(true));
            }
            "subgoal" => {
                self.goal_errs.extend_from_slice(&u.goal_errs);
                let s = u64::from(u.success == Some(true));
                let e = u.expert_pl.unwrap_or(0).max(0) as u64;
                let w = u.spl.unwrap_or(0.0) * e as f64;
                let t = self
                    .by_subgoal
                    .entry(u.subgoal_type.clone().unwrap_or_default())
                    .or_default();
                *t = (t.0 + 1, t.1 + s, t.2 + w, t.3 + e);
                if u.subgoal_type.as_deref() == Some("GotoLocation") {
                    self.nav_n += 1;
                    self.nav_success += s;
                    self.nav_spl_w += w;
                    self.nav_expert += e;
                }
            }
            "goal" => {
                let (met, total) = (u.gc_met.unwrap_or(0) as u64, u.gc_total.unwrap_or(0) as u64);
                let l = u.expert_pl.unwrap_or(0).max(0) as u64;
                let t = u.pl.unwrap_or(0).max(0) as u64;
                let path = if t > 0 {
                    (l as f64 / t as f64).min(1.0)
                } else {
                    0.0
                };
                self.goal_n += 1;
                self.goal_success += u64::from(u.success == Some(true));
                self.gc_met += met;
                self.gc_total += total;
                self.goal_spl_w += u.spl.unwrap_or(0.0) * l as f64;
                let gc_frac = if total > 0 {
                    met as f64 / total as f64
                } else {
                    0.0
                };
                self.goal_gc_spl_w += gc_frac * path * l as f64;
                self.goal_expert += l;
            }
            _ => {}
        }
    }

    /// The metrics of this group (null where it has no units).
    pub fn metrics(&self) -> Value {
        let subgoals: serde_json::Map<String, Value> = self
            .by_subgoal
            .iter()
            .map(|(k, (n, s, w, e))| {
                (k.clone(), json!({"n": n, "sr": ratio(*s as f64, *n as f64), "plw_sr": ratio(*w, *e as f64)}))
            })
            .collect();
        let mut m = json!({
            "action_f1": ratio(self.f1_sum, self.tf_n as f64),
            "exact_match": ratio(self.exact_sum as f64, self.tf_n as f64),
            "nav_sr": ratio(self.nav_success as f64, self.nav_n as f64),
            "nav_plw_sr": ratio(self.nav_spl_w, self.nav_expert as f64),
            "sr": ratio(self.goal_success as f64, self.goal_n as f64),
            "gc": ratio(self.gc_met as f64, self.gc_total as f64),
            "plw_sr": ratio(self.goal_spl_w, self.goal_expert as f64),
            "plw_gc": ratio(self.goal_gc_spl_w, self.goal_expert as f64),
            "n": {"teacher_forced": self.tf_n, "nav_subgoal": self.nav_n, "goal": self.goal_n},
            "by_subgoal_type": subgoals,
        });
        if let Some((median, mean)) = self.goal_error() {
            m["goal_err_median_deg"] = json!(median);
            m["goal_err_mean_deg"] = json!(mean);
            m["n"]["goal_pred_steps"] = json!(self.goal_errs.len());
        }
        m
    }

    /// The median and mean goal-angle error over every step, if any.
    pub fn goal_error(&self) -> Option<(f64, f64)> {
        if self.goal_errs.is_empty() {
            return None;
        }
        let mean = self.goal_errs.iter().sum::<f64>() / self.goal_errs.len() as f64;
        Some((super::score::median(&self.goal_errs), mean))
    }
}

/// Accumulators of one rollout set, per split: overall and per task type.
#[derive(Debug, Default)]
pub struct SetAcc {
    /// split -> overall.
    pub overall: BTreeMap<String, Acc>,
    /// split -> task type -> group.
    pub by_task: BTreeMap<String, BTreeMap<String, Acc>>,
    /// Units left out, by status (expected skips).
    pub skipped: BTreeMap<String, u64>,
    /// Lines rejected as bad input.
    pub rejected: u64,
}

impl SetAcc {
    /// Adds one unit row.
    pub fn add(&mut self, u: &UnitScore) {
        if u.status != "ok" {
            *self.skipped.entry(u.status.clone()).or_default() += 1;
            return;
        }
        self.overall.entry(u.split.clone()).or_default().add(u);
        self.by_task
            .entry(u.split.clone())
            .or_default()
            .entry(u.task_type.clone())
            .or_default()
            .add(u);
    }
}

/// `metrics.json`: every set, every split.
pub fn metrics_json(sets: &[(String, SetAcc)]) -> Value {
    let sets: Vec<Value> = sets
        .iter()
        .map(|(name, s)| {
            let splits: serde_json::Map<String, Value> = s
                .overall
                .iter()
                .map(|(split, acc)| {
                    let tasks: serde_json::Map<String, Value> = s.by_task[split]
                        .iter()
                        .map(|(t, a)| (t.clone(), a.metrics()))
                        .collect();
                    (split.clone(), json!({"overall": acc.metrics(), "by_task_type": tasks}))
                })
                .collect();
            json!({"name": name, "splits": splits, "left_out": {"rejected_lines": s.rejected, "skipped_units": s.skipped}})
        })
        .collect();
    json!({"metrics_version": 1, "sets": sets})
}

const MAIN: [(&str, &str); 8] = [
    ("action_f1", "Action F1"),
    ("exact_match", "Exact"),
    ("nav_sr", "Nav SR"),
    ("nav_plw_sr", "Nav PLW-SR"),
    ("sr", "SR"),
    ("gc", "GC"),
    ("plw_sr", "PLW-SR"),
    ("plw_gc", "PLW-GC"),
];

/// The splits shown side by side (valid first), then any others.
fn shown_splits(sets: &[(String, SetAcc)]) -> Vec<String> {
    let mut all: Vec<String> = sets
        .iter()
        .flat_map(|(_, s)| s.overall.keys().cloned())
        .collect();
    all.sort();
    all.dedup();
    let mut out: Vec<String> = ["valid_seen", "valid_unseen"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    out.extend(
        all.into_iter()
            .filter(|s| s != "valid_seen" && s != "valid_unseen"),
    );
    out
}

/// What the empty columns need, when no set has units for them: action F1
/// and exact match need teacher-forced records, Nav SR subgoal records,
/// SR and GC goal-mode records (final states from a simulator).
pub fn missing_notes(sets: &[(String, SetAcc)]) -> Vec<&'static str> {
    let any = |key: &str| {
        sets.iter()
            .any(|(_, s)| s.overall.values().any(|a| !a.metrics()[key].is_null()))
    };
    let mut notes = Vec::new();
    if !any("action_f1") {
        notes.push(
            "Action F1 and Exact need teacher-forced rollouts (`rollouts --mode teacher_forced`).",
        );
    }
    if !any("nav_sr") {
        notes.push("Nav SR needs subgoal-mode rollouts (`rollouts --mode subgoal`).");
    }
    if !any("sr") {
        notes.push(
            "SR, GC, PLW-SR and PLW-GC need goal-mode rollouts: the whole task run by a policy \
             in a simulator (AI2-THOR), whose final states give success and the goal \
             conditions. The proxy backend has no simulator, so `alfred-prep rollouts` writes \
             subgoal and teacher-forced records only; goal-mode records from elsewhere are \
             scored.",
        );
    }
    notes
}

fn cell(v: &Value) -> String {
    v.as_f64()
        .map(|x| format!("{:.1}", 100.0 * x))
        .unwrap_or_else(|| "–".into())
}

/// The paper's navigation figures beside closed-loop sets: they come from
/// AI2-THOR, every row above from this proxy world.
const PAPER_ROWS: &str = "\n## The paper's figures, for comparison\n\n\
Every row above is measured here, on the proxy world (boxes, no simulator). The rows below \
are the paper's (Storks et al., \"Are We There Yet? Learning to Localize in Embodied \
Instruction Following\", 2021, Table 1), measured in AI2-THOR 2.1.0, navigation subgoal SR \
in %:\n\n\
| Model (paper, AI2-THOR) | Nav SR (seen) | Nav SR (unseen) |\n|---|---|---|\n\
| seq2seq with the oracle goal angle d_t | 67.8 | 35.4 |\n\
| seq2seq | 31.0 | 27.5 |\n";

/// A rollout set's name as a Markdown table cell: `|` escaped, line breaks
/// as spaces (a `--name` is free text).
fn md_cell(name: &str) -> String {
    name.replace('\\', "\\\\")
        .replace('|', "\\|")
        .replace(['\n', '\r'], " ")
}

/// A Markdown table: the header row, its rule, then one line per row.
fn md_table(header: &[String], rows: impl Iterator<Item = Vec<String>>) -> String {
    let mut md = format!(
        "| {} |\n|{}|\n",
        header.join(" | "),
        vec!["---"; header.len()].join("|")
    );
    for row in rows {
        md += &format!("| {} |\n", row.join(" | "));
    }
    md
}

/// `metrics.md`: the paper's Table 1 layout, then per task type and per
/// subgoal type.
pub fn metrics_markdown(sets: &[(String, SetAcc)]) -> String {
    let splits = shown_splits(sets);
    let short = |s: &str| s.replace("valid_", "").replace("tests_", "test ");
    let mut md = String::from("# alfred-prep evaluation\n\nAll values in %. Columns: metric (split). `–`: no units.\n\n## Overall\n\n");
    let mut header = vec!["Rollouts".to_string()];
    for (_, label) in MAIN {
        for s in &splits {
            header.push(format!("{label} ({})", short(s)));
        }
    }
    md += &md_table(
        &header,
        sets.iter().map(|(name, s)| {
            let mut row = vec![md_cell(name)];
            for (key, _) in MAIN {
                for sp in &splits {
                    row.push(
                        s.overall
                            .get(sp)
                            .map(|a| cell(&a.metrics()[key]))
                            .unwrap_or_else(|| "–".into()),
                    );
                }
            }
            row
        }),
    );
    let notes = missing_notes(sets);
    if !notes.is_empty() {
        md += "\n`–` columns: ";
        md += &notes.join(" ");
        md += "\n";
    }
    if sets
        .iter()
        .any(|(_, s)| s.overall.values().any(|a| a.goal_error().is_some()))
    {
        md += "\n## Goal-angle error of the agents' estimates\n\nDegrees, |estimated - true goal angle| at every step the agent answered, over the poses it visited (`goal_pred` of `navigate`).\n\n";
        let mut header = vec!["Rollouts".to_string()];
        for sp in &splits {
            header.push(format!("median ({})", short(sp)));
            header.push(format!("mean ({})", short(sp)));
        }
        md += &md_table(
            &header,
            sets.iter().map(|(name, s)| {
                let mut row = vec![md_cell(name)];
                for sp in &splits {
                    let e = s.overall.get(sp).and_then(Acc::goal_error);
                    row.push(e.map_or("–".into(), |(m, _)| format!("{m:.1}")));
                    row.push(e.map_or("–".into(), |(_, m)| format!("{m:.1}")));
                }
                row
            }),
        );
    }
    if sets.iter().any(|(n, s)| {
        super::chart::follower_noise(n).is_some()
            || s.overall.values().any(|a| a.goal_error().is_some())
    }) {
        md += PAPER_ROWS;
    }
    md += "\n## Per task type\n\n| Rollouts | Split | Task type | Action F1 | Nav SR | SR | GC | PLW-SR | PLW-GC |\n|---|---|---|---|---|---|---|---|---|\n";
    for (name, s) in sets {
        let name = &md_cell(name);
        for (split, tasks) in &s.by_task {
            for (task, a) in tasks {
                let m = a.metrics();
                md += &format!(
                    "| {name} | {split} | {task} | {} | {} | {} | {} | {} | {} |\n",
                    cell(&m["action_f1"]),
                    cell(&m["nav_sr"]),
                    cell(&m["sr"]),
                    cell(&m["gc"]),
                    cell(&m["plw_sr"]),
                    cell(&m["plw_gc"])
                );
            }
        }
    }
    md += "\n## Per subgoal type (subgoal mode)\n\n| Rollouts | Split | Subgoal type | Units | SR | PLW-SR |\n|---|---|---|---|---|---|\n";
    for (name, s) in sets {
        let name = &md_cell(name);
        for (split, a) in &s.overall {
            for (t, (n, succ, w, e)) in &a.by_subgoal {
                let sr = if *n > 0 {
                    json!(*succ as f64 / *n as f64)
                } else {
                    Value::Null
                };
                let plw = if *e > 0 {
                    json!(w / *e as f64)
                } else {
                    Value::Null
                };
                md += &format!(
                    "| {name} | {split} | {t} | {n} | {} | {} |\n",
                    cell(&sr),
                    cell(&plw)
                );
            }
        }
    }
    md += "\n## Left out\n\n| Rollouts | Rejected lines | Skipped units |\n|---|---|---|\n";
    for (name, s) in sets {
        let name = &md_cell(name);
        let skipped: Vec<String> = s.skipped.iter().map(|(k, v)| format!("{k} {v}")).collect();
        md += &format!(
            "| {name} | {} | {} |\n",
            s.rejected,
            if skipped.is_empty() {
                "none".into()
            } else {
                skipped.join(", ")
            }
        );
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(mode: &str, split: &str) -> UnitScore {
        UnitScore {
            mode: mode.into(),
            split: split.into(),
            task_type: "pick_two_obj_and_place".into(),
            status: "ok".into(),
            ..UnitScore::default()
        }
    }

    #[test]
    fn plw_and_micro_gc() {
        let mut s = SetAcc::default();
        // Two nav units: one success (spl 0.5, expert 10), one failure (expert 30).
        let mut a = unit("subgoal", "valid_seen");
        a.subgoal_type = Some("GotoLocation".into());
        a.success = Some(true);
        a.spl = Some(0.5);
        a.expert_pl = Some(10);
        let mut b = a.clone();
        b.success = Some(false);
        b.spl = Some(0.0);
        b.expert_pl = Some(30);
        s.add(&a);
        s.add(&b);
        // Goal units: 1/2 and 4/4 conditions: micro GC = 5/6.
        let mut g1 = unit("goal", "valid_seen");
        g1.gc_met = Some(1);
        g1.gc_total = Some(2);
        g1.success = Some(false);
        g1.spl = Some(0.0);
        g1.pl = Some(10);
        g1.expert_pl = Some(10);
        let mut g2 = g1.clone();
        g2.gc_met = Some(4);
        g2.gc_total = Some(4);
        g2.success = Some(true);
        g2.spl = Some(1.0);
        s.add(&g1);
        s.add(&g2);
        let mut skipped = unit("subgoal", "valid_seen");
        skipped.status = "no_success_given".into();
        s.add(&skipped);
        let m = s.overall["valid_seen"].metrics();
        assert_eq!(m["nav_sr"], 0.5);
        // PLW: (0.5 * 10 + 0 * 30) / 40.
        assert_eq!(m["nav_plw_sr"], 5.0 / 40.0);
        assert_eq!(m["gc"], 5.0 / 6.0);
        assert_eq!(m["sr"], 0.5);
        // PLW-GC: (0.5 * 1 * 10 + 1 * 1 * 10) / 20.
        assert_eq!(m["plw_gc"], 0.75);
        assert_eq!(m["action_f1"], Value::Null);
        assert_eq!(s.skipped["no_success_given"], 1);
        let md = metrics_markdown(&[("expert".into(), s)]);
        assert!(
            md.contains("| expert | – | – | – | – | 50.0 | – | 12.5 |"),
            "{md}"
        );
    }
}
