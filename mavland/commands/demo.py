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

from mavsim.errors import ExitCode
from sitl.ports import companion_url
from sitl.process import SitlStartError, die_with_parent, start_sitl, stop_process

HELP = "start the SITL, fly the shipped landing policy through MAVLink, write a rerun recording"

DEMO_WORLD = Path(__file__).resolve().parents[1] / "companion" / "demo_world.toml"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", help="policy card (default: the shipped policies/ddqn_landing.json)")
    p.add_argument("--world", default=str(DEMO_WORLD), help="world + SITL TOML shared by the SITL and the sim camera")
    p.add_argument("--speed", type=float, default=3.0,
                   help="SITL speed cap in lockstep, or its pace with --no-lockstep (sim seconds per wall second, default 3)")
    p.add_argument("--instance", type=int, default=0, help="SITL instance (ports +N)")
    p.add_argument("--out", default="out/demo/run.rrd", help="recording to write")
    p.add_argument("--lockstep", action=argparse.BooleanOptionalAction, default=True,
                   help="run the SITL in lockstep with the companion (default; --speed is a cap, 0 = none): the same "
                        "flight and touchdown on every run and any machine load (docs/SITL.md, 'Lockstep'); "
                        "--no-lockstep paces it in real time at --speed, as a real vehicle flies")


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


def run(args: argparse.Namespace) -> int:
    policy = _policy(args.policy)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    n = args.instance
    sitl_log = out.with_suffix(".sitl.log")
    result_path = out.with_suffix(".result.json")
    result_path.unlink(missing_ok=True)
    got: list[int] = []
    with open(sitl_log, "w") as fh, _forward_signals(got) as forward:
        try:  # both children in sessions of their own: the terminal's Ctrl-C reaches only this process,
            # which forwards it once to the companion and stops the SITL only after the companion is done
            sitl, _ = start_sitl(["--config", args.world, "--speed", str(args.speed), "--instance", str(n), "--gcs-port", "0",
                                  *(["--lockstep", "--lockstep-timeout", "30"] if args.lockstep else [])],
                                 fh, new_session=True)
        except SitlStartError as exc:
            print(f"mavland demo: error: {exc.args[0].splitlines()[0]} (see {sitl_log})", file=sys.stderr)
            return ExitCode.ERROR
        try:
            if got:  # a signal while the SITL was starting: nothing flew
                return _SIGNAL_EXIT.get(got[0], ExitCode.INTERRUPTED)
            pace = f"lockstep, at most x{args.speed:g}" if args.lockstep else f"speed x{args.speed:g}"
            print(f"SITL running (instance {n}, {pace}, world {args.world}); flying {policy}", flush=True)
            fly = subprocess.Popen([sys.executable, "-m", "mavland", "fly", "--connect", companion_url(n), "--policy", str(policy),
                                    "--world", args.world, "--save", str(out), "--result-json", str(result_path)],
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
    return rc
