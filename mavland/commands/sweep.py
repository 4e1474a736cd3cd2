"""`mavland sweep`: a training sweep (variants x grid x seeds) as Ray Tune trials; a table and seed-band curves.

    mavland sweep configs/sweeps/reproduction.toml --out-dir out/sweeps/reproduction
    mavland sweep configs/sweeps/reproduction.toml --ray auto          # on the cluster this node belongs to
    mavland sweep configs/sweeps/reproduction.toml --seeds 0 1 --set total_steps=3000 --heldout-episodes 20 --dry-run

Writes OUT/runs/<trial>/ (normal `mavland train` run directories), OUT/tune/ (Ray Tune's state),
OUT/sweep.json, OUT/sweep.md and OUT/figures/ (fig7_8_return.png, fig9_10_td_error.png); prints the
Markdown table, then one JSON line. Run it again on the same OUT to continue: finished trials are kept,
unfinished ones resume from their checkpoints. See docs/CLUSTER.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from mavkit.errors import ExitCode, one_line

HELP = "train a sweep (variants x grid x seeds, from a TOML) as Ray Tune trials; writes a table and seed-band curves"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mavkit.cli_args import add_out_dir, add_workers

    parser.add_argument("sweep", metavar="SWEEP.toml", help="sweep file: a path, or a shipped sweep's name (sweeps/pure_rl)")
    add_out_dir(parser, None, "output folder (default out/sweeps/<name>)")
    parser.add_argument("--ray", nargs="?", const="local", default="local", metavar="ADDRESS",
                        help="Ray to run on: local (default: a private local Ray), auto, HOST:6379 or ray://HOST:10001")
    add_workers(parser, None, "CPUs of the local Ray (default: this machine's); one trial per cpus_per_trial",
                old=("--num-cpus",))
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a train config key in every trial (after the sweep file's); repeatable")
    parser.add_argument("--seeds", type=int, nargs="+", default=None, help="replace the sweep file's seeds")
    parser.add_argument("--heldout-episodes", type=int, default=None, help="replace the sweep file's [heldout] episodes")
    parser.add_argument("--dry-run", action="store_true", help="print the trials as JSON and stop")


def _error(message: str) -> None:
    print(f"mavland sweep: error: {message}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from mavland.cluster import RayMissing, require_ray
    from mavland.resources import find
    from mavland.sweep import load_sweep, render_table, run_sweep

    args.sweep = str(find("configs", args.sweep))  # a path, or a shipped sweep's name (`sweeps/pure_rl`)
    if not os.path.isfile(args.sweep):
        _error(f"no such file: {args.sweep}")
        return ExitCode.USAGE
    if args.workers is not None and not 1 <= args.workers <= 4096:
        _error(f"--workers = {args.workers}: must be in 1..4096")
        return ExitCode.USAGE
    try:
        sweep = load_sweep(args.sweep, args.overrides, args.seeds, args.heldout_episodes)
    except (ValueError, OSError) as exc:
        _error(one_line(exc))
        return ExitCode.USAGE
    out = Path(args.out_dir) if args.out_dir else Path("out/sweeps") / sweep.name
    from mavkit.cli_args import output_dir_problem

    problem = output_dir_problem(out, "--out-dir")
    if problem:
        _error(problem)
        return ExitCode.USAGE
    if args.dry_run:
        print(json.dumps({"sweep": sweep.name, "out": str(out), "trials": [
            {"name": t.name, "seed": t.seed, "overrides": t.overrides} for t in sweep.trials]}, indent=1))
        return ExitCode.OK
    try:
        require_ray()
    except RayMissing as exc:
        _error(str(exc))
        return ExitCode.USAGE
    try:
        doc = run_sweep(sweep, out, address=args.ray, num_cpus=args.workers)
    except (OSError, ValueError, ImportError) as exc:
        _error(one_line(exc))
        return ExitCode.ERROR
    print(render_table(doc))
    print(json.dumps({"out": str(out), "trials": len(doc["trials"]), "failed_trials": doc["failed_trials"],
                      "wall_s": doc["wall_s"]}))
    return ExitCode.OK if doc["failed_trials"] == 0 else ExitCode.ERROR
