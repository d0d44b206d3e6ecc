"""A fence breached in flight, on the real autopilots: which mode, which texts, in what order
against the mode's HEARTBEAT (the measurements behind the daemon's `takeover_texts` and the
mock's fences; sitl/README "Checked against the real autopilots").

    /work/shared/sitl/start-arducopter 5 &     # then:
    sitl/.venv/bin/python sitl/probe_fence_breach.py arducopter udpin:127.0.0.1:14600
    /work/shared/sitl/start-px4 6 &            # then:
    sitl/.venv/bin/python sitl/probe_fence_breach.py px4 udpin:127.0.0.1:14546

ArduCopter: GUIDED, arm, take off to 20 m, FENCE_TYPE 1, FENCE_ALT_MAX 15, FENCE_ACTION 1, then
FENCE_ENABLE 1. PX4: AUTO.TAKEOFF to 20 m (MIS_TAKEOFF_ALT), AUTO.LOITER, then GF_MAX_VER_DIST
15. Prints every STATUSTEXT and mode change, then the events around the breach relative to the
fence's PARAM_SET. The probe's HEARTBEAT is a ground station's (PX4 sends texts only there).
About a minute each.
"""
import struct
import sys
import time

from pymavlink import mavutil

stack, url = sys.argv[1], sys.argv[2]
m = mavutil.mavlink_connection(url, source_system=255, source_component=190)
m.wait_heartbeat(timeout=60)
tgt = m.target_system
t0 = time.time()
last_hb = 0.0
log = []


def pump(dur):
    global last_hb
    end = time.time() + dur
    while time.time() < end:
        if time.time() - last_hb > 1:
            m.mav.heartbeat_send(6, 8, 0, 0, 0)  # MAV_TYPE_GCS
            last_hb = time.time()
        msg = m.recv_match(blocking=True, timeout=0.02)
        if msg is None:
            continue
        t = time.time() - t0
        ty = msg.get_type()
        if ty == "HEARTBEAT" and msg.get_srcSystem() == tgt and msg.get_srcComponent() == 1:
            modes = [e[2] for e in log if e[1] == "HB"]
            if not modes or modes[-1] != msg.custom_mode:
                print(f"{t:.3f} HB custom_mode {msg.custom_mode} armed {bool(msg.base_mode & 128)}",
                      flush=True)
            log.append((t, "HB", msg.custom_mode))
        elif ty == "STATUSTEXT":
            log.append((t, "TEXT", f"sev={msg.severity} {msg.text.strip()}"))
            print(f"{t:.3f} TEXT sev={msg.severity} {msg.text.strip()}", flush=True)


def set_param(name, value, int32=False):
    if int32:  # PX4 INT32, bytewise in the float
        m.mav.param_set_send(tgt, 1, name.encode(), struct.unpack("<f", struct.pack("<i", value))[0], 6)
    else:
        m.mav.param_set_send(tgt, 1, name.encode(), value, 9)
    pump(0.3)


def command(cmd, *p):
    p = list(p) + [0] * (7 - len(p))
    m.mav.command_long_send(tgt, 1, cmd, 0, *p)


if stack == "arducopter":
    for _ in range(60):  # until EKF3 lets it arm
        command(176, 1, 4)  # GUIDED
        pump(0.5)
        command(400, 1)
        pump(1.0)
        if any(e[1] == "TEXT" and "Arming motors" in e[2] for e in log):
            break
    command(22, 0, 0, 0, 0, 0, 0, 20)  # NAV_TAKEOFF 20 m
    pump(15)
    for n, v in [("FENCE_TYPE", 1), ("FENCE_ALT_MAX", 15), ("FENCE_ACTION", 1)]:
        set_param(n, v)
    fence = ("FENCE_ENABLE", 1)
else:
    pump(10)
    set_param("MIS_TAKEOFF_ALT", 20.0)
    command(176, 1, 4, 2)  # AUTO.TAKEOFF
    pump(1)
    command(400, 1)
    pump(15)
    command(176, 1, 4, 3)  # AUTO.LOITER
    pump(3)
    fence = ("GF_MAX_VER_DIST", 15.0)
n0 = len(log)
t_set = time.time() - t0
print(f"{t_set:.3f} --- {fence[0]} = {fence[1]}", flush=True)
set_param(*fence)
pump(8)
for e in log[max(0, n0 - 2):]:
    print(f"{e[0] - t_set:+.3f}", *e[1:])
