#!/usr/bin/env python3
"""A plain pymavlink mission uploader, the way MAVProxy's wp module does it: send
MISSION_COUNT once, answer every MISSION_REQUEST / MISSION_REQUEST_INT with MISSION_ITEM_INT,
finish on MISSION_ACK. No retransmission of its own. Optionally read the mission back and
compare. Used by sitl/bench_upload.sh and to check the mock; prints one JSON line.

  pymavlink_upload.py --connect udpout:127.0.0.1:14550 --items 100 [--home-item] [--verify]
"""

import argparse
import json
import math
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402


def make_items(n, home=(-35.363262, 149.165237, 584.0), home_item=True):
    """n mission items: [home,] then waypoints on a 100 m circle at 20..40 m relative alt."""
    items = []
    lat0, lon0, alt0 = home
    for seq in range(n):
        if seq == 0 and home_item:
            items.append(dict(seq=0, frame=0, command=16, current=0, autocontinue=1, param1=0.0,
                              param2=0.0, param3=0.0, param4=0.0, x=int(round(lat0 * 1e7)),
                              y=int(round(lon0 * 1e7)), z=alt0))
            continue
        ang = 2 * math.pi * seq / max(n, 1)
        lat = lat0 + 100.0 * math.cos(ang) / 111319.5
        lon = lon0 + 100.0 * math.sin(ang) / (111319.5 * math.cos(math.radians(lat0)))
        items.append(dict(seq=seq, frame=3, command=16, current=0, autocontinue=1,
                          param1=0.0, param2=0.0, param3=0.0, param4=0.0,
                          x=int(round(lat * 1e7)), y=int(round(lon * 1e7)),
                          z=20.0 + 20.0 * seq / max(n, 1)))
    return items


def upload(conn, items, target, timeout):
    ts, tc = target
    conn.mav.mission_count_send(ts, tc, len(items), 0)
    t0 = time.time()
    deadline = t0 + timeout
    requested = set()
    while time.time() < deadline:
        m = conn.recv_match(type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"],
                            blocking=True, timeout=0.2)
        if m is None or m.get_srcSystem() != ts:
            continue
        if m.get_type() == "MISSION_ACK":
            if m.type == 0 and len(requested) == len(items):
                return True, time.time() - t0, "ACCEPTED"
            if m.type in (13,):  # ArduPilot's harmless INVALID_SEQUENCE
                continue
            return False, time.time() - t0, f"ACK {m.type}"
        if 0 <= m.seq < len(items):
            requested.add(m.seq)
            it = items[m.seq]
            conn.mav.mission_item_int_send(ts, tc, it["seq"], it["frame"], it["command"],
                                           it["current"], it["autocontinue"], it["param1"],
                                           it["param2"], it["param3"], it["param4"], it["x"],
                                           it["y"], it["z"], 0)
    return False, time.time() - t0, "timeout"


def download(conn, target, timeout):
    ts, tc = target
    deadline = time.time() + timeout
    conn.mav.mission_request_list_send(ts, tc, 0)
    count = None
    while time.time() < deadline and count is None:
        m = conn.recv_match(type="MISSION_COUNT", blocking=True, timeout=0.5)
        if m is not None:
            count = m.count
        else:
            conn.mav.mission_request_list_send(ts, tc, 0)
    if count is None:
        return None
    got = {}
    while time.time() < deadline and len(got) < count:
        missing = [s for s in range(count) if s not in got][:5]
        for s in missing:
            conn.mav.mission_request_int_send(ts, tc, s, 0)
        t_end = time.time() + 0.3
        while time.time() < t_end:
            m = conn.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=0.1)
            if m is not None and 0 <= m.seq < count:
                got[m.seq] = m
    if len(got) < count:
        return None
    conn.mav.mission_ack_send(ts, tc, 0, 0)
    return [got[s] for s in range(count)]


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--connect", required=True, help="pymavlink connection string, e.g. udpout:127.0.0.1:14550")
    p.add_argument("--items", type=int, required=True, help="number of items (including home item)")
    p.add_argument("--home-item", action="store_true", help="item 0 is home (ArduPilot)")
    p.add_argument("--verify", action="store_true", help="download and compare x, y, command")
    p.add_argument("--timeout", type=float, default=60.0, help="upload deadline in s")
    a = p.parse_args()
    conn = mavutil.mavlink_connection(a.connect, source_system=255, source_component=190,
                                      dialect="common")
    # wake a udpin peer and find the vehicle
    hb = None
    t_end = time.time() + 10
    while hb is None and time.time() < t_end:
        conn.mav.heartbeat_send(6, 8, 0, 0, 0)
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
    if hb is None:
        print(json.dumps({"ok": False, "error": "no heartbeat"}))
        return 1
    target = (hb.get_srcSystem(), hb.get_srcComponent())
    items = make_items(a.items, home_item=a.home_item)
    ok, secs, why = upload(conn, items, target, a.timeout)
    out = {"ok": ok, "seconds": secs, "items": len(items), "result": why,
           "items_per_s": (len(items) / secs) if ok and secs > 0 else 0.0}
    if a.verify:
        back = download(conn, target, 30.0)
        if back is None:
            out["verified"] = False
        else:
            start = 1 if a.home_item else 0
            out["verified"] = len(back) == len(items) and all(
                back[i].x == items[i]["x"] and back[i].y == items[i]["y"]
                and back[i].command == items[i]["command"] for i in range(start, len(items)))
    print(json.dumps(out))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
