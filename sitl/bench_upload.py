#!/usr/bin/env python3
"""Upload benchmark (issue 4 "Performance"); run through sitl/bench_upload.sh.

1. Speed on loopback against the real MAVSDK vehicle (sitl/mavsdk_vehicle.py): N = 100 and 500
   items, RUNS runs each, with skyrelay (`skyrelay upload --waypoints FILE --json`, time =
   its `upload_seconds`, MISSION_COUNT to final ACK), MAVSDK's own uploader
   (MissionRaw.upload_mission, time = the call) and a plain pymavlink uploader (time = COUNT to
   ACK). Prints the median items/s of each and the ratios.
2. Robustness: LOSS_RUNS uploads of LOSS_ITEMS items by skyrelay (with its read-back
   verification) against the mock autopilot dropping LOSS of the datagrams in each direction,
   in both personalities; prints how many were verified. The pymavlink uploader is run the same
   way for comparison.

3. Lossy links to the real vehicle (set SITL_UDP=PORT, the UDP port a running ArduCopter SITL
   sends to, e.g. 14590 for `start-arducopter 4`): LOSS_RUNS uploads of LOSS_ITEMS items by
   skyrelay (verified by read-back) through sitl/lossy_relay.py at each of SITL_LOSSES (default
   0.1,0.3) each way, relay seeded per run; prints verified counts and the median wall time
   (upload + verification). SITL_ONLY=1 skips 1 and 2. SITL_LOSS_TOOLS=skyrelay,mavsdk,pymavlink
   adds MAVSDK's uploader and plain pymavlink through the same relay (upload only, no read-back:
   "ok" counts their own success).

4. Speed against the real ArduCopter SITL (set SITL_UDP=PORT and/or SITL_TCP=PORT, 5800 for
   `start-arducopter 4`), side by side in one run: for each transport and each of SIZES, RUNS
   uploads with skyrelay (its adaptive send window, and `--upload-window 1`: one item per
   request, as before the window), MAVSDK's uploader and plain pymavlink. Time = MISSION_COUNT to
   the final ACK (skyrelay: `upload_seconds`; MAVSDK: the upload_mission() call); skyrelay's runs
   are verified by read-back. Prints median items/s and seconds, and a table in Markdown.

Each tool gets a fresh vehicle per N; every process is bounded by a timeout.
"""

import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
PY = sys.executable
sys.path.insert(0, HERE)
from pymavlink_upload import make_items  # noqa: E402

SKYRELAY = os.environ.get("SKYRELAY_BIN", os.path.join(ROOT, "target/release/skyrelay"))
MISSION = os.path.join(ROOT, "missions/paper-default.toml")
RUNS = int(os.environ.get("RUNS", "5"))
SIZES = [int(x) for x in os.environ.get("SIZES", "100,500").split(",")]
LOSS = float(os.environ.get("LOSS", "0.3"))
LOSS_RUNS = int(os.environ.get("LOSS_RUNS", "8"))
LOSS_ITEMS = int(os.environ.get("LOSS_ITEMS", "100"))
LOSS_TOOLS = os.environ.get("LOSS_TOOLS", "skyrelay,pymavlink").split(",")
LOSS_PERSONALITIES = os.environ.get("LOSS_PERSONALITIES", "ardupilot,px4").split(",")
TMP = tempfile.mkdtemp(prefix="skyrelay-bench-")


def free_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


class Peer:
    def __init__(self, argv, name):
        self.err = open(os.path.join(TMP, name + ".stderr"), "w")
        self.p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=self.err, text=True,
                                  env=dict(os.environ, MAVLINK20="1"))
        line = self.p.stdout.readline().strip()
        if line != "READY":
            self.stop()
            raise RuntimeError(f"{name} did not start: {open(self.err.name).read()[-500:]}")

    def stop(self):
        if self.p.poll() is None:
            self.p.kill()
        self.p.wait()
        self.err.close()


def mavsdk_vehicle():
    port = free_port()
    peer = Peer([PY, os.path.join(HERE, "mavsdk_vehicle.py"), "--port", str(port), "--out",
                 os.path.join(TMP, f"missions-{port}.json"), "--duration", "300"],
                f"mavsdk_vehicle-{port}")
    return peer, port


def mock(args):
    port = free_port()
    peer = Peer([PY, os.path.join(HERE, "mock_autopilot.py"), "--connect",
                 f"udpin:127.0.0.1:{port}", "--duration", "900", *args], f"mock-{port}")
    return peer, port


