"""`mavland demo`: the README main job. Start the SITL, fly the shipped policy with `mavland fly`
(separate processes, real MAVLink over UDP), land, write a .rrd, print the touchdown error.

Both processes read the same world file (`mavland/companion/demo_world.toml` by default), so the
marker the SITL flies over is the marker the sim camera renders.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import subprocess
import sys
from pathlib import Path

from mavkit.errors import ExitCode
from mavproto.ports import companion_url, px4_ports
from sitl.process import SitlStartError, die_with_parent, start_sitl, stop_process

HELP = "start the SITL, fly the shipped landing policy through MAVLink, write a rerun recording"

DEMO_WORLD = Path(__file__).resolve().parents[1] / "companion" / "demo_world.toml"


DEFAULT_OUT_DIR = "out/demo"
RECORDING = "run.rrd"  # in --out-dir, beside run.result.json, run.sitl.log, run.tlog and run.ulg


def add_arguments(p: argparse.ArgumentParser) -> None:
    from mavkit.cli_args import add_lockstep, add_out_dir, add_speed, add_world, deprecated

    p.add_argument("--policy", help="policy card: a shipped card's name or a .json path (default: ddqn_landing)")
    add_world(p, str(DEMO_WORLD), "world + SITL TOML shared by the SITL and the sim camera")
    add_speed(p, 3.0, "SITL speed cap in lockstep, or its pace with --lockstep off (sim seconds per wall second, default 3)")
    p.add_argument("--instance", type=int, default=0, help="SITL instance (ports +N)")
    add_out_dir(p, DEFAULT_OUT_DIR, f"folder for the recording ({RECORDING}), the flight result, the SITL's log and "
                f"the flight logs (default {DEFAULT_OUT_DIR})", old=())
    p.add_argument("--flight-logs", choices=("on", "off"), default="on",
                   help="on (default): also write run.tlog (the companion's MAVLink traffic, `mavland fly --tlog`) and "
                        "run.ulg (the SITL's ULog, `mavland sitl --ulog`) for QGroundControl, Flight Review, PlotJuggler")
    deprecated(p, "--out", "--out-dir", "out_file", metavar="FILE.rrd")
    add_lockstep(p, "on", help="on (default): the SITL in lockstep with the companion (--speed is a cap, 0 = none): the "
                 "same flight and touchdown on every run and any machine load (docs/SITL.md, 'Lockstep'); off: the SITL "
                 "paced in real time at --speed, as a real vehicle flies", old_off=("--no-lockstep",))


_SIGNAL_EXIT = {signal.SIGINT: ExitCode.INTERRUPTED, signal.SIGTERM: ExitCode.TERMINATED, signal.SIGHUP: ExitCode.HANGUP}


@contextlib.contextmanager
def _forward_signals(got: list[int]):
    """SIGINT / SIGTERM / SIGHUP are recorded in `got` and forwarded to every child appended to the
    yielded list (the companion decides the safe action: docs/COMPANION.md); restored on exit."""
    children: list[subprocess.Popen] = []

    def handler(sig, _frame):
        got.append(sig)
        print(f"mavland demo: {signal.Signals(sig).name}: passed to the companion; waiting for its safe state",
              file=sys.stderr, flush=True)
        for c in children:
            if c.poll() is None:
                c.send_signal(sig)

    prev = {s: signal.signal(s, handler) for s in _SIGNAL_EXIT}
    try:
        yield children
    finally:
        for s, h in prev.items():
            signal.signal(s, h)


def _policy(arg: str | None) -> Path:
    from mavland.resources import find

    if arg:
        return find("policies", arg)
    card = find("policies", "ddqn_landing")
    if not card.exists():
        raise SystemExit(f"mavland demo: the shipped policy {card} is missing; pass --policy CARD.json")
    return card


def _input_problem(args: argparse.Namespace, policy: Path, out: Path) -> str | None:
    """What is wrong with the inputs or the output folder, or None; nothing started yet."""
    from mavkit.cli_args import output_dir_problem
    from mavland.companion.options import input_files_problem

    problem = input_files_problem(str(policy), args.world)
    return problem or output_dir_problem(out.parent, "--out" if args.out_file else "--out-dir")


def run(args: argparse.Namespace) -> int:
    from mavproto.ports import busy_ports

    policy = _policy(args.policy)
    out = Path(args.out_file) if args.out_file else Path(args.out_dir) / RECORDING
    problem = _input_problem(args, policy, out)
    if problem is not None:
        print(f"mavland demo: error: {problem}", file=sys.stderr)
        return ExitCode.USAGE
    n = args.instance
    if busy := busy_ports(n):
        print(f"mavland demo: error: SITL instance {n}: UDP ports {busy} are in use (a `mavland sitl` or another demo "
              f"running? stop it, or choose another --instance)", file=sys.stderr)
        return ExitCode.REFUSED
    out.parent.mkdir(parents=True, exist_ok=True)
    lockstep = args.lockstep == "on"
    sitl_log = out.with_suffix(".sitl.log")
    result_path = out.with_suffix(".result.json")
    result_path.unlink(missing_ok=True)
    logs = args.flight_logs == "on"
    tlog, ulog = out.with_suffix(".tlog"), out.with_suffix(".ulg")
    got: list[int] = []
    with open(sitl_log, "w") as fh, _forward_signals(got) as forward:
        try:  # both children in sessions of their own: the terminal's Ctrl-C reaches only this process,
            # which forwards it once to the companion and stops the SITL only after the companion is done
            sitl, _ = start_sitl(["--world", args.world, "--speed", str(args.speed), "--instance", str(n),
                                  *(["--lockstep", "on", "--lockstep-timeout", "30"] if lockstep else []),
                                  *(["--ulog", str(ulog)] if logs else [])],
                                 fh, new_session=True)
        except SitlStartError as exc:
            print(f"mavland demo: error: the SITL did not start: {exc.reason} (its log: {sitl_log})", file=sys.stderr)
            return ExitCode.ERROR
        try:
            if got:  # a signal while the SITL was starting: nothing flew
                return _SIGNAL_EXIT.get(got[0], ExitCode.INTERRUPTED)
            pace = f"lockstep, at most x{args.speed:g}" if lockstep else f"speed x{args.speed:g}"
            print(f"SITL running (instance {n}, {pace}, world {args.world}); flying {policy}", flush=True)
            print(f"ground station: connect QGroundControl or MAVProxy to udp port {px4_ports(n).gcs_remote} "
                  f"(mavproxy.py --master=udpin:127.0.0.1:{px4_ports(n).gcs_remote})", flush=True)
            fly = subprocess.Popen([sys.executable, "-m", "mavland", "fly", "--connect", companion_url(n), "--policy", str(policy),
                                    "--world", args.world, "--save", str(out), "--result-json", str(result_path),
                                    *(["--tlog", str(tlog)] if logs else [])],
                                   start_new_session=True, preexec_fn=die_with_parent)
            forward.append(fly)
            for sig in got:  # arrived between the SITL and the companion starting
                fly.send_signal(sig)
            rc = fly.wait()
            if rc < 0:  # killed by a signal it did not handle (SIGKILL): 128 + N, as a shell reports it
                rc = 128 - rc
        finally:
            stop_process(sitl)
    try:
        result = json.loads(result_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        print(f"mavland demo: the companion left no flight result ({result_path}); exit {rc}", file=sys.stderr)
        return rc or ExitCode.ERROR
    td = result.get("touchdown_error_m")
    from mavland.metrics import touchdown_text

    print(f"demo: {result['outcome']}" + (f", touchdown error {touchdown_text(td)}" if td is not None and result["outcome"] == "landed" else "")
          + f" (flight result: {result_path})")
    if rc == 0:
        print(f"open the replay: mavland replay {out}   (text summary: mavland replay --summary {out})")
    if logs:
        kept = [str(p) for p in (tlog, ulog) if p.exists()]
        if kept:
            print(f"flight logs: {', '.join(kept)} (QGroundControl / MAVExplorer open the .tlog; Flight Review / "
                  "PlotJuggler the .ulg)")
    return rc
