"""What mission writes while ArduCopter's AUTO flies do to the leg it flies (issue 9).

With ArduCopter SITL running (e.g. `/work/shared/sitl/start-arducopter 7`, TCP port 5830):

    sitl/.venv/bin/python sitl/probe_auto_restarts.py 5830 window
    sitl/.venv/bin/python sitl/probe_auto_restarts.py 5830 speed     (on a fresh SITL)
    sitl/.venv/bin/python sitl/probe_auto_restarts.py 5830 stop      (on a fresh SITL)
    sitl/.venv/bin/python sitl/probe_auto_restarts.py 5830 departure [HOLD_S]  (fresh SITL)

`window`: 10 legs of 60 m east at 6 m/s; once it flies item 4, re-uploads variants of the
flying mission (identical, the 4th / 3rd / 2nd NAV item ahead moved, a DO_CHANGE_SPEED changed,
the current item moved, appended, truncated) and counts "Auto mission changed" STATUSTEXTs.
`speed`: 10 legs of 80 m at 8 m/s; the ground speed every 0.25 s for 6 s without a write, after
one identical item far ahead written with MISSION_WRITE_PARTIAL_LIST, after one changed item
and after an identical whole mission. `stop`: 10 legs of 80 m at 8 m/s; once it flies NAV
item 6, an upload that leaves a DO item at that index and no NAV item after it, then
MISSION_SET_CURRENT 1, then MAV_CMD_MISSION_START twice (the second while running).
`departure`: when the start waypoint's end shows on the link (see `phase_departure`). Each prints
CASE lines; about 2 minutes each.
"""
import sys, time, math
from pymavlink import mavutil

port = int(sys.argv[1])
phase = sys.argv[2] if len(sys.argv) > 2 else "window"
m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=250, source_component=190)
m.wait_heartbeat(timeout=60)
TS, TC = m.target_system, 1
texts = []  # (t, text)
cur = [None]
pos = [None]

def pump(dt):
    t_end = time.time() + dt
    while time.time() < t_end:
        msg = m.recv_match(blocking=True, timeout=0.05)
        if msg is None:
            continue
        handle(msg)

def handle(msg):
    ty = msg.get_type()
    if ty == "STATUSTEXT":
        texts.append((time.time(), msg.text))
        if msg.text.startswith("Mission: ") and msg.text.endswith(" WP"):
            n = int(msg.text.split()[1])
            cur[0] = n
        print(f"  [{time.time()-T0:6.1f}] TEXT {msg.text}", flush=True)
    elif ty == "GLOBAL_POSITION_INT":
        pos[0] = msg

T0 = time.time()
m.mav.request_data_stream_send(TS, TC, 0, 4, 1)
HOME = (-35.363261, 149.165230, 584.0)
M_PER_DEG_LAT = 111320.0
M_PER_DEG_LON = 111320.0 * math.cos(math.radians(HOME[0]))

def wp(seq, east, north=0.0, hold=0.0):
    return (seq, 3, 16, hold, 0, 0, 0, int((HOME[0] + north / M_PER_DEG_LAT) * 1e7),
            int((HOME[1] + east / M_PER_DEG_LON) * 1e7), 20.0)

def spd(seq, v):
    return (seq, 2, 178, 1, v, -1, 0, 0, 0, 0.0)

def mission(legs):
    """legs: list of (east, north, speed)"""
    items = [(0, 0, 16, 0, 0, 0, 0, int(HOME[0] * 1e7), int(HOME[1] * 1e7), HOME[2]),
             (1, 3, 22, 0, 0, 0, 0, int(HOME[0] * 1e7), int(HOME[1] * 1e7), 20.0)]
    items.append(wp(2, 0.0))
    for (e, n, v) in legs:
        items.append(spd(len(items), v))
        items.append(wp(len(items), e, n))
    return items

