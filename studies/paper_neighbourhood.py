"""The touchdown error around the `paper` preset's fixed start: one deterministic trajectory, or a distribution?

    .venv/bin/python -m studies.paper_neighbourhood --seed 2027 --episodes 100 --radius-m 0.05 \\
        ddqn=policy:policies/ddqn_landing.json aruco-pbvs-quantised --out docs/results/paper_neighbourhood.json

The `paper` preset starts every episode at the same point (2.8 m, 0.5 m N / 0.3 m E of the marker, yaw 0,
no wind, clean frames), so its 500 card episodes are one trajectory. This flies the same preset from
`--episodes` starts drawn uniformly over a disc of `--radius-m` around that point (yaw 0, nothing else
changed), episode i from report seed `episode_seed(--seed, i)` (the start and the episode's own draws
both come from it), and reports each controller's touchdown statistics there, beside its figure from the
fixed start itself. Controllers: `mavland benchmark` specs (`LABEL=policy:CARD.json`, `checkpoint:CKPT.pt`,
or a registered controller's name). JSON out; a summary line per controller on stdout.

`--altitudes-m 2 1 0.53 0.3` also says where the error arises: each episode's horizontal distance from the
marker when it first descends below each of those altitudes (median over the neighbourhood), and the mean
and spread of the final offset north / east (a bias or a spread).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np

from mavland.benchmark import parse_controller
from mavland.evaluate import config_for_policy, episode_seed, policy_observation_spec, run_episode
from mavland.landing_env import LandingEnv, LandingEnvConfig
from mavland.metrics import distance_when_passing, summarize_episodes


def starts(seed: int, n: int, radius_m: float, centre_ne_m: tuple[float, float]) -> list[tuple[int, tuple[float, float]]]:
    """(reset seed, start offset) per episode: uniform over the disc, drawn from the episode's own seed."""
    out = []
    for i in range(n):
        s = episode_seed(seed, i)
        rng = np.random.default_rng([s, 0x9A9E])  # a stream of its own: the env's draws from s stay untouched
        r, th = radius_m * math.sqrt(rng.uniform()), rng.uniform(0.0, 2.0 * math.pi)
        out.append((s, (centre_ne_m[0] + r * math.cos(th), centre_ne_m[1] + r * math.sin(th))))
    return out


def by_altitude(recs: list[dict], altitudes_m: list[float]) -> dict:
    """Median distance from the marker when first below each altitude, and the final offset's mean / std."""
    dist: dict[str, list[float]] = {f"{h:g}": [] for h in altitudes_m}
    final = []
    for r in recs:
        t = np.asarray(r.pop("trajectory_ned_m"), dtype=float)
        (mn, me) = r["marker_ne_m"]
        dn, de = t[:, 0] - mn, t[:, 1] - me
        for h, d in distance_when_passing(-t[:, 2], np.hypot(dn, de), altitudes_m).items():
            if d is not None:
                dist[f"{h:g}"].append(d)
        final.append((float(dn[-1]), float(de[-1])))
    f = np.asarray(final)
    return {"median_distance_m_at_altitude_m": {h: (float(np.median(v)) if v else None) for h, v in dist.items()},
            "episodes_reaching_altitude": {h: len(v) for h, v in dist.items()},
            "final_offset_ne_mean_m": f.mean(axis=0).tolist(), "final_offset_ne_std_m": f.std(axis=0).tolist()}


def fly(spec_text: str, cfg: LandingEnvConfig, plan: list[tuple[int, tuple[float, float]]], fixed_start: bool = True,
        altitudes_m: list[float] | None = None) -> dict:
    spec = parse_controller(spec_text)
    src = spec.source()
    static = src.load_static()
    if static is not None:
        cfg = config_for_policy(cfg, policy_observation_spec(static, src))
    env = LandingEnv(cfg)
    try:
        policy = src.build(env, static)
        # the preset's own start (the options below move it); not flown when selecting (its figure is a report figure)
        fixed = run_episode(env, policy, plan[0][0], 0) if fixed_start else None
        recs = []
        for i, (s, off) in enumerate(plan):
            recs.append(run_episode(env, policy, s, i, record_trajectory=bool(altitudes_m), options={"start_offset_ne_m": off}))
            recs[-1]["marker_ne_m"] = list(env.marker_centre_ne_m)  # this episode's marker (the offsets are from it)
    finally:
        env.close()
    for r in recs:
        r["start_offset_ne_m"] = r["start"]["offset_ne_m"]
    out = {"controller": spec.describe(),
           "fixed_start": {k: fixed[k] for k in ("outcome", "touchdown_error_m")} if fixed is not None else None,
           "neighbourhood": summarize_episodes(recs)}
    if altitudes_m:
        out["by_altitude"] = by_altitude(recs, altitudes_m)
    out["episodes"] = recs
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("controllers", nargs="+")
    ap.add_argument("--seed", type=int, required=True, help="report seed T (episode i resets with episode_seed(T, i))")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--radius-m", type=float, default=0.05)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--no-fixed-start", action="store_true",
                    help="fly only the neighbourhood, not the fixed start itself (for choosing among candidates on a "
                         "development seed: the fixed start's touchdown is the `paper` preset's report figure)")
    ap.add_argument("--altitudes-m", type=float, nargs="+", default=None, metavar="H",
                    help="also the median distance from the marker when first below each altitude (m), and the "
                         "final offset's mean / spread north and east")
    args = ap.parse_args()
    if args.altitudes_m is not None and not all(0.0 < h <= 10.0 for h in args.altitudes_m):
        print("paper_neighbourhood: error: --altitudes-m: each in (0, 10] m", file=sys.stderr)
        return 2
    if not 1 <= args.episodes <= 10_000 or not 0.0 < args.radius_m <= 0.5:
        print("paper_neighbourhood: error: --episodes in 1..10000 and --radius-m in (0, 0.5]", file=sys.stderr)
        return 2
    try:
        specs = [parse_controller(c) for c in args.controllers]
    except ValueError as exc:
        print(f"paper_neighbourhood: error: {exc}", file=sys.stderr)
        return 2
    try:  # only to keep a checkpoint's torch on one thread; cards and controllers never need it
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    cfg = LandingEnvConfig.paper()
    plan = starts(args.seed, args.episodes, args.radius_m, cfg.start_offset_ne_m)
    out = {"seed": args.seed, "episodes": args.episodes, "radius_m": args.radius_m, "fixed_start_flown": not args.no_fixed_start,
           "centre_ne_m": list(cfg.start_offset_ne_m), "controllers": []}
    for text, spec in zip(args.controllers, specs):
        res = fly(text, cfg, plan, fixed_start=not args.no_fixed_start, altitudes_m=args.altitudes_m)
        out["controllers"].append(res)
        t = res["neighbourhood"]["touchdown_error_m"]
        print(json.dumps({"controller": spec.label, "fixed_start_touchdown_m": (res["fixed_start"] or {}).get("touchdown_error_m"),
                          "success_rate": res["neighbourhood"]["success_rate"], "median_m": t["median"], "p95_m": t["p95"],
                          **({"by_altitude": res["by_altitude"]} if "by_altitude" in res else {})}))
    args.out.write_text(json.dumps(out, indent=1, default=str) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
