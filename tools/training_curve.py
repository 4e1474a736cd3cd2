#!/usr/bin/env python
"""Held-out success against training wall minutes, for one or more `mavland train` run directories.

Each run must have been trained with `save_eval_snapshots = true` (snap_<step>.pt: the weights of
every periodic eval, with the train wall time at that moment). Every snapshot flies the same
`--episodes` report-range episodes (`mavland.evaluate.episode_seed(--seed, i)`, below 2**32: never a
training, periodic-eval, confirm or selection episode of any run, `mavland.seeds`) of the run's eval
preset (or its `eval_distribution`, as the trainer's own evals do), greedily, and the curve is success (with a Wilson 95 % interval) against train wall minutes.

    python tools/training_curve.py runs/s1 runs/s2 runs/s3 --seed 18200 --episodes 100 \
        --json docs/figures/training_curve.json --png docs/figures/training_curve.png

`--init-point` adds the run's `init_from` weights (a fine-tune stage's starting policy) as the point at 0
minutes, flown on the same episodes.

The JSON holds every point (run, step, train_wall_s, successes, episodes, interval) and the command.

`--periodic` instead reads each run's own periodic evaluations (`evals.jsonl`: fresh episodes of the
run's periodic-eval range each time, disjoint from its training episodes, 20 per point by default),
for runs trained without snapshots. Those episodes are held out from training but the trainer read
them to pick its checkpoint candidates, so the curve is labelled as such; it needs no torch run.

    python tools/training_curve.py runs/a runs/b runs/c --periodic --json out.json --png out.png
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import json
import sys
import time
from pathlib import Path

import torch


def curve(run_dir: Path, seed: int, episodes: int, init_point: bool = False) -> list[dict]:
    from mavland.agent import load_checkpoint_policy
    from mavland.metrics import wilson_interval
    from mavland.seeds import report_seed
    from mavland.train import EVAL_BATCH, evaluate_greedy, make_env
    from mavland.train_config import load_config

    cfg = load_config(run_dir / "config.toml")
    if init_point and not cfg.init_from:
        raise SystemExit(f"{run_dir}: --init-point needs a run that started from init_from weights (a fine-tune stage)")
    # the trainer's own eval envs: the eval preset, or the run's eval distribution (a robust run's curve is on it)
    envs = [make_env(cfg, cfg.eval_preset, cfg.eval_distribution, "eval_distribution") for _ in range(min(EVAL_BATCH, episodes))]
    seeds = [report_seed(seed, i) for i in range(episodes)]
    snaps = sorted(run_dir.glob("snap_*.pt"), key=lambda p: int(p.stem.split("_")[1]))
    if not snaps:
        raise SystemExit(f"{run_dir}: no snap_<step>.pt (train with --set save_eval_snapshots=true)")
    points = []
    todo = [(p, None) for p in snaps]
    if init_point:
        todo.insert(0, (Path(cfg.init_from), 0))  # the stage's starting weights, before its first step: 0 min, step 0
    for p, step0 in todo:
        pol = load_checkpoint_policy(p)
        ev = evaluate_greedy(pol.q_values_batch, envs, seeds)
        k = round(ev["success_rate"] * episodes)
        lo, hi = wilson_interval(k, episodes)
        step = pol.meta["global_step"] if step0 is None else 0
        wall = pol.meta["train_wall_s"] if step0 is None else 0.0
        points.append({"run": str(run_dir), "step": step, "train_wall_s": wall, "weights": str(p),
                       "flown_on": cfg.eval_distribution or cfg.eval_preset,
                       "train_wall_min": wall / 60, "successes": k, "episodes": episodes,
                       "success_rate": ev["success_rate"], "wilson95": [lo, hi],
                       "touchdown_error_median_m": ev["touchdown_error_median_m"]})
        print(f"{run_dir.name} step {points[-1]['step']:>7} {points[-1]['train_wall_min']:5.1f} min  "
              f"success {ev['success_rate']:.3f}", file=sys.stderr, flush=True)
    for e in envs:
        e.close()
    return points


def periodic_curve(run_dir: Path) -> list[dict]:
    """The run's periodic evaluations (evals.jsonl) as curve points."""
    from mavland.metrics import wilson_interval

    points = []
    for line in (run_dir / "evals.jsonl").read_text(encoding="utf-8").splitlines():
        ev = json.loads(line)
        n = int(ev["episodes"])
        k = round(ev["success_rate"] * n)
        lo, hi = wilson_interval(k, n)
        points.append({"run": str(run_dir), "step": ev["step"], "train_wall_s": ev["train_wall_s"],
                       "train_wall_min": ev["train_wall_s"] / 60, "successes": k, "episodes": n,
                       "success_rate": ev["success_rate"], "wilson95": [lo, hi],
                       "touchdown_error_median_m": ev.get("touchdown_error_median_m")})
    return points


def plot(points: list[dict], png: Path, seed: int | None, episodes: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for run in dict.fromkeys(p["run"] for p in points):
        ps = [p for p in points if p["run"] == run]
        x = [p["train_wall_min"] for p in ps]
        ax.plot(x, [100 * p["success_rate"] for p in ps], marker="o", ms=3, label=Path(run).name)
        ax.fill_between(x, [100 * p["wilson95"][0] for p in ps], [100 * p["wilson95"][1] for p in ps], alpha=0.12)
    ax.axhline(95, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("training wall time (min)")
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 100)
    if seed is None:
        ax.set_title(f"greedy success, each run's periodic evals ({episodes} fresh periodic-eval episodes per point)",
                     fontsize=9)
    else:
        flown = ", ".join(dict.fromkeys(str(p.get("flown_on", "randomized")) for p in points))
        ax.set_title(f"greedy success on {episodes} report episodes (seed {seed}), {flown}", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--seed", type=int, help="report seed T (never used to train, select or tune); not with --periodic")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--periodic", action="store_true", help="plot each run's own periodic evals (evals.jsonl)")
    ap.add_argument("--init-point", action="store_true",
                    help="also fly the run's init_from weights, as the curve's point at 0 minutes (a fine-tune stage's start)")
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--png", type=Path, default=None)
    args = ap.parse_args()
    if args.periodic == (args.seed is not None):
        ap.error("give either --seed T (fly the snapshots on report episodes) or --periodic")
    if args.periodic and args.init_point:
        ap.error("--init-point flies weights: give it with --seed T, not --periodic")
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    if args.periodic:
        points = [p for r in args.runs for p in periodic_curve(r)]
        per = points[0]["episodes"] if points else 0
    else:
        points = [p for r in args.runs for p in curve(r, args.seed, args.episodes, args.init_point)]
        per = args.episodes
    out = {"command": "python tools/training_curve.py " + " ".join(sys.argv[1:]), "seed": args.seed,
           "source": "periodic evals (evals.jsonl)" if args.periodic else "snapshots on report episodes",
           "episodes_per_point": per, "points": points, "wall_s": time.perf_counter() - t0}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1) + "\n")
    if args.png:
        plot(points, args.png, args.seed, per)


if __name__ == "__main__":
    main()
