#!/usr/bin/env python3
"""Mock autopilot for skyrelay's tests: a MAVLink 2 vehicle on a raw UDP socket.

It speaks the vehicle side of the mission protocol the way ArduPilot Copter or PX4 do on the
wire (personality flag), streams telemetry, accepts arm / mode / takeoff commands, and flies a
point-mass vehicle (AUTO follows the uploaded mission, GUIDED follows
SET_POSITION_TARGET_LOCAL_NED).  Faults are injected on the datagrams in both directions.
pymavlink is used only to encode and decode messages; the socket, the timing and the faults
are ours.  See sitl/README.md for every flag and for where it differs from the real firmware.
"""

import argparse
import heapq
import json
import math
import os
import random
import select
import signal
import socket
import struct
import sys
import time
import zlib

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

# ---------------------------------------------------------------- constants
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
SPEED_UP_MPS = 2.5  # WPNAV_SPEED_UP
SPEED_DN_MPS = 1.5  # WPNAV_SPEED_DN
POS_P = 1.0  # PSC_POSXY_P
RTL_ALT_M = 15.0
DISARM_DELAY_S = 10.0  # ArduCopter DISARM_DELAY: armed and landed without taking off

DEFAULT_INTERVALS = {0: 1.0, 1: 1.0, 32: 0.25, 33: 0.25, 42: 1.0, 245: 1.0}
STREAMABLE = set(DEFAULT_INTERVALS) | {74}

SIGNING_EPOCH = 1420070400  # 2015-01-01, MAVLink 2 signing timestamps are 10 us since then


def f32(x):
    return struct.unpack("<f", struct.pack("<f", x))[0]


def now():
    return time.time()


