"""`mavland eval`: seeded evaluation episodes of a policy card, checkpoint or controller; JSON on stdout."""

from __future__ import annotations

import argparse
import json
import sys

from sitl.errors import ExitCode

HELP = "evaluate a policy (card, checkpoint or named controller) over seeded episodes; prints JSON"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--policy", metavar="CARD.json", help="policy card (ONNX, run with onnxruntime; no torch)")
    src.add_argument("--checkpoint", metavar="CKPT.pt", help="training checkpoint or run directory (needs torch)")
    src.add_argument("--controller", metavar="NAME", help="registered controller, e.g. oracle, random, descend")
    parser.add_argument("--preset", choices=("randomized", "paper"), default="randomized", help="start distribution")
    parser.add_argument("--episodes", type=int, default=200, help="number of episodes (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="run seed; episode i resets with a seed derived from (seed, i)")
    parser.add_argument("--workers", type=int, default=1, help="parallel worker processes (results do not depend on it)")
    parser.add_argument("--wind", action="store_true", help="randomized preset with wind (0..1 m/s + gusts)")
    parser.add_argument("--image-effects", action="store_true", help="randomized preset with sensor noise/exposure/blur")
    parser.add_argument("--episodes-detail", action="store_true", help="include per-episode records in the JSON")
    parser.add_argument("--output", metavar="FILE", help="also write the JSON here")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def run(args: argparse.Namespace) -> int:
    from mavland.controller_registry import CONTROLLERS
    from mavland.evaluate import PolicySource, evaluate
    from mavland.landing_env import LandingEnvConfig

    if args.episodes < 1:
        print("mavland eval: --episodes must be >= 1", file=sys.stderr)
        return ExitCode.USAGE
    if args.workers < 1:
        print("mavland eval: --workers must be >= 1", file=sys.stderr)
        return ExitCode.USAGE
    import os

    path = args.policy or args.checkpoint
    if path and not os.path.exists(path):
        print(f"mavland eval: no such file: {path}", file=sys.stderr)
        return ExitCode.USAGE
    if args.policy:
        source = PolicySource("policy", args.policy)
    elif args.checkpoint:
        source = PolicySource("checkpoint", args.checkpoint)
    else:
        if args.controller not in CONTROLLERS:
            print(f"mavland eval: unknown controller {args.controller!r}; known: {', '.join(sorted(CONTROLLERS))}",
                  file=sys.stderr)
            return ExitCode.USAGE
        source = PolicySource("controller", args.controller)
    if args.preset == "randomized":
        cfg = LandingEnvConfig.randomized(wind=args.wind, image_effects=args.image_effects)
    else:
        if args.wind or args.image_effects:
            print("mavland eval: --wind/--image-effects apply to the randomized preset only", file=sys.stderr)
            return ExitCode.USAGE
        cfg = LandingEnvConfig.paper()
    try:
        result = evaluate(source, cfg, episodes=args.episodes, seed=args.seed, workers=args.workers,
                          progress=not args.no_progress, keep_episodes=args.episodes_detail)
    except ImportError as exc:
        print(f"mavland eval: cannot load the policy runtime ({exc}); "
              "policy cards need mavland.policy_runtime, checkpoints need torch + mavland.agent", file=sys.stderr)
        return ExitCode.ERROR
    except (OSError, ValueError, KeyError) as exc:
        print(f"mavland eval: {exc}", file=sys.stderr)
        return ExitCode.ERROR
    result["preset_options"] = {"wind": bool(args.wind), "image_effects": bool(args.image_effects)}
    text = json.dumps(result, indent=2)
    print(text)
    if args.output:
        with open(args.output, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
    return ExitCode.OK