def upload(items):
    m.mav.mission_count_send(TS, TC, len(items), 0)
    t0 = time.time()
    while time.time() - t0 < 15:
        msg = m.recv_match(blocking=True, timeout=0.2)
        if msg is None:
            continue
        handle(msg)
        ty = msg.get_type()
        if ty in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
            s = msg.seq
            it = items[s]
            m.mav.mission_item_int_send(TS, TC, it[0], it[1], it[2], 0, 1, it[3], it[4], it[5], it[6],
                                        it[7], it[8], it[9], 0)
        elif ty == "MISSION_ACK":
            return msg.type, time.time() - t0
    return None, time.time() - t0

def cmd(c, p):
    m.mav.command_long_send(TS, TC, c, 0, *p)
    t0 = time.time()
    while time.time() - t0 < 3:
        msg = m.recv_match(blocking=True, timeout=0.2)
        if msg is None:
            continue
        handle(msg)
        if msg.get_type() == "COMMAND_ACK" and msg.command == c:
            return msg.result
    return None

def set_mode(n):
    return cmd(176, [1, n, 0, 0, 0, 0, 0])

def restarts_since(t):
    return [x for (tt, x) in texts if tt >= t and x.startswith("Auto mission changed")]


def speed():
    """Horizontal ground speed from the last GLOBAL_POSITION_INT, m/s."""
    p = pos[0]
    return math.hypot(p.vx, p.vy) / 100.0 if p else float("nan")


def profile(secs, every=0.25):
    """Speeds sampled every `every` seconds for `secs` seconds, m/s."""
    out = []
    t0 = time.time()
    while time.time() - t0 < secs:
        pump(every)
        out.append(round(speed(), 1))
    return out


def fly(base):
    """Once arming is accepted (then disarm): upload `base`, arm in GUIDED, AUTO, MISSION_START."""
    while True:
        set_mode(4)
        r = cmd(400, [1, 0, 0, 0, 0, 0, 0])
        if r == 0:
            break
        pump(1.0)
        if time.time() - T0 > 90:
            sys.exit("never ready")
    cmd(400, [0, 0, 0, 0, 0, 0, 0])
    pump(1)
    print("upload base", upload(base), flush=True)
    set_mode(4)
    print("arm", cmd(400, [1, 0, 0, 0, 0, 0, 0]))
    print("auto", set_mode(3))
    print("start", cmd(300, [0, 0, 0, 0, 0, 0, 0]))