# ---------------------------------------------------------------- arguments
def parse_args(argv):
    p = argparse.ArgumentParser(
        prog="mock_autopilot.py",
        description="MAVLink 2 mock autopilot (ArduPilot Copter or PX4 personality) with fault "
                    "injection, for skyrelay's tests. Prints READY on stdout once its socket is "
                    "open. Exits by itself after --duration seconds.")
    p.add_argument("--connect", default="udpin:127.0.0.1:14550",
                   help="udpin:HOST:PORT (listen; reply to the last sender, send nothing before "
                        "a peer is heard) or udpout:HOST:PORT (send to that address). "
                        "Default udpin:127.0.0.1:14550")
    p.add_argument("--personality", choices=["ardupilot", "px4"], default="ardupilot",
                   help="mission-protocol and mode behaviour to imitate (default ardupilot)")
    p.add_argument("--sysid", type=int, default=1, help="system id (default 1)")
    p.add_argument("--compid", type=int, default=1, help="component id (default 1)")
    p.add_argument("--home", default="-35.363262,149.165237,584.0",
                   help="home LAT,LON,ALT (deg, deg, m AMSL); local NED origin. "
                        "Default -35.363262,149.165237,584.0 (ArduPilot SITL)")
    p.add_argument("--capacity", type=int, default=2000,
                   help="max mission items (including ArduPilot's home item); larger counts get "
                        "MAV_MISSION_NO_SPACE (default 2000, PX4's limit; ArduPilot's depends "
                        "on the board's storage, ~700 on 32 kB FRAM)")
    p.add_argument("--drop", type=float, default=0.0,
                   help="datagram drop probability, both directions (default 0)")
    p.add_argument("--drop-in", type=float, default=None, help="drop probability, received only")
    p.add_argument("--drop-out", type=float, default=None, help="drop probability, sent only")
    p.add_argument("--dup", type=float, default=0.0,
                   help="duplication probability per datagram, both directions")
    p.add_argument("--delay-ms", type=float, default=0.0, help="fixed delay, both directions (ms)")
    p.add_argument("--jitter-ms", type=float, default=0.0,
                   help="extra uniform random delay 0..J ms, both directions")
    p.add_argument("--reorder", type=float, default=0.0,
                   help="probability that a datagram is held back 20-60 ms (overtaken by later "
                        "ones), both directions")
    p.add_argument("--corrupt", type=float, default=0.0,
                   help="probability that 1-3 bytes of a datagram are flipped, both directions")
    p.add_argument("--silence-after", type=int, default=None,
                   help="send nothing at all after K messages have been sent")
    p.add_argument("--reboot-after-items", type=int, default=None,
                   help="reboot once after K uploaded items have been stored: the upload in "
                        "progress is forgotten, silent ~1 s, boot time restarts")
    p.add_argument("--heartbeat-stop-after", type=float, default=None,
                   help="stop sending HEARTBEAT S seconds after start (other streams go on)")
    p.add_argument("--seed", type=int, default=1, help="random seed for the faults (default 1)")
    p.add_argument("--log", default=None,
                   help="JSON-lines file: one line per message received (t, src_system, "
                        "src_component, type, fields)")
    p.add_argument("--signing-key", default=None,
                   help="32-byte key file (raw, or 64 hex characters): sign everything sent, "
                        "accept only correctly signed messages")
    p.add_argument("--duration", type=float, default=600.0,
                   help="exit by itself after S seconds (default 600)")
    p.add_argument("--v-max", type=float, default=50.0, help="max horizontal speed m/s (default 50)")
    p.add_argument("--a-max", type=float, default=5.0, help="max acceleration m/s^2 (default 5)")
    p.add_argument("--lag-s", type=float, default=0.3,
                   help="first-order velocity-loop time constant in s (default 0.3)")
    p.add_argument("--wind", default="0,0", help="constant drift N,E in m/s added to the motion "
                                                  "while airborne (default 0,0)")
    p.add_argument("--wind-after", type=float, default=0.0,
                   help="the wind starts S seconds after the mock starts (default 0)")
    p.add_argument("--estimates", default="",
                   help='NAMED_VALUE_FLOAT schedule "T:NAME=VALUE,...", T seconds after start; '
                        "the latest value of each name is repeated at 1 Hz")
    p.add_argument("--sim-hz", type=float, default=20.0, help="physics rate (default 20 Hz)")
    p.add_argument("--blackout", default="",
                   help='link outages "T0:T1,..." in seconds after start: every datagram in '
                        "both directions is dropped during [T0, T1)")
    p.add_argument("--nack-uploads-after", type=int, default=None,
                   help="after N accepted uploads, answer every further MISSION_COUNT with "
                        "MISSION_ACK(--nack-result); the stored mission stays")
    p.add_argument("--nack-result", type=int, default=MAV_MISSION_DENIED,
                   help="MAV_MISSION_RESULT for --nack-uploads-after (default 14, DENIED)")
    p.add_argument("--state", default=None,
                   help="JSON file rewritten (atomically) at 5 Hz with the vehicle's true state: "
                        "armed, mode, position/velocity NED, current item, stored mission")
    a = p.parse_args(argv)

    def prob(name, v):
        if v is not None and not (0.0 <= v <= 1.0):
            p.error(f"--{name} must be within 0..1, got {v}")
    for n in ("drop", "drop_in", "drop_out", "dup", "reorder", "corrupt"):
        prob(n.replace("_", "-"), getattr(a, n))
    if a.drop_in is None:
        a.drop_in = a.drop
    if a.drop_out is None:
        a.drop_out = a.drop
    for n in ("delay_ms", "jitter_ms", "duration", "lag_s", "wind_after"):
        if getattr(a, n) < 0:
            p.error(f"--{n.replace('_', '-')} must be >= 0")
    if a.v_max <= 0 or a.a_max <= 0 or a.sim_hz <= 0:
        p.error("--v-max, --a-max and --sim-hz must be > 0")
    if not (1 <= a.sysid <= 255 and 0 <= a.compid <= 255):
        p.error("--sysid must be 1..255 and --compid 0..255")
    if a.capacity < 0:
        p.error("--capacity must be >= 0")
    try:
        mode, host, port = a.connect.split(":")
        port = int(port)
        if mode not in ("udpin", "udpout") or not (0 <= port <= 65535):
            raise ValueError
        a.conn = (mode, host, port)
    except ValueError:
        p.error(f"--connect must be udpin:HOST:PORT or udpout:HOST:PORT, got {a.connect!r}")
    try:
        lat, lon, alt = (float(x) for x in a.home.split(","))
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise ValueError
        a.home_lla = (lat, lon, alt)
    except ValueError:
        p.error(f"--home must be LAT,LON,ALT with lat in -90..90 and lon in -180..180, got {a.home!r}")
    try:
        wn, we = (float(x) for x in a.wind.split(","))
        a.wind_ne = (wn, we)
    except ValueError:
        p.error(f"--wind must be N,E in m/s, got {a.wind!r}")
    a.blackouts = []
    if a.blackout.strip():
        for part in a.blackout.split(","):
            try:
                t0, t1 = (float(x) for x in part.split(":"))
                if not (0 <= t0 < t1):
                    raise ValueError
                a.blackouts.append((t0, t1))
            except ValueError:
                p.error(f"--blackout entries must be T0:T1 with 0 <= T0 < T1, got {part!r}")
    if a.nack_uploads_after is not None and a.nack_uploads_after < 0:
        p.error("--nack-uploads-after must be >= 0")
    if not (0 <= a.nack_result <= 15):
        p.error("--nack-result must be a MAV_MISSION_RESULT, 0..15")
    a.schedule = []
    if a.estimates.strip():
        for part in a.estimates.split(","):
            try:
                t, rest = part.split(":", 1)
                name, val = rest.split("=", 1)
                name = name.strip()
                if not (1 <= len(name) <= 10):
                    raise ValueError
                a.schedule.append((float(t), name, float(val)))
            except ValueError:
                p.error(f'--estimates entries must be T:NAME=VALUE (NAME up to 10 chars), got {part!r}')
        a.schedule.sort()
    a.key = None
    if a.signing_key:
        try:
            raw = open(a.signing_key, "rb").read()
        except OSError as e:
            p.error(f"--signing-key: cannot read {a.signing_key}: {e}")
        txt = raw.strip()
        if len(raw) == 32:
            a.key = raw
        elif len(txt) == 64:
            try:
                a.key = bytes.fromhex(txt.decode("ascii"))
            except (ValueError, UnicodeDecodeError):
                p.error("--signing-key: 64-character key file is not hex")
        else:
            p.error(f"--signing-key: key file must hold 32 raw bytes or 64 hex characters, "
                    f"it holds {len(raw)} bytes")
    return a


