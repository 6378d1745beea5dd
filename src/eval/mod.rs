//! Evaluating stored rollouts with ALFRED's metrics (SPEC section 5).

pub mod f1;
pub mod goal;
pub mod rollout;
