#!/usr/bin/env python3
"""Throughput of the landing benchmark harness (episodes per minute), in-process or via SITL; JSON on stdout.

    python -m tools.bench_harness --controllers aruco-pbvs aruco-pbvs-quantised oracle --suite paper --episodes 6
    python -m tools.bench_harness --via sitl --controllers policy:policies/ddqn_landing.json --suite randomized \
        --episodes 100 --workers 1 2 --compare

`--via sitl` runs the suite's first N episodes through `mavland.benchmark.run_cells_sitl` (lockstep
SITL + companion pairs; `--realtime` for the SITL paced at `--speed`) once per `--workers` value and
reports episodes/min; `--compare` also runs them in-process and compares episode by episode: the
via-SITL distance at the landing hand-over and the in-process touchdown error (the same quantity:
the distance when the CG reaches the land altitude), the via-SITL touchdown after AUTO.LAND, and
both success rates. The first via-SITL run's records are the ones compared.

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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--controllers", nargs="+", default=["aruco-pbvs", "aruco-pbvs-quantised", "oracle"])
    ap.add_argument("--suite", default="paper")
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--workers", type=int, nargs="+", default=[1])
    ap.add_argument("--via", choices=("inprocess", "sitl"), default="inprocess")
    ap.add_argument("--realtime", action="store_true", help="--via sitl: no lockstep, the SITL paced at --speed")
    ap.add_argument("--speed", type=float, default=None, help="--via sitl: SITL --speed (lockstep: a cap, default none)")
    ap.add_argument("--compare", action="store_true", help="--via sitl: compare with the same episodes in-process")
    ap.add_argument("--out", default="out/bench_harness", help="--via sitl: work folder (world files, logs)")
    a = ap.parse_args()
    if a.via == "sitl":
        return via_sitl(a)
    a.workers = a.workers[0]

    import mavland.benchmark as B
    from mavland.suites import load_suite

    suite = load_suite(a.suite)
    out = {"suite": a.suite, "episodes": a.episodes, "workers": a.workers, "machine": B.machine_info(), "controllers": {}}
    for name in a.controllers:
        spec = B.parse_controller(name)
        act_s = [0.0]

        def timed(act, _acc=act_s):  # the time in the controller's own act()
            def act_timed(obs):
                t = time.perf_counter()
                try:
                    return act(obs)
                finally:
                    _acc[0] += time.perf_counter() - t
            return act_timed

        list(_suite_episodes(spec, suite, 1))  # warm-up: imports, scene textures, detector (not timed)
        t0 = time.perf_counter()
        if a.workers == 1:  # in this process, as run_cells runs a worker, the act timed
            res = {(0, 0): list(_suite_episodes(spec, suite, a.episodes, timed))}
        else:
            res = B.run_cells([spec], [suite], a.episodes, a.workers)
        wall = time.perf_counter() - t0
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


def _pct(xs, q):
    import numpy as np

    return round(float(np.percentile(xs, q)), 5) if xs else None


def via_sitl(a) -> int:
    import os

    import mavland.benchmark as B
    from mavland.metrics import is_success
    from mavland.suites import load_suite

    suite = load_suite(a.suite)
    load = os.getloadavg()
    out = {"via": "sitl", "lockstep": not a.realtime, "speed": a.speed, "suite": a.suite, "episodes": a.episodes,
           "machine": B.machine_info(), "load_avg_1min_at_start": round(load[0], 2), "controllers": {}}
    for name in a.controllers:
        spec = B.parse_controller(name)
        res: dict = {"runs": []}
        first = None
        for w in a.workers:
            t0 = time.perf_counter()
            cells = B.run_cells_sitl([spec], [suite], a.episodes, Path(a.out) / f"w{w}", speed=a.speed,
                                     lockstep=not a.realtime, workers=w)
            wall = time.perf_counter() - t0
            recs = cells[(0, 0)]
            first = first or recs
            st = [r["sitl"]["lockstep_stats"] or {} for r in recs]
            res["runs"].append({
                "workers": w, "wall_s": round(wall, 1), "episodes_per_min": round(60.0 * len(recs) / wall, 1),
                "success": sum(1 for r in recs if is_success(r)),
                "lockstep_timeouts": sum(x.get("timeouts", 0) for x in st),
                "setpoint_mismatches": sum(x.get("setpoint_mismatches", 0) for x in st),
                "stale_setpoints": sum(x.get("stale_setpoints", 0) for x in st),
                "same_as_first_run_1mm": sum(
                    1 for r, f in zip(recs, first) if r["outcome"] == f["outcome"] and
                    (r["touchdown_error_m"] is None) == (f["touchdown_error_m"] is None) and
                    (r["touchdown_error_m"] is None or abs(r["touchdown_error_m"] - f["touchdown_error_m"]) <= 1e-3)),
            })
        if a.compare:
            t0 = time.perf_counter()
            inproc = _inprocess_with_actions(spec, suite, a.episodes)
            res["inprocess_wall_s"] = round(time.perf_counter() - t0, 1)
            same = [s_.get("actions") is not None and s_["actions"][:len(i_["actions"])] == i_["actions"]
                    for s_, i_ in zip(first, inproc)]
            both = [(s_, i_) for s_, i_ in zip(first, inproc)
                    if i_["outcome"] == "landed" and s_["handover_error_m"] is not None]
            d_hand = [abs(s_["handover_error_m"] - i_["touchdown_error_m"]) for s_, i_ in both]
            d_td = [abs(s_["touchdown_error_m"] - i_["touchdown_error_m"]) for s_, i_ in both
                    if s_["touchdown_error_m"] is not None]
            drift = [s_["touchdown_error_m"] - s_["handover_error_m"] for s_, _ in both if s_["touchdown_error_m"] is not None]
            res["compare"] = {
                "episodes": len(first),
                "inprocess_success": sum(1 for r in inproc if is_success(r)),
                "sitl_success": sum(1 for r in first if is_success(r)),
                "inprocess_outcomes": _count(r["outcome"] for r in inproc),
                "sitl_outcomes": _count(r["outcome"] for r in first),
                "landed_in_both": len(both),
                # decision for decision, the via-SITL flight chose the in-process episode's actions until
                # that episode ended (the env ends at the land altitude or on its marker-lost / cube rules)
                "same_decisions_until_the_inprocess_end": sum(same),
                "handover_within_1cm_of_inprocess_touchdown": sum(1 for d in d_hand if d <= 0.01),
                "handover_diff_m_p50_p95_max": [_pct(d_hand, 50), _pct(d_hand, 95), max(d_hand) if d_hand else None],
                "touchdown_within_1cm_of_inprocess": sum(1 for d in d_td if d <= 0.01),
                "touchdown_diff_m_p50_p95_max": [_pct(d_td, 50), _pct(d_td, 95), max(d_td) if d_td else None],
                "autoland_drift_m_p50_p95": [_pct(drift, 50), _pct(drift, 95)],
                "autoland_abs_drift_m_p50_p95": [_pct([abs(x) for x in drift], 50), _pct([abs(x) for x in drift], 95)],
                "differing_episodes": [
                    {"index": s_["index"], "sitl": s_["outcome"], "inprocess": i_["outcome"],
                     "sitl_handover_m": s_["handover_error_m"], "inprocess_touchdown_m": i_["touchdown_error_m"]}
                    for s_, i_ in zip(first, inproc)
                    if s_["outcome"] != i_["outcome"] or s_["handover_error_m"] is None or i_["touchdown_error_m"] is None
                    or abs(s_["handover_error_m"] - i_["touchdown_error_m"]) > 0.01],
            }
        out["controllers"][spec.label] = res
    out["load_avg_1min_at_end"] = round(os.getloadavg()[0], 2)
    print(json.dumps(out, indent=1))
    return 0


def _suite_episodes(spec, suite, episodes: int, wrap_act=None):
    """The suite's first episodes in-process, each record yielded as it ends (`mavland.evaluate.run_episode` on each
    condition's env, the policy's observation format applied, as `run_cells` runs them); `wrap_act(act)`: what flies
    instead of the policy's act in each episode."""
    from mavland.evaluate import config_for_policy, policy_observation_spec, run_episode
    from mavland.landing_env import LandingEnv

    src = spec.source()
    static = src.load_static()
    envs: dict = {}
    for i, k, seed in suite.episode_plan(episodes):
        if k not in envs:
            cfg = suite.conditions[k].env_config
            if static is not None:
                cfg = config_for_policy(cfg, policy_observation_spec(static, src))
            env = LandingEnv(cfg)
            envs[k] = (env, src.build(env, static))
        env, pol = envs[k]
        act = pol.act
        if wrap_act is not None:
            pol.act = wrap_act(act)
        try:
            rec = run_episode(env, pol, seed, i)
        finally:
            pol.act = act
        yield rec


def _inprocess_with_actions(spec, suite, episodes: int) -> list[dict]:
    """The suite's first episodes in-process, with the policy's action indices recorded per decision."""
    acts: list[str] = []

    def recording(act):
        acts.clear()

        def act_recorded(obs):
            a_ = act(obs)
            acts.append(str(int(a_)))
            return a_
        return act_recorded

    out = []
    for rec in _suite_episodes(spec, suite, episodes, recording):
        rec["actions"] = "".join(acts)
        out.append(rec)
    return out


def _count(items) -> dict:
    out: dict = {}
    for x in items:
        out[str(x)] = out.get(str(x), 0) + 1
    return out


if __name__ == "__main__":
    sys.exit(main())
