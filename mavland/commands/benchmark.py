"""`mavland benchmark`: controllers x suites x seeded episodes -> per-cell JSON, summary, table, PNGs.

    mavland benchmark --controllers aruco-pbvs aruco-pbvs-quantised ddqn=policy:policies/ddqn_landing.json \\
        --suites paper randomized wind image latency marker --episodes 40 --workers 2 --out-dir out/benchmark
    mavland benchmark --via sitl --controllers ddqn=policy:policies/ddqn_landing.json aruco-pbvs \\
        --suites paper wind --episodes 4

`--via sitl` flies each episode through `python -m sitl` + the companion (policy cards, and the
companion's controllers `aruco-pbvs` / `aruco-pbvs-quantised`; other registered controllers, e.g.
`oracle`, are in-process only), the same episodes as in-process, cells `<label>@sitl__<suite>`. By
default in lockstep (the result does not depend on the machine's load), `--workers` SITL +
companion pairs at once; `--lockstep off` paces the SITL at `--speed` (default 3) instead.

Cells accumulate in OUT/cells, so a late policy can be added with a second run on the same OUT;
`--report-only` re-renders summary.json, results.md and the PNGs from the cells already there.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mavkit.errors import ExitCode, one_line

HELP = "benchmark controllers/policies over condition suites; writes per-cell JSON, a summary, a Markdown table and PNGs"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mavkit.cli_args import add_lockstep, add_out_dir, add_speed, add_workers

    parser.add_argument("--controllers", nargs="+", default=["aruco-pbvs", "aruco-pbvs-quantised"], metavar="SPEC",
                        help="registered controller names, policy:CARD (a shipped card's name or a .json path) or "
                             "checkpoint:CKPT.pt, optionally LABEL=SPEC "
                             "(default: both baselines)")
    parser.add_argument("--suites", nargs="+", default=None, metavar="SUITE",
                        help="suite names (suites/NAME.toml) or .toml paths (default: every suite in suites/)")
    parser.add_argument("--episodes", type=int, default=None,
                        help="episodes per cell (default: each suite's own count); episode i is the same for every controller")
    add_workers(parser, None,
                        help="parallel worker processes, default 1 (with --ray: Ray actors, default one per cluster CPU); "
                             "results do not depend on it")
    parser.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                        help="run the episodes as Ray tasks (`pip install -e \".[cluster]\"`): no value starts a local Ray, "
                             "ADDRESS (auto, HOST:6379, ray://HOST:10001) joins a cluster; same results (docs/CLUSTER.md)")
    add_out_dir(parser, "out/benchmark", "output folder (cells accumulate; default out/benchmark)")
    parser.add_argument("--via", choices=("inprocess", "sitl"), default="inprocess",
                        help="inprocess: LandingEnv in this process; sitl: through the MAVLink SITL + companion")
    add_speed(parser, None, "--via sitl: the SITL's speed (sim s per wall s); in lockstep a cap, default 0 = none; "
              "with --lockstep off the pace, default 3", old=("--sitl-speed",))
    add_lockstep(parser, "on", help="--via sitl: on (default): the SITL in lockstep with the companion, the result does not "
                 "depend on the machine's load; off: the SITL runs at --speed in wall time and the result depends on how "
                 "fast the machine keeps up (what a real vehicle's timing looks like)", old_off=("--sitl-realtime",))
    parser.add_argument("--flight-logs", choices=("on", "off"), default="off",
                        help="--via sitl: on = keep each episode's .tlog (the companion's MAVLink) and .ulg (the SITL's "
                             "ULog) under OUT/sitl/<controller>/ (about 0.7 MB per episode); default off")
    parser.add_argument("--report-only", action="store_true", help="only re-render the summary/table/PNGs from OUT/cells")
    parser.add_argument("--no-progress", action="store_true")


# --via sitl --sitl-realtime pacing: 0 < speed <= 20. The companion decides at 10 Hz of sim time from
# frames it renders, in wall time: "as fast as possible" (0, ~150x) leaves it 1500 decisions per wall
# second, so the offboard-loss failsafe, not the controller, would fly; at 20x it already needs
# 200 per wall second. Beyond that a cell measures the machine, not the controller. In lockstep the
# speed is only a cap (0 = none, up to 1000x).
MAX_SITL_SPEED = 20.0
MAX_LOCKSTEP_SPEED = 1000.0


def _error(message: str) -> None:
    print(f"mavland benchmark: error: {message}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    import math

    from mavkit.cli_args import output_dir_problem
    from mavland.benchmark import parse_controller, write_reports
    from mavland.metrics import MAX_EPISODES
    from mavland.suites import SuiteError, list_suites, load_suite

    out = Path(args.out_dir)
    realtime = args.lockstep == "off"
    if args.report_only:
        if not (out / "cells").is_dir():
            _error(f"no cells in {out}/cells")
            return ExitCode.USAGE
        try:
            summary = write_reports(out)
        except (OSError, ValueError) as exc:  # a truncated or foreign cell file: named, one line
            _error(one_line(exc))
            return ExitCode.USAGE
        print(json.dumps({"out": str(out), "cells": len(summary["cells"])}))
        return ExitCode.OK
    problem = output_dir_problem(out, "--out-dir")
    if problem:
        _error(problem)
        return ExitCode.USAGE
    if args.episodes is not None and not 1 <= args.episodes <= MAX_EPISODES:
        _error(f"--episodes = {args.episodes}: must be in 1..{MAX_EPISODES}")
        return ExitCode.USAGE
    from mavland.cluster import resolve_workers

    if args.ray is not None and args.via != "inprocess":
        _error("--ray runs in-process episodes only; --via sitl runs on this machine (--workers SITL + companion pairs)")
        return ExitCode.USAGE
    if args.flight_logs == "on" and args.via != "sitl":
        _error("--flight-logs on: the .tlog and .ulg come from SITL flights; add --via sitl")
        return ExitCode.USAGE
    try:
        args.workers = resolve_workers(args.workers, args.ray)
    except ValueError as exc:
        _error(str(exc))
        return ExitCode.USAGE
    if args.speed is not None and realtime and not (math.isfinite(args.speed) and 0 < args.speed <= MAX_SITL_SPEED):
        _error(f"--speed = {args.speed:g} with --lockstep off: must be in (0, {MAX_SITL_SPEED:g}] (sim seconds per wall second)")
        return ExitCode.USAGE
    if args.speed is not None and not realtime and not (math.isfinite(args.speed) and 0 <= args.speed <= MAX_LOCKSTEP_SPEED):
        _error(f"--speed = {args.speed:g} in lockstep: must be in [0, {MAX_LOCKSTEP_SPEED:g}] (a cap; 0 = none)")
        return ExitCode.USAGE
    try:
        specs = [parse_controller(c) for c in args.controllers]
        suites = [load_suite(s) for s in (args.suites or list_suites())]
        from mavland.policy_runtime import load_policy

        for s in specs:
            if s.kind == "policy":
                load_policy(s.ref)  # a corrupt card is bad input, found before any episode (PolicyCardError)
    except (SuiteError, ValueError) as exc:
        _error(one_line(exc))
        return ExitCode.USAGE
    from mavland.controller_registry import CONTROLLERS

    only = [s.label for s in specs if s.kind == "controller" and CONTROLLERS[s.ref].sitl_only]
    if only and args.via != "sitl":  # the same refusal (and exit code) as `mavland eval`
        _error(f"controller {only[0]!r} exists only through MAVLink (the autopilot flies it): use --via sitl")
        return ExitCode.USAGE
    return _run(args, specs, suites, out, realtime)


def _run(args: argparse.Namespace, specs: list, suites: list, out: Path, realtime: bool) -> int:
    """The checked run: the episodes, the reports, and one line for a stop (a signal) or a failure."""
    from mavland.benchmark import run_benchmark
    from sitl.process import SitlStartError

    bar = None
    progress = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=None, desc="benchmark", unit="ep", dynamic_ncols=True, file=sys.stderr)

        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(1)

    import signal

    from mavland.benchmark.via_sitl import BenchmarkStopped

    def stop(signum: int, _frame: object) -> None:  # between flights (a flight handles signals itself, safely)
        raise BenchmarkStopped(signal.Signals(signum).name, "between episodes")

    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, stop)
    try:
        summary = run_benchmark(specs, suites, out, episodes=args.episodes, workers=args.workers,
                                via=args.via, progress=progress, sitl_speed=args.speed,
                                sitl_lockstep=not realtime, ray=args.ray, flight_logs=args.flight_logs == "on")
    except (OSError, ValueError, KeyError, ImportError, SitlStartError) as exc:
        _error(one_line(exc))
        return ExitCode.ERROR
    except KeyboardInterrupt as exc:  # Ctrl-C, or a signal a via-SITL flight caught (it made its vehicle safe first)
        sig = getattr(exc, "signal_name", "SIGINT")
        kept = (f"; the episodes finished are kept under {out / 'sitl'}: the same command continues from them"
                if args.via == "sitl" else "; in-process cells are written at the end: nothing was written")
        _error(f"stopped by {sig}{f' ({exc})' if str(exc) else ''}{kept}")
        return {"SIGTERM": ExitCode.TERMINATED, "SIGHUP": ExitCode.HANGUP}.get(sig, ExitCode.INTERRUPTED)
    finally:
        if bar is not None:
            bar.close()
    print((out / "results.md").read_text(encoding="utf-8"))
    print(json.dumps({"out": str(out), "cells": len(summary["cells"]), "last_run": summary["last_run"]}))
    return ExitCode.OK
