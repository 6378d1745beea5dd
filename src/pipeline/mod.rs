//! Stage runners: each turns a validated config into outputs under `OUT`
//! and a run report.

pub mod labels;
pub mod progress;
pub mod report;
