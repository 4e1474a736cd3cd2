"""Benchmark the shared world: physics steps/s, renders/s, control steps/s. Prints JSON.

    .venv/bin/python -m tools.bench_world [--repeats 7]

A control step is one 10 Hz decision period: 5 controller updates (50 Hz cascade), 20 JSBSim
physics steps (200 Hz) and one 84x84 RGB render, i.e. what the training env pays per step.
Figures are medians over repeats measured in one run (the machine is noisy).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import cv2
import numpy as np

from mavsim.flight_controller import VelocitySetpoint
from mavsim.world import World, WorldConfig


def machine() -> dict:
    from mavland.benchmark import machine_info

    return {**machine_info(), "cv2_threads": cv2.getNumThreads()}


def rate(fn, n: int, repeats: int) -> float:
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn(n)
        out.append(n / (time.perf_counter() - t))
    return statistics.median(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    world = World(WorldConfig(), seed=0)
    world.reset(seed=0, pos_ned_m=np.array([0.3, -0.2, -2.8]), airborne=True, settle_s=0.5)
    fdm = world.fdm

    def physics(n: int) -> None:
        fdm.step(n)

    def controller(n: int) -> None:
        for _ in range(n):
            world.controller_step()

    r84 = world.renderer()
    r640 = world.renderer(world.config.camera.with_resolution(640, 480))
    s = world.state()

    def render84(n: int) -> None:
        for _ in range(n):
            r84.render(s.pos_ned_m, s.quat_wxyz)

    def render640(n: int) -> None:
        for _ in range(n):
            r640.render(s.pos_ned_m, s.quat_wxyz)

    sp = VelocitySetpoint(0.0, 0.0, 0.0)

    def control(n: int) -> None:
        for _i in range(n):
            st = world.step_control(sp)
            r84.render(st.pos_ned_m, st.quat_wxyz)

    def control_no_render(n: int) -> None:
        for _ in range(n):
            world.step_control(sp)

    result = {
        "benchmark": "world",
        "machine": machine(),
        "physics_rate_hz": world.config.physics_rate_hz,
        "controller_rate_hz": world.config.controller.rate_hz,
        "control_rate_hz": world.config.control_rate_hz,
        "repeats": args.repeats,
        "physics_steps_per_s": round(rate(physics, 20000, args.repeats)),
        "controller_steps_per_s": round(rate(controller, 2000, args.repeats)),
        "renders_per_s_84x84_rgb": round(rate(render84, 3000, args.repeats)),
        "renders_per_s_640x480_rgb": round(rate(render640, 300, args.repeats)),
        "control_steps_per_s_no_render": round(rate(control_no_render, 1000, args.repeats)),
        "control_steps_per_s": round(rate(control, 1000, args.repeats)),
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
