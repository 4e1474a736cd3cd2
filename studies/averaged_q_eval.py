"""Fly the greedy action of the mean Q-values of several checkpoints (Averaged-DQN style) on seeded episodes.

    .venv/bin/python -m studies.averaged_q_eval --out runs/ens3.json --seed 19101 --episodes 300 \\
        runs/vB/best.pt runs/vC/best.pt runs/vD/best.pt

Every member must take the same observation (checked); the env's observation format is the first
member's. JSON out: `mavland eval`'s result plus the member list. docs/TRAINING.md ("the fine-tune stage").
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np
import torch

from mavland.agent import load_checkpoint_policy
from mavland.evaluate import PolicySource, config_for_policy, evaluate, policy_observation_spec
from mavland.landing_env import LandingEnvConfig


class AveragedQ:
    """Greedy on the mean of the members' Q-values."""

    def __init__(self, members: list) -> None:
        self.members = members
        self.meta = members[0].meta

    def act(self, obs) -> int:
        return int(np.argmax(np.mean([m.q_values(obs) for m in self.members], axis=0)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoints", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--preset", choices=("randomized", "paper"), default="randomized")
    args = ap.parse_args()
    torch.set_num_threads(1)
    members = [load_checkpoint_policy(p) for p in args.checkpoints]
    specs = [policy_observation_spec(m, PolicySource("checkpoint", str(p))) for m, p in zip(members, args.checkpoints)]
    if any(s != specs[0] for s in specs):
        print(f"averaged_q_eval: error: the members take different observations: {specs}", file=sys.stderr)
        return 2
    base = LandingEnvConfig.randomized() if args.preset == "randomized" else LandingEnvConfig.paper()
    res = evaluate(lambda env: AveragedQ(members), config_for_policy(base, specs[0]), episodes=args.episodes,
                   seed=args.seed, workers=1, progress=False)
    res["members"] = [str(p) for p in args.checkpoints]
    args.out.write_text(json.dumps(res, indent=1, default=str) + "\n", encoding="utf-8")
    t = res["touchdown_error_m"]
    print(json.dumps({"success_rate": res["success_rate"], "touchdown_median_m": t["median"], "touchdown_p95_m": t["p95"]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
