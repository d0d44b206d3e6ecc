//! SET_POSITION_TARGET_LOCAL_NED streams sampled exactly from a plan.
