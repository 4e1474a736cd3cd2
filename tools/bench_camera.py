"""Benchmark the camera renderer on one core; prints JSON.

Usage: python -m tools.bench_camera [--frames N] [--repeats R]
Poses follow a landing descent (5 m -> 0.55 m, small tilts and lateral offsets) so the rate
mixes the one-warp (baked) and two-warp (marker layer) paths as training does.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import cv2
import numpy as np

from mavsim.camera import CameraConfig, GroundConfig, MarkerConfig
from mavsim.render import CameraRenderer, Scene


def _poses(n: int, alt_lo: float, alt_hi: float, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for alt in np.linspace(alt_hi, alt_lo, n):
        roll, pitch, yaw = rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(-np.pi, np.pi)
        cr, sr, cp, sp, cy, sy = (np.cos(roll / 2), np.sin(roll / 2), np.cos(pitch / 2), np.sin(pitch / 2),
                                  np.cos(yaw / 2), np.sin(yaw / 2))
        q = np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                      cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])
        ne = rng.uniform(-0.15, 0.15, 2) * alt
        out.append((np.array([ne[0], ne[1], -alt]), q))
    return out


def _rate(fn, poses, repeats: int) -> float:
    rates = []
    for _ in range(repeats):
        t = time.perf_counter()
        for p, q in poses:
            fn(p, q)
        rates.append(len(poses) / (time.perf_counter() - t))
    return statistics.median(rates)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    scene = Scene(MarkerConfig(), GroundConfig())
    build_s = time.perf_counter() - t0
    small = CameraRenderer(CameraConfig(), scene)
    full = CameraRenderer(CameraConfig().with_resolution(640, 480), scene)
    descent = _poses(args.frames, 0.55, 5.0)
    high = _poses(args.frames, 1.5, 5.0)
    low = _poses(args.frames, 0.55, 1.2)
    buf_rgb, buf_gray = np.empty((84, 84, 3), np.uint8), np.empty((84, 84), np.uint8)
    res = {
        "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(), "python": platform.python_version(),
                    "cv2": cv2.__version__, "numpy": np.__version__, "cv2_threads": cv2.getNumThreads()},
        "scene_build_s": round(build_s, 3),
        "renders_per_s": {
            "84x84_rgb_descent_5m_to_0.55m": round(_rate(lambda p, q: small.render(p, q, out=buf_rgb), descent, args.repeats)),
            "84x84_rgb_1.5m_to_5m": round(_rate(lambda p, q: small.render(p, q, out=buf_rgb), high, args.repeats)),
            "84x84_rgb_0.55m_to_1.2m": round(_rate(lambda p, q: small.render(p, q, out=buf_rgb), low, args.repeats)),
            "84x84_gray_descent_5m_to_0.55m": round(_rate(lambda p, q: small.render_gray(p, q, out=buf_gray), descent, args.repeats)),
            "640x480_rgb_descent_5m_to_0.55m": round(_rate(full.render, descent[:: max(1, args.frames // 300)], args.repeats)),
        },
    }
    res["us_per_render"] = {k: round(1e6 / v, 1) for k, v in res["renders_per_s"].items()}
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
