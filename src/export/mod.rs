//! What the stages hand a person or another tool beside the tables: one
//! MCAP file per episode for Foxglove ([`mcap`]) and the dataset card,
//! `OUT/README.md` and `OUT/info.json` ([`card`]).

pub mod card;
pub mod mcap;
