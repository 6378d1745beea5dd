//! The runner's error type: what stops a stage run as a whole (one bad
//! episode never does; it is recorded in the run report instead).

use crate::alfred::source::SourceError;
use crate::io::IoError;

/// Errors that stop a stage run.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// The input tree cannot be listed.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// An output cannot be written.
    #[error(transparent)]
    Io(#[from] IoError),
    /// The size table file named in the config cannot be used.
    #[error(transparent)]
    Sizes(#[from] crate::scene::sizes::SizeFileError),
    /// The `--atlas` file cannot be used.
    #[error(transparent)]
    Atlas(#[from] crate::scene::atlas::AtlasError),
    /// The stage's config cannot be written as JSON (for its record).
    #[error("the stage's configuration cannot be serialised: {0}")]
    Config(#[from] serde_json::Error),
    /// A stage's own failure (an external agent that broke the protocol).
    #[error(transparent)]
    Other(Box<dyn std::error::Error + Send + Sync>),
    /// The `--grid` file cannot be used.
    #[error(transparent)]
    Grid(#[from] crate::nav::GridError),
}
