#!/usr/bin/env python
"""Held-out success and median touchdown error against training wall minutes, for `mavland train` run directories.

Each run must have been trained with `save_eval_snapshots = true` (snap_<step>.pt: the weights of
every periodic eval, with the train wall time at that moment). Every snapshot flies the same
`--episodes` report-range episodes (`mavland.evaluate.episode_seed(--seed, i)`, below 2**32: never a
training, periodic-eval, confirm or selection episode of any run, `mavland.seeds`) of the run's eval
preset (or its `eval_distribution`, as the trainer's own evals do), greedily, and the curve is success (with a Wilson 95 % interval) against train wall minutes.

    python -m tools.training_curve runs/s1 runs/s2 runs/s3 --seed 18200 --episodes 100 \
        --json docs/figures/training_curve.json --png docs/figures/training_curve.png

`--chain` reads the runs as consecutive stages of one recipe (each started from the previous one's best.pt):
one curve, on the first stage's eval target, its minutes summed over the stages (each stage's whole command,
final judge included), with each stage's best.pt at its end.

    python -m tools.training_curve runs/QA runs/QC runs/QF --chain --seed 20900 --episodes 60 --json out.json

`--init-point` adds the run's `init_from` weights (a fine-tune stage's starting policy) as the point at 0
minutes, flown on the same episodes.

The JSON holds every point (run, step, train_wall_s, successes, episodes, interval) and the command.

`--periodic` instead reads each run's own periodic evaluations (`evals.jsonl`: fresh episodes of the
run's periodic-eval range each time, disjoint from its training episodes, 20 per point by default),
for runs trained without snapshots. Those episodes are held out from training but the trainer read
them to pick its checkpoint candidates, so the curve is labelled as such; it needs no torch run.

    python -m tools.training_curve runs/a runs/b runs/c --periodic --json out.json --png out.png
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


def _fly(weights: Path, envs, seeds: list[int]) -> dict:
    from mavland.agent import load_checkpoint_policy
    from mavland.metrics import wilson_interval
    from mavland.train import evaluate_greedy

    if weights.suffix == ".json":  # a stage that started from a shipped card (init_from = policies/<name>.json)
        from mavland.policy_runtime import OnnxPolicy

        pol = OnnxPolicy(weights)
        pol.meta = {"card": pol.card.get("name"), "onnx_sha256": pol.card["onnx"]["sha256"]}
    else:
        pol = load_checkpoint_policy(weights)
    ev = evaluate_greedy(pol.q_values_batch, envs, seeds)
    n = len(seeds)
    k = round(ev["success_rate"] * n)
    lo, hi = wilson_interval(k, n)
    return {"meta": pol.meta, "weights": str(weights), "successes": k, "episodes": n, "success_rate": ev["success_rate"],
            "wilson95": [lo, hi], "touchdown_error_median_m": ev["touchdown_error_median_m"]}


def _init_weights(run_dir: Path, init_from: str) -> Path:
    """A stage's init_from, refused when it names a card that is no longer the one the stage started from (the
    next export rewrites a card's path; the trainer recorded the card it read in `init_card`)."""
    p = Path(init_from)
    if p.suffix == ".json":
        import torch

        saved = [q for q in (run_dir / "best.pt", *_snapshots(run_dir)) if q.is_file()][0]  # every one records it
        rec = (torch.load(saved, map_location="cpu", weights_only=False).get("init_card") or [{}])[0]
        from mavland.policy_runtime import OnnxPolicy

        now = OnnxPolicy(p).card["onnx"]["sha256"]
        if rec.get("onnx_sha256") != now:
            raise SystemExit(f"{run_dir}: init_from {init_from} is now a card with ONNX sha256 {now[:8]}..., not the "
                             f"{str(rec.get('onnx_sha256'))[:8]}... the stage started from (git show it from history)")
    return p


def _eval_envs(cfg, episodes: int) -> list:
    from mavland.train import EVAL_BATCH, make_env

    # the trainer's own eval envs: the eval preset, or the run's eval distribution (a robust run's curve is on it)
    return [make_env(cfg, cfg.eval_preset, cfg.eval_distribution, "eval_distribution") for _ in range(min(EVAL_BATCH, episodes))]


def _snapshots(run_dir: Path) -> list[Path]:
    snaps = sorted(run_dir.glob("snap_*.pt"), key=lambda p: int(p.stem.split("_")[1]))
    if not snaps:
        raise SystemExit(f"{run_dir}: no snap_<step>.pt (train with --set save_eval_snapshots=true)")
    return snaps


def _point(run_dir: Path, flown: dict, step: int, wall_s: float, flown_on: str) -> dict:
    pt = {"run": str(run_dir), "step": step, "train_wall_s": wall_s, "weights": flown["weights"], "flown_on": flown_on,
          "train_wall_min": wall_s / 60, **{k: v for k, v in flown.items() if k not in ("meta", "weights")}}
    print(f"{run_dir.name} step {step:>7} {pt['train_wall_min']:5.1f} min  success {pt['success_rate']:.3f}",
          file=sys.stderr, flush=True)
    return pt


def curve(run_dir: Path, seed: int, episodes: int, init_point: bool = False) -> list[dict]:
    from mavland.seeds import report_seed
    from mavland.train_config import load_config

    cfg = load_config(run_dir / "config.toml")
    if init_point and not cfg.init_from:
        raise SystemExit(f"{run_dir}: --init-point needs a run that started from init_from weights (a fine-tune stage)")
    envs = _eval_envs(cfg, episodes)
    seeds = [report_seed(seed, i) for i in range(episodes)]
    flown_on = cfg.eval_distribution or cfg.eval_preset
    points = []
    if init_point:  # the stage's starting weights, before its first step: 0 min, step 0
        points.append(_point(run_dir, _fly(_init_weights(run_dir, cfg.init_from), envs, seeds), 0, 0.0, flown_on))
    for p in _snapshots(run_dir):
        f = _fly(p, envs, seeds)
        points.append(_point(run_dir, f, f["meta"]["global_step"], f["meta"]["train_wall_s"], flown_on))
    for e in envs:
        e.close()
    return points


