//! The runner: what a stage is ([`stage`]: the typed config trait and the
//! run context), the one episode driver every episode stage runs on
//! ([`driver`]), pipeline files ([`plan`]) and their runs ([`runner`]:
//! records, skipping, merging), fingerprints, the one-writer lock, shard
//! ranges, run reports, progress bars and malloc's mmap threshold
//! ([`memory`]). It never names a stage: the
//! binary hands it the registry (`plan::Commands`).

pub mod driver;
pub mod error;
pub mod fingerprint;
pub mod index;
pub mod lock;
pub mod memory;
pub mod plan;
pub mod progress;
pub mod report;
pub mod runner;
pub mod shard;
pub mod stage;
pub mod state;

pub use error::StageError;
