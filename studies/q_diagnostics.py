"""What a trained Q-network can tell apart: greedy rollouts of a checkpoint with per-step Q-gap, TD error,
actions and, for the episodes that lose the marker, where they lose it. JSON on stdout.

    python -m studies.q_diagnostics --checkpoint runs/R --episodes 60 --seed 19301 [--preset randomized]

Per step of the greedy episodes (reset seeds `mavland.evaluate.episode_seed(seed, i)`):
  gap       Q(s, best) - Q(s, second best): how much the network prefers its action
  spread    max Q - min Q over the 9 actions
  td        |r * reward_scale + gamma * max_a Q(s', a) - Q(s, a)| with 1-step bootstrap on the same
            network (0 bootstrap at a terminal): the noise level the action preferences must beat
            (the online net judges itself: a lower bound of the trainer's TD error against its target net)
Reported as medians / percentiles overall and by altitude band, plus the greedy-action histogram,
the outcome counts, and for `marker_lost` episodes the step, altitude and horizontal distance at the
loss. docs/TRAINING.md ("The 1-step collapse") reads these for a 1-step and a 10-step run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

BANDS_M = ((0.0, 0.53), (0.53, 1.0), (1.0, 2.0), (2.0, 10.0))
CROSSINGS_M = (2.0, 1.0, 0.53)  # horizontal distance to the marker when the descent first passes these heights


def _pct(x: list[float]) -> dict[str, float | None]:
    if not x:
        return {"n": 0, "median": None, "p10": None, "p90": None, "mean": None}
    a = np.asarray(x, dtype=np.float64)
    return {"n": int(a.size), "median": float(np.median(a)), "p10": float(np.percentile(a, 10)),
            "p90": float(np.percentile(a, 90)), "mean": float(a.mean())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True, help="checkpoint file or run directory (best.pt)")
    ap.add_argument("--episodes", type=int, default=60)
    ap.add_argument("--seed", type=int, required=True, help="mavland eval-style report seed (never a training seed)")
    ap.add_argument("--preset", default="randomized")
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import torch

    torch.set_num_threads(1)
    from mavland.agent import load_checkpoint_policy
    from mavland.evaluate import PolicySource, config_for_policy, episode_seed, policy_observation_spec
    from mavland.landing_env import LandingEnv, LandingEnvConfig
    from mavland.metrics import distance_when_passing

    pol = load_checkpoint_policy(args.checkpoint)
    cfg_train = pol.meta.get("config") or {}
    scale, gamma = float(cfg_train.get("reward_scale", 0.1)), float(cfg_train.get("gamma", 0.99))
    src = PolicySource("checkpoint", args.checkpoint)
    env_overrides = {k: v for k, v in (cfg_train.get("env") or {}).items()
                     if k in ("landing_bonus", "landing_bonus_radius_m", "shaping_weight", "shaping_gamma")}
    env = LandingEnv(config_for_policy(LandingEnvConfig.from_preset(args.preset, **env_overrides),
                                       policy_observation_spec(pol, src)))
    gaps, spreads, tds = [], [], []
    by_band: dict[str, dict[str, list[float]]] = {f"{lo:g}-{hi:g} m": {"gap": [], "td": []} for lo, hi in BANDS_M}
    hist = np.zeros(pol.n_actions, dtype=np.int64)
    outcomes: dict[str, int] = {}
    lost: list[dict[str, float]] = []
    at_height: dict[str, list[float]] = {f"{h:g} m": [] for h in CROSSINGS_M}
    speed_at_053: list[float] = []
    touchdowns: list[float] = []
    for i in range(args.episodes):
        obs, info = env.reset(seed=episode_seed(args.seed, i))
        q = pol.q_values(obs)
        passed: set[float] = set()
        alts: list[float] = []  # each state after a step: the descent's heights and distances to the marker
        dists: list[float] = []
        while True:
            a = int(np.argmax(q))
            hist[a] += 1
            srt = np.sort(q)
            z = float(info["altitude_m"])
            nxt, r, term, trunc, info = env.step(a)
            q_next = pol.q_values(nxt)
            boot = 0.0 if term else gamma * float(q_next.max())
            td = abs(float(r) * scale + boot - float(q[a]))
            gaps.append(float(srt[-1] - srt[-2]))
            spreads.append(float(srt[-1] - srt[0]))
            tds.append(td)
            for lo, hi in BANDS_M:
                if lo <= z < hi:
                    band = by_band[f"{lo:g}-{hi:g} m"]
                    band["gap"].append(gaps[-1])
                    band["td"].append(td)
            alts.append(float(info["altitude_m"]))
            dists.append(float(info["distance_m"]))
            if 0.53 not in passed and alts[-1] < 0.53:
                passed.add(0.53)
                speed_at_053.append(float(np.hypot(*info["vel_ned_mps"][:2])))
            q, obs = q_next, nxt
            if term or trunc:
                for h, d in distance_when_passing(alts, dists, CROSSINGS_M).items():
                    if d is not None:
                        at_height[f"{h:g} m"].append(d)
                if info.get("touchdown_error_m") is not None:
                    touchdowns.append(float(info["touchdown_error_m"]))
                out = str(info["outcome"])
                outcomes[out] = outcomes.get(out, 0) + 1
                if out == "marker_lost":
                    lost.append({"step": int(info["step"]), "altitude_m": float(info["altitude_m"]),
                                 "distance_m": float(info["distance_m"])})
                break
    report = {
        "checkpoint": str(pol.meta.get("checkpoint")),
        "n_step": cfg_train.get("n_step"), "gamma": gamma, "reward_scale": scale,
        "telemetry": list((cfg_train.get("env") or {}).get("telemetry", [])),
        "preset": args.preset, "episodes": args.episodes, "seed": args.seed,
        "outcomes": outcomes,
        "q_gap": _pct(gaps), "q_spread": _pct(spreads), "td_abs": _pct(tds),
        "gap_over_td_median": (float(np.median(gaps)) / max(float(np.median(tds)), 1e-12)) if tds else None,
        "by_altitude": {k: {"q_gap": _pct(v["gap"]), "td_abs": _pct(v["td"])} for k, v in by_band.items()},
        "distance_m_when_passing": {k: _pct(v) for k, v in at_height.items()},
        "horizontal_speed_mps_at_0.53m": _pct(speed_at_053),
        "touchdown_error_m": _pct(touchdowns),
        "greedy_action_histogram": hist.tolist(),
        "greedy_action_top_share": float(hist.max() / max(1, hist.sum())),
        "marker_lost": {"episodes": len(lost), "step": _pct([x["step"] for x in lost]),
                        "altitude_m": _pct([x["altitude_m"] for x in lost]),
                        "distance_m": _pct([x["distance_m"] for x in lost])},
        "command": "python -m studies.q_diagnostics " + " ".join(argv if argv is not None else sys.argv[1:]),
    }
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
