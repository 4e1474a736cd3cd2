"""Regenerate the paper-reproduction figures (Fig. 7-10, 12, 13) as PNG, plus a JSON summary.

    .venv/bin/python -m tools.reproduction_report \
        --ddqn runs/ddqn_s0 runs/ddqn_s1 runs/ddqn_s2 \
        --dqn runs/dqn_s0 runs/dqn_s1 runs/dqn_s2 \
        --policy policies/ddqn_landing.json --out docs/figures

Curves (Fig. 7-10): episode return and td_error per training run, read from each run's
TensorBoard events, smoothed like TensorBoard (EMA 0.9 over the logged points), put on a common
env-step grid, and drawn as mean with a min-max band over seeds, DDQN+dueling against DQN.
Trajectories: six flights from the paper's fixed start (Fig. 12; light gusts and image noise
make them differ, as Gazebo's noise did in the paper) and four flights from opposite starts
along x and y (Fig. 13), each in top view and 3D, flown by the policy card's ONNX network.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from mavland.curves import plot_curves


def fly(policy, env, starts: list[tuple[float, float]], seeds: list[int]) -> list[dict]:
    from mavland.evaluate import run_episode

    return [run_episode(env, policy, seed=seed, record_trajectory=True, options={"start_offset_ne_m": (n, e)})
            for (n, e), seed in zip(starts, seeds)]


def plot_trajectories(flights: list[dict], title: str, out_png: Path, marker_ne=(0.0, 0.0), marker_size=0.5) -> None:
    fig = plt.figure(figsize=(11, 4.8))
    ax1 = fig.add_subplot(1, 2, 1)
    ax2 = fig.add_subplot(1, 2, 2, projection="3d")
    h = marker_size / 2
    ax1.add_patch(plt.Rectangle((marker_ne[1] - h, marker_ne[0] - h), 2 * h, 2 * h, fill=False, color="k"))
    for _i, f in enumerate(flights):
        t = np.array(f["trajectory_ned_m"])
        lbl = f"{f['outcome']}, {f['touchdown_error_m']:.2f} m" if f["touchdown_error_m"] is not None else f["outcome"]
        ax1.plot(t[:, 1], t[:, 0], label=lbl)
        ax1.plot(t[0, 1], t[0, 0], "ko", ms=3)
        ax2.plot(t[:, 1], t[:, 0], -t[:, 2])
    ax1.set_xlabel("east [m]")
    ax1.set_ylabel("north [m]")
    ax1.set_aspect("equal")
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=7)
    ax1.set_title(f"{title}: top view")
    ax2.set_xlabel("east [m]")
    ax2.set_ylabel("north [m]")
    ax2.set_zlabel("altitude [m]")
    ax2.set_title("3D")
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def _n_step(runs: list[Path]) -> str:
    """"N-step" from the runs' own config.toml (the label says what the runs used), "mixed" if they differ."""
    import tomllib

    ns = {tomllib.loads((r / "config.toml").read_text()).get("n_step") for r in runs if (r / "config.toml").exists()}
    return f"{ns.pop()}-step" if len(ns) == 1 else "mixed n-step"


def main() -> None:
    logging.getLogger("tensorboard").setLevel(logging.ERROR)  # the purge notice on resumed runs is expected
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ddqn", nargs="*", type=Path, default=[], help="DDQN + dueling run directories (the shipped recipe)")
    ap.add_argument("--dqn", nargs="*", type=Path, default=[], help="DQN run directories (--no-double --no-dueling)")
    ap.add_argument("--group", action="append", default=[], metavar="LABEL=DIR[,DIR...]",
                    help="a further group of run directories for the curves (e.g. 1-step variants)")
    ap.add_argument("--policy", type=Path, help="policy card whose network flies the trajectory figures")
    ap.add_argument("--out", type=Path, default=Path("docs/figures"))
    ap.add_argument("--offset", type=float, default=0.6, help="Fig. 13 start offset along +-x and +-y, metres")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    report: dict = {}
    previous = args.out / "reproduction.json"
    if previous.exists():  # what this run does not redo (the curves with --policy alone, or the flights without it)
        report = json.loads(previous.read_text())
    groups = {f"DDQN + dueling, {_n_step(args.ddqn)}": args.ddqn, f"DQN, {_n_step(args.dqn)}": args.dqn}
    for g in args.group:
        label, _, dirs = g.partition("=")
        if not dirs:
            raise SystemExit(f"--group {g!r}: expected LABEL=DIR[,DIR...]")
        groups[label] = [Path(d) for d in dirs.split(",")]
    groups = {k: v for k, v in groups.items() if v}
    if groups:
        report["groups"] = {k: [str(p) for p in v] for k, v in groups.items()}
        try:
            report["curves"] = plot_curves(groups, args.out)
        except ValueError as exc:  # a folder that is not a training run
            raise SystemExit(str(exc)) from None
    if args.policy:
        import dataclasses

        from mavland.evaluate import config_for_policy
        from mavland.landing_env import LandingEnv, LandingEnvConfig
        from mavland.policy_runtime import OnnxPolicy

        policy = OnnxPolicy(args.policy)
        spec = policy.card["observation"]
        base = config_for_policy(LandingEnvConfig.paper(), spec)
        noisy = dataclasses.replace(base, wind_gust_std_mps=0.15)
        env12 = LandingEnv(noisy)
        f12 = fly(policy, env12, [base.start_offset_ne_m] * 6, list(range(6)))
        plot_trajectories(f12, f"Fig. 12: six flights from the fixed start {base.start_offset_ne_m} m", args.out / "fig12_same_start.png")
        d = args.offset
        env13 = LandingEnv(base)
        f13 = fly(policy, env13, [(d, 0.0), (-d, 0.0), (0.0, d), (0.0, -d)], [100, 101, 102, 103])
        plot_trajectories(f13, "Fig. 13: four opposite starts", args.out / "fig13_opposite_starts.png")
        report["fig12"] = [{k: f[k] for k in ("outcome", "touchdown_error_m", "steps")} for f in f12]
        report["fig13"] = [{"start_ne_m": s, **{k: f[k] for k in ("outcome", "touchdown_error_m", "steps")}}
                           for s, f in zip([(d, 0), (-d, 0), (0, d), (0, -d)], f13)]
    (args.out / "reproduction.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