def chain_curve(run_dirs: list[Path], seed: int, episodes: int) -> list[dict]:
    """Consecutive fine-tune stages as one recipe: stage k must start from stage k-1's best.pt. Every point flies
    the first stage's eval target on the same report episodes; a stage's minutes count from the end of the stages
    before it (their whole command wall, final judge included: eval.json's command_wall_s). Points: the first
    stage's init_from weights at 0, each stage's snapshots, and each stage's best.pt (what the next stage starts
    from, or the recipe's result) at the end of its command."""
    from mavland.seeds import report_seed
    from mavland.train_config import load_config

    cfgs = [load_config(r / "config.toml") for r in run_dirs]
    for k in range(1, len(run_dirs)):
        want = (run_dirs[k - 1] / "best.pt").resolve()
        if not cfgs[k].init_from or Path(cfgs[k].init_from).resolve() != want:
            raise SystemExit(f"{run_dirs[k]}: init_from {cfgs[k].init_from!r} is not {run_dirs[k - 1]}/best.pt: not a chain")
    if not cfgs[0].init_from:
        raise SystemExit(f"{run_dirs[0]}: --chain needs a first stage that started from init_from weights")
    walls = []
    for r in run_dirs:
        try:
            walls.append(float(json.loads((r / "eval.json").read_text(encoding="utf-8"))["command_wall_s"]))
        except (OSError, ValueError, KeyError) as exc:
            raise SystemExit(f"{r}: no finished stage (eval.json with command_wall_s): {exc}") from None
    envs = _eval_envs(cfgs[0], episodes)
    seeds = [report_seed(seed, i) for i in range(episodes)]
    flown_on = cfgs[0].eval_distribution or cfgs[0].eval_preset
    start = _fly(_init_weights(run_dirs[0], cfgs[0].init_from), envs, seeds)
    points = [_point(run_dirs[0], start, 0, 0.0, flown_on) | {"stage": "init_from"}]
    offset = 0.0
    for r, wall in zip(run_dirs, walls):
        for p in _snapshots(r):
            f = _fly(p, envs, seeds)
            points.append(_point(r, f, f["meta"]["global_step"], offset + f["meta"]["train_wall_s"], flown_on) | {"stage": r.name})
        f = _fly(r / "best.pt", envs, seeds)
        points.append(_point(r, f, f["meta"]["global_step"], offset + wall, flown_on) | {"stage": r.name, "best": True})
        offset += wall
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

    fig, (ax, ax_err) = plt.subplots(1, 2, figsize=(11, 4.2))
    for run in dict.fromkeys(p["run"] for p in points):
        ps = [p for p in points if p["run"] == run]
        x = [p["train_wall_min"] for p in ps]
        ax.plot(x, [100 * p["success_rate"] for p in ps], marker="o", ms=3, label=Path(run).name)
        ax.fill_between(x, [100 * p["wilson95"][0] for p in ps], [100 * p["wilson95"][1] for p in ps], alpha=0.12)
        med = [(m, 100 * p["touchdown_error_median_m"]) for m, p in zip(x, ps) if p.get("touchdown_error_median_m") is not None]
        if med:
            ax_err.plot(*zip(*med), marker="o", ms=3, label=Path(run).name)
    ax.axhline(95, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("training wall time (min)")
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 100)
    ax_err.set_xlabel("training wall time (min)")
    ax_err.set_ylabel("median touchdown error of the landings (cm)")
    ax_err.set_ylim(bottom=0)
    ax_err.grid(alpha=0.3)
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
    ap.add_argument("--chain", action="store_true",
                    help="the runs are consecutive stages of one recipe (each from the previous one's best.pt): one curve "
                         "on the first stage's eval target, minutes summed over the stages, each stage's best.pt at its end")
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--png", type=Path, default=None)
    args = ap.parse_args()
    if args.periodic == (args.seed is not None):
        ap.error("give either --seed T (fly the snapshots on report episodes) or --periodic")
    if args.periodic and args.init_point:
        ap.error("--init-point flies weights: give it with --seed T, not --periodic")
    if args.chain and (args.periodic or args.init_point):
        ap.error("--chain flies snapshots (its first point is the first stage's init_from): not with --periodic or --init-point")
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    if args.periodic:
        points = [p for r in args.runs for p in periodic_curve(r)]
        per = points[0]["episodes"] if points else 0
    elif args.chain:
        points = chain_curve(args.runs, args.seed, args.episodes)
        for p in points:
            p["run"] = "chain " + " -> ".join(r.name for r in args.runs)  # one line on the plot
        per = args.episodes
    else:
        points = [p for r in args.runs for p in curve(r, args.seed, args.episodes, args.init_point)]
        per = args.episodes
    out = {"command": "python -m tools.training_curve " + " ".join(sys.argv[1:]), "seed": args.seed,
           "source": "periodic evals (evals.jsonl)" if args.periodic else "snapshots on report episodes",
           "episodes_per_point": per, "points": points, "wall_s": time.perf_counter() - t0}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1) + "\n")
    if args.png:
        plot(points, args.png, args.seed, per)


if __name__ == "__main__":
    main()
