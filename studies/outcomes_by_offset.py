"""Outcomes of a benchmark cell's episodes by how far off the marker each started (JSON out).

    python -m studies.outcomes_by_offset CELL.json [--condition NAME] [--edges 0 0.4 0.6 0.8 1.0 2.0] [--json OUT]

CELL is a `mavland benchmark` per-cell JSON (`<out>/cells/<controller>__<suite>.json`, which keeps every
episode's start offset, outcome, steps and final altitude). For each band of horizontal start distance
from the marker (m) it counts the outcomes, and for the failures it gives the median step and altitude at
which they ended: where in the start distribution a controller fails, and whether early (the marker lost
in the first seconds) or late (the cube zone in the last metre).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_EDGES_M = (0.0, 0.4, 0.6, 0.8, 1.0, 2.0)


def outcomes_by_offset(cell: dict[str, Any], condition: str | None = None,
                       edges_m: tuple[float, ...] = DEFAULT_EDGES_M) -> dict[str, Any]:
    eps = cell.get("episodes_detail")
    if not isinstance(eps, list) or not eps:
        raise ValueError("the cell has no episodes_detail (rerun the benchmark; every cell keeps it)")
    if condition is not None:
        eps = [e for e in eps if e.get("condition") == condition]
        if not eps:
            raise ValueError(f"no episode of condition {condition!r} in the cell")
    if list(edges_m) != sorted(edges_m) or len(edges_m) < 2:
        raise ValueError(f"edges {list(edges_m)}: need at least two, increasing")
    bands = []
    for lo, hi in zip(edges_m, edges_m[1:]):
        sel = [e for e in eps if lo <= math.hypot(*e["start"]["offset_ne_m"]) < hi]
        fails = [e for e in sel if e["outcome"] != "landed"]
        bands.append({
            "start_distance_m": [lo, hi], "episodes": len(sel), "outcomes": dict(Counter(e["outcome"] for e in sel)),
            "success_rate": (sum(e["outcome"] == "landed" for e in sel) / len(sel)) if sel else None,
            "failures_median_steps": float(np.median([e["steps"] for e in fails])) if fails else None,
            "failures_median_final_altitude_m": float(np.median([e["final_altitude_m"] for e in fails])) if fails else None,
        })
    outside = sum(1 for e in eps if not edges_m[0] <= math.hypot(*e["start"]["offset_ne_m"]) < edges_m[-1])
    return {"controller": cell.get("controller"), "suite": (cell.get("suite") or {}).get("name"),
            "condition": condition, "episodes": len(eps), "outside_edges": outside, "bands": bands}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cell", type=Path)
    ap.add_argument("--condition", default=None, help="only this suite condition's episodes")
    ap.add_argument("--edges", type=float, nargs="+", default=list(DEFAULT_EDGES_M), help="band edges, m")
    ap.add_argument("--json", type=Path, default=None, help="also write the JSON here")
    a = ap.parse_args(argv)
    try:
        cell = json.loads(a.cell.read_text(encoding="utf-8"))
        out = outcomes_by_offset(cell, a.condition, tuple(a.edges))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        print(f"outcomes_by_offset: {a.cell}: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(out, indent=2)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(text + "\n", encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
