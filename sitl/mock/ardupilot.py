"""ArduCopter's personality: AP_Mission's upload rules and what it stores, and Copter's modes."""

from .consts import (
    AP_MODES, AUTO, CMD_DO_CHANGE_SPEED, CMD_NAV_TAKEOFF, CMD_NAV_WAYPOINT,
    MAV_MISSION_ACCEPTED, MAV_MISSION_DENIED, MAV_MISSION_ERROR, MAV_MISSION_INVALID_SEQUENCE,
    MAV_MISSION_NO_SPACE, MAV_MISSION_UNSUPPORTED, MAV_RESULT_ACCEPTED, MAV_RESULT_FAILED, f32,
    now,
)


FENCE_ACTION_RTL = 1  # FENCE_ACTION 1: "RTL or Land", ArduCopter 4.5's default
AP_RTL = 6


class ArduPilotPersonality:
    def ap_fence_update(self):
        """ArduCopter's altitude fence (FENCE_ENABLE, FENCE_TYPE bit 0, FENCE_ALT_MAX, FENCE_ACTION),
        as ArduCopter 4.5.7 SITL breaches it (measured 2026-12-25 flying GUIDED at 20 m, the fence
        enabled in flight with FENCE_ALT_MAX 15): RTL and its HEARTBEAT 8 ms after the PARAM_SET,
        then in the same millisecond STATUSTEXT NOTICE "Fence Breached". Once per breach: back
        below FENCE_ALT_MAX clears it."""
        p = self.params
        alt = -self.pos[2]
        on = int(p["FENCE_ENABLE"][0]) == 1 and int(p["FENCE_TYPE"][0]) & 1
        over = on and self.armed and not self.landed and alt > float(p["FENCE_ALT_MAX"][0])
        if not over or self.fence_breached:
            self.fence_breached = over
            return
        self.fence_breached = True
        if int(p["FENCE_ACTION"][0]) == FENCE_ACTION_RTL:
            self.set_mode_ap(AP_RTL)
            if self.intervals.get(0) is not None:
                self.send_stream(0)  # the mode's HEARTBEAT at once, before the text
        self.statustext(5, "Fence Breached")
        self.pilot_events.append(dict(t=now(), event="fence_breach", custom_mode=self.mode))

    def ap_count(self, src, count, addr):
        if now() - self.boot_t < self.a.boot_no_space_s:
            # ArduCopter SITL in its first ~2 s: the mission storage is not ready yet
            self.mission_ack(src[0], src[1], MAV_MISSION_NO_SPACE, addr)
            self.statustext(4, "Only 0 items are supported", addr)
            return
        if self.up is not None:
            if src != self.up["src"]:
                self.mission_ack(src[0], src[1], MAV_MISSION_DENIED, addr)
                return
            self.up = None  # same GCS restarts
        if count > self.a.capacity:
            self.mission_ack(src[0], src[1], MAV_MISSION_NO_SPACE, addr)
            self.statustext(4, f"Only {self.a.capacity} items are supported", addr)
            return
        # truncate(): the stored mission is cut to count now (uploads are not atomic)
        if len(self.mission) > count:
            del self.mission[max(count, 1):]
        if count == 0:
            self.mission_ack(src[0], src[1], MAV_MISSION_ACCEPTED, addr)
            self.mission_changed()
            return
        self.up = dict(src=src, addr=addr, count=count, next=0, t_recv=now(), t_req=0.0,
                       items=None)
        self.send_request()

    def ap_item(self, m, src, addr, item):
        up = self.up
        if item["current"] == 2:
            self.mission_ack(src[0], src[1], MAV_MISSION_UNSUPPORTED, addr)  # guided WP: not modelled
            return
        if up is None:
            self.mission_ack(src[0], src[1], MAV_MISSION_ERROR, addr)
            return
        if m.seq != up["next"]:
            self.mission_ack(src[0], src[1], MAV_MISSION_INVALID_SEQUENCE, addr)
            return
        if src != up["src"]:
            self.mission_ack(src[0], src[1], MAV_MISSION_DENIED, addr)
            return
        stored = self.ap_store(item)
        if m.seq < len(self.mission):
            self.mission[m.seq] = stored
        elif m.seq == len(self.mission):
            self.mission.append(stored)
        else:
            self.mission_ack(src[0], src[1], MAV_MISSION_ERROR, addr)
            self.up = None
            return
        if self.behaviour == AUTO and self.armed and self.auto_armed and \
                self.mission_state == "started":
            # ArduCopter 4.5.7: every write while running restarts the current NAV command
            # from what is now stored at its index, whatever the item's content or seq
            # (an identical item too); mid-leg, WPNAV brakes to its stopping point and
            # starts the leg again from there at zero speed. With no NAV command at or after
            # that index (a DO item stored there, the old tail truncated) the restart fails
            # and the mission ends: the vehicle holds (SITL, 2026-12-22)
            seq = self.nav["seq"] if self.nav is not None else self.current
            if not any(self.mission[i]["command"] < 100 for i in range(seq, len(self.mission))):
                self.statustext(2, "Auto mission changed but failed to restart command", addr)
                self.mission_state = "complete"
                self.hold = self.stopping_point()
            else:
                self.statustext(2, "Auto mission changed, restarted command", addr)
                if self.nav is not None:
                    self.current = self.nav["seq"]
                    if self.nav["cmd"] == CMD_NAV_WAYPOINT and self.nav["reached_t"] is None:
                        self.leg_restart_sp = self.wpnav_stopping_point()
            self.restarts_total += 1
            self.nav = None
        up["t_recv"] = now()
        up["next"] += 1
        self.items_stored_total += 1
        if self.maybe_reboot():
            return
        if up["next"] >= up["count"]:
            self.up = None
            self.mission_ack(src[0], src[1], MAV_MISSION_ACCEPTED, addr)
            self.mission_changed()
            return
        self.send_request()

    def ap_store(self, it):
        """What ArduPilot's AP_Mission keeps of an item, as it reads back on download."""
        s = dict(it)
        s["current"] = 0
        s["autocontinue"] = 1
        # location is kept as int32 lat/lon, int32 cm altitude with frame flags, not the frame
        if s["frame"] in (5, 6, 11, 0, 3, 10):
            s["frame"] = {5: 0, 6: 3, 11: 10}.get(s["frame"], s["frame"])
            s["z"] = f32(int(f32(f32(s["z"]) * 100.0)) / 100.0)
        cmd = s["command"]
        if cmd == CMD_NAV_WAYPOINT:
            # Copter keeps only p1 (delay, uint16 seconds)
            s["param1"] = float(max(0, min(65535, int(s["param1"]))))
            s["param2"] = s["param3"] = s["param4"] = 0.0
        elif cmd == CMD_NAV_TAKEOFF:
            s["param1"] = float(max(0, min(65535, int(s["param1"]))))
            s["param2"] = s["param3"] = s["param4"] = 0.0
        elif cmd == CMD_DO_CHANGE_SPEED:
            s["frame"] = 0  # ArduCopter SITL: DO items read back with MAV_FRAME_GLOBAL, as sent or not
            s["param1"] = float(max(0, min(255, int(s["param1"]))))
            s["param4"] = 0.0
            s["x"] = s["y"] = 0
            s["z"] = 0.0
        return s

    def set_mode_ap(self, custom):
        if custom not in AP_MODES:
            return MAV_RESULT_FAILED
        if custom == self.mode:
            return MAV_RESULT_ACCEPTED  # Copter::set_mode: already in it, nothing re-entered
        b = AP_MODES[custom]
        if b == AUTO:
            n = len(self.mission)
            if n <= 1:
                return MAV_RESULT_FAILED  # "Mode change to AUTO failed"
            if self.armed and self.landed:
                first = self.first_nav()
                if first is None or self.mission[first]["command"] != CMD_NAV_TAKEOFF:
                    self.statustext(3, "Auto: Missing Takeoff Cmd")
                    return MAV_RESULT_FAILED
        self.mode = custom
        self.enter_behaviour(b)
        return MAV_RESULT_ACCEPTED
