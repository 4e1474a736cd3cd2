"""The policy's action table: index -> body-frame velocity command (torch- and gymnasium-free).

Shared by training (`mavland.landing_env`) and flying (the companion app), so both send the same
setpoints for the same action index.

Table (paper section 4.1: "forward, stop and backward" in x and y, -0.15 / 0 / +0.15 m/s, nine
behaviours, fixed 0.1 m/s descent):

    index = 3 * ix + iy,  vx = LEVELS[ix],  vy = LEVELS[iy],  LEVELS = (-0.15, 0.0, +0.15)

    idx  vx     vy          idx  vx     vy          idx  vx     vy
     0  -0.15  -0.15         3   0.00  -0.15         6  +0.15  -0.15
     1  -0.15   0.00         4   0.00   0.00         7  +0.15   0.00
     2  -0.15  +0.15         5   0.00  +0.15         8  +0.15  +0.15

vx is forward (vehicle nose), vy is right, both m/s in the body frame (PX4 BODY_NED: rotated
into NED by the current yaw, so tilt does not leak into the command); vz = +DESCENT_MPS is down
(NED sign), constant for every action. One action is held for one decision period
(1 / DECISION_RATE_HZ s).
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "LEVELS_MPS",
    "SPEED_MPS",
    "DESCENT_MPS",
    "DECISION_RATE_HZ",
    "N_ACTIONS",
    "HOVER_ACTION",
    "action_table",
    "action_to_velocity",
    "velocity_to_action",
    "action_table_spec",
]

SPEED_MPS = 0.15
LEVELS_MPS: tuple[float, float, float] = (-SPEED_MPS, 0.0, SPEED_MPS)
DESCENT_MPS = 0.1
DECISION_RATE_HZ = 10
N_ACTIONS = 9
HOVER_ACTION = 4  # (0, 0): only the fixed descent


def action_table(speed_mps: float = SPEED_MPS) -> tuple[tuple[float, float], ...]:
    """The nine (vx, vy) body-frame pairs in index order."""
    lv = (-float(speed_mps), 0.0, float(speed_mps))
    return tuple((lv[i // 3], lv[i % 3]) for i in range(N_ACTIONS))


_TABLE = action_table()


def action_to_velocity(
    action: int, speed_mps: float = SPEED_MPS, descent_mps: float = DESCENT_MPS
) -> tuple[float, float, float]:
    """(vx forward, vy right, vz down) in m/s, body frame, for an action index 0..8."""
    a = int(action)
    if a != action or not 0 <= a < N_ACTIONS:
        raise ValueError(f"action must be an integer in 0..{N_ACTIONS - 1}, got {action!r}")
    if speed_mps == SPEED_MPS:
        vx, vy = _TABLE[a]
    else:
        vx, vy = action_table(speed_mps)[a]
    return (vx, vy, float(descent_mps))


def velocity_to_action(vx_mps: float, vy_mps: float) -> int:
    """The index whose (vx, vy) signs match: each axis is -1 / 0 / +1 by sign (0 exactly = stop)."""
    ix = 0 if vx_mps < 0 else (2 if vx_mps > 0 else 1)
    iy = 0 if vy_mps < 0 else (2 if vy_mps > 0 else 1)
    return 3 * ix + iy


def action_table_spec(
    speed_mps: float = SPEED_MPS, descent_mps: float = DESCENT_MPS, rate_hz: float = DECISION_RATE_HZ
) -> dict[str, Any]:
    """The action table as data, for the policy card."""
    return {
        "n": N_ACTIONS,
        "frame": "body FRD (vx forward/nose, vy right), PX4 BODY_NED velocity setpoint",
        "index_rule": "index = 3*ix + iy; vx = levels[ix], vy = levels[iy]",
        "levels_mps": [-float(speed_mps), 0.0, float(speed_mps)],
        "vx_vy_mps": [list(p) for p in action_table(speed_mps)],
        "vz_down_mps": float(descent_mps),
        "hover_action": HOVER_ACTION,
        "decision_rate_hz": float(rate_hz),
        "hold_s": 1.0 / float(rate_hz),
    }
