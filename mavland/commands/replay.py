"""`mavland replay run.rrd`: open a flight recording in the rerun viewer, or `--summary` it as text/JSON.

Exit codes (`mavkit.errors.ExitCode`):
  OK     `--summary` of a readable recording, complete or not: a flight the companion never finished
         (killed, power cut, a file cut short) prints "flight incomplete" and still exits 0, since the
         summary is what was asked for; `complete` / `outcome` say the rest (`--json`).
  USAGE  the recording is missing, empty or not an .rrd at all (one `mavland replay: error:` line).
  ERROR  without `--summary`: no display to open the viewer on (Linux without DISPLAY / WAYLAND_DISPLAY),
         or no `rerun` viewer binary. Otherwise the viewer's own exit code.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from mavkit.errors import ExitCode

HELP = "open a flight recording (.rrd) in the rerun viewer, or print what the flight did (--summary)"
PROG = "mavland replay"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", help="the .rrd written by `mavland fly --save`")
    p.add_argument("--summary", action="store_true", help="print duration, touchdown error, failsafes, action histogram (no viewer)")
    p.add_argument("--json", action="store_true", help="with --summary: print JSON")
    p.add_argument("--plot", metavar="FILE.png", help="draw the flight to a PNG (top view over the marker with the "
                   "touchdown, altitude, setpoints, distance to the marker) instead of opening the viewer")


def rerun_binary() -> str | None:
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else shutil.which("rerun")


def has_display(env: dict[str, str] | None = None, platform: str | None = None) -> bool:
    """Whether a native viewer window can open: always off Linux; on Linux an X11 or Wayland display is set."""
    env = os.environ if env is None else env
    if not (platform or sys.platform).startswith("linux"):
        return True
    return any(env.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"))


def _error(msg: str, code: ExitCode) -> ExitCode:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return code


def _view(path: Path) -> int:
    if not has_display():
        return _error(f"no display (DISPLAY / WAYLAND_DISPLAY unset), so no viewer window: print the flight with "
                      f"`mavland replay --summary {path}`, or view it in a browser with `rerun {path} --web-viewer`",
                      ExitCode.ERROR)
    exe = rerun_binary()
    if exe is None:
        return _error("the `rerun` viewer binary (ships with rerun-sdk) was not found", ExitCode.ERROR)
    return subprocess.call([exe, str(path)])


def _print_summary(s: dict) -> None:
    print(f"recording: {s['recording']}")
    if s["complete"]:
        print(f"outcome: {s['outcome']}")
    elif s["outcome"] == "incomplete":
        ends = f"ends at t={s['sim_time_s'][1]:.2f} s sim" if s["sim_time_s"] else "holds no flight data"
        print(f"flight incomplete: no outcome recorded (the recording {ends}; the companion was killed or lost power?)")
    else:  # a summary in a file that was never closed (killed while closing it)
        print(f"outcome: {s['outcome']} (the recording was not closed: its end may be missing)")
    if s["truncated"] and s["read_error"]:
        print(f"recording cut short: read up to its last complete part ({s['read_error']})")
    print(f"duration: {s['duration_s']} s (sim time {s['sim_time_s']})")
    td = s["touchdown_error_m"]
    if td is not None:
        from mavland.metrics import touchdown_text

        print(f"touchdown error: {touchdown_text(td)}")
    else:  # touched down without ground truth (a real vehicle): no error to give either
        print("touchdown error: n/a (touched down, no ground truth)" if s["touched_down"] else "touchdown error: n/a (no touchdown seen)")
    print(f"decisions: {s['decisions']} ({s['policy_actions']} policy actions), camera frames: {s['camera_frames']}")
    print("action histogram: " + " ".join(f"{i}:{n}" for i, n in enumerate(s["action_histogram"])))
    print(f"latency ms p50/p99: {s['latency_ms_p50']} / {s['latency_ms_p99']}")
    print(f"failsafes / warnings: {len(s['failsafes'])}")
    for f in s["failsafes"]:
        print(f"  t={f['t_s']} [{f['level']}] {f['text']}")


def run(args: argparse.Namespace) -> int:
    from mavland.companion.recording import NotARecordingError, check_recording_file, read_recording, summarize

    path = Path(args.recording)
    if path.is_dir():
        return _error(f"{path} is a folder, not a recording (.rrd)", ExitCode.USAGE)
    if not path.is_file():
        return _error(f"{path} does not exist", ExitCode.USAGE)
    if args.plot:
        from mavkit.cli_args import output_file_problem

        problem = output_file_problem(args.plot, "--plot")
        if problem:
            return _error(problem, ExitCode.USAGE)
    try:
        check_recording_file(path)
        if args.plot:
            from mavland.companion.flight_plot import plot_flight

            try:
                drawn = plot_flight(read_recording(path), args.plot)
            except ValueError as exc:
                return _error(str(exc), ExitCode.USAGE)
            print(f"plot: {drawn['png']} ({drawn['points']} positions)")
            if not args.summary:
                return ExitCode.OK
        if not args.summary:
            return _view(path)
        s = summarize(read_recording(path))
    except NotARecordingError as exc:
        return _error(str(exc), ExitCode.USAGE)
    if args.json:
        print(json.dumps(s, indent=1))
    else:
        _print_summary(s)
    return ExitCode.OK
