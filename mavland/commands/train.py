"""`mavland train`: train the paper's Double + Dueling DQN (or the DQN baseline / ablations)."""

from __future__ import annotations

import argparse
import json
import sys

from mavsim.errors import ExitCode

HELP = "train a DDQN / DQN landing policy (config TOML + --set overrides, TensorBoard, checkpoints, --resume)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="TOML config (e.g. configs/ddqn.toml); defaults if omitted")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key (TOML literal; env.* for the [env] table); repeatable")
    parser.add_argument("--run-dir", required=True, help="run directory (config, checkpoints, TensorBoard, eval.json)")
    parser.add_argument("--seed", type=int, default=None, help="seed (overrides the config's seed)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its last checkpoint")
    parser.add_argument("--double", dest="double", action=argparse.BooleanOptionalAction, default=None,
                        help="Double-DQN target (paper's improved DQN); --no-double = max over the target net (DQN)")
    parser.add_argument("--dueling", dest="dueling", action=argparse.BooleanOptionalAction, default=None,
                        help="dueling V/A head; --no-dueling = one fully connected stream (DQN)")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")


def run(args: argparse.Namespace) -> int:
    import os

    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from mavland.train import main_train

    overrides = list(args.overrides)
    for flag in ("double", "dueling"):
        v = getattr(args, flag)
        if v is not None:
            overrides.append(f"{flag}={'true' if v else 'false'}")
    try:
        from mavland import STARTED_PERF_S

        result = main_train(args.config, overrides, args.run_dir, args.seed, args.resume, progress=not args.no_progress,
                            started_s=STARTED_PERF_S)  # max_train_minutes caps the whole command
    except (ValueError, FileNotFoundError, FileExistsError) as exc:
        print(f"mavland train: error: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    print(json.dumps({k: result[k] for k in ("run_dir", "algorithm", "seed", "global_step", "train_wall_s",
                                              "best_checkpoint", "stopped_early")} | {"eval": result["eval"]}, indent=2))
    return ExitCode.OK