def phase_window():
    # 10 legs of 60 m east at 6 m/s.
    base_legs = [(60.0 * k, 0.0, 6.0) for k in range(1, 11)]
    base = mission(base_legs)
    # ready: arm in GUIDED until accepted
    fly(base)

    def wait_current(seq, tmax=60):
        t0 = time.time()
        while time.time() - t0 < tmax:
            pump(0.2)
            if cur[0] is not None and cur[0] >= seq:
                return True
        return False

    assert wait_current(4), "never flew to 4"
    pump(1.0)

    def variant(name, items, expect):
        c0 = cur[0]
        t = time.time()
        res = upload(items)
        pump(1.5)
        r = restarts_since(t)
        print(f"CASE {name}: current {c0}->{cur[0]} upload={res} restarts={len(r)} content_compare_would_give={expect}", flush=True)
        return c0

    def moved(legs, k, de=0.0, dn=15.0):
        legs = list(legs)
        e, n, v = legs[k]
        legs[k] = (e + de, n + dn, v)
        return legs

    cur_legs = list(base_legs)
    # current NAV seq c = 2 + 2*j  -> leg index j-1
    def leg_of(seq):
        return (seq - 2) // 2 - 1

    variant("identical", mission(cur_legs), 0)
    c = cur[0]; j = leg_of(c)
    # 4th NAV ahead (current + 3)
    cur_legs = moved(cur_legs, j + 3); variant("nav+3 moved", mission(cur_legs), 0)
    c = cur[0]; j = leg_of(c)
    cur_legs = moved(cur_legs, j + 2); variant("nav+2 moved", mission(cur_legs), "1 (4.5 detector: 3 NAV)")
    c = cur[0]; j = leg_of(c)
    # DO before nav+1 changed
    l2 = list(cur_legs); e, n, v = l2[j + 1]; l2[j + 1] = (e, n, 7.0); cur_legs = l2
    variant("do before nav+1 speed", mission(cur_legs), 0)
    c = cur[0]; j = leg_of(c)
    cur_legs = moved(cur_legs, j + 1); variant("nav+1 moved", mission(cur_legs), 1)
    c = cur[0]; j = leg_of(c)
    # appended (count grows), window intact
    cur_legs = cur_legs + [(660.0, 0.0, 6.0)]; variant("appended", mission(cur_legs), 0)
    c = cur[0]; j = leg_of(c)
    # truncated after nav+3
    cur_legs = cur_legs[: j + 4]; variant("truncated after nav+3", mission(cur_legs), 0)
    c = cur[0]; j = leg_of(c)
    cur_legs = moved(cur_legs, j, 0.0, 10.0); variant("current moved", mission(cur_legs), 1)
    # near the end: fewer than 3 NAV ahead, then append
    wait_current(2 + 2 * (len(cur_legs) - 1), 120)
    pump(0.5)
    cur_legs = cur_legs + [(cur_legs[-1][0] + 60, 0.0, 6.0)]
    variant("append when <3 NAV ahead", mission(cur_legs), "1? (count)")
    print("texts total:", len(restarts_since(0)))
    set_mode(6)
    pump(1)

def phase_speed():
    base_legs = [(80.0 * k, 0.0, 8.0) for k in range(1, 11)]
    base = mission(base_legs)
    fly(base)

    def wait_current(seq, tmax=90):
        t0 = time.time()
        while time.time() - t0 < tmax:
            pump(0.2)
            if cur[0] is not None and cur[0] >= seq:
                return True
        return False

    def partial(items, k):
        m.mav.mission_write_partial_list_send(TS, TC, k, k, 0)
        t0 = time.time()
        while time.time() - t0 < 5:
            msg = m.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            handle(msg)
            ty = msg.get_type()
            if ty in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
                it = items[msg.seq]
                m.mav.mission_item_int_send(TS, TC, it[0], it[1], it[2], 0, 1, it[3], it[4], it[5], it[6],
                                            it[7], it[8], it[9], 0)
            elif ty == "MISSION_ACK":
                return msg.type
        return None

    assert wait_current(6), "never flew to 6"
    print("CASE no write: speed", profile(6), flush=True)
    t = time.time(); r = partial(base, 20); v = profile(6)
    print("CASE partial identical item 20: ack", r, "restarts", len(restarts_since(t)), "speed", v, flush=True)
    legs2 = list(base_legs); legs2[9] = (800.0, 20.0, 8.0); m2 = mission(legs2)
    t = time.time(); r = partial(m2, 21); v = profile(6)
    print("CASE partial changed item 21 (last wp): ack", r, "restarts", len(restarts_since(t)), "speed", v, flush=True)
    t = time.time(); r = upload(m2); v = profile(6)
    print("CASE full identical upload: ", r, "restarts", len(restarts_since(t)), "speed", v, flush=True)
    print("current", cur[0])
    set_mode(6)
    pump(1)


