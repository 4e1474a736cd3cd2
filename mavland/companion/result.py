"""The result of one flight: the summary dict and its strict-JSON file (`mavland fly --result-json`).

`flight_summary(flight)` is what a reader (a harness, `mavland benchmark --via sitl`, the recording's
summary) gets: the outcome and exit code, the touchdown only if it was seen, the states passed, the
failsafes, the latencies; `write_result_json` writes it atomically with NaN as null.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from mavkit.atomic import atomic_write_text
from mavland.companion.deciders import ControllerDecider, PolicyDecider
from mavland.companion.interface import FlightView

__all__ = ["RESULT_SCHEMA", "flight_summary", "write_result_json"]

RESULT_SCHEMA = "mavland.flight-result/1"  # `mavland fly --result-json`: `flight_summary` + this tag
# event names that are milestones of a normal flight, not failsafes (the summary's `failsafes` leaves them out)
MILESTONES = frozenset({"info", "connected", "armed", "airborne", "lockstep", "offboard", "handover", "land_commanded",
                        "disarmed", "env_cube_rule", "env_marker_rule", "controller_acquire", "controller_track", "controller_final",
                        "precland_follow"})


def flight_summary(f: FlightView) -> dict:
    """The flight result (`mavland fly --result-json`, the recording's summary): strict-JSON-ready values."""
    lat = np.array(f.latencies_ms) if f.latencies_ms else np.array([math.nan])
    d = f.decider
    td = f.touchdown_error_m if f.touched_down else None
    s = {
        "outcome": f.outcome,
        "exit_code": int(f.code),
        "state": f.state.name,
        "touched_down": f.touched_down,
        "touchdown_error_m": None if td is None else round(td, 4),
        # north, east of the marker's centre at touchdown (m; the landing plots' scatter), and the marker itself
        "touchdown_offset_ne_m": (None if td is None or f.touchdown_offset_ne_m is None
                                  else [round(v, 4) for v in f.touchdown_offset_ne_m]),
        "heading_error_deg": (None if td is None or f.touchdown_heading_error_deg is None
                              else round(f.touchdown_heading_error_deg, 3)),  # against the pad's heading
        "marker_ne_m": [float(v) for v in f.marker_ne],
        "pad_ne_m": [round(float(v), 4) for v in f.pad_ne()],  # where the pad was at the end (a moving pad)
        "handover_error_m": None if f.handover_error_m is None else round(f.handover_error_m, 6),
        "handover_t_s": f.handover_t_s,
        "env_cube_exit": f.env_cube_exit,
        "env_marker_lost": f.env_marker_lost,
        "offboard_t_s": f.offboard_t_s,
        "signal": f.signals[0] if f.signals else None,
        "error": None if f.error is None else f"{type(f.error).__name__}: {f.error}",
        "policy": str(f.o.policy) if f.o.policy else None,
        "controller": f.o.controller,
        "camera": f.o.camera,
        "decisions": f.steps,
        "action_histogram": f.actions_hist if (d is None or d.quantised) else None,
        # one character an action for the paper's 9; a table of more, comma-separated
        "actions": ("".join(f.action_log) if len(f.actions_hist) <= 10 else ",".join(f.action_log))
        if (d is None or d.quantised) else None,
        "failsafes": [e for e in f.events if e["name"] not in MILESTONES],
        "latency_ms_p50": float(np.percentile(lat, 50)) if f.latencies_ms else math.nan,
        "latency_ms_p99": float(np.percentile(lat, 99)) if f.latencies_ms else math.nan,
        "sim_lag_ms_p50": float(np.percentile(f.sim_lags_ms, 50)) if f.sim_lags_ms else math.nan,
        "sim_lag_ms_max": float(np.max(f.sim_lags_ms)) if f.sim_lags_ms else math.nan,
        "lockstep": f.clock.stats(),
        "final": f.o.final,
        "states": [f"{a}->{b}" for a, b, _ in f.history],
    }
    if isinstance(d, ControllerDecider):
        s["controller_stats"] = d.stats()
        s["controller_modes"] = dict(d.modes)
    elif isinstance(d, PolicyDecider) and d.telemetry_fields:
        s["policy_telemetry"] = {"source": d.telemetry_source, "fields": list(d.telemetry_fields), **d.stats()}
    return s


def write_result_json(path: str | Path, result: dict) -> None:
    """The flight result as strict JSON (NaN -> null), written atomically: a reader sees all or nothing."""
    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(p, json.dumps(clean({"schema": RESULT_SCHEMA, **result}), indent=1, sort_keys=True, default=str) + "\n")
