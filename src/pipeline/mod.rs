//! Stage runners: each turns a validated config into outputs under `OUT`
//! and a run report.

pub mod args;
pub mod calibrate;
pub mod card;
pub mod eval;
pub mod fidelity;
pub mod labels;
pub mod mcap;
pub mod panoramas;
pub mod plan;
pub mod progress;
pub mod report;
pub mod rollouts;
pub mod runner;
pub mod shard;
pub mod show;
pub mod state;
