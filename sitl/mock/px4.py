"""PX4's personality: mavlink_mission.cpp's upload rules, and PX4's main/sub modes."""

from .consts import (
    AUTO, CMD_NAV_SPLINE_WAYPOINT, GUIDED, LAND, LOITER, MAV_MISSION_ACCEPTED,
    MAV_MISSION_ERROR, MAV_MISSION_NO_SPACE, MAV_MISSION_UNSUPPORTED,
    MAV_MISSION_UNSUPPORTED_FRAME, MAV_RESULT_ACCEPTED, MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED, PX4_MAIN_ALTCTL, PX4_MAIN_AUTO, PX4_MAIN_MANUAL, PX4_MAIN_OFFBOARD,
    PX4_MAIN_POSCTL, PX4_SUB_LAND, PX4_SUB_LOITER, PX4_SUB_MISSION, PX4_SUB_RTL,
    PX4_SUB_TAKEOFF, RTL, now,
)


GF_ACTION_HOLD, GF_ACTION_RTL, GF_ACTION_LAND = 2, 3, 5


class Px4Personality:
    def px4_fence_update(self):
        """PX4's geofence height (GF_MAX_VER_DIST, 0 = off) as PX4 1.14 SIH breached it
        (measured 2026-12-25 at 20 m, the limit lowered to 15 in flight, GF_ACTION 2): STATUSTEXT
        CRITICAL "Maximum altitude above home reached (15.00000)" 0.01-0.21 s after the PARAM_SET,
        then "Preflight Fail: Geofence violation" and "Failsafe activated", and from OFFBOARD
        AUTO.LOITER in the next 1 Hz HEARTBEAT (the texts only where a ground station is heard,
        see statustext). GF_ACTION 3 returns, 5 lands; the horizontal limit is not modelled."""
        p = self.params
        limit = float(p["GF_MAX_VER_DIST"][0])
        over = limit > 0 and self.armed and not self.landed and -self.pos[2] > limit
        if not over or self.fence_breached:
            self.fence_breached = over
            return
        self.fence_breached = True
        self.statustext(2, f"Maximum altitude above home reached ({limit:.5f})")
        self.statustext(2, "Preflight Fail: Geofence violation")
        sub = {GF_ACTION_HOLD: PX4_SUB_LOITER, GF_ACTION_RTL: PX4_SUB_RTL,
               GF_ACTION_LAND: PX4_SUB_LAND}.get(int(p["GF_ACTION"][0]))
        if sub is not None:
            self.statustext(2, "Failsafe activated")
            self.set_mode_px4(PX4_MAIN_AUTO, sub)
        self.pilot_events.append(dict(t=now(), event="fence_breach", custom_mode=self.mode))

    def px4_count(self, src, count, addr):
        if self.up is not None:
            if src == self.up["src"] and self.up["next"] == 0:
                self.up["t_recv"] = now()
                self.send_request()  # our request was lost, try again
                return
            self.statustext(2, "WPM: REJ. CMD: Busy", addr)
            self.mission_ack(src[0], src[1], MAV_MISSION_ERROR, addr)
            return
        if count > self.a.capacity:
            self.mission_ack(src[0], src[1], MAV_MISSION_NO_SPACE, addr)
            return
        if count == 0:
            self.mission = []
            self.mission_ack(src[0], src[1], MAV_MISSION_ACCEPTED, addr,
                             opaque_id=self.opaque_id())
            self.mission_changed()
            return
        self.up = dict(src=src, addr=addr, count=count, next=0, t_recv=now(), t_req=0.0,
                       items=[])
        self.send_request()
        self.px4_done = None

    def px4_item(self, m, src, addr, item, is_int):
        up = self.up
        if up is None:
            done = getattr(self, "px4_done", None)
            if done and src == done[0] and m.seq == done[1] - 1:
                # duplicate of the last item after completion: ACK again (lost final ACK)
                self.mission_ack(src[0], src[1], MAV_MISSION_ACCEPTED, addr,
                                 opaque_id=self.opaque_id())
                return
            self.statustext(2, "IGN MISSION_ITEM: No transfer", addr)
            self.mission_ack(src[0], src[1], MAV_MISSION_ERROR, addr)
            return
        if src != up["src"]:
            self.statustext(2, "IGN MISSION_ITEM: Busy", addr)
            self.mission_ack(src[0], src[1], MAV_MISSION_ERROR, addr)
            return
        if m.seq != up["next"]:
            return  # PX4 ignores out-of-sequence items silently
        err = self.px4_check(item, is_int)
        if err != MAV_MISSION_ACCEPTED:
            self.up = None
            self.mission_ack(src[0], src[1], err, addr)
            return
        up["items"].append(dict(item, current=0))
        up["t_recv"] = now()
        up["next"] += 1
        self.items_stored_total += 1
        if self.maybe_reboot():
            return
        if up["next"] >= up["count"]:
            self.mission = up["items"]  # atomic switch-over (inactive dataman slot)
            self.up = None
            self.px4_done = (src, m.seq + 1)
            self.mission_ack(src[0], src[1], MAV_MISSION_ACCEPTED, addr,
                             opaque_id=self.opaque_id())
            self.mission_changed()
            return
        self.send_request()

    def px4_check(self, it, is_int):
        frame, cmd = it["frame"], it["command"]
        if cmd == CMD_NAV_SPLINE_WAYPOINT:
            return MAV_MISSION_UNSUPPORTED
        if not is_int and frame in (5, 6):
            return MAV_MISSION_UNSUPPORTED_FRAME  # an _INT frame in a float MISSION_ITEM
        if frame in (0, 3, 5, 6):
            return MAV_MISSION_ACCEPTED
        if frame == 2:
            return MAV_MISSION_ACCEPTED
        return MAV_MISSION_UNSUPPORTED_FRAME

    def set_mode_px4(self, main, sub):
        if main == PX4_MAIN_AUTO and sub == PX4_SUB_MISSION:
            if not self.mission:
                return MAV_RESULT_TEMPORARILY_REJECTED
            b = AUTO
        elif main == PX4_MAIN_AUTO and sub in (PX4_SUB_LOITER, 0, 1):
            b = LOITER
        elif main == PX4_MAIN_AUTO and sub == PX4_SUB_RTL:
            b = RTL
        elif main == PX4_MAIN_AUTO and sub == PX4_SUB_LAND:
            b = LAND
        elif main == PX4_MAIN_AUTO and sub == PX4_SUB_TAKEOFF:
            if not self.armed:
                return MAV_RESULT_TEMPORARILY_REJECTED
            self.mode = (main << 16) | (sub << 24)
            self.enter_behaviour(LOITER)  # AUTO_TAKEOFF climbs (MIS_TAKEOFF_ALT 2.5 m), then holds
            self.takeoff_target = [self.pos[0], self.pos[1], -2.5]
            self.landed = False
            return MAV_RESULT_ACCEPTED
        elif main == PX4_MAIN_OFFBOARD:
            t = now()
            if self.sp is None or t - self.sp["t"] > 0.5 or t - self.sp_first < 1.0:
                return MAV_RESULT_TEMPORARILY_REJECTED  # needs a >2 Hz stream for ~1 s first
            b = GUIDED
            self.mode = main << 16
            keep = self.sp
            self.enter_behaviour(b)
            self.sp = keep
            return MAV_RESULT_ACCEPTED
        elif main in (PX4_MAIN_POSCTL, PX4_MAIN_ALTCTL, PX4_MAIN_MANUAL):
            b = LOITER
        else:
            return MAV_RESULT_UNSUPPORTED
        self.mode = (main << 16) | (sub << 24)
        self.enter_behaviour(b)
        return MAV_RESULT_ACCEPTED
