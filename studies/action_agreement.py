"""How often a policy's greedy action equals a classical controller's, along the policy's own flights.

    .venv/bin/python -m studies.action_agreement --policy policies/ddqn_landing.json \\
        --controller aruco-pbvs-quantised --seed 19201 --episodes 6 --out runs/agreement.json

`--policy` takes a card or a training checkpoint (`runs/D1/best.pt`), so a candidate is measured without
exporting it (an export flies the report seeds).

The policy flies `--episodes` `randomized` episodes (episode i resets with `episode_seed(--seed, i)`); at
every decision the controller (a registered quantised one, fed the same flight: it renders and filters
its own camera frames from the vehicle's state) is asked what it would do, and the two indices are
compared. Reported per altitude band (above 2 m, 1-2 m, 0.53-1 m, below 0.53 m): decisions, agreements
and their share, the share of each side's most frequent action, and each side's count of every action index. JSON out; one summary line on stdout.
Where the learning-from-demonstrations stage starts from (docs/TRAINING.md, "An eighth stage").
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections import Counter
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from mavland import actions as A
from mavland.controller_registry import controller_factory, is_quantised
from mavland.evaluate import PolicySource, config_for_policy, episode_seed, policy_observation_spec
from mavland.landing_env import LandingEnv, LandingEnvConfig

BANDS_M = ((2.0, "above 2 m"), (1.0, "1-2 m"), (0.53, "0.53-1 m"), (0.0, "below 0.53 m"))


def band(height_m: float) -> str:
    return next(name for floor, name in BANDS_M if height_m > floor or floor == 0.0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", required=True, type=Path,
                    help="policy card JSON, or a training checkpoint (.pt: needs torch)")
    ap.add_argument("--controller", default="aruco-pbvs-quantised")
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    if not is_quantised(args.controller):
        print(f"action_agreement: error: {args.controller!r} does not answer with the 9 action indices", file=sys.stderr)
        return 2
    source = PolicySource("checkpoint" if args.policy.suffix == ".pt" else "policy", str(args.policy))
    if source.kind == "checkpoint":
        import torch

        torch.set_num_threads(1)
    pol = source.load_static()
    cfg = config_for_policy(LandingEnvConfig.randomized(), policy_observation_spec(pol, source))
    env = LandingEnv(cfg)
    ctl = controller_factory(args.controller)(env)
    rows = {name: {"decisions": 0, "agree": 0, "policy": Counter(), "controller": Counter()} for _, name in BANDS_M}
    for i in range(args.episodes):
        seed = episode_seed(args.seed, i)
        obs, _ = env.reset(seed=seed)
        if hasattr(ctl, "reset"):  # the camera-fed controllers keep a filter; the oracle keeps nothing
            ctl.reset(seed)
        done = False
        while not done:
            a_c, a_p = int(ctl.act(obs)), int(pol.act(obs))
            row = rows[band(-float(env.state.pos_ned_m[2]))]
            row["decisions"] += 1
            row["agree"] += a_c == a_p
            row["policy"][a_p] += 1
            row["controller"][a_c] += 1
            obs, _, te, tr, _ = env.step(a_p)
            done = te or tr
    out = {"policy": str(args.policy), "controller": args.controller, "seed": args.seed, "episodes": args.episodes,
           "bands": {}}
    for name, r in rows.items():
        n = r["decisions"]
        out["bands"][name] = {
            "decisions": n, "agree": r["agree"], "agree_share": r["agree"] / n if n else None,
            "policy_top_action_share": max(r["policy"].values()) / n if n else None,
            "controller_top_action_share": max(r["controller"].values()) / n if n else None,
            "policy_actions": [r["policy"][a] for a in range(A.N_ACTIONS)],
            "controller_actions": [r["controller"][a] for a in range(A.N_ACTIONS)],
        }
    args.out.write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    print(json.dumps({k: round(v["agree_share"], 3) if v["agree_share"] is not None else None
                      for k, v in out["bands"].items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
