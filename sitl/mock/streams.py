"""Telemetry streams at their intervals, REQUEST_MESSAGE answers, NAMED_VALUE_FLOAT link
estimates and the --state file."""

import json
import math
import os

from .consts import AUTO, BRAKE, GUIDED, LAND, LOITER, RTL, STABILIZE, now
from .geo import vnorm


class Streams:
    def heartbeat_msg(self):
        base = 1 | 16 | (128 if self.armed else 0)
        if self.behaviour in (AUTO, GUIDED):
            base |= 4 | 8
        status = 4 if self.armed else 3
        ap = 3 if self.ap else 12
        return self.tx.heartbeat_encode(2, ap, base, self.mode, status, 3)

    def send_stream(self, mid, addr=None):
        geo = self.geo
        if mid == 0:
            if self.a.heartbeat_stop_after is not None and now() - self.t0 >= self.a.heartbeat_stop_after:
                return
            self.send(self.heartbeat_msg(), addr)
            self.hb_mode_sent = self.mode
        elif mid == 1:
            self.send(self.tx.sys_status_encode(0x20000F, 0x20000F, 0x20000F, 200, 12600, 1000, 90,
                                                0, 0, 0, 0, 0, 0), addr)
        elif mid == 33:
            lat, lon = geo.e7_from_ne(self.pos[0], self.pos[1])
            hdg = 65535
            if vnorm(self.vel[:2]) > 0.2:
                hdg = int(math.degrees(math.atan2(self.vel[1], self.vel[0])) % 360 * 100)
            self.send(self.tx.global_position_int_encode(
                self.boot_ms(), lat, lon, int((geo.alt - self.pos[2]) * 1000),
                int(-self.pos[2] * 1000), int(self.vel[0] * 100), int(self.vel[1] * 100),
                int(self.vel[2] * 100), hdg), addr)
        elif mid == 32:
            self.send(self.tx.local_position_ned_encode(self.boot_ms(), *self.pos, *self.vel), addr)
        elif mid == 42:
            self.send_mission_current(addr)
        elif mid == 245:
            self.send(self.tx.extended_sys_state_encode(0, 1 if self.landed else 2), addr)
        elif mid == 74:
            self.send(self.tx.vfr_hud_encode(0.0, vnorm(self.vel[:2]), 0, 50, -self.pos[2],
                                             -self.vel[2]), addr)
        elif mid == 148:
            # MISSION_FLOAT, MISSION_INT, COMMAND_INT, SET_POSITION_TARGET_LOCAL_NED,
            # SET_POSITION_TARGET_GLOBAL_INT, MAVLINK2
            caps = 1 | 4 | 8 | 128 | 256 | 8192
            self.send(self.tx.autopilot_version_encode(
                caps, 0x04060000, 0, 0, 0, [0] * 8, [0] * 8,
                [0] * 8, 0, 0, self.a.sysid), addr)
        elif mid == 49:
            self.send(self.tx.gps_global_origin_encode(geo.lat_e7, geo.lon_e7, int(geo.alt * 1000),
                                                       int(now() * 1e6)), addr)
        elif mid == 242:
            self.send(self.tx.home_position_encode(geo.lat_e7, geo.lon_e7, int(geo.alt * 1000),
                                                   0, 0, 0, [1, 0, 0, 0], 0, 0, 0), addr)

    def streams(self):
        t = now()
        # ArduCopter 4.5.7 announces every mode change at once with an extra HEARTBEAT on all
        # its links (a few ms after the COMMAND_ACK when commanded; the 1 Hz schedule goes on
        # unshifted), but not an arming or a disarm; PX4 1.14 shows either only in its next
        # 1 Hz HEARTBEAT (both measured on the SITL builds, session 22).
        if self.ap and self.hb_mode_sent not in (None, self.mode) and self.intervals.get(0) is not None:
            self.send_stream(0)
        for mid, iv in self.intervals.items():
            if iv is None:
                continue
            due = self.next_due.get(mid, t)
            if t >= due:
                self.send_stream(mid)
                self.next_due[mid] = max(due + iv, t - iv)  # no burst after a stall
        # NAMED_VALUE_FLOAT link estimates
        sched = self.a.schedule
        while self.est_next < len(sched) and t - self.t0 >= sched[self.est_next][0]:
            _, name, val = sched[self.est_next]
            self.est_latest[name] = val
            self.est_next += 1
            self.send(self.tx.named_value_float_encode(self.boot_ms(), name.encode(), val))
            self.est_due = t + 1.0
        if self.est_latest and t >= self.est_due:
            for name, val in self.est_latest.items():
                self.send(self.tx.named_value_float_encode(self.boot_ms(), name.encode(), val))
            self.est_due = t + 1.0

    def write_state(self):
        t = now()
        if not self.a.state or t < self.state_due:
            return
        self.state_due = t + 0.2
        st = {"t": t, "armed": self.armed, "custom_mode": self.mode,
              "behaviour": {STABILIZE: "STABILIZE", AUTO: "AUTO", GUIDED: "GUIDED",
                            LOITER: "LOITER", RTL: "RTL", LAND: "LAND",
                            BRAKE: "BRAKE"}.get(self.behaviour, str(self.behaviour)),
              "landed": self.landed, "pos_ned": self.pos, "vel_ned": self.vel,
              "current": self.current, "mission_state": self.mission_state,
              "uploading": self.up is not None, "uploads_accepted": self.uploads_accepted,
              "restarts_total": self.restarts_total,
              "opaque_id": self.opaque_id(), "wp_speed": self.wp_speed,
              "pilot_events": self.pilot_events,
              # NaN (PX4's "keep the heading" yaw) as null, as in the --log file: valid JSON
              "mission": [{k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                           for k, v in dict(it, seq=i).items()}
                          for i, it in enumerate(self.mission)]}
        tmp = self.a.state + ".tmp"
        with open(tmp, "w") as f:
            json.dump(st, f)
        os.replace(tmp, self.a.state)
