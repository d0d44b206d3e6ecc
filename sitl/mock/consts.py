"""Constants of the mock: MAVLink enums, ArduCopter/PX4 modes and default parameters."""

import os
import struct
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402,F401

MAV_MISSION_ACCEPTED = 0
MAV_MISSION_ERROR = 1
MAV_MISSION_UNSUPPORTED_FRAME = 2
MAV_MISSION_UNSUPPORTED = 3
MAV_MISSION_NO_SPACE = 4
MAV_MISSION_INVALID_SEQUENCE = 13
MAV_MISSION_DENIED = 14
MAV_MISSION_OPERATION_CANCELLED = 15

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4

CMD_NAV_WAYPOINT = 16
CMD_NAV_LOITER_UNLIM = 17
CMD_NAV_LOITER_TIME = 19
CMD_NAV_RTL = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_NAV_SPLINE_WAYPOINT = 82
CMD_NAV_DELAY = 93
CMD_DO_SET_MODE = 176
CMD_DO_CHANGE_SPEED = 178
CMD_DO_SET_MISSION_CURRENT = 224
CMD_COMPONENT_ARM_DISARM = 400
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_MISSION_START = 300

# ArduPilot Copter custom modes
STABILIZE, AUTO, GUIDED, LOITER, RTL, LAND, BRAKE = 0, 3, 4, 5, 6, 9, 17
AP_MODE_NAMES = {0: "STABILIZE", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                 9: "LAND", 16: "POSHOLD", 17: "BRAKE"}
# Internal behaviour for the ArduPilot modes we accept (ALT_HOLD/POSHOLD fly like LOITER here).
AP_MODES = {0: STABILIZE, 2: LOITER, 3: AUTO, 4: GUIDED, 5: LOITER, 6: RTL, 9: LAND,
            16: LOITER, 17: BRAKE}
AP_ARMABLE = {0, 2, 4, 5, 16}  # RTL, LAND, BRAKE, AUTO refuse arming ("Mode not armable")
AP_TAKEOFF_MODES = {4, 5, 2, 16}  # modes with has_user_takeoff()

# PX4 main/sub modes -> internal behaviour
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD = 1, 2, 3, 4, 6
PX4_SUB_TAKEOFF, PX4_SUB_LOITER, PX4_SUB_MISSION, PX4_SUB_RTL, PX4_SUB_LAND = 2, 3, 4, 5, 6

LOCATION_SCALING_FACTOR = 0.011131884502145034  # m per 1e-7 deg (ArduPilot AP_Math/location.h)
GUID_TIMEOUT_S = 3.0  # ArduCopter GUID_TIMEOUT default
PX4_OFFBOARD_LOSS_S = 1.0  # PX4 COM_OF_LOSS_T default
WPNAV_RADIUS_M = 2.0  # ArduCopter WPNAV_RADIUS default
WPNAV_SPEED_MPS = 5.0  # ArduCopter WPNAV_SPEED default (500 cm/s)
# ArduCopter 4.5.7's S-curve limits in AUTO: WPNAV_JERK (m/s^3), WPNAV_ACCEL (250 cm/s^2)
SCURVE_JERK_MPS3 = 1.0
SCURVE_ACCEL_MPS2 = 2.5
# ArduCopter 4.5.7 SITL, a leg restarted by a mission write at 8 m/s: WPNAV re-plans its
# S-curve from the stopping point at zero speed (2.6 m/s 3 s later, 3.6 m/s 5.5 s later); the
# mock restarts the leg's commanded speed from 0 at this rate
RESTART_RAMP_MPS2 = 0.65
SPEED_UP_MPS = 2.5  # WPNAV_SPEED_UP
SPEED_DN_MPS = 1.5  # WPNAV_SPEED_DN
POS_P = 1.0  # PSC_POSXY_P
RTL_ALT_M = 15.0
DISARM_DELAY_S = 10.0  # ArduCopter DISARM_DELAY: armed and landed without taking off

DEFAULT_INTERVALS = {0: 1.0, 1: 1.0, 32: 0.25, 33: 0.25, 42: 1.0, 245: 1.0}
STREAMABLE = set(DEFAULT_INTERVALS) | {74}
PX4_FIXED_STREAMS = {0, 42}  # PX4 1.14 refuses SET_MESSAGE_INTERVAL for HEARTBEAT, MISSION_CURRENT
PX4_REACHED_COPIES = 11  # PX4 1.14 sends MISSION_ITEM_REACHED 11 times, 0.1 s apart
PX4_DISARM_PRFLT_S = 10.0  # PX4 COM_DISARM_PRFLT: armed and not taken off

SIGNING_EPOCH = 1420070400  # 2015-01-01, MAVLink 2 signing timestamps are 10 us since then


def f32(x):
    return struct.unpack("<f", struct.pack("<f", x))[0]


def now():
    return time.time()

