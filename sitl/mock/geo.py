"""Local NED geometry around home, as ArduPilot scales it."""

import math

from .consts import LOCATION_SCALING_FACTOR


class Geo:
    def __init__(self, lat, lon, alt):
        self.lat_e7 = int(round(lat * 1e7))
        self.lon_e7 = int(round(lon * 1e7))
        self.alt = alt
        self.lon_scale = max(math.cos(math.radians(lat)), 0.01)

    def ne_from_e7(self, lat_e7, lon_e7):
        n = (lat_e7 - self.lat_e7) * LOCATION_SCALING_FACTOR
        e = (lon_e7 - self.lon_e7) * LOCATION_SCALING_FACTOR * self.lon_scale
        return n, e

    def e7_from_ne(self, n, e):
        lat = self.lat_e7 + n / LOCATION_SCALING_FACTOR
        lon = self.lon_e7 + e / (LOCATION_SCALING_FACTOR * self.lon_scale)
        return int(round(lat)), int(round(lon))

    def item_ned(self, item):
        """Local NED (m) of a positional mission item, or None if it has no usable position."""
        frame = item["frame"]
        x, y, z = item["x"], item["y"], item["z"]
        if x == 0 and y == 0:
            return None
        if frame in (0, 5):  # absolute altitude
            down = -(z - self.alt)
        elif frame in (3, 6, 10, 11):  # relative to home (terrain treated as relative)
            down = -z
        else:
            return None
        n, e = self.ne_from_e7(x, y)
        return [n, e, down]


def vnorm(v):
    return math.sqrt(sum(c * c for c in v))


def vclamp(v, m):
    n = vnorm(v)
    if n > m > 0:
        return [c * m / n for c in v]
    if m <= 0:
        return [0.0 for _ in v]
    return list(v)
