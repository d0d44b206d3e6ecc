//! Local frame (origin S, x toward D, y left, z up) <-> WGS-84 and NED.
