"""Typed vehicle state in SI units and the NED world frame.

Everything outside `mavsim.jsbsim_fdm` sees the vehicle only through these types, so
JSBSim's imperial property names never leak into the rest of the code.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class VehicleState:
    """True vehicle state at one physics instant.

    Position is the centre of gravity in the local NED frame whose origin is on the
    ground at home (down = 0 is the ground plane). `quat_wxyz` rotates body FRD vectors
    into NED. `rates_body_radps` are roll/pitch/yaw rates (p, q, r) in the body frame.
    """

    time_s: float
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    quat_wxyz: np.ndarray
    rates_body_radps: np.ndarray
    euler_rpy_rad: np.ndarray
    on_ground: bool
    specific_force_body_mps2: np.ndarray = field(default_factory=lambda: np.zeros(3))  # what an IMU measures (FRD)

    @property
    def altitude_m(self) -> float:
        """Height of the centre of gravity above the ground plane."""
        return float(-self.pos_ned_m[2])

    @property
    def yaw_rad(self) -> float:
        return float(self.euler_rpy_rad[2])


@dataclass(frozen=True)
class TouchdownEvent:
    """First ground contact after being airborne."""

    time_s: float
    pos_ned_m: np.ndarray
    vertical_speed_mps: float  # positive down, measured just before contact
