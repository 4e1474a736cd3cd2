"""Episodes per minute: the local process pool vs Ray (a local Ray) for the same benchmark episodes; JSON on stdout.

Usage: python -m tools.bench_ray [--controller SPEC] [--suite NAME] [--episodes N] [--workers W] [--rounds R]

Each round runs the same `mavland.benchmark.run_cells` episodes twice, `workers` pool processes and then
`workers` Ray actors on a local Ray with `workers` CPUs, and checks that every per-episode record
(except its wall time) is identical. Wall times include starting the workers and building their envs
and policies (what a command pays); Ray's own start (`ray.init`) is timed separately, once. Other jobs
may share the machine: the load average is reported before and after, and the ratio is taken from
runs interleaved in one process, not from separate runs.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--controller", default="ddqn=policy:policies/ddqn_landing.json")
    ap.add_argument("--suite", default="randomized")
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

    from mavland.benchmark import machine_info, parse_controller, run_cells
    from mavland.cluster import ray_session
    from mavland.suites import load_suite

    specs, suites = [parse_controller(args.controller)], [load_suite(args.suite)]
    strip = lambda recs: [{k: v for k, v in r.items() if k != "wall_s"} for r in recs]  # noqa: E731
    load_before = os.getloadavg()
    t = time.perf_counter()
    with ray_session("local", num_cpus=args.workers):
        ray_init_s = time.perf_counter() - t
        rounds = []
        for _ in range(args.rounds):
            t = time.perf_counter()
            local = run_cells(specs, suites, args.episodes, args.workers)
            local_s = time.perf_counter() - t
            t = time.perf_counter()
            viaray = run_cells(specs, suites, args.episodes, args.workers, ray="local")  # reuses the Ray above
            ray_s = time.perf_counter() - t
            same = strip(local[(0, 0)]) == strip(viaray[(0, 0)])
            rounds.append({"local_pool_s": round(local_s, 2), "ray_s": round(ray_s, 2),
                           "local_pool_episodes_per_min": round(60 * args.episodes / local_s, 1),
                           "ray_episodes_per_min": round(60 * args.episodes / ray_s, 1),
                           "ray_over_local_wall": round(ray_s / local_s, 3), "same_results": same,
                           "load_avg_1min_after": round(os.getloadavg()[0], 2)})
    ratio = statistics.median(r["ray_over_local_wall"] for r in rounds)
    doc = {
        "tool": "tools/bench_ray.py", "controller": args.controller, "suite": args.suite, "episodes": args.episodes,
        "workers": args.workers, "rounds": rounds, "ray_init_s": round(ray_init_s, 2),
        "median_ray_over_local_wall": ratio, "ray_overhead_pct": round(100 * (ratio - 1), 1),
        "same_results": all(r["same_results"] for r in rounds),
        "touchdowns": [r["touchdown_error_m"] for r in local[(0, 0)]][:5],
        "load_avg_before": [round(x, 2) for x in load_before], "load_avg_after": [round(x, 2) for x in os.getloadavg()],
        "machine": machine_info(),
    }
    import ray

    doc["ray_version"] = ray.__version__
    print(json.dumps(doc, indent=1))
    sys.exit(0 if doc["same_results"] else 1)


if __name__ == "__main__":
    main()
