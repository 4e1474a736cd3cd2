"""The landing task's facts, in one place (pure Python: the env, the companion and the metrics import it).

The paper's numbers and the values the project chose where the paper is silent
(docs/TRAINING.md lists every choice and why):

  START_ALTITUDE_M     2.8 m   the paper's start (and the companion's take-off for a controller)
  LOW_ALTITUDE_M       0.53 m  below it the cube zone applies and the marker no longer fits the view
  LAND_ALTITUDE_M      0.20 m  CG height at which an episode counts as landed (gear ~5 cm above ground);
                               the companion hands over to AUTO.LAND here
  CUBE_HALF_WIDTH_M    0.15 m  half width of the cube zone around the marker centre (project choice)
  MAX_STEPS            650     decisions per episode at most
  MARKER_LOST_PENALTY  -10     reward when the marker leaves the view (above LOW_ALTITUDE_M)
  LEFT_CUBE_PENALTY    -5      reward when the vehicle is below LOW_ALTITUDE_M outside the cube

`landing_reward` is eq. (8); `Outcome` names how an episode ends; `in_cube` / `left_cube` are the
cube-zone rule (the env ends an episode by it; a MAVLink flight only notes where it would have).
"""

from __future__ import annotations

import math
from enum import StrEnum

__all__ = [
    "START_ALTITUDE_M",
    "LOW_ALTITUDE_M",
    "LAND_ALTITUDE_M",
    "CUBE_HALF_WIDTH_M",
    "MAX_STEPS",
    "MARKER_LOST_PENALTY",
    "LEFT_CUBE_PENALTY",
    "Outcome",
    "OUTCOMES",
    "landing_reward",
    "landing_bonus",
    "in_cube",
    "left_cube",
    "heading_error_deg",
]

START_ALTITUDE_M = 2.8
LOW_ALTITUDE_M = 0.53
LAND_ALTITUDE_M = 0.20
CUBE_HALF_WIDTH_M = 0.15
MAX_STEPS = 650
MARKER_LOST_PENALTY = -10.0
LEFT_CUBE_PENALTY = -5.0


class Outcome(StrEnum):
    """How an episode ends (a str: records and JSON carry the plain value)."""

    LANDED = "landed"
    MARKER_LOST = "marker_lost"
    LEFT_CUBE = "left_cube"
    TIMEOUT = "timeout"


OUTCOMES: tuple[str, ...] = tuple(o.value for o in Outcome)


def landing_reward(z_m: float, d_m: float, init_z_m: float, max_r: float = 1.0, alpha: float = 1.0, beta: float = 1.0) -> float:
    """Eq. (8): MAX_R * (z / init_z) * alpha - d * beta (z: height, d: horizontal distance to the marker)."""
    return max_r * (z_m / init_z_m) * alpha - d_m * beta


def landing_bonus(d_m: float, bonus: float, radius_m: float) -> float:
    """A landing bonus graded by touchdown error (project addition to eq. 8, docs/TRAINING.md):
    `bonus` at d = 0, falling linearly to 0 at d = `radius_m` and staying 0 beyond."""
    if bonus == 0.0:
        return 0.0
    return bonus * max(0.0, 1.0 - d_m / radius_m)


def in_cube(dn_m: float, de_m: float, marker_yaw_rad: float, half_width_m: float = CUBE_HALF_WIDTH_M) -> bool:
    """Is the offset (north, east) from the marker centre inside the cube zone, |x|, |y| <= half width
    in the marker's own axes (turned by its yaw)?"""
    c, s = math.cos(marker_yaw_rad), math.sin(marker_yaw_rad)
    return abs(c * dn_m + s * de_m) <= half_width_m and abs(-s * dn_m + c * de_m) <= half_width_m


def left_cube(height_m: float, dn_m: float, de_m: float, marker_yaw_rad: float,
              low_altitude_m: float = LOW_ALTITUDE_M, half_width_m: float = CUBE_HALF_WIDTH_M) -> bool:
    """The paper's cube rule: below `low_altitude_m` (CG height) and outside the cube zone."""
    return height_m < low_altitude_m and not in_cube(dn_m, de_m, marker_yaw_rad, half_width_m)


def heading_error_deg(vehicle_yaw_rad: float, pad_yaw_rad: float) -> float:
    """The vehicle's heading against the pad's, in [-180, 180) deg: 0 for a landing aligned with the pad (every
    episode record's `heading_error_deg`, in-process and through MAVLink)."""
    return (math.degrees(vehicle_yaw_rad - pad_yaw_rad) + 180.0) % 360.0 - 180.0
