"""Which links PX4 sends its STATUSTEXTs to: a probe on the API link arms and disarms (each
answered with a text) while sending HEARTBEATs as a ground station or as an onboard controller
(the daemon's type), and prints the texts it heard (sitl/README "Checked against the real
autopilots": PX4 1.14 sends them only where a ground station is heard).

    /work/shared/sitl/start-px4 6 &     # then, one after another:
    sitl/.venv/bin/python sitl/probe_px4_statustext.py udpin:127.0.0.1:14546 255 190 6
    sitl/.venv/bin/python sitl/probe_px4_statustext.py udpin:127.0.0.1:14546 1 191 18

Arguments: URL, the probe's system id, component id and MAV_TYPE (6 GCS, 18 onboard
controller). About 10 s each.
"""
import sys
import time

from pymavlink import mavutil

url, sysid, comp, mtype = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
m = mavutil.mavlink_connection(url, source_system=sysid, source_component=comp)
m.wait_heartbeat(timeout=60)
tgt = m.target_system
last = 0.0
texts = []


def pump(d):
    global last
    end = time.time() + d
    while time.time() < end:
        if time.time() - last > 1:
            m.mav.heartbeat_send(mtype, 8, 0, 0, 0)
            last = time.time()
        msg = m.recv_match(type="STATUSTEXT", blocking=True, timeout=0.05)
        if msg:
            texts.append(msg.text.strip())


pump(3)
m.mav.command_long_send(tgt, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # arm
pump(2)
m.mav.command_long_send(tgt, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)  # disarm
pump(2)
print(f"system {sysid} component {comp} MAV_TYPE {mtype}: {texts}", flush=True)
