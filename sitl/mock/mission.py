"""The mission protocol shared by both personalities: item decoding, the upload timers,
downloads, clear, set-current and MISSION_CURRENT. The personality-specific rules are in
ardupilot.py and px4.py."""

import heapq
import struct
import sys
import zlib

from .consts import (
    AUTO, MAV_MISSION_ACCEPTED, MAV_MISSION_DENIED, MAV_MISSION_ERROR,
    MAV_MISSION_INVALID_SEQUENCE, MAV_MISSION_OPERATION_CANCELLED, MAV_MISSION_UNSUPPORTED, now,
)


class MissionProtocol:
    def mission_type_ok(self, m, addr):
        mt = getattr(m, "mission_type", 0)
        if mt != 0:
            self.mission_ack(m.get_srcSystem(), m.get_srcComponent(), MAV_MISSION_UNSUPPORTED,
                             addr, mission_type=mt)
            return False
        return True

    def on_MISSION_COUNT(self, m, addr):
        if not self.mission_type_ok(m, addr):
            return
        src = (m.get_srcSystem(), m.get_srcComponent())
        n_after = self.a.nack_uploads_after
        if n_after is not None and self.uploads_accepted >= n_after and self.up is None:
            self.mission_ack(src[0], src[1], self.a.nack_result, addr)
            return
        if self.ap:
            self.ap_count(src, m.count, addr)
        else:
            self.px4_count(src, m.count, addr)

    def send_request(self):
        up = self.up
        if up is None:
            return
        s, c = up["src"]
        if self.ap or not self.px4_int_mode:
            # ArduPilot always; PX4 until it has received a MISSION_ITEM_INT
            msg = self.tx.mission_request_encode(s, c, up["next"], 0)
        else:
            msg = self.tx.mission_request_int_encode(s, c, up["next"], 0)
        up["t_req"] = now()
        self.send(msg, up["addr"])

    def on_MISSION_ITEM(self, m, addr):
        if self.ap:
            self.statustext(6, "got MISSION_ITEM; GCS should send MISSION_ITEM_INT", addr)
        else:
            self.px4_int_mode = False  # PX4 answers in the kind of item it last received
        item = dict(frame=m.frame, command=m.command, current=m.current,
                    autocontinue=m.autocontinue, param1=m.param1, param2=m.param2,
                    param3=m.param3, param4=m.param4, z=m.z, is_int=False)
        if m.frame in (0, 3, 5, 6, 10, 11):
            item["x"], item["y"] = int(m.x * 1e7), int(m.y * 1e7)
        else:
            item["x"], item["y"] = int(m.x * 1e4), int(m.y * 1e4)
        self.mission_item(m, addr, item)

    def on_MISSION_ITEM_INT(self, m, addr):
        if not self.ap:
            self.px4_int_mode = True
        item = dict(frame=m.frame, command=m.command, current=m.current,
                    autocontinue=m.autocontinue, param1=m.param1, param2=m.param2,
                    param3=m.param3, param4=m.param4, x=m.x, y=m.y, z=m.z, is_int=True)
        self.mission_item(m, addr, item)

    def mission_item(self, m, addr, item):
        is_int = item.pop("is_int")
        src = (m.get_srcSystem(), m.get_srcComponent())
        mt = getattr(m, "mission_type", 0)
        if mt != 0:
            self.mission_ack(src[0], src[1], MAV_MISSION_UNSUPPORTED, addr, mission_type=mt)
            return
        if self.ap:
            self.ap_item(m, src, addr, item)
        else:
            self.px4_item(m, src, addr, item, is_int)

    def upload_update(self):
        up = self.up
        if up is None:
            return
        t = now()
        s, c = up["src"]
        if self.ap:
            if t - up["t_recv"] > 8.0:
                self.up = None
                self.mission_ack(s, c, MAV_MISSION_OPERATION_CANCELLED, up["addr"])
                self.mission_changed(accepted=False)  # the items stored so far stay (non-atomic)
                return
            if t - up["t_req"] > 1.0:
                self.send_request()
        else:
            if t - up["t_recv"] > 5.0:
                self.up = None
                self.statustext(2, "Operation timeout, aborting transfer", up["addr"])
                return
            if t - up["t_req"] > 0.25:
                self.send_request()

    def maybe_reboot(self):
        k = self.a.reboot_after_items
        if k is None or self.reboot_done or self.items_stored_total < k:
            return False
        self.reboot_done = True
        sys.stderr.write(f"mock: rebooting after {self.items_stored_total} stored items\n")
        self.rebooting_until = now() + 1.0
        self.boot_t = self.rebooting_until
        keep = self.mission if self.ap else self.mission  # AP wrote in place; PX4 kept the old one
        self.reset_state()
        self.mission = keep
        self.events = [e for e in self.events if e[2] != self._sendto]
        heapq.heapify(self.events)
        return True

    def mission_changed(self, accepted=True):
        if accepted:
            self.uploads_accepted += 1
        n = len(self.mission)
        if self.ap:
            if self.current >= n:
                self.current = max(1, n - 1) if n > 1 else 1
        else:
            # PX4 1.14 keeps the current index of a mission changed in flight (and flies to
            # the new item there)
            if self.current >= n or self.mission_state == "complete":
                self.current = 0
            if self.behaviour == AUTO:
                self.nav = None
        if self.mission_state == "complete" and not (self.ap and self.behaviour == AUTO
                                                     and not self.landed):
            # (ArduPilot flying AUTO: a mission that ended stays ended until a set-current
            # and MISSION_START, or AUTO entered again)
            self.mission_state = "not_started"
        self.send_mission_current()

    def on_MISSION_REQUEST_LIST(self, m, addr):
        if not self.mission_type_ok(m, addr):
            return
        if self.up is not None and self.ap:
            self.mission_ack(m.get_srcSystem(), m.get_srcComponent(), MAV_MISSION_DENIED, addr)
            return
        self.mission_count(m.get_srcSystem(), m.get_srcComponent(), len(self.mission), addr,
                           opaque_id=self.opaque_id())

    def download_item(self, m, addr):
        if not self.mission_type_ok(m, addr):
            return None
        if self.up is not None and self.ap:
            self.mission_ack(m.get_srcSystem(), m.get_srcComponent(), MAV_MISSION_DENIED, addr)
            return None
        if m.seq >= len(self.mission):
            self.mission_ack(m.get_srcSystem(), m.get_srcComponent(),
                             MAV_MISSION_INVALID_SEQUENCE if self.ap else MAV_MISSION_ERROR, addr)
            return None
        if self.ap and m.seq == 0:
            it = self.home_item()  # ArduPilot reads seq 0 back as the current home
        else:
            it = dict(self.mission[m.seq])
        it["current"] = 1 if m.seq == self.nav_index() else 0
        return it

    def on_MISSION_REQUEST_INT(self, m, addr):
        it = self.download_item(m, addr)
        if it is None:
            return
        self.send(self.tx.mission_item_int_encode(
            m.get_srcSystem(), m.get_srcComponent(), m.seq, it["frame"], it["command"],
            it["current"], it["autocontinue"], it["param1"], it["param2"], it["param3"],
            it["param4"], it["x"], it["y"], it["z"], 0), addr)

    def on_MISSION_REQUEST(self, m, addr):
        it = self.download_item(m, addr)
        if it is None:
            return
        if it["frame"] in (0, 3, 5, 6, 10, 11):
            x, y = it["x"] / 1e7, it["y"] / 1e7
        else:
            x, y = it["x"] / 1e4, it["y"] / 1e4
        self.send(self.tx.mission_item_encode(
            m.get_srcSystem(), m.get_srcComponent(), m.seq, it["frame"], it["command"],
            it["current"], it["autocontinue"], it["param1"], it["param2"], it["param3"],
            it["param4"], x, y, it["z"], 0), addr)

    def on_MISSION_ACK(self, m, addr):
        pass  # end of a download, or a GCS cancelling: ArduPilot ignores both

    def on_MISSION_CLEAR_ALL(self, m, addr):
        if not self.mission_type_ok(m, addr):
            return
        s, c = m.get_srcSystem(), m.get_srcComponent()
        if self.ap:
            if self.up is not None or (self.behaviour == AUTO and self.armed):
                self.mission_ack(s, c, MAV_MISSION_ERROR, addr)
                return
            self.mission = [self.home_item()]
            self.current = 1
        else:
            if self.up is not None:
                self.mission_ack(s, c, MAV_MISSION_ERROR, addr)
                return
            self.mission = []
            self.current = 0
        self.mission_state = "not_started"
        self.mission_ack(s, c, MAV_MISSION_ACCEPTED, addr, opaque_id=self.opaque_id())
        self.send_mission_current()

    def set_current(self, seq):
        n = len(self.mission)
        if seq < 0 or seq >= n or (self.ap and n <= 1):
            return False
        if self.ap and seq == 0:
            seq = 1  # ArduPilot never makes home current
        self.current = seq
        if self.ap and self.mission_state in ("complete", "stopped") and self.behaviour == AUTO \
                and not self.landed:
            # ArduPilot's set_current_cmd on a mission that is not running moves the index
            # and leaves it stopped there: the vehicle holds until MISSION_START resumes it
            self.mission_state = "stopped"
            return True
        if self.mission_state == "complete":
            self.mission_state = "not_started"
        if self.behaviour == AUTO:
            self.nav = None  # abandon the active command, go to the new one now
        return True

    def on_MISSION_SET_CURRENT(self, m, addr):
        if self.set_current(m.seq):
            # ArduPilot echoes the requested seq once (GCSs take it as the ACK); the stream
            # then reports the NAV command
            self.send_mission_current(echo=m.seq if self.ap else None)
        elif not self.ap:
            self.mission_ack(m.get_srcSystem(), m.get_srcComponent(), MAV_MISSION_ERROR, addr)

    def nav_index(self):
        """The seq MISSION_CURRENT reports: the current NAV command (both stacks skip a DO item
        made current to the NAV command after it)."""
        for i in range(self.current, len(self.mission)):
            if self.mission[i]["command"] < 100:
                return i
        return self.current

    def mission_current_msg(self, echo=None):
        n = len(self.mission)
        real = n - 1 if self.ap else n
        total = real if real > 0 else 0xFFFF
        if real <= 0:
            state = 1
        elif self.mission_state == "complete":
            state = 5
        elif self.behaviour == AUTO and (self.armed or self.ap):
            state = 3  # ArduCopter: ACTIVE in AUTO even disarmed
        elif self.mission_state == "started" and not self.ap:
            state = 4
        else:
            state = 2  # ArduCopter: NOT_STARTED outside AUTO, even after a paused mission
        mode = 1 if self.behaviour == AUTO else (0 if self.ap else 2)
        seq = self.nav_index() if echo is None else echo
        if not self.ap and not self.a.px4_opaque_id:
            total = state = mode = 0  # PX4 1.14 fills in only seq
        msg = self.tx.mission_current_encode(seq, total, state, mode)
        payload = struct.pack("<HHBBIII", seq, total, state, mode, self.opaque_id(), 0, 0)
        return msg, payload

    def send_mission_current(self, addr=None, echo=None):
        msg, payload = self.mission_current_msg(echo)
        self.send(msg, addr, payload=payload)

    def opaque_id(self):
        if self.ap or not self.a.px4_opaque_id:
            return 0  # ArduPilot and PX4 1.14 send none (PX4 >= 1.15: a CRC32, --px4-opaque-id)
        crc = 0
        for it in self.mission:
            raw = struct.pack("<BHBffffiif", it["frame"], it["command"], it["autocontinue"],
                              it["param1"], it["param2"], it["param3"], it["param4"],
                              it["x"], it["y"], it["z"])
            crc = zlib.crc32(raw, crc)
        return crc & 0xFFFFFFFF
