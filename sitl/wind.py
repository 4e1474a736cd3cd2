"""Steady wind plus seeded gusts (first-order Gauss-Markov per axis).

A Gauss-Markov process is the discrete-time form of the Dryden model's low-order
approximation: it gives gusts with a chosen standard deviation and correlation time, is
cheap, and is reproducible from a seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.errors import ConfigError


@dataclass(frozen=True)
class WindConfig:
    speed_mps: float = 0.0  # steady horizontal wind speed
    from_deg: float = 0.0  # direction the wind blows FROM, degrees clockwise from north
    gust_std_mps: float = 0.0  # standard deviation of each horizontal gust component
    gust_vertical_std_mps: float = 0.0
    gust_tau_s: float = 2.0  # correlation time of the gusts

    def __post_init__(self) -> None:
        for name in ("speed_mps", "gust_std_mps", "gust_vertical_std_mps"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise ConfigError(f"wind.{name} = {v!r}: must be a finite number >= 0")
        if not math.isfinite(self.from_deg):
            raise ConfigError(f"wind.from_deg = {self.from_deg!r}: must be finite")
        if not math.isfinite(self.gust_tau_s) or self.gust_tau_s <= 0:
            raise ConfigError(f"wind.gust_tau_s = {self.gust_tau_s!r}: must be > 0")

    @property
    def steady_ned_mps(self) -> np.ndarray:
        # Wind FROM the north blows TOWARD the south: velocity points opposite the "from" bearing.
        a = math.radians(self.from_deg)
        return np.array([-self.speed_mps * math.cos(a), -self.speed_mps * math.sin(a), 0.0])


class WindModel:
    def __init__(self, config: WindConfig, rng: np.random.Generator) -> None:
        self.cfg = config
        self.rng = rng
        self._steady = config.steady_ned_mps
        self._gust = np.zeros(3)
        self._std = np.array([config.gust_std_mps, config.gust_std_mps, config.gust_vertical_std_mps])
        self.active = config.speed_mps > 0 or bool(np.any(self._std > 0))

    def reset(self, rng: np.random.Generator | None = None) -> None:
        if rng is not None:
            self.rng = rng
        # Start the gust process in its stationary distribution rather than at zero.
        self._gust = self.rng.standard_normal(3) * self._std if self.active else np.zeros(3)

    def step(self, dt_s: float) -> np.ndarray:
        """Advance by dt and return the wind velocity (NED, m/s)."""
        if np.any(self._std > 0):
            phi = math.exp(-dt_s / self.cfg.gust_tau_s)
            self._gust = phi * self._gust + math.sqrt(1.0 - phi * phi) * self._std * self.rng.standard_normal(3)
        return self._steady + self._gust
