"""The parameter protocol as both SITLs answer it: PARAM_REQUEST_READ by name gets one
PARAM_VALUE; a name the autopilot does not have gets no answer at all; integers travel C-cast
in the float on ArduPilot and bytewise (the int's bits) on PX4. The values are the defaults
read from ArduCopter 4.5.7 and PX4 1.14 SIH SITL on 2026-12-16 (types as they report them),
overridable with --param NAME=VALUE. PX4's SIH_KDV / SIH_MASS (the simulator's drag) are
left out unless given with --param, as on a PX4 without the SIH module."""

import struct
import sys

from .consts import now

PARAM_TYPE_INT8 = 2
PARAM_TYPE_INT16 = 4
PARAM_TYPE_INT32 = 6
PARAM_TYPE_REAL32 = 9

ARDUCOPTER_PARAMS = {
    "WPNAV_SPEED": (1000.0, PARAM_TYPE_REAL32),
    "WPNAV_ACCEL": (250.0, PARAM_TYPE_REAL32),
    "WPNAV_SPEED_UP": (250.0, PARAM_TYPE_REAL32),
    "WPNAV_SPEED_DN": (150.0, PARAM_TYPE_REAL32),
    "WPNAV_JERK": (1.0, PARAM_TYPE_REAL32),
    "WPNAV_RADIUS": (200.0, PARAM_TYPE_REAL32),
    "ATC_INPUT_TC": (0.15, PARAM_TYPE_REAL32),
    "ATC_RATE_R_MAX": (0.0, PARAM_TYPE_REAL32),
    "ATC_RATE_P_MAX": (0.0, PARAM_TYPE_REAL32),
    "ATC_ACCEL_R_MAX": (110000.0, PARAM_TYPE_REAL32),
    "ATC_ACCEL_P_MAX": (110000.0, PARAM_TYPE_REAL32),
    "ANGLE_MAX": (3000, PARAM_TYPE_INT16),
    "FENCE_ENABLE": (0, PARAM_TYPE_INT8),
    "FENCE_TYPE": (7, PARAM_TYPE_INT8),
    "FENCE_RADIUS": (150.0, PARAM_TYPE_REAL32),
    "FENCE_ALT_MAX": (100.0, PARAM_TYPE_REAL32),
    "FENCE_ACTION": (1, PARAM_TYPE_INT8),  # RTL or Land (Copter 4.5's default)
    # the RC mode switch (sitl/ardupilot/copter.parm's FLTMODE1-6; read 2026-12-25)
    "FLTMODE1": (7, PARAM_TYPE_INT8),
    "FLTMODE2": (9, PARAM_TYPE_INT8),
    "FLTMODE3": (6, PARAM_TYPE_INT8),
    "FLTMODE4": (3, PARAM_TYPE_INT8),
    "FLTMODE5": (5, PARAM_TYPE_INT8),
    "FLTMODE6": (0, PARAM_TYPE_INT8),
    "FLTMODE_CH": (5, PARAM_TYPE_INT8),
    "RC_OVERRIDE_TIME": (3.0, PARAM_TYPE_REAL32),
    "SYSID_MYGCS": (255, PARAM_TYPE_INT16),
}

PX4_PARAMS = {
    "MPC_XY_VEL_MAX": (12.0, PARAM_TYPE_REAL32),
    "MPC_ACC_HOR": (3.0, PARAM_TYPE_REAL32),
    "MPC_Z_VEL_MAX_UP": (3.0, PARAM_TYPE_REAL32),
    "MPC_Z_VEL_MAX_DN": (1.5, PARAM_TYPE_REAL32),
    "MPC_TILTMAX_AIR": (45.0, PARAM_TYPE_REAL32),
    "GF_ACTION": (2, PARAM_TYPE_INT32),
    "GF_MAX_HOR_DIST": (0.0, PARAM_TYPE_REAL32),
    "GF_MAX_VER_DIST": (0.0, PARAM_TYPE_REAL32),
    "COM_RC_OVERRIDE": (1, PARAM_TYPE_INT32),  # read 2026-12-25: the sticks take over auto modes only
}

SIH_PARAMS = {"SIH_KDV": PARAM_TYPE_REAL32, "SIH_MASS": PARAM_TYPE_REAL32}


def parse_param_overrides(specs, ap, table=None):
    """--param NAME=VALUE (repeatable) onto the personality's table (or onto `table`):
    {name: (value, type)}."""
    table = dict(table if table is not None else ARDUCOPTER_PARAMS if ap else PX4_PARAMS)
    for spec in specs:
        name, sep, value = spec.partition("=")
        name = name.strip()
        if not sep or not name or len(name) > 16:
            raise ValueError(f"--param {spec!r}: expected NAME=VALUE, NAME at most 16 characters")
        v = float(value)
        ty = table.get(name, (None, SIH_PARAMS.get(name, PARAM_TYPE_REAL32)))[1]
        table[name] = (int(v) if ty != PARAM_TYPE_REAL32 else v, ty)
    return table


class Params:
    def param_schedule_update(self):
        """--param-at: a ground station's PARAM_SET, applied at its time (as both SITLs apply
        one at once; a changed fence takes effect at the next fence check, see fence_update)."""
        el = now() - self.t0
        while self.param_next < len(self.a.param_schedule) and el >= self.a.param_schedule[self.param_next][0]:
            _, spec = self.a.param_schedule[self.param_next]
            self.param_next += 1
            self.params = parse_param_overrides([spec], self.ap, self.params)
            sys.stderr.write(f"mock: PARAM_SET {spec}\n")
            self.pilot_events.append(dict(t=now(), event="param_set", param=spec))

    def on_PARAM_REQUEST_READ(self, m, addr):
        name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        if m.param_index >= 0:
            names = sorted(self.params)
            if m.param_index >= len(names):
                return
            name = names[m.param_index]
        entry = self.params.get(name)
        if entry is None:
            return  # both SITLs stay silent for a name they do not have
        value, ty = entry
        if ty != PARAM_TYPE_REAL32 and not self.ap:
            # PX4: the integer's bits in the float
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        else:
            wire = float(value)
        names = sorted(self.params)
        self.send(self.tx.param_value_encode(name.encode(), wire, ty, len(names),
                                             names.index(name)), addr)
