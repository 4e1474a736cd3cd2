"""Geodesy of the simulated world: home (`GeodeticOrigin`) and the flat-earth NED <-> geodetic mapping.

Pure math (no JSBSim): the SITL's GPS telemetry (`sitl.mavlink_telemetry`), the physics' origin
(`mavsim.jsbsim_fdm`) and the companion's ground-truth feed (`mavland.companion.ground_truth`)
use the same mapping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["GeodeticOrigin", "ned_to_geodetic", "geodetic_to_ned", "radii_m"]


@dataclass(frozen=True)
class GeodeticOrigin:
    """Home: the NED origin on the ground."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0


# WGS84, used for the flat-earth NED <-> geodetic mapping around home.
_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


def radii_m(lat_rad: float) -> tuple[float, float]:
    """Meridian and prime-vertical radii of curvature at a latitude."""
    s2 = math.sin(lat_rad) ** 2
    n = _WGS84_A / math.sqrt(1.0 - _WGS84_E2 * s2)
    m = _WGS84_A * (1.0 - _WGS84_E2) / (1.0 - _WGS84_E2 * s2) ** 1.5
    return m, n


def ned_to_geodetic(
    pos_ned_m: np.ndarray, home_lat_deg: float, home_lon_deg: float, home_alt_m: float
) -> tuple[float, float, float]:
    """Flat-earth mapping, exact to millimetres over the few tens of metres we fly."""
    lat0 = math.radians(home_lat_deg)
    m, n = radii_m(lat0)
    lat = home_lat_deg + math.degrees(float(pos_ned_m[0]) / m)
    lon = home_lon_deg + math.degrees(float(pos_ned_m[1]) / (n * math.cos(lat0)))
    return lat, _wrap_deg(lon), home_alt_m - float(pos_ned_m[2])


def _wrap_deg(lon_deg: float) -> float:
    """Longitude in [-180, 180): east of a home near the antimeridian is a small negative longitude.

    Values already in range come back bit-identical (the modulo would round them by ~1e-14 deg).
    """
    return lon_deg if -180.0 <= lon_deg < 180.0 else (lon_deg + 180.0) % 360.0 - 180.0


def geodetic_to_ned(lat_deg: float, lon_deg: float, alt_m: float, home: GeodeticOrigin) -> np.ndarray:
    """Inverse of `ned_to_geodetic`, with the same flat-earth radii at home."""
    lat0 = math.radians(home.lat_deg)
    m, n = radii_m(lat0)
    dn = math.radians(lat_deg - home.lat_deg) * m
    de = math.radians(_wrap_deg(lon_deg - home.lon_deg)) * n * math.cos(lat0)
    return np.array([dn, de, -(alt_m - home.alt_m)])
