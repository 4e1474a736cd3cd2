"""Steady wind plus seeded gusts (first-order Gauss-Markov per axis).

A Gauss-Markov process is the discrete-time form of the Dryden model's low-order
approximation: it gives gusts with a chosen standard deviation and correlation time, is
cheap, and is reproducible from a seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mavkit.errors import ConfigError
from mavkit.schema import check_fields, dotted_error, number

# Limits (docs/WORLD.md, "Limits").
# Steady wind: 15 m/s (Beaufort 7, "near gale"). The default F450 cascade holds position up to
# ~11 m/s (measured: 10 m/s holds within 1 cm, 12 m/s drifts at 1.6 m/s: the tilt-limited
# horizontal acceleration, 3 m/s^2, no longer beats the rotor drag), so 11..15 m/s still lets one
# test a vehicle being blown away; beyond 15 m/s the low-speed aero model (linear rotor drag, no
# body drag) means nothing, and 1e6 m/s blew the state up to 2e17 m.
MAX_WIND_SPEED_MPS = 15.0
# Gusts: the MIL-F-8785C / MIL-HDBK-1797 low-altitude Dryden model for *severe* turbulence
# (W20 = 45 kt = 23 m/s) gives sigma_w = 0.1 * W20 = 2.3 m/s vertically and
# sigma_u = sigma_w / (0.177 + 0.000823 h)^0.4 = 4.5 m/s horizontally at h = 3 m.
MAX_GUST_STD_MPS = 5.0
MAX_GUST_VERTICAL_STD_MPS = 2.5
# Correlation time: 0.1 s (5 controller periods) is already near-white noise that the vehicle
# filters out; 60 s is longer than any episode, i.e. a slowly wandering steady wind. The Dryden
# length scale at low altitude (~20-200 m) over the 1..10 m/s airspeeds we fly is 2..200 s.
GUST_TAU_RANGE_S = (0.1, 60.0)


@dataclass(frozen=True)
class WindConfig:
    speed_mps: float = number(0.0, 0.0, MAX_WIND_SPEED_MPS, note="m/s")  # steady horizontal wind speed
    from_deg: float = 0.0  # direction the wind blows FROM, degrees clockwise from north
    gust_std_mps: float = number(0.0, 0.0, MAX_GUST_STD_MPS, note="m/s")  # standard deviation of each horizontal gust component
    gust_vertical_std_mps: float = number(0.0, 0.0, MAX_GUST_VERTICAL_STD_MPS, note="m/s")
    gust_tau_s: float = number(2.0, *GUST_TAU_RANGE_S, note="s")  # correlation time of the gusts

    def __post_init__(self) -> None:
        check_fields(self, dotted_error("wind", ConfigError))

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
