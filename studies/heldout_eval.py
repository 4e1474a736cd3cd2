#!/usr/bin/env python
"""The sweep table's held-out judgement (`mavland.sweep.heldout_evaluation`) of any checkpoint, e.g. a sweep's
starting weights on the very episodes its trials were judged on (JSON out).

    python -m studies.heldout_eval runs/vI --seed 20700 --episodes 300 --distribution robust \\
        --json docs/figures/sweep_robust/start_vI.json

RUN is a `mavland train` run directory (its config.toml gives the observation settings; its best.pt is
flown) or a checkpoint file inside one. Episodes `mavland.evaluate.episode_seed(--seed, i)` of --preset,
then (with --distribution) the same seeds on that training distribution's env.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import json
import sys
import time
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="run directory (flies best.pt) or a checkpoint file in one")
    ap.add_argument("--seed", type=int, required=True, help="report seed (never used to train, select or tune)")
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--preset", choices=("randomized", "paper"), default="randomized")
    ap.add_argument("--distribution", default="", help="a training distribution: the same seeds again on it")
    ap.add_argument("--json", type=Path, required=True)
    args = ap.parse_args()
    import torch

    from mavland.metrics import MAX_EPISODES
    from mavland.sweep import heldout_evaluation
    from mavland.train_config import load_config

    ckpt = args.run / "best.pt" if args.run.is_dir() else args.run
    if not ckpt.is_file() or not (ckpt.parent / "config.toml").is_file():
        print(f"heldout_eval: {ckpt}: need a checkpoint beside its run's config.toml", file=sys.stderr)
        return 2
    if not 1 <= args.episodes <= MAX_EPISODES:
        print(f"heldout_eval: --episodes {args.episodes}: must be in 1..{MAX_EPISODES}", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    try:
        held = heldout_evaluation(load_config(ckpt.parent / "config.toml"), ckpt, args.preset, args.episodes,
                                  args.seed, args.distribution)
    except ValueError as exc:  # a bad distribution name, a config the checkpoint does not match
        print(f"heldout_eval: {exc}", file=sys.stderr)
        return 2
    out = {"command": "python -m studies.heldout_eval " + " ".join(sys.argv[1:]), "checkpoint": str(ckpt),
           "wall_s": round(time.perf_counter() - t0, 1), **held}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    dist = held.get("distribution")
    print(json.dumps({"success_rate": held["success_rate"], "touchdown_median_m": held["touchdown_error_m"]["median"],
                      "distribution_success_rate": dist["success_rate"] if dist else None}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
