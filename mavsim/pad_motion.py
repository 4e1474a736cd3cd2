"""A moving, turning landing pad: its motion as data (`[pad_motion]` of a world file) and the one transform that
lets every camera and rule of the still world see it.

`PadMotion.displacement(t_s)` is where the pad is, `t_s` sim seconds after the episode (or the SITL) started,
relative to the marker's configured pose (`[marker] centre_ne_m`, `yaw_deg`): (north m, east m, turned rad).
Deterministic in `t_s` and the config (a seeded walk included), so the training env, the SITL's world file and
the companion's sim camera, which read the same file and the same sim clock, see the same pad.

Kinds: `still` (the default: nothing moves), `line` (constant `speed_mps` towards `heading_deg`, from north,
clockwise), `circle` (`speed_mps` along a circle of `radius_m`, starting towards `heading_deg` and turning right),
`walk` (a smooth random walk: per axis a sum of four sinusoids of seeded frequency and phase, `speed_mps` its rms
speed). Any kind also turns at `yaw_rate_dps`.

`to_pad_frame(pos, quat, t)` is the choice that keeps the renderer and the env's rules unchanged: it expresses the
vehicle's pose in the frame of the pad's configured pose, so the still scene rendered from there is the view of a
pad that moved. The ground moves with the pad in that view: the pad rides on a platform that fills the camera's
view (a deck, a truck bed), which is what a camera a few metres above a moving vehicle sees. The vehicle's own
motion, wind and telemetry stay in the world frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mavkit.errors import ConfigError
from mavkit.schema import check_fields, choice, integer, number

__all__ = ["PadMotion", "PAD_MOTIONS", "MAX_PAD_SPEED_MPS", "MAX_PAD_YAW_RATE_DPS", "to_pad_frame"]

PAD_MOTIONS = ("still", "line", "circle", "walk")
MAX_PAD_SPEED_MPS = 3.0
MAX_PAD_YAW_RATE_DPS = 90.0
_WALK_TERMS = 4
_WALK_FREQ_HZ = (0.02, 0.12)


@dataclass(frozen=True)
class PadMotion:
    kind: str = choice("still", PAD_MOTIONS)
    speed_mps: float = number(0.0, 0.0, MAX_PAD_SPEED_MPS)
    heading_deg: float | None = number(0.0, -360.0, 360.0, optional=True)  # None: drawn per episode, uniform in [-180, 180)
    radius_m: float = number(2.0, 0.1, 100.0)
    yaw_rate_dps: float = number(0.0, -MAX_PAD_YAW_RATE_DPS, MAX_PAD_YAW_RATE_DPS)
    # the pad turned this much from its configured yaw at t = 0; None: drawn per episode
    yaw_deg: float | None = number(0.0, -360.0, 360.0, optional=True)
    seed: int = integer(0, 0)

    def __post_init__(self) -> None:
        check_fields(self, lambda key, value, why: ConfigError(f"pad_motion.{key} = {value!r}: {why}"))
        walk = None
        if self.kind == "walk":
            rng = np.random.default_rng([int(self.seed), 0x9AD])
            f = rng.uniform(*_WALK_FREQ_HZ, (2, _WALK_TERMS)) * 2 * math.pi
            phase = rng.uniform(0, 2 * math.pi, (2, _WALK_TERMS))
            amp = np.full((2, _WALK_TERMS), self.speed_mps / math.sqrt(_WALK_TERMS))  # rms speed = speed_mps
            walk = (f, phase, amp)
        object.__setattr__(self, "_walk", walk)

    @property
    def moves(self) -> bool:
        """Anything to transform: a motion, a turn, or a yaw offset (drawn or given)."""
        return (self.kind != "still" and self.speed_mps > 0) or self.yaw_rate_dps != 0 or self.yaw_deg != 0.0

    @property
    def drawn(self) -> tuple[str, ...]:
        """The fields an episode draws (None in the config)."""
        return tuple(n for n in ("heading_deg", "yaw_deg") if getattr(self, n) is None)

    def drawn_for_episode(self, rng: np.random.Generator) -> PadMotion:
        """This motion with its drawn fields set from `rng` (uniform in [-180, 180) deg), in a fixed order."""
        if not self.drawn:
            return self
        from dataclasses import replace

        return replace(self, **{n: float(rng.uniform(-180.0, 180.0)) for n in self.drawn})

    def displacement(self, t_s: float) -> tuple[float, float, float]:
        """(north m, east m, turned rad) of the pad at `t_s` from its configured pose; (0, 0, yaw_deg) at t = 0."""
        if self.drawn:
            raise ValueError(f"pad_motion: {', '.join(self.drawn)} drawn per episode; call drawn_for_episode first")
        t = float(t_s)
        dyaw = math.radians(self.yaw_deg + self.yaw_rate_dps * t)
        v, h = self.speed_mps, math.radians(self.heading_deg)
        if self.kind == "line":
            return v * t * math.cos(h), v * t * math.sin(h), dyaw
        if self.kind == "circle":
            a = v * t / self.radius_m
            fwd, side = self.radius_m * math.sin(a), self.radius_m * (1.0 - math.cos(a))
            return (fwd * math.cos(h) - side * math.sin(h), fwd * math.sin(h) + side * math.cos(h), dyaw)
        if self.kind == "walk":
            f, phase, amp = self._walk
            d = (amp / f * (np.sin(f * t + phase) - np.sin(phase))).sum(axis=1)
            return float(d[0]), float(d[1]), dyaw
        return 0.0, 0.0, dyaw

    def velocity(self, t_s: float, dt_s: float = 1e-3) -> tuple[float, float]:
        """The pad's north / east velocity at `t_s` (m/s), by a central difference of `displacement`."""
        a, b = self.displacement(t_s - dt_s), self.displacement(t_s + dt_s)
        return (b[0] - a[0]) / (2 * dt_s), (b[1] - a[1]) / (2 * dt_s)


def to_pad_frame(pos_ned_m, quat_wxyz, t_s: float, centre_ne_m: tuple[float, float], motion: PadMotion):
    """The vehicle pose as the still scene must see it for the pad to appear where `motion` has it at `t_s`:
    (position NED, quaternion) in the frame of the pad's configured pose. Identity for a still pad."""
    if not motion.moves:
        return pos_ned_m, quat_wxyz
    dn, de, dyaw = motion.displacement(t_s)
    c, s = math.cos(dyaw), math.sin(dyaw)
    rn, re = float(pos_ned_m[0]) - centre_ne_m[0] - dn, float(pos_ned_m[1]) - centre_ne_m[1] - de
    pos = np.array([centre_ne_m[0] + c * rn + s * re, centre_ne_m[1] - s * rn + c * re, float(pos_ned_m[2])])
    w, x, y, z = (float(v) for v in quat_wxyz)
    hw, hz = math.cos(-dyaw / 2), math.sin(-dyaw / 2)  # yaw(-dyaw) * q
    quat = np.array([hw * w - hz * z, hw * x - hz * y, hw * y + hz * x, hw * z + hz * w])
    return pos, quat
