//! Stage runners: each turns a validated config into outputs under `OUT`
//! and a run report.

pub mod calibrate;
pub mod card;
pub mod driver;
pub mod eval;
pub mod fidelity;
pub mod fingerprint;
pub mod labels;
pub mod lock;
pub mod mcap;
pub mod panoramas;
pub mod plan;
pub mod progress;
pub mod report;
pub mod rollouts;
pub mod runner;
pub mod shard;
pub mod show;
pub mod stage;
pub mod state;
