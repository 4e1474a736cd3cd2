"""`mavland world-demo`: fly a scripted descent over the marker and save what the camera saw.

A newcomer's first look at the world: JSBSim physics, the PX4-like cascade and the
down-looking camera, without any learning. The script steers with the TRUE position (an
oracle), so this shows the world, not a controller.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from mavkit.errors import ConfigError, ExitCode
from mavland.task import START_ALTITUDE_M

HELP = "fly a scripted descent over the marker; write a PNG strip of camera frames and a top-view plot"
PROG = "mavland world-demo"
STOP_ALTITUDE_M = 0.35  # the scripted descent ends here (the strip needs at least one frame above it)
MAX_START_ALTITUDE_M = 50.0  # as LandingEnvConfig.start_altitude_m and the SITL's start position
MAX_FRAMES = 64  # the strip is 480 px wide per frame: 64 frames are a 30720 px PNG


def add_arguments(p: argparse.ArgumentParser) -> None:
    from mavkit.cli_args import add_out_dir

    add_out_dir(p, "out/world-demo", "output folder (default out/world-demo)")
    p.add_argument("--start", type=float, nargs=3, default=(0.6, -0.4, START_ALTITUDE_M), metavar=("N", "E", "ALT"),
                   help="start north/east offset from the marker and altitude, metres")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--texture", default="noise", help="ground texture: noise, grass, asphalt, checker, tiles, plain")
    p.add_argument("--frames", type=int, default=8, help=f"camera frames in the strip (1..{MAX_FRAMES})")


def _check_args(args: argparse.Namespace, ground_half_m: float) -> str | None:
    """What is wrong with the command line, or None."""
    n0, e0, alt0 = args.start
    if not all(math.isfinite(v) for v in args.start):
        return f"--start = {list(args.start)}: must be three finite numbers (north, east, altitude in m)"
    if not STOP_ALTITUDE_M < alt0 <= MAX_START_ALTITUDE_M:
        return (f"--start altitude = {alt0:g} m: must be in ({STOP_ALTITUDE_M:g}, {MAX_START_ALTITUDE_M:g}] m "
                f"(the descent stops at {STOP_ALTITUDE_M:g} m; 0 is the ground)")
    if abs(n0) > ground_half_m or abs(e0) > ground_half_m:
        return f"--start north/east = {n0:g}, {e0:g} m: must be within +-{ground_half_m:g} m (over the ground patch)"
    if not 1 <= args.frames <= MAX_FRAMES:
        return f"--frames = {args.frames}: must be in 1..{MAX_FRAMES}"
    if args.seed < 0:
        return f"--seed = {args.seed}: must be >= 0"
    from mavkit.cli_args import output_dir_problem

    args.out = Path(args.out_dir)
    return output_dir_problem(args.out, "--out-dir")


def run(args: argparse.Namespace) -> int:
    """Errors: one `mavland world-demo: error: ...` line; bad arguments / world values are `ExitCode.USAGE`."""
    from mavsim.world import WorldConfig

    cfg = WorldConfig()
    problem = _check_args(args, cfg.ground.size_m / 2)
    if problem is not None:
        print(f"{PROG}: error: {problem}", file=sys.stderr)
        return ExitCode.USAGE
    try:
        cfg = cfg.replace(ground=dataclasses.replace(cfg.ground, texture=args.texture, seed=args.seed))
    except ConfigError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    try:
        return _fly(args, cfg)
    except OSError as exc:  # the output folder or files cannot be written
        print(f"{PROG}: error: {exc.filename or args.out}: {exc.strerror or exc}", file=sys.stderr)
        return ExitCode.ERROR


def _fly(args: argparse.Namespace, cfg) -> int:
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mavsim.flight_controller import Frame, VelocitySetpoint
    from mavsim.world import World

    world = World(cfg, seed=args.seed)
    n0, e0, alt0 = args.start
    world.reset(seed=args.seed, pos_ned_m=np.array([n0, e0, -alt0]), airborne=True, settle_s=0.5)
    marker_ne = np.array(cfg.marker.centre_ne_m, dtype=float)
    full_cam = cfg.camera.with_resolution(640, 480)
    states, frames = [], []
    for _step in range(2000):
        s = world.state()
        if s.altitude_m <= STOP_ALTITUDE_M or s.on_ground:
            break
        err = marker_ne - s.pos_ned_m[:2]
        v = np.clip(0.6 * err, -0.3, 0.3)
        world.step_control(VelocitySetpoint(float(v[0]), float(v[1]), 0.25, Frame.NED, yaw_rad=0.0))
        states.append(world.state())
    if not states:  # started (after the settle) at or below the stop altitude: show where it is
        states.append(world.state())
    picks = np.linspace(0, len(states) - 1, args.frames).astype(int)
    for i in picks:
        s = states[i]
        small = world.render(state=s)
        big = world.render(camera=full_cam, state=s)
        small_up = cv2.resize(small, (480, 480), interpolation=cv2.INTER_NEAREST)
        tile = np.concatenate([big[:, 80:560], small_up], axis=0)
        cv2.putText(tile, f"t={s.time_s:4.1f}s alt={s.altitude_m:3.1f}m", (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 0, 0), 2)
        frames.append(tile)
    args.out.mkdir(parents=True, exist_ok=True)
    strip = np.concatenate(frames, axis=1)
    strip_path = args.out / "camera_strip.png"
    if not cv2.imwrite(str(strip_path), cv2.cvtColor(strip, cv2.COLOR_RGB2BGR)):
        raise OSError(0, "OpenCV could not write the PNG", str(strip_path))

    pos = np.array([s.pos_ned_m for s in states])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4.5))
    ax1.plot(pos[:, 1], pos[:, 0], "b-", label="trajectory")
    ax1.plot(pos[0, 1], pos[0, 0], "go", label="start")
    half = cfg.marker.size_m / 2
    ax1.add_patch(plt.Rectangle((marker_ne[1] - half, marker_ne[0] - half), 2 * half, 2 * half, fill=False, color="k", label="marker"))
    ax1.set_xlabel("east [m]")
    ax1.set_ylabel("north [m]")
    ax1.set_aspect("equal")
    ax1.legend()
    ax1.set_title("top view")
    t = np.array([s.time_s for s in states])
    ax2.plot(t, -pos[:, 2], label="altitude [m]")
    ax2.plot(t, [math.degrees(s.euler_rpy_rad[1]) for s in states], label="pitch [deg]")
    ax2.plot(t, [math.degrees(s.euler_rpy_rad[0]) for s in states], label="roll [deg]")
    ax2.set_xlabel("sim time [s]")
    ax2.legend()
    fig.tight_layout()
    plot_path = args.out / "trajectory.png"
    fig.savefig(plot_path, dpi=100)
    final = states[-1]
    summary = {
        "camera_strip": str(strip_path),
        "trajectory_plot": str(plot_path),
        "sim_time_s": round(final.time_s, 2),
        "final_altitude_m": round(final.altitude_m, 3),
        "final_offset_from_marker_m": round(float(np.linalg.norm(final.pos_ned_m[:2] - marker_ne)), 3),
        "marker_detected_full_res": _detect(world.render(camera=full_cam, state=states[len(states) // 2]), cfg),
    }
    print(json.dumps(summary, indent=2))
    return ExitCode.OK


def _detect(img_rgb: np.ndarray, cfg) -> list[int]:
    import cv2

    from mavsim.camera import aruco_dictionary

    det = cv2.aruco.ArucoDetector(aruco_dictionary(cfg.marker.dictionary), cv2.aruco.DetectorParameters())
    _, ids, _ = det.detectMarkers(cv2.cvtColor(img_rgb, cv2.COLOR_RGB2GRAY))
    return [] if ids is None else sorted(int(i) for i in ids.ravel())
