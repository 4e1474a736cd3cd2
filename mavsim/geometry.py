"""The one home of the small rotation and pinhole facts (pure numpy; scipy's Rotation is too slow
for hot loops).

Quaternions are (w, x, y, z) and rotate body FRD vectors into NED: v_ned = R(q) @ v_body.
Euler angles are ZYX (yaw, pitch, roll) aerospace angles.
"""

from __future__ import annotations

import math

import numpy as np


def euler_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def quat_to_rotmat_rows(q_wxyz) -> tuple[tuple[float, float, float], ...]:
    """Body->NED rotation from a (w, x, y, z) quaternion as three row tuples of Python floats.

    The quaternion is normalised here (s = 2 / |q|^2, tolerant to integration drift); a zero
    quaternion raises ValueError. This is the one formula: `quat_to_rotmat` wraps it in an array
    and `mavsim.render.CameraRenderer._pose_scalars` unpacks it in the render hot loop.
    """
    w, x, y, z = float(q_wxyz[0]), float(q_wxyz[1]), float(q_wxyz[2]), float(q_wxyz[3])
    n = w * w + x * x + y * y + z * z
    if not n > 1e-12:
        raise ValueError(f"quat_wxyz {tuple(q_wxyz)!r} has zero norm")
    s = 2.0 / n
    return (
        (1.0 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)),
        (s * (x * y + w * z), 1.0 - s * (x * x + z * z), s * (y * z - w * x)),
        (s * (x * z - w * y), s * (y * z + w * x), 1.0 - s * (x * x + y * y)),
    )


def quat_to_rotmat(q_wxyz) -> np.ndarray:
    """3x3 body->NED rotation matrix R(q), v_ned = R @ v_body (q normalised; see `quat_to_rotmat_rows`)."""
    return np.array(quat_to_rotmat_rows(q_wxyz))


def yaw_quat(yaw_rad: float) -> np.ndarray:
    """Level attitude with heading `yaw_rad` (rotation about NED down): (cos(yaw/2), 0, 0, sin(yaw/2))."""
    return np.array([math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)])


def wrap_pi(a: float) -> float:
    """An angle in [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def quat_yaw(q_wxyz) -> float:
    """ZYX yaw (heading, rad, in (-pi, pi]) of a unit (w, x, y, z) quaternion."""
    w, x, y, z = (float(v) for v in q_wxyz)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def pinhole_half_fov_rad(size_px: float, focal_px: float) -> float:
    """Half the field of view (rad) of a pinhole camera along one image axis: atan(size / 2 / focal).

    Horizontal: (width_px, fx); vertical: (height_px, fy).
    """
    return math.atan(0.5 * size_px / focal_px)


def pinhole_fov_deg(size_px: float, focal_px: float) -> float:
    """Full field of view (deg) of a pinhole camera along one image axis: (width_px, fx) gives the
    horizontal FOV, (height_px, fy) the vertical one."""
    return math.degrees(2.0 * pinhole_half_fov_rad(size_px, focal_px))
