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

Other tables (`ActionTable`, named in `ACTION_TABLES`; a card records its table in `actions`):

    index = (L * ix + iy) * Y + iw,  vx = levels[ix], vy = levels[iy], yaw rate = yaw_rates[iw]

with L levels per axis and Y yaw rates. The paper's table is L = 3, Y = 1 (yaw rate 0), the formula above.
`moving` (the moving-pad card, docs/MOVING_PAD.md "The moving action table"): levels -0.6 / -0.2 / 0 /
+0.2 / +0.6 m/s, yaw rates -20 / 0 / +20 deg/s, 75 actions: 0.6 m/s outruns the suites' fastest pad
(0.5 m/s) with margin, 0.2 m/s keeps a still-pad landing as fine-grained as the paper's 0.15, and
20 deg/s turns a half turn in 9 of the ~27 s descent while one decision turns 2 deg.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = [
    "ActionTable",
    "ACTION_TABLES",
    "PAPER_TABLE",
    "table_named",
    "table_from_spec",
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


def action_to_velocity(
    action: int, speed_mps: float = SPEED_MPS, descent_mps: float = DESCENT_MPS
) -> tuple[float, float, float]:
    """(vx forward, vy right, vz down) in m/s, body frame, for an action index 0..8 of the paper's table."""
    table = PAPER_TABLE if (speed_mps, descent_mps) == (SPEED_MPS, DESCENT_MPS) else table_named("paper", speed_mps, descent_mps)
    return table.command(action)[:3]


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


@dataclass(frozen=True)
class ActionTable:
    """An action table: per-axis body velocity levels (m/s) and yaw rates (deg/s, + = clockwise seen from
    above, NED), the fixed descent; index = (L * ix + iy) * Y + iw (module doc)."""

    name: str
    levels_mps: tuple[float, ...]
    yaw_rates_dps: tuple[float, ...] = (0.0,)
    descent_mps: float = DESCENT_MPS

    def __post_init__(self) -> None:
        for key, vals in (("levels_mps", self.levels_mps), ("yaw_rates_dps", self.yaw_rates_dps)):
            if not vals or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in vals):
                raise ValueError(f"actions.{key}: got {vals!r}; must be a non-empty list of finite numbers")
            if 0.0 not in vals:
                raise ValueError(f"actions.{key}: got {vals!r}; must hold 0 (the hover action)")
        object.__setattr__(self, "levels_mps", tuple(float(v) for v in self.levels_mps))
        object.__setattr__(self, "yaw_rates_dps", tuple(float(v) for v in self.yaw_rates_dps))

    @property
    def n(self) -> int:
        return len(self.levels_mps) ** 2 * len(self.yaw_rates_dps)

    @property
    def turns(self) -> bool:
        return any(w != 0.0 for w in self.yaw_rates_dps)

    def index(self, ix: int, iy: int, iw: int = 0) -> int:
        return (len(self.levels_mps) * ix + iy) * len(self.yaw_rates_dps) + iw

    @property
    def hover_action(self) -> int:
        z = self.levels_mps.index(0.0)
        return self.index(z, z, self.yaw_rates_dps.index(0.0))

    def command(self, action: int) -> tuple[float, float, float, float]:
        """(vx forward, vy right, vz down) m/s and the yaw rate (deg/s) of an action index."""
        a = int(action)
        if a != action or not 0 <= a < self.n:
            raise ValueError(f"action must be an integer in 0..{self.n - 1}, got {action!r}")
        nl, ny = len(self.levels_mps), len(self.yaw_rates_dps)
        ixy, iw = divmod(a, ny)
        ix, iy = divmod(ixy, nl)
        return (self.levels_mps[ix], self.levels_mps[iy], float(self.descent_mps), self.yaw_rates_dps[iw])

    def spec(self, rate_hz: float = DECISION_RATE_HZ) -> dict[str, Any]:
        """The table as data, for a card; the paper's table writes the same keys it always has."""
        if not self.turns and len(self.levels_mps) == 3 and self.levels_mps[0] == -self.levels_mps[2]:
            return action_table_spec(self.levels_mps[2], self.descent_mps, rate_hz)
        nl, ny = len(self.levels_mps), len(self.yaw_rates_dps)
        return {
            "n": self.n,
            "name": self.name,
            "frame": "body FRD (vx forward/nose, vy right), PX4 BODY_NED velocity setpoint; yaw rate + = clockwise",
            "index_rule": f"index = ({nl}*ix + iy)*{ny} + iw; vx = levels[ix], vy = levels[iy], yaw rate = yaw_rates[iw]",
            "levels_mps": list(self.levels_mps),
            "yaw_rates_dps": list(self.yaw_rates_dps),
            "vz_down_mps": float(self.descent_mps),
            "hover_action": self.hover_action,
            "decision_rate_hz": float(rate_hz),
            "hold_s": 1.0 / float(rate_hz),
        }


PAPER_TABLE = ActionTable("paper", LEVELS_MPS)
ACTION_TABLES: dict[str, ActionTable] = {
    "paper": PAPER_TABLE,
    "moving": ActionTable("moving", (-0.6, -0.2, 0.0, 0.2, 0.6), (-20.0, 0.0, 20.0)),
}


def table_named(name: str, speed_mps: float = SPEED_MPS, descent_mps: float = DESCENT_MPS) -> ActionTable:
    """A shipped table by name; the paper's at `speed_mps` (its one scale)."""
    if name not in ACTION_TABLES:
        raise ValueError(f"action table {name!r}: use one of {', '.join(ACTION_TABLES)}")
    t = ACTION_TABLES[name]
    if name == "paper":
        return ActionTable("paper", (-float(speed_mps), 0.0, float(speed_mps)), (0.0,), float(descent_mps))
    return ActionTable(t.name, t.levels_mps, t.yaw_rates_dps, float(descent_mps))


def table_from_spec(spec: dict[str, Any]) -> ActionTable:
    """The table a card's `actions` records (ValueError when it does not add up)."""
    if not isinstance(spec, dict):
        raise ValueError(f"actions = {spec!r}: must be a table (the card's action table)")
    try:
        levels = tuple(spec["levels_mps"])
        yaw = tuple(spec.get("yaw_rates_dps", (0.0,)))
        t = ActionTable(str(spec.get("name", "paper")), levels, yaw, float(spec.get("vz_down_mps", DESCENT_MPS)))
    except (KeyError, TypeError) as exc:
        raise ValueError(f"actions: {exc!r} missing or malformed") from None
    if int(spec.get("n", t.n)) != t.n:
        raise ValueError(f"actions.n = {spec.get('n')}: the levels and yaw rates make {t.n}")
    if int(spec.get("hover_action", t.hover_action)) != t.hover_action:
        raise ValueError(f"actions.hover_action = {spec.get('hover_action')}: the table's (0, 0, 0) is {t.hover_action}")
    return t
