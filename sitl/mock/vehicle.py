"""The mock vehicle: its state, and the main loop that runs the link, the mission protocol,
the flight model and the streams."""

import heapq
import json
import random
import select
import signal
import sys

from .consts import mavlink
from .consts import (
    CMD_NAV_WAYPOINT, DEFAULT_INTERVALS, LOITER, PX4_MAIN_AUTO, PX4_SUB_LOITER, SIGNING_EPOCH,
    STABILIZE, WPNAV_SPEED_MPS, f32, now,
)
from .geo import Geo
from .ardupilot import ArduPilotPersonality
from .cli import parse_args
from .commands import Commands
from .flight import FlightModel
from .link import Link
from .mission import MissionProtocol
from .params import Params, parse_param_overrides
from .pilot import Pilot
from .px4 import Px4Personality
from .streams import Streams


class Mock(Link, MissionProtocol, ArduPilotPersonality, Px4Personality, Commands, FlightModel, Streams,
           Pilot, Params):
    def __init__(self, a):
        self.a = a
        self.rng = random.Random(a.seed)
        self.t0 = now()
        self.boot_t = self.t0
        self.arm_rejects = 0  # arming commands answered TEMPORARILY_REJECTED (--arm-reject)
        self.end_t = self.t0 + a.duration
        self.ap = a.personality == "ardupilot"
        self.geo = Geo(*a.home_lla)
        self.params = parse_param_overrides(a.param, self.ap)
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
        self.pilot_next = 0  # next --pilot-mode-at entry
        self.param_next = 0  # next --param-at entry
        self.gcs_heard_t = -1e9  # the last ground station HEARTBEAT (PX4 texts go only there)
        self.fence_breached = False  # the altitude fence is breached (ap_ / px4_fence_update)
        self.pilot_disarmed = False
        self.pilot_events = []
        self.sticks = None  # PX4: the joystick's last sticks (MANUAL_CONTROL), None until heard
        self.sticks_t = 0.0
        self.sticks_lost = None  # the joystick's loss: None, "hold" or "rtl" (see pilot.py)
        self.sticks_lost_t = 0.0
        self.rc_override = None  # ArduPilot: the mode switch's override (us, t), None: the radio
        self.rc_position = 6  # the switch's position last acted on (the SITL radio's at boot)
        self.rc_pending = None  # a new position (pos, t) not yet held SWITCH_DEBOUNCE_S
        self.open_socket()
        self.reset_state(first=True)

    def reset_state(self, first=False):
        a = self.a
        if first:
            # Stored mission. ArduPilot: seq 0 is home, always present.
            self.mission = [self.home_item()] if self.ap else []
        self.up = None  # upload in progress
        self.intervals = dict(DEFAULT_INTERVALS)
        self.next_due = {k: self.boot_t for k in self.intervals}
        self.armed = False
        # ArduCopter boots in STABILIZE, PX4 1.14 in AUTO.LOITER (Hold)
        self.mode = STABILIZE if self.ap else (PX4_MAIN_AUTO << 16) | (PX4_SUB_LOITER << 24)
        self.hb_mode_sent = None  # the mode of the last HEARTBEAT sent (ArduPilot: see streams)
        self.behaviour = STABILIZE if self.ap else LOITER
        self.px4_int_mode = False  # PX4 requests with MISSION_REQUEST until a MISSION_ITEM_INT
        self.auto_armed = False  # ArduCopter: AUTO leaves the ground only after MISSION_START/takeoff
        self.reached_pending = None  # ArduPilot: the latest MISSION_ITEM_REACHED of a step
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
        self.leg_restart_sp = None  # ArduPilot: a mission write restarted the leg: its stopping point
        self.restarts_total = 0  # ArduPilot: NAV commands restarted by mission writes
        self.last_nav_tgt = None
        self.wp_speed = min(WPNAV_SPEED_MPS, a.v_max)
        # ArduPilot's S-curve speed along the current leg (flight.scurve_speed)
        self.sc_v, self.sc_a, self.sc_t = 0.0, 0.0, None
        self.last_sim = now()
        self.est_latest = {}
        self.est_next = 0
        self.est_due = now() + 1.0

    def home_item(self):
        return dict(frame=0, command=CMD_NAV_WAYPOINT, current=0, autocontinue=1, param1=0.0,
                    param2=0.0, param3=0.0, param4=0.0, x=self.geo.lat_e7, y=self.geo.lon_e7,
                    z=f32(self.geo.alt))

    def boot_ms(self):
        return int(max(0.0, now() - self.boot_t) * self.a.clock_rate * 1000) & 0xFFFFFFFF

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
            self.param_schedule_update()
            if self.ap:
                self.ap_fence_update()
            else:
                self.px4_fence_update()
            self.pilot_update()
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
