//! alfred-prep: prepares the ALFRED benchmark for training and evaluating
//! navigation (localisation) models, after Storks et al., "Are We There Yet?
//! Learning to Localize in Embodied Instruction Following".
//!
//! Data flow: `alfred` reads episodes, `replay` replays expert trajectories,
//! `labels` turns them into rows, `io` writes Parquet and the manifest,
//! `pipeline` runs stages; the binary's `cli` maps flags to stage configs.

pub mod alfred;
pub mod detect;
pub mod eval;
pub mod geometry;
pub mod io;
pub mod labels;
pub mod nav;
pub mod pipeline;
pub mod render;
pub mod replay;
pub mod scene;
pub mod schema;
