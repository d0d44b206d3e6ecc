"""The flight model: a point mass with a first-order velocity loop, guidance per mode (GUIDED
setpoints, AUTO missions, RTL, LAND, hold), wind drift and auto-disarm."""

import math
import sys

from .consts import (
    AUTO, CMD_DO_CHANGE_SPEED, CMD_NAV_DELAY, CMD_NAV_LAND, CMD_NAV_LOITER_TIME,
    CMD_NAV_LOITER_UNLIM, CMD_NAV_RTL, CMD_NAV_SPLINE_WAYPOINT, CMD_NAV_TAKEOFF,
    CMD_NAV_WAYPOINT, DISARM_DELAY_S, GUIDED, GUID_TIMEOUT_S, LAND, POS_P, PX4_DISARM_PRFLT_S,
    PX4_MAIN_AUTO, PX4_OFFBOARD_LOSS_S, PX4_REACHED_COPIES, PX4_SUB_LOITER, PX4_SUB_RTL,
    PX4_SUB_TAKEOFF, RTL, RTL_ALT_M, SCURVE_ACCEL_MPS2, SCURVE_JERK_MPS3,
    SPEED_DN_MPS, SPEED_UP_MPS, WPNAV_RADIUS_M,
    WPNAV_SPEED_MPS, now,
)
from .geo import vnorm, vclamp


