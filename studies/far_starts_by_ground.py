"""The same far starts on two grounds (JSON out): does a controller fail a far start for its geometry (on both
grounds) or for what the ground shows (on one only)?

    python -m studies.far_starts_by_ground --controller SF=policy:policies/ddqn_robust.json --seed 19330 \\
        --episodes 60 [--distance-min 1.0] [--grounds noise checker] [--json OUT]

The starts are the `randomized` preset's (view cone, 2.8 m, random yaw) of episode seeds
`mavland.evaluate.episode_seed(--seed, i)`, i = 0, 1, ..., keeping the first --episodes whose start lies at least
--distance-min m from the marker; each is flown once per ground, so the grounds differ in nothing else (one start,
one world seed, one wind). --controller is a `mavland benchmark` spec (`policy:CARD.json`, `checkpoint:CKPT.pt`,
or a registered controller name, each optionally `LABEL=`). --seed must be a development seed
(`mavland.seeds.DEVELOPMENT_SEEDS`): this is a diagnosis, not a report. Exit 2 on a bad argument.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections import Counter
from pathlib import Path
from typing import Any

from mavland.benchmark import parse_controller
from mavland.evaluate import config_for_policy, episode_seed, policy_observation_spec, run_episode
from mavland.landing_env import LandingEnv, LandingEnvConfig
from mavland.seeds import DEVELOPMENT_SEEDS
from mavsim.camera import GROUND_TEXTURES

MAX_DRAWS_PER_START = 50  # view-cone starts beyond 1.0 m are ~30 % of the cone at 2.8 m


def _env(base: LandingEnvConfig, texture: str) -> LandingEnv:
    world = dataclasses.replace(base.world, ground=dataclasses.replace(base.world.ground, texture=texture))
    return LandingEnv(dataclasses.replace(base, world=world))


def far_starts_by_ground(spec_text: str, seed: int, episodes: int, distance_min_m: float,
                         grounds: tuple[str, ...]) -> dict[str, Any]:
    spec = parse_controller(spec_text)
    source = spec.source()
    static = source.load_static()
    base = config_for_policy(LandingEnvConfig.randomized(), policy_observation_spec(static, source) if static else None)
    probe = LandingEnv(base)
    envs = {g: _env(base, g) for g in grounds}
    policies = {g: source.build(envs[g], static) for g in grounds}
    starts, i = [], 0
    while len(starts) < episodes:
        if i >= MAX_DRAWS_PER_START * episodes:
            raise ValueError(f"only {len(starts)} starts >= {distance_min_m} m in {i} draws")
        s = episode_seed(seed, i)
        _, info = probe.reset(seed=s)
        if math.hypot(*info["start_offset_ne_m"]) >= distance_min_m:
            starts.append((i, s))
        i += 1
    probe.close()
    rows = []
    for index, s in starts:
        rec = {g: run_episode(envs[g], policies[g], s, index) for g in grounds}
        if any(rec[g]["start"] != rec[grounds[0]]["start"] for g in grounds):  # the ground must change nothing else
            raise RuntimeError(f"episode seed {s}: the grounds drew different starts")
        rows.append({"index": index, "seed": s, "start": rec[grounds[0]]["start"],
                     "outcomes": {g: rec[g]["outcome"] for g in grounds},
                     "steps": {g: rec[g]["steps"] for g in grounds}})
    for e in envs.values():
        e.close()
    landed = {g: sum(r["outcomes"][g] == "landed" for r in rows) for g in grounds}
    both_fail = sum(all(r["outcomes"][g] != "landed" for g in grounds) for r in rows)
    return {
        "controller": spec.describe(), "seed": seed, "episodes": len(rows), "draws": i,
        "distance_min_m": distance_min_m, "grounds": list(grounds), "landed": landed,
        "outcomes": {g: dict(Counter(r["outcomes"][g] for r in rows)) for g in grounds},
        "failed_on_every_ground": both_fail,
        "failed_on_one_ground_only": {g: sum(r["outcomes"][g] != "landed" and any(r["outcomes"][h] == "landed"
                                                                                  for h in grounds if h != g)
                                             for r in rows) for g in grounds},
        "episodes_detail": rows,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", required=True)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--episodes", type=int, default=60)
    ap.add_argument("--distance-min", type=float, default=1.0)
    ap.add_argument("--grounds", nargs="+", default=["noise", "checker"])
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    problems = []
    if a.seed not in DEVELOPMENT_SEEDS:
        problems.append(f"--seed {a.seed}: not a development seed (mavland.seeds.DEVELOPMENT_SEEDS)")
    if not 1 <= a.episodes <= 10_000:
        problems.append(f"--episodes {a.episodes}: must be 1-10000")
    if not (math.isfinite(a.distance_min) and 0.0 <= a.distance_min <= 3.0):
        problems.append(f"--distance-min {a.distance_min}: must be 0-3 m")
    bad = [g for g in a.grounds if g not in GROUND_TEXTURES]
    if bad or len(set(a.grounds)) != len(a.grounds) or len(a.grounds) < 2:
        problems.append(f"--grounds {a.grounds}: two or more distinct of {', '.join(GROUND_TEXTURES)}")
    if problems:
        print(f"far_starts_by_ground: {problems[0]}", file=sys.stderr)
        return 2
    try:
        doc = far_starts_by_ground(a.controller, a.seed, a.episodes, a.distance_min, tuple(a.grounds))
    except ValueError as exc:
        print(f"far_starts_by_ground: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(doc, indent=1) + "\n"
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(text)
    summary = {k: doc[k] for k in ("episodes", "landed", "failed_on_every_ground", "failed_on_one_ground_only")}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
