"""Read a flight recording (.rrd) back: entities, per-entity time series, the flight summary.

Uses rerun 0.41's chunk reader (`rerun.chunk.RrdReader`); no viewer, no server.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mavland.companion.rerun_log import TIMELINE

__all__ = ["Recording", "read_recording", "summarize"]


@dataclass
class Recording:
    path: Path
    entities: dict[str, set[str]] = field(default_factory=dict)  # entity -> component columns
    scalars: dict[str, list[tuple[float, float]]] = field(default_factory=dict)  # entity -> [(t, v)]
    texts: dict[str, list[tuple[float | None, str, str | None]]] = field(default_factory=dict)  # entity -> [(t, text, level)]
    summary: dict | None = None
    images: int = 0
    t_min: float = math.nan
    t_max: float = math.nan


def _flat(v):
    while isinstance(v, list) and len(v) == 1:
        v = v[0]
    return v


def read_recording(path: str | Path) -> Recording:
    from rerun.chunk import RrdReader

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"recording {p} does not exist")
    rec = Recording(p)
    ents: dict[str, set[str]] = defaultdict(set)
    scal: dict[str, list] = defaultdict(list)
    texts: dict[str, list] = defaultdict(list)
    tmin, tmax = math.inf, -math.inf
    for ch in RrdReader(p).stream():
        ent = ch.entity_path
        rb = ch.to_record_batch()
        names = rb.schema.names
        comps = [n for n in names if ":" in n]
        ents[ent].update(comps)
        ts = None
        if TIMELINE in names:
            col = rb.column(TIMELINE).cast("int64").to_numpy(zero_copy_only=False)
            ts = col.astype(np.float64) * 1e-9
            if len(ts):
                tmin, tmax = min(tmin, float(np.nanmin(ts))), max(tmax, float(np.nanmax(ts)))
        for c in comps:
            arch, _, comp = c.partition(":")
            if c == "Scalars:scalars":
                vals = rb.column(c).to_pylist()
                for i, v in enumerate(vals):
                    v = _flat(v)
                    if v is not None and ts is not None:
                        scal[ent].append((float(ts[i]), float(v)))
            elif c in ("TextLog:text", "TextDocument:text"):
                vals = rb.column(c).to_pylist()
                lv = rb.column("TextLog:level").to_pylist() if "TextLog:level" in names else [None] * len(vals)
                for i, v in enumerate(vals):
                    v = _flat(v)
                    if v is None:
                        continue
                    texts[ent].append((None if ts is None else float(ts[i]), str(v), _flat(lv[i])))
            elif c == "EncodedImage:blob":
                rec.images += rb.num_rows
    for k in scal:
        scal[k].sort()
    for k in texts:
        texts[k].sort(key=lambda x: -1 if x[0] is None else x[0])
    rec.entities = dict(ents)
    rec.scalars = dict(scal)
    rec.texts = dict(texts)
    if "/flight/summary" in rec.texts and rec.texts["/flight/summary"]:
        try:
            rec.summary = json.loads(rec.texts["/flight/summary"][-1][1])
        except ValueError:
            rec.summary = None
    rec.t_min, rec.t_max = (tmin, tmax) if tmin <= tmax else (math.nan, math.nan)
    return rec


def summarize(rec: Recording) -> dict:
    """What the flight did, from the recording alone."""
    acts = [int(round(v)) for _, v in rec.scalars.get("/policy/action", []) if v >= 0]
    hist = [acts.count(i) for i in range(9)]
    events = rec.texts.get("/events", [])
    failsafes = [{"t_s": round(t, 2) if t is not None else None, "level": lv, "text": txt}
                 for t, txt, lv in events if txt.startswith("failsafe") or (lv in ("WARN", "ERROR"))]
    s = rec.summary or {}
    err = rec.scalars.get("/vehicle/horizontal_error_m", [])
    td_traj = round(err[-1][1], 4) if err else None  # the true position when the recording ended (disarmed)
    lat = [v for _, v in rec.scalars.get("/timing/latency_ms", [])]
    return {
        "recording": str(rec.path),
        "duration_s": round(rec.t_max - rec.t_min, 2) if math.isfinite(rec.t_max - rec.t_min) else None,
        "sim_time_s": [round(rec.t_min, 2), round(rec.t_max, 2)] if math.isfinite(rec.t_min) else None,
        "outcome": s.get("outcome"),
        "touchdown_error_m": s.get("touchdown_error_m", td_traj),
        "touchdown_error_from_trajectory_m": td_traj,
        "decisions": len(rec.scalars.get("/setpoint/vx", [])),  # one setpoint per decision (policy or controller)
        "policy_actions": len(acts),
        "action_histogram": hist,
        "failsafes": failsafes,
        "camera_frames": rec.images,
        "latency_ms_p50": round(float(np.percentile(lat, 50)), 3) if lat else None,
        "latency_ms_p99": round(float(np.percentile(lat, 99)), 3) if lat else None,
        "entities": sorted(rec.entities),
    }
