"""`mavland fly`: the offboard companion app (see mavland/companion/app.py and docs/COMPANION.md)."""

from __future__ import annotations

import argparse
import asyncio
import os
import re
import sys

HELP = ("fly a landing policy (or the classical aruco-pbvs controller) on a PX4-style vehicle through MAVLink "
        "offboard (MAVSDK 4), log to rerun")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from mavkit.cli_args import add_lockstep
    from mavland.controller_registry import companion_controllers  # light: names only, no baseline import
    from mavproto.ports import companion_url

    p.add_argument("--connect", default=companion_url(0),
                   help=f"MAVSDK connection URL (default: the PX4 SITL offboard link {companion_url(0)})")
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy", help="policy card JSON (its ONNX sits next to it), e.g. policies/<name>.json")
    who.add_argument("--controller", choices=companion_controllers(),
                     help="fly a classical controller instead of a policy: aruco-pbvs (continuous velocity) or "
                          "aruco-pbvs-quantised (the policy's 9 actions); see docs/BASELINE.md")
    p.add_argument("--takeoff-alt", type=float, metavar="M", dest="takeoff_alt_m",
                   help="with --controller: take-off altitude (default 2.8 m, the in-process start); a policy takes off "
                        "to its card's start altitude")
    p.add_argument("--camera", default="sim", help="'sim' (rendered from the SITL's ground truth) or an OpenCV source: "
                   "device index, video file, stream URL")
    p.add_argument("--calibration", help="OpenCV calibration file (camera_matrix, distortion_coefficients) for a real camera")
    p.add_argument("--hfov", type=float, dest="hfov_deg", help="horizontal FOV of an OpenCV source without calibration, deg")
    p.add_argument("--world", help="world TOML (the SAME file the SITL was started with; default: the built-in world)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--save", metavar="RUN.rrd", help="write the rerun recording here")
    g.add_argument("--spawn-viewer", action="store_true", help="stream to a freshly spawned rerun viewer")
    p.add_argument("--tlog", metavar="FILE.tlog",
                   help="write the MAVLink traffic with the autopilot (both ways) here as a telemetry log "
                        "(QGroundControl, MAVExplorer, mavlogdump.py); udpin://, udpout:// and serial:// links")
    p.add_argument("--save-video", metavar="FILE.mkv",
                   help="write the camera frames this flight decides on here (lossless FFV1, .mkv or .avi, at the "
                        "decision rate) and their sim times beside it (FILE.frames.json): a video --offline replays")
    p.add_argument("--telemetry", metavar="FLIGHT.tlog",
                   help="--offline: feed a card's telemetry inputs (velocity, height) from the autopilot's messages in "
                        "this .tlog of the same flight, at each frame's time (docs/FLIGHT_LOGS.md)")
    p.add_argument("--telemetry-offset", type=float, metavar="S", dest="telemetry_offset_s",
                   help="--offline --telemetry with a video that has no frames record: the autopilot's boot time (s) "
                        "of the video's first frame")
    p.add_argument("--gt-port", type=int, help="ground-truth UDP port (default 19410 + instance from --connect)")
    p.add_argument("--final", choices=("land", "descend"), default="land",
                   help="below the policy's terminal altitude: hand over to AUTO.LAND (default) or keep descending in offboard")
    p.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="failsafe parameter, e.g. CMP_MKR_ACQ_T=4 or CMP_MKR_ACT=rtl (see docs/COMPANION.md); repeatable")
    p.add_argument("--fault", action="append", metavar="KIND@START:DUR",
                   help="inject a camera fault for tests: occlude@3:2 or stall@5:1 (sim seconds after offboard start)")
    p.add_argument("--max-flight", type=float, default=150.0, metavar="S", help="sim seconds of policy control before LAND")
    p.add_argument("--offline", action="store_true", help="no vehicle: run a recorded video through the policy and log it")
    p.add_argument("--no-images", action="store_true", help="do not log camera frames")
    p.add_argument("--connect-timeout", type=float, default=20.0, metavar="S",
                   help="wall seconds to wait for the autopilot's heartbeat (default 20)")
    p.add_argument("--on-interrupt", choices=("land", "hold", "rtl"), default="land",
                   help="in the air on Ctrl-C / SIGTERM / SIGHUP / an error: LAND (default), HOLD or RTL, and wait "
                        "(bounded) until landed and disarmed; a second signal stops waiting")
    add_lockstep(p, "auto", auto=True,
                 help="lockstep with a SITL started with --lockstep (sim camera only): auto (default) joins when the "
                        "SITL announces it, on requires it, off never grants (the SITL then runs in real time after its "
                        "timeout). In lockstep sim time advances only when this companion has answered the current "
                        "frame: flights repeat exactly on any machine load (docs/SITL.md, 'Lockstep')")
    p.add_argument("--policy-telemetry", choices=("auto", "mavsdk"), default="auto",
                   help="where a card's telemetry inputs (velocity, height) come from: auto (default) = the sim camera's "
                        "true state (a perfect EKF, as in training; lockstep flights repeat exactly) and MAVSDK "
                        "telemetry for any other camera; mavsdk = MAVSDK telemetry always")
    p.add_argument("--result-json", metavar="PATH",
                   help="write the flight result (outcome, exit code, touchdown error, decisions, failsafes, controller "
                        "statistics) here as JSON when the flight ends; what `mavland benchmark --via sitl` and `mavland demo` read")


