#!/usr/bin/env python
"""Benchmark LandingEnv throughput (1 thread); prints JSON with machine info.

    python -m tools.bench_env [--steps 4000] [--out bench_env.json]

Measures, per observation variant (84 px RGB, 84 px grey, 64 px grey) on the `randomized` preset
with uniform random actions: env steps/s including resets (random actions end episodes early, so
this is reset-heavy: the pessimistic case), plus the split into physics (one 10 Hz World step),
rendering (one frame) and reset (fresh World + 0.5 s hover settle). The load average is recorded
because other processes on a 2-vCPU machine skew these numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def machine_info() -> dict:
    """The harness's machine description plus what skews env timings (load, library versions)."""
    import cv2
    import gymnasium
    import jsbsim
    import numpy

    from mavland.benchmark import machine_info as base

    return {
        **base(),
        "loadavg_1m_5m_15m": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "numpy": numpy.__version__,
        "jsbsim": getattr(jsbsim, "__version__", "?"),
        "gymnasium": gymnasium.__version__,
        "cv2_threads": cv2.getNumThreads(),
    }


def bench_variant(name: str, cfg, steps: int, seed: int = 0) -> dict:
    import numpy as np

    from mavland.landing_env import LandingEnv

    env = LandingEnv(cfg)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    episodes = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(int(rng.integers(9)))
        if term or trunc:
            env.reset()
            episodes += 1
    dt = time.perf_counter() - t0
    # split: physics, render, reset
    env.reset(seed=seed + 1)
    w, r = env.world, env.renderer
    sp = env.setpoint(4)
    n = min(steps, 1000)
    t = time.perf_counter()
    for _ in range(n):
        s = w.step_control(sp)
    phys = (time.perf_counter() - t) / n
    t = time.perf_counter()
    for _ in range(n):
        r.render_rgb(s.pos_ned_m, s.quat_wxyz)
    rend = (time.perf_counter() - t) / n
    m = 50
    t = time.perf_counter()
    for i in range(m):
        env.reset(seed=i)
    rst = (time.perf_counter() - t) / m
    return {
        "variant": name,
        "obs_shape": list(env.observation_space.shape),
        "steps": steps,
        "episodes_ended": episodes,
        "mean_episode_steps": steps / max(episodes, 1),
        "env_steps_per_s": steps / dt,
        "physics_ms_per_step": phys * 1e3,
        "render_ms_per_frame": rend * 1e3,
        "reset_ms": rst * 1e3,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    import cv2

    cv2.setNumThreads(1)
    from mavland.landing_env import LandingEnvConfig

    variants = {
        "rgb84": LandingEnvConfig.randomized(),
        "gray84": LandingEnvConfig.randomized(grayscale=True),
        "gray64": LandingEnvConfig.randomized(grayscale=True, resolution_px=64),
    }
    info = machine_info()
    results = [bench_variant(k, v, args.steps) for k, v in variants.items()]
    # a full oracle episode is the typical training episode length (~260 steps, few resets)
    from mavland.evaluate import OracleController, run_episode
    from mavland.landing_env import LandingEnv

    env = LandingEnv(LandingEnvConfig.randomized())
    pol = OracleController(env)
    t = time.perf_counter()
    total = 0
    for i in range(10):
        total += run_episode(env, pol, seed=i)["steps"]
    oracle_sps = total / (time.perf_counter() - t)
    out = {
        "benchmark": "LandingEnv",
        "machine": info,
        "threads": 1,
        "results": results,
        "full_episode_steps_per_s_oracle_rgb84": oracle_sps,
        "loadavg_after": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