class FlightModel:
    def first_nav(self):
        start = 1 if self.ap else 0
        for i in range(start, len(self.mission)):
            if self.mission[i]["command"] < 100 or self.mission[i]["command"] in (CMD_NAV_DELAY,):
                return i
        return None

    def wpnav_stopping_point(self):
        """ArduPilot's AC_PosControl stopping point, where a restarted leg starts again:
        AP_Math stopping_distance with PSC_POSXY_P = 1 /s and WPNAV_ACCEL 2.5 m/s^2 (from
        9.8 m/s: 20.5 m ahead; the vehicle stopped 0.3 m from it on ArduCopter 4.5.7 SITL)."""
        v = vnorm(self.vel[:2])
        a, p = SCURVE_ACCEL_MPS2, 1.0
        if v <= 0:
            return list(self.pos)
        d = v / p if v < a / p else 0.5 * a / (p * p) + v * v / (2 * a)
        return [self.pos[0] + self.vel[0] / v * d, self.pos[1] + self.vel[1] / v * d, self.pos[2]]

    def stopping_point(self):
        v = vnorm(self.vel[:2])
        d = v * v / (2 * self.a.a_max) if v > 0 else 0.0
        if v > 0:
            return [self.pos[0] + self.vel[0] / v * d, self.pos[1] + self.vel[1] / v * d, self.pos[2]]
        return list(self.pos)

    def approach(self, target, speed, brake=True):
        """Velocity command towards target at speed, slowing down to stop there if brake."""
        d = [target[i] - self.pos[i] for i in range(3)]
        dist = vnorm(d)
        if dist < 1e-6:
            return [0.0, 0.0, 0.0]
        s = speed
        if brake:
            s = min(s, POS_P * dist, math.sqrt(2 * 0.8 * self.a.a_max * dist))
        return [c / dist * s for c in d]

    def guidance(self, t):
        """(velocity command, acceleration feed-forward) for the current behaviour."""
        zero = [0.0, 0.0, 0.0]
        b = self.behaviour
        if not self.armed:
            return zero, zero
        if self.takeoff_target is not None:
            tgt = self.takeoff_target
            if abs(self.pos[2] - tgt[2]) < 0.5:
                self.hold = list(tgt)
                self.takeoff_target = None
                if not self.ap and self.mode == (PX4_MAIN_AUTO << 16) | (PX4_SUB_TAKEOFF << 24):
                    self.mode = (PX4_MAIN_AUTO << 16) | (PX4_SUB_LOITER << 24)
            else:
                return self.approach(tgt, SPEED_UP_MPS), zero
        if b == GUIDED:
            sp = self.sp
            if sp is None:
                return self.approach(self.hold, self.wp_speed), zero
            timeout = GUID_TIMEOUT_S if self.ap else PX4_OFFBOARD_LOSS_S
            age = t - sp["t"]
            if age > timeout:
                if not sp.get("frozen"):
                    dt = timeout
                    if sp["pos"] is not None:
                        # ArduPilot zeroes the velocity/acceleration targets and its shaper
                        # brings the moving target to rest: hold at the target's stopping point
                        vel = sp["vel"] or zero
                        acc = sp["acc"] or zero
                        tgt = [sp["pos"][i] + vel[i] * dt + 0.5 * acc[i] * dt * dt
                               for i in range(3)]
                        vt = [vel[i] + acc[i] * dt for i in range(3)]
                        sh = vnorm(vt[:2])
                        stop = sh / (2 * self.a.a_max)
                        self.hold = [tgt[0] + vt[0] * stop, tgt[1] + vt[1] * stop, tgt[2]]
                    else:
                        self.hold = self.stopping_point()
                    sp["frozen"] = True
                return self.approach(self.hold, self.a.v_max), zero
            acc = sp["acc"] or zero
            vel = [(sp["vel"] or zero)[i] + acc[i] * age for i in range(3)]
            if sp["pos"] is not None:
                tgt = [sp["pos"][i] + (sp["vel"] or zero)[i] * age + 0.5 * acc[i] * age * age
                       for i in range(3)]
                vcmd = [vel[i] + POS_P * (tgt[i] - self.pos[i]) for i in range(3)]
            else:
                vcmd = vel
            return vcmd, acc
        if b == AUTO:
            return self.auto_guidance(t), zero
        if b == RTL:
            return self.rtl_guidance(), zero
        if b == LAND:
            return [POS_P * (self.hold[0] - self.pos[0]), POS_P * (self.hold[1] - self.pos[1]),
                    SPEED_DN_MPS], zero
        return self.approach(self.hold, self.wp_speed), zero  # LOITER, BRAKE, STABILIZE

    def rtl_guidance(self):
        alt = -self.pos[2]
        if self.rtl_phase == "climb":
            if alt >= RTL_ALT_M - 0.5 or self.landed:
                self.rtl_phase = "return"
                self.rtl_alt = max(alt, RTL_ALT_M)
            else:
                return self.approach([self.pos[0], self.pos[1], -RTL_ALT_M], SPEED_UP_MPS)
        if self.rtl_phase == "return":
            tgt = [0.0, 0.0, -self.rtl_alt]
            if vnorm([tgt[i] - self.pos[i] for i in range(3)]) < WPNAV_RADIUS_M:
                self.rtl_phase = "land"
                self.hold = [0.0, 0.0, 0.0]
            return self.approach(tgt, self.wp_speed)
        return [POS_P * (0 - self.pos[0]), POS_P * (0 - self.pos[1]), SPEED_DN_MPS]

    def next_nav(self, t):
        """Advance through the mission from self.current; DO items run on the way."""
        while self.current < len(self.mission):
            it = self.mission[self.current]
            cmd = it["command"]
            if cmd == CMD_DO_CHANGE_SPEED:
                if it["param2"] > 0:
                    self.wp_speed = min(it["param2"], self.a.v_max)
                elif it["param2"] == -2:
                    self.wp_speed = min(WPNAV_SPEED_MPS, self.a.v_max)
                self.item_reached(self.current)  # both stacks report DO items reached too
                self.current += 1
                continue
            if cmd in (CMD_NAV_WAYPOINT, CMD_NAV_TAKEOFF, CMD_NAV_LOITER_TIME, CMD_NAV_LAND,
                       CMD_NAV_RTL, CMD_NAV_SPLINE_WAYPOINT, CMD_NAV_LOITER_UNLIM, CMD_NAV_DELAY):
                tgt = self.geo.item_ned(it)
                if cmd == CMD_NAV_TAKEOFF:
                    tgt = [self.pos[0], self.pos[1], -(it["z"] if it["frame"] not in (0, 5)
                                                      else it["z"] - self.geo.alt)]
                    self.landed = False
                elif tgt is None and cmd in (CMD_NAV_WAYPOINT, CMD_NAV_LOITER_TIME,
                                             CMD_NAV_LOITER_UNLIM, CMD_NAV_SPLINE_WAYPOINT):
                    tgt = list(self.pos)  # no location: here
                elif cmd == CMD_NAV_LAND and tgt is None:
                    tgt = [self.pos[0], self.pos[1], 0.0]
                if tgt is not None and it["frame"] in (0, 3, 5, 6, 10, 11) and it["z"] == 0 \
                        and cmd in (CMD_NAV_WAYPOINT, CMD_NAV_SPLINE_WAYPOINT):
                    tgt[2] = self.pos[2]  # ArduPilot: alt 0 keeps the current altitude
                hold = it["param1"] if cmd in (CMD_NAV_WAYPOINT, CMD_NAV_LOITER_TIME,
                                               CMD_NAV_DELAY) else 0.0
                radius = WPNAV_RADIUS_M
                if not self.ap and cmd == CMD_NAV_WAYPOINT and it["param2"] > 0:
                    radius = it["param2"]
                restart_sp, self.leg_restart_sp = self.leg_restart_sp, None
                self.nav = dict(seq=self.current, cmd=cmd, tgt=tgt, hold=max(0.0, hold),
                                radius=radius, reached_t=None, phase="go",
                                restart_sp=restart_sp if cmd == CMD_NAV_WAYPOINT else None)
                self.send_mission_current()
                return
            self.current += 1  # unmodelled command: skipped
        self.nav = None
        if self.mission_state != "complete":
            self.mission_state = "complete"
            self.current = max(0, len(self.mission) - 1)
            last = self.last_nav_tgt
            if last is not None and vnorm([last[i] - self.pos[i] for i in range(3)]) <= WPNAV_RADIUS_M:
                self.hold = list(last)  # at rest on the last waypoint: loiter there
            else:
                self.hold = self.stopping_point()
            self.send_mission_current()

    def has_later_nav(self, seq):
        for i in range(seq + 1, len(self.mission)):
            if self.mission[i]["command"] in (CMD_NAV_WAYPOINT, CMD_NAV_SPLINE_WAYPOINT):
                return self.mission[seq]["param1"] <= 0
            if self.mission[i]["command"] < 100:
                return False
        return False

    def auto_guidance(self, t):
        if self.mission_state in ("complete", "stopped"):
            return self.approach(self.hold, self.wp_speed)
        if self.ap and not self.auto_armed:
            if self.landed:
                # ArduCopter: armed in AUTO on the ground it waits for MISSION_START (or
                # throttle); unstarted it disarms after DISARM_DELAY
                return [0.0, 0.0, 0.0]
            self.auto_armed = True
        if self.nav is None:
            self.mission_state = "started"
            self.next_nav(t)
            if self.nav is None:
                return self.approach(self.hold, self.wp_speed)
        nav = self.nav
        cmd = nav["cmd"]
        if cmd == CMD_NAV_RTL:
            self.mode = RTL if self.ap else ((PX4_MAIN_AUTO << 16) | (PX4_SUB_RTL << 24))
            self.enter_behaviour(RTL)
            return [0.0, 0.0, 0.0]
        if cmd == CMD_NAV_LAND:
            if self.landed and self.pos[2] >= -0.05:
                self.reached(nav, t)
                return [0.0, 0.0, 0.0]
            tg = nav["tgt"]
            return [POS_P * (tg[0] - self.pos[0]), POS_P * (tg[1] - self.pos[1]), SPEED_DN_MPS]
        if cmd == CMD_NAV_LOITER_UNLIM:
            return self.approach(nav["tgt"], self.wp_speed)
        tgt = nav["tgt"]
        if nav["reached_t"] is None:
            d = vnorm([tgt[i] - self.pos[i] for i in range(3)])
            if cmd == CMD_NAV_TAKEOFF:
                if abs(self.pos[2] - tgt[2]) < 1.0:
                    nav["reached_t"] = t
                    self.item_reached(nav["seq"])
                else:
                    return self.approach(tgt, SPEED_UP_MPS)
            else:
                brake = not self.has_later_nav(nav["seq"])
                # reached inside WPNAV_RADIUS (ArduPilot tests its moving target, which leads
                # the vehicle; the mock tests the vehicle itself, a little earlier for a
                # waypoint it stops at)
                sp = nav.get("restart_sp")
                if sp is not None:
                    # A restarted leg: WPNAV brakes to its stopping point, then sets off
                    # from rest along a new S-curve
                    if vnorm([sp[i] - self.pos[i] for i in range(2)]) > 0.5 and \
                            vnorm(self.vel[:2]) > 0.5:
                        return self.approach(sp, self.wp_speed)
                    nav["restart_sp"] = None
                    self.sc_v, self.sc_a = 0.0, 0.0
                if d <= nav["radius"]:
                    nav["reached_t"] = t
                    if not self.ap:
                        self.item_reached(nav["seq"])
                else:
                    return self.approach(tgt, self.leg_speed(nav, t), brake=brake)
        if t - nav["reached_t"] >= nav["hold"]:
            if self.ap:
                # ArduCopter 4.5.7 SITL: MISSION_ITEM_REACHED (and "Reached command #N") when
                # the item completes, after its hold (3 s hold: 5.3 s after "Mission: 2 WP")
                self.item_reached(nav["seq"])
            self.last_nav_tgt = list(tgt)
            self.current = nav["seq"] + 1
            self.nav = None
            self.next_nav(t)
            if self.nav is not None:
                return self.auto_guidance(t)
            return self.approach(self.hold, self.wp_speed)
        return self.approach(tgt, self.wp_speed)

    def leg_speed(self, nav, t):
        """The leg's commanded speed: WPNAV's; on ArduPilot changed along an S-curve
        (scurve_speed), from rest again after a restart mid-leg."""
        want = self.wp_speed
        if not self.ap:
            # PX4 1.14 SIH holds 95-98 % of a mission's commanded speed (--speed-efficiency).
            want *= self.a.speed_efficiency
        return self.scurve_speed(want, t) if self.ap else want

    def scurve_speed(self, want, t):
        """ArduCopter's S-curve legs change speed jerk-limited (WPNAV_JERK 1 m/s^3, WPNAV_ACCEL
        2.5 m/s^2): 0 -> 10 m/s took 6.8 s on ArduCopter 4.5.7 SITL, where this mock's own
        acceleration limit alone would take 2 s. Restarts from the vehicle's speed after a
        stop."""
        dt = t - self.sc_t if self.sc_t is not None else 0.0
        self.sc_t = t
        ground = vnorm(self.vel[:2])
        if dt <= 0 or dt > 0.5 or self.sc_v > ground + 1.5:
            self.sc_v, self.sc_a = min(self.sc_v, ground), 0.0
        dv = want - self.sc_v
        a_d = math.copysign(min(SCURVE_ACCEL_MPS2, math.sqrt(2 * SCURVE_JERK_MPS3 * abs(dv))), dv)
        j = SCURVE_JERK_MPS3 * dt
        self.sc_a += max(-j, min(j, a_d - self.sc_a))
        self.sc_v += self.sc_a * dt
        if (want - self.sc_v) * dv <= 0:
            self.sc_v, self.sc_a = want, 0.0
        return max(0.0, self.sc_v)

    def reached(self, nav, t):
        self.item_reached(nav["seq"])
        self.current = nav["seq"] + 1
        self.nav = None
        self.next_nav(t)

    def item_reached(self, seq):
        if self.ap:
            # ArduPilot queues one deferred MISSION_ITEM_REACHED: a NAV item and the DO items
            # run right after it in the same step report only the last seq
            self.reached_pending = seq
            return
        for k in range(PX4_REACHED_COPIES):
            self.schedule(now() + 0.1 * k, self.send_reached, seq)

    def send_reached(self, seq):
        self.send(self.tx.mission_item_reached_encode(seq))

    def flush_reached(self):
        if self.reached_pending is not None:
            seq, self.reached_pending = self.reached_pending, None
            self.send_reached(seq)

    def sim_step(self):
        self.sim_step_physics()
        self.flush_reached()

    def sim_step_physics(self):
        t = now()
        # --clock-rate: the physics advances on the vehicle's clock (PX4 SIH lockstep).
        dt = min(max(t - self.last_sim, 0.0), 0.2) * self.a.clock_rate
        self.last_sim = t
        if dt <= 0:
            return
        a = self.a
        vcmd, aff = self.guidance(t)
        # vertical speed limits (NED: negative z is up)
        vcmd = list(vcmd)
        vcmd[2] = max(-SPEED_UP_MPS, min(SPEED_DN_MPS, vcmd[2]))
        h = vclamp(vcmd[:2], a.v_max)
        vcmd[0], vcmd[1] = h
        acc = [aff[i] + (vcmd[i] - self.vel[i]) / a.lag_s for i in range(3)]
        ah = vclamp(acc[:2], a.a_max)
        acc = [ah[0], ah[1], max(-a.a_max, min(a.a_max, acc[2]))]
        self.vel = [self.vel[i] + acc[i] * dt for i in range(3)]
        vh = vclamp(self.vel[:2], a.v_max)
        self.vel = [vh[0], vh[1], max(-SPEED_UP_MPS, min(SPEED_DN_MPS, self.vel[2]))]
        drift = [0.0, 0.0]
        if not self.landed and t - self.t0 >= a.wind_after:
            drift = list(a.wind_ne)
        if not self.armed:
            self.vel = [0.0, 0.0, 0.0]
            return
        self.pos[0] += (self.vel[0] + drift[0]) * dt
        self.pos[1] += (self.vel[1] + drift[1]) * dt
        self.pos[2] += self.vel[2] * dt
        if self.pos[2] >= 0.0:
            self.pos[2] = 0.0
            if self.vel[2] >= 0:
                self.vel = [0.0, 0.0, 0.0]
                if not self.landed:
                    self.landed = True
                    self.landed_since = t
                    if self.behaviour in (LAND, RTL) or (self.nav and self.nav["cmd"] == CMD_NAV_LAND):
                        self.disarm()
                        return
        elif self.pos[2] < -0.3:
            self.landed = False
        if self.armed and self.landed and self.takeoff_target is None and \
                not (self.behaviour == AUTO and self.nav is not None and
                     (self.auto_armed or not self.ap)) and \
                t - self.landed_since > (DISARM_DELAY_S if self.ap else PX4_DISARM_PRFLT_S):
            # ArduCopter DISARM_DELAY, PX4 COM_DISARM_PRFLT: armed on the ground, not taking off
            sys.stderr.write("mock: auto-disarm (DISARM_DELAY / COM_DISARM_PRFLT)\n")
            self.disarm()