def write_wpl(items, path):
    with open(path, "w") as f:
        f.write("QGC WPL 110\n")
        for it in items:
            f.write("\t".join(str(v) for v in (
                it["seq"], 1 if it["seq"] == 0 else 0, it["frame"], it["command"],
                it["param1"], it["param2"], it["param3"], it["param4"],
                "%.7f" % (it["x"] / 1e7), "%.7f" % (it["y"] / 1e7), "%.6f" % it["z"],
                it["autocontinue"])) + "\n")


def run_json(argv, timeout):
    try:
        out = subprocess.run(argv, capture_output=True, text=True, timeout=timeout,
                             env=dict(os.environ, MAVLINK20="1"), cwd=HERE)
    except subprocess.TimeoutExpired:
        return [{"ok": False, "error": f"killed after {timeout} s"}]
    res = []
    for line in out.stdout.splitlines():
        line = line.strip()
        if line.startswith("{"):
            try:
                res.append(json.loads(line))
            except ValueError:
                pass
    if not res:
        res.append({"ok": False, "error": (out.stderr or "no output")[-300:].strip()})
    return res


def skyrelay_upload(port, wpl, timeout=180, verify=True):
    argv = [SKYRELAY, "upload", "--waypoints", wpl, "--connect", f"udpout:127.0.0.1:{port}",
            "--json"]
    if not verify:
        argv.append("--no-verify")
    return run_json(argv, timeout)[-1]


def pymavlink_upload(port, n, home_item, timeout=120, verify=False):
    argv = [PY, os.path.join(HERE, "pymavlink_upload.py"), "--connect",
            f"udpout:127.0.0.1:{port}", "--items", str(n), "--timeout", "60"]
    if home_item:
        argv.append("--home-item")
    if verify:
        argv.append("--verify")
    return run_json(argv, timeout)[-1]


def rate(r):
    s = r.get("upload_seconds", r.get("seconds"))
    if not r.get("ok") or not s:
        return None
    return r.get("items", 0) / s


def median(xs):
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def fmt(x):
    return "   n/a" if x is None else f"{x:9.0f}"


def speed():
    print(f"== speed: loopback, MAVSDK MissionRawServer vehicle, {RUNS} runs each "
          f"(items/s, median; upload only: MISSION_COUNT to final ACK)")
    rows = []
    for n in SIZES:
        items = make_items(n, home_item=False)
        wpl = os.path.join(TMP, f"bench-{n}.waypoints")
        write_wpl(items, wpl)
        res = {}
        # skyrelay
        peer, port = mavsdk_vehicle()
        try:
            rs = [skyrelay_upload(port, wpl) for _ in range(RUNS)]
        finally:
            peer.stop()
        res["skyrelay"] = rs
        # MAVSDK's own uploader
        peer, port = mavsdk_vehicle()
        try:
            rs = run_json([PY, os.path.join(HERE, "mavsdk_upload.py"), "--port", str(port),
                           "--items", str(n), "--runs", str(RUNS)], 300)
        finally:
            peer.stop()
        res["mavsdk"] = rs
        # plain pymavlink
        peer, port = mavsdk_vehicle()
        try:
            rs = [pymavlink_upload(port, n, False) for _ in range(RUNS)]
        finally:
            peer.stop()
        res["pymavlink"] = rs
        med = {k: median(rate(r) for r in v) for k, v in res.items()}
        ok = {k: sum(1 for r in v if r.get("ok")) for k, v in res.items()}
        ver = sum(1 for r in res["skyrelay"] if r.get("verified"))
        rows.append((n, med, ok))
        print(f"N={n:4d}  skyrelay {fmt(med['skyrelay'])} ({ok['skyrelay']}/{RUNS} ok, "
              f"{ver} verified)   MAVSDK {fmt(med['mavsdk'])} ({ok['mavsdk']}/{RUNS} ok)   "
              f"pymavlink {fmt(med['pymavlink'])} ({ok['pymavlink']}/{RUNS} ok)")
        sk = med["skyrelay"]
        if sk:
            for other in ("mavsdk", "pymavlink"):
                if med[other]:
                    print(f"        skyrelay / {other} = {sk / med[other]:.2f}")
        tot = [r.get("seconds") for r in res["skyrelay"] if r.get("ok")]
        if tot:
            print(f"        skyrelay upload+verify wall time, median {statistics.median(tot):.3f} s")
        bad = [r for v in res.values() for r in v if not r.get("ok")]
        for r in bad[:3]:
            print("        failure:", json.dumps(r)[:300])
    return rows


