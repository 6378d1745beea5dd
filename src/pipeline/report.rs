//! The run report every stage keeps: counts per skip reason, every rejected
//! input with its path and reason, quirks, and the exit code.

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::{json, Value};

use crate::alfred::traj::Rejection;

/// Exit code of a clean run.
pub const EXIT_OK: u8 = 0;
/// Exit code of a failure (bad arguments, unwritable output, ...).
pub const EXIT_FAILURE: u8 = 1;
/// Exit code of a run that finished but rejected some input.
pub const EXIT_REJECTED: u8 = 3;

/// One rejected input.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RejectedInput {
    /// The file (and for line-based input, `file:line`).
    pub path: String,
    /// The reason code.
    pub reason: String,
    /// What exactly is wrong.
    pub detail: String,
}

/// Counts and errors of one stage run.
#[derive(Debug, Default)]
pub struct RunReport {
    /// Inputs read.
    pub read: u64,
    /// Inputs written to the outputs.
    pub written: u64,
    /// Expected skips by reason.
    pub skipped: BTreeMap<String, u64>,
    /// Rejected inputs by reason.
    pub rejected: BTreeMap<String, u64>,
    /// Every rejected input.
    pub errors: Vec<RejectedInput>,
    /// Known data quirks, counted (never change the exit code).
    pub quirks: BTreeMap<String, u64>,
}

impl RunReport {
    /// Records a skip or rejection; rejections are also printed to stderr
    /// through `print` (which a progress bar may wrap).
    pub fn record(&mut self, path: &Path, r: &Rejection, print: impl FnOnce(String)) {
        let name = r.reason.as_str().to_string();
        if r.reason.is_expected() {
            *self.skipped.entry(name).or_default() += 1;
        } else {
            *self.rejected.entry(name.clone()).or_default() += 1;
            print(format!(
                "alfred-prep: skipped {}: {}: {}",
                path.display(),
                name,
                r.detail
            ));
            self.errors.push(RejectedInput {
                path: path.display().to_string(),
                reason: name,
                detail: r.detail.clone(),
            });
        }
    }

    /// Adds `n` to a quirk counter.
    pub fn quirk(&mut self, name: &str, n: u64) {
        if n > 0 {
            *self.quirks.entry(name.to_string()).or_default() += n;
        }
    }

    /// 0 when nothing was rejected, 3 otherwise.
    pub fn exit_code(&self) -> u8 {
        if self.errors.is_empty() {
            EXIT_OK
        } else {
            EXIT_REJECTED
        }
    }

    /// The counts as manifest JSON.
    pub fn to_json(&self) -> Value {
        json!({
            "read": self.read,
            "written": self.written,
            "skipped": self.skipped,
            "rejected": self.rejected,
            "quirks": self.quirks,
            "errors": self.errors,
        })
    }

    /// "no_plan 971, task_filter 12" or "none".
    pub fn counts_text(counts: &BTreeMap<String, u64>) -> String {
        if counts.is_empty() {
            return "none".to_string();
        }
        counts
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::alfred::traj::Reason;

    #[test]
    fn expected_skips_keep_exit_zero() {
        let mut r = RunReport::default();
        let mut printed = Vec::new();
        r.record(
            Path::new("a"),
            &Rejection {
                reason: Reason::NoPlan,
                detail: String::new(),
            },
            |s| printed.push(s),
        );
        assert_eq!(r.exit_code(), EXIT_OK);
        assert!(printed.is_empty());
        r.record(
            Path::new("b/traj_data.json"),
            &Rejection {
                reason: Reason::InvalidJson,
                detail: "EOF".into(),
            },
            |s| printed.push(s),
        );
        assert_eq!(r.exit_code(), EXIT_REJECTED);
        assert_eq!(
            printed,
            vec!["alfred-prep: skipped b/traj_data.json: invalid_json: EOF"]
        );
        assert_eq!(RunReport::counts_text(&r.skipped), "no_plan 1");
    }
}
