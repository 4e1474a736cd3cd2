"""What the robust card sees at a far start on the checker ground (PNG out): the policy's own 48 px grey frame
at the start of one episode on the noise ground and on the checker ground, same start, upscaled 6x.

    python -m studies.checker_far_start --seed 19320 --distance-min 1.1 --png docs/figures/checker_far_start.png \
        [--fly docs/results/robust/checker_far_start.json]

With --fly the card also flies that start on both grounds (JSON out: outcome, decisions, the horizontal distance
to the marker every 10 decisions and the greedy actions): where it goes when the ground is the only difference.

The start is the first episode of `randomized` (report-free: `--seed` is a development seed) whose start lies at
least --distance-min m from the marker; the checker's squares are 0.5 m, the marker's own side.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np

from mavland.evaluate import config_for_policy
from mavland.landing_env import LandingEnv, LandingEnvConfig
from mavland.policy_runtime import OnnxPolicy, sha256_file
from mavland.seeds import report_seed


def _config(card: OnnxPolicy, texture: str) -> LandingEnvConfig:
    base = config_for_policy(LandingEnvConfig.randomized(), card.observation_spec)
    world = dataclasses.replace(base.world, ground=dataclasses.replace(base.world.ground, texture=texture))
    return dataclasses.replace(base, world=world)


def frame(card: OnnxPolicy, texture: str, seed: int) -> tuple[np.ndarray, float]:
    env = LandingEnv(_config(card, texture))
    obs, info = env.reset(seed=seed)
    frames = obs["frames"] if isinstance(obs, dict) else obs
    env.close()
    return np.asarray(frames)[-1], float(math.hypot(*info["start_offset_ne_m"]))


def fly(card: OnnxPolicy, texture: str, seed: int) -> dict:
    env = LandingEnv(_config(card, texture))
    obs, info = env.reset(seed=seed)
    dist, actions = [float(info["distance_m"])], []
    while True:
        a = int(card.act(obs))
        actions.append(a)
        obs, _, terminated, truncated, info = env.step(a)
        if len(actions) % 10 == 0:
            dist.append(float(info["distance_m"]))
        if terminated or truncated:
            break
    env.close()
    return {"ground": texture, "outcome": str(info["outcome"].value), "decisions": len(actions),
            "final_altitude_m": float(info["altitude_m"]), "distance_every_10_m": dist, "actions": actions}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--card", default="policies/ddqn_robust.json")
    ap.add_argument("--seed", type=int, default=19320)
    ap.add_argument("--distance-min", type=float, default=1.1)
    ap.add_argument("--png", type=Path, required=True)
    ap.add_argument("--fly", type=Path, help="also fly the start on both grounds; JSON out")
    a = ap.parse_args(argv)
    card = OnnxPolicy(a.card)
    for i in range(200):
        s = report_seed(a.seed, i)
        img_noise, r = frame(card, "noise", s)
        if r >= a.distance_min:
            break
    else:
        print(f"checker_far_start: no start >= {a.distance_min} m in 200 episodes", file=sys.stderr)
        return 2
    img_checker, _ = frame(card, "checker", s)
    up = [cv2.resize(im, None, fx=6, fy=6, interpolation=cv2.INTER_NEAREST) for im in (img_noise, img_checker)]
    sep = np.full((up[0].shape[0], 12), 255, np.uint8)
    out = np.hstack([up[0], sep, up[1]])
    a.png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(a.png), out)
    print(f"episode {i} of seed {a.seed}: start {r:.2f} m from the marker; noise | checker -> {a.png}")
    if a.fly is not None:
        flights = [fly(card, g, s) for g in ("noise", "checker")]
        out = {"card": a.card, "onnx_sha256": sha256_file(card.onnx_path), "seed": a.seed, "episode": i,
               "episode_seed": s, "start_distance_m": r, "flights": flights}
        a.fly.parent.mkdir(parents=True, exist_ok=True)
        a.fly.write_text(json.dumps(out, indent=1) + "\n")
        print("; ".join(f"{f['ground']}: {f['outcome']} after {f['decisions']} decisions" for f in flights) + f" -> {a.fly}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
