//! The planner: SCA over Clarabel (paper Section III), baselines and exact scoring.

use crate::config::Mission;
use crate::trajectory::Plan;

/// Why planning failed.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("the planner is not built yet")]
    NotBuilt,
}

/// Plans the mission's scheme and returns the plan with its exact score.
pub fn make_plan(_mission: &Mission) -> Result<Plan, PlanError> {
    Err(PlanError::NotBuilt)
}
