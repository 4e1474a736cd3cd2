"""`mavland export`: a training checkpoint -> ONNX (opset 17, uint8 in, Q-values out) + policy card JSON."""

from __future__ import annotations

import argparse
import json
import sys

from mavkit.errors import ExitCode, one_line
from mavland.seeds import CARD_REPORT_EPISODES, CARD_REPORT_SEED

HELP = "export a checkpoint to ONNX + a policy card (evaluates the exported policy and records it in the card)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, help="checkpoint (.pt) or run directory (uses best.pt)")
    from mavkit.cli_args import add_workers, deprecated

    parser.add_argument("--output", metavar="CARD.json", help="the card to write, e.g. policies/my_card.json (its .onnx "
                        "beside it); required")
    deprecated(parser, "--out", "--output", "output", metavar="STEM")
    parser.add_argument("--eval-episodes", type=int, default=CARD_REPORT_EPISODES,
                        help=f"report-range episodes per preset for the card (default {CARD_REPORT_EPISODES}; 0: skip)")
    parser.add_argument("--eval-seed", type=int, default=CARD_REPORT_SEED,
                        help=f"report seed T (episodes mavland.evaluate.episode_seed(T, i); default {CARD_REPORT_SEED}, mavland.seeds)")
    parser.add_argument("--presets", default="randomized,paper", help="comma-separated presets to evaluate")
    add_workers(parser, 1, "eval worker processes")
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mavkit.cli_args import output_file_problem
    from mavland.export import export_policy

    if not args.output:
        print("mavland export: error: --output CARD.json is required", file=sys.stderr)
        return ExitCode.USAGE
    stem = str(Path(args.output).with_suffix("")) if args.output.endswith(".json") else args.output
    problem = output_file_problem(stem + ".json", "--output")
    if problem:
        print(f"mavland export: error: {problem}", file=sys.stderr)
        return ExitCode.USAGE
    ck = Path(args.checkpoint)
    if ck.is_dir():
        ck = ck / "best.pt"
    if not ck.exists():
        print(f"mavland export: error: {ck} not found", file=sys.stderr)
        return ExitCode.USAGE
    from mavland.metrics import MAX_EPISODES
    from mavland.workers import max_workers

    if not 0 <= args.eval_episodes <= MAX_EPISODES:
        print(f"mavland export: error: --eval-episodes = {args.eval_episodes}: must be in 0..{MAX_EPISODES} (0: skip)",
              file=sys.stderr)
        return ExitCode.USAGE
    if not 1 <= args.workers <= max_workers():
        print(f"mavland export: error: --workers = {args.workers}: must be in 1..{max_workers()} (4 per CPU)", file=sys.stderr)
        return ExitCode.USAGE
    if ck.is_dir():
        print(f"mavland export: error: {ck} is a directory, not a checkpoint file", file=sys.stderr)
        return ExitCode.USAGE
    try:
        card = export_policy(ck, stem, eval_episodes=args.eval_episodes, eval_seed=args.eval_seed,
                             eval_presets=tuple(p for p in args.presets.split(",") if p), workers=args.workers,
                             progress=not args.no_progress)
    except ValueError as exc:
        print(f"mavland export: error: {one_line(exc)}", file=sys.stderr)
        return ExitCode.USAGE
    except OSError as exc:  # the output cannot be written (a read error of the checkpoint is a ValueError above)
        print(f"mavland export: error: {exc.filename or args.output}: {exc.strerror or exc}", file=sys.stderr)
        return ExitCode.ERROR
    summary = {p: {k: e.get(k) for k in ("success_rate", "episodes", "seed") if k in e} for p, e in card["eval"].items()}
    print(json.dumps({"card": stem + ".json", "onnx": card["onnx"]["file"],
                      "sha256": card["onnx"]["sha256"], "bytes": card["onnx"]["bytes"], "eval": summary}, indent=2))
    return ExitCode.OK
