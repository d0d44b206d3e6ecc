#!/usr/bin/env python3
"""A real MAVSDK peer acting as a vehicle: the PyPI `mavsdk` 4.x native binding (libcmavsdk,
the C++ MAVSDK library, no mavsdk_server process) configured as an autopilot component, with
its MissionRawServer plugin receiving missions on udpin://HOST:PORT.

Every mission it receives is appended to the JSON file given with --out (a JSON array of
{"t", "result", "items": [...]}; the file is replaced atomically after each mission, so a
reader never sees half of it). Prints READY on stdout once the connection is open; exits by
itself after --duration seconds.
"""

import argparse
import json
import os
import signal
import sys
import threading
import time


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--port", type=int, required=True, help="UDP port to listen on")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--sysid", type=int, default=1, help="system id (default 1)")
    p.add_argument("--compid", type=int, default=1, help="component id (default 1, autopilot)")
    p.add_argument("--out", required=True, help="JSON file the received missions are written to")
    p.add_argument("--duration", type=float, default=600.0, help="exit after S seconds (default 600)")
    a = p.parse_args()
    if not (1 <= a.sysid <= 255 and 1 <= a.compid <= 255):
        p.error("--sysid and --compid must be within 1..255")

    from mavsdk import Configuration, Mavsdk
    from mavsdk.plugins.mission_raw_server import MissionRawServer

    cfg = Configuration.create_manual(a.sysid, a.compid, True)
    sdk = Mavsdk(cfg)
    url = f"udpin://{a.host}:{a.port}"
    res = sdk.add_any_connection(url)
    if getattr(res, "name", str(res)) != "SUCCESS":
        sys.stderr.write(f"mavsdk_vehicle: add_any_connection({url}) failed: {res}\n")
        return 2
    server = MissionRawServer(sdk.server_component())

    missions = []
    lock = threading.Lock()

    def write():
        tmp = a.out + ".tmp"
        with open(tmp, "w") as f:
            json.dump(missions, f)
        os.replace(tmp, a.out)

    def on_mission(result, plan, _ud):
        items = [dict(seq=it.seq, frame=it.frame, command=it.command, current=it.current,
                      autocontinue=it.autocontinue, param1=it.param1, param2=it.param2,
                      param3=it.param3, param4=it.param4, x=it.x, y=it.y, z=it.z,
                      mission_type=it.mission_type) for it in plan.mission_items]
        with lock:
            missions.append({"t": time.time(), "result": result.name, "items": items})
            write()
        sys.stderr.write(f"mavsdk_vehicle: mission {result.name} with {len(items)} items\n")

    def on_clear(_v, _ud):
        with lock:
            missions.append({"t": time.time(), "result": "CLEAR_ALL", "items": []})
            write()

    server.subscribe_incoming_mission(on_mission)
    try:
        server.subscribe_clear_all(on_clear)
    except Exception as e:  # not essential
        sys.stderr.write(f"mavsdk_vehicle: subscribe_clear_all: {e}\n")
    with lock:
        write()

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    print("READY", flush=True)
    stop.wait(a.duration)
    server.destroy()
    sdk.destroy()
    return 0


if __name__ == "__main__":
    sys.exit(main())