def loss():
    print(f"== robustness: {LOSS_RUNS} uploads of {LOSS_ITEMS} items per case, mock dropping "
          f"{LOSS:.0%} of datagrams each way")
    for pers in LOSS_PERSONALITIES:
        home = pers == "ardupilot"
        items = make_items(LOSS_ITEMS, home_item=home)
        wpl = os.path.join(TMP, f"loss-{pers}.waypoints")
        write_wpl(items, wpl)
        for tool in LOSS_TOOLS:
            verified, secs, fails = 0, [], []
            for run in range(LOSS_RUNS):
                peer, port = mock(["--personality", pers, "--drop", str(LOSS), "--seed",
                                   str(1000 + run)])
                try:
                    if tool == "skyrelay":
                        r = skyrelay_upload(port, wpl, timeout=240)
                    else:
                        r = pymavlink_upload(port, LOSS_ITEMS, home, timeout=150, verify=True)
                finally:
                    peer.stop()
                if r.get("ok") and r.get("verified"):
                    verified += 1
                    secs.append(r.get("seconds", 0.0))
                else:
                    fails.append(r)
            med = f", median {statistics.median(secs):.1f} s" if secs else ""
            print(f"{pers:9s} {tool:9s}: {verified}/{LOSS_RUNS} verified{med}")
            for r in fails[:2]:
                print("        failure:", json.dumps(r)[:300])


SITL_UDP = os.environ.get("SITL_UDP")
SITL_LOSSES = [float(x) for x in os.environ.get("SITL_LOSSES", "0.1,0.3").split(",")]
SITL_DUP = float(os.environ.get("SITL_DUP", "0"))


def relay(vehicle_port, client_port, loss, dup, seed):
    return Peer([PY, os.path.join(HERE, "lossy_relay.py"), "--vehicle-listen",
                 f"127.0.0.1:{vehicle_port}", "--client", f"127.0.0.1:{client_port}", "--loss",
                 str(loss), "--dup", str(dup), "--seed", str(seed), "--duration", "300"],
                f"relay-{client_port}")


def sitl_loss():
    print(f"== lossy link to the real ArduCopter SITL (UDP {SITL_UDP}): {LOSS_RUNS} uploads of "
          f"{LOSS_ITEMS} items per case through sitl/lossy_relay.py, verified by read-back")
    items = make_items(LOSS_ITEMS, home_item=True)
    wpl = os.path.join(TMP, "sitl-loss.waypoints")
    write_wpl(items, wpl)
    rows = []
    for loss_p in SITL_LOSSES:
        for tool in SITL_LOSS_TOOLS:
            verified, secs, fails = 0, [], []
            for run in range(LOSS_RUNS):
                cport = free_port()
                peer = relay(SITL_UDP, cport, loss_p, SITL_DUP, 1000 + run)
                try:
                    if tool == "skyrelay":
                        argv = [SKYRELAY, "upload", "--waypoints", wpl, "--connect",
                                f"udpin:127.0.0.1:{cport}", "--json"]
                        r = run_json(argv, 240)[-1]
                    elif tool == "mavsdk":
                        r = run_json([PY, os.path.join(HERE, "mavsdk_upload.py"), "--url",
                                      f"udpin://127.0.0.1:{cport}", "--items", str(LOSS_ITEMS),
                                      "--home-item"], 120)[-1]
                        r["verified"] = r.get("ok")  # its own success, no read-back
                    else:
                        r = pymavlink_upload_url(f"udpin:127.0.0.1:{cport}", LOSS_ITEMS)
                finally:
                    peer.stop()
                if r.get("ok") and r.get("verified"):
                    verified += 1
                    secs.append(r.get("seconds", 0.0))
                else:
                    fails.append(r)
            med = f", median {statistics.median(secs):.2f} s" if secs else ""
            rng = f" (min {min(secs):.2f}, max {max(secs):.2f})" if secs else ""
            dup = f" + {SITL_DUP:.0%} duplicates" if SITL_DUP else ""
            what = "verified" if tool != "mavsdk" else "ok (no read-back)"
            print(f"loss {loss_p:.0%} each way{dup}: {tool} {verified}/{LOSS_RUNS} {what}{med}{rng}",
                  flush=True)
            rows.append((loss_p, tool, verified, secs))
            for r in fails[:2]:
                print("        failure:", json.dumps(r)[:300])
    print("\n| loss each way | uploader | verified | median s (min–max) |")
    print("|---|---|---|---|")
    for loss_p, tool, verified, secs in rows:
        med = (f"{statistics.median(secs):.2f} ({min(secs):.2f}–{max(secs):.2f})" if secs
               else "n/a")
        print(f"| {loss_p:.0%} | {tool} | {verified}/{LOSS_RUNS} | {med} |")
    print(flush=True)


