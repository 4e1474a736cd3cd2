"""Re-run the in-process benchmark cells of docs/results and compare every episode with the stored one.

    .venv/bin/python -m tools.check_results_reproduce                       # every cell in docs/results/cells
    .venv/bin/python -m tools.check_results_reproduce --cells ddqn__paper --episodes 5

Prints one JSON object: per cell the number of episodes compared and those whose outcome, steps,
return or touchdown error differ (exact comparison: the in-process path is deterministic, so a
refactoring that keeps behaviour keeps every float). Exit 1 when any episode differs.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
ROOT = Path(__file__).resolve().parents[1]

KEYS = ("outcome", "steps", "return", "touchdown_error_m", "final_distance_m", "final_altitude_m", "start")


def compare_cell(path: Path, episodes: int | None, workers: int) -> dict:
    from mavland.benchmark import ControllerSpec, run_cells
    from mavland.suites import load_suite

    doc = json.loads(path.read_text(encoding="utf-8"))
    c = doc["controller"]
    spec = ControllerSpec(c["label"], c["kind"], c["ref"])
    suite = load_suite(doc["suite"]["name"])
    stored = doc["episodes_detail"][: episodes or None]
    n = len(stored)
    t0 = time.perf_counter()
    rerun = run_cells([spec], [suite], n, workers)[(0, 0)]
    diffs = []
    for old, new in zip(stored, rerun, strict=True):
        bad = {k: (old.get(k), new.get(k)) for k in KEYS if old.get(k) != new.get(k)}
        if bad:
            diffs.append({"index": old["index"], **bad})
    return {"episodes": n, "differ": len(diffs), "diffs": diffs[:5], "wall_s": round(time.perf_counter() - t0, 1)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--results", default=str(ROOT / "docs" / "results"), help="benchmark output folder with cells/")
    ap.add_argument("--cells", nargs="*", help="cell names (file stems), default all in-process cells")
    ap.add_argument("--episodes", type=int, help="compare only the first N episodes of each cell")
    ap.add_argument("--workers", type=int, default=1)
    a = ap.parse_args()
    from mavland.benchmark import machine_info

    cells = sorted(Path(a.results, "cells").glob("*.json"))
    if a.cells:
        cells = [p for p in cells if p.stem in set(a.cells)]
    out = {"machine": machine_info(), "results": a.results, "cells": {}}
    for p in cells:
        if json.loads(p.read_text(encoding="utf-8")).get("via", "inprocess") != "inprocess":
            continue
        out["cells"][p.stem] = compare_cell(p, a.episodes, a.workers)
    out["episodes"] = sum(c["episodes"] for c in out["cells"].values())
    out["differ"] = sum(c["differ"] for c in out["cells"].values())
    print(json.dumps(out, indent=1))
    return 1 if out["differ"] else 0


if __name__ == "__main__":
    sys.exit(main())
