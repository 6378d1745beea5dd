//! The stages: one file per command, each a plain-data config (enums and
//! paths, `Serialize`, so its fingerprint is its config) whose `run` builds
//! what it needs. A stage uses the runner (`pipeline`) and the domain
//! modules below it, never another stage.

pub mod calibrate;
pub mod eval;
pub mod labels;
pub mod navigate;
pub mod panoramas;
pub mod rollouts;
pub mod show;
