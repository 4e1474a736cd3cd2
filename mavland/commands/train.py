"""`mavland train`: train the paper's Double + Dueling DQN (or the DQN baseline / ablations)."""

from __future__ import annotations

import argparse
import json
import sys

from mavkit.errors import ExitCode

HELP = "train a DDQN / DQN landing policy (config TOML + --set overrides, TensorBoard, checkpoints, --resume)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="TOML config (e.g. configs/ddqn.toml); defaults if omitted")
    parser.add_argument("--recipe", default=None, help="a recipe TOML (recipes/<card>.toml): every stage in order, each "
                        "from the one before, then the card's export and report into RUN_DIR/card/ (docs/TRAINING.md)")
    parser.add_argument("--max-minutes", type=float, default=None, metavar="M",
                        help="with --recipe: cap the whole recipe, export included (default: the recipe's max_minutes)")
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
    from mavkit.cli_args import output_dir_problem

    problem = (f"--run-dir {args.run_dir}: no such run to resume" if args.resume and not os.path.isdir(args.run_dir)
               else output_dir_problem(args.run_dir, "--run-dir"))
    if problem:
        print(f"mavland train: error: {problem}", file=sys.stderr)
        return ExitCode.USAGE
    if args.recipe is not None or (args.resume and _is_recipe_run(args.run_dir)):
        return _run_recipe(args, overrides)
    if args.max_minutes is not None:
        print("mavland train: error: --max-minutes caps a recipe; a single config takes --set max_train_minutes=M",
              file=sys.stderr)
        return ExitCode.USAGE
    try:
        from mavland import STARTED_PERF_S

        result = main_train(args.config, overrides, args.run_dir, args.seed, args.resume, progress=not args.no_progress,
                            started_s=STARTED_PERF_S)  # max_train_minutes caps the whole command
    except (ValueError, FileNotFoundError, FileExistsError) as exc:
        print(f"mavland train: error: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    except KeyboardInterrupt:
        return _interrupted(args.run_dir)
    print(json.dumps({k: result[k] for k in ("run_dir", "algorithm", "seed", "global_step", "train_wall_s",
                                              "best_checkpoint", "stopped_early")} | {"eval": result["eval"]}, indent=2))
    return ExitCode.OK


def _is_recipe_run(run_dir: str) -> bool:
    from pathlib import Path

    from mavland.recipe import RECIPE_STATE

    return (Path(run_dir) / RECIPE_STATE).exists()


def _run_recipe(args: argparse.Namespace, overrides: list[str]) -> int:
    from mavland import STARTED_PERF_S
    from mavland.recipe import run_recipe

    if args.config is not None:
        print("mavland train: error: --config and --recipe: give one (a recipe names each stage's config)", file=sys.stderr)
        return ExitCode.USAGE
    try:
        state = run_recipe(args.recipe, args.run_dir, seed=args.seed, resume=args.resume, max_minutes=args.max_minutes,
                           overrides=overrides, progress=not args.no_progress, started_s=STARTED_PERF_S)
    except (ValueError, FileNotFoundError, FileExistsError) as exc:
        print(f"mavland train: error: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    except KeyboardInterrupt:
        return _interrupted(args.run_dir)
    print(json.dumps({k: state[k] for k in ("recipe", "seed", "wall_s", "card")}
                     | {"stages": [{k: s.get(k) for k in ("name", "global_step", "train_wall_s", "steps_per_s", "selection")}
                                   for s in state["stages"]]}, indent=2))
    return ExitCode.OK


def _interrupted(run_dir: str) -> int:
    """Ctrl-C: the last checkpoint (and a recipe's finished stages) stay; one line says how to continue."""
    print(f"mavland train: interrupted; the last checkpoint is kept: mavland train --run-dir {run_dir} --resume",
          file=sys.stderr)
    return ExitCode.INTERRUPTED
