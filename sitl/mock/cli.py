"""The command line of mock_autopilot.py (every flag is documented in sitl/README.md)."""

import argparse

from .consts import AP_MODE_NAMES, MAV_MISSION_DENIED
from .params import parse_param_overrides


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
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter the mock answers PARAM_REQUEST_READ with (repeatable); "
                        "the defaults are the SITLs' (sitl/mock/params.py)")
    p.add_argument("--speed-efficiency", type=float, default=1.0, metavar="F",
                   help="PX4: fly mission legs at F times the commanded speed (PX4 1.14 SIH: "
                        "0.95-0.98; default 1)")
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
    p.add_argument("--clock-rate", type=float, default=1.0, metavar="R",
                   help="the vehicle's own clock (time_boot_ms) and its physics run at R times "
                        "the wall clock, as PX4 SIH's lockstep clock does on a loaded machine "
                        "(0.87-0.99 seen; default 1)")
    p.add_argument("--blackout", default="",
                   help='link outages "T0:T1,..." in seconds after start: every datagram in '
                        "both directions is dropped during [T0, T1)")
    p.add_argument("--nack-uploads-after", type=int, default=None,
                   help="after N accepted uploads, answer every further MISSION_COUNT with "
                        "MISSION_ACK(--nack-result); the stored mission stays")
    p.add_argument("--nack-result", type=int, default=MAV_MISSION_DENIED,
                   help="MAV_MISSION_RESULT for --nack-uploads-after (default 14, DENIED)")
    p.add_argument("--px4-opaque-id", action="store_true",
                   help="PX4 personality: give a CRC32 opaque_id in MISSION_ACK, MISSION_COUNT and "
                        "MISSION_CURRENT, and fill MISSION_CURRENT's total/state/mode, as PX4 >= 1.15 "
                        "does by its source (PX4 1.14, the SITL, sends 0 and only seq)")
    p.add_argument("--boot-no-space-s", type=float, default=0.0,
                   help="ArduPilot personality: answer MISSION_COUNT with MAV_MISSION_NO_SPACE "
                        "(\"Only 0 items are supported\") for S seconds after boot, as ArduCopter "
                        "SITL does for ~2 s (default 0: off)")
    p.add_argument("--arm-reject", type=int, default=0, metavar="N",
                   help="answer the first N arming commands with MAV_RESULT_TEMPORARILY_REJECTED "
                        "and a STATUSTEXT reason, as PX4 1.14 answers every denied arming "
                        "(default 0: off)")
    p.add_argument("--pilot-mode-at", default="",
                   help='pilot mode switches "T:MODE,..." T seconds after start; MODE an '
                        'ArduCopter mode number, or for PX4 "MAIN.SUB" (e.g. 4.3 AUTO.LOITER)')
    p.add_argument("--param-at", default="",
                   help='a ground station\'s PARAM_SET "T:NAME=VALUE,..." T seconds after start '
                        '(typed as --param; e.g. "25:FENCE_ENABLE=1" enables the fence in flight)')
    p.add_argument("--pilot-disarm-at", type=float, default=None,
                   help="the pilot disarms T seconds after start (no landed check)")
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
    for n in ("delay_ms", "jitter_ms", "duration", "lag_s", "wind_after", "boot_no_space_s"):
        if getattr(a, n) < 0:
            p.error(f"--{n.replace('_', '-')} must be >= 0")
    try:
        parse_param_overrides(a.param, a.personality == "ardupilot")
    except ValueError as e:
        p.error(str(e))
    a.param_schedule = []
    for part in filter(None, (s.strip() for s in a.param_at.split(","))):
        t, sep, spec = part.partition(":")
        try:
            t = float(t)
            if not sep or t < 0:
                raise ValueError
            parse_param_overrides([spec], a.personality == "ardupilot")
        except ValueError:
            p.error(f"--param-at entries must be T:NAME=VALUE with T >= 0, got {part!r}")
        a.param_schedule.append((t, spec))
    a.param_schedule.sort()
    if not 0.1 <= a.clock_rate <= 1.0:
        p.error("--clock-rate must be within 0.1..1")
    if a.v_max <= 0 or a.a_max <= 0 or a.sim_hz <= 0:
        p.error("--v-max, --a-max and --sim-hz must be > 0")
    if not (1 <= a.sysid <= 255 and 0 <= a.compid <= 255):
        p.error("--sysid must be 1..255 and --compid 0..255")
    if a.capacity < 0:
        p.error("--capacity must be >= 0")
    if a.arm_reject < 0:
        p.error("--arm-reject must be >= 0")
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
    a.pilot_modes = []
    if a.pilot_mode_at.strip():
        for part in a.pilot_mode_at.split(","):
            try:
                t, mode = part.split(":", 1)
                t = float(t)
                if t < 0:
                    raise ValueError
                if a.personality == "ardupilot":
                    m = (int(mode), 0)
                    if m[0] not in AP_MODE_NAMES:
                        raise ValueError
                else:
                    main, sub = mode.split(".")
                    m = (int(main), int(sub))
                a.pilot_modes.append((t, m))
            except ValueError:
                want = "MODE (an ArduCopter mode number)" if a.personality == "ardupilot" \
                    else "MAIN.SUB (PX4 main and sub mode numbers)"
                p.error(f"--pilot-mode-at entries must be T:{want} with T >= 0, got {part!r}")
        a.pilot_modes.sort()
    if a.pilot_disarm_at is not None and a.pilot_disarm_at < 0:
        p.error("--pilot-disarm-at must be >= 0")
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