def phase_stop():
    """A write that leaves no NAV command at or after the current NAV index (a DO item stored
    there, nothing after it): ArduCopter reports "failed to restart command". What does the
    vehicle do then, after MISSION_SET_CURRENT, and after MAV_CMD_MISSION_START?"""
    base_legs = [(80.0 * k, 0.0, 8.0) for k in range(1, 11)]
    base = mission(base_legs)
    fly(base)
    t0 = time.time()
    while time.time() - t0 < 90 and not (cur[0] is not None and cur[0] >= 6):
        pump(0.2)
    assert cur[0] is not None and cur[0] >= 6, "never flew to 6"

    j = cur[0]
    # home, wp 1 .. : NAV items at odd seqs, the last item (seq j) a DO_CHANGE_SPEED
    short = [base[0]]
    while len(short) < j:
        short.append(wp(len(short), 80.0 * (len(short) + 4), 0.0))
        if len(short) < j:
            short.append(spd(len(short), 8.0))
    short.append(spd(len(short), 8.0))
    t = time.time(); r = upload(short); v = profile(6, 0.5)
    print(f"CASE stop: flying NAV {j}, uploaded {len(short)} items (seq {j} a DO, none after):",
          "ack", r, "texts", restarts_since(t), "speed", v, "current", cur[0], flush=True)
    m.mav.mission_set_current_send(TS, TC, 1)
    t = time.time(); v = profile(6, 0.5)
    print("CASE stop: after MISSION_SET_CURRENT 1: speed", v, "current", cur[0], flush=True)
    r = cmd(300, [0, 0, 0, 0, 0, 0, 0])
    v = profile(8, 0.5)
    print("CASE stop: MISSION_START ->", r, "speed", v, "current", cur[0], flush=True)
    r = cmd(300, [0, 0, 0, 0, 0, 0, 0])
    t = time.time(); v = profile(4, 0.5)
    print("CASE stop: MISSION_START while running ->", r, "restarts", len(restarts_since(t)),
          "speed", v, "current", cur[0], flush=True)
    set_mode(6)
    pump(1)


def phase_departure(hold):
    """When does a ground station learn that the start waypoint (seq 2) is done? Takeoff,
    the start waypoint with `hold` seconds, 100 m east at 8 m/s; MISSION_CURRENT at 2 Hz.
    Prints the arrival of MISSION_ITEM_REACHED, the mission STATUSTEXTs and MISSION_CURRENT
    changes (ArduCopter 4.5.7 SITL, 2026-12-23: REACHED seq=3, the DO_CHANGE_SPEED after the
    start waypoint, with "Reached command #2" and "Mission: 4 WP" in the same instant, after
    the hold; MISSION_CURRENT seq=4 0.1-0.5 s later)."""
    base = [(0, 0, 16, 0, 0, 0, 0, int(HOME[0] * 1e7), int(HOME[1] * 1e7), HOME[2]),
            (1, 3, 22, 0, 0, 0, 0, int(HOME[0] * 1e7), int(HOME[1] * 1e7), 20.0),
            wp(2, 0.0, hold=hold), spd(3, 8.0), wp(4, 100.0)]
    print("interval MISSION_CURRENT 2 Hz", cmd(511, [42, 5e5, 0, 0, 0, 0, 0]), flush=True)
    fly(base)
    last = None
    t_end = time.time() + 45
    while time.time() < t_end:
        msg = m.recv_match(blocking=True, timeout=0.05)
        if msg is None:
            continue
        ty, at = msg.get_type(), time.time() - T0
        if ty == "MISSION_ITEM_REACHED":
            print(f"CASE departure hold={hold}: [{at:7.3f}] MISSION_ITEM_REACHED seq={msg.seq}", flush=True)
        elif ty == "STATUSTEXT" and msg.text.startswith(("Reached", "Mission")):
            print(f"CASE departure hold={hold}: [{at:7.3f}] TEXT {msg.text}", flush=True)
        elif ty == "MISSION_CURRENT" and msg.seq != last:
            last = msg.seq
            print(f"CASE departure hold={hold}: [{at:7.3f}] MISSION_CURRENT seq={msg.seq}", flush=True)


if phase == "window":
    phase_window()
elif phase == "departure":
    phase_departure(float(sys.argv[3]) if len(sys.argv) > 3 else 0.0)
elif phase == "stop":
    phase_stop()
else:
    phase_speed()
