//! Evaluating stored rollouts with ALFRED's metrics (contract §5).

pub mod chart;
pub mod f1;
pub mod goal;
pub mod report;
pub mod rollout;
pub mod score;
