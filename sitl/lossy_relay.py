#!/usr/bin/env python3
"""A seeded lossy UDP relay between a MAVLink client (the uploader) and a vehicle (the real SITL
or the mock): every datagram is dropped, duplicated or held back (reordered) with its own
probability, per direction, from a seeded random stream, so a run can be repeated.

  lossy_relay.py --vehicle-listen 127.0.0.1:14590 --client 127.0.0.1:14690 \
      --loss 0.1 [--dup 0.05] [--reorder 0.05] [--seed 1] [--duration 600]
      [--up-loss X --down-loss Y ...]

Ports: ArduCopter SITL sends to a UDP port (`udpclient`); the relay listens there
(--vehicle-listen) and answers to wherever the vehicle's datagrams come from. A vehicle that
listens instead (PX4's API link binds 14580+I) is given with --vehicle-send HOST:PORT. The client
side is `udpin:` on the uploader's end: the relay sends to --client and takes the uploader's
datagrams from that port's answers (any source port).

"up" is client -> vehicle, "down" is vehicle -> client. Reordering holds a datagram back until
the next one in the same direction has gone out (or 50 ms have passed). Prints READY once bound,
and counts per direction on exit (SIGTERM/SIGINT or --duration).
"""

import argparse
import random
import select
import signal
import socket
import sys
import time


def hostport(s):
    h, p = s.rsplit(":", 1)
    return h, int(p)


class Direction:
    def __init__(self, name, loss, dup, reorder, rng):
        self.name, self.loss, self.dup, self.reorder, self.rng = name, loss, dup, reorder, rng
        self.held = None  # (datagram, since)
        self.counts = dict(seen=0, sent=0, dropped=0, duplicated=0, reordered=0)

    def feed(self, data, send):
        """One datagram in; calls send(bytes) for what goes out now."""
        self.counts["seen"] += 1
        if self.rng.random() < self.loss:
            self.counts["dropped"] += 1
            return
        copies = 2 if self.rng.random() < self.dup else 1
        if copies == 2:
            self.counts["duplicated"] += 1
        hold = self.held is None and self.rng.random() < self.reorder
        for _ in range(copies):
            if hold:
                self.held = (data, time.monotonic())
                self.counts["reordered"] += 1
                hold = False
                continue
            send(data)
            self.counts["sent"] += 1
            if self.held is not None:
                send(self.held[0])
                self.counts["sent"] += 1
                self.held = None

    def flush_old(self, send, max_age=0.05):
        if self.held is not None and time.monotonic() - self.held[1] > max_age:
            send(self.held[0])
            self.counts["sent"] += 1
            self.held = None


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--vehicle-listen", type=hostport,
                   help="HOST:PORT to bind for a vehicle that sends to it (ArduPilot SITL)")
    g.add_argument("--vehicle-send", type=hostport,
                   help="HOST:PORT of a vehicle that listens (PX4's API link, the mock's udpin)")
    ap.add_argument("--client", type=hostport, required=True,
                    help="HOST:PORT the uploader listens on (its udpin:)")
    ap.add_argument("--loss", type=float, default=0.0, help="drop probability, each way")
    ap.add_argument("--dup", type=float, default=0.0, help="duplication probability, each way")
    ap.add_argument("--reorder", type=float, default=0.0, help="hold-back probability, each way")
    for d in ("up", "down"):
        for k in ("loss", "dup", "reorder"):
            ap.add_argument(f"--{d}-{k}", type=float, default=None)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration", type=float, default=600.0, help="seconds before exiting")
    a = ap.parse_args()
    for name, v in vars(a).items():
        if any(name.endswith(k) for k in ("loss", "dup", "reorder")) and v is not None:
            if not 0.0 <= v <= 1.0:
                ap.error(f"--{name.replace('_', '-')} = {v} is out of range (allowed 0 ..= 1)")

    def param(d, k):
        v = getattr(a, f"{d}_{k}")
        return getattr(a, k) if v is None else v

    rng = random.Random(a.seed)
    up = Direction("up", param("up", "loss"), param("up", "dup"), param("up", "reorder"),
                   random.Random(rng.getrandbits(64)))
    down = Direction("down", param("down", "loss"), param("down", "dup"),
                     param("down", "reorder"), random.Random(rng.getrandbits(64)))

    vsock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    if a.vehicle_listen:
        vsock.bind(a.vehicle_listen)
        vehicle_addr = None  # learnt from the first datagram
    else:
        vsock.bind(("127.0.0.1", 0))
        vehicle_addr = a.vehicle_send
    csock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    csock.bind(("127.0.0.1", 0))
    print("READY", flush=True)

    stop = [False]

    def on_signal(*_):
        stop[0] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    end = time.monotonic() + a.duration

    def to_client(d):
        try:
            csock.sendto(d, a.client)
        except OSError:
            pass  # nobody listening yet: a lost datagram

    def to_vehicle(d):
        if vehicle_addr is not None:
            try:
                vsock.sendto(d, vehicle_addr)
            except OSError:
                pass

    while not stop[0] and time.monotonic() < end:
        try:
            r, _, _ = select.select([vsock, csock], [], [], 0.01)
        except InterruptedError:
            continue
        for s in r:
            try:
                data, addr = s.recvfrom(65535)
            except OSError:
                continue
            if s is vsock:
                if a.vehicle_listen:
                    vehicle_addr = addr
                down.feed(data, to_client)
            else:
                up.feed(data, to_vehicle)
        up.flush_old(to_vehicle)
        down.flush_old(to_client)
    for d in (up, down):
        c = d.counts
        print(f"{d.name}: " + " ".join(f"{k}={v}" for k, v in c.items()), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
