"""COMMAND_LONG / COMMAND_INT / SET_MODE and guided setpoints: arm, mode, takeoff, mission
start, set-current, message intervals."""

import math

from .consts import (
    AP_ARMABLE, AP_MODE_NAMES, AP_TAKEOFF_MODES, AUTO, BRAKE, CMD_COMPONENT_ARM_DISARM,
    CMD_DO_CHANGE_SPEED, CMD_DO_SET_MISSION_CURRENT, CMD_DO_SET_MODE, CMD_MISSION_START,
    CMD_NAV_LAND, CMD_NAV_RTL,
    CMD_NAV_TAKEOFF, CMD_REQUEST_MESSAGE, CMD_SET_MESSAGE_INTERVAL, DEFAULT_INTERVALS, GUIDED,
    LAND, LOITER, MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_FAILED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED, PX4_FIXED_STREAMS, PX4_MAIN_AUTO, PX4_SUB_LAND, PX4_SUB_MISSION,
    PX4_SUB_RTL, PX4_SUB_TAKEOFF, RTL, STABILIZE, STREAMABLE, now,
)


class Commands:
    def on_COMMAND_LONG(self, m, addr):
        p = [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7]
        self.command(m, addr, m.command, p)

    def on_COMMAND_INT(self, m, addr):
        p = [m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z]
        self.command(m, addr, m.command, p)

    def command(self, m, addr, cmd, p):
        r = MAV_RESULT_UNSUPPORTED
        after = None
        if cmd == CMD_COMPONENT_ARM_DISARM:
            r = self.cmd_arm(p, addr)
        elif cmd == CMD_DO_SET_MODE:
            r = self.cmd_set_mode(int(p[0]), p[1], p[2])
        elif cmd == CMD_NAV_TAKEOFF:
            r = self.cmd_takeoff(p[6])
        elif cmd == CMD_DO_SET_MISSION_CURRENT and not self.ap:
            r = MAV_RESULT_UNSUPPORTED  # PX4 1.14: only the MISSION_SET_CURRENT message
        elif cmd == CMD_DO_SET_MISSION_CURRENT:
            seq = int(p[0])
            if seq == -1:
                seq = self.current
            if self.set_current(seq):
                r = MAV_RESULT_ACCEPTED
                after = self.send_mission_current
            else:
                r = MAV_RESULT_FAILED if self.ap else MAV_RESULT_DENIED
                self.statustext(3, f"Mission set current failed: {seq}", addr)
        elif cmd == CMD_DO_CHANGE_SPEED and not self.ap:
            # PX4 1.14 SIH: ACCEPTED, and the mission's cruise speed changes at once until the
            # next DO_CHANGE_SPEED item (the daemon's mission-mode pacing). ArduPilot's
            # answer is not checked: UNSUPPORTED here.
            if p[1] > 0:
                self.wp_speed = min(p[1], self.a.v_max)
            r = MAV_RESULT_ACCEPTED
        elif cmd == CMD_MISSION_START:
            r = self.cmd_set_mode_internal_auto()
            if r == MAV_RESULT_ACCEPTED and self.armed:
                self.auto_armed = True  # ArduCopter: MISSION_START lets AUTO take off
                if self.ap and self.mission_state in ("stopped", "complete"):
                    # ArduCopter: a mission not running resumes (stopped: at its current
                    # item; complete: from the first); a running one is left alone
                    if self.mission_state == "complete":
                        self.current = 1
                    self.mission_state = "started"
                    self.nav = None
        elif cmd == CMD_NAV_LAND:
            r = self.set_mode_ap(LAND) if self.ap else self.set_mode_px4(PX4_MAIN_AUTO, PX4_SUB_LAND)
        elif cmd == CMD_NAV_RTL:
            r = self.set_mode_ap(RTL) if self.ap else self.set_mode_px4(PX4_MAIN_AUTO, PX4_SUB_RTL)
        elif cmd == CMD_SET_MESSAGE_INTERVAL:
            r = self.cmd_interval(int(p[0]), p[1])
        elif cmd == CMD_REQUEST_MESSAGE:
            mid = int(p[0])
            if mid in (0, 1, 32, 33, 42, 49, 148, 242, 245):
                r = MAV_RESULT_ACCEPTED
                after = lambda: self.send_stream(mid, addr)  # noqa: E731
            else:
                r = MAV_RESULT_FAILED
        self.command_ack(cmd, r, m, addr)
        if after:
            after()

    def cmd_arm(self, p, addr):
        if p[0] >= 0.5:
            if self.armed:
                return MAV_RESULT_ACCEPTED
            if self.arm_rejects < self.a.arm_reject:
                self.arm_rejects += 1
                self.statustext(3, "Preflight Fail: mock --arm-reject", addr)
                return MAV_RESULT_TEMPORARILY_REJECTED
            if self.ap and self.mode not in AP_ARMABLE and int(p[1]) != 2989:
                self.statustext(3, f"Arm: {AP_MODE_NAMES.get(self.mode, 'Mode')} mode not armable", addr)
                return MAV_RESULT_FAILED
            self.armed = True
            self.landed = True
            self.landed_since = now()
            self.pos[2] = 0.0
            self.hold = list(self.pos)
            if self.behaviour == AUTO:
                self.mission_state = "started"
            return MAV_RESULT_ACCEPTED
        if not self.armed:
            return MAV_RESULT_ACCEPTED
        if not self.landed and int(p[1]) != 21196:
            self.statustext(3, "Disarm: not landed", addr)
            return MAV_RESULT_FAILED
        self.disarm()
        return MAV_RESULT_ACCEPTED

    def disarm(self):
        self.armed = False
        self.auto_armed = False
        self.takeoff_target = None
        self.vel = [0.0, 0.0, 0.0]
        if self.pos[2] < 0:
            self.pos[2] = 0.0
        self.landed = True

    def cmd_set_mode(self, base, custom, sub):
        if not (base & 1):
            return MAV_RESULT_DENIED
        if self.ap:
            return self.set_mode_ap(int(custom))
        return self.set_mode_px4(int(custom), int(sub))

    def cmd_set_mode_internal_auto(self):
        if self.ap:
            return self.set_mode_ap(AUTO)
        return self.set_mode_px4(PX4_MAIN_AUTO, PX4_SUB_MISSION)

    def on_SET_MODE(self, m, addr):
        if m.target_system != self.a.sysid:
            return
        if not (m.base_mode & 1):
            r = MAV_RESULT_DENIED
        elif self.ap:
            r = self.set_mode_ap(int(m.custom_mode))
        else:
            r = self.set_mode_px4((m.custom_mode >> 16) & 0xFF, (m.custom_mode >> 24) & 0xFF)
        # ArduPilot answers SET_MODE with a COMMAND_ACK whose command is the message id (11)
        if self.ap:
            self.command_ack(11, r, m, addr)

    def enter_behaviour(self, b):
        if b == AUTO:
            if self.mission_state == "complete":
                self.current = 1 if self.ap else 0
                self.mission_state = "not_started"
            self.nav = None
            if self.armed:
                self.mission_state = "started"
        elif b in (LOITER, BRAKE, STABILIZE):
            self.hold = self.stopping_point()
        elif b == GUIDED:
            self.hold = self.stopping_point()
            self.sp = None
            self.takeoff_target = None
        elif b == RTL:
            self.rtl_phase = "climb"
        self.behaviour = b

    def cmd_takeoff(self, alt):
        if not (alt == alt) or alt <= 0:
            return MAV_RESULT_DENIED if self.ap else MAV_RESULT_FAILED
        if self.ap:
            if self.mode not in AP_TAKEOFF_MODES or not self.armed or not self.landed:
                return MAV_RESULT_FAILED
            self.takeoff_target = [self.pos[0], self.pos[1], -alt]
            self.auto_armed = True
            # still landed (for DISARM_DELAY, counted from arming) until it has left the ground
            if self.behaviour == GUIDED:
                self.sp = None
            return MAV_RESULT_ACCEPTED
        if not self.armed:
            return MAV_RESULT_DENIED
        self.mode = (PX4_MAIN_AUTO << 16) | (PX4_SUB_TAKEOFF << 24)
        self.enter_behaviour(LOITER)
        self.takeoff_target = [self.pos[0], self.pos[1], -alt]
        self.landed = False
        return MAV_RESULT_ACCEPTED

    def cmd_interval(self, mid, interval_us):
        if mid not in STREAMABLE or (not self.ap and mid in PX4_FIXED_STREAMS):
            return MAV_RESULT_FAILED
        if interval_us < 0:
            self.intervals[mid] = None
        elif interval_us == 0:
            self.intervals[mid] = DEFAULT_INTERVALS.get(mid)
        else:
            self.intervals[mid] = max(interval_us / 1e6, 0.01)
        self.next_due[mid] = now()
        return MAV_RESULT_ACCEPTED

    def on_SET_POSITION_TARGET_LOCAL_NED(self, m, addr):
        if m.coordinate_frame not in (1, 7):  # LOCAL_NED, LOCAL_OFFSET_NED
            return
        mask = m.type_mask
        pos = None if mask & 0b111 == 0b111 else [m.x, m.y, m.z]
        if pos is not None and m.coordinate_frame == 7:
            pos = [self.pos[i] + pos[i] for i in range(3)]
        vel = None if mask & 0b111000 == 0b111000 else [m.vx, m.vy, m.vz]
        acc = None if mask & 0b111000000 == 0b111000000 else [m.afx, m.afy, m.afz]
        self.set_setpoint(pos, vel, acc)

    def on_SET_POSITION_TARGET_GLOBAL_INT(self, m, addr):
        if m.coordinate_frame not in (0, 3, 5, 6):
            return
        mask = m.type_mask
        pos = None
        if mask & 0b111 != 0b111:
            n, e = self.geo.ne_from_e7(m.lat_int, m.lon_int)
            down = -(m.alt - self.geo.alt) if m.coordinate_frame in (0, 5) else -m.alt
            pos = [n, e, down]
        vel = None if mask & 0b111000 == 0b111000 else [m.vx, m.vy, m.vz]
        acc = None if mask & 0b111000000 == 0b111000000 else [m.afx, m.afy, m.afz]
        self.set_setpoint(pos, vel, acc)

    def set_setpoint(self, pos, vel, acc):
        vals = [v for part in (pos, vel, acc) if part for v in part]
        if any(not math.isfinite(v) for v in vals):
            return
        t = now()
        if self.sp is None or t - self.sp["t"] > 0.5:
            self.sp_first = t
        if self.behaviour != GUIDED:
            # not in GUIDED/OFFBOARD: ArduPilot ignores it; PX4 only notes the stream
            self.sp = dict(t=t, pos=pos, vel=vel, acc=acc) if not self.ap else None
            return
        if self.takeoff_target is not None and self.ap:
            # ArduCopter: a guided target sent during the takeoff climb replaces the takeoff
            # (one at ground level keeps it on the ground, where DISARM_DELAY disarms it)
            self.takeoff_target = None
        self.sp = dict(t=t, pos=pos, vel=vel, acc=acc)
