"""The link: the UDP socket, MAVLink framing and signing, the receive log, and the
fault injection on every datagram (drop, duplicate, delay, reorder, corrupt, blackouts, silence)."""

import heapq
import json
import math
import socket
import struct
import sys

from .consts import mavlink
from .consts import SIGNING_EPOCH, now

MAV_TYPE_GCS = 6
# How long a ground station's HEARTBEAT keeps PX4 sending texts to its link: its receiver's
# heartbeat timeout (3 s in PX4 1.14's mavlink_receiver; read, not measured).
PX4_GCS_TIMEOUT_S = 3.0


class Link:
    def open_socket(self):
        mode, host, port = self.a.conn
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if mode == "udpin":
            self.sock.bind((host, port))
            self.peer = None
        else:
            self.sock.bind(("127.0.0.1" if host.startswith("127.") else "0.0.0.0", 0))
            self.peer = (host, port)
        self.sock.setblocking(False)
        self.udpin = mode == "udpin"

    def schedule(self, t, fn, *args):
        self.ev_seq += 1
        heapq.heappush(self.events, (t, self.ev_seq, fn, args))

    def fault_delay(self):
        d = self.a.delay_ms / 1000.0
        if self.a.jitter_ms > 0:
            d += self.rng.uniform(0, self.a.jitter_ms / 1000.0)
        if self.a.reorder > 0 and self.rng.random() < self.a.reorder:
            d += self.rng.uniform(0.02, 0.06)
        return d

    def corrupt(self, data):
        if self.a.corrupt > 0 and self.rng.random() < self.a.corrupt and data:
            b = bytearray(data)
            for _ in range(self.rng.randint(1, 3)):
                i = self.rng.randrange(len(b))
                b[i] ^= 1 << self.rng.randrange(8)
            return bytes(b)
        return data

    def send(self, msg, addr=None, payload=None):
        """Encode and send one message (to addr, else to the peer). payload overrides the
        encoded payload (used to add MAVLink 2 extension fields pymavlink 2.4.50 lacks)."""
        if now() < self.rebooting_until:
            return
        if self.a.silence_after is not None and self.sent >= self.a.silence_after:
            return
        dest = addr or self.peer
        if dest is None:
            return  # udpin: nobody heard yet
        if payload is not None:
            buf = msg._pack(self.tx, msg.crc_extra, payload)
        else:
            buf = msg.pack(self.tx)
        self.tx.seq = (self.tx.seq + 1) % 256
        self.sent += 1
        copies = 2 if (self.a.dup > 0 and self.rng.random() < self.a.dup) else 1
        for _ in range(copies):
            if self.a.drop_out > 0 and self.rng.random() < self.a.drop_out:
                self.stats["tx_dropped"] += 1
                continue
            data = self.corrupt(buf)
            d = self.fault_delay()
            if d <= 0:
                self._sendto(data, dest)
            else:
                self.schedule(now() + d, self._sendto, data, dest)

    def in_blackout(self):
        if not self.a.blackouts:
            return False
        el = now() - self.t0
        return any(t0 <= el < t1 for t0, t1 in self.a.blackouts)

    def _sendto(self, data, dest):
        if self.in_blackout():
            self.stats["tx_dropped"] += 1
            return
        try:
            self.sock.sendto(data, dest)
            self.stats["tx"] += 1
        except OSError:
            pass

    def receive_ready(self):
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ICMP port unreachable on udpout
            if self.in_blackout():
                self.stats["rx_dropped"] += 1
                continue
            copies = 2 if (self.a.dup > 0 and self.rng.random() < self.a.dup) else 1
            for _ in range(copies):
                if self.a.drop_in > 0 and self.rng.random() < self.a.drop_in:
                    self.stats["rx_dropped"] += 1
                    continue
                d = self.corrupt(data)
                dl = self.fault_delay()
                if dl <= 0:
                    self.process_datagram(d, addr)
                else:
                    self.schedule(now() + dl, self.process_datagram, d, addr)

    def parser_for(self, addr):
        p = self.parsers.get(addr)
        if p is None:
            p = mavlink.MAVLink(None, self.a.sysid, self.a.compid)
            p.robust_parsing = True
            if self.a.key:
                p.signing.secret_key = self.a.key
                p.signing.allow_unsigned_callback = lambda _mav, _msgid: False
                p.signing.timestamp = int((now() - SIGNING_EPOCH) * 100000)
            self.parsers[addr] = p
        return p

    def process_datagram(self, data, addr):
        if now() < self.rebooting_until:
            return
        try:
            msgs = self.parser_for(addr).parse_buffer(data) or []
        except Exception:  # never die on garbage
            self.stats["rx_bad"] += 1
            return
        for m in msgs:
            t = m.get_type()
            if t in ("BAD_DATA", "UNKNOWN") or t.startswith("UNKNOWN"):
                self.stats["rx_bad"] += 1
                continue
            self.stats["rx"] += 1
            if self.udpin:
                self.peer = addr
            self.write_log(m)
            try:
                self.handle(m, addr)
            except Exception as e:  # a bad field must not kill the vehicle
                sys.stderr.write(f"mock: error handling {t}: {e!r}\n")

    def write_log(self, m):
        if not self.log:
            return
        d = {"t": now(), "src_system": m.get_srcSystem(), "src_component": m.get_srcComponent(),
             "type": m.get_type()}
        for k, v in m.to_dict().items():
            if k == "mavpackettype":
                continue
            if k == "type":
                k = "mavtype"  # the message's own `type` field (HEARTBEAT, MISSION_ACK), as rust-mavlink names it
            if isinstance(v, float) and not math.isfinite(v):
                v = None
            elif isinstance(v, (bytes, bytearray)):
                v = v.decode("latin-1")
            elif isinstance(v, list):
                v = [None if isinstance(x, float) and not math.isfinite(x) else x for x in v]
            d[k] = v
        self.log.write(json.dumps(d) + "\n")

    def targeted_elsewhere(self, m):
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, "target_component", 0)
        if ts not in (0, self.a.sysid) or tc not in (0, self.a.compid):
            self.stats["rx_foreign_target"] += 1
            return True
        return False

    def statustext(self, sev, text, addr=None):
        if not self.ap and now() - self.gcs_heard_t > PX4_GCS_TIMEOUT_S:
            # PX4 1.14 sends its texts only to a link where a ground station (HEARTBEAT of
            # MAV_TYPE_GCS) is heard, and drops them otherwise (measured on its SIH: an
            # onboard controller's link gets none, and none later)
            self.stats["tx_text_no_gcs"] = self.stats.get("tx_text_no_gcs", 0) + 1
            return
        self.send(self.tx.statustext_encode(sev, text.encode()[:50]), addr)

    def mission_ack(self, sysid, compid, result, addr=None, opaque_id=0, mission_type=0):
        msg = self.tx.mission_ack_encode(sysid, compid, result, mission_type)
        payload = struct.pack("<BBBBI", sysid, compid, result, mission_type, opaque_id)
        self.send(msg, addr, payload=payload)

    def mission_count(self, sysid, compid, count, addr, opaque_id=0, mission_type=0):
        msg = self.tx.mission_count_encode(sysid, compid, count, mission_type)
        payload = struct.pack("<HBBBI", count, sysid, compid, mission_type, opaque_id)
        self.send(msg, addr, payload=payload)

    def command_ack(self, cmd, result, m, addr):
        self.send(self.tx.command_ack_encode(cmd, result, 0, 0, m.get_srcSystem(),
                                             m.get_srcComponent()), addr)

    def handle(self, m, addr):
        t = m.get_type()
        h = getattr(self, "on_" + t, None)
        if h is None:
            return
        if self.targeted_elsewhere(m):
            return
        h(m, addr)

    def on_HEARTBEAT(self, m, addr):
        # logged; and a ground station's marks the link for PX4's STATUSTEXT (GCS failsafe
        # is off by default on ArduPilot)
        if m.type == MAV_TYPE_GCS:
            self.gcs_heard_t = now()
