//! Time-stamped MISSION_ITEM_INT lists for ArduPilot Copter and PX4.
