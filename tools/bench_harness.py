#!/usr/bin/env python3
"""Throughput of the landing benchmark harness (episodes per minute), in-process; JSON on stdout.

    python tools/bench_harness.py --controllers aruco-pbvs aruco-pbvs-quantised oracle --suite paper --episodes 6

For each controller it runs the suite's first N episodes through `mavland.benchmark.run_cells` with
one worker (the harness scales with --workers up to the core count: episodes are independent) and
reports (after one untimed warm-up episode) wall time, episodes/min, decisions/s and the share of time spent in the controller's own
`act` (for the baselines: the 640 px render, ArUco detection and PnP).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--controllers", nargs="+", default=["aruco-pbvs", "aruco-pbvs-quantised", "oracle"])
    ap.add_argument("--suite", default="paper")
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--workers", type=int, default=1)
    a = ap.parse_args()

    import mavland.benchmark as B
    from mavland.suites import load_suite

    suite = load_suite(a.suite)
    out = {"suite": a.suite, "episodes": a.episodes, "workers": a.workers, "machine": B.machine_info(), "controllers": {}}
    for name in a.controllers:
        spec = B.parse_controller(name)
        # time the controller's act() inside the worker (workers=1 runs in this process)
        act_s = [0.0]
        orig = B._CellWorker.env_and_policy

        def timed(self, ci, si, ki, _orig=orig, _acc=act_s):
            env, pol = _orig(self, ci, si, ki)
            if not getattr(pol, "_timed", False):
                f = pol.act

                def act(obs, _f=f, _acc=_acc):
                    t = time.perf_counter()
                    try:
                        return _f(obs)
                    finally:
                        _acc[0] += time.perf_counter() - t

                pol.act = act
                pol._timed = True
            return env, pol

        B.run_cells([spec], [suite], 1, 1)  # warm-up: imports, scene textures, detector (not timed)
        B._CellWorker.env_and_policy = timed if a.workers == 1 else orig
        t0 = time.perf_counter()
        res = B.run_cells([spec], [suite], a.episodes, a.workers)
        wall = time.perf_counter() - t0
        B._CellWorker.env_and_policy = orig
        recs = res[(0, 0)]
        steps = sum(r["steps"] for r in recs)
        out["controllers"][spec.label] = {
            "wall_s": round(wall, 2),
            "episodes_per_min": round(60.0 * len(recs) / wall, 1),
            "decisions_per_s": round(steps / wall, 1),
            "mean_steps": steps / len(recs),
            "controller_act_share": round(act_s[0] / wall, 3) if a.workers == 1 else None,
            "success": sum(1 for r in recs if r["outcome"] == "landed" and (r["touchdown_error_m"] or 1) <= 0.2),
        }
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
