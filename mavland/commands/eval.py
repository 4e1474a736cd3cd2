"""`mavland eval`: seeded evaluation episodes of a policy card, checkpoint or controller; JSON on stdout."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from mavkit.errors import ExitCode, one_line

HELP = "evaluate a policy (card, checkpoint or named controller) over seeded episodes; prints JSON"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mavkit.cli_args import add_workers

    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--policy", metavar="CARD.json", help="policy card (ONNX, run with onnxruntime; no torch)")
    src.add_argument("--checkpoint", metavar="CKPT.pt", help="training checkpoint or run directory (needs torch)")
    src.add_argument("--controller", metavar="NAME", help="registered controller, e.g. oracle, random, descend")
    parser.add_argument("--preset", choices=("randomized", "paper"), default="randomized", help="start distribution")
    parser.add_argument("--episodes", type=int, default=200, help="number of episodes (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="run seed; episode i resets with a seed derived from (seed, i)")
    add_workers(parser, None,
                        help="parallel worker processes, default 1 (with --ray: Ray actors, default one per cluster CPU); "
                             "results do not depend on it")
    parser.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                        help="run the episodes as Ray tasks (`pip install -e \".[cluster]\"`): no value starts a local Ray, "
                             "ADDRESS (auto, HOST:6379, ray://HOST:10001) joins a cluster; same results (docs/CLUSTER.md)")
    parser.add_argument("--wind", action="store_true", help="randomized preset with wind (0..1 m/s + gusts)")
    parser.add_argument("--image-effects", action="store_true", help="randomized preset with sensor noise/exposure/blur")
    parser.add_argument("--episodes-detail", action="store_true", help="include per-episode records in the JSON")
    parser.add_argument("--output", metavar="FILE", help="also write the JSON here")
    parser.add_argument("--calibration", metavar="FILE.yaml",
                        help="fly through this camera instead of the policy's own: an OpenCV calibration (camera_matrix, "
                             "distortion_coefficients, image_width, image_height); each frame is rendered through it, "
                             "undistorted, cropped to the policy's FOV and resized, as `mavland fly --calibration` does "
                             "(docs/CAMERAS.md)")
    parser.add_argument("--plot", metavar="FILE.png", help="draw the touchdowns over the marker here, with the CEP50 and "
                        "CEP95 circles (mavland.landing_plots)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def _error(message: str) -> None:
    print(f"mavland eval: error: {message}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    from mavkit.cli_args import output_file_problem
    from mavland.controller_registry import CONTROLLERS
    from mavland.evaluate import PolicySource, evaluate
    from mavland.landing_env import LandingEnvConfig
    from mavland.metrics import MAX_EPISODES

    if not 1 <= args.episodes <= MAX_EPISODES:
        _error(f"--episodes = {args.episodes}: must be in 1..{MAX_EPISODES}")
        return ExitCode.USAGE
    from mavland.cluster import resolve_workers

    try:
        args.workers = resolve_workers(args.workers, args.ray)
    except ValueError as exc:
        _error(str(exc))
        return ExitCode.USAGE
    import os

    from mavland.resources import find

    if args.policy:
        args.policy = str(find("policies", args.policy))  # a path, or a shipped card's name (`ddqn_landing`)
    if args.checkpoint and not os.path.exists(args.checkpoint):  # a card is checked by its loader below
        _error(f"no such file: {args.checkpoint}")
        return ExitCode.USAGE
    problem = output_file_problem(args.output, "--output") or output_file_problem(args.plot, "--plot")  # now, not after
    if problem:
        _error(problem)
        return ExitCode.USAGE
    if args.policy:
        from mavland.policy_runtime import PolicyCardError, load_policy

        try:
            load_policy(args.policy)  # a corrupt or inconsistent card is bad input, found before any episode
        except PolicyCardError as exc:
            _error(one_line(exc))
            return ExitCode.USAGE
        source = PolicySource("policy", args.policy)
    elif args.checkpoint:
        source = PolicySource("checkpoint", args.checkpoint)
    else:
        if args.controller not in CONTROLLERS:
            _error(f"unknown controller {args.controller!r}; known: {', '.join(sorted(CONTROLLERS))}")
            return ExitCode.USAGE
        if CONTROLLERS[args.controller].sitl_only:  # the autopilot flies it: there is no in-process form
            _error(f"controller {args.controller!r} exists only through MAVLink: use `mavland fly --controller "
                   f"{args.controller}` or `mavland benchmark --via sitl`")
            return ExitCode.USAGE
        source = PolicySource("controller", args.controller)
    if args.preset == "randomized":
        cfg = LandingEnvConfig.randomized(wind=args.wind, image_effects=args.image_effects)
    else:
        if args.wind or args.image_effects:
            _error("--wind/--image-effects apply to the randomized preset only")
            return ExitCode.USAGE
        cfg = LandingEnvConfig.paper()
    if args.calibration:
        from mavkit.errors import ConfigError
        from mavsim.lens import camera_from_calibration

        try:
            cfg = cfg.replace(sensor_camera=camera_from_calibration(args.calibration, like=cfg.world.camera))
        except (ValueError, ConfigError) as exc:
            _error(f"--calibration: {one_line(exc)}")
            return ExitCode.USAGE
    try:
        result = evaluate(source, cfg, episodes=args.episodes, seed=args.seed, workers=args.workers,
                          progress=not args.no_progress, keep_episodes=args.episodes_detail or bool(args.plot),
                          ray=args.ray)
    except ImportError as exc:
        _error(f"cannot load the policy runtime ({exc}); "
               "policy cards need mavland.policy_runtime, checkpoints need torch + mavland.agent")
        return ExitCode.ERROR
    except (OSError, ValueError, KeyError) as exc:
        _error(one_line(exc))
        return ExitCode.ERROR
    result["preset_options"] = {"wind": bool(args.wind), "image_effects": bool(args.image_effects)}
    if args.calibration:
        result["sensor_camera"] = {"calibration": args.calibration, **dataclasses.asdict(cfg.sensor_camera)}
    if args.plot:
        from mavland.landing_plots import panel_for, plot_touchdown_scatter

        who = Path(args.policy or args.checkpoint or "").stem or args.controller
        plot_touchdown_scatter([panel_for(f"{who} · {args.preset}, seed {args.seed}", result["episodes_detail"])],
                               args.plot, columns=1)
        print(f"mavland eval: touchdowns drawn: {args.plot}", file=sys.stderr)
        if not args.episodes_detail:
            del result["episodes_detail"]
    text = json.dumps(result, indent=2)
    print(text)
    if args.output:
        try:
            with open(args.output, "w", encoding="utf-8") as fh:
                fh.write(text + "\n")
        except OSError as exc:
            _error(f"--output {args.output}: cannot write it ({exc.strerror or exc})")
            return ExitCode.ERROR
    return ExitCode.OK