def _input_problem(args: argparse.Namespace) -> str | None:
    """What is wrong with the command line, its input files or its output paths, or None (nothing flown yet)."""
    from mavkit.cli_args import output_file_problem
    from mavland.companion.failsafes import FailsafeParams
    from mavland.companion.frame_sources import parse_faults
    from mavland.companion.options import input_files_problem

    try:
        FailsafeParams.parse_overrides(args.param)
        parse_faults(args.fault)
    except ValueError as exc:
        return str(exc)
    if not _URL.match(args.connect):
        return (f"--connect {args.connect!r}: expected a MAVSDK URL such as udpin://0.0.0.0:14540, "
                "udpout://HOST:PORT, tcpout://HOST:PORT or serial:///dev/ttyACM0:921600")
    if args.connect.startswith("serial://"):
        device = args.connect[len("serial://"):].rsplit(":", 1)[0] if args.connect.count(":") > 1 else args.connect[len("serial://"):]
        if not os.path.exists(device):
            return f"--connect {args.connect}: serial device {device} does not exist (plugged in? ls /dev/serial/by-id)"
    if args.takeoff_alt_m is not None and args.controller is None:
        return "--takeoff-alt is for --controller; a policy takes off to its card's start altitude"
    if args.offline and args.controller is not None:
        return "--offline replays a video through a policy; a controller needs the vehicle's pose"
    if args.offline and args.camera == "sim":
        return "--offline needs a recorded video as --camera"
    if args.telemetry is not None:
        if not args.offline:
            return "--telemetry replays a flight's .tlog with --offline; a live flight reads the vehicle's own"
        if not os.path.isfile(args.telemetry):
            return f"--telemetry {args.telemetry}: no such file"
    elif args.telemetry_offset_s is not None:
        return "--telemetry-offset goes with --offline --telemetry FLIGHT.tlog"
    from mavland.companion.tlog import tlog_url_problem
    from mavland.companion.video import video_path_problem

    for flag, given, problem_of in (("--save-video", args.save_video, lambda: video_path_problem(args.save_video)),
                                    ("--tlog", args.tlog, lambda: tlog_url_problem(args.connect))):
        if given is None:
            continue
        if args.offline:
            return f"{flag} records a flight; --offline replays one (no vehicle, no camera of its own)"
        problem = problem_of()
        if problem:
            return problem
    problem = input_files_problem(args.policy, args.world)
    if problem:
        return problem
    for flag, path in (("--save", args.save), ("--result-json", args.result_json), ("--tlog", args.tlog)):
        problem = output_file_problem(path, flag)
        if problem:
            return problem
    return None


_URL = re.compile(r"^(udpin|udpout|tcpin|tcpout)://[^:/\s]*:\d{1,5}$|^serial://[^:\s]+(:\d+)?$")


def run(args: argparse.Namespace) -> int:
    from mavkit.errors import ExitCode
    from mavland.companion.app import FlyOptions, fly
    from mavland.companion.failsafes import FailsafeParams
    from mavland.companion.frame_sources import parse_faults

    problem = _input_problem(args)  # every input checked before any work: one line, exit 2
    if problem is not None:
        print(f"mavland fly: error: {problem}", file=sys.stderr)
        return ExitCode.USAGE
    params = FailsafeParams.parse_overrides(args.param)
    faults = parse_faults(args.fault)
    try:
        opts = FlyOptions(policy=args.policy, controller=args.controller, takeoff_alt_m=args.takeoff_alt_m,
                          connect=args.connect, camera=args.camera, calibration=args.calibration,
                          hfov_deg=args.hfov_deg, world=args.world, save=args.save, spawn_viewer=args.spawn_viewer,
                          gt_port=args.gt_port, failsafe=params, faults=faults, final=args.final,
                          on_interrupt=args.on_interrupt, max_flight_s=args.max_flight, offline=args.offline,
                          log_images=not args.no_images, connect_timeout_s=args.connect_timeout,
                          result_json=args.result_json, tlog=args.tlog, save_video=args.save_video,
                          telemetry=args.telemetry, telemetry_offset_s=args.telemetry_offset_s, lockstep=args.lockstep, policy_telemetry=args.policy_telemetry)
    except ValueError as exc:
        print(f"mavland fly: error: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    try:
        return asyncio.run(fly(opts))
    except KeyboardInterrupt:  # only before / after the flight's own signal handlers are in place
        return ExitCode.INTERRUPTED