# ---------------------------------------------------------------- geometry
class Geo:
    def __init__(self, lat, lon, alt):
        self.lat_e7 = int(round(lat * 1e7))
        self.lon_e7 = int(round(lon * 1e7))
        self.alt = alt
        self.lon_scale = max(math.cos(math.radians(lat)), 0.01)

    def ne_from_e7(self, lat_e7, lon_e7):
        n = (lat_e7 - self.lat_e7) * LOCATION_SCALING_FACTOR
        e = (lon_e7 - self.lon_e7) * LOCATION_SCALING_FACTOR * self.lon_scale
        return n, e

    def e7_from_ne(self, n, e):
        lat = self.lat_e7 + n / LOCATION_SCALING_FACTOR
        lon = self.lon_e7 + e / (LOCATION_SCALING_FACTOR * self.lon_scale)
        return int(round(lat)), int(round(lon))

    def item_ned(self, item):
        """Local NED (m) of a positional mission item, or None if it has no usable position."""
        frame = item["frame"]
        x, y, z = item["x"], item["y"], item["z"]
        if x == 0 and y == 0:
            return None
        if frame in (0, 5):  # absolute altitude
            down = -(z - self.alt)
        elif frame in (3, 6, 10, 11):  # relative to home (terrain treated as relative)
            down = -z
        else:
            return None
        n, e = self.ne_from_e7(x, y)
        return [n, e, down]


def vnorm(v):
    return math.sqrt(sum(c * c for c in v))


def vclamp(v, m):
    n = vnorm(v)
    if n > m > 0:
        return [c * m / n for c in v]
    if m <= 0:
        return [0.0 for _ in v]
    return list(v)


