//! ALFRED's data: `traj_data.json` types, the episode source, task names.

pub mod json;
pub mod layout;
pub mod object_id;
pub mod source;
pub mod task;
pub mod traj;