def pymavlink_upload_url(url, n, timeout=60):
    argv = [PY, os.path.join(HERE, "pymavlink_upload.py"), "--connect", url, "--items", str(n),
            "--home-item", "--verify", "--timeout", "30"]
    return run_json(argv, timeout + 30)[-1]


SITL_TCP = os.environ.get("SITL_TCP")
SITL_LOSS_TOOLS = os.environ.get("SITL_LOSS_TOOLS", "skyrelay").split(",")


def sitl_urls(transport):
    """(skyrelay, MAVSDK, pymavlink) connection strings for the SITL over `transport`."""
    if transport == "udp":
        return (f"udpin:127.0.0.1:{SITL_UDP}", f"udpin://127.0.0.1:{SITL_UDP}",
                f"udpin:127.0.0.1:{SITL_UDP}")
    return (f"tcpout:127.0.0.1:{SITL_TCP}", f"tcpout://127.0.0.1:{SITL_TCP}",
            f"tcp:127.0.0.1:{SITL_TCP}")


def sitl_speed():
    transports = [t for t, port in (("udp", SITL_UDP), ("tcp", SITL_TCP)) if port]
    print(f"== speed against the real ArduCopter SITL ({', '.join(transports)}), {RUNS} runs "
          f"each, median (upload only: MISSION_COUNT to final ACK; skyrelay verified by "
          f"read-back)", flush=True)
    rows = []
    for tr in transports:
        sky_url, sdk_url, pym_url = sitl_urls(tr)
        for n in SIZES:
            wpl = os.path.join(TMP, f"sitl-speed-{n}.waypoints")
            write_wpl(make_items(n, home_item=True), wpl)
            res = {}
            for name, extra in (("skyrelay", []), ("skyrelay W=1", ["--upload-window", "1"])):
                argv = [SKYRELAY, "upload", "--waypoints", wpl, "--connect", sky_url, "--json",
                        *extra]
                res[name] = [run_json(argv, 120)[-1] for _ in range(RUNS)]
            res["MAVSDK"] = run_json([PY, os.path.join(HERE, "mavsdk_upload.py"), "--url",
                                      sdk_url, "--items", str(n), "--runs", str(RUNS),
                                      "--home-item"], 60 + 30 * RUNS)
            res["pymavlink"] = [run_json([PY, os.path.join(HERE, "pymavlink_upload.py"),
                                          "--connect", pym_url, "--items", str(n),
                                          "--home-item", "--timeout", "60"], 90)[-1]
                                for _ in range(RUNS)]
            for name, rs in res.items():
                oks = [r for r in rs if r.get("ok")]
                secs = [r.get("upload_seconds", r.get("seconds")) for r in oks]
                ver = sum(1 for r in oks if r.get("verified"))
                med_s = statistics.median(secs) if secs else None
                rng = f"{min(secs):.3f}–{max(secs):.3f}" if secs else "n/a"
                rate_ = n / med_s if med_s else None
                verified = f", {ver} verified" if name.startswith("skyrelay") else ""
                print(f"{tr.upper()} N={n:4d} {name:13s} {len(oks)}/{len(rs)} ok{verified}: "
                      f"median {med_s or 0:.3f} s ({rng}), {fmt(rate_)} items/s", flush=True)
                rows.append((tr, n, name, len(oks), len(rs), ver, med_s, rng, rate_))
                for r in [r for r in rs if not r.get("ok")][:2]:
                    print("        failure:", json.dumps(r)[:300])
    print("\n| link | items | uploader | ok | median s (range) | items/s |")
    print("|---|---|---|---|---|---|")
    for tr, n, name, ok, tot, ver, med_s, rng, rate_ in rows:
        okv = f"{ok}/{tot}" + (f", {ver} verified" if name.startswith("skyrelay") else "")
        med = f"{med_s:.3f} ({rng})" if med_s else "n/a"
        print(f"| {tr.upper()} | {n} | {name} | {okv} | {med} | {fmt(rate_).strip()} |")
    print(flush=True)


def main():
    if not os.path.exists(SKYRELAY):
        print(f"no skyrelay binary at {SKYRELAY} (cargo build --release)")
        return 2
    t0 = time.time()
    sitl_only = os.environ.get("SITL_ONLY") == "1"
    if os.environ.get("SKIP_SPEED") != "1" and not sitl_only:
        speed()
    if os.environ.get("SKIP_LOSS") != "1" and LOSS_RUNS > 0 and not sitl_only:
        loss()
    if SITL_UDP or SITL_TCP:
        sitl_speed()
    if SITL_UDP and LOSS_RUNS > 0:
        sitl_loss()
    print(f"(bench took {time.time() - t0:.0f} s; scratch files in {TMP})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