# ---------------------------------------------------------------- the mock
class Mock:
    def __init__(self, a):
        self.a = a
        self.rng = random.Random(a.seed)
        self.t0 = now()
        self.boot_t = self.t0
        self.end_t = self.t0 + a.duration
        self.ap = a.personality == "ardupilot"
        self.geo = Geo(*a.home_lla)
        self.tx = mavlink.MAVLink(None, a.sysid, a.compid)
        if a.key:
            self.tx.signing.secret_key = a.key
            self.tx.signing.sign_outgoing = True
            self.tx.signing.link_id = 0
            self.tx.signing.timestamp = int((now() - SIGNING_EPOCH) * 100000)
        self.parsers = {}
        self.events = []  # heap of (t, seq, fn, args)
        self.ev_seq = 0
        self.sent = 0
        self.stats = {"rx": 0, "rx_bad": 0, "rx_dropped": 0, "tx": 0, "tx_dropped": 0,
                      "rx_foreign_target": 0}
        self.log = open(a.log, "a", buffering=1) if a.log else None
        self.rebooting_until = 0.0
        self.reboot_done = False
        self.items_stored_total = 0
        self.uploads_accepted = 0
        self.state_due = 0.0
        self.open_socket()
        self.reset_state(first=True)

    # ------------------------------------------------ state
    def reset_state(self, first=False):
        a = self.a
        if first:
            # Stored mission. ArduPilot: seq 0 is home, always present.
            self.mission = [self.home_item()] if self.ap else []
        self.up = None  # upload in progress
        self.intervals = dict(DEFAULT_INTERVALS)
        self.next_due = {k: self.boot_t for k in self.intervals}
        self.armed = False
        self.mode = STABILIZE if self.ap else (PX4_MAIN_POSCTL << 16)
        self.behaviour = STABILIZE if self.ap else LOITER
        self.pos = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.landed = True
        self.landed_since = now()
        self.hold = [0.0, 0.0, 0.0]
        self.sp = None  # last guided setpoint
        self.sp_first = None
        self.takeoff_target = None
        self.current = 1 if self.ap else 0
        self.mission_state = "not_started"
        self.nav = None  # active navigation command state in AUTO
        self.last_nav_tgt = None
        self.wp_speed = min(WPNAV_SPEED_MPS, a.v_max)
        self.last_sim = now()
        self.est_latest = {}
        self.est_next = 0
        self.est_due = now() + 1.0

    def home_item(self):
        return dict(frame=0, command=CMD_NAV_WAYPOINT, current=0, autocontinue=1, param1=0.0,
                    param2=0.0, param3=0.0, param4=0.0, x=self.geo.lat_e7, y=self.geo.lon_e7,
                    z=f32(self.geo.alt))

    def boot_ms(self):
        return int(max(0.0, now() - self.boot_t) * 1000) & 0xFFFFFFFF

    # ------------------------------------------------ socket + faults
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

    # ------------------------------------------------ message helpers
    def targeted_elsewhere(self, m):
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, "target_component", 0)
        if ts not in (0, self.a.sysid) or tc not in (0, self.a.compid):
            self.stats["rx_foreign_target"] += 1
            return True
        return False

    def statustext(self, sev, text, addr=None):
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

    def opaque_id(self):
        if self.ap:
            return 0  # ArduPilot sends no opaque_id
        crc = 0
        for it in self.mission:
            raw = struct.pack("<BHBffffiif", it["frame"], it["command"], it["autocontinue"],
                              it["param1"], it["param2"], it["param3"], it["param4"],
                              it["x"], it["y"], it["z"])
            crc = zlib.crc32(raw, crc)
        return crc & 0xFFFFFFFF

    # ------------------------------------------------ dispatch
    def handle(self, m, addr):
        t = m.get_type()
        h = getattr(self, "on_" + t, None)
        if h is None:
            return
        if self.targeted_elsewhere(m):
            return
        h(m, addr)

    def on_HEARTBEAT(self, m, addr):
        pass  # logged; nothing else (GCS failsafe is off by default on ArduPilot)

    # ------------------------------------------------ mission protocol: upload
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
        count = m.count
        n_after = self.a.nack_uploads_after
        if n_after is not None and self.uploads_accepted >= n_after and self.up is None:
            self.mission_ack(src[0], src[1], self.a.nack_result, addr)
            return
        if self.ap:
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
        else:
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

    def send_request(self):
        up = self.up
        if up is None:
            return
        s, c = up["src"]
        if self.ap:
            msg = self.tx.mission_request_encode(s, c, up["next"], 0)
        else:
            msg = self.tx.mission_request_int_encode(s, c, up["next"], 0)
        up["t_req"] = now()
        self.send(msg, up["addr"])

    def on_MISSION_ITEM(self, m, addr):
        if self.ap:
            self.statustext(6, "got MISSION_ITEM; GCS should send MISSION_ITEM_INT", addr)
        item = dict(frame=m.frame, command=m.command, current=m.current,
                    autocontinue=m.autocontinue, param1=m.param1, param2=m.param2,
                    param3=m.param3, param4=m.param4, z=m.z)
        if m.frame in (0, 3, 5, 6, 10, 11):
            item["x"], item["y"] = int(m.x * 1e7), int(m.y * 1e7)
        else:
            item["x"], item["y"] = int(m.x * 1e4), int(m.y * 1e4)
        self.mission_item(m, addr, item)

    def on_MISSION_ITEM_INT(self, m, addr):
        item = dict(frame=m.frame, command=m.command, current=m.current,
                    autocontinue=m.autocontinue, param1=m.param1, param2=m.param2,
                    param3=m.param3, param4=m.param4, x=m.x, y=m.y, z=m.z)
        self.mission_item(m, addr, item)

    def mission_item(self, m, addr, item):
        src = (m.get_srcSystem(), m.get_srcComponent())
        mt = getattr(m, "mission_type", 0)
        if mt != 0:
            self.mission_ack(src[0], src[1], MAV_MISSION_UNSUPPORTED, addr, mission_type=mt)
            return
        if self.ap:
            self.ap_item(m, src, addr, item)
        else:
            self.px4_item(m, src, addr, item)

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
            s["param1"] = float(max(0, min(255, int(s["param1"]))))
            s["param4"] = 0.0
            s["x"] = s["y"] = 0
            s["z"] = 0.0
        return s

    def px4_item(self, m, src, addr, item):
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
        err = self.px4_check(item)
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

    def px4_check(self, it):
        frame, cmd = it["frame"], it["command"]
        if cmd == CMD_NAV_SPLINE_WAYPOINT:
            return MAV_MISSION_UNSUPPORTED
        if frame in (0, 3, 5, 6):
            return MAV_MISSION_ACCEPTED
        if frame == 2:
            return MAV_MISSION_ACCEPTED
        return MAV_MISSION_UNSUPPORTED_FRAME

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
            self.current = 0
            if self.behaviour == AUTO:
                self.nav = None
        if self.mission_state == "complete":
            self.mission_state = "not_started"
        self.send_mission_current()

    # ------------------------------------------------ mission protocol: download / clear / current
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
        it["current"] = 1 if m.seq == self.current else 0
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
        if self.mission_state == "complete":
            self.mission_state = "not_started"
        if self.behaviour == AUTO:
            self.nav = None  # abandon the active command, go to the new one now
        return True

    def on_MISSION_SET_CURRENT(self, m, addr):
        if self.set_current(m.seq):
            self.send_mission_current()
        elif not self.ap:
            self.mission_ack(m.get_srcSystem(), m.get_srcComponent(), MAV_MISSION_ERROR, addr)

    def mission_current_msg(self):
        n = len(self.mission)
        real = n - 1 if self.ap else n
        total = real if real > 0 else 0xFFFF
        if real <= 0:
            state = 1
        elif self.mission_state == "complete":
            state = 5
        elif self.behaviour == AUTO and self.armed:
            state = 3
        elif self.mission_state == "started":
            state = 4
        else:
            state = 2
        mode = 1 if self.behaviour == AUTO else 2
        msg = self.tx.mission_current_encode(self.current, total, state, mode)
        payload = struct.pack("<HHBBIII", self.current, total, state, mode, self.opaque_id(), 0, 0)
        return msg, payload

    def send_mission_current(self, addr=None):
        msg, payload = self.mission_current_msg()
        self.send(msg, addr, payload=payload)

    # ------------------------------------------------ commands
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
        elif cmd == CMD_MISSION_START:
            r = self.cmd_set_mode_internal_auto()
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
            if self.ap and self.mode not in AP_ARMABLE and int(p[1]) != 2989:
                self.statustext(3, "Arm: Mode not armable", addr)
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

    def set_mode_ap(self, custom):
        if custom not in AP_MODES:
            return MAV_RESULT_FAILED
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

    def cmd_takeoff(self, alt):
        if not (alt == alt) or alt <= 0:
            return MAV_RESULT_DENIED if self.ap else MAV_RESULT_FAILED
        if self.ap:
            if self.mode not in AP_TAKEOFF_MODES or not self.armed or not self.landed:
                return MAV_RESULT_FAILED
            self.takeoff_target = [self.pos[0], self.pos[1], -alt]
            self.landed = False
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
        if mid not in STREAMABLE:
            return MAV_RESULT_FAILED
        if interval_us < 0:
            self.intervals[mid] = None
        elif interval_us == 0:
            self.intervals[mid] = DEFAULT_INTERVALS.get(mid)
        else:
            self.intervals[mid] = max(interval_us / 1e6, 0.01)
        self.next_due[mid] = now()
        return MAV_RESULT_ACCEPTED

    # ------------------------------------------------ guided setpoints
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
            return  # ArduPilot ignores guided targets until the takeoff is complete
        self.sp = dict(t=t, pos=pos, vel=vel, acc=acc)

    # ------------------------------------------------ flight
    def first_nav(self):
        start = 1 if self.ap else 0
        for i in range(start, len(self.mission)):
            if self.mission[i]["command"] < 100 or self.mission[i]["command"] in (CMD_NAV_DELAY,):
                return i
        return None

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
                self.nav = dict(seq=self.current, cmd=cmd, tgt=tgt, hold=max(0.0, hold),
                                radius=radius, reached_t=None, phase="go")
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
        if self.mission_state == "complete":
            return self.approach(self.hold, self.wp_speed)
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
                if d <= nav["radius"]:
                    nav["reached_t"] = t
                    self.item_reached(nav["seq"])
                else:
                    return self.approach(tgt, self.wp_speed, brake=brake)
        if t - nav["reached_t"] >= nav["hold"]:
            self.last_nav_tgt = list(tgt)
            self.current = nav["seq"] + 1
            self.nav = None
            self.next_nav(t)
            if self.nav is not None:
                return self.auto_guidance(t)
            return self.approach(self.hold, self.wp_speed)
        return self.approach(tgt, self.wp_speed)

    def reached(self, nav, t):
        self.item_reached(nav["seq"])
        self.current = nav["seq"] + 1
        self.nav = None
        self.next_nav(t)

    def item_reached(self, seq):
        self.send(self.tx.mission_item_reached_encode(seq))

    def sim_step(self):
        t = now()
        dt = min(max(t - self.last_sim, 0.0), 0.2)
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
                not (self.behaviour == AUTO and self.nav is not None) and \
                t - self.landed_since > DISARM_DELAY_S and self.ap:
            sys.stderr.write("mock: auto-disarm (DISARM_DELAY)\n")
            self.disarm()

    # ------------------------------------------------ streams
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
              "opaque_id": self.opaque_id(), "wp_speed": self.wp_speed,
              "mission": [dict(it, seq=i) for i, it in enumerate(self.mission)]}
        tmp = self.a.state + ".tmp"
        with open(tmp, "w") as f:
            json.dump(st, f)
        os.replace(tmp, self.a.state)

    # ------------------------------------------------ main loop
    def run(self):
        sys.stdout.write("READY\n")
        sys.stdout.flush()
        sim_dt = 1.0 / self.a.sim_hz
        next_sim = now()
        while True:
            t = now()
            if t >= self.end_t:
                break
            timeout = 0.01
            if self.events:
                timeout = max(0.0, min(timeout, self.events[0][0] - t))
            r, _, _ = select.select([self.sock], [], [], timeout)
            if r:
                self.receive_ready()
            t = now()
            while self.events and self.events[0][0] <= t:
                _, _, fn, args = heapq.heappop(self.events)
                fn(*args)
            if t < self.rebooting_until:
                continue
            self.upload_update()
            if t >= next_sim:
                self.sim_step()
                next_sim = max(next_sim + sim_dt, t)
            self.streams()
            self.write_state()
        sys.stderr.write("mock: exit " + json.dumps(self.stats) + "\n")


def _terminate(*_):
    raise KeyboardInterrupt


def main(argv=None):
    a = parse_args(sys.argv[1:] if argv is None else argv)
    signal.signal(signal.SIGTERM, _terminate)
    try:
        m = Mock(a)
    except OSError as e:
        sys.stderr.write(f"mock: cannot open socket for {a.connect}: {e}\n")
        return 2
    try:
        m.run()
    except KeyboardInterrupt:
        sys.stderr.write("mock: terminated " + json.dumps(m.stats) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
