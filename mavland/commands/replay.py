"""`mavland replay run.rrd`: open a flight recording in the rerun viewer, or `--summary` it as text/JSON."""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

from sitl.errors import ExitCode

HELP = "open a flight recording (.rrd) in the rerun viewer, or print what the flight did (--summary)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", help="the .rrd written by `mavland fly --save`")
    p.add_argument("--summary", action="store_true", help="print duration, touchdown error, failsafes, action histogram (no viewer)")
    p.add_argument("--json", action="store_true", help="with --summary: print JSON")


def rerun_binary() -> str | None:
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else shutil.which("rerun")


def run(args: argparse.Namespace) -> int:
    path = Path(args.recording)
    if not path.is_file():
        print(f"mavland replay: {path} does not exist", file=sys.stderr)
        return ExitCode.USAGE
    if not args.summary:
        exe = rerun_binary()
        if exe is None:
            print("mavland replay: the `rerun` viewer binary (ships with rerun-sdk) was not found", file=sys.stderr)
            return ExitCode.ERROR
        return subprocess.call([exe, str(path)])
    from mavland.companion.recording import read_recording, summarize

    s = summarize(read_recording(path))
    if args.json:
        print(json.dumps(s, indent=1))
        return ExitCode.OK
    td = s["touchdown_error_m"]
    print(f"recording: {s['recording']}")
    print(f"outcome: {s['outcome']}")
    print(f"duration: {s['duration_s']} s (sim time {s['sim_time_s']})")
    print(f"touchdown error: {td:.2f} m" if td is not None else "touchdown error: n/a")
    print(f"decisions: {s['decisions']} ({s['policy_actions']} policy actions), camera frames: {s['camera_frames']}")
    print("action histogram: " + " ".join(f"{i}:{n}" for i, n in enumerate(s["action_histogram"])))
    print(f"latency ms p50/p99: {s['latency_ms_p50']} / {s['latency_ms_p99']}")
    print(f"failsafes / warnings: {len(s['failsafes'])}")
    for f in s["failsafes"]:
        print(f"  t={f['t_s']} [{f['level']}] {f['text']}")
    return ExitCode.OK
