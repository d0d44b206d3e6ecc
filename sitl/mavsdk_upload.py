#!/usr/bin/env python3
"""MAVSDK's own mission uploader (PyPI `mavsdk` 4.x, `MissionRaw.upload_mission`) as a ground
station, for the upload benchmark. Connects to udpout://HOST:PORT (or --url, e.g.
udpin://127.0.0.1:14590 for ArduCopter SITL's UDP, tcpout://127.0.0.1:5800 for its TCP), waits for the autopilot,
uploads N items (the same items as pymavlink_upload.py makes) RUNS times, timing only the
upload_mission() calls, and prints one JSON line per run.

  mavsdk_upload.py --port 14560 --items 100 --runs 5 [--home-item] [--url URL]
"""

import argparse
import json
import sys
import time

from pymavlink_upload import make_items


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, help="the vehicle's UDP port (udpout://HOST:PORT)")
    p.add_argument("--url", help="a MAVSDK connection URL instead of --host/--port")
    p.add_argument("--items", type=int, required=True)
    p.add_argument("--runs", type=int, default=1)
    p.add_argument("--home-item", action="store_true", help="item 0 is home (ArduPilot)")
    p.add_argument("--timeout", type=float, default=20.0, help="wait for the autopilot, s")
    a = p.parse_args()

    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw import MissionItem, MissionRaw, MissionRawError

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    if a.url is None and a.port is None:
        p.error("give --port or --url")
    url = a.url or f"udpout://{a.host}:{a.port}"
    res = sdk.add_any_connection(url)
    if getattr(res, "name", str(res)) != "SUCCESS":
        print(json.dumps({"ok": False, "error": f"add_any_connection({url}): {res}"}))
        return 2
    system = sdk.first_autopilot(a.timeout)
    if system is None:
        print(json.dumps({"ok": False, "error": "no autopilot discovered"}))
        return 2
    mission = MissionRaw(system)
    raw = make_items(a.items, home_item=a.home_item)
    items = [MissionItem(seq=it["seq"], frame=it["frame"], command=it["command"],
                         current=1 if it["seq"] == 0 else 0, autocontinue=it["autocontinue"],
                         param1=it["param1"], param2=it["param2"], param3=it["param3"],
                         param4=it["param4"], x=it["x"], y=it["y"], z=it["z"], mission_type=0)
             for it in raw]
    rc = 0
    for _ in range(a.runs):
        t0 = time.perf_counter()
        try:
            mission.upload_mission(items)
            ok, why = True, "SUCCESS"
        except MissionRawError as e:
            ok, why = False, str(e.result.name)
            rc = 1
        secs = time.perf_counter() - t0
        print(json.dumps({"ok": ok, "seconds": secs, "items": len(items), "result": why,
                          "items_per_s": len(items) / secs if ok and secs > 0 else 0.0}),
              flush=True)
    mission.destroy()
    sdk.destroy()
    return rc


if __name__ == "__main__":
    sys.exit(main())
