#!/usr/bin/env python3
"""Mock autopilot for skyrelay's tests: a MAVLink 2 vehicle on a raw UDP socket.

It speaks the vehicle side of the mission protocol the way ArduPilot Copter or PX4 do on the
wire (personality flag), streams telemetry, accepts arm / mode / takeoff commands, and flies a
point-mass vehicle (AUTO follows the uploaded mission, GUIDED follows
SET_POSITION_TARGET_LOCAL_NED).  Faults are injected on the datagrams in both directions.
pymavlink is used only to encode and decode messages; the socket, the timing and the faults
are ours.  The code is split by concern under sitl/mock/ (see its __init__.py); this file is
the entry point.  See sitl/README.md for every flag, for what was checked against the real
autopilots, and for where the mock still differs from them.
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from mock.vehicle import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
