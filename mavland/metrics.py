"""Evaluation statistics shared by `mavland eval` and the benchmark tools (numpy only)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from mavland.task import OUTCOMES, Outcome

# The most episodes one evaluation (`mavland eval`, a suite cell, a training eval) runs: at 100000
# episodes a success rate's 95 % interval is at most +-0.3 %, so more buys no information, and at
# ~3 episodes/s per worker (oracle, randomized preset, one core) it already takes hours.
MAX_EPISODES = 100_000

__all__ = [
    "Z95",
    "touchdown_text",
    "SUCCESS_RADIUS_M",
    "TIGHT_SUCCESS_RADIUS_M",
    "wilson_interval",
    "describe",
    "is_success",
    "summarize_episodes",
    "distance_when_passing",
]

Z95 = 1.959963984540054  # two-sided 95% normal quantile
SUCCESS_RADIUS_M = 0.2  # success = landed with horizontal touchdown error <= 0.2 m
TIGHT_SUCCESS_RADIUS_M = 0.1


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion; (0, 1) when n == 0.

    centre = (p + z^2/2n) / (1 + z^2/n), half = z sqrt(p(1-p)/n + z^2/4n^2) / (1 + z^2/n).
    """
    k, n = int(successes), int(n)
    if n < 0 or not 0 <= k <= max(n, 0):
        raise ValueError(f"need 0 <= successes <= n, got {successes}/{n}")
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    z2 = z * z
    den = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / den
    # exact bounds at the edges (avoid 1e-17 round-off outside [0, 1])
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return (lo, hi)


def describe(values: Iterable[float]) -> dict[str, Any]:
    """n, mean, median, p95, min, max, std of finite values (None entries when empty)."""
    v = np.asarray([float(x) for x in values if x is not None and math.isfinite(float(x))], dtype=np.float64)
    if v.size == 0:
        return {"n": 0, "mean": None, "median": None, "p95": None, "min": None, "max": None, "std": None}
    return {
        "n": int(v.size),
        "mean": float(v.mean()),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "min": float(v.min()),
        "max": float(v.max()),
        "std": float(v.std()),
    }


def distance_when_passing(altitude_m: Sequence[float], distance_m: Sequence[float],
                          heights_m: Iterable[float]) -> dict[float, float | None]:
    """Horizontal distance to the marker when the descent first passes below each height (None: never did).

    `altitude_m[k]` and `distance_m[k]` are one episode's k-th state. The one definition behind
    studies/q_diagnostics.py's `distance_m_when_passing` and studies/paper_neighbourhood.py's `--altitudes-m`."""
    alt = np.asarray(altitude_m, dtype=float)
    out: dict[float, float | None] = {}
    for h in heights_m:
        below = np.flatnonzero(alt < h)
        out[h] = float(distance_m[int(below[0])]) if below.size else None
    return out


def touchdown_text(error_m: float) -> str:
    """A touchdown error as the CLI prints it: metres to the millimetre (a centimetre landing must not read 0.00 m)."""
    return f"{error_m:.3f} m"


def is_success(record: Mapping[str, Any], radius_m: float = SUCCESS_RADIUS_M) -> bool:
    err = record.get("touchdown_error_m")
    return record.get("outcome") == Outcome.LANDED and err is not None and math.isfinite(err) and err <= radius_m


def summarize_episodes(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Aggregate per-episode records (outcome, touchdown_error_m, steps, time_s, return)."""
    n = len(records)
    k = sum(is_success(r) for r in records)
    k1 = sum(is_success(r, TIGHT_SUCCESS_RADIUS_M) for r in records)
    outcomes = {o: 0 for o in OUTCOMES}
    for r in records:
        outcomes[str(r.get("outcome"))] = outcomes.get(str(r.get("outcome")), 0) + 1
    landed = [r for r in records if r.get("outcome") == Outcome.LANDED]
    lo, hi = wilson_interval(k, n)
    lo1, hi1 = wilson_interval(k1, n)
    return {
        "episodes": n,
        "successes": k,
        "success_rate": (k / n) if n else None,
        "success_ci95": [lo, hi],
        "success_radius_m": SUCCESS_RADIUS_M,
        "successes_0p1": k1,
        "success_rate_0p1": (k1 / n) if n else None,
        "success_0p1_ci95": [lo1, hi1],
        "landed": len(landed),
        "outcomes": outcomes,
        "marker_loss_count": outcomes.get(Outcome.MARKER_LOST, 0),
        "touchdown_error_m": describe(r["touchdown_error_m"] for r in landed),
        # |heading against the pad's| at touchdown, deg (records that carry it: in-process episodes)
        "heading_error_deg": describe(abs(r["heading_error_deg"]) for r in landed if r.get("heading_error_deg") is not None),
        "time_to_land_s": describe(r["time_s"] for r in landed),
        "episode_return": describe(r["return"] for r in records),
        "episode_steps": describe(r["steps"] for r in records),
    }
