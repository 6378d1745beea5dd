//! alfred-prep: prepares the ALFRED benchmark for training and evaluating
//! navigation (localisation) models, after Storks et al., "Are We There Yet?
//! Learning to Localize in Embodied Instruction Following".
//!
//! Data flow: `alfred` reads episodes, `replay` replays expert trajectories,
//! `scene`, `render` and `detect` make the proxy world and its views,
//! `labels` and `eval` turn them into rows and metrics, `fit` learns the
//! proxy world from the data, `io` and `export` write Parquet, MCAP and the
//! dataset card, `pipeline` (the runner) runs `stages` (one per command);
//! the binary's `cli` maps flags to stage configs.

pub mod alfred;
pub mod detect;
pub mod eval;
pub mod export;
pub mod fit;
pub mod geometry;
pub mod io;
pub mod labels;
pub mod nav;
pub mod pipeline;
pub mod render;
pub mod replay;
pub mod scene;
pub mod schema;
pub mod stages;
